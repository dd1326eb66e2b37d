//! The vcan test harness: per-test vcan interfaces, the `benthic` processes, a frame sniffer
//! with kernel timestamps and a surface node that sends commands.

use benthic::runtime::socket::{BusEvent, from_can_frame, to_can_frame};
use benthic::wire::dbc::{Codec, MessageKind};
use benthic::wire::frame::{Decoded, MotorSetpoint, RawFrame, StatusMode, SurfaceCommand};
use benthic::wire::values::ModeRequest;
use serde_json::Value;
use socketcan::{CanSocket, Socket, SocketOptions};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

pub const BIN: &str = env!("CARGO_BIN_EXE_benthic");
pub const CASE1_10HZ: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/case1-10hz.toml");

pub fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// A vcan interface for one test, deleted on drop.
pub struct Vcan(String);

impl Vcan {
    /// A fresh interface, and no supervisor state left on it: a run's mission progress and
    /// command freshness (in the interface's state directory, [`key_args`]) from an earlier
    /// attempt of the same test, or from another test on the same name, would make the next
    /// run resume where that one stopped.
    pub fn new(name: &str) -> Self {
        let _ = std::fs::remove_dir_all(keys_dir(name).join("state"));
        let _ = ip(&["link", "del", "dev", name]);
        if let Err(e) = ip(&["link", "add", "dev", name, "type", "vcan"])
            .and_then(|()| ip(&["link", "set", "up", name]))
        {
            panic!(
                "cannot create {name} ({e}). These tests need kernel vcan: run them with \
                 scripts/vcan/test.sh (natively or in a UML guest)"
            );
        }
        Self(name.to_string())
    }

    pub fn set_up(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        if let Err(e) = ip(&["link", "set", state, &self.0]) {
            panic!("{e}");
        }
    }
}

impl Drop for Vcan {
    fn drop(&mut self) {
        let _ = ip(&["link", "del", "dev", &self.0]);
    }
}

/// The embedded contract, parsed once (the frame predicates decode every frame they look at;
/// parsing the DBC for each costs ~1 ms natively and far more in the guest).
pub fn codec() -> Codec {
    static CODEC: std::sync::OnceLock<Codec> = std::sync::OnceLock::new();
    CODEC
        .get_or_init(|| Codec::embedded().expect("embedded DBC"))
        .clone()
}

pub fn id_of(kind: MessageKind) -> u16 {
    codec().message(kind).id
}

/// `benthic`'s arguments, with a state directory of its own for a `run` that names none: the
/// mission progress a run leaves (`mission-state.json`) must never reach another test's run
/// (the default, /var/lib/benthic, would be shared by the guest's whole suite). A test that
/// restarts a supervisor on purpose passes its `--state-dir` (see [`key_args`]).
pub fn hermetic(args: &[String]) -> Vec<String> {
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let mut a = args.to_vec();
    if a.first().is_some_and(|c| c == "run") && !a.iter().any(|x| x == "--state-dir") {
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let dir =
            std::env::temp_dir().join(format!("benthic-vcan-state-{}-{n}", std::process::id()));
        a.push("--state-dir".into());
        a.push(dir.display().to_string());
    }
    a
}

/// A child process that is killed if the test panics before collecting it.
pub struct Proc {
    child: Option<Child>,
    what: &'static str,
}

impl Proc {
    pub fn spawn(what: &'static str, args: &[String]) -> Self {
        Self::spawn_logging(what, args, "warn")
    }

    /// As [`Self::spawn`] with `RUST_LOG=rust_log`: long runs whose warnings could fill the
    /// stderr pipe (read only at the end) use "error".
    pub fn spawn_logging(what: &'static str, args: &[String], rust_log: &str) -> Self {
        let mut cmd = Command::new(BIN);
        cmd.args(hermetic(args))
            .env("RUST_LOG", rust_log)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        if let Some(prio) = args.first().and_then(|a| realtime_priority(a)) {
            with_realtime(&mut cmd, prio);
        }
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {BIN}: {e}"));
        Self {
            child: Some(child),
            what,
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// SIGKILL, and waits for the process to be gone.
    pub fn kill_wait(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    pub fn signal(&self, sig: &str) {
        if let Some(c) = &self.child {
            let _ = Command::new("kill")
                .args([sig, &c.id().to_string()])
                .status();
        }
    }

    /// Waits (at most `timeout`), then parses the JSON summary on stdout.
    pub fn json(mut self, timeout: Duration) -> Value {
        let Some(mut child) = self.child.take() else {
            panic!("{}: already collected", self.what);
        };
        let t0 = Instant::now();
        loop {
            match child.try_wait() {
                Ok(Some(_)) => break,
                Ok(None) if t0.elapsed() > timeout => {
                    let _ = child.kill();
                    let out = child.wait_with_output().expect("output");
                    panic!(
                        "{} did not finish in {timeout:?}; stderr:\n{}",
                        self.what,
                        String::from_utf8_lossy(&out.stderr)
                    );
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(20)),
                Err(e) => panic!("{}: {e}", self.what),
            }
        }
        let out = child.wait_with_output().expect("output");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success(),
            "{} failed ({}): {stderr}",
            self.what,
            out.status
        );
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
            panic!(
                "{}: no JSON summary ({e}); stdout {:?}; stderr:\n{stderr}",
                self.what,
                String::from_utf8_lossy(&out.stdout)
            )
        })
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let Some(mut c) = self.child.take() else {
            return;
        };
        let _ = c.kill();
        if std::thread::panicking() {
            // The test failed with this process still running: its log is the best clue, and
            // it would be lost with the process.
            if let Ok(out) = c.wait_with_output() {
                let err = String::from_utf8_lossy(&out.stderr);
                let lines: Vec<&str> = err.lines().collect();
                let tail = &lines[lines.len().saturating_sub(40)..];
                eprintln!(
                    "--- {} (killed by the failing test): last {} of {} stderr lines ---\n{}\n---",
                    self.what,
                    tail.len(),
                    lines.len(),
                    tail.join("\n")
                );
            }
        } else {
            let _ = c.wait();
        }
    }
}

/// The scheduling a `benthic` subcommand gets here: the supervisor as systemd/benthic.service
/// starts it (SCHED_FIFO 50, reset on fork: only its control-loop thread), the vehicle
/// simulator just below it (49), since it stands for the vehicle's own controllers and sensors
/// on computers of their own. (Above it, at 51, the vehicle node, a system call every few ms,
/// each slow on a contended host, held the supervisor's ticks back by ~1 s on a noisy host:
/// the restart test failed 3 of 3 attempts at 51 and passed at 49. Below it, a vehicle node
/// held back finds its setpoints queued and takes them in before its drive's watchdog judges:
/// src/runtime/simulate.rs.) Everything else the tests start (replays, injectors, canplayer, the
/// test itself) is an ordinary process and takes what those two leave, as the flood's sender
/// (SCHED_IDLE) does. Without this the one-CPU guest shares its time fairly between the
/// supervisor and whatever else is runnable, and a tick waits behind them for hundreds of ms:
/// a test of the host's scheduler, not of benthic.
fn realtime_priority(subcommand: &str) -> Option<i32> {
    match subcommand {
        "run" => Some(50),
        "vehicle-sim" => Some(49),
        _ => None,
    }
}

/// Whether this test process may hand out SCHED_FIFO (root in the guest; natively it needs
/// CAP_SYS_NICE or an RLIMIT_RTPRIO of 50): said once when it may not.
fn realtime_permitted() -> bool {
    static OK: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *OK.get_or_init(|| {
        let mut lim = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: plain syscalls with valid out-parameters.
        let ok = unsafe {
            libc::geteuid() == 0
                || (libc::getrlimit(libc::RLIMIT_RTPRIO, &mut lim) == 0 && lim.rlim_cur >= 50)
        };
        if !ok {
            eprintln!(
                "vcan harness: no real-time scheduling here (not root, RLIMIT_RTPRIO < 50): the \
                 supervisor and the vehicle run as ordinary processes, unlike on the vehicle"
            );
        }
        ok
    })
}

/// sched(7); not in the libc crate.
const SCHED_RESET_ON_FORK: libc::c_int = 0x4000_0000;

/// SCHED_FIFO `prio` with SCHED_RESET_ON_FORK, as the unit's CPUSchedulingPolicy=fifo and
/// CPUSchedulingResetOnFork=yes, set in the child before exec (so the process starts with it,
/// as under systemd); natively also the unit's LimitRTTIME=1s. Not in the User-Mode-Linux
/// guest: its kernel does not reset a task's real-time budget when the task sleeps (a
/// FIFO-50 python loop of 1 ms sleeps gets SIGXCPU within seconds there, and lives on the
/// host kernel), so the limit would kill any real-time process that runs for a while.
fn with_realtime(cmd: &mut Command, prio: i32) {
    use std::os::unix::process::CommandExt;
    if !realtime_permitted() {
        return;
    }
    let rttime_limit = std::env::var_os("BENTHIC_IN_GUEST").is_none();
    // SAFETY: the closure runs in the forked child before exec and calls only async-signal-safe
    // syscalls on its own stack values.
    unsafe {
        cmd.pre_exec(move || {
            let lim = libc::rlimit {
                rlim_cur: 1_000_000,
                rlim_max: libc::RLIM_INFINITY,
            };
            let p = libc::sched_param {
                sched_priority: prio,
            };
            if (rttime_limit && libc::setrlimit(libc::RLIMIT_RTTIME, &lim) != 0)
                || libc::sched_setscheduler(0, libc::SCHED_FIFO | SCHED_RESET_ON_FORK, &p) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
}

/// `cmd` as systemd/benthic.service starts the supervisor (SCHED_FIFO `prio`, reset on fork)
/// and confined to the first CPU the test may use: on one CPU a thread the real-time process
/// waits on, but that runs at ordinary priority, gets no CPU from it (what a vehicle computer
/// with its other cores busy would show too). Panics where real-time scheduling is not
/// permitted: what it tests needs it.
pub fn realtime_on_one_cpu(cmd: &mut Command, prio: i32) {
    use std::os::unix::process::CommandExt;
    assert!(
        realtime_permitted(),
        "real-time scheduling is needed for this test (root in the guest, or CAP_SYS_NICE)"
    );
    // SAFETY: the closure runs in the forked child before exec and calls only async-signal-safe
    // syscalls on its own stack values.
    unsafe {
        cmd.pre_exec(move || {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            let first = (0..libc::CPU_SETSIZE as usize)
                .find(|&c| libc::CPU_ISSET(c, &set))
                .unwrap_or(0);
            let mut one: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(first, &mut one);
            let p = libc::sched_param {
                sched_priority: prio,
            };
            if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &one) != 0
                || libc::sched_setscheduler(0, libc::SCHED_FIFO | SCHED_RESET_ON_FORK, &p) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
}

pub fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

/// A frame captured by the sniffer: kernel receive time (wall) and the frame.
#[derive(Clone, Copy, Debug)]
pub struct Seen {
    pub at: SystemTime,
    pub frame: RawFrame,
}

/// Records every frame on an interface in a thread; survives the interface going down.
pub struct Sniffer {
    frames: Arc<Mutex<Vec<Seen>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

pub fn open_sniffer(iface: &str) -> Option<CanSocket> {
    let s = CanSocket::open(iface).ok()?;
    s.set_recv_timestamp(true).ok()?;
    s.set_read_timeout(Duration::from_millis(20)).ok()?;
    deep_receive_buffer(&s);
    Some(s)
}

/// An 8 MiB receive queue (about 10 000 frames; the default holds ~270): the sniffer is an
/// ordinary thread of the test, and a replay at x10 sends ~1 500 frames a second, so a 200 ms
/// stall of the machine would otherwise drop frames the test then misses.
fn deep_receive_buffer(s: &CanSocket) {
    use std::os::fd::AsRawFd;
    let bytes: libc::c_int = 8 << 20;
    for opt in [libc::SO_RCVBUFFORCE, libc::SO_RCVBUF] {
        // SAFETY: setsockopt on an open socket with a pointer to a live c_int and its size.
        let r = unsafe {
            libc::setsockopt(
                s.as_raw_fd(),
                libc::SOL_SOCKET,
                opt,
                (&bytes as *const libc::c_int).cast(),
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            )
        };
        // SO_RCVBUFFORCE needs CAP_NET_ADMIN (root in the guest); SO_RCVBUF is capped by
        // net.core.rmem_max.
        if r == 0 {
            return;
        }
    }
}

impl Sniffer {
    pub fn start(iface: &str) -> Self {
        let frames = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (f, st, name) = (frames.clone(), stop.clone(), iface.to_string());
        let mut sock = open_sniffer(iface);
        assert!(sock.is_some(), "sniffer cannot open {iface}");
        let thread = std::thread::spawn(move || {
            while !st.load(Ordering::Relaxed) {
                let Some(s) = &sock else {
                    std::thread::sleep(Duration::from_millis(10));
                    sock = open_sniffer(&name);
                    continue;
                };
                match s.read_frame_with_timestamps() {
                    Ok((cf, ts)) => {
                        if let BusEvent::Frame { frame, .. } = from_can_frame(&cf, None) {
                            let at = ts.socket.unwrap_or_else(SystemTime::now);
                            if let Ok(mut v) = f.lock() {
                                v.push(Seen { at, frame });
                            }
                        }
                    }
                    Err(e)
                        if matches!(
                            e.kind(),
                            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                        ) => {}
                    Err(_) => sock = None,
                }
            }
        });
        Self {
            frames,
            stop,
            thread: Some(thread),
        }
    }

    pub fn frames(&self) -> Vec<Seen> {
        self.frames.lock().map(|v| v.clone()).unwrap_or_default()
    }

    pub fn len(&self) -> usize {
        self.frames.lock().map(|v| v.len()).unwrap_or(0)
    }

    /// `f` over the frames seen so far, without copying them (a copy of a long test's frames
    /// costs hundreds of ms in the guest, where every fresh page is a fault to the host).
    pub fn scan<R>(&self, f: impl FnOnce(&[Seen]) -> R) -> R {
        match self.frames.lock() {
            Ok(v) => f(&v),
            Err(p) => f(&p.into_inner()),
        }
    }

    /// The last `n` setpoint, status and command frames (and undecodable ones), decoded, with
    /// their age against the last frame seen (for failure messages).
    pub fn describe_tail(&self, n: usize) -> String {
        let v = self.frames();
        let Some(t_end) = v.last().map(|s| s.at) else {
            return "  (no frames)".into();
        };
        // The supervisor's side (setpoints, status) and the surface's commands: the sensors'
        // frames would fill the tail.
        let own: Vec<&Seen> = v
            .iter()
            .filter(|s| {
                matches!(
                    codec().decode(&s.frame, Duration::ZERO),
                    Ok(Decoded::Setpoint(_) | Decoded::Status(_) | Decoded::Command(_)) | Err(_)
                )
            })
            .collect();
        own[own.len().saturating_sub(n)..]
            .iter()
            .map(|s| {
                let ago = t_end.duration_since(s.at).unwrap_or_default().as_secs_f64();
                let what = match codec().decode(&s.frame, Duration::ZERO) {
                    Ok(Decoded::Setpoint(sp)) => format!(
                        "setpoint L {:.3} R {:.3} enable {}",
                        sp.left_rad_s, sp.right_rad_s, sp.enable
                    ),
                    Ok(Decoded::Status(st)) => {
                        format!(
                            "status {:?} cycle {} faults {:?}",
                            st.mode, st.cycle, st.faults
                        )
                    }
                    Ok(d) => format!("{d:?}"),
                    Err(e) => format!("id {:#x}: {e}", s.frame.id),
                };
                format!("  -{ago:.3} s  {what}")
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// Waits until `pred` holds for a frame at index `from` or later and returns its index.
    pub fn wait_for(
        &self,
        what: &str,
        from: usize,
        timeout: Duration,
        pred: impl Fn(&Seen) -> bool,
    ) -> usize {
        let t0 = Instant::now();
        let mut scanned = from;
        loop {
            let found = self.frames.lock().ok().and_then(|v| {
                let hit = v.iter().skip(scanned).position(&pred).map(|i| scanned + i);
                scanned = scanned.max(v.len());
                hit
            });
            if let Some(i) = found {
                return i;
            }
            assert!(
                t0.elapsed() < timeout,
                "{what}: not seen within {timeout:?}; the bus's last frames:\n{}",
                self.describe_tail(24)
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Sniffer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

pub fn setpoint_of(f: &RawFrame) -> Option<MotorSetpoint> {
    match codec().decode(f, Duration::ZERO) {
        Ok(Decoded::Setpoint(s)) => Some(s),
        _ => None,
    }
}

pub fn status_mode_of(f: &RawFrame) -> Option<StatusMode> {
    match codec().decode(f, Duration::ZERO) {
        Ok(Decoded::Status(s)) => Some(s.mode),
        _ => None,
    }
}

pub fn progress_of(f: &RawFrame) -> Option<benthic::wire::frame::MissionProgress> {
    match codec().decode(f, Duration::ZERO) {
        Ok(Decoded::Progress(p)) => Some(p),
        _ => None,
    }
}

/// The wheel speed an encoder frame reports.
pub fn encoder_speed_of(f: &RawFrame) -> Option<f64> {
    match codec().decode(f, Duration::ZERO) {
        Ok(Decoded::Sensor(benthic::inputs::SensorInput::Encoder {
            wheel_speed_rad_s, ..
        })) => Some(wheel_speed_rad_s),
        _ => None,
    }
}

pub fn is_zero(s: &MotorSetpoint) -> bool {
    s.left_rad_s == 0.0 && s.right_rad_s == 0.0 && !s.enable
}

pub fn tracking(s: &Seen) -> bool {
    setpoint_of(&s.frame).is_some_and(|sp| sp.enable && sp.left_rad_s > 0.5)
}

/// The command key of the `run` processes on one interface (made once per test process by
/// the real `benthic keygen`), their state directory, and the test surface's own freshness.
pub struct Keys {
    pub key: std::path::PathBuf,
    pub state_dir: std::path::PathBuf,
    pub sender_state: std::path::PathBuf,
}

fn keys_dir(iface: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("benthic-vcan-keys-{iface}-{}", std::process::id()))
}

pub fn keys_for(iface: &str) -> Keys {
    let dir = keys_dir(iface);
    let k = Keys {
        key: dir.join("command.key"),
        state_dir: dir.join("state"),
        sender_state: dir.join("surface.json"),
    };
    if !k.key.exists() {
        std::fs::create_dir_all(&dir).expect("key dir");
        let out = Command::new(BIN)
            .arg("keygen")
            .arg(&k.key)
            .output()
            .expect("benthic keygen runs");
        assert!(
            out.status.success(),
            "benthic keygen: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    k
}

/// `benthic command ACTION` on `iface` with the interface's key, continuing the test surface's
/// freshness (its state file); returns the tool's JSON line.
pub fn send_command(iface: &str, action: &str) -> Value {
    let k = keys_for(iface);
    let out = Command::new(BIN)
        .args(["command", action, "--iface", iface, "--key"])
        .arg(&k.key)
        .arg("--state")
        .arg(&k.sender_state)
        .output()
        .expect("benthic command runs");
    assert!(
        out.status.success(),
        "benthic command {action}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON line")
}

/// `run`'s flags for the interface's key and state directory.
pub fn key_args(iface: &str) -> Vec<String> {
    let k = keys_for(iface);
    vec![
        "--command-key".into(),
        k.key.display().to_string(),
        "--state-dir".into(),
        k.state_dir.display().to_string(),
    ]
}

/// Sends frames from the test, as the surface (or a misbehaving node) would: commands signed
/// with the interface's key, freshness kept in its own state file (never reused).
pub struct Surface {
    sock: CanSocket,
    codec: Codec,
    signer: std::cell::RefCell<benthic::auth::Signer>,
}

impl Surface {
    pub fn open(iface: &str) -> Self {
        let k = keys_for(iface);
        let ring = benthic::auth::load_key_ring(&k.key).expect("key file");
        let mut st = benthic::auth::load_state(&k.sender_state)
            .expect("surface state")
            .unwrap_or_default();
        let next = st.ceiling + 1;
        st.ceiling += 100_000;
        benthic::auth::save_state(&k.sender_state, &st).expect("surface state saved");
        Self {
            sock: CanSocket::open(iface).expect("surface socket"),
            codec: codec(),
            signer: std::cell::RefCell::new(benthic::auth::Signer::new(ring.current, next)),
        }
    }

    pub fn raw(&self, f: &RawFrame) -> SystemTime {
        let cf = to_can_frame(f).expect("standard id");
        self.sock.write_frame(&cf).expect("sent");
        SystemTime::now()
    }

    /// An authentic command (the next freshness value, signed).
    pub fn command(&self, req: ModeRequest, estop: bool, clear: bool) -> RawFrame {
        self.codec
            .sign_command(req, estop, clear, &mut self.signer.borrow_mut())
            .expect("encodes")
    }

    /// A forged command: the next freshness value and a MAC not made with the key.
    pub fn forged(&self, req: ModeRequest, estop: bool, clear: bool) -> RawFrame {
        let f = self.signer.borrow().next_freshness();
        self.codec
            .encode_command(&SurfaceCommand {
                mode_request: req,
                estop,
                clear_estop: clear,
                freshness_low: (f & benthic::auth::FRESHNESS_MASK) as u32,
                mac: 0x0bad_c0de,
            })
            .expect("encodes")
    }
}

pub fn wall(a: SystemTime, b: SystemTime) -> Duration {
    b.duration_since(a).unwrap_or(Duration::ZERO)
}

/// Whether the supervisor (`r`, its JSON) or the vehicle node (`v`) woke up later than
/// A safety file with 1 s sensor timeouts, for tests that are not about them: the UML guest has
/// one CPU shared by both processes and stalls of tens of ms (wall), which at `--time-scale K`
/// become K times as long on the processes' clocks.
pub fn relaxed_safety() -> String {
    let p = std::env::temp_dir().join(format!("benthic-vcan-safety-{}.toml", std::process::id()));
    std::fs::write(
        &p,
        "start = \"auto\"\nencoder_timeout_s = 1.0\nins_timeout_s = 1.0\n",
    )
    .expect("temp file");
    p.display().to_string()
}

/// Sends `req` as the surface does (every 100 ms) until `pred` holds for a frame at index
/// `from` or later; returns its index.
pub fn command_until(
    surface: &Surface,
    sniff: &Sniffer,
    req: ModeRequest,
    what: &str,
    from: usize,
    timeout: Duration,
    pred: impl Fn(&Seen) -> bool,
) -> usize {
    let t0 = Instant::now();
    // each frame is looked at once: decoding them all again every 100 ms would slow the loop
    let mut scanned = from;
    loop {
        surface.raw(&surface.command(req, false, false));
        let hit = sniff.scan(|v| {
            let start = scanned.min(v.len());
            scanned = v.len();
            v[start..].iter().position(&pred).map(|i| start + i)
        });
        if let Some(i) = hit {
            return i;
        }
        assert!(
            t0.elapsed() < timeout,
            "{what}: not seen within {timeout:?} of sending {req:?}; the bus's last frames:\n{}",
            sniff.describe_tail(24)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `run` on the 10 Hz Case 1 at `k`× with auto-start, and the vehicle beside it.
pub fn loop_10hz(
    iface: &str,
    k: &str,
    safety: Option<&str>,
    extra_vehicle: &[&str],
) -> (Proc, Proc) {
    let mut v = args(&[
        "vehicle-sim",
        "--iface",
        iface,
        "--scenario",
        CASE1_10HZ,
        "--time-scale",
        k,
        "--max-duration-s",
        "200",
    ]);
    v.extend(args(extra_vehicle));
    let vehicle = Proc::spawn("vehicle-sim", &v);
    std::thread::sleep(Duration::from_millis(200));
    (run_10hz(iface, k, safety), vehicle)
}

/// `run` as [`loop_10hz`] starts it (with the interface's command key), e.g. to restart it.
pub fn run_10hz(iface: &str, k: &str, safety: Option<&str>) -> Proc {
    let mut r = args(&[
        "run",
        "--iface",
        iface,
        "--scenario",
        CASE1_10HZ,
        "--time-scale",
        k,
        "--auto-start",
        "--max-duration-s",
        "200",
    ]);
    r.extend(key_args(iface));
    if let Some(f) = safety {
        r.extend(args(&["--safety", f]));
    }
    Proc::spawn("run", &r)
}

/// Whether the vehicle node (the plant and its sensors, standing for the vehicle's own
/// computers) was held back longer than the supervisor's encoder time-out while the supervisor
/// itself was not: then the drive's watchdog, the encoder time-out and the deviation that follow
/// are the test machine's, not benthic's. A supervisor busy for that long would show it in its
/// own ticks (one loop: a tick waits for whatever the loop does), so its worst tick must be
/// under half the node's delay for the machine to take the blame.
/// The vehicle node's worst wake-up lateness (ms) among those due between `from` and `to`
/// (wall clock), from its summary's list of wake-ups 50 ms or more late; 0 when none.
pub fn vehicle_late_between(v: &Value, from: SystemTime, to: SystemTime) -> f64 {
    let secs = |t: SystemTime| {
        t.duration_since(SystemTime::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64())
    };
    let (a, b) = (secs(from), secs(to));
    v["wake"]["late"]
        .as_array()
        .map(|l| {
            l.iter()
                .filter_map(|e| Some((e[0].as_f64()?, e[1].as_f64()?)))
                .filter(|&(due, ms)| due + ms / 1e3 >= a && due <= b)
                .map(|(_, ms)| ms)
                .fold(0.0, f64::max)
        })
        .unwrap_or(0.0)
}

pub struct HeldBack {
    vehicle_ms: f64,
    supervisor_ms: Option<f64>,
    timeout_ms: f64,
}

impl HeldBack {
    /// From vehicle-sim's summary `v`, the supervisor's `r` (if it gave one) and the
    /// encoder time-out in wall ms.
    pub fn judge(v: &Value, r: Option<&Value>, timeout_wall_ms: f64) -> Self {
        Self {
            vehicle_ms: v["wake"]["max_ms"].as_f64().unwrap_or(0.0),
            supervisor_ms: r
                .and_then(|r| r["worst_tick"]["late_us"].as_f64())
                .map(|us| us / 1e3),
            timeout_ms: timeout_wall_ms,
        }
    }

    pub fn held(&self) -> bool {
        self.vehicle_ms >= self.timeout_ms
            && self.supervisor_ms.unwrap_or(0.0) < self.vehicle_ms / 2.0
    }

    /// Re-raises a failure: as a machine stall when the vehicle node was held back.
    pub fn or_resume<T>(&self, p: Box<dyn std::any::Any + Send>) -> T {
        if self.held() {
            panic!(
                "{}: the vehicle node woke {:.0} ms late at worst (the encoder time-out is {} ms of wall time), the supervisor's worst tick {:?} ms; failure: {}",
                crate::stall::STALLED,
                self.vehicle_ms,
                self.timeout_ms,
                self.supervisor_ms,
                crate::stall::panic_text(&*p)
            );
        }
        eprintln!(
            "the vehicle node woke {:.0} ms late at worst, the supervisor's worst tick {:?} ms: not a held-back vehicle",
            self.vehicle_ms, self.supervisor_ms
        );
        std::panic::resume_unwind(p)
    }

    /// Runs `checks` (assertions on the vehicle's figures), judging a failure so.
    pub fn check(&self, checks: impl FnOnce()) {
        if let Err(p) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(checks)) {
            self.or_resume::<()>(p);
        }
    }
}
