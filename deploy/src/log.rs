//! MCAP logs: the session log of the `taps-deploy` binary and the JSON-channel writer that
//! Python's `SessionLog` uses through the binding (`_core.McapWriter`).
//!
//! One schema set for sim episodes and deploy sessions: `py/taps_gym/deploy/log_schemas.json`
//! (topic → schema name, schema name → JSON schema), embedded here and read by
//! `taps_gym.deploy.mcaplog`, so a log from the binary reads like one from the Python loop.
//! Chunks are flushed at least every `flush_interval`, so a crash loses at most that much.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::{json, Map, Value};

use crate::error::{DeployError, Result};

/// The shared schema file.
pub const SCHEMAS_JSON: &str = include_str!("../../py/taps_gym/deploy/log_schemas.json");

fn log_err(path: &str, e: impl std::fmt::Display) -> DeployError {
    DeployError::Log(format!("{path}: {e}"))
}

/// An MCAP file of JSON channels, written in uncompressed chunks.
pub struct McapJsonWriter {
    writer: mcap::Writer<BufWriter<File>>,
    path: String,
    channels: Vec<u16>,
    sequence: u32,
    messages: u64,
    flushes: u64,
    last_flush: Instant,
    flush_interval: Duration,
}

impl std::fmt::Debug for McapJsonWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapJsonWriter")
            .field("path", &self.path)
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

impl McapJsonWriter {
    /// Creates (truncates) `path`. `chunk_size`: the target uncompressed chunk size in bytes
    /// (≥ 1024); `flush_interval`: the longest time between chunk flushes, s (0 < s ≤ 1).
    pub fn create(
        path: &Path,
        chunk_size: u64,
        flush_interval: f64,
        profile: &str,
    ) -> Result<Self> {
        if !(flush_interval.is_finite() && flush_interval > 0.0 && flush_interval <= 1.0) {
            return Err(DeployError::invalid(
                "flush_interval",
                flush_interval,
                "0 < s <= 1",
            ));
        }
        if chunk_size < 1024 {
            return Err(DeployError::invalid(
                "chunk_size",
                chunk_size,
                ">= 1024 bytes",
            ));
        }
        let shown = path.display().to_string();
        let file = File::create(path).map_err(|e| log_err(&shown, e))?;
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(chunk_size))
            .profile(profile)
            .library(format!("taps-gym {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|e| log_err(&shown, e))?;
        Ok(Self {
            writer,
            path: shown,
            channels: Vec::new(),
            sequence: 0,
            messages: 0,
            flushes: 0,
            last_flush: Instant::now(),
            flush_interval: Duration::from_secs_f64(flush_interval),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Chunk flushes so far (explicit and periodic).
    pub fn flushes(&self) -> u64 {
        self.flushes
    }

    /// Adds a JSON channel with its JSON schema; returns the channel id for [`Self::write`].
    pub fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        json_schema: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<u16> {
        let schema = self
            .writer
            .add_schema(schema_name, "jsonschema", json_schema.as_bytes())
            .map_err(|e| log_err(&self.path, e))?;
        let id = self
            .writer
            .add_channel(schema, topic, "json", metadata)
            .map_err(|e| log_err(&self.path, e))?;
        if !self.channels.contains(&id) {
            self.channels.push(id);
        }
        Ok(id)
    }

    /// Writes one message (JSON bytes) at `log_time_ns`; flushes the chunk when
    /// `flush_interval` has passed since the last flush.
    pub fn write(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        publish_time_ns: Option<u64>,
        data: &[u8],
    ) -> Result<()> {
        if !self.channels.contains(&channel) {
            return Err(DeployError::invalid(
                "MCAP channel id",
                channel,
                format!("one added: {:?}", self.channels),
            ));
        }
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns.unwrap_or(log_time_ns),
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| log_err(&self.path, e))?;
        self.sequence = self.sequence.wrapping_add(1);
        self.messages += 1;
        if self.last_flush.elapsed() >= self.flush_interval {
            self.flush()?;
        }
        Ok(())
    }

    /// Finishes the current chunk and flushes it to the file.
    pub fn flush(&mut self) -> Result<()> {
        self.writer.flush().map_err(|e| log_err(&self.path, e))?;
        self.last_flush = Instant::now();
        self.flushes += 1;
        Ok(())
    }

    /// Writes the summary and footer; returns the message count.
    pub fn finish(mut self) -> Result<u64> {
        self.writer.finish().map_err(|e| log_err(&self.path, e))?;
        Ok(self.messages)
    }
}

/// A JSON array with non-finite entries as `null` (as Python's `_list`).
pub fn json_list(v: &[f64]) -> Value {
    Value::Array(
        v.iter()
            .map(|x| {
                serde_json::Number::from_f64(*x)
                    .map(Value::Number)
                    .unwrap_or(Value::Null)
            })
            .collect(),
    )
}

/// (x, y, z, w) of pitch θ about +y after roll φ about +x (as Python's `attitude_quaternion`).
pub fn attitude_quaternion(theta: f64, phi: f64) -> [f64; 4] {
    let (cy, sy) = ((theta / 2.0).cos(), (theta / 2.0).sin());
    let (cx, sx) = ((phi / 2.0).cos(), (phi / 2.0).sin());
    [cy * sx, sy * cx, -sy * sx, cy * cx]
}

/// A session log with every topic of the shared schema file.
#[derive(Debug)]
pub struct SessionLog {
    writer: McapJsonWriter,
    topics: Vec<(String, u16)>,
}

impl SessionLog {
    /// Creates `path` with every topic and writes `/session` (`kind`: deploy, sim, …).
    pub fn create(path: &Path, kind: &str, config: Value) -> Result<Self> {
        let spec: Value = serde_json::from_str(SCHEMAS_JSON)
            .map_err(|e| DeployError::Log(format!("the embedded log schemas: {e}")))?;
        let (Some(topics), Some(schemas)) =
            (spec["topics"].as_object(), spec["schemas"].as_object())
        else {
            return Err(DeployError::Log(
                "the embedded log schemas lack `topics` or `schemas`".into(),
            ));
        };
        let mut writer = McapJsonWriter::create(path, 262_144, 0.5, "taps-gym")?;
        let mut ids = Vec::with_capacity(topics.len());
        for (topic, schema_name) in topics {
            let name = schema_name.as_str().unwrap_or_default();
            let schema = schemas.get(name).ok_or_else(|| {
                DeployError::Log(format!("topic {topic}: no schema named {name:?}"))
            })?;
            let id = writer.add_channel(topic, name, &schema.to_string(), &BTreeMap::new())?;
            ids.push((topic.clone(), id));
        }
        let mut log = Self {
            writer,
            topics: ids,
        };
        log.write("/session", 0, json!({"kind": kind, "config": config}))?;
        Ok(log)
    }

    /// Writes `msg` (an object) on `topic` at `t_ns` with its `timestamp`.
    pub fn write(&mut self, topic: &str, t_ns: u64, msg: Value) -> Result<()> {
        let Some(&(_, id)) = self.topics.iter().find(|(t, _)| t == topic) else {
            return Err(DeployError::invalid(
                "log topic",
                topic,
                "a topic of log_schemas.json",
            ));
        };
        let mut obj = Map::new();
        obj.insert(
            "timestamp".into(),
            json!({"sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000}),
        );
        if let Value::Object(m) = msg {
            obj.extend(m);
        }
        let bytes = serde_json::to_vec(&Value::Object(obj))
            .map_err(|e| DeployError::Log(format!("{topic}: {e}")))?;
        self.writer.write(id, t_ns, None, &bytes)
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.writer.messages()
    }

    /// The file.
    pub fn path(&self) -> &str {
        self.writer.path()
    }

    /// Writes the summary; returns the message count.
    pub fn finish(self) -> Result<u64> {
        self.writer.finish()
    }
}
