//! Tests of the dense interior-point solver on its own: kernels against nalgebra, random
//! feasible QPs against Clarabel and a certified active-set solution, the typed statuses.

use super::*;
use crate::control::testref::{certified_from, clarabel_tight};
use clarabel::solver::SolverStatus;
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Random strictly convex QP with a known interior point z0 (so it is feasible) and some
/// rows made active at z0 (b = A z0 exactly) so the optimum sits on constraints: at most
/// n/2 of them, or with `degenerate` ~30 % of all rows (often more than n: a degenerate
/// vertex with non-unique multipliers).
fn random_qp(
    n: usize,
    m: usize,
    seed: u64,
    degenerate: bool,
) -> (DMatrix<f64>, DVector<f64>, DMatrix<f64>, DVector<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let g = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
    let p = &g * g.transpose() + DMatrix::identity(n, n) * 0.1;
    let q = DVector::from_fn(n, |_, _| rng.random_range(-10.0..10.0));
    let a = DMatrix::from_fn(m, n, |_, _| {
        if rng.random_bool(0.4) {
            rng.random_range(-2.0..2.0)
        } else {
            0.0
        }
    });
    let z0 = DVector::from_fn(n, |_, _| rng.random_range(-1.0..1.0));
    let az0 = &a * &z0;
    let mut tight = 0;
    let b = DVector::from_fn(m, |i, _| {
        let make_tight = rng.random_bool(0.3) && (degenerate || tight < n / 2);
        tight += usize::from(make_tight);
        az0[i]
            + if make_tight {
                0.0
            } else {
                rng.random_range(0.0..2.0)
            }
    });
    (p, q, a, b)
}

fn to_qp(p: &DMatrix<f64>, q: &DVector<f64>, a: &DMatrix<f64>, b: &DVector<f64>) -> DenseQp {
    DenseQp {
        p: p.clone(),
        q: q.clone(),
        a: RowMatrix::from_dense(a),
        b: b.clone(),
    }
}

#[test]
fn kernels_match_nalgebra() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (m, n) = (9, 6);
    let dense = DMatrix::from_fn(m, n, |r, c| {
        if (r + c) % 3 == 0 {
            0.0
        } else {
            rng.random_range(-1.0..1.0)
        }
    });
    let mut entries = Vec::new();
    for r in 0..m {
        for c in 0..n {
            if dense[(r, c)] != 0.0 {
                entries.push((r, c));
            }
        }
    }
    entries.reverse(); // any order
    let (mut a, slot) = RowMatrix::from_entries(m, n, &entries);
    for (k, &(r, c)) in entries.iter().enumerate() {
        a.val[slot[k]] = dense[(r, c)];
    }
    assert_eq!(a.to_dense(), dense);
    assert_eq!(a.nnz(), entries.len());
    let x = DVector::from_fn(n, |i, _| i as f64 - 2.5);
    let y = DVector::from_fn(m, |i, _| 0.5 * i as f64 - 1.0);
    let (mut ax, mut aty) = (DVector::zeros(m), DVector::zeros(n));
    a.mul(&x, &mut ax);
    a.tr_mul(&y, &mut aty);
    assert!((ax - &dense * &x).amax() < 1e-14);
    assert!((aty - dense.transpose() * &y).amax() < 1e-14);
    let w = DVector::from_fn(m, |i, _| 0.1 + i as f64);
    let mut k = DMatrix::identity(n, n);
    a.add_gram_lower(&w, &mut k);
    let full = DMatrix::identity(n, n) + dense.transpose() * DMatrix::from_diagonal(&w) * &dense;
    for c in 0..n {
        for r in c..n {
            assert!((k[(r, c)] - full[(r, c)]).abs() < 1e-12, "({r},{c})");
        }
    }
    // Cholesky of the lower triangle solves the full system
    let mut l = k.clone();
    cholesky_in_place(&mut l).unwrap();
    let rhs = DVector::from_fn(n, |i, _| (i as f64).sin());
    let mut sol = rhs.clone();
    cholesky_solve(&l, &mut sol);
    assert!((&full * &sol - rhs).amax() < 1e-12);
    let mut bad = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, -1.0, 1.0]));
    assert_eq!(cholesky_in_place(&mut bad), Err(1));
}

/// What [`check_random`] measured on one QP.
#[derive(Debug, Clone, Copy)]
struct Certified {
    iterations: u32,
    /// max |z − x| against the certified active-set solution x.
    vs_exact: f64,
    /// The certificate of x: ‖x − z*‖₂ ≤ this.
    bound: f64,
    /// The dense solution's own KKT conditions recomputed from (P, q, A, b): worst of the
    /// relative stationarity ‖Pz + q + Aᵀλ‖∞ / (1 + ‖q‖∞), the violation max(Az − b)₊,
    /// −min λ, and the complementarity max λ_i·|b_i − a_iᵀz|.
    kkt: f64,
    /// max |z − Clarabel's z| (tight Clarabel when it reports Solved, else default Clarabel).
    vs_clarabel: f64,
    /// Tight Clarabel (1e-12) did not report Solved (see [`clarabel_agrees`]).
    tight_not_solved: bool,
}

/// Clarabel's verdict on a QP the dense IPM reported Optimal, and its solution. Tight Clarabel
/// (1e-12) must report Solved. The one explained exception is InsufficientProgress: 1e-12 is
/// below what Clarabel's own iterates reach on some ill-conditioned random active sets
/// (measured: 2 of the 1000 QPs of `thousand_random_qps_all_optimal`, one of them
/// non-degenerate, each stopped 1e-2 off the certified solution); then Clarabel at its
/// default tolerances (1e-8) must report Solved. Any other status (infeasible, AlmostSolved,
/// MaxIterations, …) is a mismatch with the dense verdict and panics. Returns (tight was
/// Solved, z).
fn clarabel_agrees(
    p: &DMatrix<f64>,
    q: &[f64],
    a: &DMatrix<f64>,
    b: &[f64],
    what: &str,
) -> (bool, Vec<f64>) {
    let (st, xc) = clarabel_tight(p, q, a, b);
    if st == SolverStatus::Solved {
        return (true, xc);
    }
    assert_eq!(
        st,
        SolverStatus::InsufficientProgress,
        "{what}: dense IPM Optimal, tight Clarabel"
    );
    let (st, xc) = clarabel_default(p, q, a, b);
    assert_eq!(
        st,
        SolverStatus::Solved,
        "{what}: dense IPM Optimal, default Clarabel"
    );
    (false, xc)
}

/// Clarabel at its default tolerances (1e-8).
fn clarabel_default(
    p: &DMatrix<f64>,
    q: &[f64],
    a: &DMatrix<f64>,
    b: &[f64],
) -> (SolverStatus, Vec<f64>) {
    crate::control::testref::clarabel_with(p, q, a, b, false)
}

fn max_abs_diff(x: &[f64], y: &[f64]) -> f64 {
    x.iter()
        .zip(y)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max)
}

/// The KKT conditions of (z, λ) for min ½zᵀPz + qᵀz s.t. Az ≤ b, recomputed from the data:
/// see [`Certified::kkt`].
fn kkt_residual(
    p: &DMatrix<f64>,
    q: &DVector<f64>,
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    z: &DVector<f64>,
    lam: &DVector<f64>,
) -> f64 {
    let stat = (p * z + q + a.transpose() * lam).amax() / (1.0 + q.amax());
    let az = a * z;
    let viol = (&az - b).max().max(0.0);
    let dual = (-lam.min()).max(0.0);
    let comp = lam
        .iter()
        .zip(b.iter().zip(az.iter()))
        .map(|(l, (b, az))| l.abs() * (b - az).abs())
        .fold(0.0, f64::max);
    stat.max(viol).max(dual).max(comp)
}

/// Solves with the dense IPM (must be Optimal), then certifies the answer three ways: its own
/// KKT conditions recomputed from the data, the certified active-set solution (degenerate
/// vertices included: non-negative multipliers by NNLS), and Clarabel's status and solution.
fn check_random(n: usize, m: usize, seed: u64, degenerate: bool) -> Certified {
    let (p, q, a, b) = random_qp(n, m, seed, degenerate);
    let qp = to_qp(&p, &q, &a, &b);
    let what = format!("n={n} m={m} seed={seed} degenerate={degenerate}");
    let mut ipm = DenseIpm::new(n, m, IpmSettings::default());
    let info = ipm.solve(&qp, Start::Cold);
    assert_eq!(info.status, IpmStatus::Optimal, "{what}: {info:?}");
    let z = ipm.z().clone();
    let kkt = kkt_residual(&p, &q, &a, &b, &z, ipm.lambda());
    let (exact, bound) = certified_from(
        &p,
        q.as_slice(),
        &a,
        b.as_slice(),
        0,
        ipm.lambda().as_slice(),
        ipm.slack().as_slice(),
    );
    let (tight, xc) = clarabel_agrees(&p, q.as_slice(), &a, b.as_slice(), &what);
    Certified {
        iterations: info.iterations,
        vs_exact: max_abs_diff(z.as_slice(), &exact),
        bound,
        kkt,
        vs_clarabel: max_abs_diff(z.as_slice(), &xc),
        tight_not_solved: !tight,
    }
}

#[test]
fn known_box_qp() {
    // min ½‖z‖² + [−3, 0.5]ᵀz s.t. −1 ≤ z ≤ 1: the unconstrained [3, −0.5] clipped to [1, −0.5]
    let p = DMatrix::identity(2, 2);
    let q = DVector::from_vec(vec![-3.0, 0.5]);
    let a = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0, -1.0]);
    let b = DVector::from_element(4, 1.0);
    let qp = to_qp(&p, &q, &a, &b);
    let mut ipm = DenseIpm::new(2, 4, IpmSettings::default());
    let info = ipm.solve(&qp, Start::Cold);
    assert_eq!(info.status, IpmStatus::Optimal);
    assert!(
        (ipm.z()[0] - 1.0).abs() < 1e-10 && (ipm.z()[1] + 0.5).abs() < 1e-10,
        "{}",
        ipm.z()
    );
    // the multiplier of z0 ≤ 1 is 2, the others 0
    assert!((ipm.lambda()[0] - 2.0).abs() < 1e-8);
    assert!(ipm.lambda()[1].abs() < 1e-8 && ipm.lambda()[3].abs() < 1e-8);
    assert!(info.gap <= 1e-10 && (info.objective - (0.5 - 3.0 + 0.125 - 0.25)).abs() < 1e-9);
    // warm from the solution: converges at once or nearly
    let z = ipm.z().clone();
    let l = ipm.lambda().clone();
    let warm = ipm.solve(
        &qp,
        Start::Warm {
            z: &z,
            lambda: Some(&l),
        },
    );
    assert_eq!(warm.status, IpmStatus::Optimal);
    assert!(
        warm.iterations <= info.iterations,
        "{} vs {}",
        warm.iterations,
        info.iterations
    );
}

#[test]
fn statuses_are_typed() {
    let p = DMatrix::identity(1, 1);
    let q = DVector::from_vec(vec![0.0]);
    // z ≤ −1 and z ≥ 1
    let a = DMatrix::from_row_slice(2, 1, &[1.0, -1.0]);
    let b = DVector::from_vec(vec![-1.0, -1.0]);
    let mut ipm = DenseIpm::new(1, 2, IpmSettings::default());
    let info = ipm.solve(&to_qp(&p, &q, &a, &b), Start::Cold);
    assert_eq!(info.status, IpmStatus::PrimalInfeasible, "{info:?}");
    // a larger infeasible problem: the rate-vs-absolute conflict of the MPC (u_prev = 9,
    // u ≤ 5, |Δu| ≤ 0.5)
    let a = DMatrix::from_row_slice(3, 1, &[1.0, -1.0, 1.0]);
    let b = DVector::from_vec(vec![0.5, 0.5, -4.0]);
    let mut ipm = DenseIpm::new(1, 3, IpmSettings::default());
    let info = ipm.solve(&to_qp(&p, &q, &a, &b), Start::Cold);
    assert!(
        matches!(
            info.status,
            IpmStatus::PrimalInfeasible | IpmStatus::MaxIterations
        ),
        "{info:?}"
    );
    assert_ne!(info.status, IpmStatus::Optimal);

    let (p, q, a, b) = random_qp(8, 20, 3, false);
    let mut qp = to_qp(&p, &q, &a, &b);
    let mut ipm = DenseIpm::new(
        8,
        20,
        IpmSettings {
            max_iter: 1,
            ..IpmSettings::default()
        },
    );
    let info = ipm.solve(&qp, Start::Cold);
    assert_eq!(
        (info.status, info.iterations),
        (IpmStatus::MaxIterations, 1)
    );
    qp.b[4] = f64::NAN;
    let info = ipm.solve(&qp, Start::Cold);
    assert_eq!(
        (info.status, info.iterations),
        (IpmStatus::NonFiniteData, 0)
    );
    // a wrong shape is refused without iterating
    let info = DenseIpm::new(7, 20, IpmSettings::default()).solve(&qp, Start::Cold);
    assert_eq!(info.status, IpmStatus::NumericalError);
    // an indefinite "Hessian" fails the factorisation, never reports Optimal
    let mut qp = to_qp(&p, &q, &a, &b);
    qp.p = -DMatrix::identity(8, 8) * 50.0;
    let mut ipm = DenseIpm::new(8, 20, IpmSettings::default());
    assert_ne!(ipm.solve(&qp, Start::Cold).status, IpmStatus::Optimal);
}

#[test]
fn non_finite_warm_start_falls_back_to_cold() {
    let (p, q, a, b) = random_qp(6, 14, 11, false);
    let qp = to_qp(&p, &q, &a, &b);
    let mut ipm = DenseIpm::new(6, 14, IpmSettings::default());
    let cold = ipm.solve(&qp, Start::Cold);
    let z_cold = ipm.z().clone();
    let bad = DVector::from_element(6, f64::NAN);
    let warm = ipm.solve(
        &qp,
        Start::Warm {
            z: &bad,
            lambda: None,
        },
    );
    assert_eq!(warm, cold);
    assert_eq!(ipm.z(), &z_cold);
}

/// Bound on max |z − x| + the certificate of x, i.e. on the distance to the true optimum (up
/// to rounding of the active rows): measured worst 3.05e-9 (non-degenerate) and 9.0e-10
/// (degenerate) over `thousand_random_qps_all_optimal`. Without polishing (`max_polish = 0`)
/// it is 2.9e-8 / 1.1e-8, which the former bound (5e-8, non-degenerate only) let pass.
const EXACT_BOUND: f64 = 1e-8;
/// Bound on the dense solution's own KKT residual ([`Certified::kkt`]): measured worst
/// 8.5e-11 (the stopping tolerances are 1e-10); gap tolerances 1000× looser (1e-7 / 1e-9)
/// give 2.6e-8 while z stays within 3.2e-9 of the optimum.
const KKT_BOUND: f64 = 5e-10;
/// Bound on max |z − tight Clarabel's z| when it reports Solved: measured 3.04e-9 (tight
/// Clarabel itself is within 2.9e-10 of the certified solution, so this is the dense
/// path's own error).
const CLARABEL_BOUND: f64 = 1e-8;
/// The same against default-tolerance Clarabel (the InsufficientProgress exception): its
/// 1e-8 tolerances leave it up to 7.8e-5 off the certified solution on these QPs.
const CLARABEL_DEFAULT_BOUND: f64 = 1e-4;

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 64,
        rng_seed: proptest::test_runner::RngSeed::Fixed(14),
        ..ProptestConfig::default()
    })]
    #[test]
    fn random_feasible_qps_are_solved_exactly(n in 1usize..30, extra in 0usize..60, seed in 0u64..1_000_000, degenerate in proptest::bool::ANY) {
        let m = n + extra;
        let c = check_random(n, m, seed, degenerate);
        prop_assert!(c.vs_exact + c.bound < EXACT_BOUND, "{c:?} (n={n} m={m} seed={seed})");
        prop_assert!(c.kkt < KKT_BOUND, "{c:?}");
        let lim = if c.tight_not_solved { CLARABEL_DEFAULT_BOUND } else { CLARABEL_BOUND };
        prop_assert!(c.vs_clarabel < lim, "{c:?}");
    }
}

/// Robustness over many random problems, half of them degenerate (more rows active at z0
/// than variables): every one Optimal and certified by its own KKT conditions
/// ([`KKT_BOUND`]), by the certified active-set solution ([`EXACT_BOUND`]) and by Clarabel's
/// status and solution ([`CLARABEL_BOUND`]; tight Clarabel not Solved on 2 of the 1000,
/// InsufficientProgress, allowed up to 5, and then default Clarabel within 2.1e-8). The
/// published figure (docs/performance.md) is the measured 3.05e-9.
#[test]
fn thousand_random_qps_all_optimal() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let total = 1000;
    // [non-degenerate, degenerate]
    let mut worst = [[0.0f64; 4]; 2];
    let (mut its, mut max_it, mut not_solved, mut vs_default) = (0u64, 0u32, 0u32, 0.0f64);
    for t in 0..total {
        let n = rng.random_range(1..30);
        let m = n + rng.random_range(0..60);
        let deg = t % 2 == 1;
        let c = check_random(n, m, 10_000 + t, deg);
        its += u64::from(c.iterations);
        max_it = max_it.max(c.iterations);
        let w = &mut worst[usize::from(deg)];
        w[0] = w[0].max(c.vs_exact);
        w[1] = w[1].max(c.bound);
        w[2] = w[2].max(c.kkt);
        if c.tight_not_solved {
            not_solved += 1;
            vs_default = vs_default.max(c.vs_clarabel);
        } else {
            w[3] = w[3].max(c.vs_clarabel);
        }
    }
    eprintln!(
        "{total} random QPs: {:.2} iterations mean, {max_it} max; [vs exact, certificate, KKT, vs tight Clarabel]: non-degenerate {:.2e}, degenerate {:.2e}; tight Clarabel not Solved {not_solved} (vs default Clarabel {vs_default:.2e})",
        its as f64 / total as f64,
        DVector::from_row_slice(&worst[0]).transpose(),
        DVector::from_row_slice(&worst[1]).transpose()
    );
    for (w, class) in worst.iter().zip(["non-degenerate", "degenerate"]) {
        assert!(
            w[0] + w[1] < EXACT_BOUND,
            "{class}: vs exact {:e} + certificate {:e}",
            w[0],
            w[1]
        );
        assert!(w[2] < KKT_BOUND, "{class}: KKT residual {:e}", w[2]);
        assert!(
            w[3] < CLARABEL_BOUND,
            "{class}: vs tight Clarabel {:e}",
            w[3]
        );
    }
    assert!(
        not_solved <= 5,
        "tight Clarabel not Solved on {not_solved} QPs"
    );
    assert!(vs_default < 1e-7, "vs default Clarabel {vs_default:e}");
}
