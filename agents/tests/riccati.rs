#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use nalgebra::DMatrix;
use proptest::prelude::*;
use taps_agents::{dare_residual, solve_dare, spectral_radius, AgentError};

/// Plain Riccati (value) iteration from P = Q: slow but independent of the SDA.
fn riccati_iteration(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    iters: usize,
) -> DMatrix<f64> {
    let mut p = q.clone();
    for _ in 0..iters {
        let s = r + b.transpose() * &p * b;
        let k = s.cholesky().unwrap().solve(&(b.transpose() * &p * a));
        let next = a.transpose() * &p * a - a.transpose() * &p * b * k + q;
        p = (&next + next.transpose()) * 0.5;
    }
    p
}

#[test]
fn dare_on_the_taps_model_has_tiny_residual_and_a_stable_loop() {
    let cm = common::default_model();
    let (a, b) = (&cm.model.ad, &cm.model.bd);
    let (q, r) = (cm.q_state(), cm.r_input());
    let s = solve_dare(a, b, &q, &r).unwrap();
    assert!(s.residual < 1e-9, "residual {}", s.residual);
    assert!(s.spectral_radius < 1.0, "rho {}", s.spectral_radius);
    // Independent checks of the returned numbers.
    let res = dare_residual(a, b, &q, &r, &s.p).unwrap();
    assert!(res < 1e-9, "recomputed residual {res}");
    let rho = spectral_radius(&(a - b * &s.k)).unwrap();
    assert!((rho - s.spectral_radius).abs() < 1e-12 && rho < 1.0);
    assert!(rel_sym(&s.p) < 1e-14, "P not symmetric");
    let eig = s.p.clone().symmetric_eigenvalues();
    assert!(eig.min() > -1e-9 * eig.max(), "P not PSD: {}", eig.min());
    // K = (R + BᵀPB)⁻¹BᵀPA.
    let kk = (&r + b.transpose() * &s.p * b)
        .lu()
        .solve(&(b.transpose() * &s.p * a))
        .unwrap();
    assert!(common::rel_diff(&kk, &s.k) < 1e-10);
    // The SDA agrees with plain Riccati iteration (ρ ≈ 0.95, so 3000 sweeps converge).
    let p_it = riccati_iteration(a, b, &q, &r, 3000);
    let d = common::rel_diff(&p_it, &s.p);
    assert!(d < 1e-8, "SDA vs value iteration: {d}");
}

fn rel_sym(p: &DMatrix<f64>) -> f64 {
    (p - p.transpose()).norm() / p.norm()
}

#[test]
fn dare_rejects_non_finite_input() {
    let mut a = DMatrix::identity(2, 2) * 0.5;
    a[(0, 1)] = f64::NAN;
    let b = DMatrix::identity(2, 2);
    let q = DMatrix::identity(2, 2);
    let r = DMatrix::identity(2, 2);
    assert!(matches!(
        solve_dare(&a, &b, &q, &r),
        Err(AgentError::InvalidParameter { ref field, .. }) if field == "a"
    ));
}

#[test]
fn dare_marginal_mode_without_control_is_not_stabilizable() {
    // A rotation (|λ| = 1) that B cannot reach: no stabilizing solution.
    let c = 0.6f64;
    let s = 0.8f64;
    let a = DMatrix::from_row_slice(3, 3, &[c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 0.9]);
    let b = DMatrix::from_row_slice(3, 1, &[0.0, 0.0, 1.0]);
    let q = DMatrix::identity(3, 3);
    let r = DMatrix::identity(1, 1);
    let out = solve_dare(&a, &b, &q, &r);
    assert!(
        matches!(
            out,
            Err(AgentError::NotStabilizable { .. }
                | AgentError::DareNotConverged { .. }
                | AgentError::DareResidual { .. })
        ),
        "{out:?}"
    );
}

fn random_system(n: usize, m: usize, rho: f64, seed: u64) -> Option<[DMatrix<f64>; 4]> {
    let mut st = seed;
    let mut a = DMatrix::from_fn(n, n, |_, _| common::rand_pm1(&mut st));
    let r0 = spectral_radius(&a).ok()?;
    if r0 < 1e-3 {
        return None;
    }
    a *= rho / r0;
    let b = DMatrix::from_fn(n, m, |_, _| common::rand_pm1(&mut st));
    let l = DMatrix::from_fn(n, n, |_, _| 0.1 * common::rand_pm1(&mut st));
    let q = DMatrix::identity(n, n) + &l * l.transpose();
    let q = (&q + q.transpose()) * 0.5;
    let r = DMatrix::identity(m, m);
    Some([a, b, q, r])
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn dare_on_random_stabilizable_systems(
        n in 1usize..=7,
        m in 1usize..=3,
        rho in 0.05f64..1.5,
        seed in any::<u64>(),
    ) {
        let Some([a, b, q, r]) = random_system(n, m, rho, seed) else {
            return Ok(());
        };
        let s = solve_dare(&a, &b, &q, &r);
        prop_assert!(s.is_ok(), "{:?}", s);
        let s = s.unwrap();
        prop_assert!(s.residual < 1e-9, "residual {}", s.residual);
        prop_assert!(s.spectral_radius < 1.0);
        let res = dare_residual(&a, &b, &q, &r, &s.p).unwrap();
        prop_assert!(res < 1e-9);
        // For a clearly stable closed loop, plain iteration converges: compare.
        if s.spectral_radius < 0.9 {
            let p_it = riccati_iteration(&a, &b, &q, &r, 800);
            let d = common::rel_diff(&p_it, &s.p);
            prop_assert!(d < 1e-8, "SDA vs value iteration: {}", d);
        }
    }
}
