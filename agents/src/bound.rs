//! The clairvoyant bound J*: the least episode cost that any agent can reach on one car,
//! computed with the whole road and reference known in advance.
//!
//! The env's episode cost (its reward summed over the episode, eq. 12) is
//!
//! ```text
//! J = Σ_{k=0..T−1} e(k+1)ᵀ Q e(k+1) + u(k)ᵀ R u(k),   e = y_d − C x,
//! x(k+1) = A_d x(k) + B_d u(k) + D_k w(k) + D_{k+1} w(k+1),
//! ```
//!
//! with x(0), w(0..T) and y_d(1..T) fixed by the scenario and the seed
//! ([`taps_env_core::BatchSim::episode_signals`]). On the linear plant this is a
//! quadratic program in u(0..T−1), whose optimum is J*:
//!
//! * **Without active limits** it is one backward Riccati sweep over the episode (eq. 20's
//!   recursion with time-varying affine terms, run to the end), then one forward pass: exact.
//! * **With the limits the plant enforces** (the action box `|u| ≤ travel_limit`, the actuator
//!   extension `|u'| ≤ travel_limit`, and with a speed limit `|u̇'| ≤ v_max` and
//!   `|u'(k+1) − u'(k)| ≤ v_max·dt`), whenever the sweep's plan breaks one of them, the bound
//!   is the QP over the whole episode. By default ([`BoundSolver::Structured`]) it is solved
//!   by a primal–dual interior point (Mehrotra predictor–corrector) that keeps the plan on the
//!   dynamics and solves each Newton step as an equality-constrained LQ problem: one backward
//!   Riccati recursion with the barrier weights Λ/S added to the stage Hessians (the move rows
//!   written in (x(k), u(k)) through the dynamics, so stages get a cross term), in fixed-size
//!   matrices, and two vector sweeps. It stops when the certificate below closes to `tol`.
//!   clarabel on the sparse QP in (u, x) is the reference ([`BoundSolver::Clarabel`]) and the
//!   fallback when the interior point does not certify within `max_iter` iterations
//!   ([`BoundMethod::Fallback`]).
//! * **The certificate.** The unconstrained factorization never changes, so for any
//!   multipliers λ ≥ 0 the dual function g(λ) = min over the dynamics of
//!   J + λᵀ(G z − h) is one vector sweep: [`Bound::lower`] is g at the interior point's
//!   multipliers, a lower bound of the optimum whatever their accuracy.
//!
//! Why this method (measured 2026-12, 1500-step `sine/step`, release, one core): clarabel's
//! KKT factorizations of ~100k rows cost 1.5–2 s per episode (13–16 iterations); the Riccati
//! interior point takes 9 (default preset) or 15 (vehicle) iterations, the same J* to 1e-10.
//! Each recursion step reads A's and B's exact zeros (`Pattern`, checked at run time, dense
//! products for a model without them): the car's A is block upper triangular (dense body and
//! wheel rows, each actuator a 2 × 2 block), so of P·A the actuator rows are needed only over
//! the actuator columns, and of AᵀPA only the lower triangle, all in fixed-width register
//! accumulators over preallocated arrays: ~13k multiply-adds a step instead of ~28k, and
//! 85–110 ms per episode (default) and 150–170 ms (vehicle) instead of 150–170 and 250–320 ms
//! (1.6–2.0×, `examples/bound_speed.rs`, same loaded machine). Summed as column axpys with a
//! store per entry the same flop cut was slower than nalgebra's dense products (200 ms). The
//! sweeps' Aᵀp uses the pattern too, A x stays dense (not measured apart). A better starting
//! point was not tried. A dual active-set method on the fixed factorization (sweeps as the
//! dual Hessian's products) would be cheaper per iteration but its conditioning (extension and
//! command limits active together) was not measured.
//!
//! **What it bounds.** J* is the least cost over every sequence of commands that keeps the
//! plant's limits from acting, on the same car, road and reference: every agent whose run
//! never saturates the actuator has J ≥ J*. The plant's saturation is a projection of the
//! actuator state that a command cannot always reproduce, so an agent that drives the
//! actuator into its limits is outside what J* bounds (its J ≥ J* is not guaranteed,
//! although it is what one sees). The nonlinear plant's J* is that of its linearization,
//! without its dead time: a reference point, not a bound.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{DMatrix, DVector, SMatrix, SVector};
use taps_env_core::model::{NU, NX, NY, UP, UPD};
use taps_env_core::{CostWeights, DiscreteModel, EpisodeSignals, RoadHold, SimConfig};

use crate::error::{AgentError, Result};

/// How the bound was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoundMethod {
    /// The backward sweep: no limit is active at the optimum (or limits were not asked for).
    Riccati,
    /// The structured interior point (Riccati recursions over the episode), some limit is
    /// active.
    Structured,
    /// The sparse QP over the episode (clarabel), asked for with [`BoundSolver::Clarabel`].
    Qp,
    /// The sparse QP (clarabel) after the structured interior point did not converge within
    /// its iteration cap.
    Fallback,
}

impl BoundMethod {
    /// The method's name (`"riccati"`, `"structured"`, `"qp"` or `"qp-fallback"`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Riccati => "riccati",
            Self::Structured => "structured",
            Self::Qp => "qp",
            Self::Fallback => "qp-fallback",
        }
    }
}

/// Which solver finds the optimum when a limit binds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BoundSolver {
    /// The structured interior point (the default), with clarabel as its fallback.
    #[default]
    Structured,
    /// clarabel's interior point on the sparse QP over the episode: the reference.
    Clarabel,
}

/// Options of [`clairvoyant_bound`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundOptions {
    /// Enforce the limits the plant enforces (the default); `false` gives the box-free
    /// optimum, a looser bound.
    pub limits: bool,
    /// Relative duality gap and feasibility tolerance of the QP.
    pub tol: f64,
    /// Interior-point iteration cap of the chosen solver. When the structured solver reaches
    /// it, clarabel takes over with a cap of `max(max_iter, 200)`.
    pub max_iter: u32,
    /// The solver of the QP.
    pub solver: BoundSolver,
}

impl Default for BoundOptions {
    fn default() -> Self {
        Self {
            limits: true,
            tol: 1e-10,
            max_iter: 200,
            solver: BoundSolver::Structured,
        }
    }
}

/// The bound of one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Bound {
    /// J*: the cost of the optimal plan, simulated through the model (the env's cost terms).
    pub j_star: f64,
    /// Its tracking part Σ eᵀQe.
    pub tracking: f64,
    /// Its control part Σ uᵀRu.
    pub control: f64,
    /// A certified lower bound of the optimum: J* itself for the sweep, otherwise the dual
    /// function at the solver's multipliers, evaluated exactly by one sweep (≤ J* by weak
    /// duality, whatever the multipliers; at most J*).
    pub lower: f64,
    /// How it was found.
    pub method: BoundMethod,
    /// Interior-point iterations (0 for the sweep; for [`BoundMethod::Fallback`] those of
    /// clarabel, after the structured solver's `max_iter`).
    pub iterations: u32,
    /// The largest breach of a limit by the plan (m or m/s; 0 when none), at most the
    /// solver's feasibility tolerance for the QP.
    pub max_violation: f64,
    /// The optimal commands u(0..T−1), m.
    pub u: Vec<[f64; NU]>,
}

/// The limits of one car, as the plant applies them.
#[derive(Debug, Clone, Copy)]
struct Limits {
    travel: f64,
    speed: Option<f64>,
    dt: f64,
}

impl Limits {
    /// The largest breach of any limit by the commands `u` and the states `xs` (x(1..T)),
    /// from `x0`.
    fn violation(&self, x0: &[f64; NX], u: &[[f64; NU]], xs: &[Vx]) -> f64 {
        let mut worst = 0.0_f64;
        let mut prev: Vec<f64> = (0..NU).map(|j| x0[UP + j]).collect();
        for (uk, x) in u.iter().zip(xs) {
            for j in 0..NU {
                worst = worst.max(uk[j].abs() - self.travel);
                let pos = x[UP + j];
                worst = worst.max(pos.abs() - self.travel);
                if let Some(v) = self.speed {
                    worst = worst.max(x[UPD + j].abs() - v);
                    worst = worst.max((pos - prev[j]).abs() - v * self.dt);
                }
                prev[j] = pos;
            }
        }
        worst.max(0.0)
    }
}

/// The episode's data in matrices: the car's model, the cost and the road's per-step term.
struct Episode<'a> {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DMatrix<f64>,
    q: DMatrix<f64>,
    r: DMatrix<f64>,
    /// `D_k w(k) + D_{k+1} w(k+1)` of each step.
    d: Vec<DVector<f64>>,
    x0: DVector<f64>,
    /// The same model in fixed-size matrices, for the sweeps.
    lq: Lq,
    signals: &'a EpisodeSignals,
    weights: CostWeights,
}

impl<'a> Episode<'a> {
    fn new(cfg: &SimConfig, signals: &'a EpisodeSignals) -> Result<Self> {
        let steps = signals.reference.len();
        if steps == 0 || signals.road.len() != steps + 1 {
            return Err(AgentError::shape(
                "signals.road",
                format!(
                    "{} rows (steps + 1) for {steps} reference rows >= 1",
                    steps + 1
                ),
                format!("{} rows", signals.road.len()),
            ));
        }
        let finite = signals.x0.iter().all(|v| v.is_finite())
            && signals.road.iter().flatten().all(|v| v.is_finite())
            && signals.reference.iter().flatten().all(|v| v.is_finite());
        if !finite {
            return Err(AgentError::invalid(
                "signals",
                "a non-finite entry",
                "finite x0, road and reference",
            ));
        }
        cfg.weights.validate()?;
        let model = DiscreteModel::new(&signals.params, cfg.dt)?;
        let hold: RoadHold = cfg.road_hold;
        let (dk, dk1) = model.road_weights(hold);
        let d: Vec<DVector<f64>> = (0..steps)
            .map(|k| {
                let wk = DVector::from_column_slice(&signals.road[k]);
                let wk1 = DVector::from_column_slice(&signals.road[k + 1]);
                &dk * wk + &dk1 * wk1
            })
            .collect();
        let lq = Lq::new(&model.ad, &model.bd, &model.c, &cfg.weights, signals, &d);
        Ok(Self {
            a: model.ad,
            b: model.bd,
            c: model.c,
            q: DMatrix::from_diagonal(&DVector::from_column_slice(&cfg.weights.q)),
            r: DMatrix::from_diagonal(&DVector::from_column_slice(&cfg.weights.r)),
            d,
            x0: DVector::from_column_slice(&signals.x0),
            lq,
            signals,
            weights: cfg.weights,
        })
    }

    fn steps(&self) -> usize {
        self.d.len()
    }

    /// The states x(1..T) of the commands `u`, and their cost terms (tracking, control), in
    /// the env's arithmetic of [`CostWeights::terms`].
    fn simulate(&self, u: &[[f64; NU]]) -> (Vec<Vx>, f64, f64) {
        let lq = &self.lq;
        let mut x = lq.x0;
        let mut xs = Vec::with_capacity(u.len());
        let (mut tracking, mut control) = (0.0, 0.0);
        for (k, uk) in u.iter().enumerate() {
            x = lq.a * x + lq.b * Vu::from(*uk) + lq.d[k];
            let yv = lq.c * x;
            let y: [f64; NY] = std::array::from_fn(|i| yv[i]);
            let (t, c) = self.weights.terms(&self.signals.reference[k], &y, uk);
            tracking += t;
            control += c;
            xs.push(x);
        }
        (xs, tracking, control)
    }

    /// The optimum with the limits: one sparse QP in z = [u(0), x(1), u(1), x(2), …] over the
    /// episode (interleaved, so the KKT system is banded), `min ½zᵀPz + qᵀz` subject to the
    /// dynamics as equality rows and the limits as one-sided rows.
    fn qp(&self, limits: &Limits, options: &BoundOptions) -> Result<(Vec<[f64; NU]>, f64, u32)> {
        let n = self.steps();
        const BLOCK: usize = NU + NX;
        let nz = n * BLOCK;
        let iu = |k: usize| k * BLOCK;
        let ix = |k: usize| k * BLOCK + NU; // x(k+1)
        let ctq = self.c.transpose() * &self.q;
        let ctqc = &ctq * &self.c;
        // P: 2R on each u block, 2CᵀQC on each x block (upper triangles).
        let (mut pi, mut pj, mut pv) = (Vec::new(), Vec::new(), Vec::new());
        let mut q = vec![0.0; nz];
        let mut constant = 0.0;
        for k in 0..n {
            for j in 0..NU {
                pi.push(iu(k) + j);
                pj.push(iu(k) + j);
                pv.push(2.0 * self.r[(j, j)]);
            }
            for c in 0..NX {
                for r in 0..=c {
                    let v = ctqc[(r, c)];
                    if v != 0.0 {
                        pi.push(ix(k) + r);
                        pj.push(ix(k) + c);
                        pv.push(2.0 * v);
                    }
                }
            }
            let yd = DVector::from_column_slice(&self.signals.reference[k]);
            let lin = &ctq * &yd;
            for r in 0..NX {
                q[ix(k) + r] = -2.0 * lin[r];
            }
            constant += (yd.transpose() * &self.q * &yd)[(0, 0)];
        }
        let p_mat = CscMatrix::new_from_triplets(nz, nz, pi, pj, pv);
        // Rows: the dynamics (zero cone), then the limits (nonnegative cone).
        let (mut ai, mut aj, mut av) = (Vec::new(), Vec::new(), Vec::new());
        let mut b = Vec::new();
        let mut row = 0;
        for k in 0..n {
            // x(k+1) − A x(k) − B u(k) = d(k)  (+ A x(0) at k = 0)
            let rhs = if k == 0 {
                &self.d[0] + &self.a * &self.x0
            } else {
                self.d[k].clone()
            };
            for i in 0..NX {
                ai.push(row + i);
                aj.push(ix(k) + i);
                av.push(1.0);
                for j in 0..NU {
                    let v = self.b[(i, j)];
                    if v != 0.0 {
                        ai.push(row + i);
                        aj.push(iu(k) + j);
                        av.push(-v);
                    }
                }
                if k > 0 {
                    for j in 0..NX {
                        let v = self.a[(i, j)];
                        if v != 0.0 {
                            ai.push(row + i);
                            aj.push(ix(k - 1) + j);
                            av.push(-v);
                        }
                    }
                }
                b.push(rhs[i]);
            }
            row += NX;
        }
        let equalities = row;
        let mut one_sided =
            |col: Option<usize>, col2: Option<usize>, bound: f64, row: &mut usize| {
                for sign in [1.0, -1.0] {
                    if let Some(c) = col {
                        ai.push(*row);
                        aj.push(c);
                        av.push(sign);
                    }
                    if let Some(c) = col2 {
                        ai.push(*row);
                        aj.push(c);
                        av.push(-sign);
                    }
                    *row += 1;
                    b.push(bound);
                }
            };
        // The extension before the episode enters the first per-sample move as a constant.
        let pos0: Vec<f64> = (0..NU).map(|j| self.x0[UP + j]).collect();
        let mut move_rows = Vec::new();
        for k in 0..n {
            for j in 0..NU {
                one_sided(Some(iu(k) + j), None, limits.travel, &mut row);
                one_sided(Some(ix(k) + UP + j), None, limits.travel, &mut row);
                if let Some(v) = limits.speed {
                    one_sided(Some(ix(k) + UPD + j), None, v, &mut row);
                    let prev = (k > 0).then(|| ix(k - 1) + UP + j);
                    move_rows.push((row, k, j));
                    one_sided(Some(ix(k) + UP + j), prev, v * limits.dt, &mut row);
                }
            }
        }
        // At k = 0 the previous extension is x(0)'s: ±(x(1) − pos0) ≤ v·dt.
        for (r, k, j) in move_rows {
            if k == 0 {
                b[r] += pos0[j];
                b[r + 1] -= pos0[j];
            }
        }
        let m = row;
        let a_mat = CscMatrix::new_from_triplets(m, nz, ai, aj, av);
        let cones = [
            SupportedConeT::ZeroConeT(equalities),
            SupportedConeT::NonnegativeConeT(m - equalities),
        ];
        let settings = DefaultSettingsBuilder::<f64>::default()
            .verbose(false)
            .max_iter(options.max_iter)
            .tol_gap_abs(options.tol * constant.abs().max(1.0))
            .tol_gap_rel(options.tol)
            .tol_feas(options.tol)
            .direct_solve_method("qdldl".to_string())
            .max_threads(1)
            .build()
            .map_err(|e| AgentError::SolverSetup {
                what: "the clairvoyant bound's QP settings",
                detail: e.to_string(),
            })?;
        let mut solver =
            DefaultSolver::new(&p_mat, &q, &a_mat, &b, &cones, settings).map_err(|e| {
                AgentError::SolverSetup {
                    what: "the clairvoyant bound's QP",
                    detail: e.to_string(),
                }
            })?;
        solver.solve();
        let sol = &solver.solution;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            other => {
                return Err(AgentError::Numerical {
                    what: "the clairvoyant bound's QP",
                    detail: format!(
                        "clarabel ended with {other:?} after {} iterations ({n} steps)",
                        sol.iterations
                    ),
                })
            }
        }
        let u = (0..n)
            .map(|k| std::array::from_fn(|j| sol.x[iu(k) + j].clamp(-limits.travel, limits.travel)))
            .collect();
        Ok((u, sol.obj_val_dual + constant, sol.iterations))
    }
}

type Mx = SMatrix<f64, NX, NX>;
type Mb = SMatrix<f64, NX, NU>;
type Mux = SMatrix<f64, NU, NX>;
type Mu = SMatrix<f64, NU, NU>;
type Mc = SMatrix<f64, NY, NX>;
type Vx = SVector<f64, NX>;
type Vu = SVector<f64, NU>;
type Vy = SVector<f64, NY>;

/// The episode's model in fixed-size matrices: the plant, the cost and the road term.
struct Lq {
    a: Mx,
    b: Mb,
    c: Mc,
    /// 2 CᵀQC, the Hessian of one step's tracking term in x.
    hx: Mx,
    /// 2 R.
    hu: Mu,
    /// diag Q.
    qy: Vy,
    /// `D_k w(k) + D_{k+1} w(k+1)` of each step.
    d: Vec<Vx>,
    x0: Vx,
    /// y_d(1..T).
    yd: Vec<Vy>,
    /// The zero pattern of `a` and `b`, for the products of the recursion and the sweeps.
    pat: Pattern,
}

impl Lq {
    fn new(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        c: &DMatrix<f64>,
        weights: &CostWeights,
        signals: &EpisodeSignals,
        d: &[DVector<f64>],
    ) -> Self {
        let a = Mx::from_fn(|i, j| a[(i, j)]);
        let b = Mb::from_fn(|i, j| b[(i, j)]);
        let c = Mc::from_fn(|i, j| c[(i, j)]);
        let qy = Vy::from(weights.q);
        let qc = Mc::from_fn(|i, j| qy[i] * c[(i, j)]);
        let hx = c.tr_mul(&qc) * 2.0;
        let hx = (hx + hx.transpose()) * 0.5;
        let hu = Mu::from_diagonal(&Vu::from(weights.r)) * 2.0;
        Self {
            pat: Pattern::new(&a, &b),
            a,
            b,
            c,
            hx,
            hu,
            qy,
            d: d.iter().map(|v| Vx::from_fn(|i, _| v[i])).collect(),
            x0: Vx::from(signals.x0),
            yd: signals.reference.iter().map(|r| Vy::from(*r)).collect(),
        }
    }

    fn steps(&self) -> usize {
        self.d.len()
    }

    /// x(0..T) of the commands `u` (x[0] = x(0)).
    fn states(&self, u: &[Vu], x: &mut [Vx]) {
        x[0] = self.x0;
        for k in 0..u.len() {
            x[k + 1] = self.a * x[k] + self.b * u[k] + self.d[k];
        }
    }

    /// The gradient of the (unscaled) cost in x(k): −2CᵀQ(y_d(k) − C x(k)).
    fn grad_x(&self, k: usize, x: &Vx) -> Vx {
        let e = self.yd[k - 1] - self.c * x;
        -(self.c.tr_mul(&e.component_mul(&self.qy)) * 2.0)
    }

    /// The cost (unscaled) of x(1..T) and u(0..T−1).
    fn cost(&self, x: &[Vx], u: &[Vu]) -> f64 {
        let mut j = 0.0;
        for k in 0..u.len() {
            let e = self.yd[k] - self.c * x[k + 1];
            j += e.component_mul(&self.qy).dot(&e) + 0.5 * u[k].dot(&(self.hu * u[k]));
        }
        j
    }
}

/// The zero pattern of the model's A (22 × 22) and B (22 × 4), read from their exact zeros, so
/// that the recursion skips what is zero. The car's A is block upper triangular: the body and
/// wheel rows (0..14) are dense, each actuator's two rows (extension `UP+j`, speed `UPD+j`)
/// depend only on that actuator's two states, and B's actuator rows only on its own command.
/// Nothing is assumed: a row of A with more than [`Pattern::SPARSE_ROW`] nonzeros is treated as
/// dense, so a dense A gives the dense products (in the same fixed-width kernels).
#[derive(Debug, Clone)]
struct Pattern {
    /// A by rows: `ar[l][c]` = A[l, c].
    ar: [[f64; NX]; NX],
    /// The rows of A taken whole.
    dense: Vec<usize>,
    /// The nonzeros (row, column, value) of the other rows.
    sparse: Vec<(usize, usize, f64)>,
    /// Row i of A is zero in columns 0..TAIL_FROM: M = P A is needed there only from TAIL_FROM.
    tail: [bool; NX],
    /// The nonzeros (row, value) of A's columns, column c at `a_nz[a_ptr[c]..a_ptr[c + 1]]`.
    a_nz: Vec<(usize, f64)>,
    a_ptr: [usize; NX + 1],
    /// The nonzeros (row, value) of B's columns, column j at `b_nz[b_ptr[j]..b_ptr[j + 1]]`.
    b_nz: Vec<(usize, f64)>,
    b_ptr: [usize; NU + 1],
}

/// The width of the last columns [`Pattern::tail`] rows of M = P A are formed over.
const TAIL: usize = NX - UP;

/// `y += a x` over a fixed width (kept in registers by the callers' accumulators).
#[inline(always)]
fn axpy<const L: usize>(a: f64, x: &[f64; L], y: &mut [f64; L]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

/// The nonzeros of a NX × C matrix by columns, `(row, value)`; `ptr` (C + 1 entries) gets
/// each column's start (CSC).
fn column_nonzeros<const C: usize>(
    m: &SMatrix<f64, NX, C>,
    ptr: &mut [usize],
) -> Vec<(usize, f64)> {
    let mut nz = Vec::new();
    for (c, col) in m.column_iter().enumerate() {
        nz.extend(
            col.iter()
                .enumerate()
                .filter(|(_, v)| **v != 0.0)
                .map(|(i, v)| (i, *v)),
        );
        if let Some(p) = ptr.get_mut(c + 1) {
            *p = nz.len();
        }
    }
    nz
}

impl Pattern {
    /// Rows of A with at most this many nonzeros are used entry by entry.
    const SPARSE_ROW: usize = 4;

    fn new(a: &Mx, b: &Mb) -> Self {
        let ar: [[f64; NX]; NX] = std::array::from_fn(|l| std::array::from_fn(|c| a[(l, c)]));
        let mut dense = Vec::new();
        let mut sparse = Vec::new();
        for (l, row) in ar.iter().enumerate() {
            let nz = row.iter().filter(|v| **v != 0.0).count();
            if nz > Self::SPARSE_ROW {
                dense.push(l);
            } else {
                for (c, v) in row.iter().enumerate() {
                    if *v != 0.0 {
                        sparse.push((l, c, *v));
                    }
                }
            }
        }
        let tail = std::array::from_fn(|i| ar[i].iter().take(NX - TAIL).all(|v| *v == 0.0));
        let mut a_ptr = [0; NX + 1];
        let a_nz = column_nonzeros(a, &mut a_ptr);
        let mut b_ptr = [0; NU + 1];
        let b_nz = column_nonzeros(b, &mut b_ptr);
        Self {
            ar,
            dense,
            sparse,
            tail,
            a_nz,
            a_ptr,
            b_nz,
            b_ptr,
        }
    }

    /// The nonzeros (row, value) of A's column `c`.
    #[inline(always)]
    fn a_col(&self, c: usize) -> &[(usize, f64)] {
        self.a_nz
            .get(self.a_ptr[c]..self.a_ptr[c + 1])
            .unwrap_or(&[])
    }

    /// The nonzeros (row, value) of B's column `j`.
    #[inline(always)]
    fn b_col(&self, j: usize) -> &[(usize, f64)] {
        self.b_nz
            .get(self.b_ptr[j]..self.b_ptr[j + 1])
            .unwrap_or(&[])
    }

    /// The last `L` entries of vᵀA = Σ_l v[l] A[l, :].
    #[inline(always)]
    fn vta<const L: usize>(&self, v: &[f64; NX]) -> [f64; L] {
        let mut acc = [0.0; L];
        for &l in &self.dense {
            if let Some(row) = self.ar[l].last_chunk::<L>() {
                axpy(v[l], row, &mut acc);
            }
        }
        for &(l, c, a) in &self.sparse {
            if let Some(y) = (c + L).checked_sub(NX).and_then(|i| acc.get_mut(i)) {
                *y += v[l] * a;
            }
        }
        acc
    }

    /// Aᵀ p.
    fn a_tr_mul(&self, p: &Vx) -> Vx {
        Vx::from(self.vta::<NX>(&p.data.0[0]))
    }
}

/// One column of the lower triangle of P(k) = Q_k + AᵀM − KᵀK over its last `L` rows (which
/// hold the diagonal): `col` holds Q_k and receives the sum.
#[inline(always)]
fn lower_column<const L: usize>(
    pat: &Pattern,
    c: usize,
    m: &[[f64; NX]; NX],
    kt: &[[f64; NX]; NU],
    col: &mut [f64; NX],
) {
    let Some(dst) = col.last_chunk_mut::<L>() else {
        return;
    };
    let mut acc = *dst;
    for &(i, a) in pat.a_col(c) {
        if let Some(mi) = m.get(i).and_then(|r| r.last_chunk::<L>()) {
            axpy(a, mi, &mut acc);
        }
    }
    for kj in kt {
        if let Some(kw) = kj.last_chunk::<L>() {
            axpy(-kj[c], kw, &mut acc);
        }
    }
    *dst = acc;
}

/// Cholesky factor L (lower) of a positive definite 4 × 4 matrix.
fn chol(m: &Mu) -> Option<Mu> {
    let mut l = Mu::zeros();
    for j in 0..NU {
        let mut d = m[(j, j)];
        for k in 0..j {
            d -= l[(j, k)] * l[(j, k)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        let d = d.sqrt();
        l[(j, j)] = d;
        for i in j + 1..NU {
            let mut v = m[(i, j)];
            for k in 0..j {
                v -= l[(i, k)] * l[(j, k)];
            }
            l[(i, j)] = v / d;
        }
    }
    Some(l)
}

/// Solves L y = b in place, column by column.
fn lsolve<const C: usize>(l: &Mu, b: &mut SMatrix<f64, NU, C>) {
    for c in 0..C {
        for i in 0..NU {
            let mut v = b[(i, c)];
            for k in 0..i {
                v -= l[(i, k)] * b[(k, c)];
            }
            b[(i, c)] = v / l[(i, i)];
        }
    }
}

/// Solves (L Lᵀ) y = b in place.
fn cholsolve(l: &Mu, b: &mut Vu) {
    lsolve(l, b);
    for i in (0..NU).rev() {
        let mut v = b[i];
        for k in i + 1..NU {
            v -= l[(k, i)] * b[k];
        }
        b[i] = v / l[(i, i)];
    }
}

/// One factorization of the episode's equality-constrained LQ problem
///
/// ```text
/// min Σ_k ½ [x;u]ᵀ [Q_k S_kᵀ; S_k R_k] [x;u] + g_x(k)ᵀx(k) + g_u(k)ᵀu(k)
/// s.t. x(k+1) = A x(k) + B u(k),  x(0) = 0,
/// ```
///
/// by the backward Riccati recursion (P(T) = Q_T):
///
/// ```text
/// R̃ = R_k + BᵀPB,  S̃ = S_k + BᵀPA,  P(k) = Q_k + AᵀPA − S̃ᵀR̃⁻¹S̃,
/// ```
///
/// storing S̃ and chol(R̃) per step; [`Factor::solve`] then runs the vector-only passes.
struct Factor {
    se: Vec<Mux>,
    l: Vec<Mu>,
    re: Vec<Vu>,
}

impl Factor {
    fn new(steps: usize) -> Self {
        Self {
            se: vec![Mux::zeros(); steps],
            l: vec![Mu::identity(); steps],
            re: vec![Vu::zeros(); steps],
        }
    }

    /// Factorizes with the stage Hessians `hx + ΔQ_k` (x(k), k = 1..T), `ΔS_k`, `hu + ΔR_k`
    /// (u(k), k = 0..T−1), the Δ added by `stage(k, ΔQ, ΔS, ΔR)` onto the given matrices
    /// (ΔQ symmetric).
    ///
    /// Each step forms only what the recursion needs, in preallocated fixed-width arrays summed
    /// in registers, skipping A's and B's exact zeros ([`Pattern`]): PB by columns; R̃ = R +
    /// Bᵀ(PB); S̃ = S + (PB)ᵀA by rows; K = L⁻¹S̃; M = P A by rows (for the car, its actuator
    /// rows only over the actuator columns, all AᵀM needs of them); and of P(k) = Q_k + AᵀM −
    /// KᵀK the lower triangle only (column c over a window of rows from at most c, as
    /// Σ A[i, c] M[i, ·] over A's column c nonzeros), then mirrored: P exactly symmetric.
    fn factor<F>(&mut self, lq: &Lq, hx: &Mx, hu: &Mu, mut stage: F) -> Result<()>
    where
        F: FnMut(usize, &mut Mx, &mut Mux, &mut Mu),
    {
        let n = lq.steps();
        let pat = &lq.pat;
        let mut p = *hx;
        let mut s = Mux::zeros();
        let mut r = Mu::zeros();
        stage(n, &mut p, &mut s, &mut r);
        // Symmetric from here on: each column of P is its row.
        mirror_lower(&mut p);
        let mut next = Mx::zeros();
        let mut m = [[0.0; NX]; NX];
        let mut pb = [[0.0; NX]; NU];
        let mut kt = [[0.0; NX]; NU];
        for (k, (se_k, l_k)) in self.se.iter_mut().zip(self.l.iter_mut()).enumerate().rev() {
            next.copy_from(hx);
            let mut s = Mux::zeros();
            let mut r = *hu;
            stage(k, &mut next, &mut s, &mut r);
            let pc = &p.data.0;
            // PB by columns: Σ B[l, j] P[:, l].
            for (j, col) in pb.iter_mut().enumerate() {
                let mut acc = [0.0; NX];
                for &(l, b) in pat.b_col(j) {
                    if let Some(pl) = pc.get(l) {
                        axpy(b, pl, &mut acc);
                    }
                }
                *col = acc;
            }
            // R̃ = R + Bᵀ(PB), its lower triangle, mirrored.
            for j in 0..NU {
                for j2 in 0..=j {
                    let mut v = 0.0;
                    for &(l, b) in pat.b_col(j) {
                        v += b * pb[j2][l];
                    }
                    r[(j, j2)] += v;
                }
            }
            for j in 0..NU {
                for j2 in j + 1..NU {
                    r[(j, j2)] = r[(j2, j)];
                }
            }
            // S̃ = S + (PB)ᵀA by rows, into kt.
            for (j, row) in kt.iter_mut().enumerate() {
                *row = pat.vta::<NX>(&pb[j]);
                for (c, v) in row.iter_mut().enumerate() {
                    *v += s[(j, c)];
                    se_k[(j, c)] = *v;
                }
            }
            let l = chol(&r).ok_or_else(|| AgentError::Numerical {
                what: "the clairvoyant bound's Riccati recursion",
                detail: format!("R + BᵀPB is not positive definite at step {k}"),
            })?;
            *l_k = l;
            if k == 0 {
                break;
            }
            // K = L⁻¹ S̃ by rows (forward substitution on kt in place).
            for j in 0..NU {
                let (done, rest) = kt.split_at_mut(j);
                let Some(row) = rest.first_mut() else {
                    continue;
                };
                for (j2, src) in done.iter().enumerate() {
                    axpy(-l[(j, j2)], src, row);
                }
                let d = 1.0 / l[(j, j)];
                for v in row.iter_mut() {
                    *v *= d;
                }
            }
            // M = P A by rows.
            for (i, mi) in m.iter_mut().enumerate() {
                if pat.tail[i] {
                    if let Some(dst) = mi.last_chunk_mut::<TAIL>() {
                        *dst = pat.vta::<TAIL>(&pc[i]);
                    }
                } else {
                    *mi = pat.vta::<NX>(&pc[i]);
                }
            }
            // P(k) = Q_k + AᵀM − KᵀK, lower triangle by columns: column c over its last L rows,
            // L ≥ NX − c, and L ≤ TAIL from column UP on (where M's tail rows enter).
            for (c, col) in next.data.0.iter_mut().enumerate() {
                match c {
                    0..=3 => lower_column::<22>(pat, c, &m, &kt, col),
                    4..=7 => lower_column::<18>(pat, c, &m, &kt, col),
                    8..=11 => lower_column::<14>(pat, c, &m, &kt, col),
                    12..=13 => lower_column::<10>(pat, c, &m, &kt, col),
                    14..=17 => lower_column::<8>(pat, c, &m, &kt, col),
                    _ => lower_column::<4>(pat, c, &m, &kt, col),
                }
            }
            mirror_lower(&mut next);
            std::mem::swap(&mut p, &mut next);
        }
        Ok(())
    }

    /// The minimizer (`dx` = x(0..T) with x(0) = 0, `du` = u(0..T−1)) for the linear terms
    /// `gx` (x(0..T), entry 0 unused) and `gu`.
    fn solve(&mut self, lq: &Lq, gx: &[Vx], gu: &[Vu], dx: &mut [Vx], du: &mut [Vu]) {
        let n = lq.steps();
        let mut p = gx[n];
        for k in (0..n).rev() {
            let re = gu[k] + lq.b.tr_mul(&p);
            self.re[k] = re;
            if k > 0 {
                let mut y = re;
                cholsolve(&self.l[k], &mut y);
                p = gx[k] + lq.pat.a_tr_mul(&p) - self.se[k].tr_mul(&y);
            }
        }
        let mut x = Vx::zeros();
        dx[0] = x;
        for k in 0..n {
            let mut u = self.se[k] * x + self.re[k];
            cholsolve(&self.l[k], &mut u);
            let u = -u;
            du[k] = u;
            x = lq.a * x + lq.b * u;
            dx[k + 1] = x;
        }
    }
}

/// Copies the lower triangle of `m` onto its upper one.
fn mirror_lower(m: &mut Mx) {
    for c in 1..NX {
        for r in 0..c {
            m[(r, c)] = m[(c, r)];
        }
    }
}

/// A limit's kind: what it bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// |u(k)_j| ≤ travel.
    Command,
    /// |x(k)[UP+j]| ≤ travel.
    Extension,
    /// |x(k)[UPD+j]| ≤ v.
    Speed,
    /// |x(k+1)[UP+j] − x(k)[UP+j]| ≤ v·dt.
    Move,
}

/// One two-sided limit `|value| ≤ bound` of step `stage`.
#[derive(Debug, Clone, Copy)]
struct Row {
    stage: usize,
    kind: Kind,
    j: usize,
    bound: f64,
}

impl Row {
    /// The row's value at the states `x` (x(0..T)) and commands `u`.
    fn value(&self, x: &[Vx], u: &[Vu]) -> f64 {
        let (k, j) = (self.stage, self.j);
        match self.kind {
            Kind::Command => u[k][j],
            Kind::Extension => x[k][UP + j],
            Kind::Speed => x[k][UPD + j],
            Kind::Move => x[k + 1][UP + j] - x[k][UP + j],
        }
    }

    /// Adds `c` times the row's gradient (in the coupled form) to the linear terms.
    fn add_grad(&self, c: f64, gx: &mut [Vx], gu: &mut [Vu]) {
        let (k, j) = (self.stage, self.j);
        match self.kind {
            Kind::Command => gu[k][j] += c,
            Kind::Extension => gx[k][UP + j] += c,
            Kind::Speed => gx[k][UPD + j] += c,
            Kind::Move => {
                gx[k + 1][UP + j] += c;
                if k > 0 {
                    gx[k][UP + j] -= c;
                }
            }
        }
    }
}

/// The limits of the episode as rows, in step order, and the stage form of the move rows.
struct Rows {
    rows: Vec<Row>,
    /// rows[start[k]..start[k + 1]] are step k's (k = 0..T).
    start: Vec<usize>,
    /// The nonzeros of A[UP+j, :] − e_{UP+j} and of B[UP+j, :]: the move row
    /// x(k+1)[UP+j] − x(k)[UP+j] in (x(k), u(k)).
    move_x: [Vec<(usize, f64)>; NU],
    move_u: [Vec<(usize, f64)>; NU],
}

impl Rows {
    fn new(lq: &Lq, limits: &Limits) -> Self {
        let n = lq.steps();
        let mut rows = Vec::with_capacity((n + 1) * 4 * NU);
        let mut start = Vec::with_capacity(n + 2);
        for k in 0..=n {
            start.push(rows.len());
            for j in 0..NU {
                let mut push = |kind, bound| {
                    rows.push(Row {
                        stage: k,
                        kind,
                        j,
                        bound,
                    })
                };
                if k < n {
                    push(Kind::Command, limits.travel);
                }
                if k > 0 {
                    push(Kind::Extension, limits.travel);
                }
                if let Some(v) = limits.speed {
                    if k > 0 {
                        push(Kind::Speed, v);
                    }
                    if k < n {
                        push(Kind::Move, v * limits.dt);
                    }
                }
            }
        }
        start.push(rows.len());
        let move_x = std::array::from_fn(|j| {
            (0..NX)
                .filter_map(|i| {
                    let v = lq.a[(UP + j, i)] - if i == UP + j { 1.0 } else { 0.0 };
                    (v != 0.0).then_some((i, v))
                })
                .collect()
        });
        let move_u = std::array::from_fn(|j| {
            (0..NU)
                .filter_map(|i| {
                    let v = lq.b[(UP + j, i)];
                    (v != 0.0).then_some((i, v))
                })
                .collect()
        });
        Self {
            rows,
            start,
            move_x,
            move_u,
        }
    }

    /// Adds `w · g gᵀ` of the row (its stage form in (x(k), u(k))) to step k's Hessian.
    fn add_hess(&self, row: &Row, w: f64, q: &mut Mx, s: &mut Mux, r: &mut Mu) {
        let j = row.j;
        match row.kind {
            Kind::Command => r[(j, j)] += w,
            Kind::Extension => q[(UP + j, UP + j)] += w,
            Kind::Speed => q[(UPD + j, UPD + j)] += w,
            Kind::Move => {
                let (gx, gu) = (&self.move_x[j], &self.move_u[j]);
                for &(a, va) in gu {
                    for &(b, vb) in gu {
                        r[(a, b)] += w * va * vb;
                    }
                }
                if row.stage > 0 {
                    for &(a, va) in gx {
                        for &(b, vb) in gx {
                            q[(a, b)] += w * va * vb;
                        }
                        for &(b, vb) in gu {
                            s[(b, a)] += w * va * vb;
                        }
                    }
                }
            }
        }
    }
}

/// The outcome of the structured interior point.
struct IpmResult {
    u: Vec<[f64; NU]>,
    /// The dual function at its multipliers: a certified lower bound.
    lower: f64,
    iterations: u32,
    converged: bool,
}

/// The dual function g(λ) = min over the dynamics of J + Σ λ_hi (value − bound) +
/// λ_lo (−value − bound), for any λ ≥ 0: one vector sweep with the unconstrained factor. It is a
/// lower bound of the constrained optimum (weak duality). With λ = 0 it gives the box-free plan.
struct Dual<'a> {
    lq: &'a Lq,
    factor: Factor,
    x_free: Vec<Vx>,
    gx: Vec<Vx>,
    gu: Vec<Vu>,
    dx: Vec<Vx>,
    du: Vec<Vu>,
}

impl<'a> Dual<'a> {
    fn new(lq: &'a Lq) -> Result<Self> {
        let n = lq.steps();
        let mut factor = Factor::new(n);
        factor.factor(lq, &lq.hx, &lq.hu, |_, _, _, _| {})?;
        let mut x_free = vec![Vx::zeros(); n + 1];
        lq.states(&vec![Vu::zeros(); n], &mut x_free);
        Ok(Self {
            lq,
            factor,
            x_free,
            gx: vec![Vx::zeros(); n + 1],
            gu: vec![Vu::zeros(); n],
            dx: vec![Vx::zeros(); n + 1],
            du: vec![Vu::zeros(); n],
        })
    }

    /// The minimizer's commands for the multipliers (none: the box-free optimum) and g(λ).
    fn eval(&mut self, rows: Option<(&Rows, &[f64], &[f64])>) -> (Vec<Vu>, f64) {
        let lq = self.lq;
        let n = lq.steps();
        self.gx[0] = Vx::zeros();
        for k in 1..=n {
            self.gx[k] = lq.grad_x(k, &self.x_free[k]);
        }
        self.gu.fill(Vu::zeros());
        if let Some((rows, hi, lo)) = rows {
            for (i, row) in rows.rows.iter().enumerate() {
                row.add_grad(hi[i] - lo[i], &mut self.gx, &mut self.gu);
            }
        }
        self.factor
            .solve(lq, &self.gx, &self.gu, &mut self.dx, &mut self.du);
        let u = self.du.clone();
        let mut x = std::mem::take(&mut self.dx);
        lq.states(&u, &mut x);
        let mut g = lq.cost(&x, &u);
        if let Some((rows, hi, lo)) = rows {
            for (i, row) in rows.rows.iter().enumerate() {
                let v = row.value(&x, &u);
                g += hi[i] * (v - row.bound) + lo[i] * (-v - row.bound);
            }
        }
        self.dx = x;
        (u, g)
    }
}

/// The structured primal-dual interior point (Mehrotra predictor–corrector) on the episode QP
/// with every limit as a two-sided row, scaled to `|value / bound| ≤ 1` and the cost by
/// `1 / cost_scale`. The plan is kept on the dynamics (x simulated from u), so each Newton
/// step is an equality-constrained LQ problem: one Riccati factorization with the barrier
/// weights added to the stage Hessians, and two vector sweeps (predictor, corrector).
fn ipm(
    lq: &Lq,
    dual: &mut Dual<'_>,
    rows: &Rows,
    u0: &[Vu],
    cost_scale: f64,
    options: &BoundOptions,
) -> Result<IpmResult> {
    let n = lq.steps();
    let m = rows.rows.len();
    let sf = 1.0 / cost_scale;
    let hx = lq.hx * sf;
    let hu = lq.hu * sf;
    let mut u = u0.to_vec();
    let mut x = vec![Vx::zeros(); n + 1];
    lq.states(&u, &mut x);
    let mut factor = Factor::new(n);
    let (mut gx, mut gu) = (vec![Vx::zeros(); n + 1], vec![Vu::zeros(); n]);
    let (mut ox, mut ou) = (vec![Vx::zeros(); n + 1], vec![Vu::zeros(); n]);
    let (mut dx, mut du) = (vec![Vx::zeros(); n + 1], vec![Vu::zeros(); n]);
    let inv_b: Vec<f64> = rows.rows.iter().map(|r| 1.0 / r.bound).collect();
    let mut v: Vec<f64> = rows
        .rows
        .iter()
        .zip(&inv_b)
        .map(|(r, ib)| r.value(&x, &u) * ib)
        .collect();
    // Slacks of 1 − v ≥ 0 (hi) and 1 + v ≥ 0 (lo), and their multipliers.
    let s_min = 0.1;
    let mut sh: Vec<f64> = v.iter().map(|v| (1.0 - v).max(s_min)).collect();
    let mut sl: Vec<f64> = v.iter().map(|v| (1.0 + v).max(s_min)).collect();
    let lam0 = 1.0 / n as f64;
    let mut lh = vec![lam0; m];
    let mut ll = vec![lam0; m];
    let (mut wh, mut wl) = (vec![0.0; m], vec![0.0; m]);
    let (mut dsh, mut dsl) = (vec![0.0; m], vec![0.0; m]);
    let (mut dlh, mut dll) = (vec![0.0; m], vec![0.0; m]);
    let mut iterations = 0;
    let tol = options.tol;
    let (mut lam_hi, mut lam_lo) = (vec![0.0; m], vec![0.0; m]);
    // (certified relative gap, lower bound, plan) of the best iterate.
    let mut best = (f64::INFINITY, f64::NEG_INFINITY, Vec::new());
    loop {
        // Residuals and the gradient of the Lagrangian (coupled form of the rows).
        let mut pres = 0.0_f64;
        let mut gap = 0.0;
        for i in 0..m {
            pres = pres
                .max((v[i] + sh[i] - 1.0).abs())
                .max((-v[i] + sl[i] - 1.0).abs());
            gap += sh[i] * lh[i] + sl[i] * ll[i];
        }
        let mu = gap / (2 * m) as f64;
        ox[0] = Vx::zeros();
        for k in 1..=n {
            ox[k] = lq.grad_x(k, &x[k]) * sf;
        }
        for k in 0..n {
            ou[k] = hu * u[k];
        }
        gx.copy_from_slice(&ox);
        gu.copy_from_slice(&ou);
        for (i, row) in rows.rows.iter().enumerate() {
            row.add_grad((lh[i] - ll[i]) * inv_b[i], &mut gx, &mut gu);
        }
        let obj = lq.cost(&x, &u) * sf;
        if !(obj.is_finite() && gap.is_finite() && pres.is_finite()) {
            break;
        }
        // Near the end, certify: the dual function at the multipliers against the plan's cost.
        let mut cert = f64::INFINITY;
        if pres <= tol && gap <= 10.0 * tol * obj.max(1.0) {
            to_cost(&lh, &inv_b, cost_scale, &mut lam_hi);
            to_cost(&ll, &inv_b, cost_scale, &mut lam_lo);
            let (_, lower) = dual.eval(Some((rows, &lam_hi, &lam_lo)));
            let j = obj * cost_scale;
            cert = (j - lower) / j.abs().max(f64::MIN_POSITIVE);
            if cert < best.0 {
                best = (cert, lower, u.clone());
            }
        }
        if cert <= tol {
            break;
        }
        if iterations >= options.max_iter {
            break;
        }
        iterations += 1;
        for i in 0..m {
            wh[i] = lh[i] / sh[i];
            wl[i] = ll[i] / sl[i];
        }
        let factored = factor.factor(lq, &hx, &hu, |k, q, s, r| {
            for i in rows.start[k]..rows.start[k + 1] {
                let w = (wh[i] + wl[i]) * inv_b[i] * inv_b[i];
                rows.add_hess(&rows.rows[i], w, q, s, r);
            }
        });
        if factored.is_err() {
            // The barrier weights outgrew the arithmetic: keep the best certified iterate.
            break;
        }
        let mut sigma_mu = 0.0;
        let mut alpha = 0.0;
        for corrector in [false, true] {
            // The Newton system's linear terms: r_d + Gᵀ(W r_i − S⁻¹ r_c).
            gx.copy_from_slice(&ox);
            gu.copy_from_slice(&ou);
            for (i, row) in rows.rows.iter().enumerate() {
                let rh = v[i] + sh[i] - 1.0;
                let rl = -v[i] + sl[i] - 1.0;
                let (mut rch, mut rcl) = (sh[i] * lh[i], sl[i] * ll[i]);
                if corrector {
                    rch += dsh[i] * dlh[i] - sigma_mu;
                    rcl += dsl[i] * dll[i] - sigma_mu;
                }
                let c = (lh[i] - ll[i]) + (wh[i] * rh - rch / sh[i]) - (wl[i] * rl - rcl / sl[i]);
                row.add_grad(c * inv_b[i], &mut gx, &mut gu);
            }
            factor.solve(lq, &gx, &gu, &mut dx, &mut du);
            let mut amax = 1.0_f64;
            for (i, row) in rows.rows.iter().enumerate() {
                let d = row.value(&dx, &du) * inv_b[i];
                let rh = v[i] + sh[i] - 1.0;
                let rl = -v[i] + sl[i] - 1.0;
                let (mut rch, mut rcl) = (sh[i] * lh[i], sl[i] * ll[i]);
                if corrector {
                    rch += dsh[i] * dlh[i] - sigma_mu;
                    rcl += dsl[i] * dll[i] - sigma_mu;
                }
                let ds_h = -rh - d;
                let ds_l = -rl + d;
                let dl_h = -(rch + lh[i] * ds_h) / sh[i];
                let dl_l = -(rcl + ll[i] * ds_l) / sl[i];
                for (z, dz) in [(sh[i], ds_h), (sl[i], ds_l), (lh[i], dl_h), (ll[i], dl_l)] {
                    if dz < 0.0 {
                        amax = amax.min(-z / dz);
                    }
                }
                dsh[i] = ds_h;
                dsl[i] = ds_l;
                dlh[i] = dl_h;
                dll[i] = dl_l;
            }
            if corrector {
                alpha = (0.995 * amax).min(1.0);
            } else {
                let mut gap_aff = 0.0;
                for i in 0..m {
                    gap_aff += (sh[i] + amax * dsh[i]) * (lh[i] + amax * dlh[i])
                        + (sl[i] + amax * dsl[i]) * (ll[i] + amax * dll[i]);
                }
                let sigma = (gap_aff / gap).clamp(0.0, 1.0).powi(3);
                sigma_mu = sigma * mu;
            }
        }
        for k in 0..n {
            u[k] += du[k] * alpha;
        }
        lq.states(&u, &mut x);
        for (i, row) in rows.rows.iter().enumerate() {
            v[i] = row.value(&x, &u) * inv_b[i];
            sh[i] += alpha * dsh[i];
            sl[i] += alpha * dsl[i];
            lh[i] += alpha * dlh[i];
            ll[i] += alpha * dll[i];
        }
    }
    let (gap, lower, u) = best;
    Ok(IpmResult {
        u: u.iter().map(|v| std::array::from_fn(|j| v[j])).collect(),
        lower,
        iterations,
        converged: gap <= tol,
    })
}

/// Multipliers of the scaled rows in the cost's units: λ / (bound · scale of the cost).
fn to_cost(lam: &[f64], inv_b: &[f64], cost_scale: f64, out: &mut [f64]) {
    for ((o, l), ib) in out.iter_mut().zip(lam).zip(inv_b) {
        *o = (l * ib * cost_scale).max(0.0);
    }
}

/// J* of one episode of the car and scenario of `cfg`: the plant's road model, sample time and
/// reward weights from `cfg`, the car (its parameters and limits), x(0), road and reference
/// from `signals`.
pub fn clairvoyant_bound(
    cfg: &SimConfig,
    signals: &EpisodeSignals,
    options: BoundOptions,
) -> Result<Bound> {
    if !(options.tol.is_finite() && options.tol > 0.0 && options.tol < 1e-3) {
        return Err(AgentError::invalid("tol", options.tol, "0 < tol < 1e-3"));
    }
    if options.max_iter == 0 {
        return Err(AgentError::invalid("max_iter", options.max_iter, ">= 1"));
    }
    let episode = Episode::new(cfg, signals)?;
    let lq = &episode.lq;
    let limits = Limits {
        travel: signals.params.travel_limit,
        speed: signals.params.speed_limit,
        dt: cfg.dt,
    };
    let mut dual = Dual::new(lq)?;
    let (u_free, _) = dual.eval(None);
    let u: Vec<[f64; NU]> = u_free
        .iter()
        .map(|v| std::array::from_fn(|j| v[j]))
        .collect();
    let (xs, tracking, control) = episode.simulate(&u);
    let breach = limits.violation(&signals.x0, &u, &xs);
    if !options.limits || breach == 0.0 {
        let j = tracking + control;
        if !j.is_finite() {
            return Err(AgentError::Numerical {
                what: "the clairvoyant bound",
                detail: "the sweep's plan has a non-finite cost".into(),
            });
        }
        return Ok(Bound {
            j_star: j,
            tracking,
            control,
            lower: j,
            method: BoundMethod::Riccati,
            iterations: 0,
            max_violation: if options.limits { 0.0 } else { breach },
            u,
        });
    }
    let rows = Rows::new(lq, &limits);
    let structured = match options.solver {
        BoundSolver::Structured => {
            let scale = (tracking + control).max(f64::MIN_POSITIVE);
            // A failed factorization (a weight overflowing) hands over to clarabel too.
            ipm(lq, &mut dual, &rows, &u_free, scale, &options)
                .ok()
                .filter(|r| r.converged)
        }
        BoundSolver::Clarabel => None,
    };
    let (u, lower, method, iterations) = match structured {
        Some(r) => (r.u, r.lower, BoundMethod::Structured, r.iterations),
        None => {
            let (method, cap) = match options.solver {
                BoundSolver::Structured => (BoundMethod::Fallback, options.max_iter.max(200)),
                BoundSolver::Clarabel => (BoundMethod::Qp, options.max_iter),
            };
            let qp_options = BoundOptions {
                max_iter: cap,
                ..options
            };
            let (u, lower, iterations) = episode.qp(&limits, &qp_options)?;
            (u, lower, method, iterations)
        }
    };
    let u: Vec<[f64; NU]> = u
        .iter()
        .map(|uk| uk.map(|v| v.clamp(-limits.travel, limits.travel)))
        .collect();
    let (xs, tracking, control) = episode.simulate(&u);
    let j = tracking + control;
    if !j.is_finite() {
        return Err(AgentError::Numerical {
            what: "the clairvoyant bound",
            detail: "the QP's plan has a non-finite cost".into(),
        });
    }
    let lower = if lower.is_finite() {
        lower.min(j)
    } else {
        f64::NEG_INFINITY
    };
    Ok(Bound {
        j_star: j,
        tracking,
        control,
        lower,
        method,
        iterations,
        max_violation: limits.violation(&signals.x0, &u, &xs),
        u,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    /// The recursion of [`Factor::factor`] in plain dense products, as the reference.
    fn dense_factor<F>(lq: &Lq, hx: &Mx, hu: &Mu, mut stage: F) -> (Vec<Mux>, Vec<Mu>)
    where
        F: FnMut(usize, &mut Mx, &mut Mux, &mut Mu),
    {
        let n = lq.steps();
        let (mut se_all, mut l_all) = (vec![Mux::zeros(); n], vec![Mu::identity(); n]);
        let mut p = *hx;
        let (mut s, mut r) = (Mux::zeros(), Mu::zeros());
        stage(n, &mut p, &mut s, &mut r);
        for k in (0..n).rev() {
            let pb: Mb = p * lq.b;
            let mut q = *hx;
            let mut s = Mux::zeros();
            let mut r = *hu;
            stage(k, &mut q, &mut s, &mut r);
            let re = r + lq.b.tr_mul(&pb);
            let se = s + pb.tr_mul(&lq.a);
            let l = chol(&re).unwrap();
            if k > 0 {
                let mut kt = se;
                lsolve(&l, &mut kt);
                let next = q + lq.a.tr_mul(&(p * lq.a)) - kt.tr_mul(&kt);
                p = (next + next.transpose()) * 0.5;
            }
            se_all[k] = se;
            l_all[k] = l;
        }
        (se_all, l_all)
    }

    /// A small episode on a model `(a, b)` with the cost of the default weights.
    fn episode(a: Mx, b: Mb, steps: usize) -> Lq {
        let model = DiscreteModel::new(&taps_env_core::VehicleParams::default(), 0.01).unwrap();
        let c = Mc::from_fn(|i, j| model.c[(i, j)]);
        let w = CostWeights::default();
        let qy = Vy::from(w.q);
        let hx = c.tr_mul(&Mc::from_fn(|i, j| qy[i] * c[(i, j)])) * 2.0;
        Lq {
            pat: Pattern::new(&a, &b),
            a,
            b,
            c,
            hx: (hx + hx.transpose()) * 0.5,
            hu: Mu::from_diagonal(&Vu::from(w.r)) * 2.0,
            qy,
            d: vec![Vx::zeros(); steps],
            x0: Vx::zeros(),
            yd: vec![Vy::zeros(); steps],
        }
    }

    /// The pattern-aware factorization and sweeps equal the dense ones, with stage terms like
    /// the interior point's (diagonal weights and a move row's cross term).
    fn check(lq: &Lq, what: &str) {
        let n = lq.steps();
        let stage = |k: usize, q: &mut Mx, s: &mut Mux, r: &mut Mu| {
            let w = 1.0 + (k % 7) as f64;
            for j in 0..NU {
                q[(UP + j, UP + j)] += w;
                r[(j, j)] += 0.5 * w;
                for c in 0..NX {
                    let v = 0.01 * w * lq.a[(UP + j, c)];
                    s[(j, c)] += v;
                }
            }
        };
        let mut f = Factor::new(n);
        f.factor(lq, &lq.hx, &lq.hu, stage).unwrap();
        let (se, l) = dense_factor(lq, &lq.hx, &lq.hu, stage);
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * (1.0 + b.abs());
        for k in 0..n {
            for (a, b) in f.se[k].iter().zip(se[k].iter()) {
                assert!(close(*a, *b), "{what}: S̃ at step {k}: {a} vs {b}");
            }
            for (a, b) in f.l[k].iter().zip(l[k].iter()) {
                assert!(close(*a, *b), "{what}: L at step {k}: {a} vs {b}");
            }
        }
        let gx: Vec<Vx> = (0..=n)
            .map(|k| Vx::from_fn(|i, _| ((i + k) % 5) as f64 - 2.0))
            .collect();
        let gu: Vec<Vu> = (0..n)
            .map(|k| Vu::from_fn(|j, _| ((j + k) % 3) as f64))
            .collect();
        let (mut dx, mut du) = (vec![Vx::zeros(); n + 1], vec![Vu::zeros(); n]);
        f.solve(lq, &gx, &gu, &mut dx, &mut du);
        // The same sweep through the dense Aᵀ.
        let mut p = gx[n];
        let mut re = vec![Vu::zeros(); n];
        for k in (0..n).rev() {
            re[k] = gu[k] + lq.b.tr_mul(&p);
            if k > 0 {
                let mut y = re[k];
                cholsolve(&l[k], &mut y);
                p = gx[k] + lq.a.tr_mul(&p) - se[k].tr_mul(&y);
            }
        }
        let mut x = Vx::zeros();
        for k in 0..n {
            let mut u = se[k] * x + re[k];
            cholsolve(&l[k], &mut u);
            let u = -u;
            assert!(
                (u - du[k]).amax() <= 1e-9 * (1.0 + u.amax()),
                "{what}: u at {k}"
            );
            x = lq.a * x + lq.b * u;
        }
    }

    #[test]
    fn the_pattern_is_the_cars_block_structure_and_the_factor_is_the_dense_one() {
        for params in [
            taps_env_core::VehicleParams::default(),
            taps_env_core::VehicleParams::vehicle(),
        ] {
            let model = DiscreteModel::new(&params, 0.01).unwrap();
            let a = Mx::from_fn(|i, j| model.ad[(i, j)]);
            let b = Mb::from_fn(|i, j| model.bd[(i, j)]);
            let lq = episode(a, b, 40);
            assert_eq!(lq.pat.dense, (0..UP).collect::<Vec<_>>());
            assert_eq!(lq.pat.sparse.len(), 2 * 2 * NU);
            assert!((0..NX).all(|i| lq.pat.tail[i] == (i >= UP)));
            check(&lq, "car");
        }
    }

    #[test]
    fn a_dense_model_falls_back_to_the_dense_products() {
        // A deterministic dense A (no zero anywhere, stable) and B.
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            0.05 + 0.9 * ((state >> 11) as f64 / (1u64 << 53) as f64)
        };
        let a = Mx::from_fn(|i, j| if i == j { 0.5 } else { 0.0 } + 0.02 * next());
        let b = Mb::from_fn(|_, _| next());
        let lq = episode(a, b, 40);
        assert_eq!(lq.pat.dense.len(), NX);
        assert!(lq.pat.sparse.is_empty() && lq.pat.tail.iter().all(|t| !t));
        check(&lq, "dense");
        // A dense row among the actuator rows: no tail for it, the rest unchanged.
        let model = DiscreteModel::new(&taps_env_core::VehicleParams::default(), 0.01).unwrap();
        let mut a = Mx::from_fn(|i, j| model.ad[(i, j)]);
        for c in 0..NX {
            a[(UPD + 1, c)] += 1e-3 * next();
        }
        let b = Mb::from_fn(|i, j| model.bd[(i, j)] + if i == UP { 1e-3 } else { 0.0 });
        let lq = episode(a, b, 40);
        assert!(!lq.pat.tail[UPD + 1] && lq.pat.tail[UPD]);
        check(&lq, "one dense actuator row");
    }
}
