//! The dual active-set QP solver against clarabel (the reference), the KKT
//! conditions, warm starts, dependent rows and infeasible sets.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use taps_agents::{
    ActiveSetQp, Mpc, MpcOptions, MpcStatus, QpBounds, QpData, QpSettings, QpSolverKind, QpStatus,
};
use taps_env_core::model::{NU, NW, NX, NY, UP, UPD};
use taps_env_core::{CostWeights, ObsLayout, ObsMode, VehicleParams};

const DT: f64 = 0.01;

/// A random positive definite H (n × n) and general rows A (m × n).
fn random_qp(n: usize, m: usize, seed: u64) -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>) {
    let mut st = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
    let f = DMatrix::from_fn(n, n, |_, _| common::rand_pm1(&mut st));
    let h = &f * f.transpose() + DMatrix::identity(n, n) * 0.5;
    let a = DMatrix::from_fn(m, n, |_, _| common::rand_pm1(&mut st));
    let q = DVector::from_fn(n, |_, _| 3.0 * common::rand_pm1(&mut st));
    (h, a, q)
}

/// The KKT conditions of `min ½xᵀHx + qᵀx, lb ≤ x ≤ ub, bl ≤ Ax ≤ bu` at x,
/// with the multipliers recovered by least squares on the active rows:
/// returns (max primal violation, stationarity residual, worst wrong-sign multiplier).
fn kkt(
    h: &DMatrix<f64>,
    q: &DVector<f64>,
    a: &DMatrix<f64>,
    b: (&[f64], &[f64], &[f64], &[f64]),
    x: &DVector<f64>,
) -> (f64, f64, f64) {
    let (lb, ub, bl, bu) = b;
    let n = x.len();
    let ax = a * x;
    let mut viol: f64 = 0.0;
    let mut rows: Vec<(DVector<f64>, f64)> = Vec::new(); // (row, sign)
    for i in 0..n {
        viol = viol.max(x[i] - ub[i]).max(lb[i] - x[i]);
        let mut e = DVector::zeros(n);
        e[i] = 1.0;
        if (x[i] - ub[i]).abs() < 1e-9 {
            rows.push((e.clone(), 1.0));
        } else if (x[i] - lb[i]).abs() < 1e-9 {
            rows.push((e, -1.0));
        }
    }
    for r in 0..a.nrows() {
        viol = viol.max(ax[r] - bu[r]).max(bl[r] - ax[r]);
        let row = a.row(r).transpose();
        if (ax[r] - bu[r]).abs() < 1e-9 {
            rows.push((row, 1.0));
        } else if (ax[r] - bl[r]).abs() < 1e-9 {
            rows.push((row, -1.0));
        }
    }
    let grad = h * x + q;
    if rows.is_empty() {
        return (viol, grad.amax(), 0.0);
    }
    // grad + Σ λ_j a_j = 0 with σ_j λ_j ≥ 0.
    let at = DMatrix::from_columns(&rows.iter().map(|(r, _)| r.clone()).collect::<Vec<_>>());
    let lam = active_multipliers(&at, &grad);
    let resid = (&grad + &at * &lam).amax();
    let wrong = rows
        .iter()
        .zip(lam.iter())
        .map(|((_, s), l)| -(s * l))
        .fold(0.0, f64::max);
    (viol, resid, wrong)
}

/// The least-squares multipliers λ of `grad + At λ = 0`: a column of At that depends on
/// the ones before it (a duplicate row) gets λ = 0, the rest come from a QR solve of the
/// independent columns. Not an SVD: nalgebra's SVD returned factors 4e-5 off for a
/// well-conditioned 7 × 7 active set (singular values 0.39–1.35), which failed a
/// correct solve.
fn active_multipliers(at: &DMatrix<f64>, grad: &DVector<f64>) -> DVector<f64> {
    // Modified Gram–Schmidt, twice, to tell the independent columns.
    let mut basis: Vec<DVector<f64>> = Vec::new();
    let mut kept = Vec::new();
    for (j, col) in at.column_iter().enumerate() {
        let mut v = col.into_owned();
        for _ in 0..2 {
            for b in &basis {
                let d = b.dot(&v);
                v.axpy(-d, b, 1.0);
            }
        }
        let norm = v.norm();
        if norm > 1e-10 * col.norm().max(1e-300) {
            basis.push(v / norm);
            kept.push(j);
        }
    }
    let mut lam = DVector::zeros(at.ncols());
    if kept.is_empty() {
        return lam;
    }
    let independent = at.select_columns(&kept);
    let qr = independent.qr();
    let rhs = qr.q().transpose() * -grad;
    let sub = qr.r().solve_upper_triangular(&rhs).unwrap();
    for (k, &j) in kept.iter().enumerate() {
        lam[j] = sub[k];
    }
    lam
}

fn solve_dense(
    h: &DMatrix<f64>,
    q: &DVector<f64>,
    b: (&[f64], &[f64], &[f64], &[f64]),
    qp: &mut ActiveSetQp,
    data: &QpData,
    settings: &QpSettings,
) -> (taps_agents::QpOutcome, DVector<f64>) {
    let xu = -h.clone().cholesky().unwrap().solve(q);
    let mut x = DVector::zeros(q.len());
    let bounds = QpBounds {
        lb: b.0,
        ub: b.1,
        bl: b.2,
        bu: b.3,
    };
    let out = qp.solve(data, xu.as_slice(), bounds, settings, x.as_mut_slice());
    (out, x)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Random dense QPs: the solution meets the KKT conditions (an independent check).
    #[test]
    fn random_qps_meet_the_kkt_conditions(seed in any::<u64>(), n in 2usize..12, m in 0usize..20, box_w in 0.05f64..2.0) {
        let (h, a, q) = random_qp(n, m, seed);
        let lb = vec![-box_w; n];
        let ub = vec![box_w; n];
        let bl: Vec<f64> = (0..m).map(|r| -0.5 - 0.1 * (r as f64)).collect();
        let bu: Vec<f64> = (0..m).map(|r| 0.3 + 0.05 * (r as f64)).collect();
        let data = QpData::new(&h, &a).unwrap();
        let mut qp = ActiveSetQp::new(&data);
        let (out, x) = solve_dense(&h, &q, (&lb, &ub, &bl, &bu), &mut qp, &data, &QpSettings::default());
        // x = 0 is feasible, so the QP is.
        prop_assert_eq!(out.status, QpStatus::Optimal);
        let (viol, resid, wrong) = kkt(&h, &q, &a, (&lb, &ub, &bl, &bu), &x);
        prop_assert!(viol < 1e-9, "violation {}", viol);
        prop_assert!(resid < 1e-7 * (1.0 + q.amax()), "stationarity {}", resid);
        prop_assert!(wrong < 1e-7, "wrong-sign multiplier {}", wrong);
    }
}

#[test]
fn warm_starts_change_the_iterations_not_the_answer() {
    let (h, a, _) = random_qp(30, 40, 7);
    let data = QpData::new(&h, &a).unwrap();
    let lb = vec![-0.2; 30];
    let ub = vec![0.2; 30];
    let bl = vec![-0.4; 40];
    let bu = vec![0.4; 40];
    let mut warm = ActiveSetQp::new(&data);
    let mut cold = ActiveSetQp::new(&data);
    let cold_settings = QpSettings {
        warm_start: false,
        ..QpSettings::default()
    };
    let (mut it_warm, mut it_cold) = (0, 0);
    let mut st = 3u64;
    let mut q = DVector::from_fn(30, |_, _| 4.0 * common::rand_pm1(&mut st));
    for _ in 0..50 {
        // A slowly moving linear term, as along an MPC closed loop.
        for v in q.iter_mut() {
            *v += 0.05 * common::rand_pm1(&mut st);
        }
        let b = (&lb[..], &ub[..], &bl[..], &bu[..]);
        let (ow, xw) = solve_dense(&h, &q, b, &mut warm, &data, &QpSettings::default());
        let (oc, xc) = solve_dense(&h, &q, b, &mut cold, &data, &cold_settings);
        assert_eq!(ow.status, QpStatus::Optimal);
        assert_eq!(oc.status, QpStatus::Optimal);
        assert!((&xw - &xc).amax() < 1e-10, "{}", (&xw - &xc).amax());
        assert!(oc.active > 3, "the test needs active rows: {}", oc.active);
        it_warm += ow.iterations;
        it_cold += oc.iterations;
    }
    assert!(
        it_warm * 2 < it_cold,
        "warm {it_warm} vs cold {it_cold} iterations"
    );
}

#[test]
fn duplicate_rows_take_the_dependent_row_path() {
    // Each general row repeated, and rows that repeat bounds: linearly dependent sets.
    let (h, a0, q) = random_qp(6, 4, 11);
    let mut a = DMatrix::zeros(10, 6);
    for r in 0..4 {
        a.set_row(2 * r, &a0.row(r));
        a.set_row(2 * r + 1, &a0.row(r));
    }
    a[(8, 0)] = 1.0; // x0 again
    a[(9, 1)] = 2.0; // 2 x1
    let data = QpData::new(&h, &a).unwrap();
    let mut qp = ActiveSetQp::new(&data);
    let lb = vec![-0.1; 6];
    let ub = vec![0.1; 6];
    let bl = vec![
        -0.05, -0.05, -0.07, -0.07, -0.2, -0.2, -0.05, -0.05, -0.1, -0.2,
    ];
    let bu = vec![0.05, 0.05, 0.07, 0.07, 0.2, 0.2, 0.05, 0.05, 0.1, 0.2];
    let q = q * 10.0;
    let (out, x) = solve_dense(
        &h,
        &q,
        (&lb, &ub, &bl, &bu),
        &mut qp,
        &data,
        &QpSettings::default(),
    );
    assert_eq!(out.status, QpStatus::Optimal);
    let (viol, resid, wrong) = kkt(&h, &q, &a, (&lb, &ub, &bl, &bu), &x);
    assert!(
        viol < 1e-9 && resid < 1e-7 && wrong < 1e-7,
        "{viol} {resid} {wrong}"
    );
}

#[test]
fn infeasible_sets_are_reported_and_never_give_nan() {
    let (h, _, q) = random_qp(4, 0, 5);
    // x0 + x1 ≥ 1 against the box |x| ≤ 0.3: infeasible through a dependent row chain.
    let a = DMatrix::from_row_slice(1, 4, &[1.0, 1.0, 0.0, 0.0]);
    let data = QpData::new(&h, &a).unwrap();
    let mut qp = ActiveSetQp::new(&data);
    let lb = vec![-0.3; 4];
    let ub = vec![0.3; 4];
    let mut x = vec![0.0; 4];
    let xu = -h.clone().cholesky().unwrap().solve(&q);
    let out = qp.solve(
        &data,
        xu.as_slice(),
        QpBounds {
            lb: &lb,
            ub: &ub,
            bl: &[1.0],
            bu: &[f64::INFINITY],
        },
        &QpSettings::default(),
        &mut x,
    );
    assert_eq!(out.status, QpStatus::Infeasible);
    assert!(x.iter().all(|v| v.is_finite()));
    // Crossed bounds and non-finite inputs are named statuses too.
    let out = qp.solve(
        &data,
        xu.as_slice(),
        QpBounds {
            lb: &lb,
            ub: &ub,
            bl: &[0.5],
            bu: &[0.4],
        },
        &QpSettings::default(),
        &mut x,
    );
    assert_eq!(out.status, QpStatus::Infeasible);
    let out = qp.solve(
        &data,
        &[f64::NAN, 0.0, 0.0, 0.0],
        QpBounds {
            lb: &lb,
            ub: &ub,
            bl: &[0.0],
            bu: &[0.4],
        },
        &QpSettings::default(),
        &mut x,
    );
    assert_eq!(out.status, QpStatus::Numerical);
    assert!(x.iter().all(|v| !v.is_nan()) || out.status == QpStatus::Numerical);
    // An iteration cap of 1 on a problem that needs more ends as IterationLimit.
    let (h, a, q) = random_qp(20, 30, 9);
    let data = QpData::new(&h, &a).unwrap();
    let mut qp = ActiveSetQp::new(&data);
    let capped = QpSettings {
        max_iter: 1,
        ..QpSettings::default()
    };
    let b = vec![0.05; 20];
    let nb: Vec<f64> = b.iter().map(|v| -v).collect();
    let g = vec![0.1; 30];
    let ng: Vec<f64> = g.iter().map(|v| -v).collect();
    let (out, _) = solve_dense(&h, &(q * 10.0), (&nb, &b, &ng, &g), &mut qp, &data, &capped);
    assert_eq!(out.status, QpStatus::IterationLimit);
}

#[test]
fn bad_qp_data_are_named_errors() {
    let h = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
    assert!(QpData::new(&h, &DMatrix::zeros(0, 2)).is_err());
    let h = DMatrix::identity(2, 2);
    assert!(QpData::new(&h, &DMatrix::zeros(1, 3)).is_err());
    let mut a = DMatrix::zeros(1, 2);
    a[(0, 0)] = f64::NAN;
    assert!(QpData::new(&h, &a).is_err());
}

/// Inputs of one MPC step that drive the actuators into their limits.
fn mpc_case(n: usize, seed: u64, scale: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut st = seed.wrapping_mul(2862933555777941757).wrapping_add(3);
    let mut x: Vec<f64> = (0..NX)
        .map(|_| 0.02 * scale * common::rand_pm1(&mut st))
        .collect();
    for a in 0..NU {
        x[UP + a] = 0.2 * common::rand_pm1(&mut st);
        x[UPD + a] = 0.25 * common::rand_pm1(&mut st);
    }
    let y_d = [0.05, 0.0, 0.1, 0.0, 0.2, 0.0];
    let reference: Vec<f64> = (0..(n + 1) * NY)
        .map(|k| scale * y_d[k % NY] * common::rand_pm1(&mut st))
        .collect();
    let road: Vec<f64> = (0..(n + 1) * NW)
        .map(|_| 0.05 * scale * common::rand_pm1(&mut st))
        .collect();
    (x, reference, road)
}

fn mpc_pair(p: &VehicleParams, n: usize, travel_state: bool) -> (Mpc, Mpc) {
    let layout = ObsLayout::new(ObsMode::Full, n).unwrap();
    let make = |solver| {
        let opts = MpcOptions {
            speed_constraints: p.speed_limit.is_some(),
            travel_state_constraints: travel_state,
            solver,
        };
        Mpc::new(p, DT, &CostWeights::default(), &layout, n, opts).unwrap()
    };
    (make(QpSolverKind::ActiveSet), make(QpSolverKind::Clarabel))
}

/// The active-set MPC equals clarabel (1e-12 tolerances) to 1e-7 on u₀, on the
/// default and vehicle presets, at N = 10, 20 and 50, with few to many active rows.
#[test]
fn active_set_mpc_equals_clarabel() {
    for (p, name) in [
        (VehicleParams::default(), "default"),
        (VehicleParams::vehicle(), "vehicle"),
    ] {
        for (n, cases) in [(10usize, 120u64), (20, 60), (50, 8)] {
            let (mut fast, mut reference_solver) = mpc_pair(&p, n, true);
            let mut worst: f64 = 0.0;
            let mut active_counts = Vec::new();
            for case in 0..cases {
                let scale = [0.2, 1.0, 3.0][(case % 3) as usize];
                let (x, reference, road) = mpc_case(n, case + 1000 * n as u64, scale);
                let a = fast.solve(&x, &reference, &road).unwrap();
                let b = reference_solver.solve(&x, &reference, &road).unwrap();
                assert_eq!(
                    a.status == MpcStatus::Unconstrained,
                    b.status == MpcStatus::Unconstrained
                );
                if a.status == MpcStatus::Relaxed || b.status == MpcStatus::Relaxed {
                    assert_eq!(a.status, b.status, "{name} N={n} case {case}");
                }
                assert!(
                    a.status != MpcStatus::ClarabelFallback && a.status != MpcStatus::Fallback,
                    "{name} N={n} case {case}: {a:?}"
                );
                let d = common::max_abs_diff(&a.u, &b.u);
                worst = worst.max(d);
                assert!(d < 1e-7, "{name} N={n} case {case}: {:?} vs {:?}", a.u, b.u);
                if a.status == MpcStatus::Solved {
                    active_counts.push(a.iterations);
                }
            }
            println!(
                "{name} N={n}: worst |Δu₀| {worst:.2e}, solved {} of {cases}, iterations {:?}",
                active_counts.len(),
                fast.stats()
            );
            assert!(
                active_counts.len() as u64 * 2 > cases,
                "{name} N={n}: the test needs constrained cases"
            );
        }
    }
}

#[test]
fn the_iteration_cap_hands_the_step_to_clarabel_and_counts_it() {
    let p = VehicleParams::vehicle();
    let n = 20;
    let (mut mpc, mut reference_solver) = mpc_pair(&p, n, true);
    mpc.set_active_set_max_iter(1);
    let mut handed = 0;
    for case in 0..20 {
        let (x, reference, road) = mpc_case(n, case, 1.0);
        let a = mpc.solve(&x, &reference, &road).unwrap();
        let b = reference_solver.solve(&x, &reference, &road).unwrap();
        if a.status == MpcStatus::ClarabelFallback {
            handed += 1;
            assert!(common::max_abs_diff(&a.u, &b.u) < 1e-12);
        }
    }
    let s = mpc.stats();
    assert!(handed > 5, "{s:?}");
    assert_eq!(s.clarabel_fallbacks, handed);
    assert_eq!(
        s.steps,
        s.unconstrained + s.solved + s.clarabel_fallbacks + s.relaxed + s.fallbacks
    );
    assert!(s.clarabel_iterations > 0);
    let _ = NY;
}

/// A random QP whose general rows are sparse (some all zero) and whose bounds and rows
/// are one-sided at random; x = 0 is feasible.
#[allow(clippy::type_complexity)]
fn sparse_one_sided_qp(
    n: usize,
    m: usize,
    seed: u64,
) -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>, [Vec<f64>; 4]) {
    let (h, mut a, q) = random_qp(n, m, seed);
    let mut st = seed ^ 0x9e37_79b9_7f4a_7c15;
    for v in a.iter_mut() {
        if common::rand_pm1(&mut st) < 0.2 {
            *v = 0.0;
        }
    }
    if m > 0 {
        a.row_mut(m / 2).fill(0.0);
    }
    let q = q * 4.0;
    let side = |st: &mut u64, lo: f64, hi: f64| match common::rand_pm1(st) {
        v if v < -0.4 => (f64::NEG_INFINITY, hi),
        v if v > 0.4 => (lo, f64::INFINITY),
        _ => (lo, hi),
    };
    let (mut lb, mut ub, mut bl, mut bu) = (vec![], vec![], vec![], vec![]);
    for i in 0..n {
        let (l, u) = side(&mut st, -0.3 - 0.01 * i as f64, 0.2 + 0.01 * i as f64);
        lb.push(l);
        ub.push(u);
    }
    for r in 0..m {
        let (l, u) = side(&mut st, -0.4, 0.1 + 0.02 * r as f64);
        bl.push(l);
        bu.push(u);
    }
    (h, a, q, [lb, ub, bl, bu])
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Sparse rows (the solver keeps only their nonzeros) and one-sided bounds and rows
    /// (an infinite side is never a candidate, the finite one is enforced): the KKT
    /// conditions hold, and the precomputed Gram matrix M Mᵀ gives bit for bit the
    /// solve of the products computed when needed.
    #[test]
    fn sparse_one_sided_qps_meet_the_kkt_conditions(seed in any::<u64>(), n in 2usize..14, m in 0usize..24) {
        let (h, a, q, [lb, ub, bl, bu]) = sparse_one_sided_qp(n, m, seed);
        let data = QpData::new(&h, &a).unwrap();
        prop_assert!(data.has_gram());
        let plain = data.clone().without_gram();
        prop_assert!(!plain.has_gram());
        let b = (&lb[..], &ub[..], &bl[..], &bu[..]);
        let (out, x) = solve_dense(&h, &q, b, &mut ActiveSetQp::new(&data), &data, &QpSettings::default());
        prop_assert_eq!(out.status, QpStatus::Optimal);
        let (viol, resid, wrong) = kkt(&h, &q, &a, b, &x);
        prop_assert!(viol < 1e-9, "violation {}", viol);
        prop_assert!(resid < 1e-7 * (1.0 + q.amax()), "stationarity {}", resid);
        prop_assert!(wrong < 1e-7, "wrong-sign multiplier {}", wrong);
        let (out2, x2) = solve_dense(&h, &q, b, &mut ActiveSetQp::new(&plain), &plain, &QpSettings::default());
        prop_assert_eq!(out, out2);
        prop_assert_eq!(x.as_slice(), x2.as_slice());
    }
}

/// A binding upper side of a row (or bound) whose lower side is −∞ is enforced.
#[test]
fn an_upper_side_below_minus_infinity_is_enforced() {
    let h = DMatrix::identity(2, 2);
    let a = DMatrix::from_row_slice(1, 2, &[1.0, 1.0]);
    let data = QpData::new(&h, &a).unwrap();
    let mut qp = ActiveSetQp::new(&data);
    let mut x = vec![0.0; 2];
    // min ½‖x − (2, 1)‖², x0 ≤ 0.5 (lower side −∞), x0 + x1 ≤ 1 (lower side −∞).
    let out = qp.solve(
        &data,
        &[2.0, 1.0],
        QpBounds {
            lb: &[f64::NEG_INFINITY, f64::NEG_INFINITY],
            ub: &[0.5, f64::INFINITY],
            bl: &[f64::NEG_INFINITY],
            bu: &[1.0],
        },
        &QpSettings::default(),
        &mut x,
    );
    assert_eq!(out.status, QpStatus::Optimal);
    // Both bind: x = (0.5, 0.5) with multipliers 1 (bound) and 0.5 (row).
    assert!(
        (x[0] - 0.5).abs() < 1e-12 && (x[1] - 0.5).abs() < 1e-12,
        "{x:?}"
    );
    assert_eq!(out.active, 2);
}

/// Along a closed loop of the vehicle preset (speed and travel rows binding), each MPC plan
/// (constrained or not) equals the active-set solve of the QP exported by `qp_from_obs`,
/// built from the dense S_z, S_u and H (not the step's sparse products and H⁻¹F map).
#[test]
fn mpc_plans_equal_the_solves_of_the_exported_qp() {
    let p = VehicleParams::vehicle();
    let n = 20;
    let layout = ObsLayout::new(ObsMode::Full, n).unwrap();
    let opts = MpcOptions {
        speed_constraints: true,
        travel_state_constraints: true,
        ..MpcOptions::default()
    };
    let mut mpc = Mpc::new(&p, DT, &CostWeights::default(), &layout, n, opts).unwrap();
    let nu_tot = NU * n;
    let mut data: Option<(QpData, ActiveSetQp)> = None;
    let (mut solved, mut unconstrained, mut relaxed) = (0, 0, 0);
    for case in 0..40u64 {
        let scale = [0.01, 0.5, 1.0, 3.0][(case % 4) as usize];
        let (mut x, reference, road) = mpc_case(n, case + 77, scale);
        if case % 4 == 0 {
            // Actuators near rest: no row binds.
            x.iter_mut().for_each(|v| *v *= 0.01);
        }
        let obs = common::make_obs(&layout, &x, &reference, &road);
        let step = mpc.solve_obs(&obs).unwrap();
        let qp = mpc.qp_from_obs(&obs).unwrap();
        let ns = (qp.a.nrows() - 2 * nu_tot) / 2;
        let (d, solver) = data.get_or_insert_with(|| {
            let d = QpData::new(&qp.h, &qp.a.rows(2 * nu_tot, ns).into_owned()).unwrap();
            let s = ActiveSetQp::new(&d);
            (d, s)
        });
        let b = qp.b.as_slice();
        let ub = b[..nu_tot].to_vec();
        let lb: Vec<f64> = b[nu_tot..2 * nu_tot].iter().map(|v| -v).collect();
        let bu = b[2 * nu_tot..2 * nu_tot + ns].to_vec();
        let bl: Vec<f64> = b[2 * nu_tot + ns..].iter().map(|v| -v).collect();
        let cold = QpSettings {
            warm_start: false,
            ..QpSettings::default()
        };
        let (out, want) = solve_dense(&qp.h, &qp.q, (&lb, &ub, &bl, &bu), solver, d, &cold);
        if step.status == MpcStatus::Relaxed {
            assert_eq!(out.status, QpStatus::Infeasible, "case {case}");
            relaxed += 1;
            continue;
        }
        assert_eq!(out.status, QpStatus::Optimal, "case {case}");
        let diff = common::max_abs_diff(mpc.last_plan(), want.as_slice());
        assert!(diff < 1e-7, "case {case} ({:?}): {diff}", step.status);
        match step.status {
            MpcStatus::Solved => solved += 1,
            MpcStatus::Unconstrained => {
                unconstrained += 1;
                assert_eq!(out.active, 0, "case {case}: unconstrained, but rows bind");
            }
            other => panic!("case {case}: {other:?}"),
        }
    }
    assert!(
        solved >= 10 && unconstrained >= 5,
        "solved {solved}, unconstrained {unconstrained}, relaxed {relaxed}"
    );
}

/// Warm-start guesses that repeat rows of the working set (linearly dependent: the one-pass
/// factorization stops at the first of them, drops it and enters the rest one by one) and
/// guesses of inactive rows change the iterations, not the answer.
#[test]
fn dependent_and_wrong_warm_guesses_change_the_iterations_not_the_answer() {
    let (n, m) = (8, 12);
    let (h, a0, _) = random_qp(n, m / 2, 21);
    // Rows 2r and 2r + 1 are the same row r of a0.
    let mut a = DMatrix::zeros(m, n);
    for r in 0..m / 2 {
        a.set_row(2 * r, &a0.row(r));
        a.set_row(2 * r + 1, &a0.row(r));
    }
    let data = QpData::new(&h, &a).unwrap();
    let lb = vec![-0.15; n];
    let ub = vec![0.15; n];
    let bl = vec![-0.1; m];
    let bu = vec![0.1; m];
    let b = (&lb[..], &ub[..], &bl[..], &bu[..]);
    let cold = QpSettings {
        warm_start: false,
        ..QpSettings::default()
    };
    let mut warm = ActiveSetQp::new(&data);
    let mut st = 5u64;
    let mut q = DVector::from_fn(n, |_, _| 6.0 * common::rand_pm1(&mut st));
    let (mut dependent_guesses, mut total_active) = (0, 0);
    for step in 0..30 {
        for v in q.iter_mut() {
            *v += 0.3 * common::rand_pm1(&mut st);
        }
        // Guess every twin of a working-set row, and the bounds of the first variable.
        let twins: Vec<(usize, bool)> = warm
            .working_set()
            .filter(|&(row, _)| row >= n)
            .map(|(row, upper)| (n + ((row - n) ^ 1), upper))
            .collect();
        dependent_guesses += twins.len();
        for (row, upper) in twins {
            warm.add_warm_start(row, upper);
        }
        warm.add_warm_start(0, step % 2 == 0);
        let (ow, xw) = solve_dense(&h, &q, b, &mut warm, &data, &QpSettings::default());
        let (oc, xc) = solve_dense(&h, &q, b, &mut ActiveSetQp::new(&data), &data, &cold);
        assert_eq!(ow.status, QpStatus::Optimal, "step {step}");
        assert_eq!(oc.status, QpStatus::Optimal, "step {step}");
        assert!(
            (&xw - &xc).amax() < 1e-10,
            "step {step}: {}",
            (&xw - &xc).amax()
        );
        let (viol, resid, wrong) = kkt(&h, &q, &a, b, &xw);
        assert!(viol < 1e-9 && resid < 1e-7 * (1.0 + q.amax()) && wrong < 1e-7);
        assert_eq!(ow.active, oc.active, "step {step}");
        total_active += oc.active;
    }
    assert!(
        dependent_guesses > 10,
        "the test needs dependent guesses: {dependent_guesses}"
    );
    assert!(
        total_active > 30,
        "the test needs active rows: {total_active}"
    );
}
