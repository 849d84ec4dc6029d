//! `taps-deploy`: what runs on the vehicle computer.
//!
//! * [`codec`]: the shipped DBC, parsed at start-up; CRC-8/AUTOSAR; raw units.
//! * [`protocol`]: the TAPS message set on the codec (sensor map, command frames).
//! * [`supervisor`]: the safety state machine on an injected clock.
//! * [`estimator`]: the steady-state Kalman filter and the actuator LPF mapping.
//! * [`controller`]: the agent, built from the model, and its observation (previews
//!   from the scenario spec, no simulator); the binary and the Python loop share it.
//! * [`host`]: one control period without I/O.
//! * [`bus`]: the bus trait; in-process, socketcand and SocketCAN buses.
//! * [`runtime`]: the real-time loop of the `taps-deploy` binary.
//! * [`log`]: MCAP session logs on the schemas shared with Python.

pub mod bus;
pub mod codec;
pub mod controller;
pub mod error;
pub mod estimator;
pub mod host;
pub mod log;
pub mod protocol;
pub mod runtime;
pub mod simcar;
pub mod supervisor;

pub use codec::{crc8_autosar, CanFrame, Codec, Decoded};
pub use controller::Controller;
pub use error::{DeployError, Result};
pub use host::{Host, HostConfig};
pub use protocol::Protocol;
pub use supervisor::{Fault, Mode, Output, State, Supervisor, SupervisorConfig};
