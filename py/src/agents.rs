//! Binding of the reference controllers: LQR, MPC and the DARE solver.

use nalgebra::DMatrix;
use numpy::{
    PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadwriteArray2,
    PyUntypedArrayMethods, ToPyArray,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use taps_agents::{
    act_batch, act_batch_serial, Lqr, LqrMode, Mpc, MpcOptions, MpcStats, QpSolverKind,
};
use taps_env_core::model::NU;
use taps_env_core::sim::Plant;
use taps_env_core::{EnvError, RoadHold, SimConfig};

use crate::arrays::{c_slice, c_slice_mut};
use crate::errors::{agent_err, env_err, Class};
use crate::sim::Sim;

fn to_py<'py>(py: Python<'py>, m: &DMatrix<f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    m.transpose()
        .as_slice()
        .to_pyarray(py)
        .reshape([m.nrows(), m.ncols()])
}

fn from_py(a: &PyReadonlyArray2<'_, f64>) -> DMatrix<f64> {
    let v = a.as_array();
    DMatrix::from_fn(v.nrows(), v.ncols(), |i, j| v[(i, j)])
}

/// The observation rows (N × `dim`) and action rows (N × 4) of a batch call, or the error that
/// names the array: a wrong width, a transposed array, or one that is not C-contiguous.
fn slices<'a>(
    obs: &'a PyReadonlyArray2<'_, f32>,
    actions: &'a mut PyReadwriteArray2<'_, f32>,
    dim: usize,
) -> PyResult<(&'a [f32], &'a mut [f32])> {
    let rows = obs.shape()[0];
    if obs.shape()[1] != dim {
        return Err(Class::Observation.err(format!(
            "`obs` has shape {:?} (allowed: [N, {dim}], one observation per row)",
            obs.shape()
        )));
    }
    if actions.shape() != [rows, NU] {
        return Err(Class::Shape.err(format!(
            "`actions` has shape {:?} (allowed: [{rows}, {NU}], one row per observation)",
            actions.shape()
        )));
    }
    let o = c_slice(obs).ok_or_else(|| {
        Class::Observation.err("`obs` must be a C-contiguous float32 array".into())
    })?;
    let a = c_slice_mut(actions)
        .ok_or_else(|| Class::Shape.err("`actions` must be a C-contiguous float32 array".into()))?;
    Ok((o, a))
}

/// Parses the agents' internal road model, `"zoh"` (eq. 9) or `"foh"`.
fn parse_road_model(name: &str) -> PyResult<RoadHold> {
    RoadHold::parse(name).map_err(|e| {
        env_err(match e {
            EnvError::UnknownName { name, valid, .. } => EnvError::UnknownName {
                kind: "road_model",
                name,
                valid,
            },
            other => other,
        })
    })
}

/// The name of a road model.
/// The named road model, or the plant's own (`road_hold`) when none is given.
fn road_model_or_plant(name: Option<&str>, cfg: &SimConfig) -> PyResult<RoadHold> {
    name.map_or(Ok(cfg.road_hold), parse_road_model)
}

fn road_model_name(hold: RoadHold) -> &'static str {
    match hold {
        RoadHold::Foh => "foh",
        RoadHold::Zoh => "zoh",
    }
}

fn pool(threads: Option<usize>) -> PyResult<Option<rayon::ThreadPool>> {
    match threads {
        Some(t) if t > 1 => rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .map(Some)
            .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string())),
        _ => Ok(None),
    }
}

/// LQR tracking (paper eqs. 13–22) built for a simulator's model, cost and observation layout.
#[pyclass(module = "taps_gym._core")]
#[derive(Debug)]
pub struct LqrAgent {
    inner: Lqr,
}

#[pymethods]
impl LqrAgent {
    #[new]
    #[pyo3(signature = (sim, mode="frozen", preview_steps=None, road_model=None))]
    fn new(
        sim: &Sim,
        mode: &str,
        preview_steps: Option<usize>,
        road_model: Option<&str>,
    ) -> PyResult<Self> {
        let cfg = sim.config();
        let steps = preview_steps.unwrap_or(cfg.preview_steps);
        let mode = LqrMode::parse(mode, steps).map_err(agent_err)?;
        let hold = road_model_or_plant(road_model, cfg)?;
        Ok(Self {
            inner: Lqr::from_config_with_road(cfg, mode, hold).map_err(agent_err)?,
        })
    }

    /// Actions (N × 4, float32) for observations (N × obs_dim, float32), rows in parallel.
    fn act(
        &self,
        py: Python<'_>,
        obs: PyReadonlyArray2<'_, f32>,
        mut actions: PyReadwriteArray2<'_, f32>,
    ) -> PyResult<()> {
        let (o, a) = slices(&obs, &mut actions, self.inner.obs_dim())?;
        let inner = &self.inner;
        py.detach(|| inner.action_rows(o, a)).map_err(agent_err)
    }

    /// Actuator demands u in metres for one observation.
    fn control<'py>(&self, obs: PyReadonlyArray1<'py, f32>) -> PyResult<Vec<f64>> {
        let o = obs.as_slice().map_err(|e| {
            Class::Observation.err(format!("`obs` must be a contiguous float32 array: {e}"))
        })?;
        self.inner
            .control_obs(o)
            .map(|u| u.to_vec())
            .map_err(agent_err)
    }

    /// Riccati solution and gain: dict with P (22×22), K (4×22), spectral_radius, residual, iterations.
    fn riccati<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = self.inner.dare();
        let out = PyDict::new(py);
        out.set_item("P", to_py(py, &d.p)?)?;
        out.set_item("K", to_py(py, &d.k)?)?;
        out.set_item("spectral_radius", d.spectral_radius)?;
        out.set_item("residual", d.residual)?;
        out.set_item("iterations", d.iterations)?;
        Ok(out)
    }

    /// `"frozen"` or `"preview"`.
    #[getter]
    fn mode(&self) -> &'static str {
        self.inner.mode().name()
    }

    /// The internal road model: `"zoh"` (eq. 9) or `"foh"`.
    #[getter]
    fn road_model(&self) -> &'static str {
        road_model_name(self.inner.road_hold())
    }
}

/// Condensed MPC (paper eqs. 23–30) on the active-set QP solver (clarabel as reference and
/// fallback); one solver state per env row.
#[pyclass(module = "taps_gym._core")]
#[derive(Debug)]
pub struct MpcAgent {
    agents: Vec<Mpc>,
    pool: Option<rayon::ThreadPool>,
    serial: bool,
}

#[pymethods]
impl MpcAgent {
    #[new]
    #[pyo3(signature = (sim, horizon=20, speed_constraints=None, travel_state_constraints=None, threads=None, road_model=None, solver="active-set", warm_start=true))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        sim: &Sim,
        horizon: usize,
        speed_constraints: Option<bool>,
        travel_state_constraints: Option<bool>,
        threads: Option<usize>,
        road_model: Option<&str>,
        solver: &str,
        warm_start: bool,
    ) -> PyResult<Self> {
        let cfg = sim.config();
        // The env's declared actuator limits are enforced on the linear plant unless asked
        // otherwise. On the nonlinear plant (dead time, per-car limits) the nominal constraint
        // model destabilizes some cars (docs/model.md), so the default there is the box only.
        let limited = cfg.params.speed_limit.is_some() && matches!(cfg.plant, Plant::Linear);
        let options = MpcOptions {
            speed_constraints: speed_constraints.unwrap_or(limited),
            travel_state_constraints: travel_state_constraints.unwrap_or(limited),
            solver: QpSolverKind::parse(solver).map_err(agent_err)?,
        };
        let hold = road_model_or_plant(road_model, cfg)?;
        let mut first =
            Mpc::from_config_with_road(cfg, horizon, options, hold).map_err(agent_err)?;
        first.set_warm_start(warm_start);
        Ok(Self {
            agents: vec![first],
            pool: pool(threads)?,
            serial: threads == Some(1),
        })
    }

    /// Actions (N × 4) for observations (N × obs_dim): one solver per row, rows in parallel.
    fn act(
        &mut self,
        py: Python<'_>,
        obs: PyReadonlyArray2<'_, f32>,
        mut actions: PyReadwriteArray2<'_, f32>,
    ) -> PyResult<()> {
        // Checked before the solvers are replicated, one per row.
        let (o, a) = slices(&obs, &mut actions, self.agents[0].obs_dim())?;
        let n = obs.shape()[0];
        if self.agents.len() < n {
            let more = self.agents[0]
                .replicas(n - self.agents.len())
                .map_err(agent_err)?;
            self.agents.extend(more);
        }
        let agents = &mut self.agents[..n];
        let (pool, serial) = (&self.pool, self.serial);
        py.detach(|| {
            if serial {
                act_batch_serial(agents, o, a)
            } else if let Some(p) = pool {
                p.install(|| act_batch(agents, o, a))
            } else {
                act_batch(agents, o, a)
            }
        })
        .map_err(agent_err)
    }

    /// Solver counters summed over rows (the fields of `MpcStats`).
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let mut t = MpcStats::default();
        for a in &self.agents {
            t += a.stats();
        }
        let d = PyDict::new(py);
        for (name, value) in t.fields() {
            d.set_item(name, value)?;
        }
        Ok(d)
    }

    /// Status of the last step of each row: "unconstrained", "solved", "clarabel-fallback",
    /// "relaxed" or "fallback".
    fn last_status(&self) -> Vec<&'static str> {
        self.agents
            .iter()
            .map(|a| a.last_step().map(|s| s.status.name()).unwrap_or("none"))
            .collect()
    }

    /// The full plan U (4N, metres) of row `i`'s last step.
    fn last_plan(&self, i: usize) -> PyResult<Vec<f64>> {
        self.agents
            .get(i)
            .map(|a| a.last_plan().to_vec())
            .ok_or_else(|| {
                pyo3::exceptions::PyIndexError::new_err(format!("row {i} has not acted"))
            })
    }

    /// The QP for one observation: dict H, q, A, b of `min ½UᵀHU + qᵀU s.t. AU ≤ b`.
    fn qp<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray1<'py, f32>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let o = obs.as_slice().map_err(|_| {
            Class::Observation.err("`obs` must be a contiguous float32 array".into())
        })?;
        let qp = self.agents[0].qp_from_obs(o).map_err(agent_err)?;
        let d = PyDict::new(py);
        d.set_item("H", to_py(py, &qp.h)?)?;
        d.set_item("q", qp.q.as_slice().to_pyarray(py))?;
        d.set_item("A", to_py(py, &qp.a)?)?;
        d.set_item("b", qp.b.as_slice().to_pyarray(py))?;
        Ok(d)
    }

    #[getter]
    fn horizon(&self) -> usize {
        self.agents[0].horizon()
    }

    /// The QP solver: `"active-set"` or `"clarabel"`.
    #[getter]
    fn solver(&self) -> &'static str {
        self.agents[0].options().solver.name()
    }

    /// Whether the speed and travel rows of the predicted actuator states are on.
    #[getter]
    fn constraints(&self) -> (bool, bool) {
        let o = self.agents[0].options();
        (o.speed_constraints, o.travel_state_constraints)
    }

    /// The internal road model: `"zoh"` (eq. 9) or `"foh"`.
    #[getter]
    fn road_model(&self) -> &'static str {
        road_model_name(self.agents[0].road_hold())
    }
}

/// Solves the discrete algebraic Riccati equation by the structured doubling algorithm.
#[pyfunction]
pub fn solve_dare<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    r: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let sol = taps_agents::solve_dare(&from_py(&a), &from_py(&b), &from_py(&q), &from_py(&r))
        .map_err(agent_err)?;
    let d = PyDict::new(py);
    d.set_item("P", to_py(py, &sol.p)?)?;
    d.set_item("K", to_py(py, &sol.k)?)?;
    d.set_item("residual", sol.residual)?;
    d.set_item("spectral_radius", sol.spectral_radius)?;
    d.set_item("iterations", sol.iterations)?;
    Ok(d)
}

/// An exported policy (`taps export --onnx`): raw observation in, env action out, on the direct
/// MLP evaluator or on `tract-onnx` (`backend`).
#[pyclass(module = "taps_gym._core")]
#[derive(Debug)]
pub struct OnnxAgent {
    inner: taps_agents::OnnxPolicy,
}

#[pymethods]
impl OnnxAgent {
    #[new]
    fn new(py: Python<'_>, path: std::path::PathBuf) -> PyResult<Self> {
        let inner = py
            .detach(|| taps_agents::OnnxPolicy::load(&path))
            .map_err(agent_err)?;
        Ok(Self { inner })
    }

    /// Actions (N × 4, float32) for observations (N × obs_dim, float32).
    fn act(
        &self,
        py: Python<'_>,
        obs: PyReadonlyArray2<'_, f32>,
        mut actions: PyReadwriteArray2<'_, f32>,
    ) -> PyResult<()> {
        let (o, a) = slices(&obs, &mut actions, self.inner.meta().obs_dim)?;
        let inner = &self.inner;
        if o.len() <= inner.meta().obs_dim {
            // One observation: the GIL round trip would cost more than the graph.
            return inner.action_rows(o, a).map_err(agent_err);
        }
        py.detach(|| inner.action_rows(o, a)).map_err(agent_err)
    }

    /// The file's `taps.*` metadata, in file order.
    fn metadata(&self) -> Vec<(String, String)> {
        self.inner.metadata().to_vec()
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.inner.meta().obs_dim
    }

    #[getter]
    fn action_dim(&self) -> usize {
        self.inner.meta().action_dim
    }

    #[getter]
    fn path(&self) -> String {
        self.inner.path().to_string()
    }

    #[getter]
    fn backend(&self) -> &'static str {
        self.inner.backend()
    }

    #[getter]
    fn tract_reason(&self) -> Option<String> {
        self.inner.tract_reason().map(str::to_string)
    }
}

/// Fixed-width rows (T × W) as a 2-D float64 array.
fn rows_to_py<'py, const W: usize>(
    py: Python<'py>,
    rows: &[[f64; W]],
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let flat: Vec<f64> = rows.iter().flatten().copied().collect();
    flat.to_pyarray(py).reshape([rows.len(), W])
}

/// The clairvoyant bound J* (`taps_agents::bound`) of the episodes that `sim`'s scenario gives
/// with `seeds` (one car each, as a batch of that size would reset them), GIL released,
/// seeds in parallel. Returns per-seed arrays (`j_star`, `tracking`, `control`, `lower`,
/// `iterations`, `max_violation`, `seconds`), the `method` names, with `plans` the optimal
/// commands (T × 4, m) of each seed, and with `signals` each seed's episode as the bound read it
/// (`x0`, `road` (T + 1) × 4, `reference` T × 6, `params`), for independent checks.
#[pyfunction]
#[pyo3(signature = (sim, seeds, limits=true, tol=1e-10, max_iter=200, threads=None, plans=false, signals=false))]
#[allow(clippy::too_many_arguments)]
pub fn clairvoyant_bound<'py>(
    py: Python<'py>,
    sim: &Sim,
    seeds: Vec<u64>,
    limits: bool,
    tol: f64,
    max_iter: u32,
    threads: Option<usize>,
    plans: bool,
    signals: bool,
) -> PyResult<Bound<'py, PyDict>> {
    use rayon::prelude::*;
    use taps_agents::{BoundMethod, BoundOptions};
    use taps_env_core::BatchSim;

    if seeds.is_empty() {
        return Err(Class::Config.err("`seeds` is empty (allowed: one seed or more)".into()));
    }
    let options = BoundOptions {
        limits,
        tol,
        max_iter,
        ..BoundOptions::default()
    };
    let mut cfg = sim.config().clone();
    // One car per seed, stepped by nobody: its own threads are not needed.
    cfg.threads = Some(1);
    let pool =
        match threads {
            Some(0) => return Err(Class::Config.err(
                "invalid value for `threads`: 0 (allowed: an integer >= 1, or None for all cores)"
                    .into(),
            )),
            // One thread is a pool of one (rayon's global pool would take every core).
            Some(1) => Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(1)
                    .build()
                    .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?,
            ),
            other => pool(other)?,
        };
    let episode = |seed: u64| -> Result<taps_env_core::EpisodeSignals, PyErr> {
        let mut car = BatchSim::new(cfg.clone(), 1).map_err(env_err)?;
        let mut obs = vec![0.0f32; car.layout().dim];
        car.reset(&[seed], &mut obs).map_err(env_err)?;
        car.episode_signals(0).map_err(env_err)
    };
    let solve = |s: &taps_env_core::EpisodeSignals| -> Result<(taps_agents::Bound, f64), PyErr> {
        let t0 = std::time::Instant::now();
        let bound = taps_agents::clairvoyant_bound(&cfg, s, options).map_err(agent_err)?;
        Ok((bound, t0.elapsed().as_secs_f64()))
    };
    let results = py.detach(|| {
        type Solved = Vec<(taps_agents::Bound, f64)>;
        let run = || -> Result<(Solved, Vec<taps_env_core::EpisodeSignals>), PyErr> {
            let signals: Vec<_> = seeds
                .par_iter()
                .map(|&s| episode(s))
                .collect::<Result<_, _>>()?;
            // Seeds of a deterministic scenario give the same episode: solve it once.
            let first: Vec<usize> = (0..signals.len())
                .map(|i| (0..i).find(|&j| signals[j] == signals[i]).unwrap_or(i))
                .collect();
            let unique: Vec<usize> = (0..signals.len()).filter(|&i| first[i] == i).collect();
            let solved: Vec<(taps_agents::Bound, f64)> = unique
                .par_iter()
                .map(|&i| solve(&signals[i]))
                .collect::<Result<_, _>>()?;
            let bounds = first
                .iter()
                .enumerate()
                .map(|(i, &f)| {
                    let (b, secs) = &solved[unique.partition_point(|&u| u < f)];
                    (b.clone(), if i == f { *secs } else { 0.0 })
                })
                .collect();
            Ok((bounds, signals))
        };
        match &pool {
            Some(p) => p.install(run),
            None => run(),
        }
    });
    let (bounds, episodes) = results?;
    let d = PyDict::new(py);
    let col = |f: &dyn Fn(&taps_agents::Bound, f64) -> f64| -> Vec<f64> {
        bounds.iter().map(|(b, s)| f(b, *s)).collect()
    };
    d.set_item("j_star", col(&|b, _| b.j_star).to_pyarray(py))?;
    d.set_item("tracking", col(&|b, _| b.tracking).to_pyarray(py))?;
    d.set_item("control", col(&|b, _| b.control).to_pyarray(py))?;
    d.set_item("lower", col(&|b, _| b.lower).to_pyarray(py))?;
    d.set_item("max_violation", col(&|b, _| b.max_violation).to_pyarray(py))?;
    d.set_item("seconds", col(&|_, s| s).to_pyarray(py))?;
    let iterations: Vec<u32> = bounds.iter().map(|(b, _)| b.iterations).collect();
    d.set_item("iterations", iterations.to_pyarray(py))?;
    let methods: Vec<&'static str> = bounds
        .iter()
        .map(|(b, _)| BoundMethod::name(b.method))
        .collect();
    d.set_item("method", methods)?;
    if plans {
        let list = pyo3::types::PyList::empty(py);
        for (b, _) in &bounds {
            list.append(rows_to_py(py, &b.u)?)?;
        }
        d.set_item("plans", list)?;
    }
    if signals {
        let list = pyo3::types::PyList::empty(py);
        for e in &episodes {
            let s = PyDict::new(py);
            s.set_item("x0", e.x0.to_vec().to_pyarray(py))?;
            s.set_item("road", rows_to_py(py, &e.road)?)?;
            s.set_item("reference", rows_to_py(py, &e.reference)?)?;
            s.set_item("params", crate::sim::params_to_py(py, &e.params)?)?;
            list.append(s)?;
        }
        d.set_item("signals", list)?;
    }
    Ok(d)
}
