//! LQR attitude tracking (paper eqs. 13–22) with the road and reference feedforward.
//!
//! With the stage cost `½[eᵀQe + uᵀRu]`, `e = y_d − Cx`, and the internal model
//! `x⁺ = A x + B u + D w` (eq. 9, road held over the sample), the optimal cost
//! to go is `½xᵀPx + bᵀx + c` with P the stabilizing DARE solution for `CᵀQC`
//! and R (eq. 21), and
//!
//! ```text
//! u_k = −(R + BᵀPB)⁻¹ [BᵀPA x_k + BᵀPD w_k + Bᵀ b_{k+1}]          (eq. 22)
//! b_k = A_clᵀ (P D w_k + b_{k+1}) − CᵀQ y_d(k),  A_cl = A − BK    (eq. 20, as a column)
//! ```
//!
//! (eq. 20 transposed: its terms `wᵀDᵀPA − wᵀDᵀPB(R+BᵀPB)⁻¹BᵀPA` are `wᵀDᵀP·A_cl`,
//! and `b(k+1)[A − B(R+BᵀPB)⁻¹BᵀPA]` is `b(k+1)·A_cl`.)
//!
//! * [`LqrMode::Frozen`]: eq. 22 takes b(k+1), so the signals are held at their
//!   next values y_d(k+1) and w(k+1) (row 1 of the previews) for ever. The fixed
//!   point of eq. 20 is `b = (I − A_clᵀ)⁻¹ (−CᵀQ y_d + A_clᵀ P D w)`, exact for
//!   constant signals; the current road w(k) still enters through `BᵀPD w(k)`.
//!   Frozen mode is therefore preview mode with S = 1 and needs
//!   `preview_steps >= 1` (a named error otherwise).
//! * [`LqrMode::Preview`]: eq. 20 runs backwards over the previewed road w(k+1..k+S)
//!   and reference y_d(k+1..k+S), from the frozen b of the last previewed values.
//!
//! With the first-order-hold road model ([`ControlModel::road_hold`] =
//! [`RoadHold::Foh`], `x⁺ = A x + B u + D_k w_k + D_{k+1} w_{k+1}`) the road term
//! `D w_k` of eqs. 20 and 22 becomes `d_k = D_k w_k + D_{k+1} w_{k+1}`: the
//! current step reads w(k) and w(k+1) (rows 0 and 1 of the road preview, in
//! frozen mode too), the recursion reads w(k+1..k+S). The frozen tail holds w
//! constant, where `D_k + D_{k+1} = D_d`, so its b is the same as with ZOH.
//!
//! Either way u is linear in x and the previews; every gain is precomputed, so a
//! step is a few small matrix–vector products. u is in metres; the action is
//! `u / travel_limit` clipped to [−1, 1].

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;
use taps_env_core::model::{NU, NW, NX, NY};
use taps_env_core::{CostWeights, DiscreteModel, ObsLayout, RoadHold, SimConfig, VehicleParams};

use crate::agent::Agent;
use crate::error::{AgentError, Result};
use crate::model::ControlModel;
use crate::obs::{check_action, check_parts, ObsReader};
use crate::riccati::{solve_dare, DareSolution};

/// How the LQR treats the future road and reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LqrMode {
    /// Hold y_d and w at their current values: the fixed point of eq. 20.
    #[default]
    Frozen,
    /// Run eq. 20 backwards over `steps` previewed samples (0 is the same as `Frozen`).
    Preview {
        /// S: the tracking vector uses rows 1..=S of the previews.
        steps: usize,
    },
}

impl LqrMode {
    /// Parses `"frozen"` or `"preview"`; `"preview"` uses the whole preview of
    /// `preview_steps` rows.
    pub fn parse(name: &str, preview_steps: usize) -> Result<Self> {
        match name {
            "frozen" => Ok(Self::Frozen),
            "preview" => Ok(Self::Preview {
                steps: preview_steps,
            }),
            _ => Err(AgentError::invalid(
                "mode",
                name,
                "\"frozen\" or \"preview\"",
            )),
        }
    }

    /// The mode's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Frozen => "frozen",
            Self::Preview { .. } => "preview",
        }
    }

    /// The preview rows the mode reads beyond row 0.
    pub fn steps(self) -> usize {
        match self {
            Self::Frozen => 0,
            Self::Preview { steps } => steps,
        }
    }
}

/// The LQR tracking controller.
#[derive(Debug, Clone)]
pub struct Lqr {
    reader: ObsReader,
    mode: LqrMode,
    road_hold: RoadHold,
    travel: f64,
    dare: DareSolution,
    a_cl: DMatrix<f64>,
    /// `G = (R + BᵀPB)⁻¹Bᵀ`.
    g: DMatrix<f64>,
    /// `P D`.
    pd: DMatrix<f64>,
    /// `A_clᵀ P D`.
    acl_t_pd: DMatrix<f64>,
    /// `P D_k` and `P D_{k+1}` of the road model (`P D` and 0 for ZOH).
    pdk: DMatrix<f64>,
    pdk1: DMatrix<f64>,
    /// `A_clᵀ P D_k` and `A_clᵀ P D_{k+1}`.
    acl_t_pdk: DMatrix<f64>,
    acl_t_pdk1: DMatrix<f64>,
    /// `CᵀQ`.
    ctq: DMatrix<f64>,
    /// `(I − A_clᵀ)⁻¹ (−CᵀQ)`.
    fy: DMatrix<f64>,
    /// `(I − A_clᵀ)⁻¹ A_clᵀ P D`.
    fw: DMatrix<f64>,
    /// `K = G P A`, the state gain.
    kx: [[f64; NX]; NU],
    /// Gains on the road rows 0..=S.
    lw: Vec<[[f64; NW]; NU]>,
    /// Gains on the reference rows 0..=S.
    ly: Vec<[[f64; NY]; NU]>,
}

fn to_rows<const C: usize>(m: &DMatrix<f64>) -> [[f64; C]; NU] {
    let mut out = [[0.0; C]; NU];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = m[(i, j)];
        }
    }
    out
}

impl Lqr {
    /// The LQR of `params` at `dt` with cost `weights`, reading observations of
    /// `layout` in SI units (unscaled).
    pub fn new(
        params: &VehicleParams,
        dt: f64,
        weights: &CostWeights,
        layout: &ObsLayout,
        mode: LqrMode,
    ) -> Result<Self> {
        Self::from_model(
            &ControlModel::new(params, dt, weights)?,
            layout,
            false,
            mode,
        )
    }

    /// The LQR for a simulator configuration: its parameters, dt, reward weights,
    /// observation layout and scaling, with the plant's own road model
    /// (`cfg.road_hold`: FOH by default, so the controller matches the plant).
    pub fn from_config(cfg: &SimConfig, mode: LqrMode) -> Result<Self> {
        Self::from_config_with_road(cfg, mode, cfg.road_hold)
    }

    /// [`Lqr::from_config`] with the internal road model `road_hold`.
    pub fn from_config_with_road(
        cfg: &SimConfig,
        mode: LqrMode,
        road_hold: RoadHold,
    ) -> Result<Self> {
        let layout = ObsLayout::new(cfg.obs_mode, cfg.preview_steps)?;
        Self::from_model(
            &ControlModel::new(&cfg.params, cfg.dt, &cfg.weights)?.with_road_hold(road_hold)?,
            &layout,
            cfg.scaled,
            mode,
        )
    }

    /// The LQR of a given discrete model (uses `ad`, `bd`, `dd` and `c`).
    pub fn from_discrete(
        model: &DiscreteModel,
        weights: &CostWeights,
        travel_limit: f64,
        layout: &ObsLayout,
        mode: LqrMode,
    ) -> Result<Self> {
        let cm = ControlModel::from_model(model.clone(), weights, travel_limit, None)?;
        Self::from_model(&cm, layout, false, mode)
    }

    /// The LQR of a [`ControlModel`] (and its road model); `scaled` says
    /// observations are divided by the layout's nominal scales.
    pub fn from_model(
        cm: &ControlModel,
        layout: &ObsLayout,
        scaled: bool,
        mode: LqrMode,
    ) -> Result<Self> {
        let reader = ObsReader::new(layout, scaled, "LQR")?;
        // Eq. 22's b(k+1) reads the previews' row 1 even when frozen.
        let steps = mode.steps().max(1);
        if steps > reader.preview_steps() {
            return Err(AgentError::PreviewTooShort {
                agent: match mode {
                    LqrMode::Frozen => "LQR (frozen mode reads y_d(k+1) and w(k+1), eq. 22)",
                    LqrMode::Preview { .. } => "LQR (preview mode)",
                },
                got: reader.preview_steps(),
                needed: steps,
            });
        }
        let foh = cm.road_hold == RoadHold::Foh;
        let m = &cm.model;
        let (a, b, d) = (&m.ad, &m.bd, &m.dd);
        let dare = solve_dare(a, b, &cm.q_state(), &cm.r_input())?;
        let p = &dare.p;
        let s = cm.r_input() + b.transpose() * p * b;
        let chol = s.cholesky().ok_or_else(|| AgentError::Numerical {
            what: "LQR gain",
            detail: "R + BᵀPB is not positive definite".into(),
        })?;
        let g = chol.solve(&b.transpose());
        let k = &dare.k;
        let a_cl = a - b * k;
        let acl_t = a_cl.transpose();
        let pd = p * d;
        let acl_t_pd = &acl_t * &pd;
        let ctq = m.c.transpose() * cm.q_output();
        let lu = (DMatrix::identity(NX, NX) - &acl_t).lu();
        let singular = || AgentError::Numerical {
            what: "LQR frozen tracking vector",
            detail: "I − A_clᵀ is singular".into(),
        };
        let fy = lu.solve(&(-&ctq)).ok_or_else(singular)?;
        let fw = lu.solve(&acl_t_pd).ok_or_else(singular)?;

        // The road term of one step, d_k = D_k w_k + D_{k+1} w_{k+1} (D_k = D, D_{k+1} = 0 for ZOH).
        let (pdk, pdk1, acl_t_pdk, acl_t_pdk1) = if foh {
            let (dk, dk1) = cm.road_weights();
            let (pdk, pdk1) = (p * dk, p * dk1);
            let (a1, a2) = (&acl_t * &pdk, &acl_t * &pdk1);
            (pdk, pdk1, a1, a2)
        } else {
            let zero = DMatrix::zeros(NX, NW);
            (pd.clone(), zero.clone(), acl_t_pd.clone(), zero)
        };
        let kw = &g * &pdk;
        let (mut lw, mut ly) = (Vec::new(), Vec::new());
        {
            lw.push(kw);
            ly.push([[0.0; NY]; NU]);
            // T_{j−1} = G (A_clᵀ)^{j−1} maps the term of row j into u.
            let mut t = g.clone();
            for _ in 1..steps {
                lw.push(&t * &acl_t_pdk);
                ly.push(to_rows::<NY>(&(-(&t * &ctq))));
                t = &t * &acl_t;
            }
            lw.push(&t * &fw);
            ly.push(to_rows::<NY>(&(&t * &fy)));
            if foh {
                // w(k+j+1) of d_j: G P D_{k+1} for j = 0, T_{j−1} A_clᵀ P D_{k+1} for j = 1..S−1.
                lw[1] += &g * &pdk1;
                let mut t = g.clone();
                for row in lw.iter_mut().skip(2) {
                    *row += &t * &acl_t_pdk1;
                    t = &t * &acl_t;
                }
            }
        }
        let lw = lw.iter().map(to_rows::<NW>).collect();
        Ok(Self {
            reader,
            mode,
            road_hold: cm.road_hold,
            travel: cm.travel_limit,
            kx: to_rows::<NX>(k),
            dare,
            a_cl,
            g,
            pd,
            acl_t_pd,
            pdk,
            pdk1,
            acl_t_pdk,
            acl_t_pdk1,
            ctq,
            fy,
            fw,
            lw,
            ly,
        })
    }

    /// Treat observations as divided by the layout's nominal scales (or not).
    pub fn set_scaled_obs(&mut self, scaled: bool) -> Result<()> {
        self.reader = ObsReader::new(self.reader.layout(), scaled, "LQR")?;
        Ok(())
    }

    /// The mode.
    pub fn mode(&self) -> LqrMode {
        self.mode
    }

    /// The internal road model (ZOH: eq. 9; FOH: the plant's piecewise-linear road).
    pub fn road_hold(&self) -> RoadHold {
        self.road_hold
    }

    /// The DARE solution (P, K, residual, ρ(A − BK)).
    pub fn dare(&self) -> &DareSolution {
        &self.dare
    }

    /// The state gain K (4 × 22).
    pub fn gain(&self) -> &DMatrix<f64> {
        &self.dare.k
    }

    /// The closed-loop matrix `A − BK` of the internal model.
    pub fn closed_loop(&self) -> &DMatrix<f64> {
        &self.a_cl
    }

    /// The actuator travel limit, m.
    pub fn travel_limit(&self) -> f64 {
        self.travel
    }

    /// The observation length.
    pub fn obs_dim(&self) -> usize {
        self.reader.dim()
    }

    /// The observation reader.
    pub fn reader(&self) -> &ObsReader {
        &self.reader
    }

    /// The frozen tracking vector `b = (I − A_clᵀ)⁻¹ (−CᵀQ y_d + A_clᵀ P D w)` (22)
    /// (w constant: the same for either road model).
    pub fn frozen_b(&self, w: &[f64], y_d: &[f64]) -> Result<DVector<f64>> {
        let (w, y) = self.wy(w, y_d)?;
        Ok(&self.fy * y + &self.fw * w)
    }

    /// One backward step of eq. 20: `b_k = A_clᵀ (P D w_k + b_{k+1}) − CᵀQ y_d(k)`
    /// (the ZOH road; see [`Lqr::b_step_road`] for the road model's).
    pub fn b_step(&self, b_next: &DVector<f64>, w: &[f64], y_d: &[f64]) -> Result<DVector<f64>> {
        if b_next.len() != NX {
            return Err(AgentError::shape(
                "b_next",
                format!("{NX} entries"),
                b_next.len(),
            ));
        }
        let (w, y) = self.wy(w, y_d)?;
        Ok(&self.acl_t_pd * w + self.a_cl.transpose() * b_next - &self.ctq * y)
    }

    /// Eq. 22 literally: `u = −(R + BᵀPB)⁻¹ [BᵀPA x + BᵀPD w + Bᵀ b_next]`, in metres
    /// (the ZOH road; see [`Lqr::u_from_b_road`] for the road model's).
    pub fn u_from_b(&self, x: &[f64], w: &[f64], b_next: &DVector<f64>) -> Result<[f64; NU]> {
        if x.len() != NX || b_next.len() != NX {
            return Err(AgentError::shape(
                "x, b_next",
                format!("{NX} entries each"),
                format!("{}, {}", x.len(), b_next.len()),
            ));
        }
        let (w, _) = self.wy(w, &[0.0; NY])?;
        let x = DVector::from_column_slice(x);
        let v = -(&self.dare.k * x + &self.g * (&self.pd * w + b_next));
        let mut u = [0.0; NU];
        u.copy_from_slice(v.as_slice());
        Ok(u)
    }

    /// One backward step of eq. 20 with the road model's term
    /// `d_k = D_k w_k + D_{k+1} w_{k+1}`: `b_k = A_clᵀ (P d_k + b_{k+1}) − CᵀQ y_d(k)`.
    /// With ZOH `w_next` is unused and this is [`Lqr::b_step`].
    pub fn b_step_road(
        &self,
        b_next: &DVector<f64>,
        w: &[f64],
        w_next: &[f64],
        y_d: &[f64],
    ) -> Result<DVector<f64>> {
        let (w1, _) = self.wy(w_next, &[0.0; NY])?;
        if self.road_hold == RoadHold::Zoh {
            return self.b_step(b_next, w, y_d);
        }
        let b = self.b_step(b_next, &[0.0; NW], y_d)?;
        let (w, _) = self.wy(w, &[0.0; NY])?;
        Ok(b + &self.acl_t_pdk * w + &self.acl_t_pdk1 * w1)
    }

    /// Eq. 22 with the road model's term:
    /// `u = −(R + BᵀPB)⁻¹ [BᵀPA x + BᵀP (D_k w + D_{k+1} w_next) + Bᵀ b_next]`, in
    /// metres. With ZOH `w_next` is unused and this is [`Lqr::u_from_b`].
    pub fn u_from_b_road(
        &self,
        x: &[f64],
        w: &[f64],
        w_next: &[f64],
        b_next: &DVector<f64>,
    ) -> Result<[f64; NU]> {
        let (w1, _) = self.wy(w_next, &[0.0; NY])?;
        if self.road_hold == RoadHold::Zoh {
            return self.u_from_b(x, w, b_next);
        }
        let (w0, _) = self.wy(w, &[0.0; NY])?;
        let d = &self.pdk * w0 + &self.pdk1 * w1;
        self.u_from_b(x, &[0.0; NW], &(b_next + d))
    }

    fn wy(&self, w: &[f64], y_d: &[f64]) -> Result<(DVector<f64>, DVector<f64>)> {
        if w.len() != NW || y_d.len() != NY {
            return Err(AgentError::shape(
                "w, y_d",
                format!("{NW} and {NY} entries"),
                format!("{} and {}", w.len(), y_d.len()),
            ));
        }
        Ok((
            DVector::from_column_slice(w),
            DVector::from_column_slice(y_d),
        ))
    }

    /// The preview rows read beyond row 0: S (1 in frozen mode with the FOH road model).
    pub fn preview_rows(&self) -> usize {
        self.lw.len() - 1
    }

    /// The control from accessors of x, reference rows and road rows (SI units).
    #[inline]
    pub(crate) fn control_core(
        &self,
        x: impl Fn(usize) -> f64,
        reference: impl Fn(usize, usize) -> f64,
        road: impl Fn(usize, usize) -> f64,
    ) -> [f64; NU] {
        let mut xs = [0.0; NX];
        for (j, v) in xs.iter_mut().enumerate() {
            *v = x(j);
        }
        let mut acc = [0.0; NU];
        for i in 0..NU {
            let k = &self.kx[i];
            let mut s = 0.0;
            for j in 0..NX {
                s += k[j] * xs[j];
            }
            acc[i] = s;
        }
        for (r, (lw, ly)) in self.lw.iter().zip(&self.ly).enumerate() {
            let mut w = [0.0; NW];
            for (j, v) in w.iter_mut().enumerate() {
                *v = road(r, j);
            }
            let mut y = [0.0; NY];
            for (j, v) in y.iter_mut().enumerate() {
                *v = reference(r, j);
            }
            for i in 0..NU {
                let mut s = 0.0;
                for j in 0..NW {
                    s += lw[i][j] * w[j];
                }
                for j in 0..NY {
                    s += ly[i][j] * y[j];
                }
                acc[i] += s;
            }
        }
        let mut u = [0.0; NU];
        for i in 0..NU {
            u[i] = -acc[i];
        }
        u
    }

    /// The control u (m) from SI inputs: `x` (22), `reference` (rows × 6,
    /// row-major, row 0 = y_d(k)) and `road` (rows × 4, row 0 = w(k)), with at
    /// least [`Lqr::preview_rows`] + 1 rows each (S + 1; 1 in frozen mode, 2 in
    /// frozen mode with the FOH road model).
    pub fn control(&self, x: &[f64], reference: &[f64], road: &[f64]) -> Result<[f64; NU]> {
        let rows = self.preview_rows() + 1;
        check_parts(x, reference, road, rows, rows)?;
        Ok(self.control_core(
            |j| x[j],
            |r, j| reference[r * NY + j],
            |r, j| road[r * NW + j],
        ))
    }

    /// The control u (m) from an observation. The observation is checked.
    pub fn control_obs(&self, obs: &[f32]) -> Result<[f64; NU]> {
        self.reader.check(obs)?;
        let rd = &self.reader;
        Ok(self.control_core(
            |j| rd.x(obs, j),
            |r, j| rd.reference(obs, r, j),
            |r, j| rd.road(obs, r, j),
        ))
    }

    /// The action `clip(u / travel_limit, −1, 1)` for one observation (shared, stateless).
    pub fn action(&self, obs: &[f32], action: &mut [f32]) -> Result<()> {
        check_action(action)?;
        let u = self.control_obs(obs)?;
        write_action(&u, self.travel, action);
        Ok(())
    }

    /// Actions for a batch of observations (rows × obs_dim → rows × 4), in
    /// parallel over rows; bit-identical to calling [`Lqr::action`] per row.
    pub fn action_rows(&self, obs: &[f32], actions: &mut [f32]) -> Result<()> {
        let dim = self.obs_dim();
        if actions.len() % NU != 0 || obs.len() != (actions.len() / NU) * dim {
            return Err(AgentError::shape(
                "obs, actions",
                format!("rows × {dim} and rows × {NU}"),
                format!("{} and {} entries", obs.len(), actions.len()),
            ));
        }
        if dim == 0 {
            return Ok(());
        }
        obs.par_chunks(dim)
            .zip(actions.par_chunks_mut(NU))
            .try_for_each(|(o, a)| self.action(o, a))
    }
}

/// Writes `clip(u / travel, −1, 1)` as f32.
pub(crate) fn write_action(u: &[f64; NU], travel: f64, action: &mut [f32]) {
    for (a, v) in action.iter_mut().zip(u) {
        *a = (v / travel).clamp(-1.0, 1.0) as f32;
    }
}

impl Agent for Lqr {
    fn act(&mut self, obs: &[f32], action: &mut [f32]) -> Result<()> {
        self.action(obs, action)
    }

    fn obs_dim(&self) -> usize {
        self.reader.dim()
    }

    fn name(&self) -> &'static str {
        "LQR"
    }
}
