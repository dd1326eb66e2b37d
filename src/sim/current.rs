//! Ocean current felt by the vehicle: constant drift plus a 2-D first-order Gauss–Markov process.
//!
//! Each Gauss–Markov component follows dg = −g/τ dt + σ√(2/τ) dW, discretised exactly:
//! g(t+h) = e^(−h/τ) g(t) + σ √(1 − e^(−2h/τ)) n, n ~ N(0,1). It starts from its stationary
//! distribution, so statistics do not depend on when a run begins.

use super::truth::CurrentConfig;
use super::{Stream, stream_rng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// The current process; velocities are already scaled by the coupling factor.
#[derive(Debug, Clone)]
pub struct Current {
    drift_mps: [f64; 2],
    gm_mps: [f64; 2],
    tau_s: f64,
    sigma_mps: f64,
    coupling: f64,
    /// (h, e^(−h/τ), σ√(1 − e^(−2h/τ))) of the last substep length: the runner's substep is
    /// constant, so the exponentials are computed once.
    cached: (f64, f64, f64),
    rng: ChaCha8Rng,
}

impl Current {
    /// A process for a validated config, seeded from the run seed.
    pub fn new(cfg: &CurrentConfig, seed: u64) -> Self {
        let mut rng = stream_rng(seed, Stream::Current);
        let dir = cfg.direction_deg.to_radians();
        let sigma = cfg.gauss_markov_sigma_mps;
        let n0: f64 = StandardNormal.sample(&mut rng);
        let n1: f64 = StandardNormal.sample(&mut rng);
        Self {
            drift_mps: [cfg.drift_mps * dir.cos(), cfg.drift_mps * dir.sin()],
            gm_mps: [sigma * n0, sigma * n1],
            tau_s: cfg.gauss_markov_tau_s,
            sigma_mps: sigma,
            coupling: cfg.coupling,
            cached: (f64::NAN, 0.0, 0.0),
            rng,
        }
    }

    /// (east, north) velocity transmitted to the vehicle now.
    pub fn velocity_mps(&self) -> [f64; 2] {
        [
            self.coupling * (self.drift_mps[0] + self.gm_mps[0]),
            self.coupling * (self.drift_mps[1] + self.gm_mps[1]),
        ]
    }

    /// Advances the Gauss–Markov part by `h_s` (> 0).
    pub fn advance(&mut self, h_s: f64) {
        if self.cached.0 != h_s {
            let phi = (-h_s / self.tau_s).exp();
            let q = self.sigma_mps * (-(-2.0 * h_s / self.tau_s).exp_m1()).sqrt();
            self.cached = (h_s, phi, q);
        }
        let (_, phi, q) = self.cached;
        for g in &mut self.gm_mps {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            *g = phi * *g + q * n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_markov_has_configured_sigma_and_correlation_time() {
        let cfg = CurrentConfig {
            drift_mps: 0.0,
            ..CurrentConfig::default()
        };
        let mut c = Current::new(&cfg, 3);
        let h = 10.0;
        let n = 300_000;
        let lag = (cfg.gauss_markov_tau_s / h) as usize;
        let mut xs = Vec::with_capacity(n);
        for _ in 0..n {
            xs.push(c.velocity_mps()[0]);
            c.advance(h);
        }
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let cov = (0..n - lag)
            .map(|i| (xs[i] - mean) * (xs[i + lag] - mean))
            .sum::<f64>()
            / (n - lag) as f64;
        assert!(mean.abs() < 0.002, "mean {mean}");
        assert!((var.sqrt() - 0.02).abs() < 0.001, "std {}", var.sqrt());
        let rho = cov / var;
        assert!((rho - (-1.0f64).exp()).abs() < 0.04, "rho(τ) = {rho}");
    }

    #[test]
    fn drift_direction_and_coupling() {
        let cfg = CurrentConfig {
            gauss_markov_sigma_mps: 0.0,
            direction_deg: 90.0,
            coupling: 0.5,
            ..CurrentConfig::default()
        };
        let v = Current::new(&cfg, 0).velocity_mps();
        assert!(v[0].abs() < 1e-15 && (v[1] - 0.025).abs() < 1e-15, "{v:?}");
    }
}
