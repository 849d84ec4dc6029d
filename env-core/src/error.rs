//! The one error type of `taps-env-core`.
//!
//! Every variant names the offending field and, where there is one, the allowed
//! range, so the Python layer can map it to a precise exception unchanged.

use thiserror::Error;

/// Errors raised while building or stepping the TAPS model.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EnvError {
    /// A numeric parameter is outside its allowed range.
    #[error("invalid value for `{field}`: {value} (allowed: {allowed})")]
    InvalidParameter {
        field: String,
        value: String,
        allowed: String,
    },
    /// An unknown road, reference, scenario or option name.
    #[error("unknown {kind} `{name}`; valid: {valid}")]
    UnknownName {
        kind: &'static str,
        name: String,
        valid: String,
    },
    /// A road profile CSV that cannot be read.
    #[error("road profile `{path}` line {line}: {message}")]
    ProfileParse {
        path: String,
        line: usize,
        message: String,
    },
    /// An input array of the wrong length or shape.
    #[error("`{field}` has the wrong shape: expected {expected}, got {got}")]
    Shape {
        field: &'static str,
        expected: String,
        got: String,
    },
    /// A NaN or infinite entry in an action.
    #[error("`action` holds a non-finite value {value} for car {car}, actuator {actuator} (allowed: finite numbers; [-1, 1] is the range, larger magnitudes are clipped)")]
    NonFiniteAction {
        car: usize,
        actuator: usize,
        value: f64,
    },
    /// `step` called on a car that was never reset.
    #[error("step() called before reset(): call reset() first")]
    NotReset,
    /// A configuration whose memory would exceed the limit (or that the allocator refused).
    #[error("the configuration needs about {} of memory for {what}, more than the limit of {} (allowed: lower num_envs, preview_steps or the delays, or raise `memory_limit`)", gib(*estimate), if *limit == 0 { "what the allocator could give".to_string() } else { gib(*limit) })]
    MemoryLimit {
        what: String,
        estimate: u64,
        limit: u64,
    },
    /// A numerical failure, e.g. a discretization that is not finite.
    #[error("numerical failure in {what}: {detail}")]
    Numerical { what: &'static str, detail: String },
}

impl EnvError {
    /// Shorthand for [`EnvError::InvalidParameter`].
    pub fn invalid(
        field: impl Into<String>,
        value: impl ToString,
        allowed: impl Into<String>,
    ) -> Self {
        Self::InvalidParameter {
            field: field.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }
}

/// Bytes as GiB for messages.
fn gib(bytes: u64) -> String {
    format!(
        "{:.3} GiB ({bytes} bytes)",
        bytes as f64 / (1u64 << 30) as f64
    )
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, EnvError>;
