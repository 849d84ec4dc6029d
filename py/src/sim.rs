//! Binding of the batched simulator and the linear model.

use numpy::{
    PyArray1, PyArray2, PyArrayMethods, PyReadwriteArray1, PyReadwriteArray2, PyUntypedArray,
    PyUntypedArrayMethods, ToPyArray,
};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use serde::Deserialize;
use serde_json::{Map, Value};

use taps_env_core::observation::ObsLayout;
use taps_env_core::sim::{done, stat, StepFields};
use taps_env_core::spec::OPTIONS;
use taps_env_core::{
    BatchSim, ContinuousModel, DiscreteModel, EnvError, ObsMode, SimConfig, SimSpec, StepOut,
    VehicleParams,
};

use crate::arrays::{c_slice, c_slice_mut};
use crate::errors::{env_err, Class};

/// A Python value as JSON data: the one conversion from Python options to a [`SimSpec`].
/// Non-finite floats become the strings `"nan"`, `"inf"`, `"-inf"` (JSON has no such numbers),
/// so the spec rejects them with the field's name instead of reading them as `None`.
pub fn py_to_value(v: &Bound<'_, PyAny>, path: &str) -> PyResult<Value> {
    if v.is_none() {
        return Ok(Value::Null);
    }
    if let Ok(b) = v.cast::<PyBool>() {
        return Ok(Value::Bool(b.is_true()));
    }
    if let Ok(s) = v.cast::<PyString>() {
        return Ok(Value::String(s.to_str()?.to_owned()));
    }
    // numpy arrays and scalars: as Python lists and numbers.
    if v.hasattr("tolist")? {
        return py_to_value(&v.call_method0("tolist")?, path);
    }
    if v.is_instance_of::<PyInt>() || (v.hasattr("__index__")? && !v.is_instance_of::<PyFloat>()) {
        if let Ok(i) = v.extract::<i64>() {
            return Ok(Value::from(i));
        }
        if let Ok(u) = v.extract::<u64>() {
            return Ok(Value::from(u));
        }
        // Larger integers: as a float, which the integer options reject by name.
        return Ok(float_value(v.extract::<f64>().unwrap_or(f64::INFINITY)));
    }
    if v.is_instance_of::<PyFloat>() || v.hasattr("__float__")? && !v.hasattr("__len__")? {
        if let Ok(f) = v.extract::<f64>() {
            return Ok(float_value(f));
        }
    }
    if let Ok(d) = v.cast::<PyDict>() {
        let mut m = Map::new();
        for (k, item) in d.iter() {
            let key: String = k.extract().map_err(|_| {
                env_err(EnvError::invalid(
                    path.to_owned(),
                    format!("a key {k}"),
                    "a dict with string keys",
                ))
            })?;
            let sub = if path.is_empty() {
                key.clone()
            } else {
                format!("{path}.{key}")
            };
            m.insert(key, py_to_value(&item, &sub)?);
        }
        return Ok(Value::Object(m));
    }
    if v.hasattr("__fspath__")? {
        let p = v.py().import("os")?.call_method1("fspath", (v,))?;
        return py_to_value(&p, path);
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let items = v
            .try_iter()?
            .enumerate()
            .map(|(i, item)| py_to_value(&item?, &format!("{path}[{i}]")))
            .collect::<PyResult<Vec<_>>>()?;
        return Ok(Value::Array(items));
    }
    let shown = v.repr().map(|r| r.to_string()).unwrap_or_default();
    Err(env_err(EnvError::invalid(
        if path.is_empty() {
            "options".to_owned()
        } else {
            path.to_owned()
        },
        shown,
        format!(
            "a number, string, bool, None, list or dict ({} given)",
            v.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_default()
        ),
    )))
}

fn float_value(f: f64) -> Value {
    if f.is_finite() {
        serde_json::Number::from_f64(f).map_or(Value::Null, Value::Number)
    } else if f.is_nan() {
        Value::String("nan".into())
    } else if f > 0.0 {
        Value::String("inf".into())
    } else {
        Value::String("-inf".into())
    }
}

/// JSON data as a Python value (the spec back to a dict).
pub fn value_to_py<'py>(py: Python<'py>, v: &Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => PyBool::new(py, *b).to_owned().into_any(),
        Value::Number(n) => match (n.as_i64(), n.as_u64()) {
            (Some(i), _) => i.into_pyobject(py)?.into_any(),
            (None, Some(u)) => u.into_pyobject(py)?.into_any(),
            _ => n.as_f64().unwrap_or(f64::NAN).into_pyobject(py)?.into_any(),
        },
        Value::String(s) => PyString::new(py, s).into_any(),
        Value::Array(items) => {
            let out = PyList::empty(py);
            for item in items {
                out.append(value_to_py(py, item)?)?;
            }
            out.into_any()
        }
        Value::Object(m) => {
            let out = PyDict::new(py);
            for (k, item) in m {
                out.set_item(k, value_to_py(py, item)?)?;
            }
            out.into_any()
        }
    })
}

/// A spec from a dict of options.
pub fn spec_from(options: &Bound<'_, PyDict>) -> PyResult<SimSpec> {
    SimSpec::from_value(&py_to_value(options.as_any(), "")?).map_err(env_err)
}

/// Vehicle parameters: a preset with a dict of overrides.
pub fn params_from(preset: &str, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<VehicleParams> {
    let map = match overrides {
        None => Default::default(),
        Some(d) => {
            let v = py_to_value(d.as_any(), "params")?;
            let mut map = std::collections::BTreeMap::new();
            if let Value::Object(m) = v {
                for (k, item) in m {
                    let value: Option<f64> = Option::<f64>::deserialize(&item).map_err(|_| {
                        env_err(EnvError::invalid(
                            format!("params.{k}"),
                            item.to_string(),
                            "a real number",
                        ))
                    })?;
                    map.insert(k, value);
                }
            }
            map
        }
    };
    taps_env_core::spec::params_from(preset, &map).map_err(env_err)
}

/// Every env option: name, type, default, allowed values, unit, doc, and where a suite may set it.
#[pyfunction]
pub fn sim_options<'py>(py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
    let out = PyList::empty(py);
    for o in OPTIONS {
        let d = PyDict::new(py);
        d.set_item("name", o.name)?;
        d.set_item("type", o.kind)?;
        d.set_item("default", o.default)?;
        d.set_item("allowed", o.allowed)?;
        d.set_item("unit", o.unit)?;
        d.set_item("doc", o.doc)?;
        d.set_item("suite", o.suite)?;
        d.set_item("scenario", o.scenario)?;
        d.set_item("fixed_by_env", o.fixed_by_env)?;
        out.append(d)?;
    }
    Ok(out)
}

/// The observation layout of a mode and horizon, without building a simulator.
#[pyfunction]
#[pyo3(signature = (obs_mode="full", preview_steps=20))]
pub fn obs_layout<'py>(
    py: Python<'py>,
    obs_mode: &str,
    preview_steps: usize,
) -> PyResult<Bound<'py, PyList>> {
    let mode = ObsMode::parse(obs_mode).map_err(env_err)?;
    let layout = ObsLayout::new(mode, preview_steps).map_err(env_err)?;
    layout_to_py(py, &layout)
}

/// The batched TAPS simulator (N cars of one scenario).
#[pyclass(module = "taps_gym._core")]
#[derive(Debug)]
pub struct Sim {
    inner: BatchSim,
    spec: SimSpec,
}

pub fn layout_to_py<'py>(py: Python<'py>, layout: &ObsLayout) -> PyResult<Bound<'py, PyList>> {
    let out = PyList::empty(py);
    for b in &layout.blocks {
        let d = PyDict::new(py);
        d.set_item("name", b.name)?;
        d.set_item("start", b.start)?;
        d.set_item("stop", b.start + b.len())?;
        d.set_item("shape", (b.shape.0, b.shape.1))?;
        d.set_item("columns", b.columns.clone())?;
        d.set_item("units", b.units.clone())?;
        d.set_item("scale", b.scale.clone())?;
        out.append(d)?;
    }
    Ok(out)
}

impl Sim {
    /// The simulator's configuration (for the agents built from it).
    pub fn config(&self) -> &SimConfig {
        self.inner.config()
    }
}

#[pymethods]
impl Sim {
    /// Builds a batch from a dict of options (see `sim_options()`); unknown keys raise
    /// `UnknownNameError` with the closest valid name.
    #[new]
    fn new(py: Python<'_>, options: &Bound<'_, PyDict>) -> PyResult<Self> {
        let spec = spec_from(options)?;
        let inner = py
            .detach(|| {
                let (cfg, n) = spec.build()?;
                BatchSim::new(cfg, n)
            })
            .map_err(env_err)?;
        Ok(Self { inner, spec })
    }

    /// Every option of this batch, defaults included, as a dict.
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        value_to_py(py, &self.spec.to_value().map_err(env_err)?)
    }

    /// Number of cars.
    #[getter]
    fn num_envs(&self) -> usize {
        self.inner.num_cars()
    }

    /// Length of one observation.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.inner.layout().dim
    }

    /// Steps per episode.
    #[getter]
    fn episode_steps(&self) -> usize {
        self.inner.episode_steps()
    }

    /// Sample time, s.
    #[getter]
    fn dt(&self) -> f64 {
        self.inner.config().dt
    }

    /// The scenario's canonical name.
    #[getter]
    fn scenario_name(&self) -> String {
        self.inner.config().scenario.name()
    }

    /// The observation layout as a list of block dicts.
    fn layout<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        layout_to_py(py, self.inner.layout())
    }

    /// The vehicle parameters in use, as a dict.
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        params_to_py(py, &self.inner.config().params)
    }

    /// Diagonals of Q and R of the reward.
    fn weights(&self) -> (Vec<f64>, Vec<f64>) {
        let w = self.inner.config().weights;
        (w.q.to_vec(), w.r.to_vec())
    }

    /// Resets every car (car i with seeds[i]) into `obs` (N × obs_dim, float32).
    fn reset(&mut self, seeds: Vec<u64>, mut obs: PyReadwriteArray2<'_, f32>) -> PyResult<()> {
        check_rows(obs.shape(), "obs", [seeds.len(), self.inner.layout().dim])?;
        let obs = writable(&mut obs, "obs")?;
        self.inner.reset(&seeds, obs).map_err(env_err)
    }

    /// Resets car `i` with `seed` into `obs` (obs_dim, float32).
    fn reset_one(
        &mut self,
        i: usize,
        seed: u64,
        mut obs: PyReadwriteArray1<'_, f32>,
    ) -> PyResult<()> {
        let obs = writable(&mut obs, "obs")?;
        self.inner.reset_one(i, seed, obs).map_err(env_err)
    }

    /// Resets car `i` with the next seed of its own stream, as an automatic reset would.
    fn reset_next(&mut self, i: usize, mut obs: PyReadwriteArray1<'_, f32>) -> PyResult<()> {
        let obs = writable(&mut obs, "obs")?;
        self.inner.reset_next(i, obs).map_err(env_err)
    }

    /// Steps all cars. `actions` is a float32 or float64 array of N × 4 entries.
    /// Writes `obs` (N × obs_dim f32), `stats` (N × stat_n f64) and `done` (N u8). The GIL is released.
    fn step(
        &mut self,
        py: Python<'_>,
        actions: &Bound<'_, PyAny>,
        mut obs: PyReadwriteArray2<'_, f32>,
        mut stats: PyReadwriteArray2<'_, f64>,
        mut done: PyReadwriteArray1<'_, u8>,
    ) -> PyResult<()> {
        let out = self.step_out(&mut obs, &mut stats, writable(&mut done, "done")?)?;
        self.step_with(py, actions, out, None)
    }

    /// The vector env's step: `step` without the done bytes (the masks say them), whose
    /// `stats` rows hold the count columns (from CLIPPED, `COUNT_FIELDS` of them) as int64
    /// (read them through an int64 view), and which returns the reward (N f64) and the
    /// terminated and truncated masks (N bool) as fresh arrays. `actions` must have shape
    /// (N, 4); a non-contiguous one is copied. Its fixed cost is in every vector step, so it
    /// takes two arrays and makes the others here.
    fn step_fields<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        mut obs: PyReadwriteArray2<'_, f32>,
        mut stats: PyReadwriteArray2<'_, f64>,
    ) -> PyResult<StepFieldArrays<'py>> {
        let n = self.inner.num_cars();
        if let Ok(a) = actions.cast::<PyUntypedArray>() {
            check_action_shape(a.shape(), n)?;
        }
        let mut done = vec![0; n];
        let out = self.step_out(&mut obs, &mut stats, &mut done)?;
        let mut reward = vec![0.0; n];
        let mut terminated = vec![false; n];
        let mut truncated = vec![false; n];
        let fields = StepFields {
            reward: &mut reward,
            terminated: &mut terminated,
            truncated: &mut truncated,
        };
        self.step_with(py, actions, out, Some(fields))?;
        Ok((
            PyArray1::from_slice(py, &reward),
            PyArray1::from_slice(py, &terminated),
            PyArray1::from_slice(py, &truncated),
        ))
    }

    /// The final observations of the cars that ended in the last same-step step (N × obs_dim copy).
    fn terminal_obs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.inner.num_cars();
        let dim = self.inner.layout().dim;
        PyArray1::from_slice(py, self.inner.terminal_obs()).reshape([n, dim])
    }

    /// Copies the final observation of car `i` into `out`.
    fn terminal_obs_row(&self, i: usize, mut out: PyReadwriteArray1<'_, f32>) -> PyResult<()> {
        let dim = self.inner.layout().dim;
        let out = writable(&mut out, "out")?;
        if i >= self.inner.num_cars() || out.len() != dim {
            return Err(Class::Shape.err(format!(
                "car {i} / out of {} entries (expected car < {}, {dim} entries)",
                out.len(),
                self.inner.num_cars()
            )));
        }
        out.copy_from_slice(&self.inner.terminal_obs()[i * dim..(i + 1) * dim]);
        Ok(())
    }

    /// The full state of car `i` (22 entries, float64).
    fn state<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(PyArray1::from_slice(
            py,
            &self.inner.state(i).map_err(env_err)?,
        ))
    }

    /// The parameters car `i` runs with this episode (its draw when randomized), as a dict.
    fn car_params<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        params_to_py(py, &self.inner.car_params(i).map_err(env_err)?)
    }

    /// The step index of car `i`.
    fn step_index(&self, i: usize) -> PyResult<usize> {
        self.inner.step_index(i).map_err(env_err)
    }

    /// Discrete matrices of the plant as a dict (Ad, Bd, Dd, Gamma1, C).
    fn discrete_model<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        discrete_to_py(py, self.inner.model())
    }
}

impl Sim {
    /// The kernel's output buffers from the arrays `step` was given: one row per car.
    fn step_out<'a>(
        &self,
        obs: &'a mut PyReadwriteArray2<'_, f32>,
        stats: &'a mut PyReadwriteArray2<'_, f64>,
        done: &'a mut [u8],
    ) -> PyResult<StepOut<'a>> {
        let n = self.inner.num_cars();
        check_rows(obs.shape(), "obs", [n, self.inner.layout().dim])?;
        check_rows(stats.shape(), "stats", [n, stat::N])?;
        Ok(StepOut {
            obs: writable(obs, "obs")?,
            stats: writable(stats, "stats")?,
            done,
        })
    }

    /// The step of `step` and `step_fields`: the action's dtype picks the kernel's
    /// instantiation; the GIL is released around it.
    fn step_with(
        &mut self,
        py: Python<'_>,
        actions: &Bound<'_, PyAny>,
        out: StepOut<'_>,
        fields: Option<StepFields<'_>>,
    ) -> PyResult<()> {
        if let Ok(a) = actions.cast::<numpy::PyArrayDyn<f32>>() {
            step_typed(py, &mut self.inner, a, out, fields)
        } else if let Ok(a) = actions.cast::<numpy::PyArrayDyn<f64>>() {
            step_typed(py, &mut self.inner, a, out, fields)
        } else {
            Err(Class::Action.err("`action` must be a float32 or float64 numpy array".into()))
        }
    }
}

/// One step of `inner` with actions of element type `T`, the GIL released around it.
fn step_typed<T: numpy::Element + Copy + Into<f64> + Sync>(
    py: Python<'_>,
    inner: &mut BatchSim,
    actions: &Bound<'_, numpy::PyArrayDyn<T>>,
    out: StepOut<'_>,
    fields: Option<StepFields<'_>>,
) -> PyResult<()> {
    let a = actions
        .try_readonly()
        .map_err(|e| Class::Action.err(e.to_string()))?;
    match c_slice(&a) {
        Some(a) => py.detach(|| inner.step_fields(a, out, fields)),
        // A strided or Fortran-order batch: its entries copied in row-major order.
        None => {
            let a: Vec<T> = a.as_array().iter().copied().collect();
            py.detach(|| inner.step_fields(&a, out, fields))
        }
    }
    .map_err(env_err)
}

/// `(reward, terminated, truncated)` of [`Sim::step_fields`].
type StepFieldArrays<'py> = (
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
);

/// The vector env's actions are one row of 4 per car; the message is the single env's, with
/// the batch's shape.
fn check_action_shape(shape: &[usize], n: usize) -> PyResult<()> {
    if shape == [n, taps_env_core::model::NU] {
        return Ok(());
    }
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let got = match dims.as_slice() {
        [one] => format!("({one},)"),
        _ => format!("({})", dims.join(", ")),
    };
    Err(Class::Action.err(format!(
        "`action` has the wrong shape: expected ({n}, {}), got {got}",
        taps_env_core::model::NU
    )))
}

/// A per-car array of the right length but another shape (a transposed one: its length alone
/// would pass, read in the wrong order) is a shape error naming `field`. A wrong length is the
/// kernel's to report, with the length it expects.
fn check_rows(shape: &[usize], field: &str, want: [usize; 2]) -> PyResult<()> {
    if shape != want && shape.iter().product::<usize>() == want[0] * want[1] {
        return Err(Class::Shape.err(format!(
            "`{field}` has shape {shape:?} (allowed: {want:?}, one row per car)"
        )));
    }
    Ok(())
}

/// The slice of a writable, contiguous array passed as `field`, or a shape error naming it.
fn writable<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(
    a: &'a mut numpy::PyReadwriteArray<'_, T, D>,
    field: &str,
) -> PyResult<&'a mut [T]> {
    c_slice_mut(a).ok_or_else(|| {
        Class::Shape.err(format!(
            "`{field}` must be a C-contiguous array (rows in memory order)"
        ))
    })
}

pub fn params_to_py<'py>(py: Python<'py>, p: &VehicleParams) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in [
        ("m_b", p.m_b),
        ("m_w", p.m_w),
        ("i_p", p.i_p),
        ("i_r", p.i_r),
        ("a", p.a),
        ("b", p.b),
        ("b_f", p.b_f),
        ("b_r", p.b_r),
        ("k_s", p.k_s),
        ("c_s", p.c_s),
        ("k_t", p.k_t),
        ("omega_c", p.omega_c),
        ("zeta", p.zeta),
        ("travel_limit", p.travel_limit),
        ("speed", p.speed),
    ] {
        d.set_item(k, v)?;
    }
    d.set_item("speed_limit", p.speed_limit)?;
    Ok(d)
}

fn mat<'py>(py: Python<'py>, m: &nalgebra::DMatrix<f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    // nalgebra is column-major: transpose into row-major numpy layout.
    let rows: Vec<f64> = m.transpose().as_slice().to_vec();
    rows.to_pyarray(py).reshape([m.nrows(), m.ncols()])
}

fn discrete_to_py<'py>(py: Python<'py>, m: &DiscreteModel) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("Ad", mat(py, &m.ad)?)?;
    d.set_item("Bd", mat(py, &m.bd)?)?;
    d.set_item("Dd", mat(py, &m.dd)?)?;
    d.set_item("Gamma1", mat(py, &m.gamma1)?)?;
    d.set_item("Cd", mat(py, &m.c)?)?;
    d.set_item("dt", m.dt)?;
    Ok(d)
}

/// Continuous and discrete matrices of the model: A, B, D, C, Ad, Bd, Dd, Gamma1, Cd.
#[pyfunction]
#[pyo3(signature = (dt=0.01, preset="default", params=None))]
pub fn linear_system<'py>(
    py: Python<'py>,
    dt: f64,
    preset: &str,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let p = params_from(preset, params)?;
    let c = ContinuousModel::new(&p).map_err(env_err)?;
    let disc = DiscreteModel::new(&p, dt).map_err(env_err)?;
    let d = discrete_to_py(py, &disc)?;
    d.set_item("A", mat(py, &c.a)?)?;
    d.set_item("B", mat(py, &c.b)?)?;
    d.set_item("D", mat(py, &c.d)?)?;
    d.set_item("C", mat(py, &c.c)?)?;
    d.set_item("params", params_to_py(py, &p)?)?;
    Ok(d)
}

/// Constants of the stats and done layouts, for the Python side.
pub fn add_constants(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    let s = PyDict::new(py);
    for (k, v) in [
        ("REWARD", stat::REWARD),
        ("COST_TRACKING", stat::COST_TRACKING),
        ("COST_CONTROL", stat::COST_CONTROL),
        ("Y", stat::Y),
        ("REFERENCE", stat::REFERENCE),
        ("ROAD", stat::ROAD),
        ("U", stat::U),
        ("CLIPPED", stat::CLIPPED),
        ("SAT_TRAVEL", stat::SAT_TRAVEL),
        ("SAT_SPEED", stat::SAT_SPEED),
        ("STEP", stat::STEP),
        ("LIFT_OFF", stat::LIFT_OFF),
        ("END_STOP", stat::END_STOP),
        ("LATERAL_ACC", stat::LATERAL_ACC),
        ("N", stat::N),
    ] {
        s.set_item(k, v)?;
    }
    m.add("STAT", s)?;
    m.add("DONE_TRUNCATED", done::TRUNCATED)?;
    m.add("DONE_TERMINATED", done::TERMINATED)?;
    m.add("DONE_RESET", done::RESET)?;
    m.add(
        "PAPER_SCENARIOS",
        taps_env_core::scenario::PAPER_SCENARIOS.to_vec(),
    )?;
    m.add("ROAD_NAMES", taps_env_core::road::ROAD_NAMES.to_vec())?;
    m.add(
        "REFERENCE_NAMES",
        taps_env_core::reference::REFERENCE_NAMES.to_vec(),
    )?;
    m.add("PARAM_NAMES", taps_env_core::params::PARAM_NAMES.to_vec())?;
    m.add("MAX_OMEGA_C_DT", taps_env_core::discretize::MAX_OMEGA_C_DT)?;
    m.add(
        "DEFAULT_DURATION",
        taps_env_core::scenario::DEFAULT_DURATION,
    )?;
    m.add(
        "MAX_PREVIEW_STEPS",
        taps_env_core::observation::MAX_PREVIEW_STEPS,
    )?;
    use taps_env_core::model as md;
    m.add("NX", md::NX)?;
    m.add("NU", md::NU)?;
    m.add("NW", md::NW)?;
    m.add("NY", md::NY)?;
    m.add("STATE_NAMES", md::STATE_NAMES.to_vec())?;
    m.add("OUTPUT_NAMES", md::OUTPUT_NAMES.to_vec())?;
    let idx = PyDict::new(py);
    for (k, v) in [
        ("Z", md::Z),
        ("ZD", md::ZD),
        ("TH", md::TH),
        ("THD", md::THD),
        ("PH", md::PH),
        ("PHD", md::PHD),
        ("ZW", md::ZW),
        ("ZWD", md::ZWD),
        ("UP", md::UP),
        ("UPD", md::UPD),
    ] {
        idx.set_item(k, v)?;
    }
    m.add("STATE_INDEX", idx)?;
    Ok(())
}
