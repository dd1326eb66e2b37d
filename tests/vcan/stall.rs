//! Host-stall accounting for the timing-sensitive vcan tests: a real-time watcher thread that
//! measures how long the machine (the User-Mode-Linux guest, or the host when native) did not
//! run anything, and `timed`, which tells a benthic failure from an environment failure by it.
//!
//! Why: these tests run real processes on a real clock. On a shared CI machine the guest can be
//! frozen by its host for hundreds of ms; at `--time-scale K` that freeze is K times longer on
//! the processes' clocks, long enough to trip a sensor timeout or miss a deadline that no
//! vehicle computer would miss. The watcher runs at SCHED_FIFO priority 99 inside the guest, so
//! nothing in the guest (benthic included: a busy loop there cannot delay it) explains a late
//! wake-up of it: a late wake-up is the machine not running the guest, or its kernel stuck in
//! host I/O. A test that fails while the watcher saw no stall beyond the test's tolerance is a
//! benthic failure and fails at once; one that fails during such a stall is re-run (at most
//! [`ATTEMPTS`] times, each reported), and if every attempt meets a stall the test fails as an
//! ENVIRONMENT ERROR with the measured stalls: never a silent skip, never a pass.

use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant, SystemTime};

/// How often the watcher wakes up: late wake-ups shorter than this are not resolved. Not
/// shorter: each wake-up preempts the processes under test, and under User-Mode Linux the
/// switch is charged to them. At 2 ms the watcher doubled the CPU time the supervisor and the
/// vehicle seemed to take (62 % of the guest's CPU at x5, against 35 % at 10 ms and 30 %
/// without it), and the soak's CPU budget sent it to x2.
const TICK: Duration = Duration::from_millis(10);
/// Late wake-ups recorded as stalls (shorter ones are scheduling noise).
const RECORD_OVER: Duration = Duration::from_millis(10);
/// Attempts of a timing-sensitive test before an environment error.
pub const ATTEMPTS: u32 = 3;
/// Share of a window's time the watcher may lose to late wake-ups before the machine, not the
/// test, is the suspect: healthy guests show 2-3 % (8-9 % with a 2 ms tick); a host
/// whose other tenants take a third of the time (40 % seen on a shared CI machine, in hundreds of
/// 10-500 ms stalls, none alone beyond a tolerance) is not a vehicle computer.
const STOLEN_LIMIT: f64 = 0.20;
/// Share of a window's time spent in recorded stalls (>= 10 ms each) before the machine is the
/// suspect: healthy guests spend 0-0.3 % there; a soak at x16 that met 342 stalls totalling
/// 9.2 s in 285 s (3.2 %: 146 s of its mission frozen, none alone beyond its 300 ms tolerance)
/// lost 423 ticks to them and its mission with them.
const STALLED_LIMIT: f64 = 0.02;

/// One stall: when the watcher should have woken up, and how late it did.
#[derive(Debug, Clone, Copy)]
pub struct Stall {
    pub at: Instant,
    pub late: Duration,
}

struct Watcher {
    stalls: Mutex<Vec<Stall>>,
    realtime: AtomicBool,
    /// Every late wake-up summed, short ones included (ns): the share of time the machine
    /// did not run the guest, a measure of how loaded the host is.
    late_ns: AtomicU64,
}

fn watcher() -> &'static Watcher {
    static W: OnceLock<&'static Watcher> = OnceLock::new();
    W.get_or_init(|| {
        let w: &'static Watcher = Box::leak(Box::new(Watcher {
            stalls: Mutex::new(Vec::new()),
            realtime: AtomicBool::new(false),
            late_ns: AtomicU64::new(0),
        }));
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::Builder::new()
            .name("stall-watcher".into())
            .spawn(move || {
                let rt = set_realtime();
                w.realtime.store(rt, Ordering::Relaxed);
                let _ = tx.send(());
                loop {
                    let due = Instant::now() + TICK;
                    std::thread::sleep(TICK);
                    let late = Instant::now().saturating_duration_since(due);
                    w.late_ns
                        .fetch_add(late.as_nanos() as u64, Ordering::Relaxed);
                    if late >= RECORD_OVER
                        && let Ok(mut s) = w.stalls.lock()
                    {
                        // Bounded: a pathological host cannot grow the test's memory.
                        if s.len() >= 100_000 {
                            s.drain(..50_000);
                        }
                        s.push(Stall { at: due, late });
                    }
                }
            })
            .expect("stall watcher thread");
        let _ = rx.recv_timeout(Duration::from_secs(5));
        if !w.realtime.load(Ordering::Relaxed) {
            eprintln!(
                "stall watcher: could not get SCHED_FIFO (not root?): it runs at normal \
                 priority, so a process busy in the guest can also delay it"
            );
        }
        w
    })
}

/// SCHED_FIFO 99 for the calling thread (root in the guest, or CAP_SYS_NICE natively).
fn set_realtime() -> bool {
    let p = libc::sched_param { sched_priority: 99 };
    // SAFETY: plain syscall on the calling thread with a valid parameter struct.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) == 0 }
}

/// A stretch of time over which stalls are collected.
pub struct Window {
    from: Instant,
    late_ns: u64,
}

impl Window {
    pub fn start() -> Self {
        let w = watcher();
        Self {
            from: Instant::now(),
            late_ns: w.late_ns.load(Ordering::Relaxed),
        }
    }

    /// Share of the window's time the watcher woke up late: ~0 on an idle machine.
    pub fn stolen(&self) -> f64 {
        let late = watcher().late_ns.load(Ordering::Relaxed) - self.late_ns;
        late as f64 / 1e9 / self.from.elapsed().as_secs_f64().max(1e-9)
    }

    /// Stalls since the window started.
    pub fn stalls(&self) -> Vec<Stall> {
        watcher()
            .stalls
            .lock()
            .map(|s| s.iter().filter(|x| x.at >= self.from).copied().collect())
            .unwrap_or_default()
    }

    /// Share of the window's time spent in recorded stalls.
    pub fn stalled(&self) -> f64 {
        let total: Duration = self.stalls().iter().map(|s| s.late).sum();
        total.as_secs_f64() / self.from.elapsed().as_secs_f64().max(1e-9)
    }

    pub fn worst(&self) -> Duration {
        self.stalls()
            .iter()
            .map(|s| s.late)
            .max()
            .unwrap_or(Duration::ZERO)
    }

    /// Ticks of a loop with wall period `period` that the recorded stalls alone make it skip
    /// (a stall of L skips ⌊L / period⌋ ticks) and ticks they make late beyond `deadline`
    /// (each stall of at least `deadline` delays one tick past it): what a run's deadline
    /// counters may show without benthic being slow.
    pub fn explained(&self, period: Duration, deadline: Duration) -> (u64, u64) {
        let s = self.stalls();
        let missed = s
            .iter()
            .map(|x| (x.late.as_nanos() / period.as_nanos().max(1)) as u64)
            .sum();
        let late = s.iter().filter(|x| x.late >= deadline).count() as u64;
        (missed, late)
    }

    pub fn summary(&self) -> String {
        let s = self.stalls();
        let total: Duration = s.iter().map(|x| x.late).sum();
        format!(
            "{} stall(s) >= {} ms in {:.1} s, worst {:.0} ms, total {:.0} ms; late wake-ups {:.1} % of the time",
            s.len(),
            RECORD_OVER.as_millis(),
            self.from.elapsed().as_secs_f64(),
            self.worst().as_secs_f64() * 1e3,
            total.as_secs_f64() * 1e3,
            self.stolen() * 100.0
        )
    }
}

/// Machine stall time (recorded stalls, each >= [`RECORD_OVER`]) that overlaps the wall
/// interval `from..to`: how much later than benthic made it an event at `to` could have come
/// because the machine did not run the guest. Assertions on gaps and reaction times add it to
/// their bound, so they hold on a stalling host and still catch a slow benthic.
pub fn stalled_between(from: Instant, to: Instant) -> Duration {
    let Ok(s) = watcher().stalls.lock() else {
        return Duration::ZERO;
    };
    s.iter()
        .map(|x| {
            let (a, b) = (x.at.max(from), (x.at + x.late).min(to));
            b.saturating_duration_since(a)
        })
        .sum()
}

/// As [`stalled_between`], for kernel (socket) timestamps and other wall-clock times.
pub fn stalled_between_wall(from: SystemTime, to: SystemTime) -> Duration {
    stalled_between(instant_of(from), instant_of(to))
}

/// The monotonic instant of a wall-clock time (read once against `SystemTime::now`: the two
/// clocks do not drift apart measurably over a test, and no test steps the wall clock).
pub fn instant_of(t: SystemTime) -> Instant {
    let (now_i, now_w) = (Instant::now(), SystemTime::now());
    match now_w.duration_since(t) {
        Ok(ago) => now_i.checked_sub(ago).unwrap_or(now_i),
        Err(e) => now_i + e.duration(),
    }
}

/// A panic of a test body that begins so reports a machine stall the body measured itself
/// (e.g. recorded stalls disturbed too much of what it compares): [`timed`] treats it as a
/// stall beyond the tolerance, and runs the body again.
pub const STALLED: &str = "MACHINE STALL (measured by the test body)";

pub fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<String>()
        .cloned()
        .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "(non-string panic)".into())
}

/// How a panic of a test body that measured the machine unfit begins; scripts/vcan/test.sh
/// counts such tests as environment errors, as those of [`timed`] after its attempts.
pub const ENVIRONMENT: &str = "ENVIRONMENT ERROR (not a benthic failure)";

/// Runs a timing-sensitive test body. `tolerance` is the longest machine stall (wall time) the
/// body's assertions are built to absorb: a failure with no stall beyond it (and less than
/// [`STOLEN_LIMIT`] of the time lost to late wake-ups, and less than [`STALLED_LIMIT`] of it in
/// stalls) is benthic's and propagates at once; a failure during a longer stall, or on a
/// machine losing more time than that, is the
/// environment's: the body runs again, and after [`ATTEMPTS`] such failures the test fails as
/// an environment error.
pub fn timed<T>(name: &str, tolerance: Duration, body: impl Fn() -> T) -> T {
    let mut seen = Vec::new();
    for attempt in 1..=ATTEMPTS {
        let w = Window::start();
        let r = catch_unwind(AssertUnwindSafe(&body));
        let worst = w.worst();
        match r {
            Ok(v) => {
                eprintln!(
                    "{name}: passed (attempt {attempt}); machine: {} (tolerance {} ms)",
                    w.summary(),
                    tolerance.as_millis()
                );
                return v;
            }
            // The body itself found the machine unfit (e.g. too slow for the work at any time
            // scale it accepts): no attempt would do better.
            Err(p) if panic_text(&*p).starts_with(ENVIRONMENT) => {
                eprintln!(
                    "\n*** {name}: {} (attempt {attempt}); machine: {}\n",
                    panic_text(&*p),
                    w.summary()
                );
                resume_unwind(p);
            }
            Err(p)
                if worst > tolerance
                    || w.stolen() > STOLEN_LIMIT
                    || w.stalled() > STALLED_LIMIT
                    || panic_text(&*p).starts_with(STALLED) =>
            {
                let why = panic_text(&*p);
                eprintln!(
                    "\n*** {name}: attempt {attempt} of {ATTEMPTS} failed while the machine \
                     stalled {:.0} ms (tolerance {} ms), lost {:.0} % of the time to late \
                     wake-ups (limit {:.0} %) and {:.1} % in stalls (limit {:.0} %): \
                     environment, not benthic; {}\n    \
                     failure was: {why}\n",
                    worst.as_secs_f64() * 1e3,
                    tolerance.as_millis(),
                    w.stolen() * 100.0,
                    STOLEN_LIMIT * 100.0,
                    w.stalled() * 100.0,
                    STALLED_LIMIT * 100.0,
                    w.summary()
                );
                seen.push(format!(
                    "attempt {attempt}: {}; failure: {why}",
                    w.summary()
                ));
            }
            Err(p) => {
                eprintln!(
                    "\n*** {name}: BENTHIC FAILURE (attempt {attempt}): the machine stalled at \
                     most {:.0} ms, within the {} ms tolerance; {}\n",
                    worst.as_secs_f64() * 1e3,
                    tolerance.as_millis(),
                    w.summary()
                );
                resume_unwind(p);
            }
        }
    }
    panic!(
        "{ENVIRONMENT}: {name} failed in each of {ATTEMPTS} \
         attempts while the machine stalled beyond the test's {} ms tolerance or lost more \
         than 20 % of the time:\n  {}",
        tolerance.as_millis(),
        seen.join("\n  ")
    );
}

#[test]
fn stall_watcher_sees_a_frozen_process() {
    // Freezing this whole process (SIGSTOP from outside, then SIGCONT) stops the watcher as a
    // frozen guest does.
    let w = Window::start();
    std::thread::sleep(Duration::from_millis(50));
    let pid = std::process::id().to_string();
    let mut k = std::process::Command::new("sh")
        .args([
            "-c",
            &format!("kill -STOP {pid}; sleep 0.3; kill -CONT {pid}"),
        ])
        .spawn()
        .expect("sh");
    k.wait().expect("sh ran");
    std::thread::sleep(Duration::from_millis(50));
    let worst = w.worst();
    eprintln!("stall watcher self-test: SIGSTOP 300 ms -> {}", w.summary());
    assert!(
        worst >= Duration::from_millis(250),
        "the watcher missed a 300 ms freeze: {}",
        w.summary()
    );
}
