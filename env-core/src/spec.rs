//! [`SimSpec`]: every option of an env in one place, with its type, default,
//! allowed range, unit and one line of documentation ([`OPTIONS`]).
//!
//! A spec is plain data (serde: JSON and TOML). [`SimSpec::from_value`] checks
//! the keys (an unknown key names the closest valid one) and the types, and
//! [`SimSpec::build`] turns it into the [`SimConfig`] of a batch. The Python
//! bindings only convert a dict into a [`serde_json::Value`] and back; the
//! Python keyword list, the stubs, the env docstring, the suite key sets and
//! the options table of `docs/model.md` are all derived from [`OPTIONS`].

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::discretize::RoadHold;
use crate::error::{EnvError, Result};
use crate::observation::{ObsMode, MAX_PREVIEW_STEPS};
use crate::params::{VehicleParams, PARAM_NAMES};
use crate::randomize::{Distribution, Randomization};
use crate::reference::{CustomReference, Reference};
use crate::reward::CostWeights;
use crate::road::{Profile, Road, Tracks};
use crate::scenario::{Scenario, DEFAULT_DURATION};
use crate::sim::{AutoReset, Plant, SimConfig};

/// Default memory budget of one batch, GiB (the `memory_limit` option).
pub const DEFAULT_MEMORY_LIMIT_GIB: f64 = 16.0;

/// Most worker threads a batch may ask for.
pub const MAX_THREADS: usize = 1024;

/// One option of an env: what [`OPTIONS`] lists.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct OptionInfo {
    /// The keyword.
    pub name: &'static str,
    /// Its Python type, as written in the stubs.
    pub kind: &'static str,
    /// Its default, as a Python literal.
    pub default: &'static str,
    /// The allowed values (the text of the error on a bad value).
    pub allowed: &'static str,
    /// Unit, empty when there is none.
    pub unit: &'static str,
    /// One line of documentation.
    pub doc: &'static str,
    /// May be set in a suite's `[suite]` table.
    pub suite: bool,
    /// May be set in a suite's `[[scenario]]` table.
    pub scenario: bool,
    /// Set by the env class itself (the scenario argument, the batch size, the reset mode),
    /// not passed as a keyword option.
    pub fixed_by_env: bool,
}

const fn opt(
    name: &'static str,
    kind: &'static str,
    default: &'static str,
    allowed: &'static str,
    unit: &'static str,
    doc: &'static str,
) -> OptionInfo {
    OptionInfo {
        name,
        kind,
        default,
        allowed,
        unit,
        doc,
        suite: false,
        scenario: false,
        fixed_by_env: false,
    }
}

const fn in_suite(mut o: OptionInfo) -> OptionInfo {
    o.suite = true;
    o
}

const fn in_scenario(mut o: OptionInfo) -> OptionInfo {
    o.scenario = true;
    o
}

const fn fixed(mut o: OptionInfo) -> OptionInfo {
    o.fixed_by_env = true;
    o
}

/// Every env option, in the order of the docs.
pub const OPTIONS: &[OptionInfo] = &[
    fixed(opt(
        "scenario",
        "str",
        "'single-side/zero'",
        "\"{road}/{reference}\", e.g. \"iso-c/step\"",
        "",
        "The road and the attitude reference.",
    )),
    fixed(opt(
        "num_envs",
        "int",
        "1",
        "an integer >= 1",
        "",
        "Cars in the batch (the vector envs).",
    )),
    in_suite(opt(
        "dt",
        "float",
        "0.01",
        "a finite number > 0 with omega_c * dt <= 1",
        "s",
        "Sample time of the env.",
    )),
    in_scenario(opt(
        "duration",
        "float | None",
        "None",
        "a finite number of seconds >= dt, or None for the scenario's default (15 s)",
        "s",
        "Episode length; the episode is truncated after it.",
    )),
    opt(
        "road_hold",
        "str",
        "'foh'",
        "'foh' or 'zoh'",
        "",
        "How the plant holds the road between samples (first- or zero-order hold).",
    ),
    opt(
        "obs_mode",
        "str",
        "'full'",
        "'full' or 'sensor'",
        "",
        "What the observation holds: the full state and previews, or what the car measures.",
    ),
    opt(
        "preview_steps",
        "int",
        "20",
        "an integer >= 0 and <= 1000",
        "steps",
        "H: the reference (and road) previews cover steps k..k+H.",
    ),
    opt(
        "scaled",
        "bool",
        "False",
        "True or False",
        "",
        "Divide the observation by its nominal scales.",
    ),
    opt(
        "q",
        "list[float] | None",
        "None",
        "6 finite weights >= 0 on [z, z_ddot, theta, theta_ddot, phi, phi_ddot], or None",
        "",
        "Diagonal of the tracking weight Q of the reward (None: the paper's).",
    ),
    opt(
        "r",
        "list[float] | None",
        "None",
        "4 finite weights >= 0, or None",
        "1/m^2",
        "Diagonal of the control weight R of the reward (None: the paper's).",
    ),
    in_scenario(in_suite(opt(
        "preset",
        "str",
        "'default'",
        "'default' or 'vehicle'",
        "",
        "The vehicle parameter set the overrides in `params` apply to.",
    ))),
    in_scenario(in_suite(opt(
        "params",
        "dict[str, float | None] | None",
        "None",
        "vehicle parameter names (m_b, k_s, speed, ...) with their values",
        "SI",
        "Overrides of the preset's vehicle parameters.",
    ))),
    in_scenario(opt(
        "road_options",
        "dict[str, Any] | None",
        "None",
        "the options of the scenario's road (amplitude, wavelength, height, path, ...)",
        "",
        "Options of the road, e.g. {'amplitude': 0.03} or {'path': 'road.csv'}.",
    )),
    in_scenario(opt(
        "reference_options",
        "dict[str, Any] | None",
        "None",
        "the options of the scenario's reference (z, theta, phi, t_step, period, positions)",
        "",
        "Options of the reference, e.g. {'t_step': 2.0} or {'positions': array (T, 3)}.",
    )),
    fixed(opt(
        "autoreset",
        "str",
        "'disabled'",
        "'disabled', 'next_step' or 'same_step'",
        "",
        "What happens at the end of an episode in a batch (set by the env class).",
    )),
    opt(
        "threads",
        "int | None",
        "None",
        "an integer >= 1 and <= 1024, or None for all cores",
        "",
        "Worker threads for large batches.",
    ),
    in_scenario(in_suite(opt(
        "randomize",
        "dict[str, tuple[str, float, float]] | None",
        "None",
        "parameter names with (\"uniform\" | \"scale\", low, high)",
        "",
        "Per-car parameters drawn at every reset (domain randomization).",
    ))),
    in_scenario(in_suite(opt(
        "plant",
        "str",
        "'linear'",
        "'linear' or 'nonlinear'",
        "",
        "The plant: the paper's linear model or the large-angle nonlinear one.",
    ))),
    in_scenario(in_suite(opt(
        "plant_options",
        "dict[str, Any] | None",
        "None",
        "options of the nonlinear plant (gravity, suspension_stroke, end_stop_stiffness, actuator_accel_limit, actuator_delay, imu_noise, imu_bias, substeps)",
        "",
        "Options of the nonlinear plant.",
    ))),
    opt(
        "memory_limit",
        "float",
        "16.0",
        "a finite number > 0",
        "GiB",
        "Largest memory a batch may allocate; a larger configuration raises ConfigError.",
    ),
];

/// The option called `name`.
pub fn option(name: &str) -> Option<&'static OptionInfo> {
    OPTIONS.iter().find(|o| o.name == name)
}

/// The names of every option.
pub fn option_names() -> Vec<&'static str> {
    OPTIONS.iter().map(|o| o.name).collect()
}

/// Levenshtein distance of two short strings.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != *cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

/// The valid name closest to `name`, when it is close enough to be a likely typo.
pub fn closest<'a>(name: &str, valid: &[&'a str]) -> Option<&'a str> {
    let (best, d) = valid
        .iter()
        .map(|v| (*v, edit_distance(name, v)))
        .min_by_key(|(_, d)| *d)?;
    (d <= (name.chars().count() / 3).max(2)).then_some(best)
}

/// An [`EnvError::UnknownName`] that lists `valid` and suggests the closest name.
pub fn unknown(kind: &'static str, name: &str, valid: &[&str]) -> EnvError {
    let list = valid.join(", ");
    EnvError::UnknownName {
        kind,
        name: name.into(),
        valid: match closest(name, valid) {
            Some(c) => format!("{list} (did you mean `{c}`?)"),
            None => list,
        },
    }
}

/// Every option of an env, as plain data. `Default` gives the documented defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimSpec {
    /// `"{road}/{reference}"`.
    pub scenario: String,
    /// Cars in the batch.
    pub num_envs: usize,
    /// Sample time, s.
    pub dt: f64,
    /// Episode length, s (`None`: [`DEFAULT_DURATION`]).
    pub duration: Option<f64>,
    /// `"foh"` or `"zoh"`.
    pub road_hold: String,
    /// `"full"` or `"sensor"`.
    pub obs_mode: String,
    /// Preview horizon H.
    pub preview_steps: usize,
    /// Scaled observations.
    pub scaled: bool,
    /// Diagonal of Q (6).
    pub q: Option<Vec<f64>>,
    /// Diagonal of R (4).
    pub r: Option<Vec<f64>>,
    /// Parameter preset.
    pub preset: String,
    /// Parameter overrides (`None` only for `speed_limit`: no limit).
    pub params: BTreeMap<String, Option<f64>>,
    /// Road options.
    pub road_options: Map<String, Value>,
    /// Reference options.
    pub reference_options: Map<String, Value>,
    /// `"disabled"`, `"next_step"` or `"same_step"`.
    pub autoreset: String,
    /// Worker threads.
    pub threads: Option<usize>,
    /// Randomized parameters: name → (kind, low, high).
    pub randomize: BTreeMap<String, (String, f64, f64)>,
    /// `"linear"` or `"nonlinear"`.
    pub plant: String,
    /// Nonlinear plant options.
    pub plant_options: Map<String, Value>,
    /// Memory budget of the batch, GiB.
    pub memory_limit: f64,
}

impl Default for SimSpec {
    fn default() -> Self {
        Self {
            scenario: "single-side/zero".into(),
            num_envs: 1,
            dt: 0.01,
            duration: None,
            road_hold: "foh".into(),
            obs_mode: "full".into(),
            preview_steps: 20,
            scaled: false,
            q: None,
            r: None,
            preset: "default".into(),
            params: BTreeMap::new(),
            road_options: Map::new(),
            reference_options: Map::new(),
            autoreset: "disabled".into(),
            threads: None,
            randomize: BTreeMap::new(),
            plant: "linear".into(),
            plant_options: Map::new(),
            memory_limit: DEFAULT_MEMORY_LIMIT_GIB,
        }
    }
}

fn show(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 80 {
        format!("{}...", s.chars().take(77).collect::<String>())
    } else {
        s
    }
}

/// `v` as a `T`, or an error naming `field` with the allowed values.
/// Non-finite floats arrive as the strings `"nan"`, `"inf"` and `"-inf"` (JSON has no such
/// numbers), so they are rejected here with the field's name instead of read as `None`.
fn typed<T: DeserializeOwned>(field: &str, v: &Value, allowed: &str) -> Result<T> {
    T::deserialize(v).map_err(|_| match v {
        Value::String(s) if matches!(s.as_str(), "nan" | "inf" | "-inf") => {
            EnvError::invalid(field, s, format!("a finite number; {allowed}"))
        }
        _ => EnvError::invalid(field, show(v), allowed),
    })
}

fn allowed_of(name: &str) -> &'static str {
    option(name).map_or("", |o| o.allowed)
}

/// `null` for an optional dict is an empty dict.
fn object(field: &str, v: &Value) -> Result<Map<String, Value>> {
    match v {
        Value::Null => Ok(Map::new()),
        Value::Object(m) => Ok(m.clone()),
        other => Err(EnvError::invalid(field, show(other), "a dict, or None")),
    }
}

impl SimSpec {
    /// A spec from a JSON object of options (the bindings' dict). Absent keys keep their
    /// defaults; an unknown key is an [`EnvError::UnknownName`] suggesting the closest.
    pub fn from_value(v: &Value) -> Result<Self> {
        let Value::Object(map) = v else {
            return Err(EnvError::invalid("options", show(v), "a dict of options"));
        };
        let mut s = Self::default();
        let names = option_names();
        for (key, v) in map {
            let a = allowed_of(key);
            match key.as_str() {
                "scenario" => s.scenario = typed(key, v, a)?,
                "num_envs" => s.num_envs = typed(key, v, a)?,
                "dt" => s.dt = typed(key, v, a)?,
                "duration" => s.duration = typed(key, v, a)?,
                "road_hold" => s.road_hold = typed(key, v, a)?,
                "obs_mode" => s.obs_mode = typed(key, v, a)?,
                "preview_steps" => s.preview_steps = typed(key, v, a)?,
                "scaled" => s.scaled = typed(key, v, a)?,
                "q" => s.q = typed(key, v, a)?,
                "r" => s.r = typed(key, v, a)?,
                "preset" => s.preset = typed(key, v, a)?,
                "params" => {
                    s.params = BTreeMap::new();
                    for (k, pv) in object(key, v)? {
                        let value = typed(&k, &pv, "a real number")?;
                        s.params.insert(k, value);
                    }
                }
                "road_options" => s.road_options = object(key, v)?,
                "reference_options" => s.reference_options = object(key, v)?,
                "autoreset" => s.autoreset = typed(key, v, a)?,
                "threads" => s.threads = typed(key, v, a)?,
                "randomize" => {
                    s.randomize = BTreeMap::new();
                    for (k, rv) in object(key, v)? {
                        let value = typed(
                            &format!("randomize.{k}"),
                            &rv,
                            "a tuple (\"uniform\" | \"scale\", low, high)",
                        )?;
                        s.randomize.insert(k, value);
                    }
                }
                "plant" => s.plant = typed(key, v, a)?,
                "plant_options" => s.plant_options = object(key, v)?,
                "memory_limit" => s.memory_limit = typed(key, v, a)?,
                other => return Err(unknown("option", other, &names)),
            }
        }
        s.check_ranges()?;
        Ok(s)
    }

    /// A spec from TOML text (the same keys as the Python options).
    pub fn from_toml(text: &str) -> Result<Self> {
        let v: Value = toml::from_str(text).map_err(|e| EnvError::invalid("toml", e, "TOML"))?;
        Self::from_value(&v)
    }

    /// A spec from JSON text.
    pub fn from_json(text: &str) -> Result<Self> {
        let v: Value =
            serde_json::from_str(text).map_err(|e| EnvError::invalid("json", e, "JSON"))?;
        Self::from_value(&v)
    }

    /// The spec as a JSON object (every option, defaults included).
    pub fn to_value(&self) -> Result<Value> {
        serde_json::to_value(self).map_err(|e| EnvError::Numerical {
            what: "spec serialization",
            detail: e.to_string(),
        })
    }

    /// The spec as TOML text (`None` options are left out).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| EnvError::Numerical {
            what: "spec serialization",
            detail: e.to_string(),
        })
    }

    fn check_ranges(&self) -> Result<()> {
        if self.num_envs < 1 {
            return Err(EnvError::invalid(
                "num_envs",
                self.num_envs,
                allowed_of("num_envs"),
            ));
        }
        if self.preview_steps > MAX_PREVIEW_STEPS {
            return Err(EnvError::invalid(
                "preview_steps",
                self.preview_steps,
                allowed_of("preview_steps"),
            ));
        }
        if let Some(t) = self.threads.filter(|t| !(1..=MAX_THREADS).contains(t)) {
            return Err(EnvError::invalid("threads", t, allowed_of("threads")));
        }
        if !(self.memory_limit.is_finite() && self.memory_limit > 0.0) {
            return Err(EnvError::invalid(
                "memory_limit",
                self.memory_limit,
                allowed_of("memory_limit"),
            ));
        }
        Ok(())
    }

    /// The batch configuration and its size.
    pub fn build(&self) -> Result<(SimConfig, usize)> {
        self.check_ranges()?;
        let mut weights = CostWeights::default();
        if let Some(q) = &self.q {
            weights.q = <[f64; 6]>::try_from(q.as_slice()).map_err(|_| {
                EnvError::invalid("q", format!("{} entries", q.len()), allowed_of("q"))
            })?;
        }
        if let Some(r) = &self.r {
            weights.r = <[f64; 4]>::try_from(r.as_slice()).map_err(|_| {
                EnvError::invalid("r", format!("{} entries", r.len()), allowed_of("r"))
            })?;
        }
        let autoreset = match self.autoreset.as_str() {
            "disabled" => AutoReset::Disabled,
            "next_step" => AutoReset::NextStep,
            "same_step" => AutoReset::SameStep,
            other => {
                return Err(unknown(
                    "autoreset mode",
                    other,
                    &["disabled", "next_step", "same_step"],
                ))
            }
        };
        let cfg = SimConfig {
            params: params_from(&self.preset, &self.params)?,
            dt: self.dt,
            road_hold: RoadHold::parse(&self.road_hold)?,
            scenario: scenario_from(
                &self.scenario,
                self.duration,
                &self.road_options,
                &self.reference_options,
                self.dt,
            )?,
            obs_mode: ObsMode::parse(&self.obs_mode)?,
            preview_steps: self.preview_steps,
            scaled: self.scaled,
            weights,
            autoreset,
            threads: self.threads,
            randomize: randomization_from(&self.randomize)?,
            plant: plant_from(&self.plant, &self.plant_options)?,
            memory_limit: (self.memory_limit * (1u64 << 30) as f64) as usize,
        };
        Ok((cfg, self.num_envs))
    }
}

/// Vehicle parameters: a preset with overrides by name (`speed_limit: None` removes the limit).
pub fn params_from(
    preset: &str,
    overrides: &BTreeMap<String, Option<f64>>,
) -> Result<VehicleParams> {
    let mut p = match preset {
        "default" => VehicleParams::default(),
        "vehicle" => VehicleParams::vehicle(),
        other => return Err(unknown("parameter preset", other, &["default", "vehicle"])),
    };
    for (name, value) in overrides {
        if !PARAM_NAMES.contains(&name.as_str()) {
            return Err(unknown("parameter", name, PARAM_NAMES));
        }
        match (name.as_str(), value) {
            ("speed_limit", None) => p.speed_limit = None,
            (_, None) => return Err(EnvError::invalid(name.clone(), "None", "a real number")),
            (_, Some(v)) => p.set(name, *v)?,
        }
    }
    Ok(p)
}

fn check_keys(o: &Map<String, Value>, what: &'static str, allowed: &[&str]) -> Result<()> {
    match o.keys().find(|k| !allowed.contains(&k.as_str())) {
        Some(k) if allowed.is_empty() => Err(EnvError::UnknownName {
            kind: what,
            name: k.clone(),
            valid: "none".into(),
        }),
        Some(k) => Err(unknown(what, k, allowed)),
        None => Ok(()),
    }
}

fn get_f64(o: &Map<String, Value>, prefix: &str, key: &str) -> Result<Option<f64>> {
    o.get(key)
        .map(|v| typed(&format!("{prefix}.{key}"), v, "a real number"))
        .transpose()
}

fn road_from(name: &str, o: &Map<String, Value>) -> Result<Road> {
    const P: &str = "road_options";
    if name == "profile" {
        check_keys(o, "road option", &["path"])?;
        let path: PathBuf = match o.get("path") {
            Some(v) => typed(&format!("{P}.path"), v, "a CSV file of x,left,right")?,
            None => {
                return Err(EnvError::invalid(
                    "road_options.path",
                    "missing",
                    "a CSV file of x,left,right",
                ))
            }
        };
        return Ok(Road::Profile(Arc::new(Profile::read_csv(&path)?)));
    }
    let mut road = Road::parse(name)?;
    match &mut road {
        Road::Flat | Road::Profile(_) => check_keys(o, "road option", &[])?,
        Road::Sine {
            amplitude,
            wavelength,
        }
        | Road::SingleSide {
            amplitude,
            wavelength,
        } => {
            check_keys(o, "road option", &["amplitude", "wavelength"])?;
            if let Some(v) = get_f64(o, P, "amplitude")? {
                *amplitude = v;
            }
            if let Some(v) = get_f64(o, P, "wavelength")? {
                *wavelength = v;
            }
        }
        Road::Iso {
            independent_tracks, ..
        } => {
            check_keys(o, "road option", &["independent_tracks"])?;
            if let Some(v) = o.get("independent_tracks") {
                *independent_tracks = typed("road_options.independent_tracks", v, "True or False")?;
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
            for (k, slot) in [
                ("height", height),
                ("length", length),
                ("position", position),
            ] {
                if let Some(v) = get_f64(o, P, k)? {
                    *slot = v;
                }
            }
            if let Some(v) = o.get("tracks") {
                let t: String = typed("road_options.tracks", v, "'both', 'left' or 'right'")?;
                *tracks = Tracks::parse(&t)?;
            }
        }
    }
    road.validate()?;
    Ok(road)
}

fn rows3(o: &Map<String, Value>, key: &str) -> Result<Option<Vec<[f64; 3]>>> {
    o.get(key)
        .map(|v| {
            typed(
                &format!("reference_options.{key}"),
                v,
                "an array of shape (T, 3)",
            )
        })
        .transpose()
}

fn reference_from(name: &str, o: &Map<String, Value>, dt: f64) -> Result<Reference> {
    const P: &str = "reference_options";
    if name == "custom" {
        check_keys(o, "reference option", &["positions", "accelerations"])?;
        let positions = rows3(o, "positions")?.ok_or_else(|| {
            EnvError::invalid(
                "reference_options.positions",
                "missing",
                "an array of shape (T, 3): z, theta, phi",
            )
        })?;
        let custom = CustomReference::new(positions, rows3(o, "accelerations")?, dt)?;
        return Ok(Reference::Custom(Arc::new(custom)));
    }
    let mut r = Reference::parse(name)?;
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
                if let Some(v) = get_f64(o, P, k)? {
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
                if let Some(v) = get_f64(o, P, k)? {
                    *slot = v;
                }
            }
        }
    }
    r.validate()?;
    Ok(r)
}

/// A reference from its compact spec `NAME[:key=value,...]`, the keys and numbers of
/// `reference_options`: `sine:theta=0.05,phi=0.05,z=0` is a 0.05 rad roll and pitch sine
/// without heave, `step:t_step=2`. What the deploy runtime's `--reference` takes.
pub fn reference_from_spec(spec: &str, dt: f64) -> Result<Reference> {
    reference_from_spec_and_options(spec, &Map::new(), dt)
}

/// A reference from its compact spec and `reference_options` (the spec's own options win):
/// what the Python deploy loop's `reference` and `reference_options` give together. Only
/// `options` can hold the arrays of a `custom` reference.
pub fn reference_from_spec_and_options(
    spec: &str,
    options: &Map<String, Value>,
    dt: f64,
) -> Result<Reference> {
    const FORM: &str = "NAME[:key=value,...] with real numbers, e.g. sine:theta=0.05,phi=0.05,z=0";
    let (name, opts) = spec.split_once(':').unwrap_or((spec, ""));
    let mut o = options.clone();
    for item in opts.split(',').filter(|s| !s.trim().is_empty()) {
        let (k, v) = item.split_once('=').ok_or_else(|| {
            EnvError::invalid(format!("reference.{}", item.trim()), "no value", FORM)
        })?;
        let x: f64 = v
            .trim()
            .parse()
            .map_err(|_| EnvError::invalid(format!("reference.{}", k.trim()), v.trim(), FORM))?;
        if !x.is_finite() {
            return Err(EnvError::invalid(
                format!("reference.{}", k.trim()),
                x,
                "a finite number",
            ));
        }
        o.insert(k.trim().to_string(), Value::from(x));
    }
    if name.trim() == "custom" && options.is_empty() {
        return Err(EnvError::invalid(
            "reference",
            spec,
            "zero, step or sine (a custom reference needs arrays)",
        ));
    }
    reference_from(name.trim(), &o, dt)
}

/// A scenario from its name and options.
pub fn scenario_from(
    name: &str,
    duration: Option<f64>,
    road_options: &Map<String, Value>,
    reference_options: &Map<String, Value>,
    dt: f64,
) -> Result<Scenario> {
    let Some((road, reference)) = name.split_once('/') else {
        // Scenario::parse words the error and lists the valid names.
        return Scenario::parse(name);
    };
    let s = Scenario {
        road: road_from(road, road_options)?,
        reference: reference_from(reference, reference_options, dt)?,
        duration: duration.unwrap_or(DEFAULT_DURATION),
    };
    s.validate()?;
    Ok(s)
}

/// The options of the nonlinear plant.
pub const PLANT_OPTIONS: &[&str] = &[
    "gravity",
    "suspension_stroke",
    "end_stop_stiffness",
    "actuator_accel_limit",
    "actuator_delay",
    "imu_noise",
    "imu_bias",
    "substeps",
];

fn plant_from(name: &str, o: &Map<String, Value>) -> Result<Plant> {
    const P: &str = "plant_options";
    let mut plant = Plant::parse(name)?;
    match &mut plant {
        Plant::Linear => {
            check_keys(o, "plant option (the linear plant has none)", &[])?;
        }
        Plant::Nonlinear(np) => {
            check_keys(o, "plant option", PLANT_OPTIONS)?;
            for (k, slot) in [
                ("gravity", &mut np.gravity),
                ("suspension_stroke", &mut np.suspension_stroke),
                ("end_stop_stiffness", &mut np.end_stop_stiffness),
                ("actuator_delay", &mut np.actuator_delay),
            ] {
                if let Some(v) = get_f64(o, P, k)? {
                    *slot = v;
                }
            }
            if let Some(v) = o.get("actuator_accel_limit") {
                np.actuator_accel_limit = typed(
                    "plant_options.actuator_accel_limit",
                    v,
                    "a finite number > 0 (m/s^2), or None",
                )?;
            }
            for (k, slot) in [
                ("imu_noise", &mut np.imu_noise),
                ("imu_bias", &mut np.imu_bias),
            ] {
                if let Some(v) = o.get(k) {
                    *slot = typed(
                        &format!("{P}.{k}"),
                        v,
                        "3 numbers: attitude, rate, acceleration",
                    )?;
                }
            }
            if let Some(v) = o.get("substeps") {
                np.substeps = typed("plant_options.substeps", v, "an integer >= 1")?;
            }
        }
    }
    Ok(plant)
}

fn randomization_from(d: &BTreeMap<String, (String, f64, f64)>) -> Result<Randomization> {
    let mut out = Randomization::default();
    for (name, (kind, low, high)) in d {
        let dist = Distribution::parse(kind, *low, *high, name)?;
        out.params.push((name.clone(), dist));
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn misspelt_option_suggests_the_closest() {
        let e = SimSpec::from_value(&json!({"prevew_steps": 3})).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("`prevew_steps`"), "{msg}");
        assert!(msg.contains("did you mean `preview_steps`?"), "{msg}");
        assert!(msg.contains("road_options"), "{msg}");
        assert!(matches!(e, EnvError::UnknownName { kind: "option", .. }));
    }

    #[test]
    fn compact_reference_specs_set_the_options_or_name_the_bad_one() {
        let r = reference_from_spec("sine:theta=0.05,phi=0.05,z=0", 0.01).unwrap();
        assert_eq!(
            r,
            Reference::Sine {
                z: 0.0,
                theta: 0.05,
                phi: 0.05,
                period: 2.0
            }
        );
        assert_eq!(
            reference_from_spec("step", 0.01).unwrap(),
            Reference::paper_step()
        );
        let r = reference_from_spec("step: t_step = 2 ", 0.01).unwrap();
        assert!(matches!(r, Reference::Step { t_step, .. } if t_step == 2.0));
        for (bad, field) in [
            ("sine:theta=nan", "reference.theta"),
            ("sine:theta=inf", "reference.theta"),
            ("sine:theta=x", "reference.theta"),
            ("sine:theta", "reference.theta"),
            ("sine:period=0", "reference.period"),
            ("sine:amp=1", "amp"),
            ("zero:z=1", "z"),
            ("custom", "reference"),
            ("ramp", "ramp"),
        ] {
            let msg = reference_from_spec(bad, 0.01).unwrap_err().to_string();
            assert!(msg.contains(field), "{bad}: {msg}");
        }
    }

    #[test]
    fn the_spec_options_override_the_reference_options() {
        let mut o = Map::new();
        o.insert("theta".into(), Value::from(0.1));
        o.insert("phi".into(), Value::from(0.02));
        let r = reference_from_spec_and_options("sine:theta=0.05", &o, 0.01).unwrap();
        assert_eq!(
            r,
            Reference::Sine {
                z: 0.05,
                theta: 0.05,
                phi: 0.02,
                period: 2.0
            }
        );
        // Only the options can hold a custom reference's arrays.
        let mut c = Map::new();
        c.insert(
            "positions".into(),
            serde_json::json!([[0.0, 0.0, 0.0], [0.0, 0.1, 0.0]]),
        );
        let custom = reference_from_spec_and_options("custom", &c, 0.01).unwrap();
        assert!(matches!(custom, Reference::Custom(_)));
        let bad = reference_from_spec_and_options("sine:amp=1", &o, 0.01).unwrap_err();
        assert!(bad.to_string().contains("amp"), "{bad}");
    }

    #[test]
    fn far_names_get_no_suggestion() {
        assert_eq!(closest("zzzzzzzzzz", &["dt", "plant"]), None);
        assert_eq!(closest("palnt", &["dt", "plant"]), Some("plant"));
        assert_eq!(edit_distance("kitten", "sitting"), 3);
    }

    #[test]
    fn every_option_has_a_field_and_the_default_round_trips() {
        let v = SimSpec::default().to_value().unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        let mut names = option_names();
        names.sort_unstable();
        let mut keys = keys.clone();
        keys.sort_unstable();
        assert_eq!(keys, names);
        assert_eq!(SimSpec::from_value(&v).unwrap(), SimSpec::default());
    }

    #[test]
    fn toml_and_json_round_trip() {
        let s = SimSpec::from_value(&json!({
            "scenario": "iso-c/step", "dt": 0.005, "preview_steps": 7,
            "params": {"m_b": 160.0}, "randomize": {"k_s": ["scale", 0.8, 1.2]},
            "plant": "nonlinear", "plant_options": {"actuator_delay": 0.01}
        }))
        .unwrap();
        assert_eq!(SimSpec::from_toml(&s.to_toml().unwrap()).unwrap(), s);
        let json = serde_json::to_string(&s).unwrap();
        assert_eq!(SimSpec::from_json(&json).unwrap(), s);
        let (cfg, n) = s.build().unwrap();
        assert_eq!(n, 1);
        assert_eq!(cfg.params.m_b, 160.0);
        assert_eq!(cfg.preview_steps, 7);
    }

    #[test]
    fn a_wrong_type_names_the_field_and_range() {
        let e = SimSpec::from_value(&json!({"preview_steps": 2.5})).unwrap_err();
        assert!(
            matches!(&e, EnvError::InvalidParameter { field, allowed, .. } if field == "preview_steps" && allowed.contains("<= 1000")),
            "{e}"
        );
        let e = SimSpec::from_value(&json!({"duration": "nan"})).unwrap_err();
        assert!(matches!(&e, EnvError::InvalidParameter { field, .. } if field == "duration"));
        let e = SimSpec::from_value(&json!({"params": {"m_bb": 1.0}}))
            .unwrap()
            .build()
            .unwrap_err();
        assert!(e.to_string().contains("did you mean `m_b`?"), "{e}");
        let e = SimSpec::from_value(
            &json!({"scenario": "sine/zero", "road_options": {"amplitud": 1.0}}),
        )
        .unwrap()
        .build()
        .unwrap_err();
        assert!(e.to_string().contains("did you mean `amplitude`?"), "{e}");
    }
}
