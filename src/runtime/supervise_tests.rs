//! The async loop of `benthic run` over the fake bus, closed around the vehicle node, on paused
//! (virtual) tokio time: deterministic, and as fast as the CPU allows.
use super::*;
use crate::auth::{CommandKey, KeyRing, Signer, Verifier};
use crate::correction::Calibration;
use crate::node::mission::{Mission, StartMode};
use crate::node::vehicle::{VehicleConfig, VehicleSim};
use crate::record::Observer;
use crate::runtime::socket::{FakeBusHandle, FakeOpener};
use crate::safety::SafetyConfig;
use crate::scenario::Scenario;
use crate::supervisor::ControllerChoice;
use crate::wire::dbc::Codec;
use crate::wire::frame::{Decoded, MotorSetpoint};
use crate::wire::values::ModeRequest;

fn mission(period: Option<Duration>) -> Mission {
    let mut s = Scenario::builtin("case1").expect("builtin");
    if period.is_some() {
        s.mpc.np = 20;
        s.mpc.nc = 10;
    }
    Mission::new(s, period, StartMode::Flying).expect("mission")
}

fn surface_key() -> CommandKey {
    CommandKey::from_bytes(*b"benthic-loop-key")
}

fn core(m: &Mission) -> RuntimeCore {
    let ring = KeyRing {
        current: surface_key(),
        previous: None,
    };
    let sup = m
        .supervisor(
            ControllerChoice::MpcKf,
            true,
            &Calibration::paper_2024(),
            &SafetyConfig::unattended(),
            1.0,
        )
        .expect("supervisor")
        .with_command_auth(Verifier::new(ring, 0), 0x010);
    RuntimeCore::new(Codec::embedded().expect("codec"), sup)
}

fn vehicle(m: Mission, cfg: VehicleConfig) -> VehicleSim {
    let launch = m.launch_setpoints(&Calibration::paper_2024(), true);
    VehicleSim::new(Codec::embedded().expect("codec"), m, launch, cfg).expect("sim")
}

/// What the simulated vehicle saw.
struct Seen {
    sim: VehicleSim,
    /// (clock time, setpoint) of every setpoint frame.
    setpoints: Vec<(Duration, MotorSetpoint)>,
}

/// Scripted events for the vehicle task.
#[derive(Default)]
struct Script {
    down: Option<(Duration, Duration)>,
    /// (when, mode request), signed with the surface key as they are sent.
    commands: Vec<(Duration, ModeRequest)>,
    until: Duration,
}

/// The vehicle side of the fake bus: every 10 ms it takes what the runtime sent, advances the
/// truth model and injects the sensor frames.
async fn drive(
    h: FakeBusHandle,
    mut sim: VehicleSim,
    clock: ScaledClock,
    mut script: Script,
) -> Seen {
    let mut out = Vec::new();
    let mut setpoints = Vec::new();
    let mut ticker = tokio::time::interval(Duration::from_millis(10));
    let mut up = true;
    let mut signer = Signer::new(surface_key(), 1);
    loop {
        ticker.tick().await;
        let now = clock.now();
        if now >= script.until || sim.last_status() == Some(crate::wire::frame::StatusMode::Done) {
            break;
        }
        if let Some((d, u)) = script.down {
            let want = !(now >= d && now < u);
            if want != up {
                h.set_up(want);
                up = want;
            }
        }
        for f in h.take_sent() {
            if let Ok(Decoded::Setpoint(s)) = sim.codec().decode(&f, now) {
                setpoints.push((now, s));
            }
            sim.on_frame(&f, now, &mut out);
        }
        sim.advance(now, &mut out);
        while let Some(&(t, c)) = script.commands.first() {
            if t > now {
                break;
            }
            script.commands.remove(0);
            if let Ok(f) = sim.codec().sign_command(c, false, false, &mut signer) {
                out.push(f);
            }
        }
        for f in out.drain(..) {
            if up {
                h.inject(f);
            }
        }
    }
    Seen { sim, setpoints }
}

#[tokio::test(flavor = "current_thread", start_paused = true)]
async fn idle_bus_still_gets_a_disabled_setpoint_and_a_status_every_tick() {
    let m = mission(Some(Duration::from_millis(100)));
    let mut c = core(&m);
    let (opener, h) = FakeOpener::new();
    let mut link = Link::new(opener, LinkConfig::default());
    let clock = ScaledClock::new(1.0);
    let cfg = RunConfig {
        max_duration: Some(Duration::from_millis(995)),
        ..RunConfig::default()
    };
    let s = supervise(&mut c, &mut link, &clock, &cfg, std::future::pending()).await;
    assert_eq!(s.ended_by, EndCause::MaxDuration);
    assert_eq!(s.ticks, 10, "t = 0, 0.1, ..., 0.9 s");
    let sent = h.take_sent();
    assert_eq!(
        sent.len(),
        21,
        "setpoint + status per tick, then the shutdown's disabled zero"
    );
    let codec = Codec::embedded().expect("codec");
    match codec.decode(&sent[20], Duration::ZERO) {
        Ok(Decoded::Setpoint(sp)) => {
            assert!(!sp.enable && sp.left_rad_s == 0.0 && sp.counter == 10)
        }
        other => panic!("shutdown setpoint: {other:?}"),
    }
    for pair in sent[..20].chunks(2) {
        match codec.decode(&pair[0], Duration::ZERO) {
            Ok(Decoded::Setpoint(sp)) => assert!(!sp.enable && sp.left_rad_s == 0.0),
            other => panic!("setpoint first: {other:?}"),
        }
        assert!(matches!(
            codec.decode(&pair[1], Duration::ZERO),
            Ok(Decoded::Status(_))
        ));
    }
    assert_eq!(s.final_mode, Mode::Standby);
    assert_eq!(s.deadline.overruns, 0);
}

#[tokio::test(flavor = "current_thread", start_paused = true)]
async fn case1_closed_loop_over_the_fake_bus_completes_in_the_corridor() {
    let m = mission(None);
    let mut c = core(&m);
    let (opener, h) = FakeOpener::new();
    let mut link = Link::new(opener, LinkConfig::default());
    let clock = ScaledClock::new(1.0);
    let cfg = RunConfig {
        exit_on_done: true,
        max_duration: Some(Duration::from_secs(120)),
        ..RunConfig::default()
    };
    let script = Script {
        until: Duration::from_secs(120),
        ..Script::default()
    };
    let sim = vehicle(m, VehicleConfig::default());
    let (s, seen) = tokio::join!(
        supervise(&mut c, &mut link, &clock, &cfg, std::future::pending()),
        drive(h, sim, clock, script)
    );
    assert_eq!((s.ended_by, s.final_mode), (EndCause::Done, Mode::Done));
    let t = seen.sim.tracking();
    eprintln!("fake-bus case1: max {:.3} m, rms {:.3} m", t.max_m, t.rms_m);
    assert_eq!(seen.sim.deviations().len(), 100);
    assert!(t.max_m <= 0.6, "{t:?}");
    assert!(s.latency.encoder_to_setpoint.n >= 100);
    assert_eq!((s.link.opens, s.link.downs), (1, 0));
    assert_eq!(s.core.rejected + s.core.unknown_id, 0);
}

#[tokio::test(flavor = "current_thread", start_paused = true)]
async fn encoder_silence_zeroes_setpoints_within_two_periods_of_the_timeout() {
    let m = mission(Some(Duration::from_millis(100)));
    let mut c = core(&m);
    let (opener, h) = FakeOpener::new();
    let mut link = Link::new(opener, LinkConfig::default());
    let clock = ScaledClock::new(1.0);
    let cfg = RunConfig {
        max_duration: Some(Duration::from_secs(4)),
        ..RunConfig::default()
    };
    let silence = Duration::from_secs(2);
    let sim = vehicle(
        m,
        VehicleConfig {
            silence_encoders_after: Some(silence),
            ..VehicleConfig::default()
        },
    );
    let script = Script {
        until: Duration::from_secs(4),
        ..Script::default()
    };
    let (s, seen) = tokio::join!(
        supervise(&mut c, &mut link, &clock, &cfg, std::future::pending()),
        drive(h, sim, clock, script)
    );
    let launched = seen.sim.launched_at().expect("launched");
    // The last encoder frame left at launch + 1.98 s.
    let last_encoder = launched + silence - Duration::from_millis(20);
    let first_zero = seen
        .setpoints
        .iter()
        .find(|(t, sp)| *t > last_encoder && sp.left_rad_s == 0.0 && sp.right_rad_s == 0.0)
        .map(|(t, _)| *t)
        .expect("a zero setpoint");
    let timeout = Duration::from_millis(200);
    let reaction = first_zero - (last_encoder + timeout);
    eprintln!("encoder silence: zero setpoint {reaction:?} after the 200 ms timeout");
    // Two periods, plus the vehicle task's 10 ms polling.
    assert!(reaction <= Duration::from_millis(210), "{reaction:?}");
    assert_eq!(s.stop_reason, Some(StopReason::EncoderTimeout));
    assert_eq!(s.final_mode, Mode::Fault);
}

#[tokio::test(flavor = "current_thread", start_paused = true)]
async fn interface_down_and_up_reconnects_and_tracking_resumes_on_command() {
    let m = mission(Some(Duration::from_millis(100)));
    let mut c = core(&m);
    let (opener, h) = FakeOpener::new();
    let mut link = Link::new(opener, LinkConfig::default());
    let clock = ScaledClock::new(1.0);
    let cfg = RunConfig {
        max_duration: Some(Duration::from_secs(6)),
        ..RunConfig::default()
    };
    let secs = Duration::from_secs_f64;
    let script = Script {
        down: Some((secs(2.0), secs(2.5))),
        commands: vec![
            (secs(3.5), ModeRequest::Standby),
            (secs(3.6), ModeRequest::Track),
        ],
        until: secs(6.0),
    };
    let sim = vehicle(m, VehicleConfig::default());
    let (s, seen) = tokio::join!(
        supervise(&mut c, &mut link, &clock, &cfg, std::future::pending()),
        drive(h, sim, clock, script)
    );
    assert_eq!((s.link.downs, s.link.opens), (1, 2), "{:?}", s.link);
    let after_up = seen
        .setpoints
        .iter()
        .filter(|(t, _)| *t > secs(2.5) && *t < secs(3.5))
        .count();
    assert!(
        after_up >= 8,
        "setpoints resumed after the link came back: {after_up}"
    );
    assert!(
        s.mode_ticks.get("fault").copied().unwrap_or(0) > 5,
        "{:?}",
        s.mode_ticks
    );
    assert_eq!(s.final_mode, Mode::Tracking, "resumed");
    let resumed = seen
        .setpoints
        .iter()
        .filter(|(t, sp)| *t > secs(3.7) && sp.enable)
        .count();
    assert!(resumed >= 15, "{resumed}");
}

/// What a recorder was told, in order.
#[derive(Default)]
struct Calls {
    tx: Vec<(Duration, u16)>,
    dropped: Vec<(Duration, u16, crate::runtime::link::TxOutcome)>,
    link: Vec<(Duration, LinkEvent)>,
}

impl Observer for Calls {
    fn rx(&mut self, _: &crate::wire::frame::RawFrame, _: Duration) {}
    fn tx(&mut self, f: &crate::wire::frame::RawFrame, at: Duration) {
        self.tx.push((at, f.id));
    }
    fn tx_dropped(
        &mut self,
        f: &crate::wire::frame::RawFrame,
        at: Duration,
        o: crate::runtime::link::TxOutcome,
    ) {
        self.dropped.push((at, f.id, o));
    }
    fn link(&mut self, at: Duration, e: &LinkEvent) {
        self.link.push((at, *e));
    }
    fn tick(
        &mut self,
        _: Duration,
        _: &crate::node::core::Tick,
        _: &crate::supervisor::Supervisor,
    ) {
    }
}

impl Recorder for Calls {
    fn finish(&mut self) -> Result<crate::record::RecordSummary, crate::record::RecordError> {
        Ok(crate::record::RecordSummary::default())
    }
}

#[tokio::test(flavor = "current_thread", start_paused = true)]
async fn frames_sent_while_the_link_is_down_are_recorded_as_dropped_with_the_link_events() {
    use crate::runtime::link::TxOutcome;
    let m = mission(Some(Duration::from_millis(100)));
    let mut c = core(&m);
    let (opener, h) = FakeOpener::new();
    let mut link = Link::new(opener, LinkConfig::default());
    let clock = ScaledClock::new(1.0);
    let cfg = RunConfig {
        max_duration: Some(Duration::from_secs(4)),
        ..RunConfig::default()
    };
    let secs = Duration::from_secs_f64;
    let script = Script {
        down: Some((secs(2.0), secs(2.5))),
        commands: Vec::new(),
        until: secs(4.0),
    };
    let sim = vehicle(m, VehicleConfig::default());
    let mut rec = Calls::default();
    let mut svc = Service::none();
    let (s, _) = tokio::join!(
        supervise_with(
            &mut c,
            &mut link,
            &clock,
            &cfg,
            std::future::pending(),
            &mut svc,
            &mut rec,
        ),
        drive(h, sim, clock, script)
    );
    let l = s.link;
    // Every frame the loop handed to the link is recorded once, sent or dropped, and the
    // dropped ones are exactly the link's count.
    assert_eq!(rec.dropped.len() as u64, l.tx_dropped_link_down, "{l:?}");
    assert!(l.tx_dropped_link_down >= 4, "{l:?}");
    // The shutdown's disabled zero setpoint is sent but recorded as an event, not a tick's frame.
    assert_eq!(rec.tx.len() as u64 + 1, l.tx_frames + l.tx_queued, "{l:?}");
    assert!(
        rec.dropped
            .iter()
            .all(|(t, _, o)| *o == TxOutcome::DroppedLinkDown
                && *t >= secs(2.0)
                && *t <= secs(2.8))
    );
    let downs: Vec<_> = rec
        .link
        .iter()
        .filter(|(_, e)| *e == LinkEvent::Down)
        .collect();
    let ups: Vec<_> = rec
        .link
        .iter()
        .filter(|(_, e)| *e == LinkEvent::Up)
        .collect();
    assert_eq!((downs.len(), ups.len()), (1, 1), "{:?}", rec.link);
    assert!(downs[0].0 < ups[0].0);
    // No frame recorded as sent while the link was down.
    assert!(
        !rec.tx.iter().any(|(t, _)| *t > downs[0].0 && *t < ups[0].0),
        "a frame recorded as sent while the link was down"
    );
}
