//! Fault injection of `benthic vehicle-sim` (`--fault KIND@START[+DURATION][=VALUE]`, repeatable)
//! and of `benthic run` (`--fault solver-fail@START[+DURATION]`): the typed specs, their parser
//! and the time windows they act in. Test tooling: a vehicle computer never passes `--fault`.
//!
//! Times are seconds on the process's clock: after the launch (flying start) for the vehicle,
//! after the first driving tick for the run. See docs/reliability.md for what each one tests.

use crate::supervisor::FailWindow;
use std::fmt;
use std::time::Duration;
use thiserror::Error;

/// What a fault does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// vehicle-sim: no track encoder frames.
    EncoderSilence,
    /// vehicle-sim: no INS attitude frames.
    InsSilence,
    /// vehicle-sim: no position fix at all (INS position and USBL silent).
    FixOutage,
    /// vehicle-sim: every USBL fix displaced VALUE m east (default 10).
    UsblJump,
    /// vehicle-sim: every USBL fix held back VALUE s (default 3; valid time unchanged), so it
    /// arrives late and after the newer INS fixes (out of order).
    FixDelay,
    /// vehicle-sim: the drive stops following its setpoints (the wheels coast to zero while
    /// setpoints keep arriving): setpoints not acknowledged.
    DriveStall,
    /// vehicle-sim: every setpoint frame is lost before it reaches the drive (a CAN outage on
    /// the drive's side only); the drive's watchdog stops the wheels while the sensors go on.
    SetpointLoss,
    /// run: every controller cycle fails (the real failure path: shifted plan, then stop).
    SolverFail,
}

impl FaultKind {
    const ALL: [(FaultKind, &'static str); 8] = [
        (Self::EncoderSilence, "encoder-silence"),
        (Self::InsSilence, "ins-silence"),
        (Self::FixOutage, "fix-outage"),
        (Self::UsblJump, "usbl-jump"),
        (Self::FixDelay, "fix-delay"),
        (Self::DriveStall, "drive-stall"),
        (Self::SetpointLoss, "setpoint-loss"),
        (Self::SolverFail, "solver-fail"),
    ];

    pub fn as_str(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(k, _)| *k == self)
            .map_or("?", |(_, n)| n)
    }

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.iter().find(|(_, n)| *n == s).map(|(k, _)| *k)
    }

    /// Every accepted name, for errors and `--help`.
    pub fn names() -> String {
        Self::ALL.map(|(_, n)| n).join(", ")
    }

    /// Whether `benthic run` (rather than vehicle-sim) injects it.
    pub fn is_run_fault(self) -> bool {
        matches!(self, Self::SolverFail)
    }

    fn default_value(self) -> Option<f64> {
        match self {
            Self::UsblJump => Some(10.0),
            Self::FixDelay => Some(3.0),
            _ => None,
        }
    }
}

/// One injected fault: `kind` from `start` for `duration` (for good when `None`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultSpec {
    pub kind: FaultKind,
    pub start: Duration,
    pub duration: Option<Duration>,
    /// Metres for `usbl-jump`, seconds for `fix-delay`.
    pub value: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum FaultSpecError {
    #[error("--fault {spec:?}: expected KIND@START[+DURATION][=VALUE], e.g. fix-outage@20+5")]
    Syntax { spec: String },
    #[error("--fault {spec:?}: unknown kind {kind:?}; allowed: {allowed}")]
    Kind {
        spec: String,
        kind: String,
        allowed: String,
    },
    #[error("--fault {spec:?}: {field} = {value:?} is not a number in {allowed}")]
    Number {
        spec: String,
        field: &'static str,
        value: String,
        allowed: &'static str,
    },
    #[error("--fault {spec:?}: {kind} takes no =VALUE")]
    NoValue { spec: String, kind: &'static str },
}

fn number(
    spec: &str,
    field: &'static str,
    s: &str,
    lo: f64,
    hi: f64,
    allowed: &'static str,
) -> Result<f64, FaultSpecError> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && (lo..=hi).contains(&v) => Ok(v),
        _ => Err(FaultSpecError::Number {
            spec: spec.to_string(),
            field,
            value: s.to_string(),
            allowed,
        }),
    }
}

impl FaultSpec {
    pub fn parse(spec: &str) -> Result<Self, FaultSpecError> {
        let syntax = || FaultSpecError::Syntax {
            spec: spec.to_string(),
        };
        let (kind_s, rest) = spec.split_once('@').ok_or_else(syntax)?;
        let kind = FaultKind::parse(kind_s.trim()).ok_or_else(|| FaultSpecError::Kind {
            spec: spec.to_string(),
            kind: kind_s.to_string(),
            allowed: FaultKind::names(),
        })?;
        let (window, value) = match rest.split_once('=') {
            Some((w, v)) => (w, Some(v)),
            None => (rest, None),
        };
        let (start_s, dur_s) = match window.split_once('+') {
            Some((s, d)) => (s, Some(d)),
            None => (window, None),
        };
        if start_s.trim().is_empty() {
            return Err(syntax());
        }
        let day = 86_400.0;
        let start = number(spec, "START", start_s, 0.0, day, "0..=86400 s")?;
        let duration = dur_s
            .map(|d| number(spec, "DURATION", d, 0.0, day, "0..=86400 s"))
            .transpose()?;
        let value = match (value, kind.default_value()) {
            (Some(v), Some(_)) => Some(number(spec, "VALUE", v, 0.0, 1000.0, "0..=1000")?),
            (Some(_), None) => {
                return Err(FaultSpecError::NoValue {
                    spec: spec.to_string(),
                    kind: kind.as_str(),
                });
            }
            (None, d) => d,
        };
        Ok(Self {
            kind,
            start: Duration::from_secs_f64(start),
            duration: duration.map(Duration::from_secs_f64),
            value,
        })
    }

    /// Whether the fault acts at `t` (on its process's fault clock).
    pub fn active_at(&self, t: Duration) -> bool {
        t >= self.start && self.duration.is_none_or(|d| t < self.start + d)
    }
}

impl fmt::Display for FaultSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}@{}", self.kind.as_str(), self.start.as_secs_f64())?;
        if let Some(d) = self.duration {
            write!(f, "+{}", d.as_secs_f64())?;
        }
        if let Some(v) = self.value {
            write!(f, "={v}")?;
        }
        Ok(())
    }
}

/// The `solver-fail` specs as controller-cycle windows (cycles of `period` from the first
/// driving tick).
pub fn fail_windows(faults: &[FaultSpec], period: Duration) -> Vec<FailWindow> {
    let p = period.as_secs_f64().max(1e-6);
    let cycles = |d: Duration| (d.as_secs_f64() / p).round() as u64;
    faults
        .iter()
        .filter(|f| f.kind == FaultKind::SolverFail)
        .map(|f| FailWindow {
            from_cycle: cycles(f.start),
            cycles: f.duration.map(cycles),
        })
        .collect()
}

/// The faults of one kind active at `t`, for the injection points.
pub fn active(faults: &[FaultSpec], kind: FaultKind, t: Duration) -> Option<&FaultSpec> {
    faults.iter().find(|f| f.kind == kind && f.active_at(t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn specs_parse_with_defaults_and_windows() {
        let f = FaultSpec::parse("fix-outage@20+5").expect("valid");
        assert_eq!(f.kind, FaultKind::FixOutage);
        assert_eq!(f.start, Duration::from_secs(20));
        assert_eq!(f.duration, Some(Duration::from_secs(5)));
        assert!(!f.active_at(Duration::from_secs(19)));
        assert!(f.active_at(Duration::from_secs(20)));
        assert!(!f.active_at(Duration::from_secs(25)));
        let j = FaultSpec::parse("usbl-jump@3").expect("valid");
        assert_eq!(j.value, Some(10.0));
        assert!(j.active_at(Duration::from_secs(10_000)));
        let d = FaultSpec::parse("fix-delay@1.5+10=4").expect("valid");
        assert_eq!(d.value, Some(4.0));
        assert_eq!(d.to_string(), "fix-delay@1.5+10=4");
        assert!(FaultKind::SolverFail.is_run_fault());
        assert!(!FaultKind::DriveStall.is_run_fault());
    }

    #[test]
    fn bad_specs_name_the_problem() {
        for (bad, needle) in [
            ("fix-outage", "KIND@START"),
            ("warp@3", "allowed: encoder-silence"),
            ("ins-silence@-1", "START"),
            ("ins-silence@nan", "START"),
            ("ins-silence@1+x", "DURATION"),
            ("ins-silence@1=3", "takes no =VALUE"),
            ("usbl-jump@1=1e9", "VALUE"),
            ("usbl-jump@", "KIND@START"),
        ] {
            let e = FaultSpec::parse(bad).expect_err(bad).to_string();
            assert!(e.contains(needle), "{bad}: {e}");
        }
    }

    proptest! {
        #[test]
        fn parser_never_panics_and_round_trips(s in ".{0,40}") {
            if let Ok(f) = FaultSpec::parse(&s) {
                let g = FaultSpec::parse(&f.to_string());
                prop_assert!(g.is_ok(), "{f}");
                if let Ok(g) = g {
                    prop_assert_eq!((g.kind, g.value), (f.kind, f.value));
                    let ns = |d: Duration| d.as_nanos() as i128;
                    prop_assert!((ns(g.start) - ns(f.start)).abs() <= 1);
                }
            }
        }
    }
}
