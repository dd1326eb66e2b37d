//! What the service layer asks of the supervisor: whether it is ready (READY=1) and retuning it
//! between ticks on a reload (MPC weights, safety timeouts, estimator process noises).

use super::{Supervisor, SupervisorError, build_controller};
use crate::control::MpcConfig;
use crate::estimate::EstimatorConfig;
use crate::safety::SafetyConfig;

impl Supervisor {
    /// A complete sensor set has been decoded (both encoders, INS attitude, a position fix) and
    /// the pose source the controller runs on is initialised (the filter for MPC+KF/AKF). The
    /// controller itself is set up when the supervisor is built.
    pub fn sensors_ready(&self) -> bool {
        let pose = match self.cfg.controller.estimator() {
            Some(_) => self.filter.is_some(),
            None => self.latest.position.is_some() && self.latest.heading_rad.is_some(),
        };
        self.watch.complete() && pose
    }

    /// Applies the tunable values of a reload: the MPC cost weights (`q`, `r`, `rho`,
    /// `slack_linear_weight`; every other MPC field is kept), the safety timeouts
    /// (`*_timeout_s`, `dead_reckoning_s`, `command_max_age_s`, `fast_stop_ticks`; the start
    /// policy and counter tolerance are kept) and the estimator's process noises (the five
    /// `*_var_*` fields). Everything is validated before anything changes: on an error the
    /// supervisor is untouched.
    ///
    /// New weights rebuild the controller (a cold solver, no previous plan to fall back on for
    /// one tick); the route clock, mode, watchdog ages, command counters and filter state carry
    /// over unchanged.
    pub fn retune(
        &mut self,
        mpc: &MpcConfig,
        estimator: &EstimatorConfig,
        safety: &SafetyConfig,
    ) -> Result<(), SupervisorError> {
        let mut new_mpc = self.cfg.mpc.clone();
        new_mpc.q = mpc.q;
        new_mpc.r = mpc.r;
        new_mpc.rho = mpc.rho;
        new_mpc.slack_linear_weight = mpc.slack_linear_weight;
        let mut new_est = self.cfg.estimator;
        new_est.along_track_var_m2_per_m = estimator.along_track_var_m2_per_m;
        new_est.cross_track_var_m2_per_m = estimator.cross_track_var_m2_per_m;
        new_est.position_var_m2_per_s = estimator.position_var_m2_per_s;
        new_est.heading_var_rad2_per_s = estimator.heading_var_rad2_per_s;
        new_est.heading_var_rad2_per_rad = estimator.heading_var_rad2_per_rad;
        new_est.validate()?;
        let mut new_safety = safety.clone();
        new_safety.start = self.safety_start;
        super::check_safety(&new_safety, self.cfg.period)?;
        let controller = if new_mpc == self.cfg.mpc {
            None
        } else {
            let mut cfg = self.cfg.clone();
            cfg.mpc = new_mpc.clone();
            Some(build_controller(&cfg)?)
        };
        // Validated: from here on nothing fails.
        if let Some(f) = self.filter.as_mut() {
            f.set_process_noise(&new_est)?;
        }
        self.cfg.estimator = new_est;
        if let Some(c) = controller {
            self.mpc = c;
            self.cfg.mpc = new_mpc;
        }
        self.watch.retune(&new_safety);
        self.gate.set_max_age(&new_safety);
        self.fast_stop_ticks = new_safety.fast_stop_ticks;
        self.no_progress_timeout = super::no_progress_timeout(&new_safety);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::correction::Calibration;
    use crate::node::mission::{Mission, StartMode};
    use crate::scenario::Scenario;
    use crate::supervisor::ControllerChoice;

    fn sup(c: ControllerChoice) -> Supervisor {
        let m = Mission::new(
            Scenario::builtin("case1").expect("builtin"),
            None,
            StartMode::Flying,
        )
        .expect("mission");
        m.supervisor(
            c,
            true,
            &Calibration::paper_2024(),
            &SafetyConfig::default(),
            1.0,
        )
        .expect("supervisor")
    }

    #[test]
    fn weights_timeouts_and_noises_apply_and_structure_is_kept() {
        let mut s = sup(ControllerChoice::MpcKf);
        let mut mpc = s.config().mpc.clone();
        mpc.q = [40.0, 40.0, 5.0];
        mpc.np = 50; // structural: ignored by retune
        let mut est = s.config().estimator;
        est.position_var_m2_per_s = 0.02;
        est.history_s = 1.0; // structural: ignored
        let safety = SafetyConfig {
            encoder_timeout_s: 0.5,
            start: crate::safety::StartPolicy::Auto, // structural: ignored
            ..SafetyConfig::default()
        };
        s.retune(&mpc, &est, &safety).expect("valid");
        assert_eq!(s.config().mpc.q, [40.0, 40.0, 5.0]);
        assert_eq!(s.config().mpc.np, 10);
        assert_eq!(s.config().estimator.position_var_m2_per_s, 0.02);
        assert_eq!(s.config().estimator.history_s, 15.0);
        assert_eq!(s.safety_start, crate::safety::StartPolicy::Command);
    }

    #[test]
    fn an_invalid_retune_changes_nothing() {
        let mut s = sup(ControllerChoice::Mpc);
        let before_mpc = s.config().mpc.clone();
        let mut mpc = before_mpc.clone();
        mpc.q = [20.0, 20.0, 5.0];
        let est = s.config().estimator;
        let bad = SafetyConfig {
            encoder_timeout_s: 99.0,
            ..SafetyConfig::default()
        };
        assert!(s.retune(&mpc, &est, &bad).is_err());
        assert_eq!(
            s.config().mpc,
            before_mpc,
            "weights not applied with a bad timeout"
        );
        let short = SafetyConfig {
            command_max_age_s: 0.5,
            ..SafetyConfig::default()
        };
        let e = s
            .retune(&mpc, &est, &short)
            .expect_err("below the 1 s period");
        assert!(
            e.to_string().contains("shorter than the control period"),
            "{e}"
        );
    }
}
