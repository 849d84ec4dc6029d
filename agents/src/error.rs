//! The one error type of `taps-agents`.
//!
//! Every variant names the offending field (or matrix) and, where there is one,
//! the allowed range, so the Python layer can map it to a precise exception.

use taps_env_core::EnvError;
use thiserror::Error;

/// Errors raised while building or running an agent.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum AgentError {
    /// An error of the environment core (parameters, discretization, layout).
    #[error(transparent)]
    Env(#[from] EnvError),

    /// An input array of the wrong length or shape.
    #[error("`{field}` has the wrong shape: expected {expected}, got {got}")]
    Shape {
        /// The argument, e.g. `"obs"`, `"action"`, `"x"`, `"reference"`.
        field: &'static str,
        /// What was expected.
        expected: String,
        /// What was given.
        got: String,
    },

    /// A NaN or infinite entry in an observation or an SI input.
    #[error("`{field}` holds a non-finite value {value} at index {index} (block `{block}`; allowed: finite numbers)")]
    NonFinite {
        /// The argument, e.g. `"obs"`.
        field: &'static str,
        /// The observation block (or `"-"`) holding the entry.
        block: &'static str,
        /// The flat index of the entry.
        index: usize,
        /// The value.
        value: f64,
    },

    /// The observation layout lacks a block the agent needs (e.g. sensor mode).
    #[error("the observation layout (mode `{mode}`) has no `{block}` block; {agent} needs the full observation mode (blocks \"state\", \"reference\", \"road\")")]
    MissingBlock {
        /// The missing block.
        block: &'static str,
        /// The layout's mode.
        mode: &'static str,
        /// The agent that needs it.
        agent: &'static str,
    },

    /// A block of the layout has an unexpected shape.
    #[error("observation block `{block}` has shape {got:?}; expected {expected}")]
    BlockShape {
        /// The block.
        block: &'static str,
        /// What was expected.
        expected: String,
        /// The block's (rows, columns).
        got: (usize, usize),
    },

    /// The previews of the observation are shorter than the controller's horizon.
    #[error("`preview_steps` = {got} is too short for {agent}: allowed preview_steps >= {needed} (the horizon)")]
    PreviewTooShort {
        /// The agent.
        agent: &'static str,
        /// The layout's preview steps H.
        got: usize,
        /// The least H allowed.
        needed: usize,
    },

    /// A numeric option outside its allowed range.
    #[error("invalid value for `{field}`: {value} (allowed: {allowed})")]
    InvalidParameter {
        /// The option.
        field: String,
        /// Its value, as text.
        value: String,
        /// The allowed range.
        allowed: String,
    },

    /// The DARE has no stabilizing solution: the closed loop is not stable.
    #[error("DARE: (A, B) is not stabilizable or (A, Q^1/2) is not detectable: closed-loop spectral radius {spectral_radius} (allowed: < 1); {detail}")]
    NotStabilizable {
        /// ρ(A − BK) of the candidate solution (NaN when none was found).
        spectral_radius: f64,
        /// What went wrong.
        detail: String,
    },

    /// The structured doubling algorithm did not converge.
    #[error("DARE: the structured doubling algorithm did not converge in {iterations} iterations (max_iter); last relative change {change} (allowed: <= {tol})")]
    DareNotConverged {
        /// Iterations run.
        iterations: usize,
        /// The last relative change of the iterate.
        change: f64,
        /// The convergence tolerance.
        tol: f64,
    },

    /// The DARE solution's relative residual is too large.
    #[error("DARE: relative residual {residual} (allowed: <= {allowed})")]
    DareResidual {
        /// ‖P − (AᵀPA − AᵀPB(R+BᵀPB)⁻¹BᵀPA + Q)‖_F / ‖P‖_F.
        residual: f64,
        /// The threshold.
        allowed: f64,
    },

    /// A matrix that must be invertible or positive definite is not.
    #[error("numerical failure in {what}: {detail}")]
    Numerical {
        /// The computation.
        what: &'static str,
        /// What went wrong.
        detail: String,
    },

    /// The QP solver could not be set up or updated.
    #[error("QP solver setup failed ({what}): {detail}")]
    SolverSetup {
        /// The step that failed.
        what: &'static str,
        /// The solver's message.
        detail: String,
    },

    /// A policy file that cannot be read or loaded (missing, truncated, not ONNX, wrong graph).
    #[error("policy file `{path}`: {detail}")]
    OnnxFile {
        /// The file.
        path: String,
        /// What is wrong with it.
        detail: String,
    },

    /// An exported policy's metadata entry (`taps.*` in the ONNX file) is missing or invalid.
    #[error("policy file `{path}`: metadata `{key}` is {detail}")]
    OnnxMetadata {
        /// The file.
        path: String,
        /// The metadata key, e.g. `"taps.obs_normalization"`.
        key: String,
        /// What is wrong with it.
        detail: String,
    },
}

impl AgentError {
    /// Shorthand for [`AgentError::InvalidParameter`].
    pub fn invalid(
        field: impl Into<String>,
        value: impl ToString,
        allowed: impl Into<String>,
    ) -> Self {
        Self::InvalidParameter {
            field: field.into(),
            value: taps_env_core::error::shown_value(&value.to_string()),
            allowed: allowed.into(),
        }
    }

    /// Shorthand for [`AgentError::Shape`].
    pub fn shape(field: &'static str, expected: impl ToString, got: impl ToString) -> Self {
        Self::Shape {
            field,
            expected: expected.to_string(),
            got: got.to_string(),
        }
    }
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, AgentError>;
