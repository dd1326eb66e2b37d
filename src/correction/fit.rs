//! Weighted least-squares polynomial fit v_real = f(ω) of the chassis test (Eq. 22), with input scaling and SVD.
//!
//! The design matrix is built in the scaled variable t = (x − c)/s ∈ [−1, 1]: a raw Vandermonde
//! matrix of wheel speeds is hopelessly conditioned for high degree or offset ranges (x in
//! [100, 200] at degree 6 has a condition number above 1e17), the scaled one stays small.
//! The result is converted back to ascending powers of the unscaled x for the calibration file.

use nalgebra::{DMatrix, DVector};

use super::poly::eval;
use super::{CorrectionError, InputUnit};

/// Highest degree accepted by [`fit_polynomial`] (and by calibration files).
pub const MAX_FIT_DEGREE: usize = 12;

/// Scaled design matrices with a larger condition number are treated as singular.
const CONDITION_LIMIT: f64 = 1e10;

/// Result of a polynomial fit.
#[derive(Debug, Clone, PartialEq)]
pub struct PolyFit {
    /// Unit of the wheel speeds the fit was given.
    pub input_unit: InputUnit,
    /// Coefficients of f in ascending powers of the unscaled wheel speed in `input_unit`.
    pub coefficients: Vec<f64>,
    /// Number of points with positive weight (the ones that shaped the fit).
    pub points: usize,
    /// Smallest and largest wheel speed among those points, in `input_unit`.
    pub input_range: (f64, f64),
    /// y_i − f(x_i) for every input point, including zero-weight ones (for reweighting).
    pub residuals_mps: Vec<f64>,
    /// Unweighted RMS of the residuals over the positive-weight points.
    pub rms_residual_mps: f64,
    /// Largest |residual| over the positive-weight points.
    pub max_residual_mps: f64,
    /// 1 − SS_res/SS_tot over the positive-weight points; `None` when all their speeds are equal.
    pub r_squared: Option<f64>,
    /// Condition number of the scaled, weighted design matrix.
    pub condition_number: f64,
}

/// Least-squares fit of `speed_mps ≈ f(wheel_speed)` with f of `degree`, optionally weighted.
///
/// Minimises Σ wᵢ (f(xᵢ) − yᵢ)² (all wᵢ = 1 without weights). A weight of 0 drops a point, so an
/// IRLS/Huber loop can call this repeatedly with weights computed from `residuals_mps`.
pub fn fit_polynomial(
    wheel_speed: &[f64],
    speed_mps: &[f64],
    degree: usize,
    input_unit: InputUnit,
    weights: Option<&[f64]>,
) -> Result<PolyFit, CorrectionError> {
    if degree > MAX_FIT_DEGREE {
        return Err(CorrectionError::DegreeOutOfRange {
            degree,
            max: MAX_FIT_DEGREE,
        });
    }
    let n = wheel_speed.len();
    if speed_mps.len() != n {
        return Err(CorrectionError::LengthMismatch {
            what: "speed_mps",
            got: speed_mps.len(),
            expected: n,
        });
    }
    if let Some(w) = weights
        && w.len() != n
    {
        return Err(CorrectionError::LengthMismatch {
            what: "weights",
            got: w.len(),
            expected: n,
        });
    }
    let needed = degree + 1;
    check_finite("wheel_speed", wheel_speed)?;
    check_finite("speed_mps", speed_mps)?;
    if let Some(w) = weights {
        for (index, &value) in w.iter().enumerate() {
            if !(value.is_finite() && value >= 0.0) {
                return Err(CorrectionError::InvalidWeight { index, value });
            }
        }
    }
    let weight = |i: usize| weights.map_or(1.0, |w| w[i]);
    let used: Vec<usize> = (0..n).filter(|&i| weight(i) > 0.0).collect();
    if used.len() < needed {
        return Err(CorrectionError::TooFewPoints {
            points: used.len(),
            degree,
            needed,
        });
    }
    let mut xs: Vec<f64> = used.iter().map(|&i| wheel_speed[i]).collect();
    xs.sort_by(f64::total_cmp);
    xs.dedup();
    if xs.len() < needed {
        return Err(CorrectionError::Singular {
            distinct: xs.len(),
            degree,
            needed,
        });
    }
    let (x_min, x_max) = (xs[0], xs[xs.len() - 1]);
    let centre = 0.5 * (x_min + x_max);
    let half_span = 0.5 * (x_max - x_min);
    // Degree 0 with a single distinct x has no span; any scale works then.
    let scale = if half_span > 0.0 { half_span } else { 1.0 };

    let m = used.len();
    let mut a = DMatrix::<f64>::zeros(m, needed);
    let mut b = DVector::<f64>::zeros(m);
    for (row, &i) in used.iter().enumerate() {
        let sw = weight(i).sqrt();
        let t = (wheel_speed[i] - centre) / scale;
        let mut p = sw;
        for col in 0..needed {
            a[(row, col)] = p;
            p *= t;
        }
        b[row] = sw * speed_mps[i];
    }
    let svd = a.svd(true, true);
    let s_max = svd.singular_values.max();
    let s_min = svd.singular_values.min();
    let condition = if s_min > 0.0 {
        s_max / s_min
    } else {
        f64::INFINITY
    };
    if condition.is_nan() || condition > CONDITION_LIMIT {
        return Err(CorrectionError::IllConditioned {
            degree,
            condition,
            limit: CONDITION_LIMIT,
        });
    }
    let q = svd
        .solve(&b, 0.0)
        .map_err(|_| CorrectionError::IllConditioned {
            degree,
            condition,
            limit: CONDITION_LIMIT,
        })?;
    let coefficients = unscale(q.as_slice(), centre, scale);

    let residuals_mps: Vec<f64> = wheel_speed
        .iter()
        .zip(speed_mps)
        .map(|(&x, &y)| y - eval(&coefficients, x))
        .collect();
    let (mut ss_res, mut max_abs, mut mean) = (0.0_f64, 0.0_f64, 0.0_f64);
    for &i in &used {
        ss_res += residuals_mps[i] * residuals_mps[i];
        max_abs = max_abs.max(residuals_mps[i].abs());
        mean += speed_mps[i];
    }
    mean /= m as f64;
    let ss_tot: f64 = used.iter().map(|&i| (speed_mps[i] - mean).powi(2)).sum();
    let r_squared = (ss_tot > 0.0).then(|| 1.0 - ss_res / ss_tot);
    Ok(PolyFit {
        input_unit,
        coefficients,
        points: m,
        input_range: (x_min, x_max),
        residuals_mps,
        rms_residual_mps: (ss_res / m as f64).sqrt(),
        max_residual_mps: max_abs,
        r_squared,
        condition_number: condition,
    })
}

fn check_finite(what: &'static str, values: &[f64]) -> Result<(), CorrectionError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(CorrectionError::NonFiniteInput {
            what,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

/// Σ q_j ((x − c)/s)^j expanded into ascending powers of x (Horner over polynomials).
fn unscale(q: &[f64], centre: f64, scale: f64) -> Vec<f64> {
    let (alpha, beta) = (-centre / scale, 1.0 / scale); // t = α + βx
    let mut p: Vec<f64> = Vec::with_capacity(q.len());
    for &qj in q.iter().rev() {
        // p ← p·(α + βx) + q_j
        let mut next = vec![0.0; p.len() + 1];
        for (k, &pk) in p.iter().enumerate() {
            next[k] += alpha * pk;
            next[k + 1] += beta * pk;
        }
        next[0] += qj;
        p = next;
    }
    p.truncate(q.len());
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};
    use std::f64::consts::TAU;

    const PAPER: [f64; 5] = [0.041, 1.858, 0.165, 0.048, -0.002571];

    fn sample(c: &[f64], xs: &[f64]) -> Vec<f64> {
        xs.iter().map(|&x| eval(c, x)).collect()
    }

    fn fitted(x: &[f64], y: &[f64], d: usize, u: InputUnit, w: Option<&[f64]>) -> PolyFit {
        match fit_polynomial(x, y, d, u, w) {
            Ok(f) => f,
            Err(e) => panic!("fit failed: {e}"),
        }
    }

    #[test]
    fn exact_data_recovers_paper_coefficients() {
        // The paper's m = 8 chassis-test points, noise free.
        let xs: Vec<f64> = (0..8).map(|i| 0.1 + 0.1 * i as f64).collect();
        let fit = fitted(&xs, &sample(&PAPER, &xs), 4, InputUnit::RevPerS, None);
        for (got, want) in fit.coefficients.iter().zip(PAPER) {
            assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        }
        assert!(fit.rms_residual_mps < 1e-13);
        assert!(fit.max_residual_mps < 1e-13);
        assert!(matches!(fit.r_squared, Some(r) if (r - 1.0).abs() < 1e-12));
        assert_eq!(fit.points, 8);
        assert_eq!(fit.input_range, (0.1, 0.8));
    }

    #[test]
    fn both_units_describe_the_same_curve() {
        let rev: Vec<f64> = (0..8).map(|i| 0.1 + 0.1 * i as f64).collect();
        let rad: Vec<f64> = rev.iter().map(|x| x * TAU).collect();
        let y = sample(&PAPER, &rev);
        let fit_rad = fitted(&rad, &y, 4, InputUnit::RadPerS, None);
        assert_eq!(fit_rad.input_unit, InputUnit::RadPerS);
        // c_k(rad/s) = c_k(rev/s) / (2π)^k.
        for (k, (got, want)) in fit_rad.coefficients.iter().zip(PAPER).enumerate() {
            let want = want / TAU.powi(k as i32);
            assert!(
                (got - want).abs() < 1e-9 * want.abs().max(1e-3),
                "k={k}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn noisy_data_recovers_coefficients_within_their_standard_errors() {
        // 200 points over the calibrated range with σ = 5 mm/s (seeded). The tolerance per
        // coefficient is 4 standard errors, σ·sqrt(diag((VᵀV)⁻¹)) of this very design: a
        // correct least-squares fit misses it with probability < 1e-4 per coefficient.
        let sigma = 0.005;
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let noise = Normal::new(0.0, sigma).unwrap_or_else(|e| panic!("{e}"));
        let xs: Vec<f64> = (0..200).map(|i| 0.1 + 0.7 * i as f64 / 199.0).collect();
        let y: Vec<f64> = xs
            .iter()
            .map(|&x| eval(&PAPER, x) + noise.sample(&mut rng))
            .collect();
        let fit = fitted(&xs, &y, 4, InputUnit::RevPerS, None);
        let v = DMatrix::from_fn(xs.len(), 5, |i, k| xs[i].powi(k as i32));
        let cov = match (v.transpose() * &v).try_inverse() {
            Some(c) => c,
            None => panic!("normal matrix singular"),
        };
        for k in 0..5 {
            let se = sigma * cov[(k, k)].sqrt();
            let err = (fit.coefficients[k] - PAPER[k]).abs();
            assert!(
                err < 4.0 * se,
                "k={k}: error {err:.3e} > 4 se = {:.3e}",
                4.0 * se
            );
        }
        // The residual RMS estimates σ (n − 5 = 195 degrees of freedom: ±15 % is > 2.9 sd).
        assert!(
            (fit.rms_residual_mps / sigma - 1.0).abs() < 0.15,
            "{}",
            fit.rms_residual_mps
        );
        assert!(fit.max_residual_mps < 5.0 * sigma);
        assert!(matches!(fit.r_squared, Some(r) if r > 0.999));
    }

    #[test]
    fn degree_six_on_offset_range_is_well_conditioned() {
        // f(x) = Σ a_k ((x)/150)^k with O(1) a_k, sampled on [100, 200].
        let a = [0.5, -1.0, 2.0, 0.75, -0.5, 0.25, 0.125];
        let c: Vec<f64> = a
            .iter()
            .enumerate()
            .map(|(k, ak)| ak / 150f64.powi(k as i32))
            .collect();
        let xs: Vec<f64> = (0..25).map(|i| 100.0 + 100.0 * i as f64 / 24.0).collect();
        let fit = fitted(&xs, &sample(&c, &xs), 6, InputUnit::RadPerS, None);
        for (k, (got, want)) in fit.coefficients.iter().zip(&c).enumerate() {
            let rel = ((got - want) / want).abs();
            assert!(rel < 1e-8, "k={k}: {got:e} vs {want:e} (rel {rel:.1e})");
        }
        assert!(fit.condition_number < 1e3, "{}", fit.condition_number);
        // Without the scaling the same design would be numerically singular.
        let raw = DMatrix::from_fn(xs.len(), 7, |i, k| xs[i].powi(k as i32));
        let sv = raw.singular_values();
        assert!(sv.max() / sv.min() > 1e14);
    }

    #[test]
    fn weights_drop_an_outlier() {
        let xs: Vec<f64> = (0..10).map(|i| 0.1 + 0.07 * i as f64).collect();
        let mut y = sample(&PAPER, &xs);
        y[4] += 0.3;
        let mut w = vec![1.0; 10];
        w[4] = 0.0;
        let fit = fitted(&xs, &y, 4, InputUnit::RevPerS, Some(&w));
        for (got, want) in fit.coefficients.iter().zip(PAPER) {
            assert!((got - want).abs() < 1e-9);
        }
        assert_eq!(fit.points, 9);
        assert!((fit.residuals_mps[4] - 0.3).abs() < 1e-9);
        assert!(fit.max_residual_mps < 1e-12);
        // With equal weights the outlier pulls the curve.
        let unweighted = fitted(&xs, &y, 4, InputUnit::RevPerS, None);
        assert!(unweighted.max_residual_mps > 0.1);
    }

    #[test]
    fn bad_inputs_are_rejected_with_typed_errors() {
        let u = InputUnit::RevPerS;
        let x = [0.1, 0.2, 0.3, 0.4, 0.5];
        let y = [0.2, 0.4, 0.6, 0.8, 1.0];
        assert_eq!(
            fit_polynomial(&x[..4], &y[..4], 4, u, None),
            Err(CorrectionError::TooFewPoints {
                points: 4,
                degree: 4,
                needed: 5
            })
        );
        assert_eq!(
            fit_polynomial(&x, &y[..4], 1, u, None),
            Err(CorrectionError::LengthMismatch {
                what: "speed_mps",
                got: 4,
                expected: 5
            })
        );
        let mut xn = x;
        xn[2] = f64::NAN;
        assert!(matches!(
            fit_polynomial(&xn, &y, 1, u, None),
            Err(CorrectionError::NonFiniteInput {
                what: "wheel_speed",
                index: 2,
                ..
            })
        ));
        let mut yi = y;
        yi[1] = f64::INFINITY;
        assert!(matches!(
            fit_polynomial(&x, &yi, 1, u, None),
            Err(CorrectionError::NonFiniteInput {
                what: "speed_mps",
                index: 1,
                ..
            })
        ));
        // Five points but only three distinct wheel speeds: degree 3 is singular.
        let xd = [0.1, 0.1, 0.2, 0.2, 0.3];
        assert_eq!(
            fit_polynomial(&xd, &y, 3, u, None),
            Err(CorrectionError::Singular {
                distinct: 3,
                degree: 3,
                needed: 4
            })
        );
        // Nearly coincident wheel speeds: numerically singular.
        let xc = [0.1, 0.1 + 1e-12, 0.2, 0.2 + 1e-12, 0.3];
        assert!(matches!(
            fit_polynomial(&xc, &y, 3, u, None),
            Err(CorrectionError::IllConditioned { degree: 3, .. })
        ));
        assert_eq!(
            fit_polynomial(&x, &y, 1, u, Some(&[1.0, -1.0, 1.0, 1.0, 1.0])),
            Err(CorrectionError::InvalidWeight {
                index: 1,
                value: -1.0
            })
        );
        assert_eq!(
            fit_polynomial(&x, &y, 13, u, None),
            Err(CorrectionError::DegreeOutOfRange {
                degree: 13,
                max: MAX_FIT_DEGREE
            })
        );
        // Zero weights count as missing points.
        assert_eq!(
            fit_polynomial(&x, &y, 3, u, Some(&[1.0, 0.0, 1.0, 0.0, 1.0])),
            Err(CorrectionError::TooFewPoints {
                points: 3,
                degree: 3,
                needed: 4
            })
        );
    }

    #[test]
    fn degree_zero_is_the_mean() {
        let fit = fitted(
            &[0.3, 0.3, 0.3],
            &[1.0, 2.0, 3.0],
            0,
            InputUnit::RevPerS,
            None,
        );
        assert_eq!(fit.coefficients.len(), 1);
        assert!((fit.coefficients[0] - 2.0).abs() < 1e-15);
        assert!((fit.rms_residual_mps - (2.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert!(matches!(fit.r_squared, Some(r) if r.abs() < 1e-15));
    }
}
