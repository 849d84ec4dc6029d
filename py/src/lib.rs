//! Thin PyO3 bindings.
