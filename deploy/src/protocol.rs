//! The TAPS message set on top of the [`Codec`]: which message carries which
//! sensor entry, the supervisor's receive checks from the DBC's ranges, and the
//! host's command frames. Indices are looked up once; the tick does no lookups.

use crate::codec::{CanFrame, Codec, Decoded, MAX_SIGNALS};
use crate::error::Result;
use crate::supervisor::{InputSpec, OperatorSpec, Output, SupervisorConfig};

/// The messages the car sends every period, in the order of the RX_VALID bits.
pub const SENSOR_MESSAGES: [&str; 7] = [
    "BODY_ATTITUDE",
    "BODY_RATES",
    "BODY_ACCEL",
    "ACT_STATUS_1",
    "ACT_STATUS_2",
    "ACT_STATUS_3",
    "ACT_STATUS_4",
];

/// Where each of the env's 17 sensor entries travels: (message, signal).
pub const SENSOR_SIGNALS: [(&str, &str); 17] = [
    ("BODY_ATTITUDE", "HEAVE"),
    ("BODY_ATTITUDE", "PITCH"),
    ("BODY_ATTITUDE", "ROLL"),
    ("BODY_RATES", "HEAVE_RATE"),
    ("BODY_RATES", "PITCH_RATE"),
    ("BODY_RATES", "ROLL_RATE"),
    ("BODY_ACCEL", "HEAVE_ACCEL"),
    ("BODY_ACCEL", "PITCH_ACCEL"),
    ("BODY_ACCEL", "ROLL_ACCEL"),
    ("ACT_STATUS_1", "ACT_POS_1"),
    ("ACT_STATUS_2", "ACT_POS_2"),
    ("ACT_STATUS_3", "ACT_POS_3"),
    ("ACT_STATUS_4", "ACT_POS_4"),
    ("ACT_STATUS_1", "ACT_SPEED_1"),
    ("ACT_STATUS_2", "ACT_SPEED_2"),
    ("ACT_STATUS_3", "ACT_SPEED_3"),
    ("ACT_STATUS_4", "ACT_SPEED_4"),
];

/// Number of sensor entries.
pub const N_SENSORS: usize = 17;

/// Resolved indices of the TAPS message set.
#[derive(Debug, Clone)]
pub struct Protocol {
    /// The codec (owns the transmit counters).
    pub codec: Codec,
    /// Message index of each sensor message, RX_VALID order.
    pub sensor_msgs: [usize; 7],
    /// (position in `sensor_msgs`, signal index) of each sensor entry.
    pub sensor_sigs: [(usize, usize); N_SENSORS],
    /// SUSP_CMD.
    pub susp_cmd: usize,
    /// HOST_STATUS.
    pub host_status: usize,
    /// OPERATOR_CMD.
    pub operator: usize,
    susp_mode: usize,
    susp_v: [usize; 4],
    st_state: usize,
    st_fault: usize,
    st_rx: usize,
    st_exec: usize,
    st_late: usize,
    op_request: usize,
    op_estop: usize,
    quality: usize,
    act_faults: [usize; 4],
}

impl Protocol {
    /// The protocol of the shipped DBC.
    pub fn new() -> Result<Self> {
        Self::from_codec(Codec::new()?)
    }

    /// The protocol over a codec.
    pub fn from_codec(codec: Codec) -> Result<Self> {
        let mut sensor_msgs = [0usize; 7];
        for (k, name) in SENSOR_MESSAGES.iter().enumerate() {
            sensor_msgs[k] = codec.index(name)?;
        }
        let mut sensor_sigs = [(0usize, 0usize); N_SENSORS];
        for (k, (m, s)) in SENSOR_SIGNALS.iter().enumerate() {
            let pos = SENSOR_MESSAGES.iter().position(|n| n == m).unwrap_or(0);
            let msg = codec.index(m)?;
            let sig = spec_signal(&codec, msg, s)?;
            sensor_sigs[k] = (pos, sig);
        }
        let susp_cmd = codec.index("SUSP_CMD")?;
        let host_status = codec.index("HOST_STATUS")?;
        let operator = codec.index("OPERATOR_CMD")?;
        let mut susp_v = [0usize; 4];
        let mut act_faults = [0usize; 4];
        for i in 0..4 {
            susp_v[i] = spec_signal(&codec, susp_cmd, &format!("V_CMD_{}", i + 1))?;
            act_faults[i] =
                spec_signal(&codec, sensor_msgs[3 + i], &format!("ACT_FAULTS_{}", i + 1))?;
        }
        Ok(Self {
            susp_mode: spec_signal(&codec, susp_cmd, "MODE")?,
            susp_v,
            st_state: spec_signal(&codec, host_status, "STATE")?,
            st_fault: spec_signal(&codec, host_status, "FAULT_CODE")?,
            st_rx: spec_signal(&codec, host_status, "RX_VALID")?,
            st_exec: spec_signal(&codec, host_status, "EXEC_TIME")?,
            st_late: spec_signal(&codec, host_status, "LATE_TICKS")?,
            op_request: spec_signal(&codec, operator, "REQUEST")?,
            op_estop: spec_signal(&codec, operator, "ESTOP")?,
            quality: spec_signal(&codec, sensor_msgs[0], "QUALITY")?,
            act_faults,
            sensor_msgs,
            sensor_sigs,
            susp_cmd,
            host_status,
            operator,
            codec,
        })
    }

    /// The supervisor's receive checks (the DBC ranges in raw units, QUALITY 1..15,
    /// the actuator fault bits zero, the IMU values frozen-checked), our own ids and
    /// the operator input with heartbeat `operator_timeout`.
    pub fn supervisor_config(
        &self,
        period: f64,
        v_max: f64,
        a_max: f64,
        operator_timeout: Option<f64>,
    ) -> SupervisorConfig {
        let mut inputs = Vec::new();
        for (k, &msg) in self.sensor_msgs.iter().enumerate() {
            let Some(spec) = self.codec.spec(msg) else {
                continue;
            };
            let mut ranges = Vec::new();
            let mut zero = Vec::new();
            let mut frozen = Vec::new();
            for (i, s) in spec.signals.iter().enumerate() {
                if i == spec.crc || i == spec.counter {
                    continue;
                }
                if k >= 3 && i == self.act_faults[k - 3] {
                    zero.push((i, s.name.clone()));
                } else if k == 0 && i == self.quality {
                    ranges.push((i, 1, 15, s.name.clone()));
                } else {
                    ranges.push((i, s.raw_min, s.raw_max, s.name.clone()));
                    if k < 3 {
                        frozen.push(i);
                    }
                }
            }
            inputs.push(InputSpec {
                name: spec.name.clone(),
                msg,
                period,
                ranges,
                zero_signals: zero,
                frozen_signals: frozen,
            });
        }
        SupervisorConfig {
            inputs,
            period,
            v_max,
            a_max,
            timeout_periods: 5.0,
            bad_frames_limit: 3,
            recover_frames: 5,
            frozen_frames: 10,
            max_counter_delta: 2,
            counter_modulo: 16,
            deadline: None,
            own_messages: vec![
                (self.susp_cmd, "SUSP_CMD".into()),
                (self.host_status, "HOST_STATUS".into()),
            ],
            operator: Some(OperatorSpec {
                msg: self.operator,
                estop: self.op_estop,
                request: self.op_request,
                timeout: operator_timeout,
            }),
        }
    }

    /// The position of a decoded sensor message in [`SENSOR_MESSAGES`] (None: not a sensor).
    pub fn sensor_position(&self, d: &Decoded) -> Option<usize> {
        self.sensor_msgs.iter().position(|&m| m == d.msg)
    }

    /// Writes the physical sensor entries of a sensor frame into `sensors`.
    pub fn store_sensors(&self, d: &Decoded, sensors: &mut [f64; N_SENSORS]) {
        let Some(pos) = self.sensor_position(d) else {
            return;
        };
        for (k, &(p, sig)) in self.sensor_sigs.iter().enumerate() {
            if p == pos {
                sensors[k] = self.codec.value(d, sig);
            }
        }
    }

    /// SUSP_CMD and HOST_STATUS for a supervised output (next counters).
    pub fn command_frames(
        &mut self,
        out: &Output,
        exec_time: f64,
        late_ticks: u64,
    ) -> Result<[CanFrame; 2]> {
        let mut v = [0.0; MAX_SIGNALS];
        v[self.susp_mode] = f64::from(out.mode as u8);
        for i in 0..4 {
            v[self.susp_v[i]] = out.speeds[i];
        }
        let cmd = self.codec.encode_next(self.susp_cmd, &v)?;
        let mut s = [0.0; MAX_SIGNALS];
        s[self.st_state] = f64::from(out.state as u8);
        s[self.st_fault] = f64::from(out.fault as u8);
        s[self.st_rx] = f64::from(out.rx_valid_mask & 0xFF);
        s[self.st_exec] = if exec_time.is_finite() {
            exec_time.clamp(0.0, 0.65535)
        } else {
            0.0
        };
        s[self.st_late] = late_ticks.min(255) as f64;
        let status = self.codec.encode_next(self.host_status, &s)?;
        Ok([cmd, status])
    }

    /// The speeds a SUSP_CMD frame carries after quantization, and its mode.
    pub fn sent_speeds(&self, frame: &CanFrame) -> Option<(u8, [f64; 4])> {
        let d = self.codec.decode(frame)?;
        if d.msg != self.susp_cmd || !d.length_ok {
            return None;
        }
        let mut v = [0.0; 4];
        for (i, x) in v.iter_mut().enumerate() {
            *x = self.codec.value(&d, self.susp_v[i]);
        }
        Some((d.raw[self.susp_mode] as u8, v))
    }

    /// HOST_STATUS (state, fault code) of a frame.
    pub fn host_status_of(&self, frame: &CanFrame) -> Option<(u8, u8)> {
        let d = self.codec.decode(frame)?;
        if d.msg != self.host_status || !d.length_ok {
            return None;
        }
        Some((d.raw[self.st_state] as u8, d.raw[self.st_fault] as u8))
    }

    /// An OPERATOR_CMD frame (next counter): request 0 none, 1 arm, 2 disarm, 3 reset, 4 e-stop.
    pub fn operator_frame(&mut self, request: u8, estop: bool) -> Result<CanFrame> {
        let mut v = [0.0; MAX_SIGNALS];
        v[self.op_request] = f64::from(request);
        v[self.op_estop] = f64::from(u8::from(estop));
        self.codec.encode_next(self.operator, &v)
    }

    /// The 7 sensor frames of one period from the 17 sensor entries (next counters).
    /// With `clip` (a real sensor saturates) values are clamped into the DBC ranges first.
    pub fn sensor_frames(
        &mut self,
        sensors: &[f64; N_SENSORS],
        quality: u8,
        faults: [u8; 4],
        clip: bool,
    ) -> Result<[CanFrame; 7]> {
        let mut vals = [[0.0; MAX_SIGNALS]; 7];
        for (k, &(pos, sig)) in self.sensor_sigs.iter().enumerate() {
            let mut v = sensors[k];
            if clip {
                if let Some(s) = self
                    .codec
                    .spec(self.sensor_msgs[pos])
                    .and_then(|m| m.signals.get(sig))
                {
                    v = v.clamp(s.min, s.max);
                }
            }
            vals[pos][sig] = v;
        }
        vals[0][self.quality] = f64::from(quality);
        for i in 0..4 {
            vals[3 + i][self.act_faults[i]] = f64::from(faults[i]);
        }
        let mut out = [CanFrame::default(); 7];
        for k in 0..7 {
            out[k] = self.codec.encode_next(self.sensor_msgs[k], &vals[k])?;
        }
        Ok(out)
    }
}

fn spec_signal(codec: &Codec, msg: usize, name: &str) -> Result<usize> {
    match codec.spec(msg) {
        Some(m) => m.signal(name),
        None => Err(crate::error::DeployError::Unknown {
            kind: "message index",
            name: msg.to_string(),
        }),
    }
}
