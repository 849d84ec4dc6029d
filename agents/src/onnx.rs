//! An exported RL policy as an agent: an ONNX graph run on `tract-onnx` (pure Rust, no torch).
//!
//! The graph is the one `taps export POLICY --onnx OUT` writes: it maps the env's
//! raw observation (`(N, obs_dim)` float32, input 0) to the env's action
//! (`(N, 4)` float32 in [−1, 1], output 0), with the observation normalization
//! and the action squashing/clipping inside it. The export also writes the
//! policy's facts into the ONNX metadata (`metadata_props`); the policy refuses a
//! file without them, since the graph alone does not say which observation it
//! reads or whether its normalization is inside:
//!
//! | key | meaning |
//! |---|---|
//! | `taps.format` | `"1"` |
//! | `taps.obs_dim`, `taps.action_dim` | the input and output widths |
//! | `taps.obs_mode`, `taps.preview_steps`, `taps.scaled` | the env options the policy needs |
//! | `taps.obs_normalization` | `"none"` or `"vecnormalize"` (the statistics are in the graph) |
//! | `taps.suites` | comma-separated suites the policy was made for |
//!
//! Other `taps.*` keys (algorithm, source) are kept and shown by [`OnnxPolicy::metadata`].

use std::path::Path;
use std::sync::{Arc, Mutex};

use taps_env_core::{ObsLayout, ObsMode};
use tract_onnx::prelude::*;

use crate::agent::Agent;
use crate::error::{AgentError, Result};
use crate::obs::{ObsChecker, NU};

/// The metadata keys every exported policy carries.
pub const REQUIRED_KEYS: [&str; 8] = [
    "taps.format",
    "taps.obs_dim",
    "taps.action_dim",
    "taps.obs_mode",
    "taps.preview_steps",
    "taps.scaled",
    "taps.obs_normalization",
    "taps.suites",
];

type Plan = TypedSimplePlan<TypedModel>;

/// How many batch sizes keep a plan of their own (beyond that, the symbolic-batch plan runs).
const SIZED_PLANS: usize = 8;

/// The plans built for concrete batch sizes, shared by clones.
type SizedPlans = Arc<Mutex<Vec<(usize, Arc<Plan>)>>>;

/// The facts an exported policy declares in its ONNX metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct OnnxMeta {
    /// Observation width (the graph's input 0 is `(N, obs_dim)`).
    pub obs_dim: usize,
    /// Action width (4).
    pub action_dim: usize,
    /// The env's observation mode.
    pub obs_mode: ObsMode,
    /// The env's preview steps H.
    pub preview_steps: usize,
    /// Whether the env's observation is divided by the nominal scales.
    pub scaled: bool,
    /// `"none"` or `"vecnormalize"`.
    pub obs_normalization: String,
    /// The suites the policy was made for.
    pub suites: Vec<String>,
    /// Every `taps.*` entry, in file order.
    pub entries: Vec<(String, String)>,
}

fn meta_err(path: &str, key: &str, detail: impl Into<String>) -> AgentError {
    AgentError::OnnxMetadata {
        path: path.to_string(),
        key: key.to_string(),
        detail: detail.into(),
    }
}

impl OnnxMeta {
    /// Parses the `taps.*` metadata of a file; `path` names it in errors.
    fn parse(path: &str, props: &[(String, String)]) -> Result<Self> {
        let entries: Vec<(String, String)> = props
            .iter()
            .filter(|(k, _)| k.starts_with("taps."))
            .cloned()
            .collect();
        let get = |key: &str| -> Result<&str> {
            entries
                .iter()
                .find(|(k, _)| k == key)
                .map(|(_, v)| v.as_str())
                .ok_or_else(|| {
                    meta_err(
                        path,
                        key,
                        "missing: not a policy written by `taps export POLICY --onnx OUT` \
                         (its observation options and normalization are unknown)",
                    )
                })
        };
        for key in REQUIRED_KEYS {
            get(key)?;
        }
        if get("taps.format")? != "1" {
            return Err(meta_err(
                path,
                "taps.format",
                format!("{:?} (allowed: \"1\")", get("taps.format")?),
            ));
        }
        let uint = |key: &str, lo: usize| -> Result<usize> {
            let raw = get(key)?;
            raw.trim()
                .parse::<usize>()
                .ok()
                .filter(|v| *v >= lo)
                .ok_or_else(|| meta_err(path, key, format!("{raw:?} (allowed: integer >= {lo})")))
        };
        let obs_dim = uint("taps.obs_dim", 1)?;
        let action_dim = uint("taps.action_dim", 1)?;
        if action_dim != NU {
            return Err(meta_err(
                path,
                "taps.action_dim",
                format!("{action_dim} (allowed: {NU})"),
            ));
        }
        let preview_steps = uint("taps.preview_steps", 0)?;
        let mode_raw = get("taps.obs_mode")?;
        let obs_mode =
            ObsMode::parse(mode_raw).map_err(|e| meta_err(path, "taps.obs_mode", e.to_string()))?;
        let scaled = match get("taps.scaled")?.trim() {
            "true" | "True" | "1" => true,
            "false" | "False" | "0" => false,
            other => {
                return Err(meta_err(
                    path,
                    "taps.scaled",
                    format!("{other:?} (allowed: true, false)"),
                ))
            }
        };
        let obs_normalization = get("taps.obs_normalization")?.trim().to_string();
        if !matches!(obs_normalization.as_str(), "none" | "vecnormalize") {
            return Err(meta_err(
                path,
                "taps.obs_normalization",
                format!("{obs_normalization:?} (allowed: none, vecnormalize)"),
            ));
        }
        let suites = get("taps.suites")?
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(String::from)
            .collect();
        Ok(Self {
            obs_dim,
            action_dim,
            obs_mode,
            preview_steps,
            scaled,
            obs_normalization,
            suites,
            entries,
        })
    }
}

/// An exported policy: raw observation in, env action out, on `tract-onnx`.
///
/// One instance serves any batch size: a plan specialized for one observation
/// (the control loop's case), plans specialized for the first few batch sizes
/// seen (a vector env's batch size is fixed, and tract's kernels are several
/// times faster on a concrete size), and one for a symbolic batch. The plans are
/// shared (`Arc`), so clones are cheap and run in parallel.
#[derive(Debug, Clone)]
pub struct OnnxPolicy {
    single: Arc<Plan>,
    batch: Arc<Plan>,
    typed: Arc<TypedModel>,
    batch_symbol: Symbol,
    sized: SizedPlans,
    meta: OnnxMeta,
    checker: ObsChecker,
    path: String,
}

fn file_err(path: &str, detail: impl std::fmt::Display) -> AgentError {
    AgentError::OnnxFile {
        path: path.to_string(),
        detail: detail.to_string(),
    }
}

impl OnnxPolicy {
    /// Loads `path`: an ONNX file written by `taps export`.
    ///
    /// Errors: [`AgentError::OnnxFile`] for an unreadable, truncated or invalid
    /// file or a graph that is not `(N, obs_dim) → (N, 4)`;
    /// [`AgentError::OnnxMetadata`] for missing or invalid `taps.*` metadata.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let p = path.as_ref();
        let name = p.display().to_string();
        let bytes = std::fs::read(p).map_err(|e| file_err(&name, e))?;
        Self::from_bytes(&bytes, &name)
    }

    /// Loads an ONNX model held in memory; `name` names it in errors.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self> {
        let onnx = tract_onnx::onnx();
        let mut reader = bytes;
        let proto = onnx.proto_model_for_read(&mut reader).map_err(|e| {
            file_err(
                name,
                format!("not a readable ONNX protobuf (truncated or corrupt?): {e}"),
            )
        })?;
        if proto.graph.is_none() {
            return Err(file_err(
                name,
                "the file holds no graph (truncated or not ONNX?)",
            ));
        }
        let props: Vec<(String, String)> = proto
            .metadata_props
            .iter()
            .map(|e| (e.key.clone(), e.value.clone()))
            .collect();
        let meta = OnnxMeta::parse(name, &props)?;
        let model = onnx
            .model_for_proto_model(&proto)
            .map_err(|e| file_err(name, format!("the graph does not load: {e:#}")))?;
        let (typed, batch_symbol, single, batch) = Self::plans(model, &meta).map_err(|e| {
            file_err(
                name,
                format!(
                    "the graph does not map a (N, {}) float32 observation to a (N, {}) action: {e:#}",
                    meta.obs_dim, meta.action_dim
                ),
            )
        })?;
        let layout = ObsLayout::new(meta.obs_mode, meta.preview_steps)
            .map_err(|e| meta_err(name, "taps.preview_steps", e.to_string()))?;
        if layout.dim != meta.obs_dim {
            return Err(meta_err(
                name,
                "taps.obs_dim",
                format!(
                    "{} does not match obs_mode={} with preview_steps={} ({} entries)",
                    meta.obs_dim,
                    meta.obs_mode.name(),
                    meta.preview_steps,
                    layout.dim
                ),
            ));
        }
        let checker = ObsChecker::new(&layout);
        Ok(Self {
            single: Arc::new(single),
            batch: Arc::new(batch),
            typed: Arc::new(typed),
            batch_symbol,
            sized: Arc::new(Mutex::new(Vec::new())),
            meta,
            checker,
            path: name.to_string(),
        })
    }

    fn plans(
        model: InferenceModel,
        meta: &OnnxMeta,
    ) -> TractResult<(TypedModel, Symbol, Plan, Plan)> {
        let n = model.symbols.sym("N");
        let typed = model
            .with_input_fact(0, f32::fact([n.to_dim(), meta.obs_dim.to_dim()]).into())?
            .into_typed()?
            .into_decluttered()?;
        let out = typed.output_fact(0)?;
        let shape_ok = out.datum_type == f32::datum_type()
            && out.shape.rank() == 2
            && out.shape[1] == meta.action_dim.to_dim();
        if !shape_ok {
            return Err(TractError::msg(format!("output 0 is {out:?}")));
        }
        let one = typed
            .concretize_dims(&SymbolValues::default().with(&n, 1))?
            .into_optimized()?
            .into_runnable()?;
        let batch = typed.clone().into_optimized()?.into_runnable()?;
        Ok((typed, n, one, batch))
    }

    /// The plan for `rows` observations: a sized one (built on first use), or the symbolic one.
    fn plan_for(&self, rows: usize) -> Result<Arc<Plan>> {
        // A poisoned lock only means another thread panicked while holding it; the list is still valid.
        let mut sized = self.sized.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, p)) = sized.iter().find(|(n, _)| *n == rows) {
            return Ok(p.clone());
        }
        if sized.len() >= SIZED_PLANS {
            return Ok(self.batch.clone());
        }
        let rows_i64 = i64::try_from(rows)
            .map_err(|_| AgentError::shape("obs", "at most i64::MAX rows", rows))?;
        let plan = self
            .typed
            .concretize_dims(&SymbolValues::default().with(&self.batch_symbol, rows_i64))
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(|e| AgentError::Numerical {
                what: "ONNX policy",
                detail: format!("cannot plan a batch of {rows}: {e:#}"),
            })?;
        let plan = Arc::new(plan);
        sized.push((rows, plan.clone()));
        Ok(plan)
    }

    /// The metadata the file declares.
    pub fn meta(&self) -> &OnnxMeta {
        &self.meta
    }

    /// Every `taps.*` metadata entry.
    pub fn metadata(&self) -> &[(String, String)] {
        &self.meta.entries
    }

    /// The file this policy was loaded from.
    pub fn path(&self) -> &str {
        &self.path
    }

    fn check_rows(&self, obs: &[f32], actions: &[f32]) -> Result<usize> {
        let dim = self.meta.obs_dim;
        if actions.len() % NU != 0 || obs.len() != (actions.len() / NU) * dim {
            return Err(AgentError::shape(
                "obs",
                format!("rows × {dim} entries (the policy's obs_dim), with rows × {NU} actions"),
                format!("{} entries and {} actions", obs.len(), actions.len()),
            ));
        }
        for row in obs.chunks(dim) {
            self.checker.check(row)?;
        }
        Ok(actions.len() / NU)
    }

    fn run(&self, plan: &Plan, rows: usize, obs: &[f32], actions: &mut [f32]) -> Result<()> {
        let err = |e: TractError| AgentError::Numerical {
            what: "ONNX policy",
            detail: format!("{e:#}"),
        };
        let input = Tensor::from_shape(&[rows, self.meta.obs_dim], obs).map_err(err)?;
        let out = plan.run(tvec!(input.into_tvalue())).map_err(err)?;
        let first = out.first().ok_or_else(|| AgentError::Numerical {
            what: "ONNX policy",
            detail: "the graph returned no output".into(),
        })?;
        let view = first.as_slice::<f32>().map_err(err)?;
        if view.len() != actions.len() {
            return Err(AgentError::shape(
                "action",
                format!("{} entries", actions.len()),
                format!("{} entries from the graph", view.len()),
            ));
        }
        if let Some(i) = view.iter().position(|v| !v.is_finite()) {
            return Err(AgentError::Numerical {
                what: "ONNX policy",
                detail: format!(
                    "the graph returned a non-finite action {} at index {i}",
                    view[i]
                ),
            });
        }
        actions.copy_from_slice(view);
        Ok(())
    }

    /// The action for one observation (`obs_dim` entries → 4).
    pub fn action(&self, obs: &[f32], action: &mut [f32]) -> Result<()> {
        crate::obs::check_action(action)?;
        self.check_rows(obs, action)?;
        self.run(&self.single, 1, obs, action)
    }

    /// Actions for a batch (rows × obs_dim → rows × 4), as one graph run.
    pub fn action_rows(&self, obs: &[f32], actions: &mut [f32]) -> Result<()> {
        let rows = self.check_rows(obs, actions)?;
        match rows {
            0 => Ok(()),
            1 => self.run(&self.single, 1, obs, actions),
            _ => {
                let plan = self.plan_for(rows)?;
                self.run(&plan, rows, obs, actions)
            }
        }
    }
}

impl Agent for OnnxPolicy {
    fn act(&mut self, obs: &[f32], action: &mut [f32]) -> Result<()> {
        self.action(obs, action)
    }

    fn obs_dim(&self) -> usize {
        self.meta.obs_dim
    }

    fn name(&self) -> &'static str {
        "ONNX"
    }
}
