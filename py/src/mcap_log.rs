//! Binding of the `mcap` crate's writer: JSON channels in chunks, flushed at least every
//! `flush_interval` seconds so that a crash loses at most that much of the log.
//!
//! The Python side (`taps_gym.deploy.mcaplog`) owns the schemas and the message contents; this
//! class only frames bytes into MCAP records.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::raise;

type Inner = mcap::Writer<BufWriter<File>>;

struct State {
    writer: Inner,
    channels: Vec<u16>,
    sequence: u32,
    messages: u64,
    last_flush: Instant,
    flushes: u64,
}

/// An MCAP file being written: `add_channel`, then `write` JSON messages; `close` writes the summary.
#[pyclass(module = "taps_gym._core")]
pub struct McapWriter {
    state: Mutex<Option<State>>,
    path: String,
    flush_interval: Duration,
}

impl std::fmt::Debug for McapWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapWriter")
            .field("path", &self.path)
            .field("flush_interval", &self.flush_interval)
            .finish_non_exhaustive()
    }
}

fn io_err(path: &str, e: impl std::fmt::Display) -> PyErr {
    PyOSError::new_err(format!("MCAP log {path}: {e}"))
}

impl McapWriter {
    /// Runs `f` on the open writer, or raises `ValueError` when the log is closed.
    fn with_state<T>(&self, f: impl FnOnce(&mut State) -> PyResult<T>) -> PyResult<T> {
        let mut guard = self
            .state
            .lock()
            .map_err(|_| io_err(&self.path, "writer lock poisoned by an earlier failure"))?;
        match guard.as_mut() {
            Some(state) => f(state),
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
        py: Python<'_>,
        path: std::path::PathBuf,
        chunk_size: u64,
        flush_interval: f64,
        profile: &str,
    ) -> PyResult<Self> {
        if !(flush_interval.is_finite() && flush_interval > 0.0 && flush_interval <= 1.0) {
            return Err(raise(
                py,
                "ConfigError",
                format!(
                    "invalid value for `flush_interval`: {flush_interval} (allowed: 0 < s <= 1)"
                ),
            ));
        }
        if chunk_size < 1024 {
            return Err(raise(
                py,
                "ConfigError",
                format!("invalid value for `chunk_size`: {chunk_size} (allowed: >= 1024 bytes)"),
            ));
        }
        let shown = path.display().to_string();
        let file = File::create(&path).map_err(|e| io_err(&shown, e))?;
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(chunk_size))
            .profile(profile)
            .library(format!("taps-gym {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|e| io_err(&shown, e))?;
        Ok(Self {
            state: Mutex::new(Some(State {
                writer,
                channels: Vec::new(),
                sequence: 0,
                messages: 0,
                last_flush: Instant::now(),
                flushes: 0,
            })),
            path: shown,
            flush_interval: Duration::from_secs_f64(flush_interval),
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
        self.with_state(|s| Ok(s.messages))
    }

    /// Chunk flushes so far (explicit and periodic).
    #[getter]
    fn flushes(&self) -> PyResult<u64> {
        self.with_state(|s| Ok(s.flushes))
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
        let path = self.path.clone();
        self.with_state(|s| {
            let schema = s
                .writer
                .add_schema(schema_name, "jsonschema", json_schema.as_bytes())
                .map_err(|e| io_err(&path, e))?;
            let id = s
                .writer
                .add_channel(schema, topic, "json", &meta)
                .map_err(|e| io_err(&path, e))?;
            if !s.channels.contains(&id) {
                s.channels.push(id);
            }
            Ok(id)
        })
    }

    /// Writes one message (`data`: the JSON bytes) at `log_time_ns`; flushes the chunk when
    /// `flush_interval` has passed since the last flush.
    #[pyo3(signature = (channel, log_time_ns, data, publish_time_ns=None))]
    fn write(
        &self,
        py: Python<'_>,
        channel: u16,
        log_time_ns: u64,
        data: &[u8],
        publish_time_ns: Option<u64>,
    ) -> PyResult<()> {
        let path = self.path.clone();
        let interval = self.flush_interval;
        self.with_state(|s| {
            if !s.channels.contains(&channel) {
                return Err(raise(
                    py,
                    "ConfigError",
                    format!(
                        "unknown MCAP channel id {channel} (added: {:?})",
                        s.channels
                    ),
                ));
            }
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: s.sequence,
                log_time: log_time_ns,
                publish_time: publish_time_ns.unwrap_or(log_time_ns),
            };
            s.writer
                .write_to_known_channel(&header, data)
                .map_err(|e| io_err(&path, e))?;
            s.sequence = s.sequence.wrapping_add(1);
            s.messages += 1;
            if s.last_flush.elapsed() >= interval {
                s.writer.flush().map_err(|e| io_err(&path, e))?;
                s.last_flush = Instant::now();
                s.flushes += 1;
            }
            Ok(())
        })
    }

    /// Finishes the current chunk and flushes it to the file.
    ///
    /// The GIL stays held: a flush is one chunk of at most `chunk_size` bytes, and holding the
    /// GIL keeps the writer's lock free of GIL/lock-order deadlocks between Python threads.
    fn flush(&self) -> PyResult<()> {
        let path = self.path.clone();
        self.with_state(|s| {
            s.writer.flush().map_err(|e| io_err(&path, e))?;
            s.last_flush = Instant::now();
            s.flushes += 1;
            Ok(())
        })
    }

    /// Writes the summary and footer and closes the file; returns the message count.
    /// Closing twice is a no-op that returns 0.
    fn close(&self) -> PyResult<u64> {
        let taken = self
            .state
            .lock()
            .map_err(|_| io_err(&self.path, "writer lock poisoned by an earlier failure"))?
            .take();
        let Some(mut s) = taken else {
            return Ok(0);
        };
        let path = self.path.clone();
        s.writer.finish().map_err(|e| io_err(&path, e))?;
        Ok(s.messages)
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
