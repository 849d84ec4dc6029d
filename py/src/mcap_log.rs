//! Binding of the deploy crate's MCAP JSON-channel writer (`taps_deploy::log`), the one the
//! `taps-deploy` binary logs with: chunks flushed at least every `flush_interval` seconds so
//! that a crash loses at most that much of the log.
//!
//! The Python side (`taps_gym.deploy.mcaplog`) writes the messages on the shared schemas; this
//! class only converts types and errors.

use std::collections::BTreeMap;
use std::sync::Mutex;

use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use taps_deploy::log::McapJsonWriter;
use taps_deploy::DeployError;

use crate::errors::Class;

/// An MCAP file being written: `add_channel`, then `write` JSON messages; `close` writes the summary.
#[pyclass(module = "taps_gym._core")]
pub struct McapWriter {
    state: Mutex<Option<McapJsonWriter>>,
    path: String,
}

impl std::fmt::Debug for McapWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapWriter")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

/// A bad argument is a `ConfigError`; everything else (the file system) an `OSError`.
fn log_err(e: DeployError) -> PyErr {
    match e {
        DeployError::Invalid { .. } => Class::Config.err(e.to_string()),
        other => PyOSError::new_err(other.to_string()),
    }
}

impl McapWriter {
    /// Runs `f` on the open writer, or raises `ValueError` when the log is closed.
    fn with_writer<T>(
        &self,
        f: impl FnOnce(&mut McapJsonWriter) -> Result<T, DeployError>,
    ) -> PyResult<T> {
        let mut guard = self.state.lock().map_err(|_| {
            PyOSError::new_err(format!(
                "MCAP log {}: writer lock poisoned by an earlier failure",
                self.path
            ))
        })?;
        match guard.as_mut() {
            Some(w) => f(w).map_err(log_err),
            None => Err(PyValueError::new_err(format!(
                "MCAP log {} is closed",
                self.path
            ))),
        }
    }
}

#[pymethods]
impl McapWriter {
    /// Creates (truncates) `path`. `chunk_size` is the target uncompressed chunk size in bytes;
    /// `flush_interval` (s) bounds the time between chunk flushes.
    #[new]
    #[pyo3(signature = (path, *, chunk_size=262_144, flush_interval=0.5, profile="taps-gym"))]
    fn new(
        path: std::path::PathBuf,
        chunk_size: u64,
        flush_interval: f64,
        profile: &str,
    ) -> PyResult<Self> {
        let writer =
            McapJsonWriter::create(&path, chunk_size, flush_interval, profile).map_err(log_err)?;
        Ok(Self {
            path: writer.path().to_string(),
            state: Mutex::new(Some(writer)),
        })
    }

    /// The file being written.
    #[getter]
    fn path(&self) -> String {
        self.path.clone()
    }

    /// Messages written so far.
    #[getter]
    fn messages(&self) -> PyResult<u64> {
        self.with_writer(|w| Ok(w.messages()))
    }

    /// Chunk flushes so far (explicit and periodic).
    #[getter]
    fn flushes(&self) -> PyResult<u64> {
        self.with_writer(|w| Ok(w.flushes()))
    }

    /// Whether `close` has run.
    #[getter]
    fn closed(&self) -> bool {
        self.state.lock().map(|g| g.is_none()).unwrap_or(true)
    }

    /// Adds a JSON channel with its JSON-schema; returns the channel id for `write`.
    #[pyo3(signature = (topic, schema_name, json_schema, metadata=None))]
    fn add_channel(
        &self,
        topic: &str,
        schema_name: &str,
        json_schema: &str,
        metadata: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<u16> {
        let mut meta = BTreeMap::new();
        if let Some(d) = metadata {
            for (k, v) in d.iter() {
                meta.insert(k.extract::<String>()?, v.extract::<String>()?);
            }
        }
        self.with_writer(|w| w.add_channel(topic, schema_name, json_schema, &meta))
    }

    /// Writes one message (`data`: the JSON bytes) at `log_time_ns`; flushes the chunk when
    /// `flush_interval` has passed since the last flush.
    #[pyo3(signature = (channel, log_time_ns, data, publish_time_ns=None))]
    fn write(
        &self,
        channel: u16,
        log_time_ns: u64,
        data: &[u8],
        publish_time_ns: Option<u64>,
    ) -> PyResult<()> {
        self.with_writer(|w| w.write(channel, log_time_ns, publish_time_ns, data))
    }

    /// Finishes the current chunk and flushes it to the file.
    ///
    /// The GIL stays held: a flush is one chunk of at most `chunk_size` bytes, and holding the
    /// GIL keeps the writer's lock free of GIL/lock-order deadlocks between Python threads.
    fn flush(&self) -> PyResult<()> {
        self.with_writer(McapJsonWriter::flush)
    }

    /// Writes the summary and footer and closes the file; returns the message count.
    /// Closing twice is a no-op that returns 0.
    fn close(&self) -> PyResult<u64> {
        let taken = self
            .state
            .lock()
            .map_err(|_| {
                PyOSError::new_err(format!(
                    "MCAP log {}: writer lock poisoned by an earlier failure",
                    self.path
                ))
            })?
            .take();
        match taken {
            Some(w) => w.finish().map_err(log_err),
            None => Ok(0),
        }
    }

    fn __enter__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    #[pyo3(signature = (*_args))]
    fn __exit__(&self, _args: &Bound<'_, pyo3::types::PyTuple>) -> PyResult<bool> {
        self.close()?;
        Ok(false)
    }
}
