//! The observation layout: which slice of the flat observation holds what.
//!
//! Agents (LQR, MPC, RL) and the deploy path read the observation only through
//! this layout, never through hard-coded offsets.

use crate::error::{EnvError, Result};
use crate::model::{NW, NX, NY};

/// What the observation holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ObsMode {
    /// Full state x, reference preview and road preview.
    #[default]
    Full,
    /// Only what the car measures (IMU and actuators) plus the reference preview.
    Sensor,
}

impl ObsMode {
    /// Parses `"full"` or `"sensor"`.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "full" => Ok(Self::Full),
            "sensor" => Ok(Self::Sensor),
            _ => Err(EnvError::UnknownName {
                kind: "observation mode",
                name: name.into(),
                valid: "full, sensor".into(),
            }),
        }
    }

    /// The mode's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Full => "full",
            Self::Sensor => "sensor",
        }
    }
}

/// One named block of the observation.
#[derive(Debug, Clone, PartialEq)]
pub struct ObsBlock {
    /// Block name, e.g. `"state"`, `"reference"`, `"road"`.
    pub name: &'static str,
    /// First index in the flat observation.
    pub start: usize,
    /// Shape of the block (rows × columns; a vector has one row).
    pub shape: (usize, usize),
    /// Names of the columns.
    pub columns: Vec<&'static str>,
    /// SI units of each column.
    pub units: Vec<&'static str>,
    /// Nominal scale of each column (`scaled=True` divides by it).
    pub scale: Vec<f64>,
}

impl ObsBlock {
    /// Number of entries.
    pub fn len(&self) -> usize {
        self.shape.0 * self.shape.1
    }

    /// Whether the block is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Names, units and nominal scales of the 22 states.
const STATE_META: [(&str, &str, f64); NX] = [
    ("z", "m", 0.05),
    ("z_dot", "m/s", 0.5),
    ("theta", "rad", 0.1),
    ("theta_dot", "rad/s", 1.0),
    ("phi", "rad", 0.2),
    ("phi_dot", "rad/s", 1.0),
    ("z_w1", "m", 0.05),
    ("z_w2", "m", 0.05),
    ("z_w3", "m", 0.05),
    ("z_w4", "m", 0.05),
    ("z_w1_dot", "m/s", 1.0),
    ("z_w2_dot", "m/s", 1.0),
    ("z_w3_dot", "m/s", 1.0),
    ("z_w4_dot", "m/s", 1.0),
    ("u_act1", "m", 0.25),
    ("u_act2", "m", 0.25),
    ("u_act3", "m", 0.25),
    ("u_act4", "m", 0.25),
    ("u_act1_dot", "m/s", 0.5),
    ("u_act2_dot", "m/s", 0.5),
    ("u_act3_dot", "m/s", 0.5),
    ("u_act4_dot", "m/s", 0.5),
];

/// Names, units and nominal scales of the outputs y = [z, z̈, θ, θ̈, φ, φ̈].
const OUTPUT_META: [(&str, &str, f64); NY] = [
    ("z", "m", 0.05),
    ("z_ddot", "m/s^2", 5.0),
    ("theta", "rad", 0.1),
    ("theta_ddot", "rad/s^2", 10.0),
    ("phi", "rad", 0.2),
    ("phi_ddot", "rad/s^2", 10.0),
];

/// Names, units and nominal scales of the sensor block.
pub const SENSOR_META: [(&str, &str, f64); 17] = [
    ("z", "m", 0.05),
    ("theta", "rad", 0.1),
    ("phi", "rad", 0.2),
    ("z_dot", "m/s", 0.5),
    ("theta_dot", "rad/s", 1.0),
    ("phi_dot", "rad/s", 1.0),
    ("z_ddot", "m/s^2", 5.0),
    ("theta_ddot", "rad/s^2", 10.0),
    ("phi_ddot", "rad/s^2", 10.0),
    ("u_act1", "m", 0.25),
    ("u_act2", "m", 0.25),
    ("u_act3", "m", 0.25),
    ("u_act4", "m", 0.25),
    ("u_act1_dot", "m/s", 0.5),
    ("u_act2_dot", "m/s", 0.5),
    ("u_act3_dot", "m/s", 0.5),
    ("u_act4_dot", "m/s", 0.5),
];

const ROAD_META: [(&str, &str, f64); NW] = [
    ("z_r1", "m", 0.05),
    ("z_r2", "m", 0.05),
    ("z_r3", "m", 0.05),
    ("z_r4", "m", 0.05),
];

/// The most preview steps allowed (keeps observations and ring buffers bounded).
pub const MAX_PREVIEW_STEPS: usize = 1000;

/// The full layout of an observation.
#[derive(Debug, Clone, PartialEq)]
pub struct ObsLayout {
    /// What the observation holds.
    pub mode: ObsMode,
    /// H: the previews cover steps k..k+H.
    pub preview_steps: usize,
    /// The blocks, in order.
    pub blocks: Vec<ObsBlock>,
    /// Total length.
    pub dim: usize,
}

fn block(
    name: &'static str,
    start: usize,
    rows: usize,
    meta: &[(&'static str, &'static str, f64)],
) -> ObsBlock {
    ObsBlock {
        name,
        start,
        shape: (rows, meta.len()),
        columns: meta.iter().map(|m| m.0).collect(),
        units: meta.iter().map(|m| m.1).collect(),
        scale: meta.iter().map(|m| m.2).collect(),
    }
}

impl ObsLayout {
    /// The layout for a mode and preview length.
    pub fn new(mode: ObsMode, preview_steps: usize) -> Result<Self> {
        if preview_steps > MAX_PREVIEW_STEPS {
            return Err(EnvError::invalid(
                "preview_steps",
                preview_steps,
                format!("0..={MAX_PREVIEW_STEPS}"),
            ));
        }
        let rows = preview_steps + 1;
        let mut blocks = Vec::new();
        let mut at = 0;
        let mut push = |b: ObsBlock, at: &mut usize| {
            *at += b.len();
            blocks.push(b);
        };
        match mode {
            ObsMode::Full => {
                push(block("state", at, 1, &STATE_META), &mut at);
                push(block("reference", at, rows, &OUTPUT_META), &mut at);
                push(block("road", at, rows, &ROAD_META), &mut at);
            }
            ObsMode::Sensor => {
                push(block("sensors", at, 1, &SENSOR_META), &mut at);
                push(block("reference", at, rows, &OUTPUT_META), &mut at);
            }
        }
        Ok(Self {
            mode,
            preview_steps,
            blocks,
            dim: at,
        })
    }

    /// The block of a name.
    pub fn block(&self, name: &str) -> Option<&ObsBlock> {
        self.blocks.iter().find(|b| b.name == name)
    }

    /// The nominal scale of every entry, in order.
    pub fn scales(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.dim);
        for b in &self.blocks {
            for _ in 0..b.shape.0 {
                out.extend_from_slice(&b.scale);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_layout_dims() {
        let l = ObsLayout::new(ObsMode::Full, 20).ok();
        let l = l.as_ref();
        assert_eq!(l.map(|l| l.dim), Some(22 + 6 * 21 + 4 * 21));
        assert_eq!(
            l.and_then(|l| l.block("road")).map(|b| b.start),
            Some(22 + 126)
        );
        assert_eq!(l.map(|l| l.scales().len()), Some(232));
    }

    #[test]
    fn sensor_layout_dims() {
        let l = ObsLayout::new(ObsMode::Sensor, 0).ok();
        assert_eq!(l.map(|l| l.dim), Some(17 + 6));
    }
}
