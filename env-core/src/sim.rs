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
use crate::model::{NU, NW, NX, NY, UP};
use crate::nonlinear::{NonlinearCar, NonlinearParams};
use crate::observation::{ObsLayout, ObsMode};
use crate::params::VehicleParams;
use crate::plant::{
    BlockPlant, CarModel, LaneLimits, LaneModel, LinearBlock, NonlinearBlock, EX_U, EX_WK, EX_WK1,
    NEXT, NIN,
};
pub use crate::plant::{BlockReport, Lane, LANES};
use crate::randomize::{ModelCache, Randomization};
use crate::reference::Reference;
use crate::reward::CostWeights;
use crate::rng::Rng;
use crate::road::{ContactTable, RoadStream};
use crate::scenario::Scenario;
use std::sync::Arc;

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

/// Number of per-car count fields.
pub const N_COUNTS: usize = stat::END_STOP + 1 - stat::CLIPPED;

/// Columns of the per-car count fields, in order: `CLIPPED` to `END_STOP` (adjacent in the row).
pub const COUNT_COLUMNS: std::ops::Range<usize> = stat::CLIPPED..stat::CLIPPED + N_COUNTS;

/// A step's per-car fields in their own typed arrays (the vector env's reward and termination
/// masks), written by [`BatchSim::step_fields`] beside the statistics rows they repeat: block
/// by block while the rows are in cache (a pass over the rows after the step cost 8 µs of a
/// 110 µs step at N = 1024).
///
/// With fields, the rows' [`COUNT_COLUMNS`] hold the counts as `i64`, in their 8 bytes
/// ([`count_in_row`] reads one; NumPy reads the columns through an int64 view), so the vector
/// env's integer counts are views of its rows and no count is written twice (a separate
/// N × 6 int64 array cost 1.5 % of the step at N = 1024).
#[derive(Debug)]
pub struct StepFields<'a> {
    /// The reward column, N.
    pub reward: &'a mut [f64],
    /// [`done::TERMINATED`] set, N.
    pub terminated: &'a mut [bool],
    /// [`done::TRUNCATED`] set, N.
    pub truncated: &'a mut [bool],
}

/// A count of a row written by [`BatchSim::step_fields`] with fields (an `i64` in the f64's bytes).
pub fn count_in_row(v: f64) -> i64 {
    v.to_bits() as i64
}

/// A count as a row holds it: its value (`step`) or, with fields, its `i64` bytes.
#[inline]
fn count_cell(v: u64, as_int: bool) -> f64 {
    if as_int {
        f64::from_bits(v)
    } else {
        v as f64
    }
}

/// One block's part of [`StepFields`]: its reward chunk (empty when the caller asked for no
/// fields). The masks are the done bytes', set in one pass after the blocks.
struct BlockFields<'a> {
    reward: &'a mut [f64],
}

impl<'a> BlockFields<'a> {
    fn new(reward: &'a mut [f64]) -> Self {
        Self { reward }
    }

    fn none() -> Self {
        Self { reward: &mut [] }
    }

    /// The caller asked for fields (and so for integer counts in the rows).
    fn active(&self) -> bool {
        !self.reward.is_empty()
    }

    /// The block's rewards, as its statistics rows got them (0 for lanes being reset): one
    /// copy per block (a write per car, with its checks, cost ~0.5 % of the step).
    fn write(&mut self, reward: &Lane) {
        let n = self.reward.len();
        self.reward.copy_from_slice(&reward[..n]);
    }
}

/// The termination masks of `done` bytes, in one pass (per car in the blocks, with their
/// checks, they cost ~0.7 % of the step at N = 1024).
fn write_masks(done: &[u8], terminated: &mut [bool], truncated: &mut [bool]) {
    for ((term, trunc), flags) in terminated.iter_mut().zip(truncated.iter_mut()).zip(done) {
        *term = flags & done::TERMINATED != 0;
        *trunc = flags & done::TRUNCATED != 0;
    }
}

/// Bits of the per-car `done` byte.
pub mod done {
    /// The episode reached its duration.
    pub const TRUNCATED: u8 = 1;
    /// The car left its plant's validity envelope (the nonlinear plant: |θ| or |φ| beyond
    /// [`crate::nonlinear::MAX_ATTITUDE`], or a state that is not finite); never set by the
    /// linear plant. The episode ends like a truncated one (autoreset included).
    pub const TERMINATED: u8 = 2;
    /// This step was a NEXT_STEP reset: its action was ignored.
    pub const RESET: u8 = 4;
}

/// Which plant the batch integrates: it picks, once at construction, the
/// [`crate::plant`] implementation every block of the batch runs behind the plant trait.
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

/// Rows of a road's shared contact table ([`ContactTable`], any road but ISO): an episode
/// reads its first rows from it, later steps fill the car's own rings.
pub const ROAD_TABLE_ROWS: usize = 1 << 16;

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

    /// Rows k..k + rows as the table's slice (f32), when the table holds them.
    #[inline]
    fn table_preview(&self, k: usize, rows: usize) -> Option<&[f32]> {
        self.table32.get(k * NY..(k + rows) * NY)
    }

    /// Rows k..k + out.len()/NY into `out` (f32): a slice of the table, or past it the car's
    /// window, which computes one new row per step.
    #[inline]
    fn preview_into(&self, k: usize, out: &mut [f32], w: &mut RefWindow) {
        let rows = out.len() / NY;
        if let Some(t) = self.table_preview(k, rows) {
            crate::observation::copy_preview(out, t);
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

/// Precomputed, read-only data shared by all blocks.
#[derive(Debug)]
struct Kernel {
    nominal: Arc<CarModel>,
    cache: ModelCache<CarModel>,
    reference: ReferenceRows,
    /// The road's contact rows, shared by every car whose episode matches it.
    road_table: Option<Arc<ContactTable>>,
    steps: usize,
    inv_scale: Vec<f32>,
}

#[derive(Debug, Clone)]
struct Car {
    /// This car's model and parameters (the nominal ones unless randomized).
    model: Arc<CarModel>,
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
    state: Vec<BlockState>,
    /// The plant of each block, behind [`BlockPlant`]: the step has no branch on its kind.
    plants: Vec<Box<dyn BlockPlant>>,
    cars: Vec<Car>,
    /// Every car has been reset once (checked by the first step that finds them so).
    all_ready: bool,
    terminal_obs: Vec<f32>,
    pool: Option<rayon::ThreadPool>,
}

/// The action-independent signals of one car's episode ([`BatchSim::episode_signals`]).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeSignals {
    /// The car's parameters this episode (drawn at its reset when randomized).
    pub params: VehicleParams,
    /// The state after the reset, x(0).
    pub x0: [f64; NX],
    /// Road heights under the four wheels, w(0)..w(T): T + 1 rows for T steps.
    pub road: Vec<[f64; NW]>,
    /// The reference of each step's reward, y_d(1)..y_d(T): T rows.
    pub reference: Vec<[f64; NY]>,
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
fn memory_estimate(
    cfg: &SimConfig,
    n: usize,
    dim: usize,
    car: &Car,
    nonlinear: Option<&NonlinearCar>,
    shared: usize,
) -> u128 {
    let mut per_car = std::mem::size_of::<Car>() + car.road.heap_bytes() + car.refs.heap_bytes();
    if let Some(nl) = nonlinear {
        per_car += NonlinearBlock::bytes_per_car(nl);
    }
    // terminal_obs here, the obs buffer of the caller and the copy Gymnasium returns.
    per_car += 3 * dim * std::mem::size_of::<f32>() + stat::N * 8 + 1;
    let mut per_block = std::mem::size_of::<BlockState>()
        + std::mem::size_of::<Box<dyn BlockPlant>>()
        + std::mem::size_of::<LinearBlock>().max(std::mem::size_of::<NonlinearBlock>());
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
        let mut road = RoadStream::new(
            &cfg.scenario.road,
            dx,
            cfg.params.wheelbase(),
            cfg.preview_steps,
            0,
        )?;
        let road_table = road.contact_table(
            &cfg.scenario.road,
            steps
                .saturating_add(cfg.preview_steps + 2)
                .min(ROAD_TABLE_ROWS),
        )?;
        if let Some(t) = &road_table {
            road.attach_table(Arc::clone(t));
        }
        let nonlinear = match &cfg.plant {
            Plant::Linear => None,
            Plant::Nonlinear(np) => {
                let np = NonlinearParams {
                    base: cfg.params,
                    ..*np
                };
                np.validate(cfg.dt)?;
                Some(NonlinearCar::new(&np, cfg.dt)?)
            }
        };
        let car = Car {
            model: Arc::clone(&nominal),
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
        let estimate = memory_estimate(
            &cfg,
            n,
            layout.dim,
            &car,
            nonlinear.as_ref(),
            reference.bytes() + road_table.as_ref().map_or(0, |t| t.heap_bytes()),
        );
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
        let mut plants: Vec<Box<dyn BlockPlant>> = Vec::new();
        plants
            .try_reserve_exact(blocks)
            .map_err(|e| EnvError::MemoryLimit {
                what: format!("the plants of {blocks} blocks: {e}"),
                estimate: estimate as u64,
                limit: cfg.memory_limit as u64,
            })?;
        for b in 0..blocks {
            let lanes = (n - b * LANES).min(LANES);
            plants.push(match &cfg.plant {
                Plant::Linear => Box::new(LinearBlock::new(Arc::clone(&nominal), randomized)),
                Plant::Nonlinear(np) => {
                    Box::new(NonlinearBlock::new(np, &cfg.params, cfg.dt, lanes)?)
                }
            });
        }
        Ok(Self {
            model,
            kernel: Kernel {
                nominal,
                cache: ModelCache::new(4096),
                reference,
                road_table,
                steps,
                inv_scale,
            },
            n,
            state: try_vec("states", BlockState::default(), blocks)?,
            plants,
            cars: try_vec("cars", car, n)?,
            all_ready: false,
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
            *xj = self.state[b].x()[j][l];
        }
        Ok(x)
    }

    /// Everything of car `i`'s episode that does not depend on its actions, in f64, as the
    /// plant and the reward read it: the state after the reset, the road under the wheels
    /// at every step and the reference the reward compares with. The clairvoyant bound
    /// (`taps_agents::bound`) is computed from it.
    ///
    /// The car must have been reset and not stepped since (its episode is read from a copy of
    /// its road stream, from step 0 on); otherwise an [`EnvError::InvalidParameter`] names `car`.
    pub fn episode_signals(&self, i: usize) -> Result<EpisodeSignals> {
        let car = self
            .cars
            .get(i)
            .ok_or_else(|| EnvError::invalid("car", i, format!("0..{}", self.n)))?;
        if !car.ready || car.pending_reset || car.k != 0 {
            return Err(EnvError::invalid(
                "car",
                i,
                "a car reset and not stepped since (episode_signals reads the episode from step 0)",
            ));
        }
        let steps = self.kernel.steps;
        let mut road_rows = Vec::new();
        let mut reference = Vec::new();
        road_rows
            .try_reserve_exact(steps + 1)
            .and_then(|()| reference.try_reserve_exact(steps))
            .map_err(|e| EnvError::MemoryLimit {
                what: format!("the episode signals ({steps} steps): {e}"),
                estimate: (steps as u64).saturating_mul(((NW + NY) * 8) as u64),
                limit: 0,
            })?;
        // A copy of the stream, advanced as the steps would advance it: the same samples in
        // the same order, so the rows are the plant's own.
        let mut road = car.road.clone();
        for k in 0..=steps {
            road.advance_to(k);
            road_rows.push(road.contact(k));
        }
        // The reward of step k compares y(k+1) with y_d(k+1).
        reference.extend((1..=steps).map(|k| self.kernel.reference.row(k)));
        Ok(EpisodeSignals {
            params: car.model.params,
            x0: self.state(i)?,
            road: road_rows,
            reference,
        })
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
        let plant = self.plants[b].as_mut();
        let car = &mut self.cars[i];
        let xb = self.state[b].x_mut();
        reset_car(&ctx, car, xb, plant, l, seed)?;
        let y = plant.output_lane(l, &car.model, xb);
        write_obs(&ctx, xb, l, &y, car, plant, obs, None);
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
        self.step_fields(actions, out, None)
    }

    /// [`BatchSim::step`], and also the per-car fields of `fields` (when given) in their own
    /// arrays.
    pub fn step_fields<T: Copy + Into<f64> + Sync>(
        &mut self,
        actions: &[T],
        out: StepOut<'_>,
        fields: Option<StepFields<'_>>,
    ) -> Result<()> {
        let (n, dim) = (self.n, self.layout.dim);
        if let Some(f) = &fields {
            for (field, len, want) in [
                ("reward", f.reward.len(), n),
                ("terminated", f.terminated.len(), n),
                ("truncated", f.truncated.len(), n),
            ] {
                if len != want {
                    return Err(shape_err(field, want, len));
                }
            }
        }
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
        // A pass without early exit (it vectorizes), then the search only when it fails.
        let finite = actions
            .chunks(64)
            .all(|c| c.iter().fold(true, |ok, a| ok & (*a).into().is_finite()));
        if let Some(idx) = (!finite)
            .then(|| actions.iter().position(|a| !(*a).into().is_finite()))
            .flatten()
        {
            return Err(EnvError::NonFiniteAction {
                car: idx / NU,
                actuator: idx % NU,
                value: actions[idx].into(),
            });
        }
        if !self.all_ready {
            // A car is ready from its first reset on, so the pass over the cars runs until
            // one step finds them all reset.
            if self.cars.iter().any(|c| !c.ready) {
                return Err(EnvError::NotReset);
            }
            self.all_ready = true;
        }
        let ctx = Ctx {
            k: &self.kernel,
            cfg: &self.cfg,
            layout: &self.layout,
        };
        let work =
            |((((((xb, lm), cars), acts), obs), stats), ((done, term), fields)): BlockArgs<
                '_,
                T,
            >| { step_block(&ctx, xb, lm, cars, acts, obs, stats, done, term, fields) };
        let parallel = n >= PARALLEL_THRESHOLD && self.cfg.threads != Some(1);
        let blocks = self.state.len();
        let (rewards, masks) = match fields {
            Some(f) => (Some(f.reward), Some((f.terminated, f.truncated))),
            None => (None, None),
        };
        let results: Result<()> = if parallel {
            let fields = match rewards {
                Some(reward) => {
                    rayon::iter::Either::Left(reward.par_chunks_mut(LANES).map(BlockFields::new))
                }
                None => rayon::iter::Either::Right(
                    (0..blocks).into_par_iter().map(|_| BlockFields::none()),
                ),
            };
            let run = || {
                self.state
                    .par_iter_mut()
                    .zip(self.plants.par_iter_mut())
                    .zip(self.cars.par_chunks_mut(LANES))
                    .zip(actions.par_chunks(LANES * NU))
                    .zip(out.obs.par_chunks_mut(LANES * dim))
                    .zip(out.stats.par_chunks_mut(LANES * stat::N))
                    .zip(
                        out.done
                            .par_chunks_mut(LANES)
                            .zip(self.terminal_obs.par_chunks_mut(LANES * dim))
                            .zip(fields),
                    )
                    .try_for_each(work)
            };
            match &self.pool {
                Some(pool) => pool.install(run),
                None => run(),
            }
        } else {
            let fields = match rewards {
                Some(reward) => {
                    rayon::iter::Either::Left(reward.chunks_mut(LANES).map(BlockFields::new))
                }
                None => rayon::iter::Either::Right((0..blocks).map(|_| BlockFields::none())),
            };
            self.state
                .iter_mut()
                .zip(self.plants.iter_mut())
                .zip(self.cars.chunks_mut(LANES))
                .zip(actions.chunks(LANES * NU))
                .zip(out.obs.chunks_mut(LANES * dim))
                .zip(out.stats.chunks_mut(LANES * stat::N))
                .zip(
                    out.done
                        .chunks_mut(LANES)
                        .zip(self.terminal_obs.chunks_mut(LANES * dim))
                        .zip(fields),
                )
                .try_for_each(work)
        };
        results?;
        if let Some((terminated, truncated)) = masks {
            write_masks(out.done, terminated, truncated);
        }
        Ok(())
    }
}

type BlockArgs<'a, T> = (
    (
        (
            (
                (
                    (&'a mut BlockState, &'a mut Box<dyn BlockPlant>),
                    &'a mut [Car],
                ),
                &'a [T],
            ),
            &'a mut [f32],
        ),
        &'a mut [f64],
    ),
    ((&'a mut [u8], &'a mut [f32]), BlockFields<'a>),
);

/// A block's state, twice: the plant writes the next state into the other half, so a step
/// neither clears a buffer for it nor copies it back.
#[derive(Debug, Clone, Default)]
struct BlockState {
    halves: [[Lane; NX]; 2],
    /// The half that holds the current state (0 or 1).
    cur: usize,
}

impl BlockState {
    fn x(&self) -> &[Lane; NX] {
        &self.halves[self.cur & 1]
    }

    fn x_mut(&mut self) -> &mut [Lane; NX] {
        &mut self.halves[self.cur & 1]
    }

    /// (current, next).
    fn split(&mut self) -> (&[Lane; NX], &mut [Lane; NX]) {
        let [a, b] = &mut self.halves;
        if self.cur & 1 == 0 {
            (a, b)
        } else {
            (b, a)
        }
    }

    /// The next state becomes the current one.
    fn flip(&mut self) {
        self.cur ^= 1;
    }
}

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
    plant: &mut dyn BlockPlant,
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
            if let Some(t) = &ctx.k.road_table {
                // Used again whenever the car draws the nominal speed and wheelbase.
                car.road.attach_table(Arc::clone(t));
            }
        }
        car.road.set_scale(draw.road_scale.unwrap_or(1.0));
        plant.set_lane(lane, &model, delay)?;
        car.model = model;
    }
    car.road
        .reset(&ctx.cfg.scenario.road, Rng::derive(seed, 0).next_u64())?;
    car.k = 0;
    car.ready = true;
    car.pending_reset = false;
    let w = car.road.contact(0);
    plant.reset_lane(lane, &car.model, &w, Rng::derive(seed, 4).next_u64(), xb);
    Ok(())
}

/// The preview rows every car of a shared block reads at this step: slices of the batch's
/// tables, found once per block.
#[derive(Debug, Clone, Copy)]
struct SharedPreviews<'k> {
    reference: &'k [f32],
    /// The road table and its slice (full observation only).
    road: Option<(&'k Arc<ContactTable>, &'k [f32])>,
}

impl<'k> SharedPreviews<'k> {
    /// The block's previews from step `k` on, when the tables hold them.
    fn find(ctx: &Ctx<'k>, k: usize) -> Option<Self> {
        let rows = ctx.layout.preview_steps + 1;
        let reference = ctx.k.reference.table_preview(k, rows)?;
        let road = match ctx.layout.mode {
            ObsMode::Full => {
                let table = ctx.k.road_table.as_ref()?;
                Some((table, table.preview(k, rows)?))
            }
            ObsMode::Sensor => None,
        };
        Some(Self { reference, road })
    }
}

/// The observation of lane `lane`: its measured block, then its previews (the block's shared
/// ones when given), scaled.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn write_obs(
    ctx: &Ctx<'_>,
    xb: &[Lane; NX],
    lane: usize,
    y: &[f64; NY],
    car: &mut Car,
    plant: &mut dyn BlockPlant,
    obs: &mut [f32],
    shared: Option<&SharedPreviews<'_>>,
) {
    let at = write_measured(ctx, xb, lane, y, plant, obs);
    write_previews(ctx, car, &mut obs[at..], shared);
    scale_obs(ctx, obs, 0);
}

/// The measured block at the start of the observation (the state, or the sensors and
/// actuators), unscaled; returns its length, where the previews start.
#[inline(always)]
fn write_measured(
    ctx: &Ctx<'_>,
    xb: &[Lane; NX],
    lane: usize,
    y: &[f64; NY],
    plant: &mut dyn BlockPlant,
    obs: &mut [f32],
) -> usize {
    match ctx.layout.mode {
        ObsMode::Full => {
            for (o, x) in obs[..NX].iter_mut().zip(xb) {
                *o = x[lane] as f32;
            }
            NX
        }
        ObsMode::Sensor => {
            let sensors = plant.imu(lane, xb, y);
            for (o, v) in obs.iter_mut().zip(sensors) {
                *o = v as f32;
            }
            let at = sensors.len();
            for j in 0..NU {
                obs[at + j] = xb[crate::model::UP + j][lane] as f32;
                obs[at + NU + j] = xb[crate::model::UPD + j][lane] as f32;
            }
            at + 2 * NU
        }
    }
}

/// The reference preview and (full observation) the road preview from the car's step on,
/// into `out`, the observation after its measured block; unscaled. The block's `shared`
/// slices serve unless the car's road has just left the shared table.
#[inline(always)]
fn write_previews(
    ctx: &Ctx<'_>,
    car: &mut Car,
    out: &mut [f32],
    shared: Option<&SharedPreviews<'_>>,
) {
    let rows = ctx.layout.preview_steps + 1;
    let (refs, road) = out.split_at_mut(rows * NY);
    match shared {
        Some(s) if s.road.is_none_or(|(t, _)| car.road.reads_table(t)) => {
            crate::observation::copy_preview(refs, s.reference);
            if let Some((_, from)) = s.road {
                crate::observation::copy_preview(&mut road[..rows * NW], from);
            }
        }
        _ => {
            ctx.k.reference.preview_into(car.k, refs, &mut car.refs);
            if ctx.layout.mode == ObsMode::Full {
                car.road.preview_into(car.k, &mut road[..rows * NW]);
            }
        }
    }
}

/// Divides `obs[from..]` by the nominal scales when the observation is scaled.
#[inline(always)]
fn scale_obs(ctx: &Ctx<'_>, obs: &mut [f32], from: usize) {
    if ctx.cfg.scaled {
        for (o, s) in obs[from..].iter_mut().zip(&ctx.k.inv_scale[from..]) {
            *o *= s;
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn step_block<T: Copy + Into<f64>>(
    ctx: &Ctx<'_>,
    xs: &mut BlockState,
    plant: &mut Box<dyn BlockPlant>,
    cars: &mut [Car],
    acts: &[T],
    obs: &mut [f32],
    stats: &mut [f64],
    done: &mut [u8],
    term: &mut [f32],
    mut fields: BlockFields<'_>,
) -> Result<()> {
    let plant = plant.as_mut();
    let dim = ctx.layout.dim;
    // [u, w_k, w_{k+1}] of every lane; the plant reads the state where the block keeps it.
    let mut ext = [[0.0; LANES]; NEXT];
    let mut clipped = [0u32; LANES];
    // Lanes whose result is not used: being reset (NEXT_STEP), or padding.
    let mut skip = [true; LANES];
    let nominal = &ctx.k.nominal.params;
    let mut limits = LaneLimits {
        travel: [nominal.travel_limit; LANES],
        speed: [nominal.speed_limit; LANES],
    };
    // Cars that step from the same k on the batch's shared road table (the usual case: they
    // were reset together) read the same contact rows, and every car reads the same reference
    // row at the same k: read them once for the block.
    let shared = cars
        .first()
        .filter(|c0| {
            cars.iter()
                .all(|c| !c.pending_reset && c.k == c0.k && c.road.on_table())
        })
        .map(|c0| {
            (
                c0.road.contact(c0.k),
                c0.road.contact(c0.k + 1),
                ctx.k.reference.row_in(c0.k + 1, &c0.refs),
            )
        });
    for (l, car) in cars.iter().enumerate() {
        skip[l] = car.pending_reset;
        if car.pending_reset {
            continue;
        }
        let travel = car.model.params.travel_limit;
        limits.travel[l] = travel;
        limits.speed[l] = car.model.params.speed_limit;
        for j in 0..NU {
            let a: f64 = acts[l * NU + j].into();
            if !(-1.0..=1.0).contains(&a) {
                clipped[l] += 1;
            }
            ext[EX_U + j][l] = a.clamp(-1.0, 1.0) * travel;
        }
        let (wk, wk1) = match &shared {
            Some((wk, wk1, _)) => (*wk, *wk1),
            None => (car.road.contact(car.k), car.road.contact(car.k + 1)),
        };
        for j in 0..NW {
            ext[EX_WK + j][l] = wk[j];
            ext[EX_WK1 + j][l] = wk1[j];
        }
    }
    let mut y_all = [[0.0; LANES]; NY];
    let mut report = BlockReport::default();
    let (x, next) = xs.split();
    plant.step(
        x,
        &ext,
        &skip,
        &limits,
        ctx.cfg.dt,
        next,
        &mut y_all,
        &mut report,
    );
    // Lanes being reset are overwritten below; padding lanes stay at zero.
    xs.flip();
    let xb = xs.x_mut();
    // y_d after this step and the reward terms of every lane at once (lane-wise, the
    // arithmetic of `CostWeights::terms`).
    let mut y_ref = [[0.0; LANES]; NY];
    match &shared {
        Some((_, _, r)) => {
            for (lanes, v) in y_ref.iter_mut().zip(r) {
                *lanes = [*v; LANES];
            }
        }
        None => {
            for (l, car) in cars.iter().enumerate() {
                if !skip[l] {
                    let r = ctx.k.reference.row_in(car.k + 1, &car.refs);
                    for i in 0..NY {
                        y_ref[i][l] = r[i];
                    }
                }
            }
        }
    }
    let (tracking, control) = lane_terms(&ctx.cfg.weights, &y_ref, &y_all, &ext);
    let reward: Lane = std::array::from_fn(|l| {
        if skip[l] {
            0.0
        } else {
            -(tracking[l] + control[l])
        }
    });
    // Every car of a shared block steps to the same k: where the tables hold its previews,
    // they are the same slices for every car, found once.
    let previews = shared
        .as_ref()
        .and_then(|_| SharedPreviews::find(ctx, cars.first()?.k + 1));
    // With fields, the rows hold the counts as integers (see `StepFields`).
    let ints = fields.active();
    for (((l, car), st), obs_row) in cars
        .iter_mut()
        .enumerate()
        .zip(stats.chunks_exact_mut(stat::N))
        .zip(obs.chunks_exact_mut(dim))
    {
        if skip[l] {
            let seed = car.rng.next_u64();
            reset_car(ctx, car, xb, plant, l, seed)?;
            let y = plant.output_lane(l, &car.model, xb);
            write_obs(ctx, xb, l, &y, car, plant, obs_row, None);
            st.iter_mut().for_each(|v| *v = 0.0);
            fill_signals(st, &y, &ctx.k.reference.row(0), &car.road.contact(0));
            done[l] = done::RESET;
            continue;
        }
        car.k += 1;
        car.road.advance_to(car.k);
        let y: [f64; NY] = std::array::from_fn(|i| y_all[i][l]);
        st[stat::REWARD] = reward[l];
        st[stat::COST_TRACKING] = tracking[l];
        st[stat::COST_CONTROL] = control[l];
        for i in 0..NY {
            st[stat::Y + i] = y[i];
            st[stat::REFERENCE + i] = y_ref[i][l];
        }
        for j in 0..NW {
            st[stat::ROAD + j] = ext[EX_WK1 + j][l];
        }
        for j in 0..NU {
            st[stat::U + j] = ext[EX_U + j][l];
        }
        st[stat::CLIPPED] = count_cell(u64::from(clipped[l]), ints);
        st[stat::SAT_TRAVEL] = count_cell(u64::from(report.sat_travel[l]), ints);
        st[stat::SAT_SPEED] = count_cell(u64::from(report.sat_speed[l]), ints);
        st[stat::STEP] = count_cell(car.k as u64, ints);
        st[stat::LIFT_OFF] = count_cell(u64::from(report.lift_off[l]), ints);
        st[stat::END_STOP] = count_cell(u64::from(report.end_stop[l]), ints);
        st[stat::LATERAL_ACC] = report.lateral_acc[l];
        write_obs(ctx, xb, l, &y, car, plant, obs_row, previews.as_ref());
        let truncated = car.k >= ctx.k.steps;
        let terminated = report.terminated[l];
        done[l] = if truncated { done::TRUNCATED } else { 0 }
            | if terminated { done::TERMINATED } else { 0 };
        if truncated || terminated {
            match ctx.cfg.autoreset {
                AutoReset::Disabled => {}
                AutoReset::NextStep => car.pending_reset = true,
                AutoReset::SameStep => {
                    term[l * dim..(l + 1) * dim].copy_from_slice(obs_row);
                    let seed = car.rng.next_u64();
                    reset_car(ctx, car, xb, plant, l, seed)?;
                    let y0 = plant.output_lane(l, &car.model, xb);
                    write_obs(ctx, xb, l, &y0, car, plant, obs_row, None);
                }
            }
        }
    }
    if fields.active() {
        fields.write(&reward);
    }
    Ok(())
}

/// `CostWeights::terms` of every lane: the same operations in the same order per lane.
#[inline]
fn lane_terms(
    w: &CostWeights,
    y_ref: &[Lane; NY],
    y: &[Lane; NY],
    ext: &[Lane; NEXT],
) -> (Lane, Lane) {
    let mut tracking = [0.0; LANES];
    for i in 0..NY {
        for l in 0..LANES {
            let e = y_ref[i][l] - y[i][l];
            tracking[l] += w.q[i] * e * e;
        }
    }
    let mut control = [0.0; LANES];
    for i in 0..NU {
        let u = &ext[EX_U + i];
        for l in 0..LANES {
            control[l] += w.r[i] * u[l] * u[l];
        }
    }
    (tracking, control)
}

fn fill_signals(row: &mut [f64], y: &[f64; NY], y_ref: &[f64; NY], w: &[f64; NW]) {
    row[stat::Y..stat::Y + NY].copy_from_slice(y);
    row[stat::REFERENCE..stat::REFERENCE + NY].copy_from_slice(y_ref);
    row[stat::ROAD..stat::ROAD + NW].copy_from_slice(w);
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// `step_fields` writes each car's reward and done bits, and its rows' counts as integers,
    /// through episode ends and NEXT_STEP resets, serial and parallel alike (13 cars: a padded
    /// block; 300 cars: threads): the same values, bit for bit, as a twin batch stepped by
    /// `step`, whose rows hold the counts as floats. A field of the wrong length is refused by
    /// name.
    #[test]
    fn step_fields_are_the_rows_columns_and_done_bits() {
        for (n, threads) in [(13, Some(1)), (300, Some(2))] {
            let cfg = SimConfig {
                scenario: Scenario::parse("single-side/zero").unwrap(),
                autoreset: AutoReset::NextStep,
                threads,
                ..SimConfig::default()
            };
            let cfg = SimConfig {
                scenario: Scenario {
                    duration: 0.05,
                    ..cfg.scenario
                },
                ..cfg
            };
            let mut sim = BatchSim::new(cfg.clone(), n).unwrap();
            let mut twin = BatchSim::new(cfg, n).unwrap();
            let dim = sim.layout().dim;
            let (mut obs, mut stats, mut done) =
                (vec![0.0f32; n * dim], vec![0.0; n * stat::N], vec![0u8; n]);
            let (mut twin_obs, mut twin_stats, mut twin_done) =
                (obs.clone(), stats.clone(), done.clone());
            let seeds: Vec<u64> = (0..n as u64).collect();
            sim.reset(&seeds, &mut obs).unwrap();
            twin.reset(&seeds, &mut twin_obs).unwrap();
            let (mut reward, mut terminated, mut truncated) =
                (vec![0.0; n], vec![false; n], vec![false; n]);
            let (mut ends, mut clipped, mut steps) = (0, 0, 0);
            for k in 0..12 {
                // Out-of-range demands on some cars, so the clip count is not zero.
                let actions: Vec<f64> = (0..n * NU)
                    .map(|i| ((i + k) % 7) as f64 * 0.4 - 1.2)
                    .collect();
                sim.step_fields(
                    &actions,
                    StepOut {
                        obs: &mut obs,
                        stats: &mut stats,
                        done: &mut done,
                    },
                    Some(StepFields {
                        reward: &mut reward,
                        terminated: &mut terminated,
                        truncated: &mut truncated,
                    }),
                )
                .unwrap();
                twin.step(
                    &actions,
                    StepOut {
                        obs: &mut twin_obs,
                        stats: &mut twin_stats,
                        done: &mut twin_done,
                    },
                )
                .unwrap();
                assert_eq!(obs, twin_obs);
                assert_eq!(done, twin_done);
                for i in 0..n {
                    let row = &stats[i * stat::N..(i + 1) * stat::N];
                    let twin_row = &twin_stats[i * stat::N..(i + 1) * stat::N];
                    assert_eq!(
                        reward[i].to_bits(),
                        row[stat::REWARD].to_bits(),
                        "car {i} step {k}"
                    );
                    assert_eq!(truncated[i], done[i] & done::TRUNCATED != 0);
                    assert_eq!(terminated[i], done[i] & done::TERMINATED != 0);
                    for col in 0..stat::N {
                        if COUNT_COLUMNS.contains(&col) {
                            assert_eq!(
                                count_in_row(row[col]) as f64,
                                twin_row[col],
                                "car {i} column {col}"
                            );
                        } else {
                            assert_eq!(
                                row[col].to_bits(),
                                twin_row[col].to_bits(),
                                "car {i} column {col}"
                            );
                        }
                    }
                    ends += usize::from(truncated[i]);
                    clipped += count_in_row(row[stat::CLIPPED]);
                    steps += count_in_row(row[stat::STEP]);
                }
            }
            assert_eq!(
                ends,
                2 * n,
                "every car ends twice in 12 steps of 5-step episodes"
            );
            assert!(clipped > 0, "some demands are clipped");
            // Steps 1..5, then the reset step (0), twice: 2 × 15 per car.
            assert_eq!(steps, 30 * n as i64);
            let mut short = vec![false; n - 1];
            let err = sim
                .step_fields(
                    &vec![0.0f32; n * NU],
                    StepOut {
                        obs: &mut obs,
                        stats: &mut stats,
                        done: &mut done,
                    },
                    Some(StepFields {
                        reward: &mut reward,
                        terminated: &mut terminated,
                        truncated: &mut short,
                    }),
                )
                .unwrap_err();
            assert!(err.to_string().contains("truncated"), "{err}");
        }
    }

    /// The lane-wise reward terms give `CostWeights::terms`'s bits in every lane.
    #[test]
    fn lane_terms_match_the_per_car_terms_bit_for_bit() {
        let w = CostWeights {
            q: [4e4, 0.04, 3.1e4, 0.07, 4.4e4, 0.013],
            r: [100.0, 97.0, 103.0, 1.0 / 3.0],
        };
        let mut rng = Rng::new(7);
        let mut draw =
            |scale: f64| (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * scale - scale / 2.0;
        for _ in 0..100 {
            let y_ref: [Lane; NY] = std::array::from_fn(|_| std::array::from_fn(|_| draw(0.2)));
            let y: [Lane; NY] = std::array::from_fn(|_| std::array::from_fn(|_| draw(3.0)));
            let ext: [Lane; NEXT] = std::array::from_fn(|_| std::array::from_fn(|_| draw(0.5)));
            let (tracking, control) = lane_terms(&w, &y_ref, &y, &ext);
            for l in 0..LANES {
                let u = std::array::from_fn(|j| ext[EX_U + j][l]);
                let (t, c) = w.terms(
                    &std::array::from_fn(|i| y_ref[i][l]),
                    &std::array::from_fn(|i| y[i][l]),
                    &u,
                );
                assert_eq!(tracking[l].to_bits(), t.to_bits(), "lane {l}");
                assert_eq!(control[l].to_bits(), c.to_bits(), "lane {l}");
            }
        }
    }
}
