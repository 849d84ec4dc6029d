//! The TAPS CAN message set, driven by the shipped DBC (`py/taps_gym/deploy/taps.dbc`).
//!
//! The DBC is embedded with `include_str!` and parsed once at start-up with
//! `can-dbc`; nothing here hard-codes a bit position. Every frame: 11-bit id,
//! 8 bytes, byte 0 a CRC-8/AUTOSAR (poly 0x2F, init 0xFF, xorout 0xFF; the
//! `crc` crate's `CRC_8_AUTOSAR`) over the payload with the CRC signal zero,
//! bits 8–11 a 4-bit counter.
//!
//! Values travel as raw integers: encoding rounds `(v − offset)/factor` half to
//! even (as the Python codec through cantools does) and refuses a raw value
//! outside the signal's range (strict); decoding keeps the raw integers, so the
//! supervisor's range checks compare integers (a legal ±0.3 m never trips RANGE
//! through a 0.30000000000000004).

use can_dbc::{ByteOrder, Dbc, ValueType};
use crc::{Crc, CRC_8_AUTOSAR};

use crate::error::{DeployError, Result};

/// The DBC the runtime is built for.
pub const DBC_TEXT: &str = include_str!("../../py/taps_gym/deploy/taps.dbc");

/// The most signals one message may carry (the DBC's largest has 7).
pub const MAX_SIGNALS: usize = 8;

const CRC8: Crc<u8> = Crc::<u8>::new(&CRC_8_AUTOSAR);

/// CRC-8/AUTOSAR of `data` (poly 0x2F, init 0xFF, no reflection, xorout 0xFF).
pub fn crc8_autosar(data: &[u8]) -> u8 {
    CRC8.checksum(data)
}

/// A CAN frame on the wire (classic CAN, up to 8 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CanFrame {
    /// The identifier (11 or 29 bits).
    pub id: u32,
    /// Data length, 0..=8.
    pub len: u8,
    /// The data bytes (only `len` of them count).
    pub data: [u8; 8],
    /// A 29-bit identifier.
    pub extended: bool,
    /// A remote or error frame (never decoded).
    pub special: bool,
}

impl CanFrame {
    /// A standard data frame.
    pub fn new(id: u32, data: &[u8]) -> Self {
        let mut d = [0u8; 8];
        let n = data.len().min(8);
        d[..n].copy_from_slice(&data[..n]);
        Self {
            id,
            len: n as u8,
            data: d,
            extended: false,
            special: false,
        }
    }

    /// The `len` data bytes.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }
}

/// One signal of a message, in raw units.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalSpec {
    /// The DBC name.
    pub name: String,
    /// Start bit (little-endian).
    pub start: u32,
    /// Width in bits (1..=32).
    pub size: u32,
    /// Two's complement.
    pub signed: bool,
    /// Physical = raw · factor + offset.
    pub factor: f64,
    /// Physical = raw · factor + offset.
    pub offset: f64,
    /// The DBC's physical range.
    pub min: f64,
    /// The DBC's physical range.
    pub max: f64,
    /// The physical range in raw units (rounded to the nearest integer).
    pub raw_min: i64,
    /// The physical range in raw units (rounded to the nearest integer).
    pub raw_max: i64,
}

impl SignalSpec {
    /// The physical value of a raw integer.
    pub fn physical(&self, raw: i64) -> f64 {
        raw as f64 * self.factor + self.offset
    }

    /// The raw integer of a physical value (round half to even), unchecked.
    pub fn raw_of(&self, value: f64) -> f64 {
        ((value - self.offset) / self.factor).round_ties_even()
    }

    /// Whether a raw value lies in the DBC range.
    pub fn in_range(&self, raw: i64) -> bool {
        (self.raw_min..=self.raw_max).contains(&raw)
    }

    fn bit_range(&self) -> (i64, i64) {
        if self.signed {
            (-(1i64 << (self.size - 1)), (1i64 << (self.size - 1)) - 1)
        } else {
            (0, (1i64 << self.size) - 1)
        }
    }
}

/// One message of the DBC.
#[derive(Debug, Clone, PartialEq)]
pub struct MessageSpec {
    /// The DBC name.
    pub name: String,
    /// The 11-bit id.
    pub id: u32,
    /// The DLC (8).
    pub len: usize,
    /// Its signals in DBC order.
    pub signals: Vec<SignalSpec>,
    /// The index of `<NAME>_CRC` in `signals`.
    pub crc: usize,
    /// The index of `<NAME>_COUNTER` in `signals`.
    pub counter: usize,
    /// The bits of the CRC signal.
    pub crc_mask: [u8; 8],
}

impl MessageSpec {
    /// The index of a signal by name.
    pub fn signal(&self, name: &str) -> Result<usize> {
        self.signals
            .iter()
            .position(|s| s.name == name)
            .ok_or_else(|| DeployError::Unknown {
                kind: "signal",
                name: format!("{}.{name}", self.name),
            })
    }
}

/// A received frame as the supervisor sees it: raw integers, no floats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decoded {
    /// The message index in the codec.
    pub msg: usize,
    /// The raw value of every signal (in the message's signal order; rest zero).
    pub raw: [i64; MAX_SIGNALS],
    /// The counter (None when the frame is too short to hold one).
    pub counter: Option<u8>,
    /// The CRC matched.
    pub crc_ok: bool,
    /// The length matched the DBC.
    pub length_ok: bool,
}

/// Encodes and decodes the message set; one transmit counter per message.
#[derive(Debug, Clone)]
pub struct Codec {
    messages: Vec<MessageSpec>,
    tx_counter: Vec<u8>,
}

fn dbc_err(e: impl std::fmt::Debug) -> DeployError {
    let mut s = format!("{e:?}");
    s.truncate(200);
    DeployError::Dbc(s)
}

fn raw_bound(value: f64, factor: f64, offset: f64) -> i64 {
    ((value - offset) / factor).round() as i64
}

impl Codec {
    /// The codec of the shipped DBC.
    pub fn new() -> Result<Self> {
        Self::from_dbc(DBC_TEXT)
    }

    /// The codec of a DBC text (every message: 8 bytes, little-endian signals,
    /// `<NAME>_CRC` at bits 0–7 and `<NAME>_COUNTER`).
    pub fn from_dbc(text: &str) -> Result<Self> {
        let dbc = Dbc::try_from(text).map_err(dbc_err)?;
        let mut messages = Vec::new();
        for m in dbc.messages() {
            let name = m.name().clone();
            let len = usize::try_from(*m.size()).unwrap_or(usize::MAX);
            if len != 8 {
                return Err(DeployError::Dbc(format!("{name}: length {len} (needs 8)")));
            }
            if m.signals().len() > MAX_SIGNALS {
                return Err(DeployError::Dbc(format!(
                    "{name}: {} signals (at most {MAX_SIGNALS})",
                    m.signals().len()
                )));
            }
            let mut signals = Vec::new();
            for s in m.signals() {
                if *s.byte_order() != ByteOrder::LittleEndian {
                    return Err(DeployError::Dbc(format!("{name}.{}: big-endian", s.name())));
                }
                let (start, size) = (s.start_bit as u32, s.size as u32);
                if size == 0 || size > 32 || start + size > 64 {
                    return Err(DeployError::Dbc(format!(
                        "{name}.{}: bits {start}+{size} outside 64",
                        s.name()
                    )));
                }
                if !(s.factor.is_finite() && s.factor != 0.0) {
                    return Err(DeployError::Dbc(format!(
                        "{name}.{}: factor {}",
                        s.name(),
                        s.factor
                    )));
                }
                signals.push(SignalSpec {
                    name: s.name().clone(),
                    start,
                    size,
                    signed: *s.value_type() == ValueType::Signed,
                    factor: s.factor,
                    offset: s.offset,
                    min: s.min,
                    max: s.max,
                    raw_min: raw_bound(s.min, s.factor, s.offset),
                    raw_max: raw_bound(s.max, s.factor, s.offset),
                });
            }
            let find = |suffix: &str| {
                let want = format!("{name}_{suffix}");
                signals
                    .iter()
                    .position(|s| s.name == want)
                    .ok_or_else(|| DeployError::Dbc(format!("{name}: no signal {want}")))
            };
            let crc = find("CRC")?;
            let counter = find("COUNTER")?;
            let c = &signals[crc];
            let mut crc_mask = [0u8; 8];
            for bit in c.start..c.start + c.size {
                crc_mask[(bit / 8) as usize] |= 1 << (bit % 8);
            }
            messages.push(MessageSpec {
                name,
                id: m.id().raw(),
                len,
                signals,
                crc,
                counter,
                crc_mask,
            });
        }
        let n = messages.len();
        Ok(Self {
            messages,
            tx_counter: vec![0; n],
        })
    }

    /// Every message.
    pub fn messages(&self) -> &[MessageSpec] {
        &self.messages
    }

    /// A message by index.
    pub fn spec(&self, msg: usize) -> Option<&MessageSpec> {
        self.messages.get(msg)
    }

    /// The index of a message by name.
    pub fn index(&self, name: &str) -> Result<usize> {
        self.messages
            .iter()
            .position(|m| m.name == name)
            .ok_or_else(|| DeployError::Unknown {
                kind: "message",
                name: name.into(),
            })
    }

    /// The index of the message with this id.
    pub fn index_of_id(&self, id: u32) -> Option<usize> {
        self.messages.iter().position(|m| m.id == id)
    }

    /// The name of a message index ("?" when unknown).
    pub fn name(&self, msg: usize) -> &str {
        self.messages.get(msg).map_or("?", |m| m.name.as_str())
    }

    /// The next transmit counter of a message (then advanced mod 16).
    pub fn next_counter(&mut self, msg: usize) -> u8 {
        match self.tx_counter.get_mut(msg) {
            Some(c) => {
                let out = *c;
                *c = (out + 1) % 16;
                out
            }
            None => 0,
        }
    }

    /// The current transmit counter of every message (for tests and logs).
    pub fn tx_counters(&self) -> &[u8] {
        &self.tx_counter
    }

    /// Encodes raw values (every signal but CRC and counter, in signal order;
    /// CRC and counter entries are ignored) with `counter`, strictly.
    pub fn encode_raw(
        &self,
        msg: usize,
        raw: &[i64; MAX_SIGNALS],
        counter: u8,
    ) -> Result<CanFrame> {
        let spec = self.messages.get(msg).ok_or_else(|| DeployError::Unknown {
            kind: "message index",
            name: msg.to_string(),
        })?;
        let mut word: u64 = 0;
        for (i, s) in spec.signals.iter().enumerate() {
            let r = if i == spec.crc {
                0
            } else if i == spec.counter {
                i64::from(counter % 16)
            } else {
                raw[i]
            };
            let (lo, hi) = s.bit_range();
            if (i != spec.crc && i != spec.counter && !s.in_range(r)) || r < lo || r > hi {
                return Err(DeployError::Encode {
                    message: spec.name.clone(),
                    signal: s.name.clone(),
                    value: s.physical(r),
                    why: format!(
                        "raw {r} outside [{}, {}] (the DBC range [{}, {}])",
                        s.raw_min.max(lo),
                        s.raw_max.min(hi),
                        s.min,
                        s.max
                    ),
                });
            }
            let mask = (1u64 << s.size) - 1;
            word |= ((r as u64) & mask) << s.start;
        }
        let mut data = word.to_le_bytes();
        let crc = crc8_autosar(&data[..spec.len]);
        // The CRC signal is bits 0..8 in this DBC; place it through its mask generally.
        let c = &spec.signals[spec.crc];
        let w = u64::from_le_bytes(data) | (u64::from(crc) << c.start);
        data = w.to_le_bytes();
        Ok(CanFrame::new(spec.id, &data[..spec.len]))
    }

    /// Encodes physical values (in signal order; CRC and counter entries ignored).
    pub fn encode(&self, msg: usize, values: &[f64; MAX_SIGNALS], counter: u8) -> Result<CanFrame> {
        let spec = self.messages.get(msg).ok_or_else(|| DeployError::Unknown {
            kind: "message index",
            name: msg.to_string(),
        })?;
        let mut raw = [0i64; MAX_SIGNALS];
        for (i, s) in spec.signals.iter().enumerate() {
            if i == spec.crc || i == spec.counter {
                continue;
            }
            let v = values[i];
            if !v.is_finite() {
                return Err(DeployError::Encode {
                    message: spec.name.clone(),
                    signal: s.name.clone(),
                    value: v,
                    why: "not finite".into(),
                });
            }
            let r = s.raw_of(v);
            // Out of i64 range is out of range: clamp far outside so the check refuses it.
            raw[i] = if r.abs() < 9.0e15 {
                r as i64
            } else {
                i64::MAX / 2
            };
        }
        self.encode_raw(msg, &raw, counter)
    }

    /// Encodes with the message's next transmit counter.
    pub fn encode_next(&mut self, msg: usize, values: &[f64; MAX_SIGNALS]) -> Result<CanFrame> {
        let c = self.tx_counter.get(msg).copied().unwrap_or(0);
        let f = self.encode(msg, values, c)?;
        self.next_counter(msg);
        Ok(f)
    }

    /// Whether the CRC of `data` matches (the CRC bits zeroed, then CRC-8/AUTOSAR).
    pub fn check_crc(&self, msg: usize, data: &[u8]) -> bool {
        let Some(spec) = self.messages.get(msg) else {
            return false;
        };
        if data.len() != spec.len {
            return false;
        }
        let mut buf = [0u8; 8];
        buf[..spec.len].copy_from_slice(data);
        let c = &spec.signals[spec.crc];
        let word = u64::from_le_bytes(buf);
        let got = (word >> c.start) & ((1u64 << c.size) - 1);
        for (b, m) in buf.iter_mut().zip(spec.crc_mask) {
            *b &= !m;
        }
        u64::from(crc8_autosar(&buf[..spec.len])) == got
    }

    /// The supervisor's view of a received frame (`None`: an id outside the DBC,
    /// an extended id, or a remote/error frame). Never panics.
    pub fn decode(&self, frame: &CanFrame) -> Option<Decoded> {
        if frame.extended || frame.special {
            return None;
        }
        let msg = self.index_of_id(frame.id)?;
        let spec = &self.messages[msg];
        let data = frame.payload();
        let mut out = Decoded {
            msg,
            raw: [0; MAX_SIGNALS],
            counter: None,
            crc_ok: false,
            length_ok: data.len() == spec.len,
        };
        if !out.length_ok {
            return Some(out);
        }
        let mut buf = [0u8; 8];
        buf[..spec.len].copy_from_slice(data);
        let word = u64::from_le_bytes(buf);
        for (i, s) in spec.signals.iter().enumerate() {
            let mask = (1u64 << s.size) - 1;
            let u = (word >> s.start) & mask;
            out.raw[i] = if s.signed && (u >> (s.size - 1)) & 1 == 1 {
                (u | !mask) as i64
            } else {
                u as i64
            };
        }
        out.counter = Some((out.raw[spec.counter] & 0xF) as u8);
        out.crc_ok = self.check_crc(msg, data);
        Some(out)
    }

    /// The physical value of signal `sig` of a decoded frame.
    pub fn value(&self, d: &Decoded, sig: usize) -> f64 {
        self.messages
            .get(d.msg)
            .and_then(|m| m.signals.get(sig))
            .map_or(f64::NAN, |s| s.physical(d.raw[sig]))
    }
}
