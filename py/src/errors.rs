//! The one mapping from Rust errors to the Python exception tree in `taps_gym.errors`.

use pyo3::prelude::*;
use pyo3::types::PyType;
use taps_env_core::EnvError;

/// Raises the named exception class of `taps_gym.errors` with `message`.
pub fn raise(py: Python<'_>, class: &str, message: String) -> PyErr {
    let class = py
        .import("taps_gym.errors")
        .and_then(|m| m.getattr(class))
        .and_then(|c| c.cast_into::<PyType>().map_err(PyErr::from));
    match class {
        Ok(cls) => PyErr::from_type(cls, message),
        // The package is always importable when the extension is; fall back defensively.
        Err(_) => pyo3::exceptions::PyValueError::new_err(message),
    }
}

/// The exception class for an env-core error.
pub fn env_error_class(e: &EnvError) -> &'static str {
    match e {
        EnvError::InvalidParameter { .. } => "ConfigError",
        EnvError::UnknownName { .. } => "UnknownNameError",
        EnvError::ProfileParse { .. } => "ProfileError",
        EnvError::Shape {
            field: "action", ..
        }
        | EnvError::NonFiniteAction { .. } => "ActionError",
        EnvError::Shape { .. } => "ShapeError",
        EnvError::NotReset => "ResetNeeded",
        EnvError::Numerical { .. } => "NumericalError",
    }
}

/// Converts an env-core error into its Python exception.
pub fn env_err(e: EnvError) -> PyErr {
    Python::attach(|py| raise(py, env_error_class(&e), e.to_string()))
}

/// Converts an agents error into its Python exception.
pub fn agent_err(e: taps_agents::AgentError) -> PyErr {
    use taps_agents::AgentError as A;
    let class = match &e {
        A::Env(inner) => return env_err(inner.clone()),
        A::Shape { field: "obs", .. }
        | A::NonFinite { .. }
        | A::MissingBlock { .. }
        | A::BlockShape { .. }
        | A::PreviewTooShort { .. } => "ObservationError",
        A::Shape { .. } => "ShapeError",
        A::InvalidParameter { .. } | A::OnnxFile { .. } | A::OnnxMetadata { .. } => "ConfigError",
        A::NotStabilizable { .. }
        | A::DareNotConverged { .. }
        | A::DareResidual { .. }
        | A::Numerical { .. } => "NumericalError",
        A::SolverSetup { .. } => "AgentError",
    };
    Python::attach(|py| raise(py, class, e.to_string()))
}
