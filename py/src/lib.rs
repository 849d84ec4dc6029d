//! `taps_gym._core`: thin PyO3 bindings of `taps-env-core`, `taps-agents` and `taps-deploy`.
//!
//! This crate only converts types and errors and releases the GIL around batched
//! work; the user-facing API is the Python package `taps_gym`.

mod agents;
mod arrays;
mod deploy;
mod errors;
mod mcap_log;
mod sim;

use pyo3::prelude::*;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<sim::Sim>()?;
    m.add_class::<agents::LqrAgent>()?;
    m.add_class::<agents::MpcAgent>()?;
    m.add_class::<agents::OnnxAgent>()?;
    m.add_class::<mcap_log::McapWriter>()?;
    m.add_class::<deploy::DeployCodec>()?;
    m.add_class::<deploy::DeploySupervisor>()?;
    m.add_class::<deploy::DeployKalman>()?;
    m.add_class::<deploy::DeployController>()?;
    m.add_function(wrap_pyfunction!(deploy::deploy_sensor_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(deploy::deploy_crc8_autosar, m)?)?;
    m.add_function(wrap_pyfunction!(deploy::deploy_stop_signals, m)?)?;
    m.add_function(wrap_pyfunction!(deploy::deploy_check_rate, m)?)?;
    m.add_function(wrap_pyfunction!(agents::solve_dare, m)?)?;
    m.add_function(wrap_pyfunction!(agents::clairvoyant_bound, m)?)?;
    m.add_function(wrap_pyfunction!(sim::linear_system, m)?)?;
    m.add_function(wrap_pyfunction!(sim::sim_options, m)?)?;
    m.add_function(wrap_pyfunction!(sim::obs_layout, m)?)?;
    sim::add_constants(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
