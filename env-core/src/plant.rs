//! The plants a batch steps, behind one trait, [`BlockPlant`].
//!
//! A batch ([`crate::sim::BatchSim`]) holds one plant per block of [`LANES`] cars, as a
//! `Box<dyn BlockPlant>` chosen when the batch is built, and calls it once per block and
//! step: the batched step has no branch on the plant kind. A plant integrates one sample,
//! applies its actuator limits, gives the outputs y and reports, per lane, the limits that
//! acted and whether the car left the plant's validity envelope (the episode then
//! terminates, [`crate::sim::done::TERMINATED`]).
//!
//! * [`LinearBlock`]: the linear model of eqs. 1–10, exactly discretized, structure-of-arrays
//!   over the block's lanes; its actuator limits are a projection after the update. It
//!   never terminates: a linear, stable model has no envelope to leave.
//! * [`NonlinearBlock`]: one [`NonlinearCar`] per lane (large angles, lift-off, end stops,
//!   actuator limits inside its RK4 step, dead time, IMU noise). It terminates a car that
//!   leaves [`crate::nonlinear::MAX_ATTITUDE`] or whose state stops being finite.

use std::sync::Arc;

use crate::discretize::{DiscreteModel, RoadHold};
use crate::error::{EnvError, Result};
use crate::model::{ContinuousModel, NU, NW, NX, NY, PH, PHD, TH, THD, UP, UPD, Z, ZD};
use crate::nonlinear::{NonlinearCar, NonlinearParams};
use crate::params::VehicleParams;

/// Cars per SoA block.
pub const LANES: usize = 8;
/// One value per lane of a block.
pub type Lane = [f64; LANES];

/// Input vector of the state update: [x, u, w_k, w_{k+1}].
pub(crate) const NIN: usize = NX + NEXT;
/// The inputs after the state, `ext` = [u, w_k, w_{k+1}], which the batch fills per step;
/// the state itself is read where the batch keeps it.
pub(crate) const NEXT: usize = NU + 2 * NW;
/// Offsets in `ext`.
pub(crate) const EX_U: usize = 0;
pub(crate) const EX_WK: usize = NU;
pub(crate) const EX_WK1: usize = NU + NW;
const IN_U: usize = NX + EX_U;
const IN_WK: usize = NX + EX_WK;
const IN_WK1: usize = NX + EX_WK1;

/// The state update `[A_d | B_d | D_k | D_{k+1}]` over the inputs `[x, u, w_k, w_{k+1}]`.
///
/// Body and wheel rows are dense. Each actuator's LPF rows depend only on its
/// own extension, speed and demand, so they are stored as 2 × 3 blocks; the
/// constructor checks that structure. Products use `mul_add`, which is fused
/// (one rounding) in SIMD and scalar code alike, so every lane is bit-identical.
#[derive(Debug, Clone)]
struct UpdateMatrix {
    body: Box<[[f64; NIN]; UP]>,
    /// Per corner: rows (extension, speed) × columns (extension, speed, demand).
    actuator: [[[f64; 3]; 2]; NU],
}

impl UpdateMatrix {
    fn new(at: impl Fn(usize, usize) -> f64) -> Result<Self> {
        let mut body = Box::new([[0.0; NIN]; UP]);
        for (i, row) in body.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = at(i, j);
            }
        }
        let mut actuator = [[[0.0; 3]; 2]; NU];
        for c in 0..NU {
            let cols = [UP + c, UPD + c, IN_U + c];
            for (r, row) in [UP + c, UPD + c].into_iter().enumerate() {
                for j in 0..NIN {
                    let v = at(row, j);
                    match cols.iter().position(|&k| k == j) {
                        Some(k) => actuator[c][r][k] = v,
                        None if v != 0.0 => {
                            return Err(EnvError::Numerical {
                                what: "state update",
                                detail: format!("actuator row {row} depends on input {j} ({v:e}); the LPF must be decoupled"),
                            })
                        }
                        None => {}
                    }
                }
            }
        }
        Ok(Self { body, actuator })
    }

    #[inline]
    fn apply(&self, x: &[Lane; NX], ext: &[Lane; NEXT], out: &mut [Lane; NX]) {
        apply_update(&self.body, &self.actuator, x, ext, out);
    }
}

/// A coefficient seen from one lane: the same scalar for every car, or one per car.
trait LaneCoef: Copy {
    fn at(self, lane: usize) -> f64;
}

impl LaneCoef for &f64 {
    #[inline(always)]
    fn at(self, _lane: usize) -> f64 {
        *self
    }
}

impl LaneCoef for &Lane {
    #[inline(always)]
    fn at(self, lane: usize) -> f64 {
        self[lane]
    }
}

/// `out = [A_d | B_d | D_k | D_{k+1}]·[x, ext]` lane-wise: dense body rows, 2 × 3 actuator
/// blocks. One implementation for shared and per-car coefficients, so both give the same bits.
///
/// Each row is one chain of fused multiply-adds over the columns in order (the bits depend
/// only on that order); the body rows run in groups of [`ROW_GROUP`], column by column, so
/// the group's chains overlap instead of waiting on each other's latency.
#[inline(always)]
fn apply_update<C>(
    body: &[[C; NIN]; UP],
    actuator: &[[[C; 3]; 2]; NU],
    x: &[Lane; NX],
    ext: &[Lane; NEXT],
    out: &mut [Lane; NX],
) where
    for<'a> &'a C: LaneCoef,
{
    let mut start = 0;
    while start + ROW_GROUP <= UP {
        let acc = dot_rows::<ROW_GROUP, NIN, C>(&body[start..start + ROW_GROUP], x, ext);
        out[start..start + ROW_GROUP].copy_from_slice(&acc);
        start += ROW_GROUP;
    }
    let acc = dot_rows::<{ UP % ROW_GROUP }, NIN, C>(&body[start..], x, ext);
    out[start..UP].copy_from_slice(&acc);
    for (c, m) in actuator.iter().enumerate() {
        let (pos, vel, dem) = (&x[UP + c], &x[UPD + c], &ext[EX_U + c]);
        for (r, row) in [UP + c, UPD + c].into_iter().enumerate() {
            let k = &m[r];
            let mut acc = [0.0; LANES];
            for l in 0..LANES {
                acc[l] = k[0]
                    .at(l)
                    .mul_add(pos[l], k[1].at(l).mul_add(vel[l], k[2].at(l) * dem[l]));
            }
            out[row] = acc;
        }
    }
}

/// `f64::clamp` without its check that `lo <= hi` (which holds here): the same comparisons
/// in the same order, so the same bits (signed zeros included), as a select.
#[inline(always)]
fn clamp(v: f64, lo: f64, hi: f64) -> f64 {
    let v = if v < lo { lo } else { v };
    if v > hi {
        hi
    } else {
        v
    }
}

/// Rows of the state update computed together (their fused chains interleave): 5 rows of
/// 8 lanes keep 10 accumulators, the two halves of the column and its coefficient in the 16
/// vector registers of AVX2.
const ROW_GROUP: usize = 5;

/// `Σ_j rows[r][j]·[x, ext][j]` lane-wise for `R` rows at once (`ext` only when the rows are
/// longer than x): per row one fused chain from 0 over j = 0, 1, …, the same bits as one row
/// at a time.
#[inline(always)]
fn dot_rows<const R: usize, const K: usize, C>(
    rows: &[[C; K]],
    x: &[Lane; NX],
    ext: &[Lane; NEXT],
) -> [Lane; R]
where
    for<'a> &'a C: LaneCoef,
{
    let mut acc = [[0.0; LANES]; R];
    let mut column = |j: usize, s: &Lane| {
        for (a, row) in acc.iter_mut().zip(rows) {
            let c = &row[j];
            for l in 0..LANES {
                a[l] = c.at(l).mul_add(s[l], a[l]);
            }
        }
    };
    for (j, s) in x.iter().enumerate().take(K) {
        column(j, s);
    }
    for (j, s) in ext.iter().enumerate().take(K.saturating_sub(NX)) {
        column(NX + j, s);
    }
    acc
}

/// `y = C·x` lane-wise, for shared or per-car coefficients.
#[inline(always)]
fn apply_output<C>(c: &[[C; NX]; NY], xb: &[Lane; NX]) -> [Lane; NY]
where
    for<'a> &'a C: LaneCoef,
{
    dot_rows::<NY, NX, C>(c, xb, &[[0.0; LANES]; NEXT])
}

/// y = C·x with the same fused arithmetic for one lane or all: dense for one lane, over the
/// nonzero entries for a block.
///
/// A term with a zero coefficient changes nothing in a chain of fused multiply-adds that
/// starts at +0 (it adds ±0 to a sum that is never −0, for a finite state), so the block
/// form skips them: C has 57 nonzero entries of 132. Its rows run in groups of three, each
/// row over its nonzero entries in column order, padded to the longest row of the group
/// with zero terms on column 0; the bits are those of the dense rows.
#[derive(Debug, Clone)]
pub(crate) struct OutputMatrix {
    c: [[f64; NX]; NY],
    groups: [OutputGroup; NY / 3],
}

#[derive(Debug, Clone)]
struct OutputGroup {
    rows: [usize; 3],
    len: usize,
    cols: [[usize; NX]; 3],
    coef: [[f64; NX]; 3],
}

impl OutputMatrix {
    fn new(c: [[f64; NX]; NY]) -> Self {
        let nonzero = |r: usize| c[r].iter().filter(|v| **v != 0.0).count();
        let mut order: [usize; NY] = std::array::from_fn(|i| i);
        order.sort_by_key(|&r| nonzero(r));
        let groups = std::array::from_fn(|g| {
            let rows = [order[3 * g], order[3 * g + 1], order[3 * g + 2]];
            let mut cols = [[0; NX]; 3];
            let mut coef = [[0.0; NX]; 3];
            let mut len = 0;
            for (i, &r) in rows.iter().enumerate() {
                let mut m = 0;
                for (j, &v) in c[r].iter().enumerate() {
                    if v != 0.0 {
                        cols[i][m] = j;
                        coef[i][m] = v;
                        m += 1;
                    }
                }
                len = len.max(m);
            }
            OutputGroup {
                rows,
                len,
                cols,
                coef,
            }
        });
        Self { c, groups }
    }

    #[inline]
    fn lanes(&self, xb: &[Lane; NX]) -> [Lane; NY] {
        let mut y = [[0.0; LANES]; NY];
        for g in &self.groups {
            let mut acc = [[0.0; LANES]; 3];
            if 2 * g.len > NX {
                // Mostly nonzero rows: the dense rows themselves, one pass over x for the three
                // (no column lists to follow).
                let rows = g.rows.map(|r| &self.c[r]);
                for (j, s) in xb.iter().enumerate() {
                    for (a, row) in acc.iter_mut().zip(rows) {
                        let c = row[j];
                        for l in 0..LANES {
                            a[l] = c.mul_add(s[l], a[l]);
                        }
                    }
                }
                for (r, a) in g.rows.iter().zip(acc) {
                    y[*r] = a;
                }
                continue;
            }
            for m in 0..g.len.min(NX) {
                for (r, a) in acc.iter_mut().enumerate() {
                    let (c, s) = (g.coef[r][m], &xb[g.cols[r][m]]);
                    for l in 0..LANES {
                        a[l] = c.mul_add(s[l], a[l]);
                    }
                }
            }
            for (r, a) in g.rows.iter().zip(acc) {
                y[*r] = a;
            }
        }
        y
    }

    pub(crate) fn lane(&self, xb: &[Lane; NX], lane: usize) -> [f64; NY] {
        let mut y = [0.0; NY];
        for (yi, row) in y.iter_mut().zip(self.c.iter()) {
            for (c, src) in row.iter().zip(xb.iter()) {
                *yi = c.mul_add(src[lane], *yi);
            }
        }
        y
    }
}

/// The plant of one parameter set: built once per set (a matrix exponential), then shared.
#[derive(Debug, Clone)]
pub(crate) struct CarModel {
    pub(crate) params: VehicleParams,
    update: UpdateMatrix,
    pub(crate) output: OutputMatrix,
    /// Static equilibrium x = E·w for a level road under each wheel.
    equilibrium: [[f64; NW]; NX],
}

impl CarModel {
    pub(crate) fn new(
        params: &VehicleParams,
        dt: f64,
        hold: RoadHold,
    ) -> Result<(Self, DiscreteModel)> {
        let model = DiscreteModel::new(params, dt)?;
        let continuous = ContinuousModel::new(params)?;
        let (dk, dk1) = model.road_weights(hold);
        let update = UpdateMatrix::new(|i, j| match j {
            j if j < IN_U => model.ad[(i, j)],
            j if j < IN_WK => model.bd[(i, j - IN_U)],
            j if j < IN_WK1 => dk[(i, j - IN_WK)],
            j => dk1[(i, j - IN_WK1)],
        })?;
        let mut c = [[0.0; NX]; NY];
        for (i, row) in c.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = model.c[(i, j)];
            }
        }
        let mut equilibrium = [[0.0; NW]; NX];
        for w in 0..NW {
            let mut unit = [0.0; NW];
            unit[w] = 1.0;
            let x = continuous.equilibrium(&[0.0; NU], &unit)?;
            for i in 0..NX {
                // Exact zeros where the equilibrium is structurally zero (rates, actuators).
                equilibrium[i][w] = if x[i].abs() < 1e-12 { 0.0 } else { x[i] };
            }
        }
        Ok((
            Self {
                params: *params,
                update,
                output: OutputMatrix::new(c),
                equilibrium,
            },
            model,
        ))
    }
}

/// The coefficients of a block's cars, one value per lane: a randomized batch.
#[derive(Debug, Clone)]
pub(crate) struct LaneModel {
    body: Box<[[Lane; NIN]; UP]>,
    actuator: [[[Lane; 3]; 2]; NU],
    output: [[Lane; NX]; NY],
}

impl LaneModel {
    fn new() -> Self {
        Self {
            body: Box::new([[[0.0; LANES]; NIN]; UP]),
            actuator: [[[[0.0; LANES]; 3]; 2]; NU],
            output: [[[0.0; LANES]; NX]; NY],
        }
    }

    fn set_lane(&mut self, l: usize, m: &CarModel) {
        for (row, src) in self.body.iter_mut().zip(m.update.body.iter()) {
            for (c, v) in row.iter_mut().zip(src) {
                c[l] = *v;
            }
        }
        for (a, src) in self.actuator.iter_mut().zip(&m.update.actuator) {
            for (r, sr) in a.iter_mut().zip(src) {
                for (c, v) in r.iter_mut().zip(sr) {
                    c[l] = *v;
                }
            }
        }
        for (row, src) in self.output.iter_mut().zip(&m.output.c) {
            for (c, v) in row.iter_mut().zip(src) {
                c[l] = *v;
            }
        }
    }
}

/// The state update and output of a block: shared by every car, or one set per lane.
/// Both use the same fused arithmetic in the same order, so a car's result does not
/// depend on which it runs under.
trait Coefs {
    fn update(&self, x: &[Lane; NX], ext: &[Lane; NEXT], out: &mut [Lane; NX]);
    fn output(&self, x: &[Lane; NX]) -> [Lane; NY];
}

impl Coefs for CarModel {
    #[inline]
    fn update(&self, x: &[Lane; NX], ext: &[Lane; NEXT], out: &mut [Lane; NX]) {
        self.update.apply(x, ext, out);
    }

    #[inline]
    fn output(&self, x: &[Lane; NX]) -> [Lane; NY] {
        self.output.lanes(x)
    }
}

impl Coefs for LaneModel {
    #[inline]
    fn update(&self, x: &[Lane; NX], ext: &[Lane; NEXT], out: &mut [Lane; NX]) {
        apply_update(&self.body, &self.actuator, x, ext, out);
    }

    #[inline]
    fn output(&self, x: &[Lane; NX]) -> [Lane; NY] {
        apply_output(&self.output, x)
    }
}

/// What a plant's step did to each lane of its block, lane-wise like the state.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BlockReport {
    /// Actuators held at their travel limit.
    pub sat_travel: [u32; LANES],
    /// Actuators held at their speed limit.
    pub sat_speed: [u32; LANES],
    /// Wheels off the ground.
    pub lift_off: [u32; LANES],
    /// Suspensions on their end stops.
    pub end_stop: [u32; LANES],
    /// Lateral specific force in the vehicle frame, m/s².
    pub lateral_acc: Lane,
    /// The car left the plant's validity envelope: the episode terminates.
    pub terminated: [bool; LANES],
}

/// The actuator limits of a block's lanes (each car's own when randomized).
#[derive(Debug, Clone, Copy)]
pub(crate) struct LaneLimits {
    /// Travel limit, m.
    pub travel: Lane,
    /// Speed limit, m/s (`None`: unlimited).
    pub speed: [Option<f64>; LANES],
}

/// A plant of one block of [`LANES`] cars. The batch stores the block's state x, lane-wise
/// (`[Lane; NX]`), and hands it to the plant; a plant may keep more state of its own.
pub(crate) trait BlockPlant: std::fmt::Debug + Send + Sync {
    /// One sample for every lane not in `skip`, from the state `x` and `ext` = [u, w_k,
    /// w_{k+1}]: writes
    /// the next state, its outputs y and its report. Skipped lanes (being reset,
    /// or padding) may hold anything afterwards.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        x: &[Lane; NX],
        ext: &[Lane; NEXT],
        skip: &[bool; LANES],
        limits: &LaneLimits,
        dt: f64,
        next: &mut [Lane; NX],
        y: &mut [Lane; NY],
        report: &mut BlockReport,
    );

    /// Lane `lane` runs `model` from now on (a randomized car's draw), with its own
    /// actuator dead time when drawn.
    fn set_lane(&mut self, lane: usize, model: &CarModel, delay: Option<f64>) -> Result<()>;

    /// Puts lane `lane` at rest on road heights `w` (u = 0) and writes its state into `xb`;
    /// `seed` seeds what the plant draws (the IMU noise).
    fn reset_lane(
        &mut self,
        lane: usize,
        model: &CarModel,
        w: &[f64; NW],
        seed: u64,
        xb: &mut [Lane; NX],
    );

    /// The outputs y of lane `lane` in state `xb`.
    fn output_lane(&self, lane: usize, model: &CarModel, xb: &[Lane; NX]) -> [f64; NY];

    /// What lane `lane`'s IMU reads, [z, θ, φ, ż, θ̇, φ̇, z̈, θ̈, φ̈] (advances its noise stream).
    fn imu(&mut self, lane: usize, xb: &[Lane; NX], y: &[f64; NY]) -> [f64; 9];
}

/// The linear plant of a block: the nominal model shared by every car, or one coefficient
/// set per lane (a randomized batch).
#[derive(Debug, Clone)]
pub(crate) struct LinearBlock {
    nominal: Arc<CarModel>,
    lanes: Option<Box<LaneModel>>,
}

impl LinearBlock {
    /// A block of the nominal model; `randomized` gives every lane its own coefficients.
    pub(crate) fn new(nominal: Arc<CarModel>, randomized: bool) -> Self {
        Self {
            nominal,
            lanes: randomized.then(|| Box::new(LaneModel::new())),
        }
    }
}

impl BlockPlant for LinearBlock {
    #[inline]
    fn step(
        &mut self,
        x: &[Lane; NX],
        ext: &[Lane; NEXT],
        _skip: &[bool; LANES],
        limits: &LaneLimits,
        dt: f64,
        next: &mut [Lane; NX],
        y: &mut [Lane; NY],
        report: &mut BlockReport,
    ) {
        match self.lanes.as_deref() {
            Some(lm) => lm.update(x, ext, next),
            None => self.nominal.update(x, ext, next),
        }
        // Actuator limits act on the actuator state: the servo stops at its end stop or speed
        // limit. Lane-wise selects of the values the branches would compute: no limit is an
        // infinite one, which never acts.
        let vmax: Lane = std::array::from_fn(|l| limits.speed[l].unwrap_or(f64::INFINITY));
        let max_move: Lane = std::array::from_fn(|l| vmax[l] * dt);
        let mut sat_speed = [0u32; LANES];
        let mut sat_travel = [0u32; LANES];
        for j in 0..NU {
            let (pos_row, vel_row, prev_row) = (&next[UP + j], &next[UPD + j], &x[UP + j]);
            let mut pos_out = [0.0; LANES];
            let mut vel_out = [0.0; LANES];
            for l in 0..LANES {
                let (mut pos, mut vel) = (pos_row[l], vel_row[l]);
                // The servo cannot move faster than v_max: bound both the speed state and
                // the extension travelled over the sample.
                let (vm, mm, prev) = (vmax[l], max_move[l], prev_row[l]);
                let moved = pos - prev;
                let fast = moved > mm || moved < -mm || vel > vm || vel < -vm;
                let limited_pos = prev + clamp(moved, -mm, mm);
                let limited_vel = clamp(vel, -vm, vm);
                pos = if fast { limited_pos } else { pos };
                vel = if fast { limited_vel } else { vel };
                sat_speed[l] += u32::from(fast);
                let t = limits.travel[l];
                let out = pos > t || pos < -t;
                let clamped = clamp(pos, -t, t);
                pos = if out { clamped } else { pos };
                vel = if out && vel * pos > 0.0 { 0.0 } else { vel };
                sat_travel[l] += u32::from(out);
                pos_out[l] = pos;
                vel_out[l] = vel;
            }
            next[UP + j] = pos_out;
            next[UPD + j] = vel_out;
        }
        report.sat_speed = sat_speed;
        report.sat_travel = sat_travel;
        *y = match self.lanes.as_deref() {
            Some(lm) => lm.output(next),
            None => self.nominal.output(next),
        };
    }

    fn set_lane(&mut self, lane: usize, model: &CarModel, _delay: Option<f64>) -> Result<()> {
        if let Some(lm) = self.lanes.as_deref_mut() {
            lm.set_lane(lane, model);
        }
        Ok(())
    }

    fn reset_lane(
        &mut self,
        lane: usize,
        model: &CarModel,
        w: &[f64; NW],
        _seed: u64,
        xb: &mut [Lane; NX],
    ) {
        for (i, row) in model.equilibrium.iter().enumerate() {
            let mut v = 0.0;
            for j in 0..NW {
                v += row[j] * w[j];
            }
            xb[i][lane] = v;
        }
    }

    fn output_lane(&self, lane: usize, model: &CarModel, xb: &[Lane; NX]) -> [f64; NY] {
        model.output.lane(xb, lane)
    }

    fn imu(&mut self, lane: usize, xb: &[Lane; NX], y: &[f64; NY]) -> [f64; 9] {
        // The linear plant's IMU reads true values.
        [
            xb[Z][lane],
            xb[TH][lane],
            xb[PH][lane],
            xb[ZD][lane],
            xb[THD][lane],
            xb[PHD][lane],
            y[1],
            y[3],
            y[5],
        ]
    }
}

/// The nonlinear plant of a block: one [`NonlinearCar`] per car of the block.
#[derive(Debug, Clone)]
pub(crate) struct NonlinearBlock {
    /// The batch's nonlinear options; `base` and the dead time are replaced per car.
    options: NonlinearParams,
    dt: f64,
    cars: Vec<NonlinearCar>,
}

impl NonlinearBlock {
    /// `cars` cars (at most [`LANES`]) of `options` with the parameters `params`.
    pub(crate) fn new(
        options: &NonlinearParams,
        params: &VehicleParams,
        dt: f64,
        cars: usize,
    ) -> Result<Self> {
        let np = NonlinearParams {
            base: *params,
            ..*options
        };
        let car = NonlinearCar::new(&np, dt)?;
        Ok(Self {
            options: *options,
            dt,
            cars: vec![car; cars.min(LANES)],
        })
    }

    /// Heap bytes of one car of `options` with `params`, its own size included.
    pub(crate) fn bytes_per_car(prototype: &NonlinearCar) -> usize {
        std::mem::size_of::<NonlinearCar>() + prototype.heap_bytes()
    }
}

impl BlockPlant for NonlinearBlock {
    fn step(
        &mut self,
        _x: &[Lane; NX],
        ext: &[Lane; NEXT],
        skip: &[bool; LANES],
        _limits: &LaneLimits,
        _dt: f64,
        next: &mut [Lane; NX],
        y: &mut [Lane; NY],
        report: &mut BlockReport,
    ) {
        // The nonlinear car enforces its own actuator limits inside its step.
        for (l, nl) in self.cars.iter_mut().enumerate() {
            if skip[l] {
                continue;
            }
            let u = std::array::from_fn(|j| ext[EX_U + j][l]);
            let wk = std::array::from_fn(|j| ext[EX_WK + j][l]);
            let wk1 = std::array::from_fn(|j| ext[EX_WK1 + j][l]);
            let r = nl.step(u, wk, wk1);
            for (i, v) in nl.state().iter().enumerate() {
                next[i][l] = *v;
            }
            for (i, v) in nl.outputs().iter().enumerate() {
                y[i][l] = *v;
            }
            let count = |b: &[bool; 4]| b.iter().filter(|b| **b).count() as u32;
            report.sat_travel[l] = count(&r.travel_limited);
            report.sat_speed[l] = count(&r.speed_limited);
            report.lift_off[l] = count(&r.lift_off);
            report.end_stop[l] = count(&r.end_stop);
            report.lateral_acc[l] = r.lateral_acc;
            report.terminated[l] = r.left_envelope;
        }
    }

    fn set_lane(&mut self, lane: usize, model: &CarModel, delay: Option<f64>) -> Result<()> {
        let np = NonlinearParams {
            base: model.params,
            actuator_delay: delay.unwrap_or(self.options.actuator_delay),
            ..self.options
        };
        if let Some(nl) = self.cars.get_mut(lane) {
            if *nl.params() != np {
                *nl = NonlinearCar::new(&np, self.dt)?;
            }
        }
        Ok(())
    }

    fn reset_lane(
        &mut self,
        lane: usize,
        _model: &CarModel,
        w: &[f64; NW],
        seed: u64,
        xb: &mut [Lane; NX],
    ) {
        if let Some(nl) = self.cars.get_mut(lane) {
            nl.reset(*w, seed);
            for (i, v) in nl.state().iter().enumerate() {
                xb[i][lane] = *v;
            }
        }
    }

    fn output_lane(&self, lane: usize, model: &CarModel, xb: &[Lane; NX]) -> [f64; NY] {
        match self.cars.get(lane) {
            Some(nl) => nl.outputs(),
            None => model.output.lane(xb, lane),
        }
    }

    fn imu(&mut self, lane: usize, xb: &[Lane; NX], y: &[f64; NY]) -> [f64; 9] {
        // The nonlinear plant's IMU adds its noise and bias.
        match self.cars.get_mut(lane) {
            Some(nl) => nl.imu(),
            None => [
                xb[Z][lane],
                xb[TH][lane],
                xb[PH][lane],
                xb[ZD][lane],
                xb[THD][lane],
                xb[PHD][lane],
                y[1],
                y[3],
                y[5],
            ],
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// The block output over the nonzero entries gives the dense rows' bits, lane by lane,
    /// for states with zeros of both signs, tiny and large values.
    #[test]
    fn sparse_block_output_is_bit_identical_to_the_dense_rows() {
        let (model, _) = CarModel::new(&VehicleParams::default(), 0.01, RoadHold::Foh).unwrap();
        let out = &model.output;
        assert!(
            out.groups.iter().map(|g| g.len).sum::<usize>() < 2 * NX,
            "C is sparse"
        );
        let mut seed = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        for round in 0..200 {
            let xb: [Lane; NX] = std::array::from_fn(|_| {
                std::array::from_fn(|_| match next() % 8 {
                    0 => 0.0,
                    1 => -0.0,
                    2 => 1e-300 * ((next() % 1000) as f64 - 500.0),
                    _ => {
                        ((next() >> 11) as f64 / (1u64 << 53) as f64 - 0.5)
                            * 10f64.powi((round % 7) - 3)
                    }
                })
            });
            let y = out.lanes(&xb);
            for l in 0..LANES {
                let dense = out.lane(&xb, l);
                for i in 0..NY {
                    assert_eq!(
                        y[i][l].to_bits(),
                        dense[i].to_bits(),
                        "round {round} lane {l} row {i}"
                    );
                }
            }
        }
    }
}
