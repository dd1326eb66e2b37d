//! The service hooks in the loop, over the fake bus on paused tokio time: READY only once
//! sensors are complete, WATCHDOG pings from the tick, STOPPING after the last zero setpoint,
//! reloads between ticks without a missed tick.
use super::*;
use crate::config::reload::{Change, ReloadOutcome, ReloadPlan, Tunables};
use crate::correction::Calibration;
use crate::node::clock::Clock;
use crate::node::mission::{Mission, StartMode};
use crate::node::vehicle::{VehicleConfig, VehicleSim};
use crate::runtime::link::{Link, LinkConfig};
use crate::runtime::socket::{FakeBusHandle, FakeOpener};
use crate::runtime::supervise::{RunConfig, supervise_with};
use crate::runtime::wall_clock::ScaledClock;
use crate::safety::SafetyConfig;
use crate::scenario::Scenario;
use crate::supervisor::ControllerChoice;
use crate::wire::dbc::Codec;
use crate::wire::frame::Decoded;
use std::cell::RefCell;
use std::rc::Rc;

/// Notices with the (paused) tokio time they were sent at.
#[derive(Clone, Default)]
struct Shared(Rc<RefCell<Vec<(Duration, Notice)>>>);

struct TestNotifier(Shared, Instant);

impl Notifier for TestNotifier {
    fn send(&mut self, notices: &[Notice]) {
        let t = self.1.elapsed();
        self.0
            .0
            .borrow_mut()
            .extend(notices.iter().map(|n| (t, n.clone())));
    }
}

fn mission() -> Mission {
    let mut s = Scenario::builtin("case1").expect("builtin");
    s.mpc.np = 20;
    s.mpc.nc = 10;
    Mission::new(s, Some(Duration::from_millis(100)), StartMode::Flying).expect("mission")
}

fn core(m: &Mission) -> RuntimeCore {
    let sup = m
        .supervisor(
            ControllerChoice::MpcKf,
            true,
            &Calibration::paper_2024(),
            &SafetyConfig::unattended(),
            1.0,
        )
        .expect("supervisor");
    RuntimeCore::new(Codec::embedded().expect("codec"), sup)
}

/// The vehicle node on the fake bus, silent until `start`, then every 10 ms.
async fn vehicle(
    h: FakeBusHandle,
    m: Mission,
    clock: ScaledClock,
    start: Duration,
    until: Duration,
) {
    let launch = m.launch_setpoints(&Calibration::paper_2024(), true);
    let mut sim = VehicleSim::new(
        Codec::embedded().expect("codec"),
        m,
        launch,
        VehicleConfig::default(),
    )
    .expect("sim");
    tokio::time::sleep(start).await;
    let mut out = Vec::new();
    let mut ticker = tokio::time::interval(Duration::from_millis(10));
    loop {
        ticker.tick().await;
        let now = clock.now();
        if now >= until {
            break;
        }
        for f in h.take_sent() {
            sim.on_frame(&f, now, &mut out);
        }
        sim.advance(now, &mut out);
        for f in out.drain(..) {
            h.inject(f);
        }
    }
}

#[tokio::test(flavor = "current_thread", start_paused = true)]
async fn ready_after_sensors_pings_from_the_tick_and_stopping_after_the_zero_setpoint() {
    let m = mission();
    let mut c = core(&m);
    let (opener, h) = FakeOpener::new();
    let mut link = Link::new(opener, LinkConfig::default());
    let clock = ScaledClock::new(1.0);
    let cfg = RunConfig {
        max_duration: Some(Duration::from_secs(4)),
        ..RunConfig::default()
    };
    let seen = Shared::default();
    let mut svc = Service::new(
        Box::new(TestNotifier(seen.clone(), Instant::now())),
        Lifecycle::new("test", Some(Duration::from_millis(1000))),
    );
    // Sensors only from 1.5 s on.
    let sensors_from = Duration::from_millis(1500);
    let mut rec = crate::record::NoRecorder;
    let (s, ()) = tokio::join!(
        supervise_with(
            &mut c,
            &mut link,
            &clock,
            &cfg,
            std::future::pending(),
            &mut svc,
            &mut rec,
        ),
        vehicle(h.clone(), m, clock, sensors_from, Duration::from_secs(4))
    );
    let seen = seen.0.borrow();
    let ready: Vec<Duration> = seen
        .iter()
        .filter(|(_, n)| *n == Notice::Ready)
        .map(|(t, _)| *t)
        .collect();
    assert_eq!(ready.len(), 1, "{seen:?}");
    assert!(
        ready[0] >= sensors_from,
        "READY at {:?}, before the first sensor frame",
        ready[0]
    );
    assert!(
        ready[0] <= sensors_from + Duration::from_millis(1100),
        "READY late: {:?}",
        ready[0]
    );
    let pings: Vec<Duration> = seen
        .iter()
        .filter(|(_, n)| *n == Notice::Watchdog)
        .map(|(t, _)| *t)
        .collect();
    // 1 s WATCHDOG_USEC: a ping every 500 ms from the first tick, READY or not.
    assert_eq!(pings.len(), 8, "{pings:?}");
    for w in pings.windows(2) {
        assert_eq!(w[1] - w[0], Duration::from_millis(500));
    }
    assert_eq!(s.service.watchdog_pings, 8);
    assert_eq!(seen.last().map(|(_, n)| n), Some(&Notice::Stopping));
    // The stop frame went out before STOPPING: the last frame on the bus is a disabled zero.
    let codec = Codec::embedded().expect("codec");
    let last = h.take_sent().into_iter().last().expect("frames");
    match codec.decode(&last, Duration::ZERO) {
        Ok(Decoded::Setpoint(sp)) => {
            assert!(!sp.enable && sp.left_rad_s == 0.0 && sp.right_rad_s == 0.0)
        }
        other => panic!("{other:?}"),
    }
    assert!(
        seen.iter()
            .any(|(_, n)| matches!(n, Notice::Status(t) if t.starts_with("test: tracking")))
    );
}

/// A reload source that plays a list of outcomes.
struct Scripted {
    outcomes: Vec<ReloadOutcome>,
    commits: Rc<RefCell<u32>>,
}

impl Reload for Scripted {
    fn check(&mut self) -> ReloadOutcome {
        if self.outcomes.is_empty() {
            ReloadOutcome::Plan(ReloadPlan::Unchanged)
        } else {
            self.outcomes.remove(0)
        }
    }
    fn commit(&mut self) {
        *self.commits.borrow_mut() += 1;
    }
}

#[tokio::test(flavor = "current_thread", start_paused = true)]
async fn reloads_apply_between_ticks_without_a_missed_tick_and_bad_ones_change_nothing() {
    let m = mission();
    let mut c = core(&m);
    let before = Tunables {
        mpc: c.supervisor().config().mpc.clone(),
        estimator: c.supervisor().config().estimator,
        safety: SafetyConfig::unattended(),
    };
    let mut good = before.clone();
    good.mpc.q = [30.0, 30.0, 5.0];
    let mut bad = good.clone();
    bad.mpc.q = [99.0, 99.0, 5.0];
    bad.safety.command_max_age_s = 0.01; // below the 0.1 s period: the supervisor refuses it
    let apply = |t: &Tunables| {
        ReloadOutcome::Plan(ReloadPlan::Apply {
            changes: vec![Change {
                field: "controller.mpc.q".into(),
                old: serde_json::json!(before.mpc.q),
                new: serde_json::json!(t.mpc.q),
            }],
            tunables: Box::new(t.clone()),
        })
    };
    let commits = Rc::new(RefCell::new(0));
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    let mut svc = Service::none().with_reload(
        Some(Box::new(Scripted {
            outcomes: vec![
                apply(&good),
                apply(&bad),
                ReloadOutcome::Plan(ReloadPlan::Refused {
                    structural: vec![],
                    tunable: vec![],
                }),
            ],
            commits: commits.clone(),
        })),
        ReloadTrigger::Channel(rx),
        Some(before.clone()),
    );
    let (opener, h) = FakeOpener::new();
    let mut link = Link::new(opener, LinkConfig::default());
    let clock = ScaledClock::new(1.0);
    let cfg = RunConfig {
        max_duration: Some(Duration::from_millis(5995)),
        ..RunConfig::default()
    };
    let requests = async {
        tokio::time::sleep(Duration::from_millis(2050)).await;
        for _ in 0..3 {
            tx.send(()).expect("loop alive");
            tokio::time::sleep(Duration::from_millis(1000)).await;
        }
    };
    let mut rec = crate::record::NoRecorder;
    let (s, (), ()) = tokio::join!(
        supervise_with(
            &mut c,
            &mut link,
            &clock,
            &cfg,
            std::future::pending(),
            &mut svc,
            &mut rec,
        ),
        vehicle(h, m, clock, Duration::ZERO, Duration::from_secs(6)),
        requests
    );
    assert_eq!(
        s.ticks, 60,
        "t = 0, 0.1, …, 5.9 s: no tick lost to the reloads"
    );
    assert_eq!((s.deadline.missed_ticks, s.deadline.overruns), (0, 0));
    assert_eq!(s.service.reloads.requests, 3);
    assert_eq!(
        (
            s.service.reloads.applied,
            s.service.reloads.invalid,
            s.service.reloads.refused
        ),
        (1, 1, 1)
    );
    assert_eq!(*commits.borrow(), 1, "only the valid reload is committed");
    assert_eq!(
        c.supervisor().config().mpc.q,
        [30.0, 30.0, 5.0],
        "the good weights, not the bad ones"
    );
    assert_eq!(s.service.tunables.map(|t| t.mpc.q), Some([30.0, 30.0, 5.0]));
    assert_eq!(s.final_mode, crate::safety::Mode::Tracking);
}
