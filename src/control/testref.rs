//! Test support: the certified exact solution of the controller's last QP (active-set
//! polish of Clarabel's answer, certified by feasibility and non-negative multipliers).

use nalgebra::{DMatrix, DVector};

use super::LtvMpc;

/// Exact solution of the last QP: Clarabel's active set (z_i > s_i) polished by a dense
/// KKT solve. Certified by feasibility plus Clarabel's multipliers (≥ 0, on active rows
/// only): the stationarity residual r bounds the error by 2‖r‖/λ_min(P), asserted < 1e-8.
/// (Multipliers are not unique when rate and absolute rows are active together.)
pub(crate) fn exact_solution(m: &LtvMpc) -> Vec<f64> {
    let (p, q, a, b, n_eq) = m.dense_qp();
    let (_, z, s) = m.last_solution().unwrap();
    exact_from(&p, &q, &a, &b, n_eq, &z, &s)
}

/// [`exact_solution`] for any QP in the same layout, given a solver's multipliers `z` and
/// slacks `s` (the active set is where z_i > s_i).
pub(crate) fn exact_from(
    p: &DMatrix<f64>,
    q: &[f64],
    a: &DMatrix<f64>,
    b: &[f64],
    n_eq: usize,
    z: &[f64],
    s: &[f64],
) -> Vec<f64> {
    certified_from(p, q, a, b, n_eq, z, s).0
}

/// [`exact_from`] with its certificate: (x, d) with ‖x − z*‖₂ ≤ d for the optimum z* of the
/// QP whose active rows are the ones x holds (b perturbed by the polishing solve's residual:
/// asserted ≤ 1e-9 relative, measured ≤ 1.4e-11 on the MPC's QPs, 1e-15 on random ones).
/// x is feasible (to 1e-9) and the multipliers λ ≥ 0 sit on rows x holds as equalities, so
/// with r = Px + q + Aᵀλ and μ = λ_min(P), strong convexity of the Lagrangian gives
/// d ≤ 2‖r‖/μ. The multipliers are the KKT system's when they are ≥ 0, else (a degenerate
/// vertex: more active rows than variables, or rate and absolute rows together, non-unique
/// multipliers) the non-negative least-squares ones. Panics when d ≥ 1e-8 (not certified).
pub(crate) fn certified_from(
    p: &DMatrix<f64>,
    q: &[f64],
    a: &DMatrix<f64>,
    b: &[f64],
    n_eq: usize,
    z: &[f64],
    s: &[f64],
) -> (Vec<f64>, f64) {
    let n = p.nrows();
    let mut active: Vec<usize> = (0..a.nrows())
        .filter(|&i| i < n_eq || z[i] > s[i])
        .collect();
    // A weakly active row (z_i and s_i both tiny) can be misclassified; rows the polished
    // point violates join the active set (a few rounds at most).
    let mut round = 0;
    let (sol, x, ax) = loop {
        let (sol, x) = polish(p, q, a, b, &active);
        let ax = a * &x;
        let violated: Vec<usize> = (n_eq..a.nrows())
            .filter(|&i| ax[i] > b[i] + 1e-9 && !active.contains(&i))
            .collect();
        round += 1;
        if violated.is_empty() || round > 5 {
            break (sol, x, ax);
        }
        active.extend(violated);
        active.sort_unstable();
    };
    let na = active.len();
    for i in 0..a.nrows() {
        if i < n_eq {
            assert!(
                (ax[i] - b[i]).abs() <= 1e-9,
                "reference off equality row {i}"
            );
        } else {
            assert!(
                ax[i] <= b[i] + 1e-9,
                "reference infeasible row {i}: {} > {}",
                ax[i],
                b[i]
            );
        }
    }
    let lmin = p.clone().symmetric_eigen().eigenvalues.min();
    let g = -(p * &x + DVector::from_column_slice(q));
    let kkt_ok = active
        .iter()
        .enumerate()
        .all(|(r, &i)| i < n_eq || sol[n + r] >= -1e-12);
    // the rows carrying multipliers are held to rounding (the perturbation of b)
    let comp = |rows: &[usize], lam: &DVector<f64>| -> f64 {
        rows.iter()
            .zip(lam.iter())
            .filter(|(i, l)| **i >= n_eq && **l > 0.0)
            .map(|(&i, _)| (b[i] - ax[i]).abs() / (1.0 + b[i].abs()))
            .fold(0.0, f64::max)
    };
    let (resid, c) = if kkt_ok {
        // the KKT multipliers are a certificate: stationarity holds by construction
        let lam = DVector::from_iterator(na, sol.rows(n, na).iter().copied());
        let mut r = -g.clone();
        for (t, &i) in active.iter().enumerate() {
            r += a.row(i).transpose() * lam[t];
        }
        (r.norm(), comp(&active, &lam))
    } else {
        // degenerate (rate and absolute rows active together): non-unique multipliers,
        // find non-negative ones by NNLS on the null space of the equality rows
        let ineq: Vec<usize> = active.iter().copied().filter(|&i| i >= n_eq).collect();
        let ai = DMatrix::from_columns(
            &ineq
                .iter()
                .map(|&i| a.row(i).transpose())
                .collect::<Vec<_>>(),
        );
        let (gm, h) = if n_eq > 0 {
            // projector onto the null space of A_eq (full row rank: the dynamics rows)
            let aeq = a.rows(0, n_eq).into_owned();
            let gram = (&aeq * aeq.transpose()).try_inverse().unwrap();
            let proj = DMatrix::identity(n, n) - aeq.transpose() * gram * &aeq;
            (&proj * &ai, &proj * &g)
        } else {
            (ai, g.clone())
        };
        let lam = nnls(&gm, &h);
        ((&gm * &lam - &h).norm(), comp(&ineq, &lam))
    };
    let bound = 2.0 * resid / lmin;
    assert!(
        bound < 1e-8 && c <= 1e-9,
        "reference not certified: |r| = {resid:e}, active rows off by {c:e}, lambda_min = {lmin}"
    );
    (x.iter().copied().collect(), bound)
}

/// Equality-constrained solve of the QP with the `active` rows as equalities: (full KKT
/// solution, primal part).
fn polish(
    p: &DMatrix<f64>,
    q: &[f64],
    a: &DMatrix<f64>,
    b: &[f64],
    active: &[usize],
) -> (DVector<f64>, DVector<f64>) {
    let n = p.nrows();
    let na = active.len();
    let mut k = DMatrix::zeros(n + na, n + na);
    let mut rhs = DVector::zeros(n + na);
    k.view_mut((0, 0), (n, n)).copy_from(p);
    for (r, &i) in active.iter().enumerate() {
        for c in 0..n {
            k[(n + r, c)] = a[(i, c)];
            k[(c, n + r)] = a[(i, c)];
        }
        rhs[n + r] = b[i];
    }
    for c in 0..n {
        rhs[c] = -q[c];
    }
    let sol = match k.clone().lu().solve(&rhs) {
        Some(v) if v.iter().all(|x| x.is_finite()) && (&k * &v - &rhs).norm() < 1e-10 => v,
        _ => k.svd(true, true).solve(&rhs, 1e-14).unwrap(),
    };
    let x = DVector::from_iterator(n, sol.rows(0, n).iter().copied());
    (sol, x)
}

/// Lawson–Hanson non-negative least squares: min ‖Gλ − h‖ subject to λ ≥ 0 (iteration
/// caps so a degenerate case fails the certificate instead of hanging).
fn nnls(g: &DMatrix<f64>, h: &DVector<f64>) -> DVector<f64> {
    let n = g.ncols();
    let mut lam = DVector::zeros(n);
    let mut set = vec![false; n];
    let mut banned = vec![false; n];
    for _ in 0..3 * n + 10 {
        let w = g.transpose() * (h - g * &lam);
        let Some((j, wj)) = (0..n)
            .filter(|&j| !set[j] && !banned[j])
            .map(|j| (j, w[j]))
            .max_by(|a, b| a.1.total_cmp(&b.1))
        else {
            break;
        };
        if wj <= 1e-14 {
            break;
        }
        set[j] = true;
        for inner in 0..n + 5 {
            let idx: Vec<usize> = (0..n).filter(|&k| set[k]).collect();
            if idx.is_empty() {
                break;
            }
            let gp = DMatrix::from_columns(&idx.iter().map(|&k| g.column(k)).collect::<Vec<_>>());
            let sp = gp.svd(true, true).solve(h, 1e-14).unwrap();
            if sp.iter().all(|&v| v > 0.0) {
                for (t, &k) in idx.iter().enumerate() {
                    lam[k] = sp[t];
                }
                banned.iter_mut().for_each(|b| *b = false);
                break;
            }
            let mut alpha = 1.0f64;
            for (t, &k) in idx.iter().enumerate() {
                if sp[t] <= 0.0 && lam[k] - sp[t] > 0.0 {
                    alpha = alpha.min(lam[k] / (lam[k] - sp[t]));
                }
            }
            for (t, &k) in idx.iter().enumerate() {
                lam[k] += alpha * (sp[t] - lam[k]);
                if lam[k] <= 1e-15 {
                    lam[k] = 0.0;
                    set[k] = false;
                    if inner == 0 && k == j {
                        banned[k] = true;
                    }
                }
            }
        }
    }
    lam
}

/// Clarabel on a dense QP min ½zᵀPz + qᵀz s.t. Az ≤ b at tightened tolerances (the
/// cross-check reference): feasibility and gaps 1e-12, iterative refinement on.
/// Returns (status, z).
pub(crate) fn clarabel_tight(
    p: &DMatrix<f64>,
    q: &[f64],
    a: &DMatrix<f64>,
    b: &[f64],
) -> (clarabel::solver::SolverStatus, Vec<f64>) {
    clarabel_with(p, q, a, b, true)
}

/// [`clarabel_tight`], or with `tight = false` Clarabel at its default tolerances (1e-8).
pub(crate) fn clarabel_with(
    p: &DMatrix<f64>,
    q: &[f64],
    a: &DMatrix<f64>,
    b: &[f64],
    tight: bool,
) -> (clarabel::solver::SolverStatus, Vec<f64>) {
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SupportedConeT};
    let pu = DMatrix::from_fn(
        p.nrows(),
        p.ncols(),
        |r, c| if r <= c { p[(r, c)] } else { 0.0 },
    );
    let to_csc = |d: &DMatrix<f64>| {
        let (m, n) = d.shape();
        let mut colptr = vec![0usize];
        let (mut rowval, mut nz) = (Vec::new(), Vec::new());
        for c in 0..n {
            for r in 0..m {
                if d[(r, c)] != 0.0 {
                    rowval.push(r);
                    nz.push(d[(r, c)]);
                }
            }
            colptr.push(rowval.len());
        }
        CscMatrix::new(m, n, colptr, rowval, nz)
    };
    let settings = if !tight {
        DefaultSettings {
            verbose: false,
            max_iter: 200,
            presolve_enable: false,
            ..DefaultSettings::default()
        }
    } else {
        DefaultSettings {
            verbose: false,
            max_iter: 200,
            tol_gap_abs: 1e-12,
            tol_gap_rel: 1e-14,
            tol_feas: 1e-12,
            tol_ktratio: 1e-10,
            equilibrate_enable: true,
            iterative_refinement_enable: true,
            presolve_enable: false,
            ..DefaultSettings::default()
        }
    };
    let cones = [SupportedConeT::NonnegativeConeT(a.nrows())];
    let mut s = DefaultSolver::new(&to_csc(&pu), q, &to_csc(a), b, &cones, settings)
        .expect("clarabel setup");
    s.solve();
    (s.info.status, s.solution.x.clone())
}
