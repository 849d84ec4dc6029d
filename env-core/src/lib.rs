//! `taps-env-core`: the 11-DOF linear full-car model of a vehicle with tandem
//! active–passive suspension (TAPS), its roads and attitude references, the
//! paper's cost as a reward, and a batched, deterministic simulator.
//!
//! Pure Rust: no Python here. The bindings live in the `taps-py` crate.

pub mod discretize;
pub mod error;
pub mod iso;
pub mod model;
pub mod nonlinear;
pub mod observation;
pub mod params;
pub mod plant;
pub mod randomize;
pub mod reference;
pub mod reward;
pub mod rng;
pub mod road;
pub mod scenario;
pub mod sim;
pub mod spec;

pub use discretize::{DiscreteModel, RoadHold};
pub use error::{EnvError, Result};
pub use model::ContinuousModel;
pub use observation::{ObsLayout, ObsMode};
pub use params::VehicleParams;
pub use reference::Reference;
pub use reward::CostWeights;
pub use road::Road;
pub use scenario::Scenario;
pub use sim::{AutoReset, BatchSim, EpisodeSignals, SimConfig, StepOut};
pub use spec::SimSpec;
