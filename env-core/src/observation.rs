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

/// `dst.copy_from_slice(src)` for the observation's previews, inline where it can be: a
/// preview is a few hundred bytes (504 and 336 at the default 20 steps), where a call to
/// `memcpy` costs about twice the moves. A length from `C` to `2C` floats is two fixed-size
/// copies that overlap in the middle (the same values written twice); others call `memcpy`.
#[inline(always)]
pub(crate) fn copy_preview(dst: &mut [f32], src: &[f32]) {
    const C: usize = 64;
    let n = dst.len();
    if src.len() == n && (C..=2 * C).contains(&n) {
        copy_fixed::<C>(&mut dst[..C], &src[..C]);
        copy_fixed::<C>(&mut dst[n - C..], &src[n - C..]);
    } else if src.len() == n && (C / 2..C).contains(&n) {
        copy_fixed::<{ C / 2 }>(&mut dst[..C / 2], &src[..C / 2]);
        copy_fixed::<{ C / 2 }>(&mut dst[n - C / 2..], &src[n - C / 2..]);
    } else {
        dst.copy_from_slice(src);
    }
}

/// A copy of exactly `K` floats (a fixed size, so the compiler moves them inline); the callers
/// pass `K`-long slices, any other length is a plain copy.
#[inline(always)]
fn copy_fixed<const K: usize>(dst: &mut [f32], src: &[f32]) {
    match (<&[f32; K]>::try_from(src), dst.len() == K) {
        (Ok(s), true) => dst.copy_from_slice(s),
        _ => dst.copy_from_slice(src),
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

    /// The inline preview copy gives `copy_from_slice`'s result for every length, the
    /// two-piece ones (32..=128 floats) and the others alike.
    #[test]
    fn copy_preview_is_a_plain_copy_for_every_length() {
        for n in 0..300 {
            let src: Vec<f32> = (0..n).map(|i| i as f32 * 0.5 - 7.0).collect();
            let mut dst = vec![f32::NAN; n];
            copy_preview(&mut dst, &src);
            assert_eq!(
                dst.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                src.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "length {n}"
            );
        }
    }
}
