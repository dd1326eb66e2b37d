//! A supervisor killed mid-route and restarted, in memory on virtual time: the vehicle node runs
//! on alone (its drive stops on its own watchdog), a new core takes up the saved mission, the
//! surface sends `Resume`, and the truth is measured against the planned route. The vcan test
//! `restart` does the same with real processes and SIGKILL; this one is deterministic and fast
//! enough to look at every kill.
use crate::auth::{CommandKey, KeyRing, Signer, Verifier};
use crate::correction::Calibration;
use crate::model::Pose;
use crate::node::core::RuntimeCore;
use crate::node::inproc::InProcLoop;
use crate::node::mission::{Mission, StartMode};
use crate::node::observe::NoObserver;
use crate::node::vehicle::{VehicleConfig, VehicleSim};
use crate::route::join::nearest_point_in;
use crate::safety::{Mode, SafetyConfig, StartPolicy, StopReason};
use crate::scenario::Scenario;
use crate::supervisor::ControllerChoice;
use crate::supervisor::resume::{MissionSnapshot, SavedMission};
use crate::wire::dbc::Codec;
use crate::wire::frame::{Decoded, MissionProgress, ResumeState};
use crate::wire::values::ModeRequest;
use std::time::Duration;

const CASE1_10HZ: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/case1-10hz.toml");
/// Route driven after a resume that counts as rejoining (m), as in the vcan test.
const REJOIN_M: f64 = 5.0;

fn key() -> CommandKey {
    CommandKey::from_bytes(*b"benthic-restart!")
}

fn mission() -> Mission {
    let text = std::fs::read_to_string(CASE1_10HZ).expect("scenario file");
    let s = Scenario::from_toml_str(&text, CASE1_10HZ).expect("scenario");
    Mission::new(s, None, StartMode::Flying).expect("mission")
}

/// The safety table of the vcan restart test.
fn safety() -> SafetyConfig {
    SafetyConfig {
        start: StartPolicy::Auto,
        encoder_timeout_s: 1.0,
        ins_timeout_s: 1.0,
        link_timeout_s: 0.0,
        drive_ack_timeout_s: 5.0,
        ..SafetyConfig::default()
    }
}

/// A core as `benthic run` builds it with a state directory holding `saved`; commands verified
/// above freshness `above`.
fn core(m: &Mission, saved: Option<MissionSnapshot>, above: u64) -> RuntimeCore {
    let cal = Calibration::paper_2024();
    let s = &m.scenario;
    let ring = KeyRing {
        current: key(),
        previous: None,
    };
    let sup = m
        .supervisor(ControllerChoice::MpcKf, true, &cal, &safety(), 1.0)
        .expect("supervisor")
        .with_mission(
            m.route_id(&cal),
            s.path.clone(),
            s.speed_mps,
            saved.map(SavedMission::Snapshot),
        )
        .with_command_auth(Verifier::new(ring, above), 0x010);
    RuntimeCore::new(Codec::embedded().expect("codec"), sup)
}

/// The vehicle node as a separate process would be: waiting for the first enabled setpoint.
fn vehicle(m: &Mission) -> VehicleSim {
    let launch = m.launch_setpoints(&Calibration::paper_2024(), true);
    VehicleSim::new(
        Codec::embedded().expect("codec"),
        m.clone(),
        launch,
        VehicleConfig::default(),
    )
    .expect("sim")
}

struct Figures {
    /// Largest distance of the truth from the route outside the rejoining windows (m).
    tracking_max_m: f64,
    tracking_worst_at_m: f64,
    rejoin_max_m: f64,
    /// Per resume: the largest distance while rejoining.
    rejoin_each_m: Vec<f64>,
    back_m: f64,
    end_m: f64,
    resumed_from: Vec<f64>,
    stop_reason: Option<StopReason>,
}

/// Drives case 1 at 10 Hz, killing the supervisor when its progress passes each of `kills` (m),
/// keeping it down for `down`, and resuming each time.
fn restarted_run(kills: &[f64], down: Duration) -> Figures {
    let m = mission();
    let route = m.scenario.path.clone();
    let mut lp = InProcLoop::new(core(&m, None, 0), vehicle(&m));
    let mut signer = Signer::new(key(), 1);
    let mut track: Vec<Pose> = Vec::new();
    let mut resumed_from = Vec::new();
    let record = |lp: &InProcLoop, track: &mut Vec<Pose>| {
        if lp.sim().moving() {
            track.push(lp.sim().plant().state().pose);
        }
    };
    let limit = Duration::from_secs(400);
    let mut next = 0;
    while !lp.finished() && lp.now() < limit {
        let progress = lp.core().supervisor().route_progress_m().unwrap_or(0.0);
        if next < kills.len() && progress >= kills[next] {
            let snap = lp
                .core()
                .supervisor()
                .mission_snapshot(lp.now())
                .expect("mission kept");
            resumed_from.push(snap.progress_m);
            lp.kill_core();
            let until = lp.now() + down;
            while lp.now() < until {
                lp.step(&mut NoObserver);
                record(&lp, &mut track);
            }
            let above = signer.next_freshness() - 1;
            lp.restart_core(core(&m, Some(snap), above));
            // The surface answers the waiting supervisor with Resume until it tracks.
            let deadline = lp.now() + Duration::from_secs(20);
            loop {
                let f = lp
                    .core()
                    .codec()
                    .sign_command(ModeRequest::Resume, false, false, &mut signer)
                    .expect("encodes");
                lp.inject(&[f]);
                let mut tracking = false;
                for _ in 0..10 {
                    if let Some(t) = lp.step_tick(&mut NoObserver) {
                        tracking |= t.out.mode == Mode::Tracking;
                    }
                    record(&lp, &mut track);
                }
                if tracking {
                    break;
                }
                assert!(lp.now() < deadline, "kill {next}: no Tracking after Resume");
            }
            next += 1;
        }
        lp.step(&mut NoObserver);
        record(&lp, &mut track);
    }
    assert_eq!(next, kills.len(), "every kill happened");
    let stop_reason = lp.core().supervisor().stop_reason();
    // The truth against the planned route, as the vcan test measures it.
    let rejoining = |si: f64| {
        resumed_from
            .iter()
            .any(|&p| (p - 1.0..=p + REJOIN_M).contains(&si))
    };
    let (mut s, mut back) = (0.0f64, 0.0f64);
    let (mut worst, mut worst_at, mut worst_rejoin) = (0.0f64, 0.0f64, 0.0f64);
    let mut rejoin_each_m = vec![0.0f64; resumed_from.len()];
    for p in &track {
        let (si, d) = nearest_point_in(&route, p, s - 3.0, s + 3.0, 0.02);
        for (k, &r) in resumed_from.iter().enumerate() {
            if (r - 1.0..=r + REJOIN_M).contains(&si) {
                rejoin_each_m[k] = rejoin_each_m[k].max(d);
            }
        }
        back = back.max(s - si);
        s = s.max(si);
        if rejoining(si) {
            worst_rejoin = worst_rejoin.max(d);
        } else if si < route.length_m() - 0.05 && d > worst {
            (worst, worst_at) = (d, si);
        }
    }
    Figures {
        tracking_max_m: worst,
        tracking_worst_at_m: worst_at,
        rejoin_max_m: worst_rejoin,
        rejoin_each_m,
        back_m: back,
        end_m: s,
        resumed_from,
        stop_reason,
    }
}

/// The vcan test's kill moments (its xorshift stream and seed).
fn moments(seed: u64, kills: usize) -> Vec<f64> {
    let mut x = seed.max(1);
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut m: Vec<f64> = Vec::new();
    while m.len() < kills {
        let p = 3.0 + 90.0 * next();
        if m.iter().all(|q| (q - p).abs() >= 4.0) {
            m.push(p);
        }
    }
    m.sort_by(f64::total_cmp);
    m
}

#[test]
fn ten_kills_each_resumed_stay_near_the_route_and_never_go_back() {
    let kills = moments(20_261_221, 10);
    let f = restarted_run(&kills, Duration::from_secs(5));
    eprintln!(
        "in-memory restart x{}: resumed from {:?} m; within {:.3} m of the route after rejoining (worst at {:.1} m), {:.3} m while rejoining, {:.3} m back, end {:.2} m",
        kills.len(),
        f.resumed_from
            .iter()
            .map(|p| format!("{p:.1}"))
            .collect::<Vec<_>>(),
        f.tracking_max_m,
        f.tracking_worst_at_m,
        f.rejoin_max_m,
        f.back_m,
        f.end_m,
    );
    eprintln!(
        "in-memory restart: largest distance while rejoining, per resume: {:?} m",
        f.rejoin_each_m
            .iter()
            .map(|d| format!("{d:.3}"))
            .collect::<Vec<_>>()
    );
    assert_eq!(f.stop_reason, Some(StopReason::RouteComplete));
    assert!(f.back_m <= 0.3, "{:.3} m back", f.back_m);
    assert!(f.end_m >= 98.0, "end {:.2}", f.end_m);
    assert!(f.tracking_max_m <= 0.6, "{:.3} m", f.tracking_max_m);
    assert!(f.rejoin_max_m <= 0.6, "{:.3} m", f.rejoin_max_m);
}

#[test]
fn restarts_at_other_moments_add_little_to_the_undisturbed_deviation() {
    let undisturbed = restarted_run(&[], Duration::from_secs(5)).tracking_max_m;
    let mut worst = 0.0f64;
    for seed in 1..=12u64 {
        let f = restarted_run(&moments(seed * 7919, 10), Duration::from_secs(5));
        assert_eq!(
            f.stop_reason,
            Some(StopReason::RouteComplete),
            "seed {seed}"
        );
        assert!(f.back_m <= 0.3, "seed {seed}: {:.3} m back", f.back_m);
        worst = worst.max(f.tracking_max_m).max(f.rejoin_max_m);
    }
    eprintln!(
        "in-memory restarts, 12 seeds x 10 kills: worst {worst:.3} m from the route; {undisturbed:.3} m without a restart"
    );
    // Measured: 0.585-0.604 m worst of 12 against 0.541 m undisturbed.
    assert!(
        worst <= undisturbed + 0.1,
        "{worst:.3} m with restarts, {undisturbed:.3} m without"
    );
}

/// The `MissionProgress` frames of ticks.
fn progress_frames(lp: &InProcLoop, ticks: &[crate::node::core::Tick]) -> Vec<MissionProgress> {
    ticks
        .iter()
        .filter_map(|t| t.progress)
        .map(|f| match lp.core().codec().decode(&f, Duration::ZERO) {
            Ok(Decoded::Progress(p)) => p,
            other => panic!("not a progress frame: {other:?}"),
        })
        .collect()
}

#[test]
fn the_restarted_supervisor_reports_its_resume_point_on_the_bus_until_resumed() {
    let m = mission();
    let mut lp = InProcLoop::new(core(&m, None, 0), vehicle(&m));
    let mut ticks = Vec::new();
    while lp.core().supervisor().route_progress_m().unwrap_or(0.0) < 40.0 {
        ticks.extend(lp.step_tick(&mut NoObserver));
    }
    // Once a second while driving, progress never going back, one lane done by 40 m.
    let sent = progress_frames(&lp, &ticks);
    let secs = ticks.len() as f64 * 0.1;
    assert!(
        (sent.len() as f64 - secs).abs() <= 1.0,
        "{} frames in {secs:.1} s",
        sent.len()
    );
    assert!(sent.windows(2).all(|w| w[1].progress_m >= w[0].progress_m));
    let last = sent.last().expect("frames");
    assert_eq!(
        (last.resume, last.segments_completed),
        (ResumeState::Fresh, 1)
    );
    assert!((last.route_length_m - m.scenario.path.length_m()).abs() <= 0.025);

    let snap = lp
        .core()
        .supervisor()
        .mission_snapshot(lp.now())
        .expect("mission kept");
    lp.kill_core();
    for _ in 0..300 {
        lp.step(&mut NoObserver);
    }
    lp.restart_core(core(&m, Some(snap.clone()), 0));
    let mut waiting = Vec::new();
    while waiting.len() < 50 {
        waiting.extend(lp.step_tick(&mut NoObserver));
    }
    assert!(waiting.iter().all(|t| t.out.mode == Mode::Standby));
    // The first tick reports the resume point, then once a second.
    assert!(waiting[0].progress.is_some());
    let pending = progress_frames(&lp, &waiting);
    assert_eq!(pending.len(), 5, "{pending:?}");
    for p in &pending {
        assert_eq!(p.resume, ResumeState::Pending);
        assert!(
            (p.progress_m - snap.progress_m).abs() <= 0.025,
            "{p:?} vs {snap:?}"
        );
        assert_eq!(p.segments_completed, 1);
    }

    // Resume: the change is on the bus at once, the progress goes on from the saved point.
    let mut signer = Signer::new(key(), 1);
    let f = lp
        .core()
        .codec()
        .sign_command(ModeRequest::Resume, false, false, &mut signer)
        .expect("encodes");
    lp.inject(&[f]);
    let mut after = Vec::new();
    while after.len() < 40 {
        after.extend(lp.step_tick(&mut NoObserver));
    }
    let first = after
        .iter()
        .position(|t| t.out.mode == Mode::Tracking)
        .expect("tracking after Resume");
    let resumed = progress_frames(&lp, &after[first..first + 1]);
    assert_eq!(resumed.len(), 1, "the change is sent on its tick");
    assert_eq!(resumed[0].resume, ResumeState::Resumed);
    let later = progress_frames(&lp, &after[first..]);
    assert!(later.iter().all(|p| p.resume == ResumeState::Resumed));
    assert!(
        later
            .iter()
            .all(|p| p.progress_m >= snap.progress_m - 0.025)
    );
    assert!(later.last().expect("frames").progress_m > snap.progress_m + 1.0);
}

#[test]
fn a_run_that_keeps_no_mission_sends_no_progress_frame() {
    let m = mission();
    let cal = Calibration::paper_2024();
    let sup = m
        .supervisor(ControllerChoice::MpcKf, true, &cal, &safety(), 1.0)
        .expect("supervisor");
    let mut lp = InProcLoop::new(
        RuntimeCore::new(Codec::embedded().expect("codec"), sup),
        vehicle(&m),
    );
    let mut ticks = Vec::new();
    while ticks.len() < 50 {
        ticks.extend(lp.step_tick(&mut NoObserver));
    }
    assert!(ticks.iter().all(|t| t.progress.is_none()));
}
