//! The discrete algebraic Riccati equation (paper eq. 21) by the structured
//! doubling algorithm.
//!
//! Solves `P = AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q` for the stabilizing P, with Q
//! symmetric positive semidefinite and R symmetric positive definite. The SDA
//! (Chu, Fan, Lin & Wang, 2004) iterates
//!
//! ```text
//! A₀ = A, G₀ = B R⁻¹ Bᵀ, H₀ = Q,
//! W  = I + G_k H_k,
//! A_{k+1} = A_k W⁻¹ A_k,
//! G_{k+1} = G_k + A_k W⁻¹ G_k A_kᵀ,
//! H_{k+1} = H_k + A_kᵀ H_k W⁻¹ A_k,
//! ```
//!
//! and H_k → P quadratically when (A, B) is stabilizable and (A, Q^½) is
//! detectable, which is all the TAPS model offers (Q = CᵀQ_yC is only
//! semidefinite). After convergence the relative residual and the closed-loop
//! spectral radius ρ(A − BK) are checked.

use nalgebra::DMatrix;

use crate::error::{AgentError, Result};

/// Tolerances of [`solve_dare_with`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DareOptions {
    /// Stop when `‖H_{k+1} − H_k‖_F ≤ tol·‖H_{k+1}‖_F`.
    pub tol: f64,
    /// Iteration cap of the doubling (each iteration squares the convergence factor).
    pub max_iter: usize,
    /// The largest accepted relative residual of the returned P.
    pub max_residual: f64,
}

impl Default for DareOptions {
    fn default() -> Self {
        Self {
            tol: 1e-14,
            max_iter: 100,
            max_residual: 1e-8,
        }
    }
}

/// The stabilizing solution of the DARE.
#[derive(Debug, Clone, PartialEq)]
pub struct DareSolution {
    /// P, symmetric, n × n.
    pub p: DMatrix<f64>,
    /// The optimal gain `K = (R + BᵀPB)⁻¹BᵀPA`, m × n (the control is u = −Kx).
    pub k: DMatrix<f64>,
    /// Relative residual `‖P − (AᵀPA − AᵀPB K + Q)‖_F / max(‖P‖_F, ‖Q‖_F)`.
    pub residual: f64,
    /// ρ(A − BK), < 1.
    pub spectral_radius: f64,
    /// Doubling iterations run.
    pub iterations: usize,
}

fn check_finite(name: &'static str, m: &DMatrix<f64>) -> Result<()> {
    if let Some(v) = m.iter().find(|v| !v.is_finite()) {
        return Err(AgentError::invalid(name, v, "a matrix of finite numbers"));
    }
    Ok(())
}

fn check_shape(name: &'static str, m: &DMatrix<f64>, rows: usize, cols: usize) -> Result<()> {
    if m.nrows() != rows || m.ncols() != cols {
        return Err(AgentError::shape(
            name,
            format!("{rows} × {cols}"),
            format!("{} × {}", m.nrows(), m.ncols()),
        ));
    }
    Ok(())
}

fn check_symmetric(name: &'static str, m: &DMatrix<f64>) -> Result<()> {
    let scale = m.amax().max(f64::MIN_POSITIVE);
    let asym = (m - m.transpose()).amax();
    if asym > 1e-10 * scale {
        return Err(AgentError::invalid(
            name,
            format!("a matrix with max |M − Mᵀ| = {asym:e}"),
            "a symmetric matrix",
        ));
    }
    Ok(())
}

fn symmetrize(m: &mut DMatrix<f64>) {
    let n = m.nrows();
    for i in 0..n {
        for j in (i + 1)..n {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
}

/// The spectral radius of a square matrix (largest eigenvalue modulus), by a real Schur form.
pub fn spectral_radius(m: &DMatrix<f64>) -> Result<f64> {
    if m.nrows() != m.ncols() {
        return Err(AgentError::shape(
            "matrix",
            "a square matrix",
            format!("{} × {}", m.nrows(), m.ncols()),
        ));
    }
    if m.nrows() == 0 {
        return Ok(0.0);
    }
    check_finite("matrix", m)?;
    let schur = m
        .clone()
        .try_schur(f64::EPSILON, 10_000)
        .ok_or_else(|| AgentError::Numerical {
            what: "spectral radius",
            detail: "the Schur decomposition did not converge".into(),
        })?;
    Ok(schur
        .complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max))
}

/// The Riccati right-hand side `AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q` and the gain K.
fn riccati_map(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
    let pa = p * a;
    let pb = p * b;
    let s = r + b.transpose() * &pb;
    let chol = s.cholesky().ok_or_else(|| AgentError::Numerical {
        what: "DARE gain",
        detail: "R + BᵀPB is not positive definite".into(),
    })?;
    let k = chol.solve(&(b.transpose() * &pa));
    let rhs = a.transpose() * &pa - a.transpose() * &pb * &k + q;
    Ok((rhs, k))
}

/// Relative residual of a candidate P, with its gain K.
pub fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<f64> {
    let (rhs, _) = riccati_map(a, b, q, r, p)?;
    let scale = p.norm().max(q.norm()).max(f64::MIN_POSITIVE);
    Ok((p - rhs).norm() / scale)
}

/// Solves the DARE with [`DareOptions::default`].
pub fn solve_dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DareSolution> {
    solve_dare_with(a, b, q, r, &DareOptions::default())
}

/// Solves `P = AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q` by the structured doubling algorithm.
///
/// A is n × n, B n × m, Q n × n symmetric positive semidefinite, R m × m
/// symmetric positive definite. Errors: shapes, non-finite entries, an R that
/// is not positive definite, the iteration cap, a residual above
/// `opts.max_residual`, or a closed loop that is not stable (the pair is not
/// stabilizable or not detectable).
pub fn solve_dare_with(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    opts: &DareOptions,
) -> Result<DareSolution> {
    let n = a.nrows();
    let m = b.ncols();
    check_shape("a", a, n, n)?;
    check_shape("b", b, n, m)?;
    check_shape("q", q, n, n)?;
    check_shape("r", r, m, m)?;
    if n == 0 || m == 0 {
        return Err(AgentError::invalid(
            "a, b",
            format!("n = {n}, m = {m}"),
            "n >= 1 states and m >= 1 inputs",
        ));
    }
    for (name, mat) in [("a", a), ("b", b), ("q", q), ("r", r)] {
        check_finite(name, mat)?;
    }
    check_symmetric("q", q)?;
    check_symmetric("r", r)?;
    if !(opts.tol > 0.0 && opts.max_iter > 0 && opts.max_residual > 0.0) {
        return Err(AgentError::invalid(
            "DareOptions",
            format!("{opts:?}"),
            "tol > 0, max_iter >= 1, max_residual > 0",
        ));
    }
    let r_chol = r.clone().cholesky().ok_or_else(|| {
        AgentError::invalid("r", "a matrix that is not positive definite", "R = Rᵀ > 0")
    })?;

    let eye = DMatrix::<f64>::identity(n, n);
    let mut ak = a.clone();
    let mut gk = b * r_chol.solve(&b.transpose());
    symmetrize(&mut gk);
    let mut hk = q.clone();
    let mut change = f64::INFINITY;
    let mut iterations = 0;
    let mut converged = false;
    while iterations < opts.max_iter {
        iterations += 1;
        let w = &eye + &gk * &hk;
        let lu = w.lu();
        let v1 = lu.solve(&ak).ok_or_else(|| AgentError::NotStabilizable {
            spectral_radius: f64::NAN,
            detail: format!("I + G·H is singular at doubling iteration {iterations}"),
        })?;
        let v2 = lu.solve(&gk).ok_or_else(|| AgentError::NotStabilizable {
            spectral_radius: f64::NAN,
            detail: format!("I + G·H is singular at doubling iteration {iterations}"),
        })?;
        let mut g_next = &gk + &ak * v2 * ak.transpose();
        let mut h_next = &hk + ak.transpose() * &hk * &v1;
        symmetrize(&mut g_next);
        symmetrize(&mut h_next);
        let a_next = &ak * &v1;
        if h_next.iter().chain(g_next.iter()).any(|v| !v.is_finite()) {
            return Err(AgentError::NotStabilizable {
                spectral_radius: f64::NAN,
                detail: format!("the doubling iterates diverged at iteration {iterations}"),
            });
        }
        let h_norm = h_next.norm();
        change = (&h_next - &hk).norm() / h_norm.max(f64::MIN_POSITIVE);
        ak = a_next;
        gk = g_next;
        hk = h_next;
        if change <= opts.tol || (h_norm == 0.0 && ak.amax() == 0.0) {
            converged = true;
            break;
        }
    }
    if !converged {
        // Quadratic convergence stalls at round-off: accept a change at the noise
        // floor if the residual test below passes, otherwise report the cap.
        if change.is_nan() || change > 1e3 * opts.tol {
            return Err(AgentError::DareNotConverged {
                iterations,
                change,
                tol: opts.tol,
            });
        }
    }
    let p = hk;
    let (rhs, k) = riccati_map(a, b, q, r, &p)?;
    let scale = p.norm().max(q.norm()).max(f64::MIN_POSITIVE);
    let residual = (&p - rhs).norm() / scale;
    let a_cl = a - b * &k;
    let rho = spectral_radius(&a_cl)?;
    if rho.is_nan() || rho >= 1.0 {
        return Err(AgentError::NotStabilizable {
            spectral_radius: rho,
            detail: "the solution found is not stabilizing".into(),
        });
    }
    if residual.is_nan() || residual > opts.max_residual {
        return Err(AgentError::DareResidual {
            residual,
            allowed: opts.max_residual,
        });
    }
    Ok(DareSolution {
        p,
        k,
        residual,
        spectral_radius: rho,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalar_dare_matches_closed_form() {
        // p = a²p − a²p²b²/(r + b²p) + q with a = 2, b = 1, q = 1, r = 1:
        // p² − 4p − 1 = 0 → p = 2 + √5.
        let a = DMatrix::from_element(1, 1, 2.0);
        let b = DMatrix::from_element(1, 1, 1.0);
        let q = DMatrix::from_element(1, 1, 1.0);
        let r = DMatrix::from_element(1, 1, 1.0);
        let s = solve_dare(&a, &b, &q, &r);
        assert!(s.is_ok(), "{s:?}");
        if let Ok(s) = s {
            assert!((s.p[(0, 0)] - (2.0 + 5f64.sqrt())).abs() < 1e-12);
            assert!(s.spectral_radius < 1.0);
        }
    }

    #[test]
    fn unstabilizable_pair_is_an_error() {
        // An unstable mode that B cannot reach.
        let a = DMatrix::from_row_slice(2, 2, &[1.5, 0.0, 0.0, 0.5]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let q = DMatrix::identity(2, 2);
        let r = DMatrix::identity(1, 1);
        let s = solve_dare(&a, &b, &q, &r);
        assert!(
            matches!(
                s,
                Err(AgentError::NotStabilizable { .. } | AgentError::DareNotConverged { .. })
            ),
            "{s:?}"
        );
    }

    #[test]
    fn undetectable_unstable_mode_is_an_error() {
        // The unstable mode is invisible to Q: the minimal-cost P leaves it unstable.
        let a = DMatrix::from_row_slice(2, 2, &[1.2, 0.0, 0.0, 0.5]);
        let b = DMatrix::identity(2, 2);
        let q = DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 0.0, 1.0]);
        let r = DMatrix::identity(2, 2);
        let s = solve_dare(&a, &b, &q, &r);
        assert!(
            matches!(
                s,
                Err(AgentError::NotStabilizable { .. } | AgentError::DareNotConverged { .. })
            ),
            "{s:?}"
        );
    }

    #[test]
    fn iteration_cap_is_a_named_error() {
        let a = DMatrix::from_row_slice(2, 2, &[1.1, 0.3, 0.0, 0.9]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let q = DMatrix::identity(2, 2);
        let r = DMatrix::identity(1, 1);
        let opts = DareOptions {
            max_iter: 1,
            ..DareOptions::default()
        };
        let s = solve_dare_with(&a, &b, &q, &r, &opts);
        assert!(
            matches!(s, Err(AgentError::DareNotConverged { iterations: 1, .. })),
            "{s:?}"
        );
        assert!(solve_dare(&a, &b, &q, &r).is_ok());
    }

    #[test]
    fn bad_shapes_and_r_are_named() {
        let a = DMatrix::identity(2, 2);
        let b = DMatrix::from_element(3, 1, 1.0);
        let q = DMatrix::identity(2, 2);
        let r = DMatrix::identity(1, 1);
        assert!(matches!(
            solve_dare(&a, &b, &q, &r),
            Err(AgentError::Shape { field: "b", .. })
        ));
        let b = DMatrix::from_element(2, 1, 1.0);
        let r0 = DMatrix::from_element(1, 1, 0.0);
        assert!(matches!(
            solve_dare(&a, &b, &q, &r0),
            Err(AgentError::InvalidParameter { ref field, .. }) if field == "r"
        ));
    }
}
