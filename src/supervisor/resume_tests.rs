//! A mission killed mid-route and restarted on the same vehicle (the plant and sensors run on,
//! the supervisor is built anew from the saved snapshot): it waits for the surface, resumes
//! near the saved progress without re-driving anything, or refuses, restarts, stays e-stopped.
use super::*;
use crate::supervisor::resume::{MissionSnapshot, ResumeStatus, SavedMission, route_id};

const ID: &str = "test-mission";

/// Case 1 at 10 Hz as the vcan tests fly it (Np = 30): tuned for the whole route, turn
/// included (the shorter horizon of the safety rig is not).
fn case1_10hz() -> Scenario {
    Scenario::from_toml_str(
        include_str!("../../tests/data/case1-10hz.toml"),
        "tests/data/case1-10hz.toml",
    )
    .expect("scenario")
}

fn mission_rig() -> Rig {
    rig_from(case1_10hz(), ControllerChoice::MpcKf, None)
}

fn with_mission(r: Rig, saved: Option<SavedMission>) -> Rig {
    let s = case1_10hz();
    Rig {
        sup: r
            .sup
            .with_mission(ID.into(), s.path.clone(), s.speed_mps, saved),
        ..r
    }
}

/// The rig's vehicle with a new supervisor that read `saved` (as after a crash: the drive has
/// been stopped since the last tick of the old one).
fn restarted(r: Rig, saved: Option<SavedMission>) -> Rig {
    let s = case1_10hz();
    // as `Mission::supervisor` builds it: joining from beside the route
    let sup = supervisor_from(&s, ControllerChoice::MpcKf, &SafetyConfig::unattended())
        .expect("supervisor");
    let sup = authenticated(sup)
        .with_join(Default::default(), s.path.clone(), s.speed_mps)
        .with_mission(ID.into(), s.path.clone(), s.speed_mps, saved);
    Rig { sup, ..r }
}

/// Distance from the truth to the planned route, and the route arc length there, searched
/// around `near_m`.
fn off_route(r: &Rig, near_m: f64) -> (f64, f64) {
    let p = r.plant.state().pose;
    let (s, d) = crate::route::join::nearest_point_in(
        &case1_10hz().path,
        &p,
        near_m - 5.0,
        near_m + 5.0,
        0.05,
    );
    (d, s)
}

/// Runs `ticks` with `req` sent every tick; returns the outputs.
fn ticks_with(r: &mut Rig, req: Option<ModeRequest>, ticks: usize) -> Vec<StepOutput> {
    (0..ticks)
        .map(|_| {
            let c: Vec<StampedCommand> = req
                .map(|q| r.command(q, false, false))
                .into_iter()
                .collect();
            r.tick(&c, &all)
        })
        .collect()
}

/// 50 s into Case 1 at 10 Hz (the first lane done, half way through the turn), snapshot taken.
fn half_way() -> (Rig, MissionSnapshot) {
    let mut r = with_mission(mission_rig(), None);
    let mut last = 0.0;
    for _ in 0..500 {
        r.tick(&[], &all);
        let p = r.sup.route_progress_m().expect("kept");
        assert!(p >= last, "progress went back: {p} < {last}");
        last = p;
    }
    let snap = r.sup.mission_snapshot(r.now).expect("snapshot");
    (r, snap)
}

#[test]
fn progress_follows_the_vehicle_along_the_route_and_counts_lanes() {
    let (r, snap) = half_way();
    let (d, s_truth) = off_route(&r, snap.progress_m);
    assert!(d < 0.5, "on the route: {d}");
    assert!(
        (snap.progress_m - s_truth).abs() < 0.5,
        "progress {} vs truth {s_truth}",
        snap.progress_m
    );
    assert!(
        (45.0..55.0).contains(&snap.progress_m),
        "{}",
        snap.progress_m
    );
    assert_eq!((snap.segments, snap.segments_completed), (3, 1));
    assert!(snap.started && !snap.estop_latched);
    assert_eq!((snap.mode, snap.route_id.as_str()), (Mode::Tracking, ID));
    let back: MissionSnapshot =
        serde_json::from_str(&serde_json::to_string(&snap).expect("json")).expect("parses");
    assert_eq!(back, snap);
}

#[test]
fn a_restarted_supervisor_waits_for_resume_then_goes_on_from_the_saved_progress() {
    let (r, snap) = half_way();
    let saved_m = snap.progress_m;
    let mut r = restarted(r, Some(SavedMission::Snapshot(snap)));
    // Auto-start and Track do not start a saved mission.
    let waiting = ticks_with(&mut r, Some(ModeRequest::Track), 30);
    assert!(
        waiting
            .iter()
            .all(|o| o.mode == Mode::Standby && !o.drive_enabled)
    );
    let report = r.sup.resume_report().expect("kept").clone();
    assert_eq!(report.status, ResumeStatus::Pending);
    assert_eq!(report.track_ignored, 30);
    assert_eq!(report.saved_progress_m, Some(saved_m));
    // The vehicle has come to rest meanwhile; the snapshot still says where it got to.
    let pending = r.sup.mission_snapshot(r.now).expect("snapshot");
    assert_eq!(pending.progress_m, saved_m);
    assert!(
        pending.started,
        "still a started mission: a second crash resumes too"
    );
    let out = ticks_with(&mut r, Some(ModeRequest::Resume), 1);
    assert_eq!(out[0].mode, Mode::Tracking);
    let report = r.sup.resume_report().expect("kept").clone();
    assert_eq!(report.status, ResumeStatus::Resumed);
    let at = report.resumed_at_m.expect("resumed at");
    // the vehicle coasted a little after the old supervisor's last tick
    assert!(at >= saved_m && at < saved_m + 2.0, "{at} vs {saved_m}");
    assert!(report.distance_m.expect("distance") < 2.0, "{report:?}");
    let first = r.sup.reference().pose(0);
    let planned = case1_10hz().path.pose_at(saved_m);
    assert!(
        first.distance_to(&planned) < 2.0,
        "{first:?} vs {planned:?}"
    );
    // Tracked to the end: never behind the saved progress, on the route within 0.6 m.
    let (mut worst, mut least_s) = (0.0f64, f64::INFINITY);
    let mut near = saved_m;
    let mut end = None;
    for k in 0..800 {
        let o = r.tick(&[], &all);
        let (d, s) = off_route(&r, near);
        near = s;
        least_s = least_s.min(s);
        // while tracking: the ramp stop at the route's end runs on past it
        if o.mode == Mode::Tracking {
            worst = worst.max(d);
        }
        assert!(r.sup.route_progress_m().expect("kept") >= saved_m);
        if o.mode == Mode::Done {
            end = Some((k, o));
            break;
        }
    }
    let (k, o) = end.unwrap_or_else(|| {
        panic!(
            "the resumed mission did not end: {:?} cycle {} of {}, progress {:?}",
            r.sup.mode(),
            r.sup.cycle(),
            r.sup.reference().cycles(),
            r.sup.route_progress_m()
        )
    });
    assert_eq!(o.stop_reason, Some(StopReason::RouteComplete));
    assert!(
        least_s >= saved_m - 0.5,
        "drove back to {least_s} (saved {saved_m})"
    );
    assert!(worst <= 0.6, "deviation after the resume {worst:.3} m");
    let left = case1_10hz().path.length_m() - saved_m;
    // 1 m/s, plus the ramp from rest at 40 % of the wheels' 0.5 rad/s² (0.06 m/s²: v / 2a =
    // 8.3 s lost) and the 6.6 s ramp stop at the end: nothing held for long
    let secs = k as f64 * 0.1;
    assert!(
        secs > left && secs < left + 8.3 + 6.6 + 3.0,
        "{k} ticks for the {left:.1} m left"
    );
    let done = r.sup.mission_snapshot(r.now).expect("snapshot");
    assert_eq!((done.mode, done.segments_completed), (Mode::Done, 3));
}

#[test]
fn a_resume_far_from_the_saved_progress_is_refused_and_restart_starts_the_mission_new() {
    let (r, mut snap) = half_way();
    // The file says 5 m along: the vehicle is ~30 m from there.
    snap.progress_m = 5.0;
    let mut r = restarted(r, Some(SavedMission::Snapshot(snap)));
    ticks_with(&mut r, None, 20);
    let out = ticks_with(&mut r, Some(ModeRequest::Resume), 10);
    assert!(out.iter().all(|o| o.mode == Mode::Standby));
    let report = r.sup.resume_report().expect("kept").clone();
    assert_eq!(report.status, ResumeStatus::Refused);
    let why = report.refusal.expect("a reason");
    assert!(why.contains("m from where the mission was saved"), "{why}");
    assert!(report.distance_m.is_none());
    let out = ticks_with(&mut r, Some(ModeRequest::Restart), 1);
    assert_eq!(out[0].mode, Mode::Tracking);
    let report = r.sup.resume_report().expect("kept").clone();
    assert_eq!(
        (report.status, report.restarts),
        (ResumeStatus::Restarted, 1)
    );
    assert_eq!(r.sup.route_progress_m(), Some(0.0));
}

#[test]
fn an_unusable_state_file_allows_only_restart() {
    let r = mission_rig();
    let mut r = restarted(r, Some(SavedMission::Unusable("damaged".into())));
    let out = ticks_with(&mut r, Some(ModeRequest::Resume), 20);
    assert!(out.iter().all(|o| o.mode == Mode::Standby));
    let why = r.sup.resume_report().and_then(|x| x.refusal.clone());
    assert!(why.is_some_and(|w| w.contains("cannot be used (damaged)")));
    let out = ticks_with(&mut r, Some(ModeRequest::Restart), 1);
    assert_eq!(out[0].mode, Mode::Tracking);
}

#[test]
fn a_latched_estop_and_an_ended_mission_survive_the_restart() {
    let (r, mut snap) = half_way();
    snap.estop_latched = true;
    let mut r = restarted(r, Some(SavedMission::Snapshot(snap.clone())));
    let out = ticks_with(&mut r, Some(ModeRequest::Resume), 10);
    assert!(
        out.iter()
            .all(|o| o.mode == Mode::Fault && o.faults.contains(FaultBits::ESTOP))
    );
    let c = r.command(ModeRequest::None, false, true);
    assert_eq!(r.tick(&[c], &all).mode, Mode::Standby);
    assert_eq!(
        ticks_with(&mut r, Some(ModeRequest::Resume), 1)[0].mode,
        Mode::Tracking
    );

    snap.estop_latched = false;
    snap.mode = Mode::Done;
    snap.stop_reason = Some(StopReason::OperatorStop);
    let mut r = restarted(r, Some(SavedMission::Snapshot(snap)));
    let out = ticks_with(&mut r, Some(ModeRequest::Resume), 10);
    assert!(out.iter().all(|o| o.mode == Mode::Done));
    assert_eq!(out[9].stop_reason, Some(StopReason::OperatorStop));
    assert_eq!(
        r.sup.resume_report().map(|x| x.status),
        Some(ResumeStatus::Complete)
    );
    let out = ticks_with(&mut r, Some(ModeRequest::Restart), 2);
    assert_eq!((out[0].mode, out[1].mode), (Mode::Standby, Mode::Tracking));
}

#[test]
fn a_mission_saved_before_its_first_start_starts_new() {
    let r = with_mission(mission_rig(), None);
    let snap = r.sup.mission_snapshot(Duration::ZERO).expect("snapshot");
    assert!(!snap.started);
    let mut r = restarted(r, Some(SavedMission::Snapshot(snap)));
    // unattended: auto-start, as a new mission
    assert_eq!(ticks_with(&mut r, None, 30)[29].mode, Mode::Tracking);
    assert_eq!(
        r.sup.resume_report().map(|x| x.status),
        Some(ResumeStatus::Fresh)
    );
}

#[test]
fn the_route_id_changes_with_route_speed_obstacles_and_calibration() {
    let s = case1_10hz();
    let cal = Calibration::paper_2024();
    let id = |path: &crate::route::path::Path,
              v: f64,
              obs: &[crate::route::obstacle::Obstacle],
              c: &Calibration| { route_id(path, v, PERIOD, obs, c) };
    let base = id(&s.path, 1.0, &[], &cal);
    assert_eq!(base, id(&s.path, 1.0, &[], &cal), "stable");
    assert_eq!(base.len(), 64);
    let mut segs = s.path.segments().to_vec();
    segs.push(crate::route::path::Segment::Line { length_m: 1.0 });
    let longer = crate::route::path::Path::new(s.path.start(), segs).expect("path");
    let obstacle = crate::route::obstacle::Obstacle::circle(10.0, 1.0, 2.0);
    let mut cal2 = Calibration::paper_2024();
    cal2.left = Calibration::nominal(0.3).left;
    for other in [
        id(&longer, 1.0, &[], &cal),
        id(&s.path, 0.9, &[], &cal),
        id(&s.path, 1.0, &[obstacle], &cal),
        id(&s.path, 1.0, &[], &cal2),
        route_id(&s.path, 1.0, Duration::from_millis(200), &[], &cal),
    ] {
        assert_ne!(other, base);
    }
}
