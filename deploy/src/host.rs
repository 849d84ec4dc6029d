//! The host's per-tick work without I/O: decode and check frames, estimate,
//! run the [`Controller`] (the agent built from the model, on the observation with
//! previews from the scenario spec, no simulator), map the demand to a speed,
//! supervise, encode.

use taps_agents::{Agent, ControlModel, Lqr, LqrMode, Mpc, MpcOptions, OnnxPolicy, Passive};
use taps_env_core::model::{NU, NX, NY};

use taps_env_core::spec::reference_from_spec;
use taps_env_core::{DiscreteModel, ObsLayout, ObsMode, RoadHold, VehicleParams};

use crate::codec::{CanFrame, Decoded};
use crate::controller::Controller;
use crate::error::{DeployError, Result};
use crate::estimator::{ActuatorLpf, KalmanOptions, SteadyStateKalman};
use crate::protocol::{Protocol, N_SENSORS};
use crate::supervisor::{Output, State, Supervisor};

/// The DBC's SUSP_CMD speed range, m/s.
pub const DBC_V_MAX: f64 = 0.5;

/// What the host runs.
#[derive(Debug, Clone, PartialEq)]
pub struct HostConfig {
    /// `passive`, `lqr`, `mpc`, with options: `mpc:horizon=30`, `lqr:mode=frozen`; or
    /// `onnx:PATH`, a policy from `taps export POLICY --onnx PATH` (its metadata sets the
    /// preview steps and the observation scaling).
    pub agent: String,
    /// `zero`, `step`, `sine` (or sums, `step+sine`), with options:
    /// `sine:theta=0.05,phi=0.05,z=0` (the keys of `reference_options`).
    pub reference: String,
    /// `default` or `vehicle`.
    pub preset: String,
    /// The control period, s.
    pub dt: f64,
    /// H: the previews cover k..k+H (an ONNX policy's own H replaces it; an MPC horizon
    /// beyond it extends it, [`agent_preview_steps`]).
    pub preview_steps: usize,
    /// Seconds of ACTIVE control.
    pub duration: f64,
    /// A CSV road profile (`x,left,right` in m) the car drives at the preset's speed: the road
    /// preview is the profile's heights ahead of the wheels, as the env's `profile` road gives them.
    pub road_profile: Option<String>,
    /// Without a profile: `hold` the estimated road over the preview, or `zero`.
    pub road_preview: String,
    /// Supervisor speed limit (None: the preset's, else 0.3).
    pub v_max: Option<f64>,
    /// Supervisor rate limit, m/s².
    pub a_max: f64,
    /// Sensor timeout in periods.
    pub timeout_periods: f64,
    /// Controller output deadline after its inputs (None: one period).
    pub deadline: Option<f64>,
    /// The operator heartbeat (None: none).
    pub operator_timeout: Option<f64>,
}

impl Default for HostConfig {
    fn default() -> Self {
        Self {
            agent: "mpc".into(),
            reference: "step".into(),
            preset: "vehicle".into(),
            dt: 0.01,
            preview_steps: 20,
            duration: 20.0,
            road_profile: None,
            road_preview: "hold".into(),
            v_max: None,
            a_max: 20.0,
            timeout_periods: 5.0,
            deadline: None,
            operator_timeout: None,
        }
    }
}

/// The vehicle parameters of a preset name.
pub fn preset_params(name: &str) -> Result<VehicleParams> {
    match name {
        "default" => Ok(VehicleParams::default()),
        "vehicle" => Ok(VehicleParams::vehicle()),
        other => Err(DeployError::invalid("preset", other, "default, vehicle")),
    }
}

/// The ONNX policy of an `onnx:PATH` agent spec (None: another agent), checked against what
/// the host can give it: the FULL observation of the estimator.
pub fn onnx_policy(spec: &str) -> Result<Option<OnnxPolicy>> {
    let Some(path) = spec.strip_prefix("onnx:") else {
        return Ok(None);
    };
    let policy = OnnxPolicy::load(path.trim())?;
    let meta = policy.meta();
    if meta.obs_mode != ObsMode::Full {
        return Err(DeployError::invalid(
            "taps.obs_mode (ONNX metadata)",
            format!("{:?} in {path}", meta.obs_mode),
            "full: the host observes the estimated full state",
        ));
    }
    let layout = ObsLayout::new(ObsMode::Full, meta.preview_steps)?;
    if meta.obs_dim != layout.dim {
        return Err(DeployError::invalid(
            "taps.obs_dim (ONNX metadata)",
            meta.obs_dim,
            format!(
                "{} (the FULL layout with H = {})",
                layout.dim, meta.preview_steps
            ),
        ));
    }
    Ok(Some(policy))
}

/// The control model with the road held over a sample as the spec's `road_model` says:
/// `foh` (the default: the road is piecewise linear, as the env's plant integrates it, and
/// as the env-side agents model it by default) or `zoh` (the paper's eq. 9). With the
/// estimated road held over the preview the two give the same action; with a road profile
/// FOH is the better model.
fn road_model(cm: &ControlModel, kv: &[(String, String)]) -> Result<ControlModel> {
    let name = kv
        .iter()
        .find(|(k, _)| k == "road_model")
        .map_or("foh", |(_, v)| v.as_str());
    let hold =
        RoadHold::parse(name).map_err(|_| DeployError::invalid("road_model", name, "foh, zoh"))?;
    Ok(cm.clone().with_road_hold(hold)?)
}

/// The name and the `key=value` options of an agent spec `NAME[:key=value,...]`.
fn agent_spec(spec: &str) -> Result<(&str, Vec<(String, String)>)> {
    let (name, opts) = spec.split_once(':').unwrap_or((spec, ""));
    let mut kv = Vec::new();
    for item in opts.split(',').filter(|s| !s.trim().is_empty()) {
        let (k, v) = item.split_once('=').ok_or_else(|| {
            DeployError::invalid("agent", spec, "NAME or NAME:key=value[,key=value]")
        })?;
        kv.push((k.trim().to_string(), v.trim().to_string()));
    }
    Ok((name, kv))
}

/// The spellings of an on/off agent option (as the Python registry's `agents.flag`).
const FLAG_SPELLINGS: &str = "true, false, 1, 0, yes, no, on, off";

/// An on/off agent option `key=v`: a spelling of [`FLAG_SPELLINGS`] (any case), or an error
/// that names the option. A typo never switches a constraint off.
fn parse_flag(key: &str, v: &str) -> Result<bool> {
    match v.to_ascii_lowercase().as_str() {
        "true" | "1" | "yes" | "on" => Ok(true),
        "false" | "0" | "no" | "off" => Ok(false),
        _ => Err(DeployError::invalid(
            &format!("agent option {key}"),
            v,
            FLAG_SPELLINGS,
        )),
    }
}

fn parse_horizon(v: &str) -> Result<usize> {
    let max = taps_env_core::observation::MAX_PREVIEW_STEPS;
    v.parse()
        .ok()
        .filter(|h| (1..=max).contains(h))
        .ok_or_else(|| DeployError::invalid("horizon", v, format!("an integer 1..={max} steps")))
}

/// The preview steps the host observes for a (non-ONNX) agent spec: `preview_steps`, or an
/// MPC's horizon where that is longer (its prediction reads the previews over the horizon).
pub fn agent_preview_steps(spec: &str, preview_steps: usize) -> Result<usize> {
    let (name, kv) = agent_spec(spec)?;
    let mut steps = preview_steps;
    if name == "mpc" {
        for (k, v) in &kv {
            if k == "horizon" {
                steps = steps.max(parse_horizon(v)?);
            }
        }
    }
    Ok(steps)
}

/// The agent of a spec (`passive`, `lqr[:mode=M]`, `mpc[:horizon=N]`, both with
/// `road_model=foh|zoh`) for a model and layout (observations in SI units, unscaled).
/// `onnx:PATH` is built by [`onnx_policy`].
pub fn build_agent(spec: &str, cm: &ControlModel, layout: &ObsLayout) -> Result<Box<dyn Agent>> {
    let (name, kv) = agent_spec(spec)?;
    let bad_key = |k: &str, allowed: &str| DeployError::invalid("agent option", k, allowed);
    match name {
        "passive" => {
            if let Some((k, _)) = kv.first() {
                return Err(bad_key(k, "none for passive"));
            }
            Ok(Box::new(Passive::new(layout)))
        }
        "lqr" => {
            let mut mode = "frozen".to_string();
            let cm = road_model(cm, &kv)?;
            for (k, v) in &kv {
                match k.as_str() {
                    "mode" => mode = v.clone(),
                    "road_model" => {}
                    other => return Err(bad_key(other, "mode, road_model")),
                }
            }
            let m = LqrMode::parse(&mode, layout.preview_steps)?;
            Ok(Box::new(Lqr::from_model(&cm, layout, false, m)?))
        }
        "mpc" => {
            let mut horizon = taps_agents::DEFAULT_HORIZON;
            // As the Python MpcAgent on the host's linear model: a declared speed limit is
            // enforced as constraints (speed and travel rows) unless the spec says otherwise.
            let limited = cm.speed_limit.is_some();
            let mut options = MpcOptions {
                speed_constraints: limited,
                travel_state_constraints: limited,
                ..MpcOptions::default()
            };
            for (k, v) in &kv {
                match k.as_str() {
                    "horizon" => horizon = parse_horizon(v)?,
                    "speed_constraints" => options.speed_constraints = parse_flag(k, v)?,
                    "travel_state_constraints" => {
                        options.travel_state_constraints = parse_flag(k, v)?
                    }
                    "road_model" => {}
                    other => {
                        return Err(bad_key(
                            other,
                            "horizon, speed_constraints, travel_state_constraints, road_model",
                        ))
                    }
                }
            }
            Ok(Box::new(Mpc::from_model(
                road_model(cm, &kv)?,
                layout,
                false,
                horizon,
                options,
            )?))
        }
        other => Err(DeployError::invalid(
            "agent",
            other,
            "passive, lqr, mpc (options like mpc:horizon=30), onnx:PATH",
        )),
    }
}

/// Everything one host tick computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickResult {
    /// A fresh valid frame of every sensor message arrived.
    pub complete: bool,
    /// The supervised output.
    pub output: Output,
    /// SUSP_CMD and HOST_STATUS.
    pub frames: [CanFrame; 2],
    /// The speeds the car will apply (quantized).
    pub v_sent: [f64; 4],
    /// The agent's action (u / travel), if it ran.
    pub action: [f64; NU],
    /// Whether the agent ran without an error.
    pub agent_ok: bool,
    /// The actuator demand of the action, m (clipped to the travel).
    pub u: [f64; NU],
    /// The speed the LPF reaches under `u`, m/s (the controller's command).
    pub v_desired: [f64; NU],
    /// The demand equivalent to `v_sent` on the LPF model, m.
    pub u_applied: [f64; NU],
    /// The sensor vector the estimator used (the last complete set).
    pub sensors: [f64; N_SENSORS],
    /// The reference at this step.
    pub y_d: [f64; NY],
    /// The agent's compute time, s.
    pub compute_s: f64,
    /// The ACTIVE step index (−1 outside ACTIVE).
    pub active_index: i64,
}

/// The host pipeline on an injected clock (times are passed in).
pub struct Host {
    /// The message set and codec.
    pub proto: Protocol,
    /// The supervisor.
    pub sup: Supervisor,
    /// The estimator.
    pub kf: SteadyStateKalman,
    /// The actuator LPF model.
    pub lpf: ActuatorLpf,
    /// The agent and its observation.
    pub controller: Controller,
    travel: f64,
    sensors: [f64; N_SENSORS],
    latest: [f64; N_SENSORS],
    fresh: u8,
    /// ACTIVE ticks so far (the preview index).
    pub active_ticks: u64,
    /// Ticks whose send was after the end of their window.
    pub late_ticks: u64,
    /// The parameters.
    pub params: VehicleParams,
    /// The v_max in force.
    pub v_max: f64,
}

impl std::fmt::Debug for Host {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Host")
            .field("agent", &self.controller.agent_name())
            .field("state", &self.sup.state())
            .field("active_ticks", &self.active_ticks)
            .finish()
    }
}

impl Host {
    /// Builds the model, estimator, agent, previews and supervisor.
    pub fn new(cfg: &HostConfig) -> Result<Self> {
        let params = preset_params(&cfg.preset)?;
        let reference = reference_from_spec(&cfg.reference, cfg.dt)?;
        let controller = Controller::new(cfg, &params, &reference, false)?;
        let model = DiscreteModel::new(&params, cfg.dt)?;
        let proto = Protocol::new()?;
        let mut resolution = [0.0; N_SENSORS];
        for (k, &(pos, sig)) in proto.sensor_sigs.iter().enumerate() {
            resolution[k] = proto
                .codec
                .spec(proto.sensor_msgs[pos])
                .and_then(|m| m.signals.get(sig))
                .map_or(0.0, |s| s.factor);
        }
        let kf = SteadyStateKalman::new(
            &model,
            &KalmanOptions {
                resolution: Some(resolution),
                ..KalmanOptions::default()
            },
        )?;
        let lpf = ActuatorLpf::from_model(&model)?;
        let v_max = cfg.v_max.unwrap_or(params.speed_limit.unwrap_or(0.3));
        if !(v_max.is_finite() && v_max > 0.0 && v_max <= DBC_V_MAX) {
            return Err(DeployError::invalid(
                "v_max",
                v_max,
                format!("0 < v_max <= {DBC_V_MAX} m/s, the DBC range"),
            ));
        }
        let mut sc = proto.supervisor_config(cfg.dt, v_max, cfg.a_max, cfg.operator_timeout);
        sc.timeout_periods = cfg.timeout_periods;
        sc.deadline = cfg.deadline;
        let sup = Supervisor::new(sc)?;
        Ok(Self {
            proto,
            sup,
            kf,
            lpf,
            controller,
            travel: params.travel_limit,
            sensors: [0.0; N_SENSORS],
            latest: [0.0; N_SENSORS],
            fresh: 0,
            active_ticks: 0,
            late_ticks: 0,
            params,
            v_max,
        })
    }

    /// The agent's name.
    pub fn agent_name(&self) -> &'static str {
        self.controller.agent_name()
    }

    /// Decodes and checks one received frame; a valid sensor frame updates the latest values.
    pub fn on_frame(&mut self, frame: &CanFrame, now: f64) -> Option<Decoded> {
        let d = self.proto.codec.decode(frame)?;
        if self.sup.on_frame(&d, now) {
            if let Some(pos) = self.proto.sensor_position(&d) {
                self.proto.store_sensors(&d, &mut self.latest);
                self.fresh |= 1 << pos;
            }
        }
        Some(d)
    }

    /// Whether a fresh valid frame of every sensor message arrived since the last tick.
    pub fn complete(&self) -> bool {
        self.fresh == 0x7F
    }

    /// The reference at the current preview step.
    pub fn reference_now(&self) -> [f64; NY] {
        self.controller.reference_at(self.active_ticks as usize)
    }

    /// One control period (the frames are not sent here). `inputs_time`: when the
    /// inputs were complete; `clock` gives the time for the deadline check and exec time.
    pub fn tick(&mut self, inputs_time: f64, clock: &dyn Fn() -> f64) -> Result<TickResult> {
        let complete = self.complete();
        if complete {
            self.sensors = self.latest;
            self.kf.update(Some(&self.sensors));
        } else {
            self.kf.update(None);
        }
        let k = self.active_ticks as usize;
        let (x_hat, road_hat) = (self.x_hat(), self.road_hat());
        self.controller.observe(&x_hat, &road_hat, k, None)?;
        let y_d = self.reference_now();
        let mut pos = [0.0; 4];
        let mut vel = [0.0; 4];
        pos.copy_from_slice(&self.kf.x()[14..18]);
        vel.copy_from_slice(&self.kf.x()[18..22]);
        let t0 = clock();
        let mut action32 = [0.0f32; NU];
        let ok = self.controller.act(&mut action32).is_ok();
        let compute_s = clock() - t0;
        let mut action = [0.0; NU];
        let mut u = [0.0; NU];
        let mut v_des = [0.0; NU];
        for i in 0..NU {
            action[i] = f64::from(action32[i]);
            u[i] = action[i].clamp(-1.0, 1.0) * self.travel;
            v_des[i] = self.lpf.speed_for_demand(pos[i], vel[i], u[i]);
        }
        let now = clock();
        let out = self.sup.step(
            if ok { Some(&v_des[..]) } else { None },
            Some(inputs_time),
            now,
        );
        let frames = self
            .proto
            .command_frames(&out, clock() - inputs_time, self.late_ticks)?;
        let v_sent = self.proto.sent_speeds(&frames[0]).map_or([0.0; 4], |x| x.1);
        let mut u_applied = [0.0; NU];
        for i in 0..NU {
            u_applied[i] = self.lpf.demand_for_speed(pos[i], vel[i], v_sent[i]);
        }
        self.kf.predict(&u_applied);
        let mut active_index = -1;
        if out.state == State::Active {
            active_index = self.active_ticks as i64;
            self.active_ticks += 1;
        }
        self.fresh = 0;
        Ok(TickResult {
            complete,
            output: out,
            frames,
            v_sent,
            action,
            agent_ok: ok,
            u,
            v_desired: v_des,
            u_applied,
            sensors: self.sensors,
            y_d,
            compute_s,
            active_index,
        })
    }

    /// Shutdown frames whose HOST_STATUS carries the real state (see [`Supervisor::shutdown`]).
    pub fn shutdown_frames(
        &mut self,
        now: f64,
        reason: &str,
        clean: bool,
    ) -> Result<[CanFrame; 2]> {
        let out = self.sup.shutdown(now, reason, clean);
        self.proto.command_frames(&out, 0.0, self.late_ticks)
    }

    /// The observation of the last tick, in the agent's units (the layout's order).
    pub fn observation(&self) -> &[f32] {
        self.controller.observation()
    }

    /// The estimated road under the four wheels, m (for logs).
    pub fn road_hat(&self) -> [f64; 4] {
        let mut r = [0.0; 4];
        for (o, v) in r.iter_mut().zip(self.kf.road()) {
            *o = *v;
        }
        r
    }

    /// The state estimate (for logs).
    pub fn x_hat(&self) -> [f64; NX] {
        let mut x = [0.0; NX];
        x.copy_from_slice(self.kf.x());
        x
    }
}
