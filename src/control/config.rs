//! Configuration of the LTV-MPC (horizons, weights, corridor, solver budget) and the wheel-speed limits it enforces.

use serde::{Deserialize, Serialize};

use super::ControlError;
use super::dense::WarmStart;

/// Where the Jacobians A_k, B_k of the error model are evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Linearisation {
    /// At each reference point x_r(t+k), u_r(t+k) along the horizon (true LTV; more accurate in turns).
    Ltv,
    /// All at the current reference point x_r(t), u_r(t) (the paper's form, kept for comparison).
    Frozen,
}

/// How the QP handed to Clarabel is laid out. Both give the same optimum; they differ in speed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QpForm {
    /// Condensed: decision z = [ΔŨ; M] only, dense Hessian 2(ΘᵀQΘ + R) (paper Eq. 7).
    Condensed,
    /// Sparse: predicted error states, input deviations and M are all variables, the
    /// linearised dynamics are equality rows; banded KKT, cost linear in Np.
    Sparse,
    /// Pick by horizon from measurements on this 2-core machine: condensed while
    /// `np <= AUTO_CONDENSED_MAX_NP`, sparse above (median step, lean corridor, release:
    /// condensed/sparse 108/203 µs at (10,5), 292/348 at (20,10), 391/419 at (25,12),
    /// 565/509 at (30,15), 950/657 at (40,20)).
    Auto,
}

/// Which solver takes the condensed QP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum QpSolver {
    /// Clarabel (persistent solver updated in place) for both forms.
    Clarabel,
    /// The dense interior-point fast path (`control::dense`) on the condensed form, with
    /// Clarabel re-solving every cycle the fast path does not report optimal. Needs
    /// `qp_form = condensed` or `auto` (which then always means condensed).
    Dense,
}

/// Largest prediction horizon for which [`QpForm::Auto`] chooses the condensed form.
pub const AUTO_CONDENSED_MAX_NP: usize = 25;

impl QpForm {
    /// The concrete form used for a horizon (resolves `Auto`).
    pub fn resolve(self, np: usize) -> QpForm {
        match self {
            QpForm::Auto if np <= AUTO_CONDENSED_MAX_NP => QpForm::Condensed,
            QpForm::Auto => QpForm::Sparse,
            other => other,
        }
    }
}

/// Tuning of the LTV-MPC. The paper gives no Q, R, Np, Nc or ρ; the defaults are the
/// values of the Python peer baselines (`scripts/peers.sh`) so that results compare side by side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MpcConfig {
    /// Prediction horizon Np (steps). 10 steps at T = 1 s look 10 m ahead at 1 m/s, which
    /// covers the approach to a 10 m-radius turn.
    pub np: usize,
    /// Control horizon Nc (moves, ΔŨ = 0 afterwards), Nc ≤ Np. Half of Np keeps the QP
    /// small while leaving enough moves to enter a turn under the rate limit.
    pub nc: usize,
    /// Output weights [q_x, q_y, q_phi] on the predicted error (m⁻², m⁻², rad⁻²). Position
    /// weighted equally in x and y (rotation invariant); heading at half weight because a
    /// 0.1 rad error costs as much as a 0.14 m offset, which matches their effect on the
    /// lateral deviation one step later at 1 m/s.
    pub q: [f64; 3],
    /// Weight on each wheel's Δũ per move ((rad/s)⁻²). Small against Q so tracking wins,
    /// large enough to keep the dense Hessian well conditioned at T = 0.1 s.
    pub r: f64,
    /// Weight ρ on the corridor slack M (m⁻²). 1000 makes a 0.1 m excursion cost as much
    /// as a 1 m tracking error held over the horizon: the corridor is soft but stiff.
    pub rho: f64,
    /// Linear weight w on the slack (cost ρM² + wM). With w = 0 the bound M ≥ 0 is
    /// degenerate whenever the corridor is inactive (zero gradient and zero multiplier
    /// at M = 0) and Clarabel needs ~15 iterations to close the gap; w = 10 makes the
    /// bound strictly active and cuts that to ~8–10 at the same tolerances and first-move
    /// accuracy (measured: 15.0 → 8.3 iterations at (10,5), 14.4 → 9.7 at (20,10)). It
    /// also makes the penalty exact for violations below w/2ρ = 5 mm.
    pub slack_linear_weight: f64,
    /// Lateral corridor half-width e_max (m): the paper's 0.6 m deviation requirement.
    pub corridor_m: f64,
    /// Upper bound on the slack M (m). Finite so Clarabel's presolve never drops the row
    /// (a dropped row forbids in-place data updates); 10 m is far beyond any recoverable error.
    pub slack_max_m: f64,
    /// Number of horizon steps that carry corridor rows (0 disables the corridor). The
    /// steps are spread evenly over 2..=Np and always include Np (see `corridor_steps`);
    /// step 1 is never used because e_lat(t+1) does not depend on the decision (B_k moves
    /// the vehicle along the reference heading); `np - 1` means every step 2..=Np.
    /// Each point adds two dense rows to the condensed QP: at (10,5) a step costs
    /// 95 µs without corridor, 114 µs with 3 points, 183 µs with all 9 (criterion
    /// medians). In closed loop from offsets that make the corridor bind, 3 points give
    /// the same driven deviation as all 9 to 0.1 mm (`lean_corridor_effect_is_small`):
    /// the corridor is slack-softened and the unchecked steps lie between checked ones.
    pub corridor_points: usize,
    /// Where A_k, B_k are evaluated.
    pub linearisation: Linearisation,
    /// Include the reference's own model mismatch c_k = f(x_r(k), u_r(k)) − x_r(k+1) in the
    /// predicted error (zero on an Euler-consistent reference). Without it a reference
    /// with tangent headings drifts the prediction by ~v·T·Δφ/2 per step in turns.
    pub feedforward_residual: bool,
    /// QP layout handed to Clarabel.
    pub qp_form: QpForm,
    /// Solver of the QP (`--qp clarabel|dense` on `benthic sim`). Dense by default: in every
    /// built-in scenario and the closed-loop tests it solves every cycle (no Clarabel
    /// fallback) within 3e-9 of the certified optimum, where Clarabel at 1e-10 is within
    /// 3e-8, at 1/3 of Clarabel's step time (docs/performance.md).
    pub qp_solver: QpSolver,
    /// Starting point of each dense solve (ignored by Clarabel).
    pub dense_warm_start: WarmStart,
    /// The solver budget, in iterations (Clarabel and the dense path): deterministic, so a
    /// cycle's outcome never depends on how busy the host is and a replay decides the same.
    /// Exact solves take ~12–16 iterations; 50 leaves room for hard steps while bounding the
    /// worst case. (There is no wall-clock time limit: the runtime's deadline monitor measures
    /// the tick.)
    pub max_iter: u32,
    /// K: consecutive solver failures bridged by the shifted previous plan before the
    /// controller reports `Exhausted` and decelerates.
    pub max_consecutive_failures: u32,
    /// Progress governor (`supervisor/progress.rs`): the reference does not advance to a sample
    /// the estimated pose is more than this far behind along the route, so a vehicle its drive
    /// stopped, a stall or heavy slip is waited for, never asked to sprint back. Above the lag
    /// of ordinary tracking (Case 1/2 stay below it); 0 = off, the clock alone (the paper).
    pub progress_hold_lag_m: f64,
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            np: 10,
            nc: 5,
            q: [10.0, 10.0, 5.0],
            r: 0.1,
            rho: 1000.0,
            slack_linear_weight: 10.0,
            corridor_m: 0.6,
            slack_max_m: 10.0,
            corridor_points: 3,
            linearisation: Linearisation::Ltv,
            feedforward_residual: true,
            qp_form: QpForm::Auto,
            qp_solver: QpSolver::Dense,
            dense_warm_start: WarmStart::PrimalDual,
            max_iter: 50,
            max_consecutive_failures: 3,
            progress_hold_lag_m: 0.5,
        }
    }
}

fn range(
    field: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    allowed: &'static str,
) -> Result<(), ControlError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ControlError::OutOfRange {
            field,
            value,
            allowed,
        })
    }
}

impl MpcConfig {
    /// Checks every field; the error names the field, the value and the allowed range.
    pub fn validate(&self) -> Result<(), ControlError> {
        range("mpc.np", self.np as f64, 1.0, 200.0, "1..=200")?;
        if self.nc < 1 || self.nc > self.np {
            return Err(ControlError::OutOfRange {
                field: "mpc.nc",
                value: self.nc as f64,
                allowed: "1..=np",
            });
        }
        const Q_FIELDS: [&str; 3] = ["mpc.q[0]", "mpc.q[1]", "mpc.q[2]"];
        for (f, &v) in Q_FIELDS.iter().zip(&self.q) {
            range(f, v, 0.0, 1e6, "0..=1e6")?;
        }
        if self.q[0] <= 0.0 || self.q[1] <= 0.0 {
            return Err(ControlError::OutOfRange {
                field: if self.q[0] <= 0.0 {
                    "mpc.q[0]"
                } else {
                    "mpc.q[1]"
                },
                value: self.q[0].min(self.q[1]),
                allowed: "position weights > 0 (0 < q <= 1e6)",
            });
        }
        range("mpc.r", self.r, 1e-9, 1e6, "1e-9..=1e6")?;
        range("mpc.rho", self.rho, 1e-6, 1e9, "1e-6..=1e9")?;
        range(
            "mpc.slack_linear_weight",
            self.slack_linear_weight,
            0.0,
            1e6,
            "0..=1e6",
        )?;
        range(
            "mpc.corridor_m",
            self.corridor_m,
            1e-3,
            100.0,
            "0.001..=100 m",
        )?;
        range(
            "mpc.slack_max_m",
            self.slack_max_m,
            1e-3,
            1e4,
            "0.001..=1e4 m",
        )?;
        if self.corridor_points > self.np.saturating_sub(1).max(1) {
            return Err(ControlError::OutOfRange {
                field: "mpc.corridor_points",
                value: self.corridor_points as f64,
                allowed: "0..=max(np-1, 1)",
            });
        }
        if self.qp_solver == QpSolver::Dense && self.qp_form == QpForm::Sparse {
            return Err(ControlError::SolverForm {
                solver: "dense",
                form: "sparse",
            });
        }
        range(
            "mpc.max_iter",
            self.max_iter as f64,
            1.0,
            10_000.0,
            "1..=10000",
        )?;
        if self.progress_hold_lag_m != 0.0 {
            range(
                "mpc.progress_hold_lag_m",
                self.progress_hold_lag_m,
                0.01,
                100.0,
                "0 (off) or 0.01..=100 m",
            )?;
        }
        range(
            "mpc.max_consecutive_failures",
            self.max_consecutive_failures as f64,
            0.0,
            1000.0,
            "0..=1000",
        )?;
        Ok(())
    }
}

/// Hard limits on the nominal wheel speeds (both wheels).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputLimits {
    /// Lowest wheel speed (rad/s); ≤ 0 so that stopping is always allowed.
    pub u_min_rad_s: f64,
    /// Highest wheel speed (rad/s); ≥ 0.
    pub u_max_rad_s: f64,
    /// Largest change of a wheel speed per control step (rad/s per step).
    pub du_max_rad_s: f64,
}

impl InputLimits {
    /// One rate-limited step of both wheels toward standstill: the controlled stop shared by
    /// the controllers' exhausted path and the supervisor's stop ramp.
    pub fn decelerate(&self, u: crate::model::WheelSpeeds) -> crate::model::WheelSpeeds {
        let du = self.du_max_rad_s;
        // A non-finite command (a corrupted previous output) stops at once rather than
        // propagating NaN into the setpoint frames.
        let toward_zero = |v: f64| {
            if v.is_finite() {
                v - v.clamp(-du, du)
            } else {
                0.0
            }
        };
        crate::model::WheelSpeeds::new(toward_zero(u.left_rad_s), toward_zero(u.right_rad_s))
    }

    /// ±v_max/r and a rate of `accel_rad_s2` (rad/s²) over one period of `dt_s`.
    pub fn symmetric(u_max_rad_s: f64, accel_rad_s2: f64, dt_s: f64) -> Self {
        Self {
            u_min_rad_s: -u_max_rad_s,
            u_max_rad_s,
            du_max_rad_s: accel_rad_s2 * dt_s,
        }
    }

    pub fn validate(&self) -> Result<(), ControlError> {
        range(
            "limits.u_min_rad_s",
            self.u_min_rad_s,
            -1e3,
            0.0,
            "-1000..=0 rad/s",
        )?;
        range(
            "limits.u_max_rad_s",
            self.u_max_rad_s,
            0.0,
            1e3,
            "0..=1000 rad/s",
        )?;
        if self.u_max_rad_s - self.u_min_rad_s <= 1e-9 {
            return Err(ControlError::OutOfRange {
                field: "limits.u_max_rad_s",
                value: self.u_max_rad_s,
                allowed: "> u_min_rad_s",
            });
        }
        range(
            "limits.du_max_rad_s",
            self.du_max_rad_s,
            1e-9,
            1e3,
            "1e-9..=1000 rad/s per step",
        )?;
        Ok(())
    }

    /// Clamps one wheel speed to the absolute range and to `prev ± du_max`.
    pub(crate) fn clamp(&self, value: f64, prev: f64) -> f64 {
        let lo = self.u_min_rad_s.max(prev - self.du_max_rad_s);
        let hi = self.u_max_rad_s.min(prev + self.du_max_rad_s);
        if lo > hi {
            // prev lies outside the range by more than one step: move toward it at full rate.
            return if prev > self.u_max_rad_s { lo } else { hi };
        }
        value.clamp(lo, hi)
    }
}

/// Horizon steps (1-based, ascending) that carry corridor rows: `points` steps spread
/// evenly over 2..=np, the last always np.
pub fn corridor_steps(np: usize, points: usize) -> Vec<usize> {
    if points == 0 || np == 0 {
        return Vec::new();
    }
    if np == 1 {
        return vec![1];
    }
    let first = 2usize;
    let span = np - first; // steps available after the first one
    let points = points.min(np - 1);
    if points == 1 {
        return vec![np];
    }
    // j_i = np - round((points-1-i) * span / (points-1)), i = 0..points
    let mut steps: Vec<usize> = (0..points)
        .map(|i| {
            let back = ((points - 1 - i) * span + (points - 1) / 2) / (points - 1);
            np - back
        })
        .collect();
    steps.dedup();
    steps
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_errors_name_the_field() {
        assert!(MpcConfig::default().validate().is_ok());
        let bad = MpcConfig {
            nc: 11,
            ..MpcConfig::default()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(
            e.contains("mpc.nc") && e.contains("11") && e.contains("1..=np"),
            "{e}"
        );
        let bad = MpcConfig {
            r: -1.0,
            ..MpcConfig::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("mpc.r"));
        let bad = MpcConfig {
            q: [10.0, f64::NAN, 5.0],
            ..MpcConfig::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("mpc.q[1]"));
        // The progress governor: 0 is off, anything else a lag in 0.01..=100 m.
        for (lag, ok) in [
            (0.0, true),
            (0.5, true),
            (100.0, true),
            (0.005, false),
            (-0.5, false),
            (f64::NAN, false),
            (f64::INFINITY, false),
        ] {
            let c = MpcConfig {
                progress_hold_lag_m: lag,
                ..MpcConfig::default()
            };
            match c.validate() {
                Ok(()) => assert!(ok, "{lag} accepted"),
                Err(e) => {
                    assert!(!ok, "{lag} refused: {e}");
                    let e = e.to_string();
                    assert!(
                        e.contains("mpc.progress_hold_lag_m") && e.contains("0 (off)"),
                        "{e}"
                    );
                }
            }
        }
        // The wall-clock budget is gone: a file that still sets it is told so by name.
        let e = toml::from_str::<MpcConfig>("time_limit_fraction = 0.5").unwrap_err();
        assert!(e.to_string().contains("time_limit_fraction"), "{e}");
    }

    #[test]
    fn config_parses_from_toml_and_rejects_unknown_fields() {
        let c: MpcConfig =
            toml::from_str("np = 20\nnc = 10\nlinearisation = \"frozen\"\nqp_form = \"sparse\"")
                .unwrap();
        // the sparse form is Clarabel's: the default dense solver refuses it, naming the fix
        assert!(c.validate().is_err());
        assert_eq!((c.np, c.nc), (20, 10));
        assert_eq!(c.linearisation, Linearisation::Frozen);
        assert_eq!(c.qp_form, QpForm::Sparse);
        assert_eq!(c.q, [10.0, 10.0, 5.0]);
        assert_eq!(c.qp_solver, QpSolver::Dense);
        assert!(toml::from_str::<MpcConfig>("npp = 3").is_err());
        let c: MpcConfig =
            toml::from_str("qp_solver = \"dense\"\ndense_warm_start = \"primal\"").unwrap();
        assert_eq!(c.qp_solver, QpSolver::Dense);
        assert_eq!(c.dense_warm_start, WarmStart::Primal);
        assert!(c.validate().is_ok());
        assert!(toml::from_str::<MpcConfig>("qp_solver = \"osqp\"").is_err());
        let bad = MpcConfig {
            qp_form: QpForm::Sparse,
            ..c
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("mpc.qp_solver") && e.contains("sparse"), "{e}");
    }

    #[test]
    fn limits_validate_and_clamp() {
        let l = InputLimits::symmetric(5.0, 0.5, 1.0);
        assert!(l.validate().is_ok());
        assert_eq!(l.clamp(4.0, 3.0), 3.5);
        assert_eq!(l.clamp(-9.0, -4.8), -5.0);
        // far outside the range: step toward it at full rate
        assert_eq!(l.clamp(0.0, 7.0), 6.5);
        let bad = InputLimits {
            u_min_rad_s: 1.0,
            ..l
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("u_min_rad_s")
        );
    }

    #[test]
    fn corridor_steps_are_spread_and_end_at_np() {
        assert_eq!(corridor_steps(10, 3), vec![2, 6, 10]);
        assert_eq!(corridor_steps(10, 5), vec![2, 4, 6, 8, 10]);
        assert_eq!(corridor_steps(10, 9), (2..=10).collect::<Vec<_>>());
        assert_eq!(corridor_steps(10, 1), vec![10]);
        assert_eq!(corridor_steps(10, 0), Vec::<usize>::new());
        assert_eq!(corridor_steps(1, 1), vec![1]);
        assert_eq!(corridor_steps(40, 4), vec![2, 15, 27, 40]);
        for np in 2..50 {
            for p in 1..np {
                let s = corridor_steps(np, p);
                assert_eq!(s.len(), p, "np={np} p={p}");
                assert_eq!(*s.last().unwrap(), np);
                assert!(s.windows(2).all(|w| w[0] < w[1]) && s[0] >= 2 || p == 1);
            }
        }
    }
}
