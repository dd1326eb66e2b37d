//! `benthic run` as systemd runs it, on kernel vcan: sd_notify over a real `NOTIFY_SOCKET` (a
//! Unix datagram socket bound here) with `WATCHDOG_USEC`, the watchdog going silent when the
//! control loop hangs (fault injection), and SIGHUP reloads of a config file.

use crate::harness::*;
use crate::stall::{Window, stalled_between, stalled_between_wall, timed};
use benthic::wire::dbc::MessageKind;
use serde_json::Value;
use std::os::unix::net::UnixDatagram;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

/// A `benthic run` child with extra environment, killed if the test fails before collecting it.
struct Run(Option<Child>);

impl Run {
    fn spawn(args: &[String], env: &[(&str, String)]) -> Self {
        let mut c = Command::new(BIN);
        c.args(hermetic(args))
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        for (k, v) in env {
            c.env(k, v);
        }
        Self(Some(
            c.spawn()
                .unwrap_or_else(|e| panic!("cannot start {BIN}: {e}")),
        ))
    }

    fn pid(&self) -> u32 {
        self.0.as_ref().map_or(0, Child::id)
    }

    fn running(&mut self) -> bool {
        self.0
            .as_mut()
            .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
    }

    fn signal(&self, sig: &str) {
        let _ = Command::new("kill")
            .args([sig, &self.pid().to_string()])
            .status();
    }

    /// Waits for the exit; (JSON summary, stderr).
    fn finish(mut self, timeout: Duration) -> (Value, String) {
        let mut child = self.0.take().expect("not collected");
        let t0 = Instant::now();
        while matches!(child.try_wait(), Ok(None)) {
            if t0.elapsed() > timeout {
                let _ = child.kill();
                let out = child.wait_with_output().expect("output");
                panic!(
                    "run did not finish; stderr:\n{}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let out = child.wait_with_output().expect("output");
        let stderr = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(out.status.success(), "run failed: {stderr}");
        let v = serde_json::from_slice(&out.stdout)
            .unwrap_or_else(|e| panic!("no JSON summary ({e}); stderr:\n{stderr}"));
        (v, stderr)
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// SO_TIMESTAMP on the notify socket: each datagram carries the kernel's time of arrival. The
/// reader thread is an ordinary process beside two real-time ones, and on a loaded guest it
/// read pings up to ~0.4 s after they came (a ping gap of 0.88 s that the supervisor never
/// made), so the arrival, not the read, is what the test times.
fn kernel_timestamps(sock: &UnixDatagram) {
    use std::os::fd::AsRawFd;
    let on: libc::c_int = 1;
    // SAFETY: setsockopt on an open socket with a valid int option.
    let rc = unsafe {
        libc::setsockopt(
            sock.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_TIMESTAMP,
            (&on as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    assert_eq!(rc, 0, "SO_TIMESTAMP: {}", std::io::Error::last_os_error());
}

/// One datagram and when the kernel received it (mapped onto `Instant`; `None` when the
/// datagram carries no stamp).
fn recv_stamped(sock: &UnixDatagram, buf: &mut [u8]) -> std::io::Result<(usize, Option<Instant>)> {
    use std::os::fd::AsRawFd;
    let mut iov = libc::iovec {
        iov_base: buf.as_mut_ptr().cast(),
        iov_len: buf.len(),
    };
    let mut control = [0u64; 16];
    // SAFETY: zeroed msghdr is a valid empty header; its pointers are set to live buffers.
    let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
    msg.msg_iov = &mut iov;
    msg.msg_iovlen = 1;
    msg.msg_control = control.as_mut_ptr().cast();
    msg.msg_controllen = std::mem::size_of_val(&control) as _;
    // SAFETY: recvmsg into the buffers described by `msg`, which outlive the call.
    let n = unsafe { libc::recvmsg(sock.as_raw_fd(), &mut msg, 0) };
    if n < 0 {
        return Err(std::io::Error::last_os_error());
    }
    let (now, wall_now) = (Instant::now(), SystemTime::now());
    let mut at = None;
    // SAFETY: CMSG_* walk the control buffer recvmsg filled, within msg_controllen.
    unsafe {
        let mut c = libc::CMSG_FIRSTHDR(&msg);
        while !c.is_null() {
            if (*c).cmsg_level == libc::SOL_SOCKET && (*c).cmsg_type == libc::SCM_TIMESTAMP {
                let tv: libc::timeval = std::ptr::read_unaligned(libc::CMSG_DATA(c).cast());
                let stamp = SystemTime::UNIX_EPOCH
                    + Duration::new(tv.tv_sec as u64, tv.tv_usec as u32 * 1000);
                at = Some(now - wall_now.duration_since(stamp).unwrap_or_default());
            }
            c = libc::CMSG_NXTHDR(&msg, c);
        }
    }
    Ok((n as usize, at))
}

/// The service manager's end of NOTIFY_SOCKET: every datagram's lines with their arrival time.
struct NotifySocket {
    path: std::path::PathBuf,
    got: Arc<Mutex<Vec<(Instant, String)>>>,
    /// Reads that timed out on an empty socket: one after a moment means all before it was read.
    idle_reads: Arc<AtomicU64>,
    unstamped: Arc<AtomicU64>,
}

impl NotifySocket {
    fn bind(name: &str) -> Self {
        let path =
            std::env::temp_dir().join(format!("benthic-notify-{name}-{}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let sock = UnixDatagram::bind(&path).expect("bind the notify socket");
        sock.set_read_timeout(Some(Duration::from_millis(200)))
            .expect("timeout");
        kernel_timestamps(&sock);
        let got = Arc::new(Mutex::new(Vec::new()));
        let g = got.clone();
        let idle_reads = Arc::new(AtomicU64::new(0));
        let idle = idle_reads.clone();
        let unstamped_reads = Arc::new(AtomicU64::new(0));
        let unstamped = unstamped_reads.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            // Ends with the test process.
            loop {
                match recv_stamped(&sock, &mut buf) {
                    Ok((n, stamp)) => {
                        if stamp.is_none() {
                            unstamped.fetch_add(1, Ordering::SeqCst);
                        }
                        let at = stamp.unwrap_or_else(Instant::now);
                        let text = String::from_utf8_lossy(&buf[..n]).to_string();
                        let mut g = g.lock().expect("lock");
                        for line in text.lines() {
                            g.push((at, line.to_string()));
                        }
                    }
                    Err(_) => {
                        idle.fetch_add(1, Ordering::SeqCst);
                    }
                }
            }
        });
        Self {
            path,
            got,
            idle_reads,
            unstamped: unstamped_reads,
        }
    }

    /// Datagrams without a kernel timestamp (timed at their read instead).
    fn unstamped(&self) -> u64 {
        self.unstamped.load(Ordering::SeqCst)
    }

    /// Every line sent before now, once the sender has exited: waits until the reader thread
    /// has found the socket empty after this call (a loaded machine can leave the last
    /// datagrams unread for a while after the sender is gone).
    fn drained(&self) -> Vec<(Instant, String)> {
        let n = self.idle_reads.load(Ordering::SeqCst);
        let t0 = Instant::now();
        while self.idle_reads.load(Ordering::SeqCst) < n + 2 {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the notify reader did not drain its socket in 10 s"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        self.lines()
    }

    fn lines(&self) -> Vec<(Instant, String)> {
        self.got.lock().expect("lock").clone()
    }

    fn times_of(&self, line: &str) -> Vec<Instant> {
        self.lines()
            .into_iter()
            .filter(|(_, l)| l == line)
            .map(|(t, _)| t)
            .collect()
    }
}

impl Drop for NotifySocket {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

fn vehicle(iface: &str) -> Proc {
    Proc::spawn(
        "vehicle-sim",
        &args(&[
            "vehicle-sim",
            "--iface",
            iface,
            "--scenario",
            CASE1_10HZ,
            "--max-duration-s",
            "60",
        ]),
    )
}

#[test]
fn notify_socket_ready_after_sensors_watchdog_at_rate_and_silent_after_a_hang() {
    timed(
        "notify_socket_ready_after_sensors_watchdog_at_rate_and_silent_after_a_hang",
        Duration::from_millis(50),
        || {
            let _vcan = Vcan::new("bvcan8");
            let notify = NotifySocket::bind("wd");
            let safety = relaxed_safety();
            let hang_after_s = 7.0;
            let t0 = Instant::now();
            let mut run = Run::spawn(
                &args(&[
                    "run",
                    "--iface",
                    "bvcan8",
                    "--scenario",
                    CASE1_10HZ,
                    "--auto-start",
                    "--safety",
                    &safety,
                    "--inject-hang-after-s",
                    &hang_after_s.to_string(),
                    "--max-duration-s",
                    "60",
                ]),
                &[
                    ("NOTIFY_SOCKET", notify.path.display().to_string()),
                    ("WATCHDOG_USEC", "1000000".into()),
                ],
            );
            // No vehicle yet: the loop runs (and pings) but has seen no sensor.
            std::thread::sleep(Duration::from_secs(2));
            assert!(
                notify.times_of("READY=1").is_empty(),
                "READY before any sensor: {:?}",
                notify.lines()
            );
            let early_pings = notify.times_of("WATCHDOG=1").len();
            assert!(early_pings >= 3, "pings before READY: {early_pings}");
            let sensors_from = Instant::now();
            let vehicle = vehicle("bvcan8");
            let ready = loop {
                if let Some(&t) = notify.times_of("READY=1").first() {
                    break t;
                }
                assert!(
                    sensors_from.elapsed() < Duration::from_secs(10),
                    "no READY: {:?}",
                    notify.lines()
                );
                std::thread::sleep(Duration::from_millis(20));
            };
            assert!(
                ready > sensors_from,
                "READY only after the vehicle's sensors"
            );
            // Past the hang, plus three watchdog intervals of silence.
            let hang_at = t0 + Duration::from_secs_f64(hang_after_s);
            while Instant::now() < hang_at + Duration::from_millis(2500) {
                std::thread::sleep(Duration::from_millis(50));
            }
            let pings = notify.times_of("WATCHDOG=1");
            let before: Vec<Instant> = pings.iter().copied().filter(|&t| t < hang_at).collect();
            let gaps: Vec<f64> = before
                .windows(2)
                .map(|w| (w[1] - w[0]).as_secs_f64())
                .collect();
            let mean = gaps.iter().sum::<f64>() / gaps.len().max(1) as f64;
            // Less the machine's stall within each gap: a frozen guest delays a ping as much
            // as it delays everything.
            let max = before
                .windows(2)
                .map(|w| {
                    (w[1] - w[0])
                        .saturating_sub(stalled_between(w[0], w[1]))
                        .as_secs_f64()
                })
                .fold(0.0, f64::max);
            let min = gaps.iter().copied().fold(f64::INFINITY, f64::min);
            let last = *pings.last().expect("pings");
            let silent_s = (Instant::now() - last).as_secs_f64();
            eprintln!(
                "NOTIFY_SOCKET, WATCHDOG_USEC = 1 s, 10 Hz: READY {:.3} s after the vehicle started; {} pings before the hang, interval mean {:.3} s min {:.3} s max {:.3} s (0.5 s configured); last ping {:.3} s after the hang was due, then silent for {:.2} s",
                (ready - sensors_from).as_secs_f64(),
                before.len(),
                mean,
                min,
                max,
                (last.max(hang_at) - hang_at).as_secs_f64(),
                silent_s
            );
            assert!(gaps.len() >= 8, "{} pings", before.len());
            assert_eq!(
                notify.unstamped(),
                0,
                "datagrams without a kernel timestamp"
            );
            assert!((mean - 0.5).abs() <= 0.05, "mean interval {mean}");
            assert!(
                max <= 0.75,
                "a ping came {max} s (less the machine's stalls) after the previous one: a systemd with WatchdogSec=1s would have stayed calm, but the rate is off"
            );
            assert!(
                silent_s >= 2.0,
                "pings went on after the hang: last {silent_s} s ago"
            );
            assert!(
                last < hang_at + Duration::from_millis(700),
                "a ping after the hang"
            );
            // Hung, not dead: still running, no STOPPING. systemd would now SIGABRT it.
            assert!(
                run.running(),
                "the hung process should still be there for the watchdog to kill"
            );
            assert!(notify.times_of("STOPPING=1").is_empty());
            assert!(
                notify
                    .lines()
                    .iter()
                    .any(|(_, l)| l.starts_with("STATUS=benthic: tracking")),
                "{:?}",
                notify.lines()
            );
            run.signal("-KILL");
            vehicle.signal("-TERM");
            let _ = vehicle.json(Duration::from_secs(10));
        },
    );
}

#[test]
fn stopping_follows_the_zero_setpoint_on_sigterm() {
    timed(
        "stopping_follows_the_zero_setpoint_on_sigterm",
        Duration::from_millis(500),
        || {
            let _vcan = Vcan::new("bvcan9");
            let sniff = Sniffer::start("bvcan9");
            let notify = NotifySocket::bind("stop");
            let run = Run::spawn(
                &args(&[
                    "run",
                    "--iface",
                    "bvcan9",
                    "--scenario",
                    CASE1_10HZ,
                    "--max-duration-s",
                    "30",
                ]),
                &[("NOTIFY_SOCKET", notify.path.display().to_string())],
            );
            std::thread::sleep(Duration::from_millis(1500));
            run.signal("-TERM");
            let (r, _) = run.finish(Duration::from_secs(10));
            assert_eq!(r["ended_by"], "signal");
            let lines: Vec<String> = notify.drained().into_iter().map(|(_, l)| l).collect();
            assert_eq!(
                lines.last().map(String::as_str),
                Some("STOPPING=1"),
                "{lines:?}"
            );
            assert!(
                notify.times_of("READY=1").is_empty(),
                "no sensors, no READY"
            );
            let sp = id_of(MessageKind::MotorSetpoint);
            let last = sniff
                .frames()
                .into_iter()
                .rfind(|s| s.frame.id == sp)
                .expect("setpoints");
            let setpoint = setpoint_of(&last.frame).expect("decodes");
            assert!(is_zero(&setpoint) && !setpoint.enable, "{setpoint:?}");
            eprintln!(
                "SIGTERM: the last setpoint on the bus is a disabled zero, then STOPPING=1 (last of {} notify lines)",
                lines.len()
            );
        },
    );
}

#[test]
fn sighup_applies_tunables_without_a_dropped_tick_and_refuses_invalid_and_structural() {
    timed(
        "sighup_applies_tunables_without_a_dropped_tick_and_refuses_invalid_and_structural",
        Duration::from_millis(40),
        || {
            let _vcan = Vcan::new("bvcan10");
            let sniff = Sniffer::start("bvcan10");
            let dir = std::env::temp_dir().join(format!("benthic-reload-{}", std::process::id()));
            std::fs::create_dir_all(&dir).expect("dir");
            let cfg = dir.join("benthic.toml");
            let write = |mpc: &str, safety: &str| {
                let text = format!(
                    "[mission]\nscenario = \"{CASE1_10HZ}\"\n[controller.mpc]\n{mpc}\n\
             [safety]\nstart = \"auto\"\nlink_timeout_s = 0.0\nins_timeout_s = 1.0\n{safety}\n\
             [can]\niface = \"bvcan10\"\n"
                );
                std::fs::write(&cfg, text).expect("write config");
            };
            write("q = [10.0, 10.0, 5.0]", "encoder_timeout_s = 1.0");
            let vehicle = vehicle("bvcan10");
            std::thread::sleep(Duration::from_millis(200));
            let w = Window::start();
            let run = Run::spawn(
                &args(&[
                    "run",
                    "--config",
                    &cfg.display().to_string(),
                    "--max-duration-s",
                    "9",
                ]),
                &[],
            );
            let start = sniff.wait_for("tracking", 0, Duration::from_secs(20), tracking);
            std::thread::sleep(Duration::from_millis(1500));
            // A valid tunable change.
            write("q = [20.0, 20.0, 5.0]", "encoder_timeout_s = 1.5");
            run.signal("-HUP");
            std::thread::sleep(Duration::from_millis(1500));
            // An invalid value: the running config stays.
            write("q = [40.0, 40.0, 5.0]", "encoder_timeout_s = 50.0");
            run.signal("-HUP");
            std::thread::sleep(Duration::from_millis(1500));
            // A structural change (horizon): refused.
            write(
                "q = [40.0, 40.0, 5.0]\nnp = 20\nnc = 10",
                "encoder_timeout_s = 1.5",
            );
            run.signal("-HUP");
            let (r, stderr) = run.finish(Duration::from_secs(30));
            vehicle.signal("-TERM");
            let _ = vehicle.json(Duration::from_secs(10));
            let s = &r["service"];
            eprintln!(
                "SIGHUP over vcan (10 Hz, real time): ticks {}, missed {}, overruns {}, reloads {}; tunables at the end: q {} encoder_timeout_s {}",
                r["ticks"],
                r["deadline"]["missed_ticks"],
                r["deadline"]["overruns"],
                s["reloads"],
                s["tunables"]["mpc"]["q"],
                s["tunables"]["safety"]["encoder_timeout_s"]
            );
            assert_eq!(s["reloads"]["requests"], 3, "{s}");
            assert_eq!(s["reloads"]["applied"], 1, "{s}");
            assert_eq!(s["reloads"]["invalid"], 1, "{s}");
            assert_eq!(s["reloads"]["refused"], 1, "{s}");
            assert_eq!(
                s["tunables"]["mpc"]["q"],
                serde_json::json!([20.0, 20.0, 5.0])
            );
            assert_eq!(s["tunables"]["safety"]["encoder_timeout_s"], 1.5);
            assert_eq!(s["tunables"]["mpc"]["np"], 30, "the horizon stayed");
            assert!(
                stderr.contains("reload applied")
                    && stderr.contains("controller.mpc.q: [10.0,10.0,5.0] -> [20.0,20.0,5.0]"),
                "{stderr}"
            );
            assert!(
                stderr.contains("reload refused, running configuration kept")
                    && stderr.contains("safety.encoder_timeout_s = 50"),
                "{stderr}"
            );
            assert!(
                stderr.contains("structural change needs a restart")
                    && stderr.contains("controller.mpc.np: 30 -> 20"),
                "{stderr}"
            );
            // No dropped tick: 9 s at 10 Hz is 90 ticks, none missed but those a machine stall
            // skipped (a stall of L skips L / period ticks of any loop), and on the bus no gap
            // between two setpoints longer than 1.5 periods, less the machine's stall within
            // it, while tracking through the reloads.
            let period = Duration::from_millis(100);
            let (explained, _) = w.explained(period, period);
            let missed = r["deadline"]["missed_ticks"].as_u64().expect("missed");
            assert!(
                missed <= explained,
                "{missed} missed ticks, {explained} explained by the machine's stalls ({})",
                w.summary()
            );
            let ticks = r["ticks"].as_u64().expect("ticks");
            assert!(
                (90 - missed..=90).contains(&ticks),
                "{ticks} ticks, {missed} missed"
            );
            let sp = id_of(MessageKind::MotorSetpoint);
            let times: Vec<_> = sniff.frames()[start..]
                .iter()
                .filter(|f| f.frame.id == sp)
                .map(|f| f.at)
                .collect();
            let (worst, stalled) = times
                .windows(2)
                .map(|p| (wall(p[0], p[1]), stalled_between_wall(p[0], p[1])))
                .max_by_key(|&(g, st)| g.saturating_sub(st))
                .expect("setpoints");
            eprintln!(
                "largest gap between setpoints through the reloads: {:.1} ms, {:.1} ms of it a machine stall ({} setpoints)",
                worst.as_secs_f64() * 1e3,
                stalled.as_secs_f64() * 1e3,
                times.len()
            );
            // 150 ms, plus the 10 ms the watcher's unrecorded short stalls may add up to.
            assert!(
                worst.saturating_sub(stalled) <= Duration::from_millis(160),
                "a setpoint gap of {worst:?} ({stalled:?} of it a machine stall)"
            );
            let _ = std::fs::remove_dir_all(&dir);
        },
    );
}
