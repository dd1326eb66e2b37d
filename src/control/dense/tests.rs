//! Tests of the dense interior-point solver on its own: kernels against nalgebra, random
//! feasible QPs against Clarabel and a certified active-set solution, the typed statuses.

use super::*;
use crate::control::testref::{clarabel_tight, exact_from};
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

/// Solves with the dense IPM and checks status and feasibility to 1e-8; returns
/// (iterations, error vs the certified active-set solution (skipped, 0, when degenerate),
/// difference to tight Clarabel).
fn check_random(n: usize, m: usize, seed: u64, degenerate: bool) -> (u32, f64, f64) {
    let (p, q, a, b) = random_qp(n, m, seed, degenerate);
    let qp = to_qp(&p, &q, &a, &b);
    let mut ipm = DenseIpm::new(n, m, IpmSettings::default());
    let info = ipm.solve(&qp, Start::Cold);
    assert_eq!(
        info.status,
        IpmStatus::Optimal,
        "n={n} m={m} seed={seed}: {info:?}"
    );
    let z = ipm.z().clone();
    let az = &a * &z;
    for i in 0..m {
        assert!(az[i] <= b[i] + 1e-8, "row {i}: {} > {}", az[i], b[i]);
    }
    let err = if degenerate {
        0.0
    } else {
        let exact = exact_from(
            &p,
            q.as_slice(),
            &a,
            b.as_slice(),
            0,
            ipm.lambda().as_slice(),
            ipm.slack().as_slice(),
        );
        z.iter()
            .zip(&exact)
            .map(|(x, e)| (x - e).abs())
            .fold(0.0, f64::max)
    };
    // Clarabel at 1e-12 occasionally stops with InsufficientProgress on degenerate random
    // problems (and AlmostSolved can be off by 1e-2): compared only when Solved
    let (st, xc) = clarabel_tight(&p, q.as_slice(), &a, b.as_slice());
    let diff = if st == SolverStatus::Solved {
        z.iter()
            .zip(&xc)
            .map(|(x, e)| (x - e).abs())
            .fold(0.0, f64::max)
    } else {
        0.0
    };
    (info.iterations, err, diff)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn random_feasible_qps_are_solved_exactly(n in 1usize..30, extra in 0usize..60, seed in 0u64..1_000_000) {
        let m = n + extra;
        let (it, err, diff) = check_random(n, m, seed, false);
        prop_assert!(err < 1e-7, "error vs exact {err:e} (n={n} m={m} seed={seed}, {it} it)");
        prop_assert!(diff < 1e-6, "vs Clarabel {diff:e}");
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

/// Robustness over many random problems, half of them degenerate (more rows active at z0
/// than variables): every one Optimal and feasible, within 1e-6 of Clarabel, and the
/// non-degenerate ones within 5e-8 of the certified solution (measured worst 1.1e-8, the
/// conditioning of random active sets: tight Clarabel is as far from the reference).
#[test]
fn thousand_random_qps_all_optimal() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let total = 1000;
    let (mut worst_err, mut worst_diff, mut its, mut max_it) = (0.0f64, 0.0f64, 0u64, 0u32);
    for t in 0..total {
        let n = rng.random_range(1..30);
        let m = n + rng.random_range(0..60);
        let (it, err, diff) = check_random(n, m, 10_000 + t, t % 2 == 1);
        its += u64::from(it);
        max_it = max_it.max(it);
        worst_err = worst_err.max(err);
        worst_diff = worst_diff.max(diff);
    }
    eprintln!(
        "{total} random QPs: {:.2} iterations mean, {max_it} max; worst error vs exact {worst_err:.2e}, vs Clarabel {worst_diff:.2e}",
        its as f64 / total as f64
    );
    assert!(worst_err < 5e-8 && worst_diff < 1e-6);
}
