//! Binding of the batched simulator and the linear model.

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadwriteArray1, PyReadwriteArray2, ToPyArray};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::PathBuf;
use std::sync::Arc;

use taps_env_core::observation::ObsLayout;
use taps_env_core::randomize::{Distribution, Randomization};
use taps_env_core::reference::CustomReference;
use taps_env_core::road::{Profile, Tracks};
use taps_env_core::sim::{done, stat, Plant};
use taps_env_core::{
    AutoReset, BatchSim, ContinuousModel, CostWeights, DiscreteModel, EnvError, ObsMode, Reference,
    Road, RoadHold, Scenario, SimConfig, StepOut, VehicleParams,
};

use crate::errors::{env_err, raise};

/// Builds vehicle parameters from a dict of overrides on a preset.
pub fn params_from(preset: &str, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<VehicleParams> {
    let mut p = match preset {
        "default" => VehicleParams::default(),
        "vehicle" => VehicleParams::vehicle(),
        other => {
            return Err(env_err(EnvError::UnknownName {
                kind: "parameter preset",
                name: other.into(),
                valid: "default, vehicle".into(),
            }))
        }
    };
    if let Some(d) = overrides {
        for (k, v) in d.iter() {
            let name: String = k.extract()?;
            if name == "speed_limit" && v.is_none() {
                p.speed_limit = None;
                continue;
            }
            let value: f64 = v.extract().map_err(|_| {
                env_err(EnvError::invalid(
                    name.clone(),
                    v.to_string(),
                    "a real number",
                ))
            })?;
            p.set(&name, value).map_err(env_err)?;
        }
    }
    Ok(p)
}

fn get_f64(d: &Bound<'_, PyDict>, key: &str) -> PyResult<Option<f64>> {
    match d.get_item(key)? {
        Some(v) => v
            .extract::<f64>()
            .map(Some)
            .map_err(|_| env_err(EnvError::invalid(key, v.to_string(), "a real number"))),
        None => Ok(None),
    }
}

fn check_keys(d: &Bound<'_, PyDict>, what: &'static str, allowed: &[&str]) -> PyResult<()> {
    for k in d.keys() {
        let k: String = k.extract()?;
        if !allowed.contains(&k.as_str()) {
            return Err(env_err(EnvError::UnknownName {
                kind: what,
                name: k,
                valid: allowed.join(", "),
            }));
        }
    }
    Ok(())
}

/// Applies road options (amplitude, wavelength, height, ...) to a parsed road.
fn road_from(name: &str, opts: Option<&Bound<'_, PyDict>>) -> PyResult<Road> {
    if name == "profile" {
        let path = opts
            .and_then(|o| o.get_item("path").ok().flatten())
            .ok_or_else(|| {
                env_err(EnvError::invalid(
                    "road_options.path",
                    "missing",
                    "a CSV file of x,left,right",
                ))
            })?;
        let path: PathBuf = path.extract()?;
        let profile = Profile::read_csv(&path).map_err(env_err)?;
        return Ok(Road::Profile(Arc::new(profile)));
    }
    let mut road = Road::parse(name).map_err(env_err)?;
    if let Some(o) = opts {
        match &mut road {
            Road::Flat => check_keys(o, "road option", &[])?,
            Road::Sine {
                amplitude,
                wavelength,
            }
            | Road::SingleSide {
                amplitude,
                wavelength,
            } => {
                check_keys(o, "road option", &["amplitude", "wavelength"])?;
                if let Some(v) = get_f64(o, "amplitude")? {
                    *amplitude = v;
                }
                if let Some(v) = get_f64(o, "wavelength")? {
                    *wavelength = v;
                }
            }
            Road::Iso {
                independent_tracks, ..
            } => {
                check_keys(o, "road option", &["independent_tracks"])?;
                if let Some(v) = o.get_item("independent_tracks")? {
                    *independent_tracks = v.extract()?;
                }
            }
            Road::Bump {
                height,
                length,
                position,
                tracks,
            } => {
                check_keys(
                    o,
                    "road option",
                    &["height", "length", "position", "tracks"],
                )?;
                if let Some(v) = get_f64(o, "height")? {
                    *height = v;
                }
                if let Some(v) = get_f64(o, "length")? {
                    *length = v;
                }
                if let Some(v) = get_f64(o, "position")? {
                    *position = v;
                }
                if let Some(v) = o.get_item("tracks")? {
                    *tracks = Tracks::parse(&v.extract::<String>()?).map_err(env_err)?;
                }
            }
            Road::Profile(_) => {}
        }
    }
    road.validate().map_err(env_err)?;
    Ok(road)
}

fn reference_from(name: &str, opts: Option<&Bound<'_, PyDict>>, dt: f64) -> PyResult<Reference> {
    if name == "custom" {
        let o = opts.ok_or_else(|| {
            env_err(EnvError::invalid(
                "reference_options.positions",
                "missing",
                "an array of shape (T, 3): z, theta, phi",
            ))
        })?;
        check_keys(o, "reference option", &["positions", "accelerations"])?;
        let rows = |key: &str| -> PyResult<Option<Vec<[f64; 3]>>> {
            match o.get_item(key)? {
                None => Ok(None),
                Some(v) => {
                    let rows: Vec<Vec<f64>> = v.extract().map_err(|_| {
                        env_err(EnvError::invalid(
                            format!("reference_options.{key}"),
                            "not a 2-D array",
                            "shape (T, 3)",
                        ))
                    })?;
                    rows.into_iter()
                        .map(|r| {
                            <[f64; 3]>::try_from(r.as_slice()).map_err(|_| {
                                env_err(EnvError::invalid(
                                    format!("reference_options.{key}"),
                                    format!("a row of {}", r.len()),
                                    "shape (T, 3)",
                                ))
                            })
                        })
                        .collect::<PyResult<Vec<_>>>()
                        .map(Some)
                }
            }
        };
        let positions = rows("positions")?.ok_or_else(|| {
            env_err(EnvError::invalid(
                "reference_options.positions",
                "missing",
                "shape (T, 3)",
            ))
        })?;
        let custom =
            CustomReference::new(positions, rows("accelerations")?, dt).map_err(env_err)?;
        return Ok(Reference::Custom(Arc::new(custom)));
    }
    let mut r = Reference::parse(name).map_err(env_err)?;
    if let Some(o) = opts {
        match &mut r {
            Reference::Zero | Reference::Custom(_) | Reference::Combined(_) => {
                check_keys(o, "reference option", &[])?
            }
            Reference::Step {
                z,
                theta,
                phi,
                t_step,
            } => {
                check_keys(o, "reference option", &["z", "theta", "phi", "t_step"])?;
                for (k, slot) in [("z", z), ("theta", theta), ("phi", phi), ("t_step", t_step)] {
                    if let Some(v) = get_f64(o, k)? {
                        *slot = v;
                    }
                }
            }
            Reference::Sine {
                z,
                theta,
                phi,
                period,
            } => {
                check_keys(o, "reference option", &["z", "theta", "phi", "period"])?;
                for (k, slot) in [("z", z), ("theta", theta), ("phi", phi), ("period", period)] {
                    if let Some(v) = get_f64(o, k)? {
                        *slot = v;
                    }
                }
            }
        }
    }
    r.validate().map_err(env_err)?;
    Ok(r)
}

/// Builds a scenario from its name and options.
pub fn scenario_from(
    name: &str,
    duration: Option<f64>,
    road_options: Option<&Bound<'_, PyDict>>,
    reference_options: Option<&Bound<'_, PyDict>>,
    dt: f64,
) -> PyResult<Scenario> {
    let Some((road, reference)) = name.split_once('/') else {
        // Scenario::parse words the error and lists the valid names.
        return Scenario::parse(name).map_err(env_err);
    };
    let s = Scenario {
        road: road_from(road, road_options)?,
        reference: reference_from(reference, reference_options, dt)?,
        duration: duration.unwrap_or(taps_env_core::scenario::DEFAULT_DURATION),
    };
    s.validate().map_err(env_err)?;
    Ok(s)
}

/// `"nonlinear"` with options (actuator_delay, imu_noise, ...) → the plant.
fn plant_from(name: &str, opts: Option<&Bound<'_, PyDict>>) -> PyResult<Plant> {
    let mut plant = Plant::parse(name).map_err(env_err)?;
    match (&mut plant, opts) {
        (_, None) => {}
        (Plant::Linear, Some(o)) => check_keys(o, "plant option (the linear plant has none)", &[])?,
        (Plant::Nonlinear(np), Some(o)) => {
            check_keys(
                o,
                "plant option",
                &[
                    "gravity",
                    "suspension_stroke",
                    "end_stop_stiffness",
                    "actuator_accel_limit",
                    "actuator_delay",
                    "imu_noise",
                    "imu_bias",
                    "substeps",
                ],
            )?;
            for (k, slot) in [
                ("gravity", &mut np.gravity),
                ("suspension_stroke", &mut np.suspension_stroke),
                ("end_stop_stiffness", &mut np.end_stop_stiffness),
                ("actuator_delay", &mut np.actuator_delay),
            ] {
                if let Some(v) = get_f64(o, k)? {
                    *slot = v;
                }
            }
            if let Some(v) = o.get_item("actuator_accel_limit")? {
                np.actuator_accel_limit = if v.is_none() {
                    None
                } else {
                    Some(v.extract()?)
                };
            }
            for (k, slot) in [
                ("imu_noise", &mut np.imu_noise),
                ("imu_bias", &mut np.imu_bias),
            ] {
                if let Some(v) = o.get_item(k)? {
                    *slot = v.extract().map_err(|_| {
                        env_err(EnvError::invalid(
                            format!("plant_options.{k}"),
                            v.to_string(),
                            "3 numbers: attitude, rate, acceleration",
                        ))
                    })?;
                }
            }
            if let Some(v) = o.get_item("substeps")? {
                np.substeps = v.extract()?;
            }
        }
    }
    Ok(plant)
}

/// `{"m_b": ("uniform", 130, 190), "k_s": ("scale", 0.8, 1.2)}` → a randomization.
fn randomization_from(d: Option<&Bound<'_, PyDict>>) -> PyResult<Randomization> {
    let mut out = Randomization::default();
    let Some(d) = d else { return Ok(out) };
    for (k, v) in d.iter() {
        let name: String = k.extract()?;
        let (kind, low, high): (String, f64, f64) = v.extract().map_err(|_| {
            env_err(EnvError::invalid(
                format!("randomize.{name}"),
                v.to_string(),
                "a tuple (\"uniform\" | \"scale\", low, high)",
            ))
        })?;
        let dist = Distribution::parse(&kind, low, high, &name).map_err(env_err)?;
        out.params.push((name, dist));
    }
    Ok(out)
}

/// The batched TAPS simulator (N cars of one scenario).
#[pyclass(module = "taps_gym._core")]
#[derive(Debug)]
pub struct Sim {
    inner: BatchSim,
}

fn layout_to_py<'py>(py: Python<'py>, layout: &ObsLayout) -> PyResult<Bound<'py, PyList>> {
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
    #[new]
    #[pyo3(signature = (
        scenario, num_envs=1, *, dt=0.01, duration=None, road_hold="foh", obs_mode="full",
        preview_steps=20, scaled=false, q=None, r=None, preset="default", params=None,
        road_options=None, reference_options=None, autoreset="disabled", threads=None, randomize=None,
        plant="linear", plant_options=None
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        scenario: &str,
        num_envs: i64,
        dt: f64,
        duration: Option<f64>,
        road_hold: &str,
        obs_mode: &str,
        preview_steps: i64,
        scaled: bool,
        q: Option<Vec<f64>>,
        r: Option<Vec<f64>>,
        preset: &str,
        params: Option<&Bound<'_, PyDict>>,
        road_options: Option<&Bound<'_, PyDict>>,
        reference_options: Option<&Bound<'_, PyDict>>,
        autoreset: &str,
        threads: Option<i64>,
        randomize: Option<&Bound<'_, PyDict>>,
        plant: &str,
        plant_options: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        if num_envs < 1 {
            return Err(env_err(EnvError::invalid(
                "num_envs",
                num_envs,
                "an integer >= 1",
            )));
        }
        if preview_steps < 0 {
            return Err(env_err(EnvError::invalid(
                "preview_steps",
                preview_steps,
                "an integer >= 0",
            )));
        }
        let threads = match threads {
            None => None,
            Some(t) if t >= 1 => Some(t as usize),
            Some(t) => {
                return Err(env_err(EnvError::invalid(
                    "threads",
                    t,
                    "an integer >= 1, or None for all cores",
                )))
            }
        };
        let mut weights = CostWeights::default();
        if let Some(q) = q {
            weights.q = <[f64; 6]>::try_from(q.as_slice()).map_err(|_| {
                env_err(EnvError::invalid(
                    "q",
                    format!("{} entries", q.len()),
                    "6 diagonal weights on [z, z_ddot, theta, theta_ddot, phi, phi_ddot]",
                ))
            })?;
        }
        if let Some(r) = r {
            weights.r = <[f64; 4]>::try_from(r.as_slice()).map_err(|_| {
                env_err(EnvError::invalid(
                    "r",
                    format!("{} entries", r.len()),
                    "4 diagonal weights",
                ))
            })?;
        }
        let autoreset = match autoreset {
            "disabled" => AutoReset::Disabled,
            "next_step" => AutoReset::NextStep,
            "same_step" => AutoReset::SameStep,
            other => {
                return Err(env_err(EnvError::UnknownName {
                    kind: "autoreset mode",
                    name: other.into(),
                    valid: "disabled, next_step, same_step".into(),
                }))
            }
        };
        let cfg = SimConfig {
            params: params_from(preset, params)?,
            dt,
            road_hold: RoadHold::parse(road_hold).map_err(env_err)?,
            scenario: scenario_from(scenario, duration, road_options, reference_options, dt)?,
            obs_mode: ObsMode::parse(obs_mode).map_err(env_err)?,
            preview_steps: preview_steps as usize,
            scaled,
            weights,
            autoreset,
            threads,
            randomize: randomization_from(randomize)?,
            plant: plant_from(plant, plant_options)?,
        };
        Ok(Self {
            inner: BatchSim::new(cfg, num_envs as usize).map_err(env_err)?,
        })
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
    fn reset(
        &mut self,
        py: Python<'_>,
        seeds: Vec<u64>,
        mut obs: PyReadwriteArray2<'_, f32>,
    ) -> PyResult<()> {
        let obs = obs
            .as_slice_mut()
            .map_err(|e| shape_py(py, "obs", e.to_string()))?;
        self.inner.reset(&seeds, obs).map_err(env_err)
    }

    /// Resets car `i` with `seed` into `obs` (obs_dim, float32).
    fn reset_one(
        &mut self,
        py: Python<'_>,
        i: usize,
        seed: u64,
        mut obs: PyReadwriteArray1<'_, f32>,
    ) -> PyResult<()> {
        let obs = obs
            .as_slice_mut()
            .map_err(|e| shape_py(py, "obs", e.to_string()))?;
        self.inner.reset_one(i, seed, obs).map_err(env_err)
    }

    /// Resets car `i` with the next seed of its own stream, as an automatic reset would.
    fn reset_next(
        &mut self,
        py: Python<'_>,
        i: usize,
        mut obs: PyReadwriteArray1<'_, f32>,
    ) -> PyResult<()> {
        let obs = obs
            .as_slice_mut()
            .map_err(|e| shape_py(py, "obs", e.to_string()))?;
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
        let obs = obs
            .as_slice_mut()
            .map_err(|e| shape_py(py, "obs", e.to_string()))?;
        let stats = stats
            .as_slice_mut()
            .map_err(|e| shape_py(py, "stats", e.to_string()))?;
        let done = done
            .as_slice_mut()
            .map_err(|e| shape_py(py, "done", e.to_string()))?;
        let inner = &mut self.inner;
        if let Ok(a) = actions.cast::<numpy::PyArrayDyn<f32>>() {
            let a = a
                .try_readonly()
                .map_err(|e| raise(py, "ActionError", e.to_string()))?;
            let a = a.as_slice().map_err(|_| {
                raise(
                    py,
                    "ActionError",
                    "`action` must be a contiguous array".into(),
                )
            })?;
            py.detach(|| inner.step(a, StepOut { obs, stats, done }))
                .map_err(env_err)
        } else if let Ok(a) = actions.cast::<numpy::PyArrayDyn<f64>>() {
            let a = a
                .try_readonly()
                .map_err(|e| raise(py, "ActionError", e.to_string()))?;
            let a = a.as_slice().map_err(|_| {
                raise(
                    py,
                    "ActionError",
                    "`action` must be a contiguous array".into(),
                )
            })?;
            py.detach(|| inner.step(a, StepOut { obs, stats, done }))
                .map_err(env_err)
        } else {
            Err(raise(
                py,
                "ActionError",
                "`action` must be a float32 or float64 numpy array".into(),
            ))
        }
    }

    /// The final observations of the cars that ended in the last same-step step (N × obs_dim copy).
    fn terminal_obs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.inner.num_cars();
        let dim = self.inner.layout().dim;
        PyArray1::from_slice(py, self.inner.terminal_obs()).reshape([n, dim])
    }

    /// Copies the final observation of car `i` into `out`.
    fn terminal_obs_row(
        &self,
        py: Python<'_>,
        i: usize,
        mut out: PyReadwriteArray1<'_, f32>,
    ) -> PyResult<()> {
        let dim = self.inner.layout().dim;
        let out = out
            .as_slice_mut()
            .map_err(|e| shape_py(py, "out", e.to_string()))?;
        if i >= self.inner.num_cars() || out.len() != dim {
            return Err(raise(
                py,
                "ShapeError",
                format!(
                    "car {i} / out of {} entries (expected car < {}, {dim} entries)",
                    out.len(),
                    self.inner.num_cars()
                ),
            ));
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

fn shape_py(py: Python<'_>, field: &str, detail: String) -> PyErr {
    raise(
        py,
        "ShapeError",
        format!("`{field}` must be a contiguous, writable array: {detail}"),
    )
}

fn params_to_py<'py>(py: Python<'py>, p: &VehicleParams) -> PyResult<Bound<'py, PyDict>> {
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
    Ok(())
}
