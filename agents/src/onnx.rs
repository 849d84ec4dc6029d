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
use crate::onnx_mlp::MlpProgram;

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

/// How far the direct MLP evaluator may differ from tract on the load-time probes (actions are in [−1, 1]).
const PROBE_TOLERANCE: f32 = 1e-5;

/// An exported policy: raw observation in, env action out, on `tract-onnx`.
///
/// One instance serves any batch size: a plan specialized for one observation
/// (the control loop's case), plans specialized for the first few batch sizes
/// seen (a vector env's batch size is fixed, and tract's kernels are several
/// times faster on a concrete size), and one for a symbolic batch. The plans are
/// shared (`Arc`), so clones are cheap and run in parallel.
///
/// An MLP graph runs on a direct evaluator instead (`onnx_mlp`; [`OnnxPolicy::backend`] says
/// which), once it has agreed with tract on probe observations at load. It is faster on one
/// observation, the control loop's case, and it computes a batch row by row with the same
/// arithmetic, so an action does not depend on the batch size (tract's kernels sum in another
/// order for each size).
#[derive(Debug, Clone)]
pub struct OnnxPolicy {
    mlp: Option<MlpProgram>,
    /// Why the single-observation path is tract's, when it is.
    tract_reason: Option<String>,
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
        let compiled = proto
            .graph
            .as_ref()
            .ok_or_else(|| "no graph".to_string())
            .and_then(|g| MlpProgram::compile(g, meta.obs_dim, meta.action_dim));
        let mut policy = Self {
            mlp: None,
            tract_reason: None,
            single: Arc::new(single),
            batch: Arc::new(batch),
            typed: Arc::new(typed),
            batch_symbol,
            sized: Arc::new(Mutex::new(Vec::new())),
            meta,
            checker,
            path: name.to_string(),
        };
        match compiled {
            Ok(program) => match policy.probe(&program) {
                Ok(()) => policy.mlp = Some(program),
                Err(why) => policy.tract_reason = Some(why),
            },
            Err(why) => policy.tract_reason = Some(why),
        }
        Ok(policy)
    }

    /// Runs `program` and tract on a zero observation and on pseudo-random ones; `Err` says where they differ.
    fn probe(&self, program: &MlpProgram) -> std::result::Result<(), String> {
        let dim = self.meta.obs_dim;
        let mut obs = vec![0f32; dim];
        let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
        for round in 0..5 {
            if round > 0 {
                // Observations of every scale the normalization meets: [-2, 2] times 10^(round-2).
                let scale = 10f32.powi(round - 2);
                for v in obs.iter_mut() {
                    state = state
                        .wrapping_mul(6_364_136_223_846_793_005)
                        .wrapping_add(1_442_695_040_888_963_407);
                    *v = ((state >> 40) as f32 / (1u64 << 24) as f32 * 4.0 - 2.0) * scale;
                }
            }
            let (mut want, mut got) = ([0f32; NU], [0f32; NU]);
            self.run(&self.single, 1, &obs, &mut want)
                .map_err(|e| format!("tract failed on a probe: {e}"))?;
            program.run(&obs, &mut got);
            for (j, (a, b)) in got.iter().zip(&want).enumerate() {
                if (a - b).abs() > PROBE_TOLERANCE || !a.is_finite() {
                    return Err(format!(
                        "the direct evaluator gave {a} where tract gave {b} (probe {round}, action {j})"
                    ));
                }
            }
        }
        Ok(())
    }

    /// Which evaluator runs one observation: `"mlp"` (the direct MLP evaluator) or `"tract"`.
    pub fn backend(&self) -> &'static str {
        if self.mlp.is_some() {
            "mlp"
        } else {
            "tract"
        }
    }

    /// Why one observation runs on tract (`None` when it runs on the direct evaluator).
    pub fn tract_reason(&self) -> Option<&str> {
        self.tract_reason.as_deref()
    }

    /// The same policy with every observation on tract (for comparisons and benchmarks).
    pub fn tract_only(mut self) -> Self {
        if self.mlp.take().is_some() {
            self.tract_reason = Some("tract_only() was asked for".into());
        }
        self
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
        finite_action(view)?;
        actions.copy_from_slice(view);
        Ok(())
    }

    /// The action for one observation (`obs_dim` entries → 4).
    pub fn action(&self, obs: &[f32], action: &mut [f32]) -> Result<()> {
        crate::obs::check_action(action)?;
        self.action_rows(obs, action)
    }

    /// Actions for a batch (rows × obs_dim → rows × 4): row by row on the direct evaluator,
    /// or as one graph run on tract.
    pub fn action_rows(&self, obs: &[f32], actions: &mut [f32]) -> Result<()> {
        let rows = self.check_rows(obs, actions)?;
        match (rows, &self.mlp) {
            (0, _) => Ok(()),
            (_, Some(program)) => {
                program.run_rows(obs, self.meta.obs_dim, actions, NU);
                finite_action(actions)
            }
            (1, None) => self.run(&self.single, 1, obs, actions),
            (_, None) => {
                let plan = self.plan_for(rows)?;
                self.run(&plan, rows, obs, actions)
            }
        }
    }
}

/// A non-finite action from the graph is an error, never an output.
fn finite_action(action: &[f32]) -> Result<()> {
    match action.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(AgentError::Numerical {
            what: "ONNX policy",
            detail: format!(
                "the graph returned a non-finite action {} at index {i}",
                action[i]
            ),
        }),
        None => Ok(()),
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

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> Vec<u8> {
        let path = format!(
            "{}/../py/taps_gym/data/policies/{name}/policy.onnx",
            env!("CARGO_MANIFEST_DIR")
        );
        std::fs::read(path).unwrap()
    }

    #[test]
    fn the_probe_rejects_a_program_of_another_graph() {
        // Two policies of the same shape: the program of one must fail the other's probes.
        let ppo = OnnxPolicy::from_bytes(&shipped("ppo"), "ppo").unwrap();
        let robust = OnnxPolicy::from_bytes(&shipped("ppo-robust"), "ppo-robust").unwrap();
        let program = ppo.mlp.clone().expect("ppo runs on the direct evaluator");
        assert!(ppo.probe(&program).is_ok());
        let why = robust.probe(&program).unwrap_err();
        assert!(why.contains("where tract gave"), "{why}");
    }
}
