//! Polynomial arithmetic for calibration curves: evaluation, derivative, real roots on an interval, and the strict-monotonicity check.

use std::fmt;

use super::InputUnit;

/// Horner evaluation of Σ c_k x^k (coefficients ascending).
pub(crate) fn eval(c: &[f64], x: f64) -> f64 {
    c.iter().rev().fold(0.0, |acc, &ck| acc * x + ck)
}

/// Coefficients of the derivative, ascending.
pub(crate) fn derivative(c: &[f64]) -> Vec<f64> {
    c.iter()
        .enumerate()
        .skip(1)
        .map(|(k, &ck)| k as f64 * ck)
        .collect()
}

/// Drops zero leading (highest-power) coefficients so the length tells the true degree.
fn trimmed(c: &[f64]) -> &[f64] {
    let len = c.iter().rposition(|&ck| ck != 0.0).map_or(0, |i| i + 1);
    &c[..len]
}

/// All real roots of the polynomial in [a, b], ascending.
///
/// Roots of p lie between consecutive roots of p' (where p is monotone), so the roots of the
/// derivative split [a, b] into pieces with at most one sign change each, found by bisection.
/// Exact for any degree up to rounding; a root where p only touches zero is found when p
/// evaluates to exactly 0 at the critical point.
pub(crate) fn real_roots_in(c: &[f64], a: f64, b: f64) -> Vec<f64> {
    let c = trimmed(c);
    let mut roots = Vec::new();
    let ordered = a <= b;
    if c.len() < 2 || !ordered {
        return roots;
    }
    if c.len() == 2 {
        let r = -c[0] / c[1];
        if r >= a && r <= b {
            roots.push(r);
        }
        return roots;
    }
    let mut pts = vec![a];
    pts.extend(real_roots_in(&derivative(c), a, b));
    pts.push(b);
    for w in pts.windows(2) {
        let (u, v) = (w[0], w[1]);
        let fu = eval(c, u);
        let fv = eval(c, v);
        if fu == 0.0 {
            push_distinct(&mut roots, u);
        } else if fv != 0.0 && (fu < 0.0) != (fv < 0.0) {
            push_distinct(&mut roots, bisect(c, u, v, fu));
        }
    }
    if eval(c, b) == 0.0 {
        push_distinct(&mut roots, b);
    }
    roots
}

fn push_distinct(roots: &mut Vec<f64>, r: f64) {
    if roots.last() != Some(&r) {
        roots.push(r);
    }
}

/// Bisection to machine precision on [a, b] where p(a) = fa and p(b) differ in sign.
fn bisect(c: &[f64], mut a: f64, mut b: f64, mut fa: f64) -> f64 {
    for _ in 0..200 {
        let m = 0.5 * (a + b);
        if m <= a || m >= b {
            break;
        }
        let fm = eval(c, m);
        if fm == 0.0 {
            return m;
        }
        if (fm < 0.0) == (fa < 0.0) {
            a = m;
            fa = fm;
        } else {
            b = m;
        }
    }
    0.5 * (a + b)
}

/// How a calibration polynomial fails to be strictly increasing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TurnKind {
    /// f' < 0 already at the lower end of the range.
    DecreasingAtStart,
    /// f rises to a maximum and falls after it.
    Maximum,
    /// f' = 0 without a change of sign (flat point), or f is constant.
    Stationary,
}

/// Where and how f stops increasing: the first failing point over the range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Turn {
    /// Wheel speed of the failure, in `unit`.
    pub at: f64,
    pub unit: InputUnit,
    pub kind: TurnKind,
    /// f(at), m/s.
    pub speed_mps: f64,
    /// f'(at), m/s per `unit` (≈ 0 at a maximum or stationary point).
    pub slope: f64,
}

/// Six decimals without trailing zeros: enough to locate a turn, short enough to read.
fn short(x: f64) -> String {
    let s = format!("{x:.6}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        &s
    };
    if s == "-0" {
        "0".to_string()
    } else {
        s.to_string()
    }
}

impl fmt::Display for Turn {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (at, u, v) = (short(self.at), self.unit, short(self.speed_mps));
        match self.kind {
            TurnKind::DecreasingAtStart => write!(
                f,
                "f decreases already at the lower end {at} {u} (f = {v} m/s, f' = {} m/s per {u})",
                short(self.slope)
            ),
            TurnKind::Maximum => write!(
                f,
                "f turns at {at} {u}: it has a maximum there (f = {v} m/s) and decreases above it"
            ),
            TurnKind::Stationary => write!(f, "f is flat (f' = 0) at {at} {u} (f = {v} m/s)"),
        }
    }
}

/// Checks f' > 0 on the closed interval [lo, hi]; otherwise reports the first point where not.
///
/// f' > 0 throughout (not just "increasing") is required because the inverse is ill-posed
/// where the slope vanishes: a flat spot maps one track speed to a spread of wheel speeds.
pub(crate) fn check_increasing(c: &[f64], lo: f64, hi: f64, unit: InputUnit) -> Result<(), Turn> {
    let d = derivative(c);
    let turn = |at: f64, kind: TurnKind| Turn {
        at,
        unit,
        kind,
        speed_mps: eval(c, at),
        slope: eval(&d, at),
    };
    let d_lo = eval(&d, lo);
    if d_lo < 0.0 {
        return Err(turn(lo, TurnKind::DecreasingAtStart));
    }
    let roots: Vec<f64> = real_roots_in(&d, lo, hi)
        .into_iter()
        .filter(|&r| r > lo && r < hi)
        .collect();
    let mut pts = Vec::with_capacity(roots.len() + 2);
    pts.push(lo);
    pts.extend(&roots);
    pts.push(hi);
    for (i, w) in pts.windows(2).enumerate() {
        let (u, v) = (w[0], w[1]);
        let d_mid = eval(&d, 0.5 * (u + v));
        let u_is_zero = if i == 0 { d_lo == 0.0 } else { true };
        if u_is_zero || d_mid <= 0.0 {
            let kind = if d_mid < 0.0 {
                TurnKind::Maximum
            } else {
                TurnKind::Stationary
            };
            return Err(turn(u, kind));
        }
    }
    let d_hi = eval(&d, hi);
    if d_hi.is_nan() || d_hi <= 0.0 {
        return Err(turn(hi, TurnKind::Stationary));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eval_and_derivative() {
        let c = [1.0, -2.0, 3.0]; // 1 − 2x + 3x²
        assert_eq!(eval(&c, 2.0), 9.0);
        assert_eq!(derivative(&c), vec![-2.0, 6.0]);
        assert_eq!(eval(&[], 3.0), 0.0);
    }

    #[test]
    fn roots_of_a_quartic_with_four_real_roots() {
        // (x−1)(x−2)(x−3)(x−4) = 24 − 50x + 35x² − 10x³ + x⁴
        let c = [24.0, -50.0, 35.0, -10.0, 1.0];
        let r = real_roots_in(&c, 0.0, 5.0);
        assert_eq!(r.len(), 4);
        for (got, want) in r.iter().zip([1.0, 2.0, 3.0, 4.0]) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        assert_eq!(real_roots_in(&c, 1.5, 2.5).len(), 1);
        assert!(real_roots_in(&c, 4.5, 9.0).is_empty());
    }

    #[test]
    fn double_root_is_found() {
        // (x − 0.5)² touches zero at 0.5.
        let r = real_roots_in(&[0.25, -1.0, 1.0], 0.0, 1.0);
        assert_eq!(r, vec![0.5]);
    }

    #[test]
    fn increasing_polynomial_passes() {
        let paper = [0.041, 1.858, 0.165, 0.048, -0.002571];
        assert_eq!(
            check_increasing(&paper, 0.1, 0.8, InputUnit::RevPerS),
            Ok(())
        );
    }

    #[test]
    fn maximum_inside_range_is_located() {
        // f = 2x − x², f' = 2 − 2x: maximum at x = 1.
        let t = check_increasing(&[0.0, 2.0, -1.0], 0.2, 1.5, InputUnit::RadPerS);
        let t = t.err().unwrap_or_else(|| panic!("expected a turn"));
        assert_eq!(t.kind, TurnKind::Maximum);
        assert!((t.at - 1.0).abs() < 1e-12);
        assert!((t.speed_mps - 1.0).abs() < 1e-12);
        assert!(t.to_string().contains("turns at 1 rad/s"), "{t}");
    }

    #[test]
    fn flat_and_decreasing_cases() {
        // f = (x − 1)³ + 5: f' = 3(x − 1)² ≥ 0 with f'(1) = 0.
        let c = [4.0, 3.0, -3.0, 1.0];
        let t = check_increasing(&c, 0.5, 2.0, InputUnit::RadPerS).err();
        assert!(
            matches!(t, Some(t) if t.kind == TurnKind::Stationary && (t.at - 1.0).abs() < 1e-7)
        );
        // f = 3 − x decreases from the start.
        let t = check_increasing(&[3.0, -1.0], 0.5, 2.0, InputUnit::RadPerS).err();
        assert!(matches!(t, Some(t) if t.kind == TurnKind::DecreasingAtStart && t.at == 0.5));
        // Constant f.
        let t = check_increasing(&[3.0, 0.0], 0.5, 2.0, InputUnit::RadPerS).err();
        assert!(matches!(t, Some(t) if t.kind == TurnKind::Stationary));
        // f' = 0 exactly at the upper end: f = 2x − x² on [0, 1].
        let t = check_increasing(&[0.0, 2.0, -1.0], 0.0, 1.0, InputUnit::RadPerS).err();
        assert!(matches!(t, Some(t) if t.kind == TurnKind::Stationary && t.at == 1.0));
    }
}
