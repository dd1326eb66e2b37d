//! Where a control tick's wall time goes: the duration of each phase of the loop (service
//! hooks, frame intake, the core's step, the sends, the recorder) and, from the kernel's own
//! accounting of the loop's thread (`/proc/thread-self/schedstat` and `stat`), how much of the
//! tick the thread ran, waited for a CPU, or slept, and how many page faults it took. The worst
//! tick's breakdown goes into the run summary, and an overrun's into the log, so that a late
//! setpoint says whether benthic computed, was preempted, blocked in the kernel or faulted.

use serde::Serialize;
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::time::Instant;

/// What the kernel counted for one thread, cumulative.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ThreadUsage {
    /// On a CPU.
    pub run_ns: u64,
    /// Runnable, waiting for a CPU.
    pub wait_ns: u64,
    pub minor_faults: u64,
    pub major_faults: u64,
}

impl ThreadUsage {
    /// Parses `schedstat` ("run_ns wait_ns slices") and `stat` (minflt is field 10, majflt
    /// field 12, counted after the `)` that ends the command name, which may hold spaces).
    pub fn parse(schedstat: &str, stat: &str) -> Option<Self> {
        let mut s = schedstat.split_ascii_whitespace();
        let run_ns = s.next()?.parse().ok()?;
        let wait_ns = s.next()?.parse().ok()?;
        let rest = &stat[stat.rfind(')')? + 1..];
        // After ")": state(3) ppid(4) pgrp(5) session(6) tty(7) tpgid(8) flags(9) minflt(10)
        // cminflt(11) majflt(12). Read once a tick: no allocation.
        let mut f = rest.split_ascii_whitespace().skip(7);
        let minor_faults = f.next()?.parse().ok()?;
        let major_faults = f.nth(1)?.parse().ok()?;
        Some(Self {
            run_ns,
            wait_ns,
            minor_faults,
            major_faults,
        })
    }
}

/// Reads the calling thread's [`ThreadUsage`]; `None` where `/proc` has no such files.
#[derive(Debug)]
pub struct UsageProbe {
    files: Option<(File, File)>,
    /// One buffer per file, kept: the probe runs on the control tick.
    bufs: [Vec<u8>; 2],
}

impl UsageProbe {
    /// Opens the files of the calling thread (the thread that runs the loop).
    pub fn of_this_thread() -> Self {
        let open = |f| File::open(format!("/proc/thread-self/{f}"));
        Self {
            files: open("schedstat").ok().zip(open("stat").ok()),
            bufs: [vec![0; 256], vec![0; 1024]],
        }
    }

    pub fn read(&mut self) -> Option<ThreadUsage> {
        let (sched, stat) = self.files.as_ref()?;
        let [a, b] = &mut self.bufs;
        let n = sched.read_at(a, 0).ok()?;
        let m = stat.read_at(b, 0).ok()?;
        ThreadUsage::parse(
            std::str::from_utf8(&a[..n]).ok()?,
            std::str::from_utf8(&b[..m]).ok()?,
        )
    }
}

/// The moments of one tick, in the loop's order.
#[derive(Debug, Clone, Copy)]
pub struct TickMarks {
    /// The tick was due.
    pub due: Instant,
    /// The loop took the tick up.
    pub started: Instant,
    /// Service hooks done (sd_notify, reload checks) and the kernel time map refreshed.
    pub serviced: Instant,
    /// Frames waiting at the tick taken in.
    pub drained: Instant,
    pub frames: usize,
    /// The core stepped.
    pub stepped: Instant,
    /// The setpoint handed to the socket.
    pub sent: Instant,
    /// Status and progress sent, the tick recorded, after-tick hooks done.
    pub finished: Instant,
}

/// One tick's breakdown (µs of wall time).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TickBreakdown {
    /// Due → setpoint on the socket: what the deadline is measured on.
    pub late_us: f64,
    /// Due → taken up (other work of the loop, scheduling).
    pub wait_us: f64,
    pub service_us: f64,
    pub intake_us: f64,
    pub frames: u64,
    pub step_us: f64,
    pub send_us: f64,
    /// Status/progress sends, recorder and after-tick hooks.
    pub after_us: f64,
    /// Of started → finished: on a CPU, runnable but waiting for one, and the rest (blocked in
    /// the kernel or sleeping). Null without `/proc`.
    pub ran_us: Option<f64>,
    pub runnable_us: Option<f64>,
    pub blocked_us: Option<f64>,
    pub minor_faults: Option<u64>,
    pub major_faults: Option<u64>,
    /// Frames handled since the tick before (in the intake and between the ticks), and the
    /// time their recording and the core took: measured only after an overran tick (two clock
    /// reads a frame are system calls in the test guest), null otherwise.
    pub frames_since: Option<u64>,
    pub frames_record_us: Option<f64>,
    pub frames_core_us: Option<f64>,
}

/// Frame handling time while the loop is behind.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FrameCost {
    pub frames: u64,
    pub record_us: f64,
    pub core_us: f64,
}

impl TickBreakdown {
    pub fn of(m: &TickMarks, before: Option<ThreadUsage>, after: Option<ThreadUsage>) -> Self {
        let us = |a: Instant, b: Instant| b.saturating_duration_since(a).as_secs_f64() * 1e6;
        let busy = us(m.started, m.finished);
        let usage = before.zip(after).map(|(b, a)| {
            let ran = a.run_ns.saturating_sub(b.run_ns) as f64 / 1e3;
            let runnable = a.wait_ns.saturating_sub(b.wait_ns) as f64 / 1e3;
            (
                ran,
                runnable,
                (busy - ran - runnable).max(0.0),
                a.minor_faults.saturating_sub(b.minor_faults),
                a.major_faults.saturating_sub(b.major_faults),
            )
        });
        Self {
            late_us: us(m.due, m.sent),
            wait_us: us(m.due, m.started),
            service_us: us(m.started, m.serviced),
            intake_us: us(m.serviced, m.drained),
            frames: m.frames as u64,
            step_us: us(m.drained, m.stepped),
            send_us: us(m.stepped, m.sent),
            after_us: us(m.sent, m.finished),
            ran_us: usage.map(|u| u.0),
            runnable_us: usage.map(|u| u.1),
            blocked_us: usage.map(|u| u.2),
            minor_faults: usage.map(|u| u.3),
            major_faults: usage.map(|u| u.4),
            frames_since: None,
            frames_record_us: None,
            frames_core_us: None,
        }
    }
}

/// Keeps the worst tick and logs the breakdown of overruns (each new worst one, and every
/// power-of-two'th).
#[derive(Debug)]
pub struct TickProfiler {
    probe: UsageProbe,
    at_start: Option<ThreadUsage>,
    worst: Option<TickBreakdown>,
    overruns: u64,
    /// Frame costs are being measured (the last tick overran).
    detail: Option<FrameCost>,
}

impl TickProfiler {
    pub fn new(probe: UsageProbe) -> Self {
        Self {
            probe,
            at_start: None,
            worst: None,
            overruns: 0,
            detail: None,
        }
    }

    /// Whether frame handling is being timed now (after an overran tick, until one is not).
    pub fn timing_frames(&self) -> bool {
        self.detail.is_some()
    }

    /// One frame handled: `record` and `core` the time its recording and the core took.
    pub fn frame(&mut self, record: std::time::Duration, core: std::time::Duration) {
        if let Some(d) = self.detail.as_mut() {
            d.frames += 1;
            d.record_us += record.as_secs_f64() * 1e6;
            d.core_us += core.as_secs_f64() * 1e6;
        }
    }

    /// The tick was taken up: reads the thread's counters.
    pub fn start(&mut self) {
        self.at_start = self.probe.read();
    }

    /// The tick ended; `overran` as the deadline monitor found it.
    pub fn finish(&mut self, m: &TickMarks, overran: bool) -> TickBreakdown {
        let mut b = TickBreakdown::of(m, self.at_start.take(), self.probe.read());
        if let Some(d) = self.detail.take() {
            b.frames_since = Some(d.frames);
            b.frames_record_us = Some(d.record_us);
            b.frames_core_us = Some(d.core_us);
        }
        if overran {
            self.detail = Some(FrameCost::default());
        }
        let new_worst = self.worst.is_none_or(|w| b.late_us > w.late_us);
        if new_worst {
            self.worst = Some(b);
        }
        if overran {
            self.overruns += 1;
            if new_worst || self.overruns.is_power_of_two() {
                tracing::warn!(
                    late_us = b.late_us,
                    wait_us = b.wait_us,
                    service_us = b.service_us,
                    intake_us = b.intake_us,
                    frames = b.frames,
                    step_us = b.step_us,
                    send_us = b.send_us,
                    after_us = b.after_us,
                    ran_us = b.ran_us,
                    runnable_us = b.runnable_us,
                    blocked_us = b.blocked_us,
                    minor_faults = b.minor_faults,
                    frames_since = b.frames_since,
                    frames_record_us = b.frames_record_us,
                    frames_core_us = b.frames_core_us,
                    "overran tick: where its time went"
                );
            }
        }
        b
    }

    /// The worst tick so far (by due → setpoint).
    pub fn worst(&self) -> Option<TickBreakdown> {
        self.worst
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    const STAT: &str = "4242 (benthic run) S 1 4242 4242 0 -1 4194560 1234 0 7 0 55 12 0 0 -11 0 3 0 999 123456 789 18446744073709551615";

    #[test]
    fn usage_parses_schedstat_and_a_stat_whose_name_has_spaces() {
        let u = ThreadUsage::parse("123456789 2000 17\n", STAT).expect("parses");
        assert_eq!(
            u,
            ThreadUsage {
                run_ns: 123_456_789,
                wait_ns: 2000,
                minor_faults: 1234,
                major_faults: 7,
            }
        );
        assert_eq!(ThreadUsage::parse("", STAT), None);
        assert_eq!(ThreadUsage::parse("1 2 3", "no paren"), None);
        assert_eq!(ThreadUsage::parse("1 2 3", "1 (x) S 1"), None);
    }

    #[test]
    fn breakdown_splits_the_tick_into_phases_and_kernel_time() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let m = TickMarks {
            due: at(0),
            started: at(2),
            serviced: at(3),
            drained: at(10),
            frames: 40,
            stepped: at(15),
            sent: at(16),
            finished: at(22),
        };
        let before = ThreadUsage {
            run_ns: 1_000_000,
            wait_ns: 0,
            minor_faults: 10,
            major_faults: 0,
        };
        let after = ThreadUsage {
            run_ns: 9_000_000,
            wait_ns: 3_000_000,
            minor_faults: 25,
            major_faults: 1,
        };
        let b = TickBreakdown::of(&m, Some(before), Some(after));
        let close = |a: f64, e: f64| (a - e).abs() < 1e-6;
        assert!(close(b.late_us, 16_000.0) && close(b.wait_us, 2_000.0));
        assert!(close(b.service_us, 1_000.0) && close(b.intake_us, 7_000.0));
        assert!(close(b.step_us, 5_000.0) && close(b.send_us, 1_000.0));
        assert!(close(b.after_us, 6_000.0));
        assert_eq!(b.frames, 40);
        // 20 ms busy: 8 ran, 3 runnable, 9 blocked.
        assert!(close(b.ran_us.expect("ran"), 8_000.0));
        assert!(close(b.runnable_us.expect("runnable"), 3_000.0));
        assert!(close(b.blocked_us.expect("blocked"), 9_000.0));
        assert_eq!((b.minor_faults, b.major_faults), (Some(15), Some(1)));
        let none = TickBreakdown::of(&m, None, Some(after));
        assert_eq!((none.ran_us, none.minor_faults), (None, None));
    }

    #[test]
    fn the_profiler_keeps_the_worst_tick_and_reads_this_threads_counters() {
        let mut p = TickProfiler::new(UsageProbe::of_this_thread());
        let t0 = Instant::now();
        for late in [5u64, 30, 12] {
            let at = |ms: u64| t0 + Duration::from_millis(ms);
            let m = TickMarks {
                due: at(0),
                started: at(0),
                serviced: at(0),
                drained: at(0),
                frames: 0,
                stepped: at(late),
                sent: at(late),
                finished: at(late),
            };
            p.start();
            let b = p.finish(&m, late > 20);
            // The 30 ms tick overran: the frames after it are timed, and the next tick says
            // so; the 12 ms one did not, so the frames after it are not.
            match late {
                30 => {
                    assert_eq!(b.frames_since, None);
                    assert!(p.timing_frames());
                    p.frame(Duration::from_micros(300), Duration::from_micros(100));
                    p.frame(Duration::from_micros(100), Duration::from_micros(100));
                }
                12 => {
                    assert_eq!(b.frames_since, Some(2));
                    assert!((b.frames_record_us.expect("timed") - 400.0).abs() < 1e-6);
                    assert!((b.frames_core_us.expect("timed") - 200.0).abs() < 1e-6);
                    assert!(!p.timing_frames());
                }
                _ => assert!(!p.timing_frames()),
            }
        }
        let w = p.worst().expect("a worst tick");
        assert!((w.late_us - 30_000.0).abs() < 1e-6);
        if std::path::Path::new("/proc/thread-self/schedstat").exists() {
            assert!(w.ran_us.is_some() && w.minor_faults.is_some());
        }
    }
}
