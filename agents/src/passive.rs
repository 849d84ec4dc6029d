//! The passive car: u = 0, the actuators holding still.

use taps_env_core::{ObsLayout, SimConfig};

use crate::agent::Agent;
use crate::error::Result;
use crate::obs::{check_action, ObsChecker};

/// u = 0. Works with any observation mode; the observation is still checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Passive {
    checker: ObsChecker,
}

impl Passive {
    /// The passive agent for observations of `layout`.
    pub fn new(layout: &ObsLayout) -> Self {
        Self {
            checker: ObsChecker::new(layout),
        }
    }

    /// The passive agent for a simulator configuration.
    pub fn from_config(cfg: &SimConfig) -> Result<Self> {
        Ok(Self::new(&ObsLayout::new(cfg.obs_mode, cfg.preview_steps)?))
    }

    /// Writes zeros after checking the observation (shared, stateless).
    pub fn action(&self, obs: &[f32], action: &mut [f32]) -> Result<()> {
        check_action(action)?;
        self.checker.check(obs)?;
        action.iter_mut().for_each(|a| *a = 0.0);
        Ok(())
    }
}

impl Agent for Passive {
    fn act(&mut self, obs: &[f32], action: &mut [f32]) -> Result<()> {
        self.action(obs, action)
    }

    fn obs_dim(&self) -> usize {
        self.checker.dim()
    }

    fn name(&self) -> &'static str {
        "Passive"
    }
}
