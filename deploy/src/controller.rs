//! The host's controller: the agent, built from the model, and the observation it reads,
//! built from the estimate and the scenario spec's previews (no simulator).
//!
//! One implementation for both loops: the `taps-deploy` binary's [`crate::Host`] holds one,
//! and the Python loop reaches the same code through `taps_gym._core.DeployController`.

use std::path::Path;
use std::sync::Arc;

use taps_agents::{Agent, ControlModel};
use taps_env_core::model::{NU, NX, NY};
use taps_env_core::road::{Profile, RoadStream};
use taps_env_core::{CostWeights, ObsLayout, ObsMode, Reference, Road, VehicleParams};

use crate::error::{DeployError, Result};
use crate::host::{agent_preview_steps, build_agent, onnx_policy, HostConfig};

/// The agent and its observation: state estimate, reference preview, road preview.
pub struct Controller {
    agent: Box<dyn Agent>,
    layout: ObsLayout,
    obs: Vec<f32>,
    /// 1 / the layout's nominal scales, for a policy that reads `scaled` observations.
    obs_unscale: Option<Vec<f32>>,
    /// y_d(k) for k = 0 .. duration/dt + H + 1.
    reference: Vec<[f64; NY]>,
    /// Without a profile: hold the estimated road over the preview (else zero).
    hold_road: bool,
    /// The road profile's stream (None: the estimated road or zero over the preview).
    road: Option<RoadStream>,
}

impl std::fmt::Debug for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Controller")
            .field("agent", &self.agent.name())
            .field("preview_steps", &self.layout.preview_steps)
            .field("scaled", &self.obs_unscale.is_some())
            .finish()
    }
}

impl Controller {
    /// The agent of `cfg.agent` on the model of `params` and `cfg.dt`, with previews of
    /// `reference` (and `cfg.road_profile`) over `cfg.duration`; `cfg.reference` is not read.
    /// `scaled`: the agent reads the layout's scaled observation (an ONNX policy's metadata
    /// decides for itself).
    pub fn new(
        cfg: &HostConfig,
        params: &VehicleParams,
        reference: &Reference,
        scaled: bool,
    ) -> Result<Self> {
        if !(cfg.dt.is_finite() && cfg.dt > 0.0) {
            return Err(DeployError::invalid(
                "dt",
                cfg.dt,
                "a finite number > 0 (s)",
            ));
        }
        if !(cfg.duration.is_finite() && cfg.duration > 0.0 && cfg.duration <= 86_400.0) {
            return Err(DeployError::invalid(
                "duration",
                cfg.duration,
                "a finite number in (0, 86400] s",
            ));
        }
        let hold_road = match cfg.road_preview.as_str() {
            "hold" => true,
            "zero" => false,
            other => return Err(DeployError::invalid("road_preview", other, "hold, zero")),
        };
        let cm = ControlModel::new(params, cfg.dt, &CostWeights::default())?;
        let (layout, agent, scaled): (ObsLayout, Box<dyn Agent>, bool) =
            match onnx_policy(&cfg.agent)? {
                Some(policy) => {
                    let layout = ObsLayout::new(ObsMode::Full, policy.meta().preview_steps)?;
                    let scaled = policy.meta().scaled;
                    (layout, Box::new(policy), scaled)
                }
                None => {
                    let steps = agent_preview_steps(&cfg.agent, cfg.preview_steps)?;
                    let layout = ObsLayout::new(ObsMode::Full, steps)?;
                    let agent = build_agent(&cfg.agent, &cm, &layout)?;
                    (layout, agent, scaled)
                }
            };
        let obs_unscale =
            scaled.then(|| layout.scales().iter().map(|s| (1.0 / s) as f32).collect());
        let road = match cfg.road_profile.as_deref() {
            Some(path) => {
                let profile = Road::Profile(Arc::new(Profile::read_csv(Path::new(path))?));
                Some(RoadStream::new(
                    &profile,
                    params.speed * cfg.dt,
                    params.wheelbase(),
                    layout.preview_steps,
                    0,
                )?)
            }
            None => None,
        };
        let steps = (cfg.duration / cfg.dt).round() as usize;
        let table = reference.table(cfg.dt, steps + layout.preview_steps + 2);
        Ok(Self {
            agent,
            obs: vec![0.0; layout.dim],
            obs_unscale,
            reference: table,
            layout,
            hold_road,
            road,
        })
    }

    /// The agent's name.
    pub fn agent_name(&self) -> &'static str {
        self.agent.name()
    }

    /// The observation layout (FULL mode; its preview steps are the agent's).
    pub fn layout(&self) -> &ObsLayout {
        &self.layout
    }

    /// Whether the agent reads the scaled observation.
    pub fn scaled(&self) -> bool {
        self.obs_unscale.is_some()
    }

    /// Whether the road preview comes from a profile.
    pub fn has_road_profile(&self) -> bool {
        self.road.is_some()
    }

    /// The reference at step `k` (held at its last value past the table).
    pub fn reference_at(&self, k: usize) -> [f64; NY] {
        let last = self.reference.len().saturating_sub(1);
        self.reference
            .get(k.min(last))
            .copied()
            .unwrap_or([0.0; NY])
    }

    /// Builds the observation of step `k` from the estimate `x_hat` and the estimated road
    /// under the wheels `road_hat`. The road preview is the profile's when there is one,
    /// else `road_preview` ((H+1)·4 values, a replay's logged preview) when given, else
    /// `road_hat` held over the preview (`road_preview = "hold"`) or zero.
    pub fn observe(
        &mut self,
        x_hat: &[f64; NX],
        road_hat: &[f64; 4],
        k: usize,
        road_preview: Option<&[f64]>,
    ) -> Result<()> {
        let h1 = self.layout.preview_steps + 1;
        if let Some(p) = road_preview {
            if p.len() != h1 * 4 {
                return Err(DeployError::invalid(
                    "road",
                    format!("{} values", p.len()),
                    format!("(H+1)·4 = {} values, H = {}", h1 * 4, h1 - 1),
                ));
            }
        }
        let mut at = 0;
        for &v in x_hat {
            self.obs[at] = v as f32;
            at += 1;
        }
        for j in 0..h1 {
            for v in self.reference_at(k + j) {
                self.obs[at] = v as f32;
                at += 1;
            }
        }
        let road = &mut self.obs[at..at + h1 * 4];
        if let Some(stream) = self.road.as_mut() {
            stream.advance_to(k);
            stream.preview_into(k, road);
        } else if let Some(p) = road_preview {
            for (o, v) in road.iter_mut().zip(p) {
                *o = *v as f32;
            }
        } else {
            for row in road.chunks_exact_mut(4) {
                for (o, v) in row.iter_mut().zip(road_hat) {
                    *o = if self.hold_road { *v as f32 } else { 0.0 };
                }
            }
        }
        if let Some(inv) = &self.obs_unscale {
            for (o, s) in self.obs.iter_mut().zip(inv) {
                *o *= s;
            }
        }
        Ok(())
    }

    /// The last observation built, in the agent's units (the layout's order).
    pub fn observation(&self) -> &[f32] {
        &self.obs
    }

    /// The agent's action (u / travel) for the last observation built.
    pub fn act(&mut self, action: &mut [f32; NU]) -> Result<()> {
        self.agent.act(&self.obs, action)?;
        Ok(())
    }
}
