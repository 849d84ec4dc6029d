//! A dense, strictly convex QP solver by a dual active-set method, for the condensed MPC.
//!
//! ```text
//! min ½ xᵀH x + qᵀx   s.t.   lb_i ≤ x_i ≤ ub_i        (bounds, i = 0..n)
//!                            bl_r ≤ a_rᵀx ≤ bu_r       (general rows, r = 0..m_g)
//! ```
//!
//! H is fixed (the MPC's Hessian) and factored once, `H = RᵀR` with R upper
//! triangular; the caller gives the unconstrained minimizer `x_u = −H⁻¹q`, which
//! the MPC already has as a precomputed linear map. With the constraint rows
//! stacked in A (bounds first: their rows are unit vectors, so they are never
//! multiplied out) and `M = A R⁻¹`, the primal point of signed multipliers λ
//! (λ_j > 0: the upper side of row j is active, λ_j < 0: the lower side) is
//!
//! ```text
//! x(λ) = x_u − R⁻¹ Mᵀλ,      a_jᵀ x(λ) = a_jᵀ x_u − (M Mᵀ λ)_j .
//! ```
//!
//! The method (the dual active-set family of Goldfarb–Idnani and DAQP) keeps a
//! working set W with a dual-feasible λ (σ_j λ_j ≥ 0, σ_j the side's sign) that
//! is optimal on W, and the LDLᵀ factors of `G_W = M_W M_Wᵀ`:
//!
//! 1. If x(λ) satisfies every row, it is the solution.
//! 2. Otherwise add the most violated row j. Solve `G_W λ* = a_W x_u − β_W` on
//!    W ∪ {j}; if λ* is dual feasible take it, else step from λ towards λ* up to
//!    the first multiplier that reaches zero, drop that row (a rank-one update of
//!    the factors) and solve again.
//! 3. If row j depends linearly on W (its LDLᵀ pivot vanishes), move λ along the
//!    direction that keeps x fixed and grows λ_j, until a row of W drops out. If
//!    none can, the constraints are infeasible (the dual is unbounded).
//!
//! The Gram matrix `M Mᵀ` of all rows is precomputed (up to a size cap), so an
//! addition costs O(|W|²) (the forward solve of the new row of L), a removal
//! O(|W|²), and each candidate search one primal evaluation, O(n² + |W|·n), and
//! one product with the nonzeros of the general rows.
//!
//! A warm start enters the previous solve's working set (and any guessed rows,
//! [`ActiveSetQp::add_warm_start`]) with one LDLᵀ factorization, drops dependent
//! rows and rows whose multipliers have the wrong sign until λ* is dual
//! feasible, and goes on from there: it changes the iteration count, not the
//! answer.
//!
//! The solver never allocates after [`ActiveSetQp::new`] and never returns a
//! non-finite x: an iteration cap, a numerically inconsistent step or a
//! non-finite input ends the solve with a status the caller handles (the MPC
//! falls back to clarabel).

use nalgebra::DMatrix;

use crate::error::{AgentError, Result};

/// Relative size below which a new LDLᵀ pivot marks a linearly dependent row.
const DEPENDENT_PIVOT: f64 = 1e-12;

/// The fixed data of one QP family: R⁻¹ and the general rows, with `M = A R⁻¹`.
#[derive(Debug, Clone)]
pub struct QpData {
    n: usize,
    m_gen: usize,
    /// R⁻¹ by columns: `rinv_cols[c·n + i] = R⁻¹[i, c]` (zero for i > c), so that
    /// `R⁻¹ w` is a sum of column axpys.
    rinv_cols: Vec<f64>,
    /// The nonzeros of the general rows A_g (CSR): row r holds
    /// `a_val[a_ptr[r]..a_ptr[r + 1]]` in the columns `a_col[..]`.
    a_ptr: Vec<usize>,
    a_col: Vec<usize>,
    a_val: Vec<f64>,
    /// M = A R⁻¹ for all n + m_g rows (bounds first), row-major.
    m: Vec<f64>,
    /// First nonzero column of each row of M.
    m_start: Vec<usize>,
    /// ‖M_j‖² of each row.
    m_norm2: Vec<f64>,
    /// The Gram matrix `M Mᵀ` ((n + m_g)², row-major), or empty when it would hold more
    /// than [`GRAM_MAX_ENTRIES`] entries (then its entries are computed when needed).
    gram: Vec<f64>,
}

/// Most entries of a precomputed Gram matrix `M Mᵀ` (32 MiB of f64).
const GRAM_MAX_ENTRIES: usize = 1 << 22;

/// `Σ a_i b_i` over the common length, in four interleaved partial sums (a fixed order,
/// so the result is deterministic, and one the compiler can vectorize).
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let len = a.len().min(b.len());
    let (a, b) = (&a[..len], &b[..len]);
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    let mut s = [0.0f64; 4];
    for (x, y) in ca.zip(cb) {
        s[0] += x[0] * y[0];
        s[1] += x[1] * y[1];
        s[2] += x[2] * y[2];
        s[3] += x[3] * y[3];
    }
    let mut acc = (s[0] + s[2]) + (s[1] + s[3]);
    for (x, y) in ra.iter().zip(rb) {
        acc += x * y;
    }
    acc
}

/// `y[i] −= alpha · a[i]` over the common length.
#[inline]
fn axpy_sub(y: &mut [f64], alpha: f64, a: &[f64]) {
    for (yi, ai) in y.iter_mut().zip(a) {
        *yi -= alpha * ai;
    }
}

impl QpData {
    /// The data of `min ½xᵀHx + qᵀx` with bounds on every variable and the
    /// general rows `a_general` (m_g × n). H must be symmetric positive definite.
    pub fn new(h: &DMatrix<f64>, a_general: &DMatrix<f64>) -> Result<Self> {
        let n = h.nrows();
        if h.ncols() != n || n == 0 {
            return Err(AgentError::shape(
                "h",
                "a square matrix with at least one row",
                format!("{}×{}", h.nrows(), h.ncols()),
            ));
        }
        if a_general.ncols() != n {
            return Err(AgentError::shape(
                "a_general",
                format!("{n} columns (the variables)"),
                a_general.ncols(),
            ));
        }
        if h.iter().chain(a_general.iter()).any(|v| !v.is_finite()) {
            return Err(AgentError::Numerical {
                what: "QP data",
                detail: "H or A holds a non-finite entry".into(),
            });
        }
        let chol = h.clone().cholesky().ok_or_else(|| AgentError::Numerical {
            what: "QP Hessian",
            detail: "H is not positive definite".into(),
        })?;
        // H = L Lᵀ = RᵀR with R = Lᵀ, so R⁻¹ = L⁻ᵀ.
        let l = chol.l();
        let linv = l
            .solve_lower_triangular(&DMatrix::identity(n, n))
            .ok_or_else(|| AgentError::Numerical {
                what: "QP Hessian",
                detail: "the Cholesky factor of H is singular".into(),
            })?;
        let rinv_m = linv.transpose();
        let m_gen = a_general.nrows();
        let mut rinv_cols = vec![0.0; n * n];
        for c in 0..n {
            for i in 0..=c {
                rinv_cols[c * n + i] = rinv_m[(i, c)];
            }
        }
        let mut a_ptr = Vec::with_capacity(m_gen + 1);
        let mut a_col = Vec::new();
        let mut a_val = Vec::new();
        a_ptr.push(0);
        for r in 0..m_gen {
            for c in 0..n {
                let v = a_general[(r, c)];
                if v != 0.0 {
                    a_col.push(c);
                    a_val.push(v);
                }
            }
            a_ptr.push(a_col.len());
        }
        let m_rows = n + m_gen;
        let mut m = vec![0.0; m_rows * n];
        let mut m_start = vec![0; m_rows];
        let mut m_norm2 = vec![0.0; m_rows];
        for i in 0..n {
            for c in i..n {
                m[i * n + c] = rinv_cols[c * n + i];
            }
            m_start[i] = i;
        }
        for r in 0..m_gen {
            let (s, e) = (a_ptr[r], a_ptr[r + 1]);
            let row = &mut m[(n + r) * n..(n + r + 1) * n];
            // (A R⁻¹)[r, c] = Σ_k A[r, k] R⁻¹[k, c], R⁻¹[k, c] = 0 for k > c.
            for (c, out) in row.iter_mut().enumerate() {
                let mut acc = 0.0;
                for t in s..e {
                    let k = a_col[t];
                    if k > c {
                        break;
                    }
                    acc += a_val[t] * rinv_cols[c * n + k];
                }
                *out = acc;
            }
            m_start[n + r] = if s < e { a_col[s] } else { n };
        }
        for j in 0..m_rows {
            let row = &m[j * n..(j + 1) * n];
            m_norm2[j] = row[m_start[j].min(n)..].iter().map(|v| v * v).sum();
        }
        let mut data = Self {
            n,
            m_gen,
            rinv_cols,
            a_ptr,
            a_col,
            a_val,
            m,
            m_start,
            m_norm2,
            gram: Vec::new(),
        };
        if m_rows.saturating_mul(m_rows) <= GRAM_MAX_ENTRIES {
            data.build_gram();
        }
        Ok(data)
    }

    /// Fills the Gram matrix `M Mᵀ` (each entry exactly [`QpData::m_dot`]'s).
    fn build_gram(&mut self) {
        let rows = self.n + self.m_gen;
        let mut gram = vec![0.0; rows * rows];
        for j in 0..rows {
            for k in j..rows {
                let v = self.m_dot(j, k);
                gram[j * rows + k] = v;
                gram[k * rows + j] = v;
            }
        }
        self.gram = gram;
    }

    /// Drops the Gram matrix, so that its entries are computed when needed (tests
    /// compare both paths).
    #[doc(hidden)]
    pub fn without_gram(mut self) -> Self {
        self.gram = Vec::new();
        self
    }

    /// Whether the Gram matrix `M Mᵀ` is precomputed.
    pub fn has_gram(&self) -> bool {
        !self.gram.is_empty()
    }

    /// The number of variables n.
    pub fn num_vars(&self) -> usize {
        self.n
    }

    /// The number of general rows m_g.
    pub fn num_general(&self) -> usize {
        self.m_gen
    }

    /// `a_rᵀ x` for general row r (its nonzeros only).
    #[inline]
    fn general_dot(&self, r: usize, x: &[f64]) -> f64 {
        let (s, e) = (self.a_ptr[r], self.a_ptr[r + 1]);
        let mut acc = 0.0;
        for (c, v) in self.a_col[s..e].iter().zip(&self.a_val[s..e]) {
            acc += v * x[*c];
        }
        acc
    }

    /// `M_j · M_k`.
    fn m_dot(&self, j: usize, k: usize) -> f64 {
        let n = self.n;
        let s = self.m_start[j].max(self.m_start[k]).min(n);
        dot(
            &self.m[j * n + s..(j + 1) * n],
            &self.m[k * n + s..(k + 1) * n],
        )
    }
}

/// The bounds of one solve: `lb ≤ x ≤ ub` (n each) and `bl ≤ A_g x ≤ bu` (m_g
/// each). Infinite entries mean no bound on that side.
#[derive(Debug, Clone, Copy)]
pub struct QpBounds<'a> {
    /// Lower bounds on x.
    pub lb: &'a [f64],
    /// Upper bounds on x.
    pub ub: &'a [f64],
    /// Lower bounds on the general rows.
    pub bl: &'a [f64],
    /// Upper bounds on the general rows.
    pub bu: &'a [f64],
}

/// Settings of the active-set solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpSettings {
    /// Most additions plus removals of working-set rows in one solve.
    pub max_iter: u32,
    /// A row counts as violated when it is off by more than `tol·(1 + |bound|)`.
    pub tol: f64,
    /// Start from the previous solve's working set.
    pub warm_start: bool,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            max_iter: 1000,
            tol: 1e-11,
            warm_start: true,
        }
    }
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    /// x is the minimizer.
    Optimal,
    /// No x meets every row (proved by an unbounded dual direction).
    Infeasible,
    /// The iteration cap was reached; x is not the minimizer.
    IterationLimit,
    /// A step was numerically inconsistent, or an input was not finite.
    Numerical,
}

/// The result of one solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QpOutcome {
    /// How it ended.
    pub status: QpStatus,
    /// Working-set additions plus removals.
    pub iterations: u32,
    /// Rows active at the end.
    pub active: usize,
}

/// One working-set row: the row index (bounds first) and the active side (±1).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Active {
    row: usize,
    sign: f64,
}

/// The solver's state: the working set, its LDLᵀ factors, the warm-start set
/// and scratch space, all sized once.
#[derive(Debug, Clone)]
pub struct ActiveSetQp {
    n: usize,
    /// Working set and its multipliers λ.
    ws: Vec<Active>,
    lam: Vec<f64>,
    /// Unit lower-triangular L (cap × cap, row-major) and D of `G_W = L D Lᵀ`.
    l: Vec<f64>,
    d: Vec<f64>,
    /// `in_ws[row]`.
    in_ws: Vec<bool>,
    /// The previous solve's working set.
    warm: Vec<Active>,
    /// `a_jᵀ x_u` for every row.
    ax_u: Vec<f64>,
    /// Scratch: `G_W v = g` solves, λ*, Mᵀλ, and a row of L.
    g: Vec<f64>,
    v: Vec<f64>,
    lam_star: Vec<f64>,
    w: Vec<f64>,
}

/// The LDLᵀ pivot of a candidate row was (numerically) zero.
struct Dependent;

impl ActiveSetQp {
    /// A solver for `data`'s dimensions.
    pub fn new(data: &QpData) -> Self {
        let n = data.n;
        let rows = n + data.m_gen;
        Self {
            n,
            ws: Vec::with_capacity(n),
            lam: Vec::with_capacity(n),
            l: vec![0.0; n * n],
            d: vec![0.0; n],
            in_ws: vec![false; rows],
            warm: Vec::with_capacity(n),
            ax_u: vec![0.0; rows],
            g: vec![0.0; n],
            v: vec![0.0; n],
            lam_star: vec![0.0; n],
            w: vec![0.0; n],
        }
    }

    /// Forgets the warm-start set (the next solve starts cold).
    pub fn reset_warm_start(&mut self) {
        self.warm.clear();
    }

    /// Maps the warm-start set through `map` (row → row of the next problem, or
    /// `None` to drop it), e.g. to shift an MPC's working set by one step.
    pub fn map_warm_start(&mut self, map: impl Fn(usize) -> Option<usize>) {
        self.warm.retain_mut(|a| match map(a.row) {
            Some(row) => {
                a.row = row;
                true
            }
            None => false,
        });
    }

    /// Adds `row` on its upper (`upper`) or lower side to the warm-start set, as a guess:
    /// the next solve drops it again if it is linearly dependent on the set or its
    /// multiplier has the wrong sign, so a guess changes the iterations, not the answer.
    /// Ignored once the set holds n rows.
    pub fn add_warm_start(&mut self, row: usize, upper: bool) {
        if self.warm.len() < self.n {
            self.warm.push(Active {
                row,
                sign: if upper { 1.0 } else { -1.0 },
            });
        }
    }

    /// The rows of the last solve's working set (bounds are 0..n, general rows n..).
    pub fn working_set(&self) -> impl Iterator<Item = (usize, bool)> + '_ {
        self.warm.iter().map(|a| (a.row, a.sign > 0.0))
    }

    /// Solves the QP of `data` with unconstrained minimizer `x_u` and `bounds`,
    /// writing the minimizer to `x`.
    ///
    /// Shapes are the caller's contract (checked: a mismatch is `Numerical`).
    /// On any status but [`QpStatus::Optimal`], `x` holds the last finite
    /// iterate (x_u on a non-finite input) and must not be used as the answer.
    pub fn solve(
        &mut self,
        data: &QpData,
        x_u: &[f64],
        bounds: QpBounds<'_>,
        settings: &QpSettings,
        x: &mut [f64],
    ) -> QpOutcome {
        let n = self.n;
        let mg = data.m_gen;
        let fail = |status| QpOutcome {
            status,
            iterations: 0,
            active: 0,
        };
        if data.n != n
            || x_u.len() != n
            || x.len() != n
            || bounds.lb.len() != n
            || bounds.ub.len() != n
            || bounds.bl.len() != mg
            || bounds.bu.len() != mg
        {
            return fail(QpStatus::Numerical);
        }
        x.copy_from_slice(x_u);
        if x_u.iter().any(|v| !v.is_finite())
            || bounds
                .lb
                .iter()
                .chain(bounds.ub)
                .chain(bounds.bl)
                .chain(bounds.bu)
                .any(|v| v.is_nan())
        {
            return fail(QpStatus::Numerical);
        }
        for i in 0..n {
            self.ax_u[i] = x_u[i];
            if bounds.lb[i] > bounds.ub[i] {
                return fail(QpStatus::Infeasible);
            }
        }
        for r in 0..mg {
            self.ax_u[n + r] = data.general_dot(r, x_u);
            if bounds.bl[r] > bounds.bu[r] {
                return fail(QpStatus::Infeasible);
            }
        }
        let bound = |row: usize, sign: f64| -> f64 {
            match (row < n, sign > 0.0) {
                (true, true) => bounds.ub[row],
                (true, false) => bounds.lb[row],
                (false, true) => bounds.bu[row - n],
                (false, false) => bounds.bl[row - n],
            }
        };

        // Start: the empty set, or the warm set trimmed to a dual-feasible one.
        for a in self.ws.drain(..) {
            self.in_ws[a.row] = false;
        }
        self.lam.clear();
        let mut iterations = 0u32;
        if settings.warm_start {
            // Enter the warm rows at once and factor them in one right-looking LDLᵀ; from
            // the first dependent row on, drop it and enter the rest one by one.
            let mut warm = std::mem::take(&mut self.warm);
            for a in &warm {
                if self.ws.len() < n
                    && a.row < self.in_ws.len()
                    && !self.in_ws[a.row]
                    && bound(a.row, a.sign).is_finite()
                {
                    self.push(*a, 0.0);
                }
            }
            let done = self.factor_working_set(data);
            warm.clear();
            if done < self.ws.len() {
                self.in_ws[self.ws[done].row] = false;
                for a in self.ws.drain(done + 1..) {
                    self.in_ws[a.row] = false;
                    warm.push(a);
                }
                self.ws.truncate(done);
                self.lam.truncate(done);
                for a in &warm {
                    if !self.in_ws[a.row] && self.append(data, a.row).is_ok() {
                        self.push(*a, 0.0);
                    }
                }
            }
            self.warm = warm;
            loop {
                self.solve_lam_star(&bound);
                let worst = (0..self.ws.len())
                    .map(|k| (k, self.ws[k].sign * self.lam_star[k]))
                    .filter(|&(_, s)| s < 0.0)
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                match worst {
                    Some((k, _)) => self.remove(k),
                    None => break,
                }
            }
            let p = self.ws.len();
            self.lam.clear();
            self.lam.extend_from_slice(&self.lam_star[..p]);
        }

        let status = 'outer: loop {
            if !self.primal(data, x_u, x) {
                break QpStatus::Numerical;
            }
            // The most violated row outside W, measured relative to its bound (a row
            // within its bounds, or one whose violated side is infinite, is never a candidate).
            let mut add: Option<(usize, f64, f64)> = None; // (row, sign, violation)
            let mut consider = |row: usize, ax: f64, lo: f64, hi: f64| {
                let (viol, sign) = if ax > hi {
                    ((ax - hi) / (1.0 + hi.abs()), 1.0)
                } else if ax < lo {
                    ((lo - ax) / (1.0 + lo.abs()), -1.0)
                } else {
                    return;
                };
                if viol > settings.tol && add.is_none_or(|(_, _, v)| viol > v) {
                    add = Some((row, sign, viol));
                }
            };
            for row in 0..n {
                if !self.in_ws[row] {
                    consider(row, x[row], bounds.lb[row], bounds.ub[row]);
                }
            }
            for r in 0..mg {
                if !self.in_ws[n + r] {
                    consider(n + r, data.general_dot(r, x), bounds.bl[r], bounds.bu[r]);
                }
            }
            let Some((j, sign, _)) = add else {
                break QpStatus::Optimal;
            };
            // Enter j with multiplier λ_j = 0, growing on its side.
            let mut lam_j = 0.0;
            loop {
                iterations += 1;
                if iterations > settings.max_iter {
                    break 'outer QpStatus::IterationLimit;
                }
                match self.append(data, j) {
                    Ok(()) => {
                        self.push(Active { row: j, sign }, lam_j);
                        // Full or partial steps towards λ* of W ∪ {j}.
                        loop {
                            self.solve_lam_star(&bound);
                            let p = self.ws.len();
                            let pj = match self.ws.iter().position(|a| a.row == j) {
                                Some(pj) => pj,
                                None => break 'outer QpStatus::Numerical,
                            };
                            if sign * self.lam_star[pj] < 0.0 {
                                // The entering row's multiplier must grow; rounding says otherwise.
                                break 'outer QpStatus::Numerical;
                            }
                            let mut block: Option<(usize, f64)> = None;
                            for k in 0..p {
                                if k == pj {
                                    continue;
                                }
                                let (lk, ls) = (self.lam[k], self.lam_star[k]);
                                if self.ws[k].sign * ls < 0.0 {
                                    let alpha = lk / (lk - ls);
                                    if block.is_none_or(|(_, a)| alpha < a) {
                                        block = Some((k, alpha));
                                    }
                                }
                            }
                            match block {
                                None => {
                                    self.lam.copy_from_slice(&self.lam_star[..p]);
                                    continue 'outer;
                                }
                                Some((k, alpha)) => {
                                    let alpha = alpha.clamp(0.0, 1.0);
                                    for i in 0..p {
                                        self.lam[i] += alpha * (self.lam_star[i] - self.lam[i]);
                                    }
                                    self.remove(k);
                                    iterations += 1;
                                    if iterations > settings.max_iter {
                                        break 'outer QpStatus::IterationLimit;
                                    }
                                }
                            }
                        }
                    }
                    Err(Dependent) => {
                        // M_j = vᵀM_W (v in self.v): Δλ_W = −sign·v, Δλ_j = sign keeps x fixed.
                        let p = self.ws.len();
                        let mut block: Option<(usize, f64)> = None;
                        for k in 0..p {
                            let dk = -sign * self.v[k];
                            if self.ws[k].sign * dk < 0.0 {
                                let t = -self.lam[k] / dk;
                                if block.is_none_or(|(_, b)| t < b) {
                                    block = Some((k, t));
                                }
                            }
                        }
                        let Some((k, t)) = block else {
                            break 'outer QpStatus::Infeasible;
                        };
                        let t = t.max(0.0);
                        for i in 0..p {
                            self.lam[i] -= t * sign * self.v[i];
                        }
                        lam_j += t * sign;
                        self.remove(k);
                    }
                }
            }
        };
        self.warm.clear();
        if status == QpStatus::Optimal {
            self.warm.extend_from_slice(&self.ws);
        }
        QpOutcome {
            status,
            iterations,
            active: self.ws.len(),
        }
    }

    fn push(&mut self, a: Active, lam: f64) {
        self.in_ws[a.row] = true;
        self.ws.push(a);
        self.lam.push(lam);
    }

    /// Extends the LDLᵀ factors by row `j` (not yet in `ws`). On a vanishing
    /// pivot leaves `v = G_W⁻¹ M_W M_jᵀ` and returns `Dependent`.
    fn append(&mut self, data: &QpData, j: usize) -> std::result::Result<(), Dependent> {
        let p = self.ws.len();
        let n = self.n;
        if data.gram.is_empty() {
            for k in 0..p {
                self.g[k] = data.m_dot(self.ws[k].row, j);
            }
        } else {
            let rows = n + data.m_gen;
            let grow = &data.gram[j * rows..(j + 1) * rows];
            for k in 0..p {
                self.g[k] = grow[self.ws[k].row];
            }
        }
        // L y = g (y in g), then l = D⁻¹ y.
        for k in 0..p {
            let acc = self.g[k] - dot(&self.l[k * n..k * n + k], &self.g[..k]);
            self.g[k] = acc;
        }
        let mut pivot = data.m_norm2[j];
        for k in 0..p {
            pivot -= self.g[k] * self.g[k] / self.d[k];
        }
        if p >= n || pivot.is_nan() || pivot <= DEPENDENT_PIVOT * data.m_norm2[j] {
            // v = L⁻ᵀ D⁻¹ y.
            for k in 0..p {
                self.v[k] = self.g[k] / self.d[k];
            }
            back_substitute(&self.l, n, &mut self.v[..p]);
            return Err(Dependent);
        }
        for k in 0..p {
            self.l[p * n + k] = self.g[k] / self.d[k];
        }
        self.d[p] = pivot;
        Ok(())
    }

    /// Factors `G_W = L D Lᵀ` of the whole working set from scratch (right-looking, by
    /// row axpys). Returns the number of leading rows factored: all of them, or the
    /// position of the first row whose pivot vanishes (rows before it are final).
    fn factor_working_set(&mut self, data: &QpData) -> usize {
        let p = self.ws.len();
        let n = self.n;
        let rows = n + data.m_gen;
        for r in 0..p {
            let jr = self.ws[r].row;
            let lrow = &mut self.l[r * n..r * n + r + 1];
            if data.gram.is_empty() {
                for (c, out) in lrow.iter_mut().enumerate() {
                    *out = data.m_dot(jr, self.ws[c].row);
                }
            } else {
                let grow = &data.gram[jr * rows..(jr + 1) * rows];
                for (c, out) in lrow.iter_mut().enumerate() {
                    *out = grow[self.ws[c].row];
                }
            }
        }
        for j in 0..p {
            let dj = self.l[j * n + j];
            if dj.is_nan() || dj <= DEPENDENT_PIVOT * data.m_norm2[self.ws[j].row] {
                return j;
            }
            self.d[j] = dj;
            // Column j below the diagonal, then A[r, j+1..=r] −= (A[r, j]/d_j)·A[j+1..=r, j].
            for r in j + 1..p {
                self.v[r] = self.l[r * n + j];
            }
            for r in j + 1..p {
                let f = self.v[r] / dj;
                self.l[r * n + j] = f;
                axpy_sub(
                    &mut self.l[r * n + j + 1..r * n + r + 1],
                    f,
                    &self.v[j + 1..r + 1],
                );
            }
        }
        p
    }

    /// Deletes working-set entry `k`: the trailing block of the factors gets the
    /// rank-one update `+ d_k l lᵀ` (l = column k of L below the diagonal).
    fn remove(&mut self, k: usize) {
        let p = self.ws.len();
        let n = self.n;
        let mut alpha = self.d[k];
        for r in k + 1..p {
            self.w[r] = self.l[r * n + k];
        }
        for c in k + 1..p {
            let pc = self.w[c];
            let d_old = self.d[c];
            let d_new = d_old + alpha * pc * pc;
            let beta = pc * alpha / d_new;
            alpha *= d_old / d_new;
            self.d[c] = d_new;
            for r in c + 1..p {
                self.w[r] -= pc * self.l[r * n + c];
                self.l[r * n + c] += beta * self.w[r];
            }
        }
        // Shift rows and columns past k up and left by one.
        for r in k + 1..p {
            for c in 0..k {
                self.l[(r - 1) * n + c] = self.l[r * n + c];
            }
            for c in k + 1..r {
                self.l[(r - 1) * n + c - 1] = self.l[r * n + c];
            }
            self.d[r - 1] = self.d[r];
        }
        self.in_ws[self.ws[k].row] = false;
        self.ws.remove(k);
        self.lam.remove(k);
    }

    /// λ* = G_W⁻¹ (a_W x_u − β_W) into `lam_star[..p]`.
    fn solve_lam_star(&mut self, bound: &impl Fn(usize, f64) -> f64) {
        let p = self.ws.len();
        let n = self.n;
        for k in 0..p {
            let a = self.ws[k];
            let rhs = self.ax_u[a.row] - bound(a.row, a.sign);
            let acc = rhs - dot(&self.l[k * n..k * n + k], &self.lam_star[..k]);
            self.lam_star[k] = acc;
        }
        for k in 0..p {
            self.lam_star[k] /= self.d[k];
        }
        back_substitute(&self.l, n, &mut self.lam_star[..p]);
    }

    /// x = x_u − R⁻¹ M_Wᵀ λ; false if it is not finite.
    fn primal(&mut self, data: &QpData, x_u: &[f64], x: &mut [f64]) -> bool {
        let n = self.n;
        self.w.iter_mut().for_each(|v| *v = 0.0);
        let mut first = n;
        for (a, &lam) in self.ws.iter().zip(&self.lam) {
            let s = data.m_start[a.row].min(n);
            first = first.min(s);
            let row = &data.m[a.row * n + s..(a.row + 1) * n];
            for (wc, mc) in self.w[s..n].iter_mut().zip(row) {
                *wc += lam * mc;
            }
        }
        // R⁻¹ w column by column: column c of R⁻¹ has its nonzeros in rows 0..=c.
        x.copy_from_slice(x_u);
        for c in first..n {
            let wc = self.w[c];
            if wc != 0.0 {
                axpy_sub(&mut x[..=c], wc, &data.rinv_cols[c * n..c * n + c + 1]);
            }
        }
        x.iter().all(|v| v.is_finite())
    }
}

/// Solves `Lᵀ v = v` in place for the unit lower-triangular L (row-major, row stride
/// `stride`) of the first `v.len()` rows, by row axpys (L's rows are contiguous).
fn back_substitute(l: &[f64], stride: usize, v: &mut [f64]) {
    let p = v.len();
    for r in (1..p).rev() {
        let vr = v[r];
        if vr != 0.0 {
            let (head, _) = v.split_at_mut(r);
            axpy_sub(head, vr, &l[r * stride..r * stride + r]);
        }
    }
}
