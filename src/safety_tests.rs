//! Tests of the mode machine and the safety configuration.
use super::*;

fn ok() -> TickEvents {
    TickEvents {
        pose_available: true,
        ..Default::default()
    }
}

fn cmd(request: Option<ModeRequest>, estop: bool, clear_estop: bool) -> TickEvents {
    TickEvents {
        command: CommandEvents {
            estop,
            clear_estop,
            request,
        },
        ..ok()
    }
}

fn rest() -> TickEvents {
    TickEvents {
        at_rest: true,
        ..ok()
    }
}

#[test]
fn standby_until_pose_then_tracking() {
    let mut m = ModeMachine::default();
    assert_eq!(m.update(TickEvents::default()), Mode::Standby);
    assert_eq!(m.update(ok()), Mode::Tracking);
    assert_eq!(m.update(ok()), Mode::Tracking);
}

#[test]
fn solver_exhaustion_stops_and_latches_fault() {
    let mut m = ModeMachine::default();
    m.update(ok());
    let bad = TickEvents {
        solver_exhausted: true,
        ..ok()
    };
    assert_eq!(m.update(bad), Mode::Stopping);
    assert_eq!(m.reason(), Some(StopReason::SolverExhausted));
    // A good solve while stopping does not resume tracking.
    assert_eq!(m.update(ok()), Mode::Stopping);
    assert_eq!(m.update(rest()), Mode::Fault);
    assert_eq!(m.update(ok()), Mode::Fault);
    // Track does not leave a fault; an explicit Standby resets it, then Track starts again.
    assert_eq!(
        m.update(cmd(Some(ModeRequest::Track), false, false)),
        Mode::Fault
    );
    assert_eq!(
        m.update(cmd(Some(ModeRequest::Standby), false, false)),
        Mode::Standby
    );
    assert_eq!(m.update(ok()), Mode::Standby, "auto-start is spent");
    assert_eq!(
        m.update(cmd(Some(ModeRequest::Track), false, false)),
        Mode::Tracking
    );
}

#[test]
fn route_completion_ends_in_done() {
    let mut m = ModeMachine::default();
    m.update(ok());
    let end = TickEvents {
        route_complete: true,
        ..ok()
    };
    assert_eq!(m.update(end), Mode::Stopping);
    assert_eq!(
        m.update(TickEvents {
            at_rest: true,
            ..end
        }),
        Mode::Done
    );
    assert_eq!(
        m.update(cmd(Some(ModeRequest::Track), false, false)),
        Mode::Done
    );
}

#[test]
fn command_start_policy_waits_for_track() {
    let mut m = ModeMachine::new(StartPolicy::Command);
    assert_eq!(m.update(ok()), Mode::Standby);
    assert_eq!(
        m.update(cmd(Some(ModeRequest::Hold), false, false)),
        Mode::Standby
    );
    // Track without a pose is not enough either.
    let blind = TickEvents {
        pose_available: false,
        ..cmd(Some(ModeRequest::Track), false, false)
    };
    assert_eq!(m.update(blind), Mode::Standby);
    assert_eq!(
        m.update(cmd(Some(ModeRequest::Track), false, false)),
        Mode::Tracking
    );
    assert!(m.started());
}

#[test]
fn sensor_timeouts_are_fast_stops_ending_in_fault() {
    for (ev, reason) in [
        (
            TickEvents {
                encoder_timeout: true,
                ..ok()
            },
            StopReason::EncoderTimeout,
        ),
        (
            TickEvents {
                ins_timeout: true,
                ..ok()
            },
            StopReason::InsTimeout,
        ),
    ] {
        let mut m = ModeMachine::default();
        m.update(ok());
        assert_eq!(m.update(ev), Mode::Stopping);
        assert_eq!(m.reason(), Some(reason));
        assert_eq!(reason.kind(), StopKind::Fast);
        assert_eq!(m.update(rest()), Mode::Fault);
    }
}

#[test]
fn a_blocked_route_is_a_ramp_stop_to_a_fault() {
    let mut m = ModeMachine::default();
    m.update(ok());
    let blocked = TickEvents {
        route_blocked: true,
        route_complete: true,
        ..ok()
    };
    assert_eq!(m.update(blocked), Mode::Stopping);
    assert_eq!(m.reason(), Some(StopReason::RouteBlocked));
    assert_eq!(StopReason::RouteBlocked.kind(), StopKind::Ramp);
    assert_eq!(
        StopReason::RouteBlocked.fault_bit(),
        FaultBits::ROUTE_BLOCKED
    );
    assert_eq!(m.update(rest()), Mode::Fault);
}

#[test]
fn a_route_without_progress_is_a_ramp_stop_to_a_fault_and_only_while_driving() {
    let stuck = TickEvents {
        no_progress: true,
        ..ok()
    };
    let mut idle = ModeMachine::new(StartPolicy::Command);
    assert_eq!(
        idle.update(stuck),
        Mode::Standby,
        "not driving: nothing to stall"
    );
    let mut m = ModeMachine::default();
    m.update(ok());
    assert_eq!(m.update(stuck), Mode::Stopping);
    assert_eq!(m.reason(), Some(StopReason::NoProgress));
    assert_eq!(StopReason::NoProgress.kind(), StopKind::Ramp);
    // The 12-bit Faults signal has no spare bit.
    assert_eq!(StopReason::NoProgress.fault_bit(), FaultBits::INTERNAL);
    assert_eq!(m.update(rest()), Mode::Fault);
    assert_eq!(
        serde_json::to_value(StopReason::NoProgress).unwrap(),
        "no_progress"
    );
}

#[test]
fn sensor_loss_during_a_ramp_stop_escalates_to_a_fast_fault_stop() {
    let mut m = ModeMachine::default();
    m.update(ok());
    m.update(TickEvents {
        route_complete: true,
        ..ok()
    });
    assert_eq!(m.reason(), Some(StopReason::RouteComplete));
    m.update(TickEvents {
        encoder_timeout: true,
        ..ok()
    });
    assert_eq!(m.reason(), Some(StopReason::EncoderTimeout));
    assert_eq!(m.update(rest()), Mode::Fault);
}

#[test]
fn estop_latches_until_cleared_and_wins_over_a_clear_in_the_same_tick() {
    let mut m = ModeMachine::default();
    m.update(ok());
    assert_eq!(m.update(cmd(None, true, false)), Mode::Fault);
    assert_eq!(m.reason(), Some(StopReason::EStop));
    assert_eq!(StopReason::EStop.kind(), StopKind::Immediate);
    // Released but not cleared: still latched; requests are ignored.
    assert_eq!(
        m.update(cmd(Some(ModeRequest::Standby), false, false)),
        Mode::Fault
    );
    assert_eq!(
        m.update(cmd(Some(ModeRequest::Track), false, false)),
        Mode::Fault
    );
    assert!(m.estop_latched());
    assert_eq!(m.update(cmd(None, true, true)), Mode::Fault, "assert wins");
    assert_eq!(m.update(cmd(None, false, true)), Mode::Standby);
    assert!(!m.estop_latched());
    assert_eq!(
        m.update(ok()),
        Mode::Standby,
        "no auto-restart after an e-stop"
    );
    assert_eq!(
        m.update(cmd(Some(ModeRequest::Track), false, false)),
        Mode::Tracking
    );
}

#[test]
fn clearing_an_estop_keeps_an_earlier_fault() {
    let mut m = ModeMachine::default();
    m.update(ok());
    m.update(TickEvents {
        encoder_timeout: true,
        ..ok()
    });
    m.update(rest());
    assert_eq!(m.mode(), Mode::Fault);
    m.update(cmd(None, true, false));
    assert_eq!(m.update(cmd(None, false, true)), Mode::Fault);
    assert_eq!(m.reason(), Some(StopReason::EncoderTimeout));
}

#[test]
fn hold_and_link_loss_rest_in_standby_and_resume_on_track() {
    for (ev, reason) in [
        (cmd(Some(ModeRequest::Hold), false, false), StopReason::Hold),
        (
            TickEvents {
                link_hold_due: true,
                ..ok()
            },
            StopReason::LinkLost,
        ),
    ] {
        let mut m = ModeMachine::default();
        m.update(ok());
        assert_eq!(m.update(ev), Mode::Stopping);
        assert_eq!(m.reason(), Some(reason));
        assert_eq!(m.update(rest()), Mode::Standby);
        assert_eq!(m.reason(), None);
        assert_eq!(
            m.update(cmd(Some(ModeRequest::Track), false, false)),
            Mode::Tracking
        );
    }
}

#[test]
fn operator_stop_ends_the_mission_even_during_a_hold() {
    let mut m = ModeMachine::default();
    m.update(ok());
    m.update(cmd(Some(ModeRequest::Hold), false, false));
    m.update(cmd(Some(ModeRequest::Stop), false, false));
    assert_eq!(m.reason(), Some(StopReason::OperatorStop));
    assert_eq!(m.update(rest()), Mode::Done);
    let mut s = ModeMachine::new(StartPolicy::Command);
    assert_eq!(
        s.update(cmd(Some(ModeRequest::Stop), false, false)),
        Mode::Done
    );
}

#[test]
fn avoiding_is_tracked_like_tracking() {
    let mut m = ModeMachine::default();
    assert_eq!(m.set_avoiding(true), Mode::Standby, "only from tracking");
    m.update(ok());
    assert_eq!(m.set_avoiding(true), Mode::Avoiding);
    assert!(m.mode().is_driving());
    assert_eq!(m.update(ok()), Mode::Avoiding);
    assert_eq!(m.set_avoiding(false), Mode::Tracking);
    m.set_avoiding(true);
    assert_eq!(
        m.update(TickEvents {
            ins_timeout: true,
            ..ok()
        }),
        Mode::Stopping
    );
}

#[test]
fn status_mode_and_fault_bits_match_the_contract() {
    use crate::wire::values::StatusMode;
    assert_eq!(StatusMode::of(Mode::Avoiding), StatusMode::Avoiding);
    assert_eq!(StatusMode::of(Mode::Fault) as i64, 5);
    assert_eq!(StopReason::EStop.fault_bit(), FaultBits::ESTOP);
    assert_eq!(StopReason::LinkLost.fault_bit(), FaultBits::COMMAND_TIMEOUT);
    assert!(StopReason::RouteComplete.fault_bit().is_empty());
}

#[test]
fn config_defaults_validate_and_errors_name_the_field() {
    assert_eq!(SafetyConfig::default().validate(), Ok(()));
    assert_eq!(SafetyConfig::unattended().validate(), Ok(()));
    assert_eq!(SafetyConfig::unattended().start, StartPolicy::Auto);
    let bad = SafetyConfig {
        fast_stop_ticks: 3,
        ..SafetyConfig::default()
    };
    let e = bad.validate().unwrap_err().to_string();
    assert!(
        e.contains("safety.fast_stop_ticks = 3") && e.contains("1..=2"),
        "{e}"
    );
    let bad = SafetyConfig {
        link_timeout_s: 0.1,
        ..SafetyConfig::default()
    };
    assert!(bad.validate().unwrap_err().to_string().contains("0 (off)"));
    let bad = SafetyConfig {
        encoder_timeout_s: f64::NAN,
        ..SafetyConfig::default()
    };
    assert!(bad.validate().is_err());
    let parsed: SafetyConfig =
        toml::from_str("start = \"auto\"\nencoder_timeout_s = 0.5\n").expect("parses");
    assert_eq!(parsed.encoder_timeout_s, 0.5);
    assert_eq!(parsed.link_timeout_s, 300.0);
    assert!(toml::from_str::<SafetyConfig>("bogus = 1\n").is_err());
}

// Mutation testing (docs/reliability.md): each test below kills a mutant the suite above let
// survive.

#[test]
fn operator_stop_while_tracking_is_a_ramp_stop_that_ends_the_mission() {
    for avoiding in [false, true] {
        let mut m = ModeMachine::default();
        assert_eq!(m.update(ok()), Mode::Tracking);
        if avoiding {
            assert_eq!(m.set_avoiding(true), Mode::Avoiding);
        }
        assert_eq!(
            m.update(cmd(Some(ModeRequest::Stop), false, false)),
            Mode::Stopping
        );
        assert_eq!(m.reason(), Some(StopReason::OperatorStop));
        assert_eq!(StopReason::OperatorStop.kind(), StopKind::Ramp);
        assert_eq!(m.update(ok()), Mode::Stopping, "until at rest");
        assert_eq!(m.update(rest()), Mode::Done);
        assert_eq!(m.reason(), Some(StopReason::OperatorStop));
        // the mission is over: a later Track does not restart it
        assert_eq!(
            m.update(cmd(Some(ModeRequest::Track), false, false)),
            Mode::Done
        );
    }
}

#[test]
fn unattended_is_the_default_with_auto_start_and_no_link_watchdog() {
    let u = SafetyConfig::unattended();
    assert_eq!(u.link_timeout_s, 0.0, "no surface link to watch");
    assert_eq!(
        u,
        SafetyConfig {
            start: StartPolicy::Auto,
            link_timeout_s: 0.0,
            ..SafetyConfig::default()
        }
    );
    assert_eq!(SafetyConfig::default().link_timeout_s, 300.0);
}

#[test]
fn drive_ack_timeout_is_off_at_zero_and_range_checked_otherwise() {
    let with = |drive_ack_timeout_s| SafetyConfig {
        drive_ack_timeout_s,
        ..SafetyConfig::default()
    };
    assert_eq!(with(0.0).validate(), Ok(()), "0 = not watched");
    assert_eq!(with(0.1).validate(), Ok(()));
    assert_eq!(with(60.0).validate(), Ok(()));
    for bad in [0.05, 61.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = with(bad).validate().unwrap_err().to_string();
        assert!(e.contains("safety.drive_ack_timeout_s"), "{bad}: {e}");
    }
}

#[test]
fn no_progress_timeout_is_off_at_zero_and_range_checked_otherwise() {
    let with = |no_progress_timeout_s| SafetyConfig {
        no_progress_timeout_s,
        ..SafetyConfig::default()
    };
    assert_eq!(SafetyConfig::default().no_progress_timeout_s, 30.0);
    assert_eq!(with(0.0).validate(), Ok(()), "0 = not watched");
    assert_eq!(with(1.0).validate(), Ok(()));
    assert_eq!(with(3600.0).validate(), Ok(()));
    for bad in [0.5, 3601.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = with(bad).validate().unwrap_err().to_string();
        assert!(
            e.contains("safety.no_progress_timeout_s") && e.contains("0 (off) or 1..=3600 s"),
            "{bad}: {e}"
        );
    }
}

/// Counts the ERROR events delivered while it is the thread's default subscriber.
struct ErrorCounter(std::sync::Arc<std::sync::atomic::AtomicUsize>);

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for ErrorCounter {
    fn on_event(&self, event: &tracing::Event<'_>, _: tracing_subscriber::layer::Context<'_, S>) {
        if *event.metadata().level() == tracing::Level::ERROR {
            self.0.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    }
}

#[test]
fn a_held_estop_is_logged_once_per_assertion_not_every_tick() {
    use tracing_subscriber::layer::SubscriberExt;
    let count = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let subscriber = tracing_subscriber::registry().with(ErrorCounter(count.clone()));
    let errors = || count.load(std::sync::atomic::Ordering::Relaxed);
    tracing::subscriber::with_default(subscriber, || {
        let mut m = ModeMachine::default();
        m.update(ok());
        assert_eq!(errors(), 0);
        for _ in 0..10 {
            assert_eq!(m.update(cmd(None, true, false)), Mode::Fault);
        }
        assert_eq!(errors(), 1, "10 ticks of a held e-stop: one error line");
        m.update(cmd(None, false, true));
        m.update(cmd(None, true, false));
        assert_eq!(errors(), 2, "asserted again after a clear: logged again");
    });
}
