//! Bindings of the Rust deploy runtime (`taps-deploy`): the DBC codec, the CRC, the
//! safety supervisor on the TAPS message set, the state estimator and the controller (agent and
//! observation), so Python (the Python loop, tests, sim-car, replay) can use the one Rust implementation. Types and errors are converted here; nothing else.

use std::collections::HashMap;

use numpy::{PyArray1, ToPyArray};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};
use taps_deploy::codec::{CanFrame, Codec, MAX_SIGNALS};
use taps_deploy::controller::Controller;
use taps_deploy::estimator::{KalmanOptions, SteadyStateKalman};
use taps_deploy::protocol::{Protocol, N_SENSORS};
use taps_deploy::supervisor::{Fault, Output, Supervisor};
use taps_deploy::{DeployError, HostConfig};
use taps_env_core::model::{NU, NX};
use taps_env_core::spec::reference_from_spec_and_options;
use taps_env_core::DiscreteModel;

use crate::errors::{env_err, env_error_class, Class};
use crate::sim::{layout_to_py, params_from, params_to_py, py_to_value};

fn deploy_err(e: DeployError) -> PyErr {
    let class = match &e {
        DeployError::Invalid { .. } | DeployError::Encode { .. } => Class::Config,
        DeployError::Unknown { .. } => Class::UnknownName,
        DeployError::Agent(_) => Class::Agent,
        DeployError::Env(inner) => env_error_class(inner),
        DeployError::Numerical(_) => Class::Numerical,
        DeployError::Dbc(_) | DeployError::Bus(_) | DeployError::Io(_) | DeployError::Log(_) => {
            Class::Taps
        }
    };
    class.err(e.to_string())
}

/// CRC-8/AUTOSAR (poly 0x2F, init 0xFF, xorout 0xFF) of `data`, through the `crc` crate.
#[pyfunction]
pub fn deploy_crc8_autosar(data: &[u8]) -> u8 {
    taps_deploy::crc8_autosar(data)
}

/// The signal numbers that stop a deploy session at a tick boundary (the Rust runtime's list,
/// `taps_deploy::runtime::stop_signals`, so the Python loop catches the same ones).
#[pyfunction]
pub fn deploy_stop_signals() -> Vec<i32> {
    taps_deploy::runtime::stop_signals()
}

/// Checks that the period 1/`rate` resolves the model of `preset` with `params` overridden,
/// naming the rate as `field` (`taps_deploy::runtime::validate_rate`, as the binary does).
#[pyfunction]
#[pyo3(signature = (preset, params, rate, field="rate"))]
pub fn deploy_check_rate(
    preset: &str,
    params: Option<&Bound<'_, PyDict>>,
    rate: f64,
    field: &str,
) -> PyResult<()> {
    let p = params_from(preset, params)?;
    taps_deploy::runtime::validate_rate(&p, rate, field).map_err(deploy_err)
}

/// The shipped DBC's codec (raw integer units, strict encoding).
#[pyclass(name = "DeployCodec", module = "taps_gym._core")]
#[derive(Debug)]
pub struct DeployCodec {
    inner: Codec,
}

/// (message name, raw values, physical values, counter, crc_ok, length_ok).
type DecodedTuple = (
    String,
    HashMap<String, i64>,
    HashMap<String, f64>,
    Option<u8>,
    bool,
    bool,
);

#[pymethods]
impl DeployCodec {
    #[new]
    fn new() -> PyResult<Self> {
        Ok(Self {
            inner: Codec::new().map_err(deploy_err)?,
        })
    }

    /// Every message as (name, id).
    fn messages(&self) -> Vec<(String, u32)> {
        self.inner
            .messages()
            .iter()
            .map(|m| (m.name.clone(), m.id))
            .collect()
    }

    /// The raw range [lo, hi] of a signal.
    fn raw_range(&self, message: &str, signal: &str) -> PyResult<(i64, i64)> {
        let msg = self.inner.index(message).map_err(deploy_err)?;
        let spec = self
            .inner
            .spec(msg)
            .ok_or_else(|| deploy_err(DeployError::invalid("message", message, "a DBC message")))?;
        let s = &spec.signals[spec.signal(signal).map_err(deploy_err)?];
        Ok((s.raw_min, s.raw_max))
    }

    /// The 8 data bytes of `message` with these physical values (others 0) and `counter`.
    fn encode<'py>(
        &self,
        py: Python<'py>,
        message: &str,
        values: HashMap<String, f64>,
        counter: u8,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let msg = self.inner.index(message).map_err(deploy_err)?;
        let spec = self
            .inner
            .spec(msg)
            .ok_or_else(|| deploy_err(DeployError::invalid("message", message, "a DBC message")))?;
        let mut v = [0.0; MAX_SIGNALS];
        for (name, value) in &values {
            v[spec.signal(name).map_err(deploy_err)?] = *value;
        }
        let frame = self.inner.encode(msg, &v, counter).map_err(deploy_err)?;
        Ok(PyBytes::new(py, frame.payload()))
    }

    /// The decoded frame (None: an id outside the DBC).
    fn decode(&self, frame_id: u32, data: &[u8]) -> Option<DecodedTuple> {
        if data.len() > 8 {
            let spec = self.inner.spec(self.inner.index_of_id(frame_id)?)?;
            return Some((
                spec.name.clone(),
                HashMap::new(),
                HashMap::new(),
                None,
                false,
                false,
            ));
        }
        let d = self.inner.decode(&CanFrame::new(frame_id, data))?;
        let spec = self.inner.spec(d.msg)?;
        let mut raw = HashMap::new();
        let mut phys = HashMap::new();
        if d.length_ok {
            for (i, s) in spec.signals.iter().enumerate() {
                if i == spec.crc || i == spec.counter {
                    continue;
                }
                raw.insert(s.name.clone(), d.raw[i]);
                phys.insert(s.name.clone(), s.physical(d.raw[i]));
            }
        }
        Some((
            spec.name.clone(),
            raw,
            phys,
            d.counter,
            d.crc_ok,
            d.length_ok,
        ))
    }
}

/// (mode, speeds, state, fault, limited, rx_valid_mask) of one supervised tick.
type OutputTuple = (u8, [f64; 4], u8, u8, bool, u32);

fn out_tuple(o: &Output) -> OutputTuple {
    (
        o.mode as u8,
        o.speeds,
        o.state as u8,
        o.fault as u8,
        o.limited,
        o.rx_valid_mask,
    )
}

/// The Rust safety supervisor on the TAPS message set; every method takes the time `now`.
///
/// `taps_gym.deploy.supervisor.Supervisor` wraps it (the one implementation of the
/// receive checks, the limiter and the state machine for the binary and for Python).
#[pyclass(name = "DeploySupervisor", module = "taps_gym._core")]
#[derive(Debug)]
pub struct DeploySupervisor {
    proto: Protocol,
    sup: Supervisor,
}

/// (t, kind, old, new, fault, reason) of one event.
type EventTuple = (f64, String, u8, u8, u8, String);

fn event_tuple(e: &taps_deploy::supervisor::Event) -> EventTuple {
    (
        e.t,
        e.kind.name().to_string(),
        e.old as u8,
        e.new as u8,
        e.fault as u8,
        e.reason.clone(),
    )
}

/// A physical value in raw units (non-finite: below every range, so the range check fails).
fn raw_of_physical(s: &taps_deploy::codec::SignalSpec, value: f64) -> i64 {
    let raw = s.raw_of(value);
    if raw.is_finite() {
        // `as` saturates; values beyond i64 are out of every DBC range anyway.
        raw as i64
    } else {
        i64::MIN
    }
}

#[pymethods]
impl DeploySupervisor {
    #[new]
    #[pyo3(signature = (
        period=0.01, v_max=0.3, a_max=20.0, operator_timeout=None, timeout_periods=5.0, deadline=None,
        bad_frames_limit=3, recover_frames=5, frozen_frames=10, max_counter_delta=2,
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        period: f64,
        v_max: f64,
        a_max: f64,
        operator_timeout: Option<f64>,
        timeout_periods: f64,
        deadline: Option<f64>,
        bad_frames_limit: u32,
        recover_frames: u32,
        frozen_frames: u32,
        max_counter_delta: u8,
    ) -> PyResult<Self> {
        let proto = Protocol::new().map_err(deploy_err)?;
        let mut cfg = proto.supervisor_config(period, v_max, a_max, operator_timeout);
        cfg.timeout_periods = timeout_periods;
        cfg.deadline = deadline;
        cfg.bad_frames_limit = bad_frames_limit;
        cfg.recover_frames = recover_frames;
        cfg.frozen_frames = frozen_frames;
        cfg.max_counter_delta = max_counter_delta;
        let sup = Supervisor::new(cfg).map_err(deploy_err)?;
        Ok(Self { proto, sup })
    }

    /// Checks one received frame (id, data) at `now`; whether its values may be used.
    fn on_frame(&mut self, frame_id: u32, data: &[u8], now: f64) -> bool {
        if data.len() > 8 {
            return false;
        }
        match self.proto.codec.decode(&CanFrame::new(frame_id, data)) {
            Some(d) => self.sup.on_frame(&d, now),
            None => false,
        }
    }

    /// Checks one already decoded frame of `message` at `now`. `signals` are raw integers
    /// when `raw`, else physical values (rounded to raw; missing or non-finite ones fail
    /// their range check). Returns whether its values may be used.
    #[pyo3(signature = (message, signals, counter, crc_ok, length_ok, now, raw=false))]
    #[allow(clippy::too_many_arguments)]
    fn on_decoded(
        &mut self,
        message: &str,
        signals: HashMap<String, f64>,
        counter: Option<u8>,
        crc_ok: bool,
        length_ok: bool,
        now: f64,
        raw: bool,
    ) -> bool {
        // A message outside the DBC is not ours to check (as an unknown id on the bus).
        let Ok(msg) = self.proto.codec.index(message) else {
            return false;
        };
        let Some(spec) = self.proto.codec.spec(msg) else {
            return false;
        };
        let mut values = [i64::MIN; MAX_SIGNALS];
        for (i, s) in spec.signals.iter().enumerate().take(MAX_SIGNALS) {
            values[i] = match signals.get(&s.name) {
                Some(&v) if raw && v.is_finite() && v.fract() == 0.0 => v as i64,
                Some(&v) if !raw => raw_of_physical(s, v),
                _ => i64::MIN,
            };
        }
        let d = taps_deploy::Decoded {
            msg,
            raw: values,
            counter,
            crc_ok,
            length_ok,
        };
        self.sup.on_frame(&d, now)
    }

    /// One tick: the controller's speed command (None: it failed).
    #[pyo3(signature = (command, inputs_time, now))]
    fn step(
        &mut self,
        command: Option<Vec<f64>>,
        inputs_time: Option<f64>,
        now: f64,
    ) -> OutputTuple {
        out_tuple(&self.sup.step(command.as_deref(), inputs_time, now))
    }

    /// Flags the inputs (and the operator heartbeat) that timed out by `now`.
    fn check_timeouts(&mut self, now: f64) {
        self.sup.check_timeouts(now);
    }

    fn arm(&mut self, now: f64) -> bool {
        self.sup.arm(now)
    }

    fn disarm(&mut self, now: f64) {
        self.sup.disarm(now);
    }

    fn reset(&mut self, now: f64) {
        self.sup.reset(now);
    }

    /// E-stop with this fault code (default 12, OPERATOR_ESTOP), latched until a reset.
    #[pyo3(signature = (now, reason, fault=12))]
    fn estop(&mut self, now: f64, reason: &str, fault: u8) -> PyResult<()> {
        let fault = Fault::from_code(fault)
            .ok_or_else(|| deploy_err(DeployError::invalid("fault", fault, "0..=15")))?;
        self.sup.estop(now, reason, fault);
        Ok(())
    }

    /// The SAFE output whose HOST_STATUS carries the real state (clean: a scenario end).
    fn shutdown(&mut self, now: f64, reason: &str, clean: bool) -> OutputTuple {
        out_tuple(&self.sup.shutdown(now, reason, clean))
    }

    /// Ctrl-C or a fatal error: latch ESTOP INTERRUPTED (unless latched) and return SAFE.
    fn interrupt(&mut self, now: f64, reason: &str) -> OutputTuple {
        out_tuple(&self.sup.interrupt(now, reason))
    }

    /// The state code (0 INIT … 4 ESTOP).
    #[getter]
    fn state(&self) -> u8 {
        self.sup.state() as u8
    }

    /// The latched fault code.
    #[getter]
    fn fault(&self) -> u8 {
        self.sup.fault() as u8
    }

    /// ACTIVE ticks whose command the limiter changed.
    #[getter]
    fn limited_count(&self) -> u64 {
        self.sup.limited_count()
    }

    /// Frames that carried one of this host's own ids.
    #[getter]
    fn foreign_frames(&self) -> u64 {
        self.sup.foreign_frames()
    }

    /// Events not kept: logged after the supervisor's bounded history was full.
    #[getter]
    fn events_dropped(&self) -> u64 {
        self.sup.events_dropped()
    }

    /// The largest speed change between consecutive ACTIVE commands, a_max·dt.
    #[getter]
    fn max_step(&self) -> f64 {
        self.sup.config().max_step()
    }

    /// Whether every receive check passes at `now`.
    fn inputs_valid(&self, now: f64) -> bool {
        self.sup.inputs_valid(now)
    }

    /// Bit i set: sensor input i valid at `now`.
    fn rx_valid_mask(&self, now: f64) -> u32 {
        self.sup.rx_valid_mask(now)
    }

    /// Per input: (name, accepted, rejected, valid at `now`).
    fn input_stats(&self, now: f64) -> Vec<(String, u64, u64, bool)> {
        self.sup
            .input_stats(now)
            .into_iter()
            .map(|s| (s.name, s.accepted, s.rejected, s.valid))
            .collect()
    }

    /// Every event as (t, kind, old, new, fault, reason).
    fn events(&self) -> Vec<EventTuple> {
        self.sup.events().iter().map(event_tuple).collect()
    }

    /// The events since the last drain, removed from the supervisor.
    fn drain_events(&mut self) -> Vec<EventTuple> {
        self.sup.drain_events().iter().map(event_tuple).collect()
    }

    /// SUSP_CMD and HOST_STATUS bytes for a supervised output (next counters).
    fn command_frames<'py>(
        &mut self,
        py: Python<'py>,
        output: OutputTuple,
        exec_time: f64,
        late_ticks: u64,
    ) -> PyResult<Vec<(u32, Bound<'py, PyBytes>)>> {
        let state = taps_deploy::State::from_code(output.2)
            .ok_or_else(|| deploy_err(DeployError::invalid("state", output.2, "0..=4")))?;
        let fault = Fault::from_code(output.3)
            .ok_or_else(|| deploy_err(DeployError::invalid("fault", output.3, "0..=15")))?;
        let out = Output {
            mode: if output.0 == 1 {
                taps_deploy::Mode::Active
            } else {
                taps_deploy::Mode::Safe
            },
            speeds: output.1,
            state,
            fault,
            limited: output.4,
            rx_valid_mask: output.5,
        };
        let frames = self
            .proto
            .command_frames(&out, exec_time, late_ticks)
            .map_err(deploy_err)?;
        Ok(frames
            .iter()
            .map(|f| (f.id, PyBytes::new(py, f.payload())))
            .collect())
    }
}

/// A fixed-length vector argument, finite, or a ConfigError naming it.
fn finite_array<const N: usize>(field: &str, v: &[f64]) -> PyResult<[f64; N]> {
    let arr: [f64; N] = v.try_into().map_err(|_| {
        deploy_err(DeployError::invalid(
            field,
            format!("{} entries", v.len()),
            format!("{N} entries"),
        ))
    })?;
    if let Some(x) = arr.iter().find(|x| !x.is_finite()) {
        return Err(deploy_err(DeployError::invalid(field, x, "finite numbers")));
    }
    Ok(arr)
}

/// The deploy runtime's steady-state Kalman filter (`taps_deploy::estimator`), on the
/// discrete model of `params` (every parameter by name, as `linear_system()["params"]`) at `dt`.
#[pyclass(name = "DeployKalman", module = "taps_gym._core")]
#[derive(Debug)]
pub struct DeployKalman {
    inner: SteadyStateKalman,
}

#[pymethods]
impl DeployKalman {
    #[new]
    #[pyo3(signature = (params, dt, sensor_noise=None, road_step_sigma=0.005, road_rho=0.995, process_sigma=1e-5, resolution=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        params: &Bound<'_, PyDict>,
        dt: f64,
        sensor_noise: Option<Vec<f64>>,
        road_step_sigma: f64,
        road_rho: f64,
        process_sigma: f64,
        resolution: Option<Vec<f64>>,
    ) -> PyResult<Self> {
        let p = params_from("default", Some(params))?;
        let model = DiscreteModel::new(&p, dt).map_err(env_err)?;
        let mut opts = KalmanOptions {
            road_step_sigma,
            road_rho,
            process_sigma,
            ..KalmanOptions::default()
        };
        if let Some(n) = sensor_noise {
            opts.sensor_noise = finite_array("sensor_noise", &n)?;
        }
        if let Some(r) = resolution {
            opts.resolution = Some(finite_array("resolution", &r)?);
        }
        let inner = SteadyStateKalman::new(&model, &opts).map_err(deploy_err)?;
        Ok(Self { inner })
    }

    /// The measurement update with this period's 17 sensors (None: predict only); returns x̂.
    #[pyo3(signature = (y=None))]
    fn update(&mut self, y: Option<Vec<f64>>) -> PyResult<Vec<f64>> {
        match y {
            Some(v) => {
                let arr = finite_array::<N_SENSORS>("y", &v)?;
                self.inner.update(Some(&arr));
            }
            None => self.inner.update(None),
        }
        Ok(self.inner.x().to_vec())
    }

    /// The time update with the demand `u` (4) applied over the period.
    fn predict(&mut self, u: Vec<f64>) -> PyResult<()> {
        let arr = finite_array::<NU>("u", &u)?;
        self.inner.predict(&arr);
        Ok(())
    }

    /// Back to zero, or to the state `x0` (22) with a zero road.
    #[pyo3(signature = (x0=None))]
    fn reset(&mut self, x0: Option<Vec<f64>>) -> PyResult<()> {
        match x0 {
            Some(v) => {
                let arr = finite_array::<NX>("x0", &v)?;
                self.inner.reset(Some(&arr));
            }
            None => self.inner.reset(None),
        }
        Ok(())
    }

    /// The current state estimate (22).
    #[getter]
    fn x(&self) -> Vec<f64> {
        self.inner.x().to_vec()
    }

    /// The current road estimate under the wheels (4).
    #[getter]
    fn road(&self) -> Vec<f64> {
        self.inner.road().to_vec()
    }

    /// The gain L (26 × 17), rows of the augmented state.
    #[getter]
    fn gain(&self) -> Vec<Vec<f64>> {
        let l = self.inner.gain();
        (0..l.nrows())
            .map(|i| (0..l.ncols()).map(|j| l[(i, j)]).collect())
            .collect()
    }

    /// The spectral radius of the error dynamics A − A L C.
    #[getter]
    fn spectral_radius(&self) -> f64 {
        self.inner.spectral_radius
    }

    /// Measurement updates done.
    #[getter]
    fn updates(&self) -> u64 {
        self.inner.updates
    }

    /// Periods without a complete sensor set.
    #[getter]
    fn skipped(&self) -> u64 {
        self.inner.skipped
    }
}

/// The sensor matrix (17 × 22) of the car's measurements, on the discrete model of `params` at `dt`.
#[pyfunction]
pub fn deploy_sensor_matrix(params: &Bound<'_, PyDict>, dt: f64) -> PyResult<Vec<Vec<f64>>> {
    let p = params_from("default", Some(params))?;
    let model = DiscreteModel::new(&p, dt).map_err(env_err)?;
    let c = taps_deploy::estimator::sensor_matrix(&model);
    Ok((0..c.nrows())
        .map(|i| (0..c.ncols()).map(|j| c[(i, j)]).collect())
        .collect())
}

/// The deploy host's controller (`taps_deploy::controller`): the agent of a spec built from the
/// model, and its FULL observation from the estimate and the scenario spec's previews. The
/// `taps-deploy` binary runs the same code.
#[pyclass(name = "DeployController", module = "taps_gym._core")]
#[derive(Debug)]
pub struct DeployController {
    // A Mutex, because the agent (an ONNX plan, say) is Send but not Sync.
    inner: std::sync::Mutex<Controller>,
    params: taps_env_core::VehicleParams,
}

impl DeployController {
    fn controller(&self) -> PyResult<std::sync::MutexGuard<'_, Controller>> {
        self.inner
            .lock()
            .map_err(|_| Class::Taps.err("the controller failed in another thread".into()))
    }
}

#[pymethods]
impl DeployController {
    #[new]
    #[pyo3(signature = (agent="mpc", reference="step", reference_options=None, preset="vehicle", params=None, dt=0.01, preview_steps=20, duration=20.0, road_profile=None, road_preview="hold", scaled=false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        agent: &str,
        reference: &str,
        reference_options: Option<&Bound<'_, PyDict>>,
        preset: &str,
        params: Option<&Bound<'_, PyDict>>,
        dt: f64,
        preview_steps: usize,
        duration: f64,
        road_profile: Option<String>,
        road_preview: &str,
        scaled: bool,
    ) -> PyResult<Self> {
        let p = params_from(preset, params)?;
        let cfg = HostConfig {
            agent: agent.into(),
            reference: reference.into(),
            preset: preset.into(),
            dt,
            preview_steps,
            duration,
            road_profile,
            road_preview: road_preview.into(),
            ..HostConfig::default()
        };
        let options = match reference_options {
            Some(d) => match py_to_value(d.as_any(), "reference_options")? {
                serde_json::Value::Object(m) => m,
                _ => serde_json::Map::new(),
            },
            None => serde_json::Map::new(),
        };
        let reference =
            reference_from_spec_and_options(reference, &options, dt).map_err(env_err)?;
        let inner = Controller::new(&cfg, &p, &reference, scaled).map_err(deploy_err)?;
        Ok(Self {
            inner: std::sync::Mutex::new(inner),
            params: p,
        })
    }

    /// Builds the observation of step `k` from the estimate `x_hat` (22) and the estimated
    /// road `road_hat` (4); `road` ((H+1)·4, a logged preview) replaces the held road.
    /// Returns the observation (float32, the agent's units).
    #[pyo3(signature = (x_hat, road_hat, k, road=None))]
    fn observe<'py>(
        &mut self,
        py: Python<'py>,
        x_hat: Vec<f64>,
        road_hat: Vec<f64>,
        k: usize,
        road: Option<Vec<f64>>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let x = finite_array::<NX>("x_hat", &x_hat)?;
        let r = finite_array::<4>("road_hat", &road_hat)?;
        if let Some(p) = &road {
            if let Some(i) = p.iter().position(|v| !v.is_finite()) {
                return Err(Class::Config.err(format!(
                    "invalid value for `road[{i}]`: {} (allowed: finite numbers, m)",
                    p[i]
                )));
            }
        }
        let mut c = self.controller()?;
        c.observe(&x, &r, k, road.as_deref()).map_err(deploy_err)?;
        Ok(c.observation().to_pyarray(py))
    }

    /// The agent's action (u / travel, 4) for the last observation built.
    fn act(&mut self) -> PyResult<Vec<f64>> {
        let mut a = [0.0f32; NU];
        self.controller()?.act(&mut a).map_err(deploy_err)?;
        Ok(a.iter().map(|&v| f64::from(v)).collect())
    }

    /// The reference y_d at step `k` (6: z, z̈, θ, θ̈, φ, φ̈).
    fn reference(&self, k: usize) -> PyResult<Vec<f64>> {
        Ok(self.controller()?.reference_at(k).to_vec())
    }

    /// The observation blocks, as `Sim.layout()`.
    fn layout<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        layout_to_py(py, self.controller()?.layout())
    }

    /// The vehicle parameters of the model, as a dict.
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        params_to_py(py, &self.params)
    }

    /// The observation length.
    #[getter]
    fn obs_dim(&self) -> PyResult<usize> {
        Ok(self.controller()?.layout().dim)
    }

    /// H of the previews.
    #[getter]
    fn preview_steps(&self) -> PyResult<usize> {
        Ok(self.controller()?.layout().preview_steps)
    }

    /// Whether the agent reads the scaled observation.
    #[getter]
    fn scaled(&self) -> PyResult<bool> {
        Ok(self.controller()?.scaled())
    }

    /// The agent's name (`Passive`, `LQR`, `MPC`, `ONNX`).
    #[getter]
    fn agent_name(&self) -> PyResult<&'static str> {
        Ok(self.controller()?.agent_name())
    }
}
