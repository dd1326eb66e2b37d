//! Steady-state detection: segments where the wheel speed holds within a band for a minimum time, averaged to one (ω, v) point with its spread.
//!
//! A segment is a maximal run of consecutive samples whose wheel speeds all lie in a band of
//! width 2·tolerance (every sample within ±tolerance of the band's middle) lasting at least
//! `settle_s + min_duration_s`. The first `settle_s` of it are dropped (the track speed may
//! still be settling behind the wheel), the rest is averaged. Runs that are too short are
//! transients; the search slides on by one sample so a hold is found wherever it starts.
//! Two neighbouring segments whose means differ by less than the tolerance are one hold split
//! by a glitch, and are merged. Averaging over a narrow band is unbiased to second order: v
//! follows f(ω) sample by sample, and f is nearly linear over ±tolerance.

use serde::Deserialize;

use super::csv_log::Sample;
use super::{CalibrateError, check};

/// Slack on time comparisons: logged times are decimal, so a 3 s hold may span 2.9999999 s.
const TIME_EPS_S: f64 = 1e-6;

/// Steady-state detection settings (CLI flags with these defaults).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SteadyConfig {
    /// Half-width of the wheel-speed band of a steady segment. 0.05 rad/s is 1.5 cm/s of
    /// track speed, ten times the encoder noise of the simulated test.
    pub tolerance_rad_s: f64,
    /// Shortest averaged part of a segment.
    pub min_duration_s: f64,
    /// Dropped from the start of every segment (a few actuator time constants τ ≈ 0.3 s).
    pub settle_s: f64,
    /// Segments slower than this (standstill) or reverse ones are not calibration points:
    /// the calibrated range must start above 0, and reverse needs its own branch.
    pub min_wheel_speed_rad_s: f64,
}

impl Default for SteadyConfig {
    fn default() -> Self {
        Self {
            tolerance_rad_s: 0.05,
            min_duration_s: 2.0,
            settle_s: 1.0,
            min_wheel_speed_rad_s: 0.05,
        }
    }
}

impl SteadyConfig {
    pub fn validate(&self) -> Result<(), CalibrateError> {
        check(
            "steady.tolerance_rad_s",
            self.tolerance_rad_s,
            1e-6,
            10.0,
            "1e-6..=10 rad/s",
        )?;
        check(
            "steady.min_duration_s",
            self.min_duration_s,
            0.0,
            3600.0,
            "0..=3600 s",
        )?;
        check("steady.settle_s", self.settle_s, 0.0, 3600.0, "0..=3600 s")?;
        check(
            "steady.min_wheel_speed_rad_s",
            self.min_wheel_speed_rad_s,
            1e-6,
            100.0,
            "1e-6..=100 rad/s",
        )
    }
}

/// One steady (ω, v) point: the mean of a steady segment, or a row of a reduced table.
#[derive(Debug, Clone, PartialEq)]
pub struct SteadyPoint {
    /// File it came from.
    pub origin: String,
    /// Lines of the first and last averaged sample (equal for a table row).
    pub first_line: usize,
    pub last_line: usize,
    /// Time span of the averaged samples (`None` for a table row).
    pub start_s: Option<f64>,
    pub end_s: Option<f64>,
    /// Samples averaged.
    pub samples: usize,
    pub wheel_speed_rad_s: f64,
    /// Sample standard deviations (`None` when unknown, e.g. a table without them).
    pub wheel_speed_std_rad_s: Option<f64>,
    pub track_speed_mps: f64,
    pub track_speed_std_mps: Option<f64>,
}

impl SteadyPoint {
    /// "file:12-90" (or "file:12") for messages.
    pub fn location(&self) -> String {
        if self.first_line == self.last_line {
            format!("{}:{}", self.origin, self.first_line)
        } else {
            format!("{}:{}-{}", self.origin, self.first_line, self.last_line)
        }
    }

    /// Standard error of the mean track speed, when the spread is known.
    pub fn track_speed_sem_mps(&self) -> Option<f64> {
        self.track_speed_std_mps
            .map(|s| s / (self.samples.max(1) as f64).sqrt())
    }
}

/// Why a steady segment is not a calibration point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exclusion {
    /// |ω| below `min_wheel_speed_rad_s`.
    Standstill,
    /// ω < 0: reverse calibration is not fitted.
    Reverse,
}

impl Exclusion {
    pub fn as_str(self) -> &'static str {
        match self {
            Exclusion::Standstill => "standstill",
            Exclusion::Reverse => "reverse (not calibrated)",
        }
    }
}

/// The reason to leave `p` out, if any.
pub fn exclusion(p: &SteadyPoint, cfg: &SteadyConfig) -> Option<Exclusion> {
    if p.wheel_speed_rad_s.abs() < cfg.min_wheel_speed_rad_s {
        Some(Exclusion::Standstill)
    } else if p.wheel_speed_rad_s < 0.0 {
        Some(Exclusion::Reverse)
    } else {
        None
    }
}

/// Segments found in one track's samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// One point per steady segment, in time order (standstill and reverse included).
    pub points: Vec<SteadyPoint>,
    /// Samples outside every averaged part (transients and settling).
    pub transient_samples: usize,
}

/// Running sums of a segment (merging two is adding them).
#[derive(Debug, Clone, Copy)]
struct Sums {
    first: usize,
    last: usize,
    n: usize,
    w: f64,
    w2: f64,
    v: f64,
    v2: f64,
}

impl Sums {
    /// Sums of deviations from a reference point (`w0`, `v0`) keep the variance accurate.
    fn of(samples: &[Sample], first: usize, last: usize, w0: f64, v0: f64) -> Self {
        let mut s = Sums {
            first,
            last,
            n: 0,
            w: 0.0,
            w2: 0.0,
            v: 0.0,
            v2: 0.0,
        };
        for x in &samples[first..=last] {
            let (dw, dv) = (x.wheel_speed_rad_s - w0, x.track_speed_mps - v0);
            s.n += 1;
            s.w += dw;
            s.w2 += dw * dw;
            s.v += dv;
            s.v2 += dv * dv;
        }
        s
    }

    fn mean_w(&self, w0: f64) -> f64 {
        w0 + self.w / self.n as f64
    }
}

/// Finds the steady segments of one track (samples in time order, as the parser returns them).
pub fn detect_steady(origin: &str, samples: &[Sample], cfg: &SteadyConfig) -> Detection {
    let n = samples.len();
    let band = 2.0 * cfg.tolerance_rad_s;
    let needed_s = cfg.settle_s + cfg.min_duration_s;
    let mut runs: Vec<(usize, usize)> = Vec::new();
    let mut i = 0;
    while i < n {
        let (mut lo, mut hi) = (samples[i].wheel_speed_rad_s, samples[i].wheel_speed_rad_s);
        let mut j = i;
        while j + 1 < n {
            let w = samples[j + 1].wheel_speed_rad_s;
            if hi.max(w) - lo.min(w) > band {
                break;
            }
            lo = lo.min(w);
            hi = hi.max(w);
            j += 1;
        }
        if samples[j].time_s - samples[i].time_s >= needed_s - TIME_EPS_S {
            // Drop the settling part.
            let t_keep = samples[i].time_s + cfg.settle_s - TIME_EPS_S;
            let first = (i..=j).find(|&k| samples[k].time_s >= t_keep).unwrap_or(j);
            runs.push((first, j));
            i = j + 1;
        } else {
            i += 1;
        }
    }
    // Deviations from the first sample of the track: speeds are O(1), so sums stay exact enough.
    let (w0, v0) = samples
        .first()
        .map_or((0.0, 0.0), |s| (s.wheel_speed_rad_s, s.track_speed_mps));
    let mut merged: Vec<Sums> = Vec::with_capacity(runs.len());
    for (first, last) in runs {
        let s = Sums::of(samples, first, last, w0, v0);
        if let Some(prev) = merged.last_mut() {
            let gap_s = samples[first].time_s - samples[prev.last].time_s;
            let close = (prev.mean_w(w0) - s.mean_w(w0)).abs() < cfg.tolerance_rad_s;
            if close && gap_s <= needed_s {
                *prev = Sums {
                    first: prev.first,
                    last: s.last,
                    n: prev.n + s.n,
                    w: prev.w + s.w,
                    w2: prev.w2 + s.w2,
                    v: prev.v + s.v,
                    v2: prev.v2 + s.v2,
                };
                continue;
            }
        }
        merged.push(s);
    }
    let averaged: usize = merged.iter().map(|s| s.n).sum();
    let points = merged
        .iter()
        .map(|s| {
            let nf = s.n as f64;
            let std = |sum: f64, sum2: f64| {
                if s.n < 2 {
                    0.0
                } else {
                    ((sum2 - sum * sum / nf) / (nf - 1.0)).max(0.0).sqrt()
                }
            };
            SteadyPoint {
                origin: origin.to_string(),
                first_line: samples[s.first].line,
                last_line: samples[s.last].line,
                start_s: Some(samples[s.first].time_s),
                end_s: Some(samples[s.last].time_s),
                samples: s.n,
                wheel_speed_rad_s: w0 + s.w / nf,
                wheel_speed_std_rad_s: Some(std(s.w, s.w2)),
                track_speed_mps: v0 + s.v / nf,
                track_speed_std_mps: Some(std(s.v, s.v2)),
            }
        })
        .collect();
    Detection {
        points,
        transient_samples: n - averaged,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 10 Hz samples of a staircase: `holds` of (duration, ω) with the inner points of a linear
    /// ramp of `ramp_s` between them; v = 0.33·ω + a small alternating ripple.
    fn staircase(holds: &[(f64, f64)], ramp_s: f64) -> Vec<Sample> {
        let mut out = Vec::new();
        let mut t = 0.0;
        let mut prev: Option<f64> = None;
        let push = |t: f64, w: f64, out: &mut Vec<Sample>| {
            let k = out.len();
            let ripple = if k.is_multiple_of(2) { 0.001 } else { -0.001 };
            out.push(Sample {
                line: k + 2,
                time_s: t,
                wheel_speed_rad_s: w,
                track_speed_mps: 0.33 * w + ripple,
            });
        };
        for &(d, w) in holds {
            if let Some(p) = prev {
                let steps = (ramp_s * 10.0).round() as usize;
                for s in 1..steps {
                    push(t, p + (w - p) * s as f64 / steps as f64, &mut out);
                    t += 0.1;
                }
            }
            let steps = (d * 10.0).round() as usize;
            for _ in 0..steps {
                push(t, w, &mut out);
                t += 0.1;
            }
            prev = Some(w);
        }
        out
    }

    #[test]
    fn finds_each_hold_and_averages_it() {
        let s = staircase(
            &[(5.0, 0.0), (6.0, 1.0), (6.0, 2.0), (2.0, 3.0), (6.0, 4.0)],
            0.5,
        );
        let d = detect_steady("t.csv", &s, &SteadyConfig::default());
        // The 2 s hold at 3 rad/s is shorter than settle 1 s + 2 s: a transient.
        let w: Vec<f64> = d.points.iter().map(|p| p.wheel_speed_rad_s).collect();
        assert_eq!(w.len(), 4, "{w:?}");
        for (got, want) in w.iter().zip([0.0, 1.0, 2.0, 4.0]) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        let p = &d.points[1];
        // 6 s hold at 10 Hz = 60 samples, the first 10 (1 s) dropped: 50 averaged.
        assert_eq!(p.samples, 50);
        assert!((p.track_speed_mps - 0.33).abs() < 1e-12);
        // Ripple ±0.001 alternating over 50 samples: std = 0.001·√(50/49).
        let sd = p.track_speed_std_mps.unwrap_or(f64::NAN);
        assert!((sd - 0.001 * (50.0f64 / 49.0).sqrt()).abs() < 1e-12, "{sd}");
        assert_eq!(p.wheel_speed_std_rad_s, Some(0.0));
        assert_eq!(
            p.location(),
            format!("t.csv:{}-{}", p.first_line, p.last_line)
        );
        let averaged: usize = d.points.iter().map(|p| p.samples).sum();
        assert_eq!(d.transient_samples, s.len() - averaged);
        // Hold 1 starts at 5.0 + 0.4 s of ramp; settling ends 1 s later.
        assert!((p.start_s.unwrap_or(0.0) - 6.4).abs() < 1e-9);
    }

    #[test]
    fn glitch_splits_are_merged_and_slow_ramps_are_not_steady() {
        let mut s = staircase(&[(12.0, 2.0)], 0.0);
        // One encoder glitch in the middle of the hold.
        s[60].wheel_speed_rad_s = 2.5;
        let d = detect_steady("t.csv", &s, &SteadyConfig::default());
        assert_eq!(d.points.len(), 1, "{:?}", d.points);
        // 0..59 minus 10 settling, 61..119 minus 10 settling.
        assert_eq!(d.points[0].samples, 50 + 49);
        // A ramp of 0.5 rad/s per s leaves the ±0.05 band after 0.2 s: never steady.
        let ramp: Vec<Sample> = (0..200)
            .map(|k| Sample {
                line: k + 2,
                time_s: 0.1 * k as f64,
                wheel_speed_rad_s: 0.05 * k as f64,
                track_speed_mps: 0.0,
            })
            .collect();
        let d = detect_steady("t.csv", &ramp, &SteadyConfig::default());
        assert!(d.points.is_empty());
        assert_eq!(d.transient_samples, 200);
        assert!(
            detect_steady("t.csv", &[], &SteadyConfig::default())
                .points
                .is_empty()
        );
    }

    #[test]
    fn standstill_and_reverse_are_excluded() {
        let cfg = SteadyConfig::default();
        let s = staircase(&[(5.0, 0.0), (5.0, -1.0), (5.0, 1.0)], 1.0);
        let d = detect_steady("t.csv", &s, &cfg);
        let why: Vec<Option<Exclusion>> = d.points.iter().map(|p| exclusion(p, &cfg)).collect();
        assert_eq!(
            why,
            vec![Some(Exclusion::Standstill), Some(Exclusion::Reverse), None]
        );
    }

    #[test]
    fn config_validation_names_the_field() {
        let c = SteadyConfig {
            tolerance_rad_s: 0.0,
            ..SteadyConfig::default()
        };
        let msg = c
            .validate()
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            msg.contains("steady.tolerance_rad_s = 0 is out of range"),
            "{msg}"
        );
    }
}
