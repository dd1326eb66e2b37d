//! Fault injection from the test side of the bus: CAN error frames (CAN_ERR_FLAG) through a raw
//! socket, an unknown-id flood at a set rate, the resident memory of a process, and safety files.

use socketcan::{CanErrorFrame, CanFrame, CanSocket, EmbeddedFrame, Socket, StandardId};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// VmRSS of a process, KiB (from /proc/PID/status).
pub fn rss_kib(pid: u32) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_else(|e| panic!("/proc/{pid}/status: {e}"));
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or_else(|| panic!("no VmRSS in /proc/{pid}/status"))
}

/// CPU time (user + system) the process has used so far, from `/proc/PID/stat` (clock ticks of
/// USER_HZ = 100, what Linux reports on every architecture); `None` once it is gone.
pub fn cpu_s(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) may hold spaces: count from the closing parenthesis.
    let rest = &s[s.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<u64>().ok());
    // After ")": state is field 3, so utime (14) and stime (15) are at 11 and 12.
    Some((ticks(11)? + ticks(12)?) as f64 / 100.0)
}

/// Writes one error frame (class bits of `linux/can/error.h`, 8 data bytes) onto `iface`.
pub fn error_frame(iface: &str, class: u32, data: [u8; 8]) {
    let sock = CanSocket::open(iface).expect("error-frame socket");
    let f = CanErrorFrame::new_error(class, &data).expect("error frame");
    sock.write_frame(&CanFrame::Error(f))
        .expect("error frame sent");
}

/// A thread sending frames of one id at `rate_hz` (in 1 ms batches) until stopped.
pub struct Flood {
    stop: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
    refused: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Flood {
    pub fn start(iface: &str, id: u16, rate_hz: u64) -> Self {
        let sock = CanSocket::open(iface).expect("flood socket");
        let (stop, sent, refused) = (
            Arc::new(AtomicBool::new(false)),
            Arc::new(AtomicU64::new(0)),
            Arc::new(AtomicU64::new(0)),
        );
        let (st, se, re) = (stop.clone(), sent.clone(), refused.clone());
        let thread = std::thread::spawn(move || {
            // The flood stands for another node on the bus, not for a process on the vehicle
            // computer: at SCHED_IDLE it takes only the CPU benthic leaves (in the one-CPU
            // guest it would otherwise compete with the supervisor at ×16 and its own sending
            // would be what delays the ticks). The kernel's delivery and filtering of every
            // frame still happen.
            let p = libc::sched_param { sched_priority: 0 };
            // SAFETY: plain syscall on the calling thread with a valid parameter struct.
            let _ = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &p) };
            let id = StandardId::new(id).expect("standard id");
            let t0 = Instant::now();
            let mut n = 0u64;
            while !st.load(Ordering::Relaxed) {
                // Catch up to the rate: frames due by now.
                let due = (t0.elapsed().as_secs_f64() * rate_hz as f64) as u64;
                while n < due {
                    let f = CanFrame::new(id, &n.to_le_bytes()).expect("frame");
                    match sock.write_frame(&f) {
                        Ok(()) => se.fetch_add(1, Ordering::Relaxed),
                        Err(_) => re.fetch_add(1, Ordering::Relaxed),
                    };
                    n += 1;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        Self {
            stop,
            sent,
            refused,
            thread: Some(thread),
        }
    }

    /// Stops the thread: (frames sent, frames the socket refused).
    pub fn finish(mut self) -> (u64, u64) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        (
            self.sent.load(Ordering::Relaxed),
            self.refused.load(Ordering::Relaxed),
        )
    }
}

impl Drop for Flood {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A safety file with `body` for one test.
pub fn safety_file(tag: &str, body: &str) -> String {
    let p = std::env::temp_dir().join(format!(
        "benthic-vcan-safety-{tag}-{}.toml",
        std::process::id()
    ));
    std::fs::write(&p, body).expect("temp file");
    p.display().to_string()
}
