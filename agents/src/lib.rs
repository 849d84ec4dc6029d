//! `taps-agents`: reference controllers for the TAPS full car.
//!
//! * [`riccati`]: the DARE (eq. 21) by the structured doubling algorithm.
//! * [`lqr`]: LQR tracking (eqs. 13–22) with road and reference feedforward.
//! * [`mpc`]: the condensed QP (eqs. 23–30, errata fixed), solved by [`qp`]
//!   (a dual active-set method on the factored Hessian) with clarabel as the
//!   reference and fallback.
//! * [`passive`]: u = 0.
//! * [`bound`]: the clairvoyant bound J*, the least episode cost any agent can reach
//!   with the whole road and reference known (a backward sweep, or one sparse QP).
//! * [`onnx`]: an exported RL policy (`taps export --onnx`) on `tract-onnx`, with a
//!   direct evaluator for MLP graphs one observation at a time.
//! * [`agent`]: the common [`Agent`] trait and the batched [`act_batch`].
//!
//! Every agent reads x, the reference preview and the road preview from the
//! env's observation through its [`taps_env_core::ObsLayout`], and returns the
//! action `u / travel_limit` in [−1, 1]. The internal model is the paper's
//! eq. 9 (road held constant over a sample) by default, or the plant's
//! piecewise-linear road with [`ControlModel::with_road_hold`]`(RoadHold::Foh)`
//! (the `road_model="foh"` option in Python); the default cost is the env's
//! reward weights, so every agent is judged on the cost it minimizes.
//!
//! [`ControlModel::with_road_hold`]: model::ControlModel::with_road_hold

pub mod agent;
pub mod bound;
pub mod error;
pub mod lqr;
pub mod model;
pub mod mpc;
pub mod obs;
pub mod onnx;
mod onnx_mlp;
pub mod passive;
pub mod qp;
pub mod riccati;

pub use agent::{act_batch, act_batch_serial, Agent};
pub use bound::{clairvoyant_bound, Bound, BoundMethod, BoundOptions, BoundSolver};
pub use error::{AgentError, Result};
pub use lqr::{Lqr, LqrMode};
pub use model::ControlModel;
pub use mpc::{
    Mpc, MpcOptions, MpcStats, MpcStatus, MpcStep, QpProblem, QpSolverKind, DEFAULT_HORIZON,
};
pub use obs::{ObsChecker, ObsReader};
pub use onnx::{OnnxMeta, OnnxPolicy};
pub use passive::Passive;
pub use qp::{ActiveSetQp, QpBounds, QpData, QpOutcome, QpSettings, QpStatus};
pub use riccati::{
    dare_residual, solve_dare, solve_dare_with, spectral_radius, DareOptions, DareSolution,
};
