//! The one mapping from Rust errors to the Python exception tree in `taps_gym.errors`.
//!
//! The classes are defined in Python (`taps_gym/errors.py`), where bad input also
//! derives from `ValueError`; `import_exception!` binds each one here once, and an
//! exhaustive `match` maps every error variant to its class, so a new variant
//! does not compile until it has one.

use pyo3::prelude::*;
use taps_env_core::EnvError;

pyo3::import_exception!(taps_gym.errors, TapsError);
pyo3::import_exception!(taps_gym.errors, ConfigError);
pyo3::import_exception!(taps_gym.errors, UnknownNameError);
pyo3::import_exception!(taps_gym.errors, ProfileError);
pyo3::import_exception!(taps_gym.errors, ShapeError);
pyo3::import_exception!(taps_gym.errors, ActionError);
pyo3::import_exception!(taps_gym.errors, ObservationError);
pyo3::import_exception!(taps_gym.errors, AgentError);
pyo3::import_exception!(taps_gym.errors, ResetNeeded);
pyo3::import_exception!(taps_gym.errors, NumericalError);

/// The classes of `taps_gym.errors`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Class {
    Taps,
    Config,
    UnknownName,
    Profile,
    Shape,
    Action,
    Observation,
    Agent,
    ResetNeeded,
    Numerical,
}

impl Class {
    /// The exception of this class with `message`.
    pub fn err(self, message: String) -> PyErr {
        match self {
            Self::Taps => TapsError::new_err(message),
            Self::Config => ConfigError::new_err(message),
            Self::UnknownName => UnknownNameError::new_err(message),
            Self::Profile => ProfileError::new_err(message),
            Self::Shape => ShapeError::new_err(message),
            Self::Action => ActionError::new_err(message),
            Self::Observation => ObservationError::new_err(message),
            Self::Agent => AgentError::new_err(message),
            Self::ResetNeeded => ResetNeeded::new_err(message),
            Self::Numerical => NumericalError::new_err(message),
        }
    }
}

/// The exception class for an env-core error.
pub fn env_error_class(e: &EnvError) -> Class {
    match e {
        EnvError::InvalidParameter { .. } | EnvError::MemoryLimit { .. } => Class::Config,
        EnvError::UnknownName { .. } => Class::UnknownName,
        EnvError::ProfileParse { .. } => Class::Profile,
        EnvError::Shape {
            field: "action", ..
        }
        | EnvError::NonFiniteAction { .. } => Class::Action,
        EnvError::Shape { .. } => Class::Shape,
        EnvError::NotReset => Class::ResetNeeded,
        EnvError::Numerical { .. } => Class::Numerical,
    }
}

/// Converts an env-core error into its Python exception.
pub fn env_err(e: EnvError) -> PyErr {
    env_error_class(&e).err(e.to_string())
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
        | A::PreviewTooShort { .. } => Class::Observation,
        A::Shape { .. } => Class::Shape,
        A::InvalidParameter { .. } | A::OnnxFile { .. } | A::OnnxMetadata { .. } => Class::Config,
        A::NotStabilizable { .. }
        | A::DareNotConverged { .. }
        | A::DareResidual { .. }
        | A::Numerical { .. } => Class::Numerical,
        A::SolverSetup { .. } => Class::Agent,
    };
    class.err(e.to_string())
}
