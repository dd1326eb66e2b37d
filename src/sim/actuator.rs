//! Wheel-speed actuator: rate-limited first-order lag, integrated exactly over a held command.
//!
//! Dynamics: ω̇ = sign(e)·min(|e|/τ, a_max), e = clamp(u, ω_min, ω_max) − ω. For a constant
//! command this is a ramp at a_max until |e| = a_max·τ, then an exponential: both pieces have
//! closed forms, so the substep length does not change the response.

use super::truth::ActuatorConfig;

/// Exact response over one substep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LagStep {
    /// Wheel speed at the end of the substep.
    pub end_rad_s: f64,
    /// Time average over the substep (what the wheel angle and the track travel integrate).
    pub mean_rad_s: f64,
}

/// Rate-limited first-order lag with range limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lag {
    tau_s: f64,
    rate_rad_s2: f64,
    min_rad_s: f64,
    max_rad_s: f64,
    /// (h, e^(−h/τ), 1 − e^(−h/τ)) for the last full-substep decay: the runner's substep is
    /// constant, so outside rate-limited ramps no exponential is evaluated.
    cached: (f64, f64, f64),
}

impl Lag {
    /// Built from a validated config.
    pub fn new(cfg: &ActuatorConfig) -> Self {
        Self {
            tau_s: cfg.tau_s,
            rate_rad_s2: cfg.rate_limit_rad_s2,
            min_rad_s: cfg.min_rad_s,
            max_rad_s: cfg.max_rad_s,
            cached: (f64::NAN, 0.0, 0.0),
        }
    }

    /// Clamps a speed into the achievable range.
    pub fn clamp(&self, w_rad_s: f64) -> f64 {
        w_rad_s.clamp(self.min_rad_s, self.max_rad_s)
    }

    /// Advances from `w0_rad_s` toward `command_rad_s` for `h_s` seconds (`h_s` > 0).
    pub fn advance(&mut self, w0_rad_s: f64, command_rad_s: f64, h_s: f64) -> LagStep {
        let target = self.clamp(command_rad_s);
        let e0 = target - w0_rad_s;
        let dir = e0.signum();
        let a = self.rate_rad_s2;
        // Error magnitude below which the lag, not the rate limit, sets the slope.
        let e_lin = a * self.tau_s;
        let ramp_s = ((e0.abs() - e_lin) / a).max(0.0);
        if ramp_s >= h_s {
            let end = w0_rad_s + dir * a * h_s;
            return LagStep {
                end_rad_s: end,
                mean_rad_s: 0.5 * (w0_rad_s + end),
            };
        }
        // Ramp (possibly of zero length) then exponential decay of the remaining error.
        let w_ramp_end = w0_rad_s + dir * a * ramp_s;
        let ramp_integral = 0.5 * (w0_rad_s + w_ramp_end) * ramp_s;
        let rest_s = h_s - ramp_s;
        let e1 = target - w_ramp_end;
        let (end, rest_integral) = if self.tau_s > 0.0 {
            let (decay, one_minus) = self.decay(rest_s, ramp_s == 0.0);
            (
                target - e1 * decay,
                target * rest_s - e1 * self.tau_s * one_minus,
            )
        } else {
            (target, target * rest_s)
        };
        LagStep {
            end_rad_s: end,
            mean_rad_s: (ramp_integral + rest_integral) / h_s,
        }
    }
}

impl Lag {
    /// (e^(−t/τ), 1 − e^(−t/τ)); `cacheable` when `t` is a whole substep.
    fn decay(&mut self, t_s: f64, cacheable: bool) -> (f64, f64) {
        if cacheable && self.cached.0 == t_s {
            return (self.cached.1, self.cached.2);
        }
        let x = -t_s / self.tau_s;
        let d = (x.exp(), -x.exp_m1());
        if cacheable {
            self.cached = (t_s, d.0, d.1);
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lag(tau: f64, rate: f64) -> Lag {
        Lag::new(&ActuatorConfig {
            enabled: true,
            tau_s: tau,
            rate_limit_rad_s2: rate,
            min_rad_s: -6.0,
            max_rad_s: 6.0,
        })
    }

    #[test]
    fn step_reaches_63_percent_after_tau() {
        let mut l = lag(0.3, 1000.0);
        let mut w = 0.0;
        for _ in 0..30 {
            w = l.advance(w, 3.0, 0.01).end_rad_s;
        }
        let expect = 3.0 * (1.0 - (-1.0f64).exp());
        assert!((w - expect).abs() < 1e-12, "{w} vs {expect}");
        assert!((w / 3.0 - 0.632_120_558_8).abs() < 1e-9);
    }

    #[test]
    fn substep_length_does_not_change_the_response() {
        let mut l = lag(0.3, 2.0);
        let mut fine = 0.5;
        let mut fine_angle = 0.0;
        for _ in 0..3000 {
            let s = l.advance(fine, 5.0, 0.001);
            fine = s.end_rad_s;
            fine_angle += s.mean_rad_s * 0.001;
        }
        // Covers the ramp (1.95 s) and the exponential tail.
        let coarse = l.advance(0.5, 5.0, 3.0);
        assert!((fine - coarse.end_rad_s).abs() < 1e-12);
        assert!((fine_angle - 3.0 * coarse.mean_rad_s).abs() < 1e-11);
    }

    #[test]
    fn rate_limit_gives_a_ramp_then_lag() {
        let mut l = lag(0.3, 2.0);
        // Error 5 > a·τ = 0.6: ramp at 2 rad/s² for (5 − 0.6)/2 = 2.2 s.
        let s = l.advance(0.0, 5.0, 1.0);
        assert!((s.end_rad_s - 2.0).abs() < 1e-12 && (s.mean_rad_s - 1.0).abs() < 1e-12);
        let s = l.advance(0.0, 5.0, 2.2);
        assert!((s.end_rad_s - 4.4).abs() < 1e-12);
        // After the ramp the remaining 0.6 rad/s decays with τ.
        let s = l.advance(4.4, 5.0, 0.3);
        assert!((s.end_rad_s - (5.0 - 0.6 * (-1.0f64).exp())).abs() < 1e-12);
        // Downward too, and the range limit clamps the target.
        let s = l.advance(0.0, -50.0, 100.0);
        assert!((s.end_rad_s + 6.0).abs() < 1e-9);
    }

    #[test]
    fn zero_tau_is_a_pure_rate_limit() {
        let mut l = lag(0.0, 2.0);
        let s = l.advance(1.0, 2.0, 1.0);
        assert_eq!(s.end_rad_s, 2.0);
        // 0.5 s ramp (mean 1.5) then 0.5 s at 2.0.
        assert!((s.mean_rad_s - 1.75).abs() < 1e-12);
    }
}
