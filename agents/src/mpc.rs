//! Model predictive control (paper eqs. 23–30): the condensed QP over a horizon
//! N, solved by the dual active-set solver of [`crate::qp`] (clarabel as the
//! reference and the fallback).
//!
//! Decision `U = [u(k|k); …; u(k+N−1|k)]` (4N). With the internal model of eq. 9
//! the predictions are `X = M x + O U + N_w W` (eq. 28) with the errata fixed:
//! M stacks the powers `[I; A; A²; …; A^N]` and N_w has a zero first block row,
//! so `x(k|k) = x(k)` does not depend on W. `W = [w(k); …; w(k+N−1)]` comes
//! from rows 0..N−1 of the road preview.
//!
//! With the first-order-hold road model ([`ControlModel::road_hold`] =
//! [`RoadHold::Foh`]: `x⁺ = A x + B u + D_k w_k + D_{k+1} w_{k+1}`, the road as the
//! env's plant integrates it) `W = [w(k); …; w(k+N)]` has N + 1 rows (rows 0..N
//! of the road preview, which has H + 1 ≥ N + 1 rows) and the contribution of
//! `w(k+j)` to `x(k+i+1)` is `[j ≤ i] A^{i−j} D_k + [1 ≤ j ≤ i+1] A^{i+1−j} D_{k+1}`.
//! The default ZOH model (eq. 9) is `D_k = D_d`, `D_{k+1} = 0` with N rows.
//!
//! The cost matches the env's reward summed over the horizon: the reward of step
//! k+i−1 is `−(e(k+i)ᵀQe(k+i) + u(k+i−1)ᵀRu(k+i−1))`, so
//!
//! ```text
//! J = Σ_{i=1..N} e(k+i)ᵀ Q e(k+i) + Σ_{i=0..N−1} u(k+i)ᵀ R u(k+i),   e = y_d − C x,
//! ```
//!
//! i.e. eq. 26 with E(k) read as E(k+i), the outputs at k+1..k+N penalized
//! (e(k) does not depend on U) and the terminal weight S = Q. The reference
//! `E_d = [y_d(k+1); …; y_d(k+N)]` comes from rows 1..N of the reference preview,
//! so the layout needs `preview_steps >= N`. With `C̄`, `Q̄`, `R̄` block diagonal and
//! `Γ = C̄ O`, `Φ = C̄ M`, `Ψ = C̄ N_w` restricted to steps 1..N:
//!
//! ```text
//! J = ½ Uᵀ H U + qᵀ U + const,
//! H = 2 (ΓᵀQ̄Γ + R̄)                      (constant: precomputed once)
//! q = 2 ΓᵀQ̄ (Φ x + Ψ W − E_d)            (eq. 30's C_e without its stray factor 2)
//! ```
//!
//! Constraints, all linear in U: the box `|u(k+i)| ≤ travel_limit`, and
//! optionally the predicted actuator (LPF) travel `|u'(k+i)| ≤ travel_limit` and
//! speed `|u̇'(k+i)| ≤ speed_limit` with the matching bound on the extension
//! travelled per sample, `|u'(k+i) − u'(k+i−1)| ≤ speed_limit·dt` (the plant
//! limits both), i = 1..N.
//!
//! Each step first takes the unconstrained minimizer `U* = −H⁻¹q` (a
//! precomputed linear map of x, W and E_d, from a Cholesky factorization of H)
//! and keeps it when it satisfies every constraint. Otherwise the QP is solved
//! by [`MpcOptions::solver`]:
//!
//! * [`QpSolverKind::ActiveSet`] (default): the dual active-set solver of
//!   [`crate::qp`] on the precomputed factor of H, warm-started from the
//!   previous step's working set shifted one step, with the rows its last step
//!   had active guessed active at the new last step too; the box on u enters as bounds, the actuator
//!   rows as general two-sided rows. After its iteration cap or a numerically
//!   inconsistent step the instance's clarabel solver takes over (counted as
//!   [`MpcStats::clarabel_fallbacks`]).
//! * [`QpSolverKind::Clarabel`]: the instance's clarabel solver gets the new q
//!   and b (`update_q`, `update_b`) and solves (the reference).
//!
//! An infeasible constraint set (an actuator state already past a limit it
//! cannot return within from its current speed) has a defined answer: the
//! step drops the actuator-state rows and solves the box-constrained QP, whose
//! feasible set always holds U = 0 ([`MpcStatus::Relaxed`], counted); the
//! plant's own saturation then applies. Only if that also fails does the step
//! take the clamped LQR action ([`MpcStatus::Fallback`]). No path returns a
//! non-finite action.

use std::sync::Arc;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{DMatrix, DVector};
use taps_env_core::model::{NU, NW, NX, NY, UP, UPD};
use taps_env_core::{CostWeights, ObsLayout, RoadHold, SimConfig, VehicleParams};

use crate::agent::Agent;
use crate::error::{AgentError, Result};
use crate::lqr::{write_action, Lqr, LqrMode};
use crate::model::ControlModel;
use crate::obs::{check_action, check_parts, ObsReader};
use crate::qp::{ActiveSetQp, QpBounds, QpData, QpSettings, QpStatus};

/// The default horizon N.
pub const DEFAULT_HORIZON: usize = 20;

/// Relative tightening of the actuator-state limits in the QP, so that solver
/// tolerance and the f32 action and observation do not put the plant a hair
/// past its limits.
pub const STATE_CONSTRAINT_MARGIN: f64 = 1e-4;

/// The QP solver of the constrained steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum QpSolverKind {
    /// The dual active-set solver of [`crate::qp`], clarabel as its fallback.
    #[default]
    ActiveSet,
    /// clarabel's interior-point method (the reference).
    Clarabel,
}

impl QpSolverKind {
    /// The solver's name (`"active-set"` or `"clarabel"`).
    pub fn name(self) -> &'static str {
        match self {
            Self::ActiveSet => "active-set",
            Self::Clarabel => "clarabel",
        }
    }

    /// The solver of a name.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "active-set" | "active_set" | "activeset" => Ok(Self::ActiveSet),
            "clarabel" => Ok(Self::Clarabel),
            other => Err(AgentError::invalid(
                "solver",
                other,
                "\"active-set\" or \"clarabel\"",
            )),
        }
    }
}

/// Optional constraints of the MPC (the box on u is always on) and its QP solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MpcOptions {
    /// `|u̇'(k+i)| ≤ speed_limit` on the predicted actuator speeds, and
    /// `|u'(k+i) − u'(k+i−1)| ≤ speed_limit·dt` on the extension travelled per
    /// sample (the plant enforces both), i = 1..N. Needs `VehicleParams::speed_limit`.
    pub speed_constraints: bool,
    /// `|u'(k+i)| ≤ travel_limit` on the predicted actuator extensions.
    pub travel_state_constraints: bool,
    /// The solver of the constrained steps.
    pub solver: QpSolverKind,
}

/// How one MPC step was computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MpcStatus {
    /// The unconstrained minimizer met every constraint; no QP was solved.
    Unconstrained,
    /// The QP was solved by the selected solver.
    Solved,
    /// The active-set solver gave up (iteration cap, numerics); clarabel solved the QP.
    ClarabelFallback,
    /// The constraint set was infeasible; the box-constrained QP (actuator-state rows
    /// dropped) was solved instead.
    Relaxed,
    /// Every QP path failed; the clamped LQR (frozen) action was used.
    Fallback,
}

impl MpcStatus {
    /// The status's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Unconstrained => "unconstrained",
            Self::Solved => "solved",
            Self::ClarabelFallback => "clarabel-fallback",
            Self::Relaxed => "relaxed",
            Self::Fallback => "fallback",
        }
    }
}

/// The result of one MPC step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcStep {
    /// The first move u(k|k), m (within ±travel_limit).
    pub u: [f64; NU],
    /// How it was computed.
    pub status: MpcStatus,
    /// Solver iterations: active-set additions plus removals, or interior-point
    /// iterations when clarabel solved the step (0 when unconstrained).
    pub iterations: u32,
}

/// Counters over the life of an MPC instance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MpcStats {
    /// Steps computed.
    pub steps: u64,
    /// Steps that took the unconstrained minimizer.
    pub unconstrained: u64,
    /// Steps solved by the selected solver.
    pub solved: u64,
    /// Steps the active-set solver handed to clarabel (iteration cap or numerics).
    pub clarabel_fallbacks: u64,
    /// Steps whose constraint set was infeasible and that solved the box-only QP.
    pub relaxed: u64,
    /// Steps that fell back to the LQR action.
    pub fallbacks: u64,
    /// Active-set iterations (additions plus removals) in total.
    pub iterations: u64,
    /// clarabel interior-point iterations in total.
    pub clarabel_iterations: u64,
}

impl std::ops::AddAssign for MpcStats {
    fn add_assign(&mut self, o: Self) {
        self.steps += o.steps;
        self.unconstrained += o.unconstrained;
        self.solved += o.solved;
        self.clarabel_fallbacks += o.clarabel_fallbacks;
        self.relaxed += o.relaxed;
        self.fallbacks += o.fallbacks;
        self.iterations += o.iterations;
        self.clarabel_iterations += o.clarabel_iterations;
    }
}

impl MpcStats {
    /// The counters by name, in declaration order.
    pub fn fields(&self) -> [(&'static str, u64); 8] {
        [
            ("steps", self.steps),
            ("unconstrained", self.unconstrained),
            ("solved", self.solved),
            ("clarabel_fallbacks", self.clarabel_fallbacks),
            ("relaxed", self.relaxed),
            ("fallbacks", self.fallbacks),
            ("iterations", self.iterations),
            ("clarabel_iterations", self.clarabel_iterations),
        ]
    }
}

/// Read-only data shared by every instance of one MPC design.
struct Kernel {
    cm: ControlModel,
    horizon: usize,
    options: MpcOptions,
    /// Rows of W: N (ZOH road model) or N + 1 (FOH).
    road_rows: usize,
    /// The road weights `(D_k, D_{k+1})` of the internal model.
    dk: DMatrix<f64>,
    dk1: DMatrix<f64>,
    /// Length of `z = [x; W; E_d]` = 22 + 4·road_rows + 6N.
    nz: usize,
    /// `U* = K z`, 4N × nz.
    k_unc: DMatrix<f64>,
    /// `q = F z`, 4N × nz.
    f_lin: DMatrix<f64>,
    /// H, 4N × 4N.
    h: DMatrix<f64>,
    /// Predicted constrained actuator states `s = S_z [x; W] + S_u U`.
    s_z: DMatrix<f64>,
    s_u: DMatrix<f64>,
    /// Their nonzeros (an actuator's states depend on its own states and inputs only,
    /// so S_z has two nonzeros a row and S_u a quarter of its entries): the products
    /// of every step.
    s_z_rows: SparseRows,
    s_u_rows: SparseRows,
    /// Their limits.
    s_lim: Vec<f64>,
    p_csc: CscMatrix<f64>,
    a_csc: CscMatrix<f64>,
    /// Number of constraint rows of the QP (one-sided, as clarabel sees them).
    m: usize,
    /// The active-set solver's data: R⁻¹ of H and the rows S_u.
    qp: QpData,
    /// The box on U as bounds, ±travel_limit.
    lb: Vec<f64>,
    ub: Vec<f64>,
    /// No bound on the actuator rows (the relaxed QP).
    free_lo: Vec<f64>,
    free_hi: Vec<f64>,
    lqr: Lqr,
}

/// The MPC controller: one active-set solver state (and a clarabel solver,
/// made on first use) per instance.
pub struct Mpc {
    kernel: Arc<Kernel>,
    reader: ObsReader,
    active_set: ActiveSetQp,
    qp_settings: QpSettings,
    clarabel: Option<DefaultSolver<f64>>,
    /// Bounds of the actuator rows of this step.
    bl: Vec<f64>,
    bu: Vec<f64>,
    z: DVector<f64>,
    plan: DVector<f64>,
    qv: DVector<f64>,
    s0: DVector<f64>,
    sp: DVector<f64>,
    qbuf: Vec<f64>,
    bbuf: Vec<f64>,
    /// The last step's rows of the last working set (the warm start's guess).
    last_step_rows: Vec<(usize, bool)>,
    stats: MpcStats,
    last: Option<MpcStep>,
}

impl std::fmt::Debug for Mpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mpc")
            .field("horizon", &self.kernel.horizon)
            .field("options", &self.kernel.options)
            .field("constraints", &self.kernel.m)
            .field("clarabel_ready", &self.clarabel.is_some())
            .field("obs_dim", &self.reader.dim())
            .field("stats", &self.stats)
            .field("last", &self.last)
            .finish_non_exhaustive()
    }
}

fn solver_settings() -> Result<DefaultSettings<f64>> {
    DefaultSettingsBuilder::<f64>::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .direct_solve_method("qdldl".to_string())
        .max_threads(1)
        .max_iter(200)
        // Tight enough that the constrained plan matches an exact active-set solution
        // to ~1e-8 in action units (the defaults of 1e-8 leave ~1e-4).
        .tol_gap_abs(1e-12)
        .tol_gap_rel(1e-12)
        .tol_feas(1e-12)
        .tol_ktratio(1e-10)
        .build()
        .map_err(|e| AgentError::SolverSetup {
            what: "settings",
            detail: e.to_string(),
        })
}

/// The nonzeros of a dense matrix by rows (CSR), for `y = A x` without the zeros.
#[derive(Debug, Clone)]
struct SparseRows {
    ptr: Vec<usize>,
    col: Vec<usize>,
    val: Vec<f64>,
}

impl SparseRows {
    fn new(a: &DMatrix<f64>) -> Self {
        let mut ptr = Vec::with_capacity(a.nrows() + 1);
        let (mut col, mut val) = (Vec::new(), Vec::new());
        ptr.push(0);
        for r in 0..a.nrows() {
            for c in 0..a.ncols() {
                let v = a[(r, c)];
                if v != 0.0 {
                    col.push(c);
                    val.push(v);
                }
            }
            ptr.push(col.len());
        }
        Self { ptr, col, val }
    }

    /// `y += A x` (`y = A x` after zeroing y).
    fn mul_add(&self, x: &[f64], y: &mut [f64]) {
        for (r, yr) in y.iter_mut().enumerate() {
            let (s, e) = (self.ptr[r], self.ptr[r + 1]);
            let mut acc = 0.0;
            for (c, v) in self.col[s..e].iter().zip(&self.val[s..e]) {
                acc += v * x[*c];
            }
            *yr += acc;
        }
    }
}

/// The upper triangle of a dense symmetric matrix in CSC, every entry kept (fixed pattern).
fn dense_upper_csc(h: &DMatrix<f64>) -> CscMatrix<f64> {
    let n = h.ncols();
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::with_capacity(n * (n + 1) / 2);
    let mut nzval = Vec::with_capacity(n * (n + 1) / 2);
    colptr.push(0);
    for j in 0..n {
        for i in 0..=j {
            rowval.push(i);
            nzval.push(h[(i, j)]);
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(n, n, colptr, rowval, nzval)
}

/// `[I; −I; S_u; −S_u]` in CSC, dropping the exact zeros of S_u.
fn constraint_csc(nu_tot: usize, s_u: &DMatrix<f64>) -> CscMatrix<f64> {
    let ns = s_u.nrows();
    let m = 2 * nu_tot + 2 * ns;
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for j in 0..nu_tot {
        rowval.push(j);
        nzval.push(1.0);
        rowval.push(nu_tot + j);
        nzval.push(-1.0);
        for r in 0..ns {
            let v = s_u[(r, j)];
            if v != 0.0 {
                rowval.push(2 * nu_tot + r);
                nzval.push(v);
            }
        }
        for r in 0..ns {
            let v = s_u[(r, j)];
            if v != 0.0 {
                rowval.push(2 * nu_tot + ns + r);
                nzval.push(-v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(m, nu_tot, colptr, rowval, nzval)
}

impl Kernel {
    fn new(cm: ControlModel, horizon: usize, options: MpcOptions, lqr: Lqr) -> Result<Self> {
        let n = horizon;
        if n == 0 || n > taps_env_core::observation::MAX_PREVIEW_STEPS {
            return Err(AgentError::invalid(
                "horizon",
                n,
                format!(
                    "1..={} steps",
                    taps_env_core::observation::MAX_PREVIEW_STEPS
                ),
            ));
        }
        let speed_limit = match (options.speed_constraints, cm.speed_limit) {
            (true, None) => return Err(AgentError::invalid(
                "speed_limit",
                "None",
                "a speed limit > 0 m/s in VehicleParams when MpcOptions::speed_constraints is on",
            )),
            (_, v) => v,
        };
        let (a, b, c) = (&cm.model.ad, &cm.model.bd, &cm.model.c);
        // D_k (= D_d for ZOH) and D_{k+1} (FOH only).
        let foh = cm.road_hold == RoadHold::Foh;
        let (dk, dk1) = cm.road_weights();
        let road_rows = if foh { n + 1 } else { n };
        let nu_tot = NU * n;
        let nw_tot = NW * road_rows;
        let ny_tot = NY * n;
        let nz = NX + nw_tot + ny_tot;

        // Powers A^k (k = 0..=N), A^k B, A^k D_k and A^k D_{k+1} (k = 0..N−1).
        let mut apow = Vec::with_capacity(n + 1);
        apow.push(DMatrix::<f64>::identity(NX, NX));
        for k in 0..n {
            let next = a * &apow[k];
            apow.push(next);
        }
        let ab: Vec<DMatrix<f64>> = apow[..n].iter().map(|p| p * b).collect();
        let ad: Vec<DMatrix<f64>> = apow[..n].iter().map(|p| p * &dk).collect();
        let ad1: Vec<DMatrix<f64>> = if foh {
            apow[..n].iter().map(|p| p * &dk1).collect()
        } else {
            Vec::new()
        };
        let cab: Vec<DMatrix<f64>> = ab.iter().map(|m| c * m).collect();
        let cad: Vec<DMatrix<f64>> = ad.iter().map(|m| c * m).collect();
        let cad1: Vec<DMatrix<f64>> = ad1.iter().map(|m| c * m).collect();

        // Output predictions over steps 1..N: Y = Φ x + Γ U + Ψ W.
        let mut phi = DMatrix::<f64>::zeros(ny_tot, NX);
        let mut gam = DMatrix::<f64>::zeros(ny_tot, nu_tot);
        let mut psi = DMatrix::<f64>::zeros(ny_tot, nw_tot);
        for i in 0..n {
            phi.view_mut((NY * i, 0), (NY, NX))
                .copy_from(&(c * &apow[i + 1]));
            for j in 0..=i {
                gam.view_mut((NY * i, NU * j), (NY, NU))
                    .copy_from(&cab[i - j]);
                psi.view_mut((NY * i, NW * j), (NY, NW))
                    .copy_from(&cad[i - j]);
            }
            // FOH: w(k+j) also enters x(k+i+1) through D_{k+1}, j = 1..=i+1.
            if foh {
                for j in 1..=i + 1 {
                    let mut blk = psi.view_mut((NY * i, NW * j), (NY, NW));
                    blk += &cad1[i + 1 - j];
                }
            }
        }
        // Q̄Γ, then H = 2(ΓᵀQ̄Γ + R̄) and F = 2ΓᵀQ̄ [Φ | Ψ | −I].
        let mut qgam = gam.clone();
        for i in 0..ny_tot {
            let w = cm.weights.q[i % NY];
            qgam.row_mut(i).scale_mut(w);
        }
        let gtq = qgam.transpose();
        let mut h = &gtq * &gam * 2.0;
        for i in 0..nu_tot {
            h[(i, i)] += 2.0 * cm.weights.r[i % NU];
        }
        for i in 0..nu_tot {
            for j in (i + 1)..nu_tot {
                let v = 0.5 * (h[(i, j)] + h[(j, i)]);
                h[(i, j)] = v;
                h[(j, i)] = v;
            }
        }
        let mut f_lin = DMatrix::<f64>::zeros(nu_tot, nz);
        f_lin
            .view_mut((0, 0), (nu_tot, NX))
            .copy_from(&(&gtq * &phi * 2.0));
        f_lin
            .view_mut((0, NX), (nu_tot, nw_tot))
            .copy_from(&(&gtq * &psi * 2.0));
        f_lin
            .view_mut((0, NX + nw_tot), (nu_tot, ny_tot))
            .copy_from(&(&gtq * -2.0));
        let chol = h.clone().cholesky().ok_or_else(|| AgentError::Numerical {
            what: "MPC Hessian",
            detail: "H = 2(ΓᵀQ̄Γ + R̄) is not positive definite".into(),
        })?;
        let k_unc = -chol.solve(&f_lin);
        if k_unc.iter().any(|v| !v.is_finite()) {
            return Err(AgentError::Numerical {
                what: "MPC unconstrained solution",
                detail: "H⁻¹F is not finite".into(),
            });
        }

        // Constrained actuator signals over steps 1..N, each `s = S_x x + S_w W + S_u U`:
        // a state x(k+i+1)[st] (`delta = false`) or its change over the sample,
        // x(k+i+1)[st] − x(k+i)[st] (`delta = true`).
        let mut rows: Vec<(usize, usize, bool, f64)> = Vec::new(); // (i, state, delta, limit)
        for i in 0..n {
            for act in 0..NU {
                if options.travel_state_constraints {
                    rows.push((i, UP + act, false, cm.travel_limit));
                }
                if let (true, Some(v)) = (options.speed_constraints, speed_limit) {
                    rows.push((i, UPD + act, false, v));
                    // The plant also bounds the extension travelled per sample by v_max·dt.
                    rows.push((i, UP + act, true, v * cm.model.dt));
                }
            }
        }
        let ns = rows.len();
        let mut s_z = DMatrix::<f64>::zeros(ns, NX + nw_tot);
        let mut s_u = DMatrix::<f64>::zeros(ns, nu_tot);
        let mut s_lim = Vec::with_capacity(ns);
        for (r, &(i, st, delta, lim)) in rows.iter().enumerate() {
            // x(k+i+1)[st] = A^{i+1}[st] x + Σ_{j≤i} (A^{i−j}B)[st] u_j + (A^{i−j}D_k)[st] w_j
            //              (+ Σ_{1≤j≤i+1} (A^{i+1−j}D_{k+1})[st] w_j with FOH).
            let mut add_state = |step: usize, sign: f64| {
                for j in 0..NX {
                    s_z[(r, j)] += sign * apow[step][(st, j)];
                }
                for jb in 0..step {
                    for col in 0..NW {
                        s_z[(r, NX + NW * jb + col)] += sign * ad[step - 1 - jb][(st, col)];
                    }
                    for col in 0..NU {
                        s_u[(r, NU * jb + col)] += sign * ab[step - 1 - jb][(st, col)];
                    }
                }
                if foh {
                    for jb in 1..=step {
                        for col in 0..NW {
                            s_z[(r, NX + NW * jb + col)] += sign * ad1[step - jb][(st, col)];
                        }
                    }
                }
            };
            add_state(i + 1, 1.0);
            if delta {
                add_state(i, -1.0);
            }
            s_lim.push(lim * (1.0 - STATE_CONSTRAINT_MARGIN));
        }
        let p_csc = dense_upper_csc(&h);
        let a_csc = constraint_csc(nu_tot, &s_u);
        let m = 2 * nu_tot + 2 * ns;
        let qp = QpData::new(&h, &s_u)?;
        let travel = cm.travel_limit;
        p_csc
            .check_format()
            .and_then(|_| a_csc.check_format())
            .map_err(|e| AgentError::SolverSetup {
                what: "matrix format",
                detail: e.to_string(),
            })?;
        Ok(Self {
            cm,
            horizon,
            options,
            road_rows,
            dk,
            dk1,
            nz,
            k_unc,
            f_lin,
            h,
            s_z_rows: SparseRows::new(&s_z),
            s_u_rows: SparseRows::new(&s_u),
            s_z,
            s_u,
            s_lim,
            p_csc,
            a_csc,
            m,
            qp,
            lb: vec![-travel; nu_tot],
            ub: vec![travel; nu_tot],
            free_lo: vec![f64::NEG_INFINITY; ns],
            free_hi: vec![f64::INFINITY; ns],
            lqr,
        })
    }

    fn new_solver(&self) -> Result<DefaultSolver<f64>> {
        let nu_tot = NU * self.horizon;
        let q = vec![0.0; nu_tot];
        let mut b = vec![self.cm.travel_limit; 2 * nu_tot];
        b.extend(self.s_lim.iter().copied());
        b.extend(self.s_lim.iter().copied());
        let cones = [SupportedConeT::NonnegativeConeT(self.m)];
        let solver =
            DefaultSolver::new(&self.p_csc, &q, &self.a_csc, &b, &cones, solver_settings()?)
                .map_err(|e| AgentError::SolverSetup {
                    what: "DefaultSolver::new",
                    detail: e.to_string(),
                })?;
        if !solver.is_data_update_allowed() {
            return Err(AgentError::SolverSetup {
                what: "data updates",
                detail: "clarabel does not allow updating q and b for this problem".into(),
            });
        }
        Ok(solver)
    }
}

/// Fills `z = [x; w(k..k+road_rows−1); y_d(k+1..k+N)]` from row accessors.
fn fill_z(
    z: &mut DVector<f64>,
    n: usize,
    road_rows: usize,
    x: impl Fn(usize) -> f64,
    reference: impl Fn(usize, usize) -> f64,
    road: impl Fn(usize, usize) -> f64,
) {
    let z = z.as_mut_slice();
    for j in 0..NX {
        z[j] = x(j);
    }
    for i in 0..road_rows {
        for j in 0..NW {
            z[NX + NW * i + j] = road(i, j);
        }
    }
    for i in 0..n {
        for j in 0..NY {
            z[NX + NW * road_rows + NY * i + j] = reference(i + 1, j);
        }
    }
}

impl Mpc {
    /// The MPC of `params` at `dt` with cost `weights` and horizon N, reading
    /// observations of `layout` (SI units, full mode, `preview_steps >= N`).
    pub fn new(
        params: &VehicleParams,
        dt: f64,
        weights: &CostWeights,
        layout: &ObsLayout,
        horizon: usize,
        options: MpcOptions,
    ) -> Result<Self> {
        Self::from_model(
            ControlModel::new(params, dt, weights)?,
            layout,
            false,
            horizon,
            options,
        )
    }

    /// The MPC for a simulator configuration (parameters, dt, reward weights,
    /// layout and scaling), with the plant's own road model (`cfg.road_hold`).
    pub fn from_config(cfg: &SimConfig, horizon: usize, options: MpcOptions) -> Result<Self> {
        Self::from_config_with_road(cfg, horizon, options, cfg.road_hold)
    }

    /// [`Mpc::from_config`] with the internal road model `road_hold` (also the
    /// fallback LQR's).
    pub fn from_config_with_road(
        cfg: &SimConfig,
        horizon: usize,
        options: MpcOptions,
        road_hold: RoadHold,
    ) -> Result<Self> {
        let layout = ObsLayout::new(cfg.obs_mode, cfg.preview_steps)?;
        Self::from_model(
            ControlModel::new(&cfg.params, cfg.dt, &cfg.weights)?.with_road_hold(road_hold)?,
            &layout,
            cfg.scaled,
            horizon,
            options,
        )
    }

    /// The MPC of a [`ControlModel`] (and its road model, which the fallback LQR shares).
    pub fn from_model(
        cm: ControlModel,
        layout: &ObsLayout,
        scaled: bool,
        horizon: usize,
        options: MpcOptions,
    ) -> Result<Self> {
        let reader = ObsReader::new(layout, scaled, "MPC")?;
        if reader.preview_steps() < horizon {
            return Err(AgentError::PreviewTooShort {
                agent: "MPC",
                got: reader.preview_steps(),
                needed: horizon,
            });
        }
        let lqr = Lqr::from_model(&cm, layout, scaled, LqrMode::Frozen)?;
        let kernel = Arc::new(Kernel::new(cm, horizon, options, lqr)?);
        Self::with_kernel(kernel, reader)
    }

    fn with_kernel(kernel: Arc<Kernel>, reader: ObsReader) -> Result<Self> {
        let clarabel = match kernel.options.solver {
            QpSolverKind::Clarabel => Some(kernel.new_solver()?),
            QpSolverKind::ActiveSet => None,
        };
        let nu_tot = NU * kernel.horizon;
        let ns = kernel.s_lim.len();
        Ok(Self {
            active_set: ActiveSetQp::new(&kernel.qp),
            qp_settings: QpSettings::default(),
            clarabel,
            bl: vec![0.0; ns],
            bu: vec![0.0; ns],
            z: DVector::zeros(kernel.nz),
            plan: DVector::zeros(nu_tot),
            qv: DVector::zeros(nu_tot),
            s0: DVector::zeros(ns),
            sp: DVector::zeros(ns),
            qbuf: vec![0.0; nu_tot],
            bbuf: vec![0.0; kernel.m],
            last_step_rows: Vec::with_capacity(NU + ns / kernel.horizon),
            reader,
            kernel,
            stats: MpcStats::default(),
            last: None,
        })
    }

    /// A fresh instance of the same design: shares the precomputed matrices and
    /// the solver settings, has its own solver state, warm start and zeroed
    /// counters (one per env row in a batch).
    pub fn replicate(&self) -> Result<Self> {
        let mut twin = Self::with_kernel(Arc::clone(&self.kernel), self.reader.clone())?;
        twin.qp_settings = self.qp_settings;
        Ok(twin)
    }

    /// `n` fresh instances of this design (see [`Mpc::replicate`]).
    pub fn replicas(&self, n: usize) -> Result<Vec<Self>> {
        (0..n).map(|_| self.replicate()).collect()
    }

    /// Treat observations as divided by the layout's nominal scales (or not).
    pub fn set_scaled_obs(&mut self, scaled: bool) -> Result<()> {
        self.reader = ObsReader::new(self.reader.layout(), scaled, "MPC")?;
        Ok(())
    }

    /// Caps the active-set iterations of one step (default 1000); a step that
    /// reaches the cap is solved by clarabel and counted.
    pub fn set_active_set_max_iter(&mut self, max_iter: u32) {
        self.qp_settings.max_iter = max_iter;
    }

    /// Turns the active-set warm start on or off (on by default).
    pub fn set_warm_start(&mut self, on: bool) {
        self.qp_settings.warm_start = on;
    }

    /// The horizon N.
    pub fn horizon(&self) -> usize {
        self.kernel.horizon
    }

    /// The options.
    pub fn options(&self) -> MpcOptions {
        self.kernel.options
    }

    /// The internal road model (ZOH: eq. 9; FOH: the plant's piecewise-linear road).
    pub fn road_hold(&self) -> RoadHold {
        self.kernel.cm.road_hold
    }

    /// The road preview rows the prediction reads: N (ZOH) or N + 1 (FOH).
    pub fn road_rows(&self) -> usize {
        self.kernel.road_rows
    }

    /// The QP Hessian H = 2(ΓᵀQ̄Γ + R̄), 4N × 4N.
    pub fn hessian(&self) -> &DMatrix<f64> {
        &self.kernel.h
    }

    /// Number of inequality rows of the QP (box plus state constraints).
    pub fn num_constraints(&self) -> usize {
        self.kernel.m
    }

    /// The fallback LQR (frozen mode, the same road model).
    pub fn lqr(&self) -> &Lqr {
        &self.kernel.lqr
    }

    /// The actuator travel limit, m.
    pub fn travel_limit(&self) -> f64 {
        self.kernel.cm.travel_limit
    }

    /// The observation length.
    pub fn obs_dim(&self) -> usize {
        self.reader.dim()
    }

    /// Counters so far.
    pub fn stats(&self) -> MpcStats {
        self.stats
    }

    /// The last step, if any.
    pub fn last_step(&self) -> Option<MpcStep> {
        self.last
    }

    /// The last plan U = [u(k|k); …; u(k+N−1|k)] (4N, m). After a fallback it
    /// holds the unconstrained minimizer, not the applied LQR move.
    pub fn last_plan(&self) -> &[f64] {
        self.plan.as_slice()
    }

    /// Predicts the internal model (eq. 9, or its FOH road) from `x` under
    /// `plan` (4N) and the road rows 0..N−1 (ZOH) or 0..N (FOH) of `road`
    /// (rows × 4): the states x(k+1..k+N).
    pub fn predict(&self, x: &[f64], road: &[f64], plan: &[f64]) -> Result<Vec<[f64; NX]>> {
        let n = self.kernel.horizon;
        check_parts(x, &[0.0; NY], road, 0, self.kernel.road_rows)?;
        if plan.len() != NU * n {
            return Err(AgentError::shape(
                "plan",
                format!("{} entries (4 × horizon)", NU * n),
                plan.len(),
            ));
        }
        let k = &self.kernel;
        let m = &k.cm.model;
        let foh = k.cm.road_hold == RoadHold::Foh;
        let mut xs = DVector::from_column_slice(x);
        let mut out = Vec::with_capacity(n);
        for i in 0..n {
            let u = DVector::from_column_slice(&plan[NU * i..NU * (i + 1)]);
            let w = DVector::from_column_slice(&road[NW * i..NW * (i + 1)]);
            xs = if foh {
                let w1 = DVector::from_column_slice(&road[NW * (i + 1)..NW * (i + 2)]);
                &m.ad * &xs + &m.bd * u + &k.dk * w + &k.dk1 * w1
            } else {
                &m.ad * &xs + &m.bd * u + &m.dd * w
            };
            let mut row = [0.0; NX];
            row.copy_from_slice(xs.as_slice());
            out.push(row);
        }
        Ok(out)
    }

    /// One MPC step from SI inputs: `x` (22), `reference` (rows × 6, row-major,
    /// row 0 = y_d(k); rows 1..=N are used) and `road` (rows × 4, row 0 = w(k);
    /// rows 0..N−1 are used, 0..N with the FOH road model).
    pub fn solve(&mut self, x: &[f64], reference: &[f64], road: &[f64]) -> Result<MpcStep> {
        let n = self.kernel.horizon;
        let road_rows = self.kernel.road_rows;
        check_parts(x, reference, road, n + 1, road_rows)?;
        fill_z(
            &mut self.z,
            n,
            road_rows,
            |j| x[j],
            |r, j| reference[r * NY + j],
            |r, j| road[r * NW + j],
        );
        let step = match self.core()? {
            Some(step) => step,
            None => self.fallback(self.kernel.lqr.control(x, reference, road)?),
        };
        self.last = Some(step);
        Ok(step)
    }

    /// One MPC step from an observation (checked).
    pub fn solve_obs(&mut self, obs: &[f32]) -> Result<MpcStep> {
        self.reader.check(obs)?;
        let n = self.kernel.horizon;
        let road_rows = self.kernel.road_rows;
        let rd = &self.reader;
        fill_z(
            &mut self.z,
            n,
            road_rows,
            |j| rd.x(obs, j),
            |r, j| rd.reference(obs, r, j),
            |r, j| rd.road(obs, r, j),
        );
        let step = match self.core()? {
            Some(step) => step,
            None => {
                let u = self.kernel.lqr.control_obs(obs)?;
                self.fallback(u)
            }
        };
        self.last = Some(step);
        Ok(step)
    }

    fn fallback(&mut self, mut u: [f64; NU]) -> MpcStep {
        let t = self.kernel.cm.travel_limit;
        for v in u.iter_mut() {
            *v = v.clamp(-t, t);
        }
        self.stats.fallbacks += 1;
        MpcStep {
            u,
            status: MpcStatus::Fallback,
            iterations: 0,
        }
    }

    /// Solves with `z` filled; `None` when every QP path failed.
    fn core(&mut self) -> Result<Option<MpcStep>> {
        let k = Arc::clone(&self.kernel);
        let travel = k.cm.travel_limit;
        self.stats.steps += 1;
        self.plan.gemv(1.0, &k.k_unc, &self.z, 0.0);
        let ns = k.s_lim.len();
        if ns > 0 {
            let zxw = &self.z.as_slice()[..NX + NW * k.road_rows];
            self.s0.fill(0.0);
            k.s_z_rows.mul_add(zxw, self.s0.as_mut_slice());
        }
        let box_ok = self.plan.iter().all(|v| v.abs() <= travel);
        let state_ok = box_ok
            && (ns == 0 || {
                self.sp.copy_from(&self.s0);
                k.s_u_rows
                    .mul_add(self.plan.as_slice(), self.sp.as_mut_slice());
                self.sp.iter().zip(&k.s_lim).all(|(s, lim)| s.abs() <= *lim)
            });
        if state_ok {
            self.stats.unconstrained += 1;
            // The optimal working set is empty: the next constrained step starts cold.
            self.active_set.reset_warm_start();
            return Ok(Some(self.first_move(MpcStatus::Unconstrained, 0)));
        }
        for r in 0..ns {
            self.bl[r] = -k.s_lim[r] - self.s0[r];
            self.bu[r] = k.s_lim[r] - self.s0[r];
        }
        let mut infeasible = false;
        if k.options.solver == QpSolverKind::ActiveSet {
            // Row i of the last plan is row i − 1 of this one: shift the working set.
            let (nu_tot, per_step) = (NU * k.horizon, ns / k.horizon);
            // The rows of the last step that were active are guessed active at the new
            // last step too (the shifted rows cover steps 0..N−2 only).
            self.last_step_rows.clear();
            for (row, upper) in self.active_set.working_set() {
                let last = if row < nu_tot {
                    row + NU >= nu_tot
                } else {
                    row + per_step >= nu_tot + ns
                };
                if last && self.last_step_rows.len() < self.last_step_rows.capacity() {
                    self.last_step_rows.push((row, upper));
                }
            }
            self.active_set.map_warm_start(|row| {
                if row < nu_tot {
                    row.checked_sub(NU)
                } else {
                    (row - nu_tot).checked_sub(per_step).map(|r| nu_tot + r)
                }
            });
            for &(row, upper) in &self.last_step_rows {
                self.active_set.add_warm_start(row, upper);
            }
            let (status, iters) = self.solve_active_set(false);
            match status {
                QpStatus::Optimal => {
                    self.stats.solved += 1;
                    return Ok(Some(self.first_move(MpcStatus::Solved, iters)));
                }
                QpStatus::Infeasible => infeasible = true,
                QpStatus::IterationLimit | QpStatus::Numerical => {}
            }
        }
        if !infeasible {
            if let Some(iters) = self.solve_clarabel()? {
                let status = match k.options.solver {
                    QpSolverKind::Clarabel => {
                        self.stats.solved += 1;
                        MpcStatus::Solved
                    }
                    QpSolverKind::ActiveSet => {
                        self.stats.clarabel_fallbacks += 1;
                        MpcStatus::ClarabelFallback
                    }
                };
                return Ok(Some(self.first_move(status, iters)));
            }
        }
        // No U meets the actuator rows (or no solver could tell): the box-only QP.
        let (status, iters) = self.solve_active_set(true);
        if status == QpStatus::Optimal {
            self.stats.relaxed += 1;
            return Ok(Some(self.first_move(MpcStatus::Relaxed, iters)));
        }
        Ok(None)
    }

    /// The active-set solve of this step's QP into `plan` (the box only when
    /// `relaxed`), from the unconstrained minimizer in `plan`.
    fn solve_active_set(&mut self, relaxed: bool) -> (QpStatus, u32) {
        let k = &self.kernel;
        self.qv.copy_from(&self.plan);
        let (bl, bu) = if relaxed {
            (&k.free_lo, &k.free_hi)
        } else {
            (&self.bl, &self.bu)
        };
        let bounds = QpBounds {
            lb: &k.lb,
            ub: &k.ub,
            bl,
            bu,
        };
        let settings = QpSettings {
            warm_start: !relaxed && self.qp_settings.warm_start,
            ..self.qp_settings
        };
        let out = self.active_set.solve(
            &k.qp,
            self.qv.as_slice(),
            bounds,
            &settings,
            self.plan.as_mut_slice(),
        );
        self.stats.iterations += u64::from(out.iterations);
        if out.status != QpStatus::Optimal {
            // Keep the unconstrained minimizer as the plan for the other paths.
            self.plan.copy_from(&self.qv);
        }
        (out.status, out.iterations)
    }

    /// clarabel on this step's QP into `plan`; `Some(iterations)` when solved.
    fn solve_clarabel(&mut self) -> Result<Option<u32>> {
        let k = Arc::clone(&self.kernel);
        let nu_tot = NU * k.horizon;
        let ns = k.s_lim.len();
        let solver = match &mut self.clarabel {
            Some(solver) => solver,
            slot => slot.insert(k.new_solver()?),
        };
        self.qv.gemv(1.0, &k.f_lin, &self.z, 0.0);
        self.qbuf.copy_from_slice(self.qv.as_slice());
        for i in 0..2 * nu_tot {
            self.bbuf[i] = k.cm.travel_limit;
        }
        for r in 0..ns {
            self.bbuf[2 * nu_tot + r] = self.bu[r];
            self.bbuf[2 * nu_tot + ns + r] = -self.bl[r];
        }
        let upd = |e: clarabel::solver::DataUpdateError| AgentError::SolverSetup {
            what: "update_q/update_b",
            detail: e.to_string(),
        };
        solver.update_q(&self.qbuf).map_err(upd)?;
        solver.update_b(&self.bbuf).map_err(upd)?;
        solver.solve();
        let sol = &solver.solution;
        let ok = matches!(
            sol.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) && sol.x.len() == nu_tot
            && sol.x.iter().all(|v| v.is_finite());
        self.stats.clarabel_iterations += u64::from(sol.iterations);
        if !ok {
            return Ok(None);
        }
        self.plan.as_mut_slice().copy_from_slice(&sol.x);
        Ok(Some(sol.iterations))
    }

    /// The step of the current plan's first move, clamped to the box.
    fn first_move(&self, status: MpcStatus, iterations: u32) -> MpcStep {
        let travel = self.kernel.cm.travel_limit;
        let mut u = [0.0; NU];
        for (i, v) in u.iter_mut().enumerate() {
            *v = self.plan[i].clamp(-travel, travel);
        }
        MpcStep {
            u,
            status,
            iterations,
        }
    }
}

/// The QP of one MPC step, `min ½UᵀHU + qᵀU s.t. A U ≤ b`, for cross-checks with other solvers.
#[derive(Debug, Clone, PartialEq)]
pub struct QpProblem {
    /// Hessian H (4N × 4N).
    pub h: DMatrix<f64>,
    /// Linear term q (4N).
    pub q: DVector<f64>,
    /// Constraint matrix A (m × 4N): `[I; −I; S_u; −S_u]`.
    pub a: DMatrix<f64>,
    /// Constraint bound b (m).
    pub b: DVector<f64>,
}

impl Mpc {
    /// The QP this controller solves for observation `obs` (checked), as dense matrices.
    pub fn qp_from_obs(&self, obs: &[f32]) -> Result<QpProblem> {
        self.reader.check(obs)?;
        let k = &self.kernel;
        let n = k.horizon;
        let nu_tot = NU * n;
        let rd = &self.reader;
        let mut z = DVector::zeros(k.nz);
        fill_z(
            &mut z,
            n,
            k.road_rows,
            |j| rd.x(obs, j),
            |r, j| rd.reference(obs, r, j),
            |r, j| rd.road(obs, r, j),
        );
        let q = &k.f_lin * &z;
        let ns = k.s_lim.len();
        let s0 = &k.s_z * z.rows(0, NX + NW * k.road_rows);
        let mut a = DMatrix::zeros(k.m, nu_tot);
        let mut b = DVector::zeros(k.m);
        for i in 0..nu_tot {
            a[(i, i)] = 1.0;
            a[(nu_tot + i, i)] = -1.0;
            b[i] = k.cm.travel_limit;
            b[nu_tot + i] = k.cm.travel_limit;
        }
        for r in 0..ns {
            for j in 0..nu_tot {
                a[(2 * nu_tot + r, j)] = k.s_u[(r, j)];
                a[(2 * nu_tot + ns + r, j)] = -k.s_u[(r, j)];
            }
            b[2 * nu_tot + r] = k.s_lim[r] - s0[r];
            b[2 * nu_tot + ns + r] = k.s_lim[r] + s0[r];
        }
        Ok(QpProblem {
            h: k.h.clone(),
            q,
            a,
            b,
        })
    }
}

impl Agent for Mpc {
    fn act(&mut self, obs: &[f32], action: &mut [f32]) -> Result<()> {
        check_action(action)?;
        let step = self.solve_obs(obs)?;
        write_action(&step.u, self.kernel.cm.travel_limit, action);
        Ok(())
    }

    fn obs_dim(&self) -> usize {
        self.reader.dim()
    }

    fn name(&self) -> &'static str {
        "MPC"
    }
}
