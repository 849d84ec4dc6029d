//! The deploy crate's one error type.

use thiserror::Error;

/// Everything that can go wrong in the deploy runtime (never a panic).
#[derive(Debug, Error)]
pub enum DeployError {
    /// A configuration value outside its allowed range.
    #[error("invalid value for `{field}`: {value} (allowed: {allowed})")]
    Invalid {
        field: String,
        value: String,
        allowed: String,
    },
    /// The DBC could not be parsed or lacks what the runtime needs.
    #[error("DBC: {0}")]
    Dbc(String),
    /// A message or signal name that the DBC does not have.
    #[error("unknown {kind} `{name}`")]
    Unknown { kind: &'static str, name: String },
    /// A value that strict encoding refuses.
    #[error("cannot encode {message}.{signal} = {value}: {why}")]
    Encode {
        message: String,
        signal: String,
        value: f64,
        why: String,
    },
    /// A bus error (I/O, protocol).
    #[error("bus: {0}")]
    Bus(String),
    /// An I/O error.
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
    /// The model or an agent could not be built.
    #[error("agent: {0}")]
    Agent(#[from] taps_agents::AgentError),
    /// The model could not be built.
    #[error("model: {0}")]
    Env(#[from] taps_env_core::EnvError),
    /// An MCAP log could not be written (the path and the cause).
    #[error("MCAP log {0}")]
    Log(String),
    /// A numerical failure (estimator design).
    #[error("numerical: {0}")]
    Numerical(String),
}

impl DeployError {
    /// An [`DeployError::Invalid`] naming the field, the value and what is allowed.
    pub fn invalid(field: &str, value: impl std::fmt::Display, allowed: impl Into<String>) -> Self {
        Self::Invalid {
            field: field.into(),
            value: taps_env_core::error::shown_value(&value.to_string()),
            allowed: allowed.into(),
        }
    }
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, DeployError>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_huge_number_is_shown_in_exponent_form() {
        let e = DeployError::invalid("--duration", 1e300, "(0, 86400] s");
        assert_eq!(
            e.to_string(),
            "invalid value for `--duration`: 1e300 (allowed: (0, 86400] s)"
        );
    }
}
