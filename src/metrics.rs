//! Tracking and timing statistics of a run. The paper's "squared deviation" is undefined, so every
//! figure here says what it is: RMS, max and mean-squared position deviation, lateral and
//! longitudinal RMS, and compute-time percentiles.

use crate::model::Pose;
use serde::Serialize;

/// Deviation of the true pose from the reference sample of the same cycle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Deviation {
    /// Euclidean position error ‖p − p_r‖.
    pub position_m: f64,
    /// Along the reference heading (positive = ahead).
    pub longitudinal_m: f64,
    /// Across the reference heading (positive = left of the reference).
    pub lateral_m: f64,
}

impl Deviation {
    pub fn of(truth: &Pose, reference: &Pose) -> Self {
        let (lon, lat) = truth.along_cross_error(reference);
        Self {
            position_m: truth.distance_to(reference),
            longitudinal_m: lon,
            lateral_m: lat,
        }
    }
}

/// Summary of position deviation over a run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct TrackingMetrics {
    pub rms_m: f64,
    pub max_m: f64,
    pub mean_sq_m2: f64,
    pub lat_rms_m: f64,
    pub lat_max_m: f64,
    pub lon_rms_m: f64,
}

impl TrackingMetrics {
    pub fn from_deviations(devs: &[Deviation]) -> Self {
        if devs.is_empty() {
            return Self::default();
        }
        let n = devs.len() as f64;
        let ms = devs.iter().map(|d| d.position_m.powi(2)).sum::<f64>() / n;
        let lat_ms = devs.iter().map(|d| d.lateral_m.powi(2)).sum::<f64>() / n;
        let lon_ms = devs.iter().map(|d| d.longitudinal_m.powi(2)).sum::<f64>() / n;
        Self {
            rms_m: ms.sqrt(),
            max_m: devs.iter().map(|d| d.position_m).fold(0.0, f64::max),
            mean_sq_m2: ms,
            lat_rms_m: lat_ms.sqrt(),
            lat_max_m: devs.iter().map(|d| d.lateral_m.abs()).fold(0.0, f64::max),
            lon_rms_m: lon_ms.sqrt(),
        }
    }
}

/// Signed distance from the vehicle's rectangular footprint (length × width, centred on the pose)
/// to the boundary of a circular obstacle: negative means the footprint overlaps it.
pub fn footprint_clearance(
    pose: &Pose,
    length_m: f64,
    width_m: f64,
    centre: (f64, f64),
    radius_m: f64,
) -> f64 {
    let (s, c) = pose.heading_rad.sin_cos();
    let (dx, dy) = (centre.0 - pose.x_m, centre.1 - pose.y_m);
    let (bx, by) = ((c * dx + s * dy).abs(), (-s * dx + c * dy).abs());
    let (ox, oy) = (bx - length_m / 2.0, by - width_m / 2.0);
    let to_rect = if ox <= 0.0 && oy <= 0.0 {
        ox.max(oy)
    } else {
        ox.max(0.0).hypot(oy.max(0.0))
    };
    to_rect - radius_m
}

/// Compute-time statistics of the controller step, seconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct TimingStats {
    pub total_s: f64,
    pub median_s: f64,
    pub p99_s: f64,
    pub max_s: f64,
}

impl TimingStats {
    pub fn from_samples(samples: &[f64]) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        let mut v = samples.to_vec();
        v.sort_by(f64::total_cmp);
        Self {
            total_s: v.iter().sum(),
            median_s: percentile_sorted(&v, 50.0),
            p99_s: percentile_sorted(&v, 99.0),
            max_s: *v.last().unwrap_or(&0.0),
        }
    }
}

/// Linear-interpolated percentile (numpy's default) of sorted data.
pub fn percentile_sorted(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        1 => sorted[0],
        n => {
            let pos = q.clamp(0.0, 100.0) / 100.0 * (n - 1) as f64;
            let lo = pos.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_of_known_deviations() {
        let r = Pose::new(0.0, 0.0, 0.0);
        let devs: Vec<_> = [Pose::new(0.3, 0.4, 0.0), Pose::new(0.0, -0.1, 0.0)]
            .iter()
            .map(|p| Deviation::of(p, &r))
            .collect();
        let m = TrackingMetrics::from_deviations(&devs);
        assert!((m.max_m - 0.5).abs() < 1e-12);
        assert!((m.mean_sq_m2 - (0.25 + 0.01) / 2.0).abs() < 1e-12);
        assert!((m.rms_m - m.mean_sq_m2.sqrt()).abs() < 1e-12);
        assert!((m.lat_rms_m - ((0.16 + 0.01) / 2.0f64).sqrt()).abs() < 1e-12);
        assert!((m.lon_rms_m - (0.09 / 2.0f64).sqrt()).abs() < 1e-12);
        assert!((m.lat_max_m - 0.4).abs() < 1e-12);
    }

    #[test]
    fn footprint_clearance_of_known_layouts() {
        let p = Pose::new(0.0, 0.0, 0.0);
        // Circle ahead of the 8.8 m × 4.8 m body: 10 − 4.4 − 1.
        assert!((footprint_clearance(&p, 8.8, 4.8, (10.0, 0.0), 1.0) - 4.6).abs() < 1e-12);
        // Beside it: 5 − 2.4 − 1.
        assert!((footprint_clearance(&p, 8.8, 4.8, (0.0, -5.0), 1.0) - 1.6).abs() < 1e-12);
        // Off a corner: distance to the corner (4.4, 2.4).
        let d = footprint_clearance(&p, 8.8, 4.8, (7.4, 6.4), 0.0);
        assert!((d - 5.0).abs() < 1e-12);
        // Turned 90°: the length now lies along y.
        let q = Pose::new(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        assert!((footprint_clearance(&q, 8.8, 4.8, (0.0, 10.0), 1.0) - 4.6).abs() < 1e-9);
        // Centre inside the body: negative.
        assert!(footprint_clearance(&p, 8.8, 4.8, (1.0, 0.0), 0.5) < 0.0);
    }

    #[test]
    fn percentiles_match_numpy_convention() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert!((percentile_sorted(&v, 50.0) - 50.5).abs() < 1e-12);
        assert!((percentile_sorted(&v, 99.0) - 99.01).abs() < 1e-9);
        let t = TimingStats::from_samples(&[3.0, 1.0, 2.0]);
        assert_eq!((t.total_s, t.median_s, t.max_s), (6.0, 2.0, 3.0));
    }
}
