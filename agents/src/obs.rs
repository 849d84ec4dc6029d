//! Reading x and the previews out of a flat observation through [`ObsLayout`].
//!
//! Agents never hard-code offsets: they find the blocks `"state"`,
//! `"reference"` and `"road"` by name. A layout without them (the sensor mode)
//! is a named error.

use taps_env_core::model::{NW, NX, NY};
use taps_env_core::{ObsLayout, ObsMode};

use crate::error::{AgentError, Result};

/// The number of actuator demands in one action.
pub use taps_env_core::model::NU;

/// Checks an observation's length and finiteness against a layout.
fn check_obs(layout: &ObsLayout, obs: &[f32]) -> Result<()> {
    if obs.len() != layout.dim {
        return Err(AgentError::shape(
            "obs",
            format!("{} entries (the layout's obs_dim)", layout.dim),
            format!("{} entries", obs.len()),
        ));
    }
    // A branch-free scan (vectorizes); the position is looked up only on failure.
    let any_bad = obs.iter().fold(false, |bad, v| {
        bad | (v.to_bits() & 0x7f80_0000 == 0x7f80_0000)
    });
    if !any_bad {
        return Ok(());
    }
    if let Some(index) = obs.iter().position(|v| !v.is_finite()) {
        let block = layout
            .blocks
            .iter()
            .find(|b| index >= b.start && index < b.start + b.len())
            .map_or("-", |b| b.name);
        return Err(AgentError::NonFinite {
            field: "obs",
            block,
            index,
            value: f64::from(obs[index]),
        });
    }
    Ok(())
}

/// Checks an action buffer's length.
pub(crate) fn check_action(action: &[f32]) -> Result<()> {
    if action.len() != NU {
        return Err(AgentError::shape(
            "action",
            format!("{NU} entries"),
            format!("{} entries", action.len()),
        ));
    }
    Ok(())
}

/// Validates observations of a layout that may lack the state and road blocks (passive agents).
#[derive(Debug, Clone, PartialEq)]
pub struct ObsChecker {
    layout: ObsLayout,
}

impl ObsChecker {
    /// A checker for `layout`.
    pub fn new(layout: &ObsLayout) -> Self {
        Self {
            layout: layout.clone(),
        }
    }

    /// The observation length.
    pub fn dim(&self) -> usize {
        self.layout.dim
    }

    /// Checks the length and that every entry is finite.
    pub fn check(&self, obs: &[f32]) -> Result<()> {
        check_obs(&self.layout, obs)
    }
}

/// Finds x, the reference preview and the road preview in a full-mode observation.
#[derive(Debug, Clone, PartialEq)]
pub struct ObsReader {
    layout: ObsLayout,
    state: usize,
    reference: usize,
    road: usize,
    rows: usize,
    /// Per-entry multipliers that undo `scaled=True`; `None` for SI observations.
    unscale: Option<Vec<f64>>,
}

fn find_block(
    layout: &ObsLayout,
    name: &'static str,
    rows: Option<usize>,
    cols: usize,
    agent: &'static str,
) -> Result<usize> {
    let b = layout.block(name).ok_or(AgentError::MissingBlock {
        block: name,
        mode: layout.mode.name(),
        agent,
    })?;
    let rows_ok = match rows {
        Some(r) => b.shape.0 == r,
        None => true,
    };
    if !rows_ok || b.shape.1 != cols || b.start + b.len() > layout.dim {
        return Err(AgentError::BlockShape {
            block: name,
            expected: match rows {
                Some(r) => format!("({r}, {cols})"),
                None => format!("(preview_steps + 1, {cols})"),
            },
            got: b.shape,
        });
    }
    Ok(b.start)
}

impl ObsReader {
    /// A reader for `layout`; `scaled` says the observation was divided by the
    /// layout's nominal scales (`SimConfig::scaled`). `agent` names the caller in errors.
    pub fn new(layout: &ObsLayout, scaled: bool, agent: &'static str) -> Result<Self> {
        let state = find_block(layout, "state", Some(1), NX, agent)?;
        let rows = layout.preview_steps + 1;
        let reference = find_block(layout, "reference", Some(rows), NY, agent)?;
        let road = find_block(layout, "road", Some(rows), NW, agent)?;
        let unscale = scaled.then(|| layout.scales());
        if let Some(s) = &unscale {
            if s.len() != layout.dim {
                return Err(AgentError::BlockShape {
                    block: "scales",
                    expected: format!("({}, 1)", layout.dim),
                    got: (s.len(), 1),
                });
            }
        }
        Ok(Self {
            layout: layout.clone(),
            state,
            reference,
            road,
            rows,
            unscale,
        })
    }

    /// The layout read.
    pub fn layout(&self) -> &ObsLayout {
        &self.layout
    }

    /// The observation length.
    pub fn dim(&self) -> usize {
        self.layout.dim
    }

    /// H: the previews cover rows 0..=H (steps k..k+H).
    pub fn preview_steps(&self) -> usize {
        self.rows - 1
    }

    /// Whether the observation is divided by nominal scales.
    pub fn scaled(&self) -> bool {
        self.unscale.is_some()
    }

    /// Whether the layout is the full mode (always true for a built reader).
    pub fn is_full(&self) -> bool {
        self.layout.mode == ObsMode::Full
    }

    /// Checks the length and that every entry is finite.
    pub fn check(&self, obs: &[f32]) -> Result<()> {
        check_obs(&self.layout, obs)
    }

    #[inline]
    fn get(&self, obs: &[f32], i: usize) -> f64 {
        let v = f64::from(obs[i]);
        match &self.unscale {
            Some(s) => v * s[i],
            None => v,
        }
    }

    /// State entry j (SI units). The observation must have been checked.
    #[inline]
    pub(crate) fn x(&self, obs: &[f32], j: usize) -> f64 {
        self.get(obs, self.state + j)
    }

    /// Reference row `row` (step k+row), column j. The observation must have been checked.
    #[inline]
    pub(crate) fn reference(&self, obs: &[f32], row: usize, j: usize) -> f64 {
        self.get(obs, self.reference + row * NY + j)
    }

    /// Road row `row` (step k+row), contact point j. The observation must have been checked.
    #[inline]
    pub(crate) fn road(&self, obs: &[f32], row: usize, j: usize) -> f64 {
        self.get(obs, self.road + row * NW + j)
    }

    /// Splits a checked observation into SI `(x, reference rows × 6, road rows × 4)`.
    pub fn split(&self, obs: &[f32]) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        self.check(obs)?;
        let x = (0..NX).map(|j| self.x(obs, j)).collect();
        let mut reference = Vec::with_capacity(self.rows * NY);
        let mut road = Vec::with_capacity(self.rows * NW);
        for r in 0..self.rows {
            reference.extend((0..NY).map(|j| self.reference(obs, r, j)));
            road.extend((0..NW).map(|j| self.road(obs, r, j)));
        }
        Ok((x, reference, road))
    }
}

/// Checks SI inputs `(x, reference, road)`: lengths (`reference` ≥ `ref_rows` rows
/// of 6, `road` ≥ `road_rows` rows of 4, whole rows) and finiteness.
pub(crate) fn check_parts(
    x: &[f64],
    reference: &[f64],
    road: &[f64],
    ref_rows: usize,
    road_rows: usize,
) -> Result<()> {
    if x.len() != NX {
        return Err(AgentError::shape(
            "x",
            format!("{NX} entries"),
            format!("{} entries", x.len()),
        ));
    }
    if reference.len() < ref_rows * NY || reference.len() % NY != 0 {
        return Err(AgentError::shape(
            "reference",
            format!("at least {ref_rows} rows of {NY} (row-major, row 0 = step k)"),
            format!("{} entries", reference.len()),
        ));
    }
    if road.len() < road_rows * NW || road.len() % NW != 0 {
        return Err(AgentError::shape(
            "road",
            format!("at least {road_rows} rows of {NW} (row-major, row 0 = step k)"),
            format!("{} entries", road.len()),
        ));
    }
    for (field, v) in [("x", x), ("reference", reference), ("road", road)] {
        if let Some(index) = v.iter().position(|e| !e.is_finite()) {
            return Err(AgentError::NonFinite {
                field,
                block: "-",
                index,
                value: v[index],
            });
        }
    }
    Ok(())
}
