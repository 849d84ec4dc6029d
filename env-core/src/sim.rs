//! The batched simulator: N cars stepped in one call.
//!
//! Layout is structure-of-arrays in blocks of [`LANES`] cars: every state
//! variable of a block is a `[f64; LANES]`, so the sparse state update
//! vectorizes across cars. Blocks are independent and each car's arithmetic is
//! the same whatever block or thread it runs on, so results are bit-identical
//! for any batch size or thread count. A step allocates nothing.

use rayon::prelude::*;

use crate::discretize::{DiscreteModel, RoadHold};
use crate::error::{EnvError, Result};
use crate::model::{ContinuousModel, NU, NW, NX, NY, PH, PHD, TH, THD, UP, UPD, Z, ZD};
use crate::nonlinear::{NonlinearCar, NonlinearParams, NonlinearReport};
use crate::observation::{ObsLayout, ObsMode};
use crate::params::VehicleParams;
use crate::randomize::{ModelCache, Randomization};
use crate::reference::Reference;
use crate::reward::CostWeights;
use crate::rng::Rng;
use crate::road::RoadStream;
use crate::scenario::Scenario;
use std::sync::Arc;

/// Cars per SoA block.
pub const LANES: usize = 8;
type Lane = [f64; LANES];

/// Batches at least this large are split across threads.
pub const PARALLEL_THRESHOLD: usize = 256;

/// What happens when an episode ends inside a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AutoReset {
    /// No automatic reset (the single env).
    #[default]
    Disabled,
    /// Gymnasium 1.x: the step after the last one resets the car and ignores its action.
    NextStep,
    /// SB3: the last step resets at once; the final observation is kept in `terminal_obs`.
    SameStep,
}

/// Columns of the per-car statistics row written by every step.
pub mod stat {
    /// The reward `−(tracking + control)`.
    pub const REWARD: usize = 0;
    /// `eᵀQe`.
    pub const COST_TRACKING: usize = 1;
    /// `uᵀRu`.
    pub const COST_CONTROL: usize = 2;
    /// Outputs y (6).
    pub const Y: usize = 3;
    /// Reference y_d (6).
    pub const REFERENCE: usize = 9;
    /// Road under the four wheels (4).
    pub const ROAD: usize = 15;
    /// The applied actuator demand u in m (4).
    pub const U: usize = 19;
    /// Action entries clipped to [−1, 1] this step.
    pub const CLIPPED: usize = 23;
    /// Actuators held at their travel limit this step.
    pub const SAT_TRAVEL: usize = 24;
    /// Actuators held at their speed limit this step.
    pub const SAT_SPEED: usize = 25;
    /// The step index after this step (0 right after a reset).
    pub const STEP: usize = 26;
    /// Wheels off the ground this step (nonlinear plant).
    pub const LIFT_OFF: usize = 27;
    /// Suspensions on their end stops this step (nonlinear plant).
    pub const END_STOP: usize = 28;
    /// Lateral acceleration in the vehicle frame, m/s² (nonlinear plant; 0 for the linear one).
    pub const LATERAL_ACC: usize = 29;
    /// Row length.
    pub const N: usize = 30;
}

/// Bits of the per-car `done` byte.
pub mod done {
    /// The episode reached its duration.
    pub const TRUNCATED: u8 = 1;
    /// The episode failed (never set by the linear plant).
    pub const TERMINATED: u8 = 2;
    /// This step was a NEXT_STEP reset: its action was ignored.
    pub const RESET: u8 = 4;
}

/// Which plant the batch integrates.
// A config value built once per batch: its size does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Plant {
    /// The linear model of eqs. 1–10 (exact discretization).
    #[default]
    Linear,
    /// The large-angle model with a unilateral tyre, end stops, actuator limits,
    /// dead time and IMU noise ([`crate::nonlinear`]); `base` is replaced by each car's parameters.
    Nonlinear(NonlinearParams),
}

impl Plant {
    /// Parses `"linear"` or `"nonlinear"` (default nonlinear options).
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "linear" => Ok(Self::Linear),
            "nonlinear" => Ok(Self::Nonlinear(NonlinearParams::default())),
            _ => Err(EnvError::UnknownName {
                kind: "plant",
                name: name.into(),
                valid: "linear, nonlinear".into(),
            }),
        }
    }
}

/// Everything that defines a batch.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Vehicle parameters.
    pub params: VehicleParams,
    /// Sample time, s.
    pub dt: f64,
    /// How the plant holds the road between samples.
    pub road_hold: RoadHold,
    /// Road, reference and duration.
    pub scenario: Scenario,
    /// What the observation holds.
    pub obs_mode: ObsMode,
    /// H: previews cover k..k+H.
    pub preview_steps: usize,
    /// Divide the observation by its nominal scales.
    pub scaled: bool,
    /// Cost weights of the reward.
    pub weights: CostWeights,
    /// Episode-end behaviour.
    pub autoreset: AutoReset,
    /// Worker threads for large batches; `None` uses rayon's global pool, `Some(1)` is serial.
    pub threads: Option<usize>,
    /// Per-car parameters drawn at every reset (empty: every car has `params`).
    pub randomize: Randomization,
    /// The plant: linear (default) or nonlinear.
    pub plant: Plant,
    /// Largest memory the batch (with the caller's obs and stats buffers) may take, bytes.
    pub memory_limit: usize,
}

/// Default [`SimConfig::memory_limit`]: 16 GiB.
pub const DEFAULT_MEMORY_LIMIT: usize = 16 << 30;

/// Rows of the reference kept in a table; later steps are computed when they are needed,
/// so an episode of any length runs in constant memory.
pub const REFERENCE_TABLE_ROWS: usize = 1 << 18;

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            params: VehicleParams::default(),
            dt: 0.01,
            road_hold: RoadHold::Foh,
            scenario: Scenario {
                road: crate::road::Road::Flat,
                reference: Reference::Zero,
                duration: crate::scenario::DEFAULT_DURATION,
            },
            obs_mode: ObsMode::Full,
            preview_steps: 20,
            scaled: false,
            weights: CostWeights::default(),
            autoreset: AutoReset::Disabled,
            threads: None,
            randomize: Randomization::default(),
            plant: Plant::Linear,
            memory_limit: DEFAULT_MEMORY_LIMIT,
        }
    }
}

/// The reference of a batch: a table of its first rows, then computed on demand.
#[derive(Debug)]
struct ReferenceRows {
    reference: Reference,
    dt: f64,
    /// Rows 0..min(len, REFERENCE_TABLE_ROWS).
    table: Vec<[f64; NY]>,
    /// The table in f32, flat: the observation's preview is a slice copy.
    table32: Vec<f32>,
    /// Rows of the episode (steps + preview + 2); later steps hold the last one.
    len: usize,
}

impl ReferenceRows {
    fn new(reference: &Reference, dt: f64, len: usize) -> Result<Self> {
        let rows = len.min(REFERENCE_TABLE_ROWS);
        let mut table = Vec::new();
        let mut table32 = Vec::new();
        table
            .try_reserve_exact(rows)
            .and_then(|()| table32.try_reserve_exact(rows * NY))
            .map_err(|e| EnvError::MemoryLimit {
                what: format!("the reference table ({rows} rows): {e}"),
                estimate: (rows * NY * 12) as u64,
                limit: 0,
            })?;
        table.extend((0..rows).map(|k| reference.at(k, dt)));
        table32.extend(table.iter().flatten().map(|&v| v as f32));
        Ok(Self {
            reference: reference.clone(),
            dt,
            table,
            table32,
            len,
        })
    }

    /// Bytes held.
    fn bytes(&self) -> usize {
        self.table.len() * NY * 12
    }

    /// The window a car needs past the table (empty when the table covers the episode).
    fn window(&self, preview_steps: usize) -> RefWindow {
        let cap = if self.len > self.table.len() {
            (preview_steps + 2).next_power_of_two()
        } else {
            0
        };
        RefWindow {
            rows: vec![[0.0; NY]; cap],
            rows32: vec![[0.0; NY]; cap],
            start: 0,
            next: 0,
        }
    }

    /// y_d at step `k` (held at the last row after the episode), computed.
    #[inline]
    fn row(&self, k: usize) -> [f64; NY] {
        let k = k.min(self.len - 1);
        match self.table.get(k) {
            Some(r) => *r,
            None => self.reference.at(k, self.dt),
        }
    }

    /// y_d at step `k`, from the table or the car's window when it holds it.
    #[inline]
    fn row_in(&self, k: usize, w: &RefWindow) -> [f64; NY] {
        if k >= self.table.len() && k >= w.start && k < w.next {
            w.rows[k & (w.rows.len() - 1)]
        } else {
            self.row(k)
        }
    }

    /// Rows k..k + out.len()/NY into `out` (f32): a slice of the table, or past it the car's
    /// window, which computes one new row per step.
    #[inline]
    fn preview_into(&self, k: usize, out: &mut [f32], w: &mut RefWindow) {
        let rows = out.len() / NY;
        if k + rows <= self.table.len() {
            out.copy_from_slice(&self.table32[k * NY..(k + rows) * NY]);
            return;
        }
        let cap = w.rows.len();
        if cap < rows {
            // No window (cannot happen past the table): compute every row.
            for (i, o) in out.chunks_exact_mut(NY).enumerate() {
                let r = self.row(k + i);
                for j in 0..NY {
                    o[j] = r[j] as f32;
                }
            }
            return;
        }
        if k < w.start || k > w.next {
            (w.start, w.next) = (k, k);
        }
        while w.next < k + rows {
            let r = self.row(w.next);
            w.rows[w.next & (cap - 1)] = r;
            w.rows32[w.next & (cap - 1)] = r.map(|v| v as f32);
            w.next += 1;
        }
        w.start = w.start.max(w.next - cap);
        for (i, o) in out.chunks_exact_mut(NY).enumerate() {
            o.copy_from_slice(&w.rows32[(k + i) & (cap - 1)]);
        }
    }
}

/// One car's reference rows past the shared table: a ring over its preview window.
#[derive(Debug, Clone)]
struct RefWindow {
    rows: Vec<[f64; NY]>,
    rows32: Vec<[f32; NY]>,
    /// Rows start..next are held.
    start: usize,
    next: usize,
}

impl RefWindow {
    fn heap_bytes(&self) -> usize {
        self.rows.len() * NY * 12
    }
}

/// Input vector of the state update: [x, u, w_k, w_{k+1}].
const NIN: usize = NX + NU + 2 * NW;
const IN_U: usize = NX;
const IN_WK: usize = NX + NU;
const IN_WK1: usize = NX + NU + NW;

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
    fn apply(&self, inp: &[Lane; NIN], out: &mut [Lane; NX]) {
        apply_update(&self.body, &self.actuator, inp, out);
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

/// `out = [A_d | B_d | D_k | D_{k+1}]·inp` lane-wise: dense body rows, 2 × 3 actuator blocks.
/// One implementation for shared and per-car coefficients, so both give the same bits.
#[inline(always)]
fn apply_update<C>(
    body: &[[C; NIN]; UP],
    actuator: &[[[C; 3]; 2]; NU],
    inp: &[Lane; NIN],
    out: &mut [Lane; NX],
) where
    for<'a> &'a C: LaneCoef,
{
    for (o, row) in out.iter_mut().zip(body.iter()) {
        let mut acc = [0.0; LANES];
        for (c, src) in row.iter().zip(inp.iter()) {
            for l in 0..LANES {
                acc[l] = c.at(l).mul_add(src[l], acc[l]);
            }
        }
        *o = acc;
    }
    for (c, m) in actuator.iter().enumerate() {
        let (pos, vel, dem) = (&inp[UP + c], &inp[UPD + c], &inp[IN_U + c]);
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

/// `y = C·x` lane-wise, for shared or per-car coefficients.
#[inline(always)]
fn apply_output<C>(c: &[[C; NX]; NY], xb: &[Lane; NX]) -> [Lane; NY]
where
    for<'a> &'a C: LaneCoef,
{
    let mut y = [[0.0; LANES]; NY];
    for (yi, row) in y.iter_mut().zip(c.iter()) {
        for (c, src) in row.iter().zip(xb.iter()) {
            for l in 0..LANES {
                yi[l] = c.at(l).mul_add(src[l], yi[l]);
            }
        }
    }
    y
}

/// y = C·x, dense, with the same fused arithmetic for one lane or all.
#[derive(Debug, Clone)]
struct OutputMatrix {
    c: [[f64; NX]; NY],
}

impl OutputMatrix {
    #[inline]
    fn lanes(&self, xb: &[Lane; NX]) -> [Lane; NY] {
        apply_output(&self.c, xb)
    }

    fn lane(&self, xb: &[Lane; NX], lane: usize) -> [f64; NY] {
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
struct CarModel {
    params: VehicleParams,
    update: UpdateMatrix,
    output: OutputMatrix,
    /// Static equilibrium x = E·w for a level road under each wheel.
    equilibrium: [[f64; NW]; NX],
}

impl CarModel {
    fn new(params: &VehicleParams, dt: f64, hold: RoadHold) -> Result<(Self, DiscreteModel)> {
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
                output: OutputMatrix { c },
                equilibrium,
            },
            model,
        ))
    }
}

/// The coefficients of a block's cars, one value per lane: a randomized batch.
#[derive(Debug, Clone)]
struct LaneModel {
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
    fn update(&self, inp: &[Lane; NIN], out: &mut [Lane; NX]);
    fn output(&self, x: &[Lane; NX]) -> [Lane; NY];
}

impl Coefs for CarModel {
    #[inline]
    fn update(&self, inp: &[Lane; NIN], out: &mut [Lane; NX]) {
        self.update.apply(inp, out);
    }

    #[inline]
    fn output(&self, x: &[Lane; NX]) -> [Lane; NY] {
        self.output.lanes(x)
    }
}

impl Coefs for LaneModel {
    #[inline]
    fn update(&self, inp: &[Lane; NIN], out: &mut [Lane; NX]) {
        apply_update(&self.body, &self.actuator, inp, out);
    }

    #[inline]
    fn output(&self, x: &[Lane; NX]) -> [Lane; NY] {
        apply_output(&self.output, x)
    }
}

/// Precomputed, read-only data shared by all blocks.
#[derive(Debug)]
struct Kernel {
    nominal: Arc<CarModel>,
    cache: ModelCache<CarModel>,
    reference: ReferenceRows,
    steps: usize,
    inv_scale: Vec<f32>,
}

#[derive(Debug, Clone)]
struct Car {
    /// This car's plant (the nominal one unless randomized).
    model: Arc<CarModel>,
    /// The nonlinear plant's state, when the batch runs it.
    nonlinear: Option<Box<NonlinearCar>>,
    road: RoadStream,
    /// Reference rows past the shared table.
    refs: RefWindow,
    /// Draws the seeds of automatic resets.
    rng: Rng,
    k: usize,
    ready: bool,
    pending_reset: bool,
}

/// N cars of one scenario, stepped together.
#[derive(Debug)]
pub struct BatchSim {
    cfg: SimConfig,
    layout: ObsLayout,
    model: DiscreteModel,
    kernel: Kernel,
    n: usize,
    state: Vec<[Lane; NX]>,
    /// Per-block lane coefficients of a randomized batch (`None`: the nominal plant).
    lanes: Vec<Option<Box<LaneModel>>>,
    cars: Vec<Car>,
    terminal_obs: Vec<f32>,
    pool: Option<rayon::ThreadPool>,
}

/// Output buffers of one step, row-major per car.
#[derive(Debug)]
pub struct StepOut<'a> {
    /// Observations, N × obs_dim.
    pub obs: &'a mut [f32],
    /// Statistics, N × [`stat::N`].
    pub stats: &'a mut [f64],
    /// Bit flags of [`done`], N.
    pub done: &'a mut [u8],
}

/// A vector of `len` copies of `value`, or an error instead of an allocation failure.
fn try_vec<T: Clone>(what: &str, value: T, len: usize) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(len)
        .map_err(|e| EnvError::MemoryLimit {
            what: format!("{what} ({len} entries): {e}"),
            estimate: (len as u64).saturating_mul(std::mem::size_of::<T>() as u64),
            limit: 0,
        })?;
    v.resize(len, value);
    Ok(v)
}

/// Bytes a batch of `n` cars takes, with the caller's obs (f32), stats (f64) and done buffers.
fn memory_estimate(cfg: &SimConfig, n: usize, dim: usize, car: &Car, shared: usize) -> u128 {
    let mut per_car = std::mem::size_of::<Car>() + car.road.heap_bytes() + car.refs.heap_bytes();
    if let Some(nl) = &car.nonlinear {
        per_car += std::mem::size_of::<NonlinearCar>() + nl.heap_bytes();
    }
    // terminal_obs here, the obs buffer of the caller and the copy Gymnasium returns.
    per_car += 3 * dim * std::mem::size_of::<f32>() + stat::N * 8 + 1;
    let mut per_block = std::mem::size_of::<[Lane; NX]>() + std::mem::size_of::<usize>();
    if !cfg.randomize.is_empty() {
        per_block += std::mem::size_of::<LaneModel>() + std::mem::size_of::<[[Lane; NIN]; UP]>();
    }
    n as u128 * per_car as u128 + n.div_ceil(LANES) as u128 * per_block as u128 + shared as u128
}

fn shape_err(field: &'static str, expected: usize, got: usize) -> EnvError {
    EnvError::Shape {
        field,
        expected: format!("{expected} entries"),
        got: format!("{got}"),
    }
}

impl BatchSim {
    /// Builds a batch of `n` cars; each must be reset before its first step.
    pub fn new(cfg: SimConfig, n: usize) -> Result<Self> {
        if n == 0 {
            return Err(EnvError::invalid("num_envs", 0, "an integer >= 1"));
        }
        cfg.params.validate()?;
        cfg.scenario.validate()?;
        cfg.weights.validate()?;
        if cfg.threads == Some(0) {
            return Err(EnvError::invalid(
                "threads",
                0,
                "an integer >= 1, or None for all cores",
            ));
        }
        let layout = ObsLayout::new(cfg.obs_mode, cfg.preview_steps)?;
        cfg.randomize.validate(
            &cfg.params,
            cfg.dt,
            matches!(cfg.plant, Plant::Nonlinear(_)),
        )?;
        let (nominal, model) = CarModel::new(&cfg.params, cfg.dt, cfg.road_hold)?;
        let nominal = Arc::new(nominal);
        let steps = (cfg.scenario.duration / cfg.dt).round() as usize;
        if steps == 0 {
            return Err(EnvError::invalid(
                "duration",
                cfg.scenario.duration,
                format!(">= dt = {}", cfg.dt),
            ));
        }
        let reference = ReferenceRows::new(
            &cfg.scenario.reference,
            cfg.dt,
            steps.saturating_add(cfg.preview_steps + 2),
        )?;
        let inv_scale = layout
            .scales()
            .iter()
            .map(|s| if cfg.scaled { (1.0 / s) as f32 } else { 1.0 })
            .collect();
        let dx = cfg.params.speed * cfg.dt;
        let road = RoadStream::new(
            &cfg.scenario.road,
            dx,
            cfg.params.wheelbase(),
            cfg.preview_steps,
            0,
        )?;
        let nonlinear = match &cfg.plant {
            Plant::Linear => None,
            Plant::Nonlinear(np) => {
                let np = NonlinearParams {
                    base: cfg.params,
                    ..*np
                };
                np.validate(cfg.dt)?;
                Some(Box::new(NonlinearCar::new(&np, cfg.dt)?))
            }
        };
        let car = Car {
            model: Arc::clone(&nominal),
            nonlinear,
            road,
            refs: reference.window(cfg.preview_steps),
            rng: Rng::new(0),
            k: 0,
            ready: false,
            pending_reset: false,
        };
        let pool = match cfg.threads {
            Some(t) if t > 1 => Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(t)
                    .build()
                    .map_err(|e| EnvError::Numerical {
                        what: "thread pool",
                        detail: e.to_string(),
                    })?,
            ),
            _ => None,
        };
        let blocks = n.div_ceil(LANES);
        let estimate = memory_estimate(&cfg, n, layout.dim, &car, reference.bytes());
        if estimate > cfg.memory_limit as u128 {
            return Err(EnvError::MemoryLimit {
                what: format!(
                    "num_envs = {n} cars of {} bytes each (obs_dim = {}, preview_steps = {})",
                    estimate / n as u128,
                    layout.dim,
                    cfg.preview_steps
                ),
                estimate: u64::try_from(estimate).unwrap_or(u64::MAX),
                limit: cfg.memory_limit as u64,
            });
        }
        let randomized = !cfg.randomize.is_empty();
        let mut lanes = try_vec("lane models", None, blocks)?;
        if randomized {
            lanes
                .iter_mut()
                .for_each(|l| *l = Some(Box::new(LaneModel::new())));
        }
        Ok(Self {
            model,
            kernel: Kernel {
                nominal,
                cache: ModelCache::new(4096),
                reference,
                steps,
                inv_scale,
            },
            n,
            state: try_vec("states", [[0.0; LANES]; NX], blocks)?,
            lanes,
            cars: try_vec("cars", car, n)?,
            terminal_obs: try_vec("terminal observations", 0.0, n * layout.dim)?,
            layout,
            pool,
            cfg,
        })
    }

    /// Number of cars.
    pub fn num_cars(&self) -> usize {
        self.n
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// The observation layout.
    pub fn layout(&self) -> &ObsLayout {
        &self.layout
    }

    /// The discrete model the plant steps.
    pub fn model(&self) -> &DiscreteModel {
        &self.model
    }

    /// Steps per episode.
    pub fn episode_steps(&self) -> usize {
        self.kernel.steps
    }

    /// The final observations of the cars that ended in the last SAME_STEP step, N × obs_dim.
    pub fn terminal_obs(&self) -> &[f32] {
        &self.terminal_obs
    }

    /// The state of car `i`.
    pub fn state(&self, i: usize) -> Result<[f64; NX]> {
        if i >= self.n {
            return Err(EnvError::invalid("car", i, format!("0..{}", self.n)));
        }
        let (b, l) = (i / LANES, i % LANES);
        let mut x = [0.0; NX];
        for (j, xj) in x.iter_mut().enumerate() {
            *xj = self.state[b][j][l];
        }
        Ok(x)
    }

    /// The parameters car `i` runs with this episode (drawn at its last reset when randomized).
    pub fn car_params(&self, i: usize) -> Result<VehicleParams> {
        self.cars
            .get(i)
            .map(|c| c.model.params)
            .ok_or_else(|| EnvError::invalid("car", i, format!("0..{}", self.n)))
    }

    /// The current step index of car `i`.
    pub fn step_index(&self, i: usize) -> Result<usize> {
        self.cars
            .get(i)
            .map(|c| c.k)
            .ok_or_else(|| EnvError::invalid("car", i, format!("0..{}", self.n)))
    }

    /// Resets every car, car i with `seeds[i]`, and writes the first observations.
    pub fn reset(&mut self, seeds: &[u64], obs: &mut [f32]) -> Result<()> {
        if seeds.len() != self.n {
            return Err(shape_err("seeds", self.n, seeds.len()));
        }
        let dim = self.layout.dim;
        if obs.len() != self.n * dim {
            return Err(shape_err("obs", self.n * dim, obs.len()));
        }
        for (i, &seed) in seeds.iter().enumerate() {
            self.reset_one(i, seed, &mut obs[i * dim..(i + 1) * dim])?;
        }
        Ok(())
    }

    /// Resets car `i` with `seed` and writes its observation into `obs` (length obs_dim).
    pub fn reset_one(&mut self, i: usize, seed: u64, obs: &mut [f32]) -> Result<()> {
        if i >= self.n {
            return Err(EnvError::invalid("car", i, format!("0..{}", self.n)));
        }
        if obs.len() != self.layout.dim {
            return Err(shape_err("obs", self.layout.dim, obs.len()));
        }
        let (b, l) = (i / LANES, i % LANES);
        let ctx = Ctx {
            k: &self.kernel,
            cfg: &self.cfg,
            layout: &self.layout,
        };
        reset_car(
            &ctx,
            &mut self.cars[i],
            &mut self.state[b],
            self.lanes[b].as_deref_mut(),
            l,
            seed,
        )?;
        let y = self.cars[i].model.output.lane(&self.state[b], l);
        write_obs(&ctx, &self.state[b], l, &y, &mut self.cars[i], obs);
        Ok(())
    }

    /// Resets car `i` with the next seed of its own stream (as an automatic reset would).
    pub fn reset_next(&mut self, i: usize, obs: &mut [f32]) -> Result<()> {
        let seed = self
            .cars
            .get_mut(i)
            .map(|c| c.rng.next_u64())
            .ok_or_else(|| EnvError::invalid("car", i, format!("0..{}", self.n)))?;
        self.reset_one(i, seed, obs)
    }

    /// Steps every car with `actions` (N × 4, in [−1, 1]) and writes the outputs.
    ///
    /// Inputs are checked before any state changes, so a rejected call loses nothing.
    pub fn step<T: Copy + Into<f64> + Sync>(
        &mut self,
        actions: &[T],
        out: StepOut<'_>,
    ) -> Result<()> {
        let (n, dim) = (self.n, self.layout.dim);
        if actions.len() != n * NU {
            return Err(EnvError::Shape {
                field: "action",
                expected: format!("({n}, {NU})"),
                got: format!("{} entries", actions.len()),
            });
        }
        if out.obs.len() != n * dim {
            return Err(shape_err("obs", n * dim, out.obs.len()));
        }
        if out.stats.len() != n * stat::N {
            return Err(shape_err("stats", n * stat::N, out.stats.len()));
        }
        if out.done.len() != n {
            return Err(shape_err("done", n, out.done.len()));
        }
        if let Some(idx) = actions.iter().position(|a| !(*a).into().is_finite()) {
            return Err(EnvError::NonFiniteAction {
                car: idx / NU,
                actuator: idx % NU,
                value: actions[idx].into(),
            });
        }
        if self.cars.iter().any(|c| !c.ready) {
            return Err(EnvError::NotReset);
        }
        let ctx = Ctx {
            k: &self.kernel,
            cfg: &self.cfg,
            layout: &self.layout,
        };
        let work = |((((((xb, lm), cars), acts), obs), stats), (done, term)): BlockArgs<'_, T>| {
            step_block(&ctx, xb, lm, cars, acts, obs, stats, done, term)
        };
        let parallel = n >= PARALLEL_THRESHOLD && self.cfg.threads != Some(1);
        let results: Result<()> = if parallel {
            let mut run = || {
                self.state
                    .par_iter_mut()
                    .zip(self.lanes.par_iter_mut())
                    .zip(self.cars.par_chunks_mut(LANES))
                    .zip(actions.par_chunks(LANES * NU))
                    .zip(out.obs.par_chunks_mut(LANES * dim))
                    .zip(out.stats.par_chunks_mut(LANES * stat::N))
                    .zip(
                        out.done
                            .par_chunks_mut(LANES)
                            .zip(self.terminal_obs.par_chunks_mut(LANES * dim)),
                    )
                    .try_for_each(work)
            };
            match &self.pool {
                Some(pool) => pool.install(run),
                None => run(),
            }
        } else {
            self.state
                .iter_mut()
                .zip(self.lanes.iter_mut())
                .zip(self.cars.chunks_mut(LANES))
                .zip(actions.chunks(LANES * NU))
                .zip(out.obs.chunks_mut(LANES * dim))
                .zip(out.stats.chunks_mut(LANES * stat::N))
                .zip(
                    out.done
                        .chunks_mut(LANES)
                        .zip(self.terminal_obs.chunks_mut(LANES * dim)),
                )
                .try_for_each(work)
        };
        results
    }
}

type BlockArgs<'a, T> = (
    (
        (
            (
                (
                    (&'a mut [Lane; NX], &'a mut Option<Box<LaneModel>>),
                    &'a mut [Car],
                ),
                &'a [T],
            ),
            &'a mut [f32],
        ),
        &'a mut [f64],
    ),
    (&'a mut [u8], &'a mut [f32]),
);

/// Shared read-only context of a step.
struct Ctx<'a> {
    k: &'a Kernel,
    cfg: &'a SimConfig,
    layout: &'a ObsLayout,
}

fn reset_car(
    ctx: &Ctx<'_>,
    car: &mut Car,
    xb: &mut [Lane; NX],
    lane_model: Option<&mut LaneModel>,
    lane: usize,
    seed: u64,
) -> Result<()> {
    car.rng = Rng::new(seed);
    if !ctx.cfg.randomize.is_empty() {
        let draw = ctx.cfg.randomize.sample(&ctx.cfg.params, seed)?;
        let (p, delay) = (draw.params, draw.actuator_delay);
        let model = ctx.k.cache.get_or_build(&p, || {
            CarModel::new(&p, ctx.cfg.dt, ctx.cfg.road_hold).map(|(m, _)| m)
        })?;
        let old = &car.model.params;
        if p.speed != old.speed || p.wheelbase() != old.wheelbase() {
            // Speed and wheelbase set the road sampling and the rear delay.
            car.road = RoadStream::new(
                &ctx.cfg.scenario.road,
                p.speed * ctx.cfg.dt,
                p.wheelbase(),
                ctx.cfg.preview_steps,
                0,
            )?;
        }
        car.road.set_scale(draw.road_scale.unwrap_or(1.0));
        if let Some(lm) = lane_model {
            lm.set_lane(lane, &model);
        }
        if let (Plant::Nonlinear(np), Some(nl)) = (&ctx.cfg.plant, car.nonlinear.as_mut()) {
            let np = NonlinearParams {
                base: p,
                actuator_delay: delay.unwrap_or(np.actuator_delay),
                ..*np
            };
            if *nl.params() != np {
                **nl = NonlinearCar::new(&np, ctx.cfg.dt)?;
            }
        }
        car.model = model;
    }
    car.road
        .reset(&ctx.cfg.scenario.road, Rng::derive(seed, 0).next_u64())?;
    car.k = 0;
    car.ready = true;
    car.pending_reset = false;
    let w = car.road.contact(0);
    if let Some(nl) = car.nonlinear.as_mut() {
        nl.reset(w, Rng::derive(seed, 4).next_u64());
        for (i, v) in nl.state().iter().enumerate() {
            xb[i][lane] = *v;
        }
        return Ok(());
    }
    for (i, row) in car.model.equilibrium.iter().enumerate() {
        let mut v = 0.0;
        for j in 0..NW {
            v += row[j] * w[j];
        }
        xb[i][lane] = v;
    }
    Ok(())
}

fn write_obs(
    ctx: &Ctx<'_>,
    xb: &[Lane; NX],
    lane: usize,
    y: &[f64; NY],
    car: &mut Car,
    obs: &mut [f32],
) {
    let h = ctx.layout.preview_steps;
    let mut at = match ctx.layout.mode {
        ObsMode::Full => {
            for j in 0..NX {
                obs[j] = xb[j][lane] as f32;
            }
            NX
        }
        ObsMode::Sensor => {
            // The nonlinear plant's IMU adds its noise and bias; the linear one reads true values.
            let sensors = match car.nonlinear.as_mut() {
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
            };
            for (o, v) in obs.iter_mut().zip(sensors) {
                *o = v as f32;
            }
            let at = sensors.len();
            for j in 0..NU {
                obs[at + j] = xb[UP + j][lane] as f32;
                obs[at + NU + j] = xb[UPD + j][lane] as f32;
            }
            at + 2 * NU
        }
    };
    ctx.k
        .reference
        .preview_into(car.k, &mut obs[at..at + (h + 1) * NY], &mut car.refs);
    at += (h + 1) * NY;
    if ctx.layout.mode == ObsMode::Full {
        car.road
            .preview_into(car.k, &mut obs[at..at + (h + 1) * NW]);
    }
    if ctx.cfg.scaled {
        for (o, s) in obs.iter_mut().zip(&ctx.k.inv_scale) {
            *o *= s;
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn step_block<T: Copy + Into<f64>>(
    ctx: &Ctx<'_>,
    xb: &mut [Lane; NX],
    lane_model: &mut Option<Box<LaneModel>>,
    cars: &mut [Car],
    acts: &[T],
    obs: &mut [f32],
    stats: &mut [f64],
    done: &mut [u8],
    term: &mut [f32],
) -> Result<()> {
    let dim = ctx.layout.dim;
    let dt = ctx.cfg.dt;
    let mut inp = [[0.0; LANES]; NIN];
    let mut clipped = [0u32; LANES];
    let mut skip = [false; LANES];
    let mut travel = [ctx.k.nominal.params.travel_limit; LANES];
    let mut vmax = [ctx.k.nominal.params.speed_limit; LANES];
    inp[..NX].copy_from_slice(xb);
    for (l, car) in cars.iter().enumerate() {
        if car.pending_reset {
            skip[l] = true;
            continue;
        }
        travel[l] = car.model.params.travel_limit;
        vmax[l] = car.model.params.speed_limit;
        for j in 0..NU {
            let a: f64 = acts[l * NU + j].into();
            if !(-1.0..=1.0).contains(&a) {
                clipped[l] += 1;
            }
            inp[IN_U + j][l] = a.clamp(-1.0, 1.0) * travel[l];
        }
        let wk = car.road.contact(car.k);
        let wk1 = car.road.contact(car.k + 1);
        for j in 0..NW {
            inp[IN_WK + j][l] = wk[j];
            inp[IN_WK1 + j][l] = wk1[j];
        }
    }
    let mut next = [[0.0; LANES]; NX];
    let mut nl_report = [NonlinearReport::default(); LANES];
    let nonlinear = matches!(ctx.cfg.plant, Plant::Nonlinear(_));
    if nonlinear {
        for (l, car) in cars.iter_mut().enumerate() {
            if let (false, Some(nl)) = (skip[l], car.nonlinear.as_mut()) {
                let u = std::array::from_fn(|j| inp[IN_U + j][l]);
                let wk = std::array::from_fn(|j| inp[IN_WK + j][l]);
                let wk1 = std::array::from_fn(|j| inp[IN_WK1 + j][l]);
                nl_report[l] = nl.step(u, wk, wk1);
                for (i, v) in nl.state().iter().enumerate() {
                    next[i][l] = *v;
                }
            }
        }
    } else {
        match lane_model.as_deref() {
            Some(lm) => lm.update(&inp, &mut next),
            None => ctx.k.nominal.update(&inp, &mut next),
        }
    }
    // Actuator limits act on the actuator state: the servo stops at its end stop or speed limit.
    let mut sat_travel = [0u32; LANES];
    let mut sat_speed = [0u32; LANES];
    // The nonlinear plant enforces its own actuator limits inside the step.
    for j in (0..NU).filter(|_| !nonlinear) {
        for l in 0..LANES {
            let (mut pos, mut vel) = (next[UP + j][l], next[UPD + j][l]);
            if let Some(vmax) = vmax[l] {
                // The servo cannot move faster than v_max: bound both the speed state and
                // the extension travelled over the sample.
                let max_move = vmax * dt;
                let prev = inp[UP + j][l];
                let moved = pos - prev;
                if moved > max_move || moved < -max_move || vel > vmax || vel < -vmax {
                    pos = prev + moved.clamp(-max_move, max_move);
                    vel = vel.clamp(-vmax, vmax);
                    sat_speed[l] += 1;
                }
            }
            let t = travel[l];
            if pos > t || pos < -t {
                pos = pos.clamp(-t, t);
                if vel * pos > 0.0 {
                    vel = 0.0;
                }
                sat_travel[l] += 1;
            }
            next[UP + j][l] = pos;
            next[UPD + j][l] = vel;
        }
    }
    let mut y_all = match lane_model.as_deref() {
        Some(lm) => lm.output(&next),
        None => ctx.k.nominal.output(&next),
    };
    if nonlinear {
        for (l, car) in cars.iter().enumerate() {
            if let (false, Some(nl)) = (skip[l], car.nonlinear.as_ref()) {
                for (i, v) in nl.outputs().iter().enumerate() {
                    y_all[i][l] = *v;
                }
                let r = &nl_report[l];
                sat_travel[l] = r.actuator_limited.iter().filter(|b| **b).count() as u32;
            }
        }
    }
    // Lanes being reset are overwritten below; padding lanes stay at zero.
    *xb = next;
    for (l, car) in cars.iter_mut().enumerate() {
        let row = &mut stats[l * stat::N..(l + 1) * stat::N];
        let obs_row = &mut obs[l * dim..(l + 1) * dim];
        if skip[l] {
            let seed = car.rng.next_u64();
            reset_car(ctx, car, xb, lane_model.as_deref_mut(), l, seed)?;
            let y = car.model.output.lane(xb, l);
            write_obs(ctx, xb, l, &y, car, obs_row);
            row.iter_mut().for_each(|v| *v = 0.0);
            fill_signals(row, &y, &ctx.k.reference.row(0), &car.road.contact(0));
            done[l] = done::RESET;
            continue;
        }
        car.k += 1;
        car.road.advance_to(car.k);
        let y: [f64; NY] = std::array::from_fn(|i| y_all[i][l]);
        let y_ref = &ctx.k.reference.row_in(car.k, &car.refs);
        let mut u = [0.0; NU];
        for j in 0..NU {
            u[j] = inp[IN_U + j][l];
        }
        let (tracking, control) = ctx.cfg.weights.terms(y_ref, &y, &u);
        row[stat::REWARD] = -(tracking + control);
        row[stat::COST_TRACKING] = tracking;
        row[stat::COST_CONTROL] = control;
        let w_now: [f64; NW] = std::array::from_fn(|j| inp[IN_WK1 + j][l]);
        fill_signals(row, &y, y_ref, &w_now);
        row[stat::U..stat::U + NU].copy_from_slice(&u);
        row[stat::CLIPPED] = f64::from(clipped[l]);
        row[stat::SAT_TRAVEL] = f64::from(sat_travel[l]);
        row[stat::SAT_SPEED] = f64::from(sat_speed[l]);
        row[stat::STEP] = car.k as f64;
        let r = &nl_report[l];
        row[stat::LIFT_OFF] = r.lift_off.iter().filter(|b| **b).count() as f64;
        row[stat::END_STOP] = r.end_stop.iter().filter(|b| **b).count() as f64;
        row[stat::LATERAL_ACC] = r.lateral_acc;
        write_obs(ctx, xb, l, &y, car, obs_row);
        let truncated = car.k >= ctx.k.steps;
        done[l] = if truncated { done::TRUNCATED } else { 0 };
        if truncated {
            match ctx.cfg.autoreset {
                AutoReset::Disabled => {}
                AutoReset::NextStep => car.pending_reset = true,
                AutoReset::SameStep => {
                    term[l * dim..(l + 1) * dim].copy_from_slice(obs_row);
                    let seed = car.rng.next_u64();
                    reset_car(ctx, car, xb, lane_model.as_deref_mut(), l, seed)?;
                    let y0 = car.model.output.lane(xb, l);
                    write_obs(ctx, xb, l, &y0, car, obs_row);
                }
            }
        }
    }
    Ok(())
}

fn fill_signals(row: &mut [f64], y: &[f64; NY], y_ref: &[f64; NY], w: &[f64; NW]) {
    row[stat::Y..stat::Y + NY].copy_from_slice(y);
    row[stat::REFERENCE..stat::REFERENCE + NY].copy_from_slice(y_ref);
    row[stat::ROAD..stat::ROAD + NW].copy_from_slice(w);
}
