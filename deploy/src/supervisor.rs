//! The safety supervisor (DESIGN §9): a pure state machine on an injected clock.
//!
//! Every method takes the time `now` (s) from the caller, so tests drive it with
//! a fake clock and the binary with `CLOCK_MONOTONIC`. No I/O happens here.
//!
//! ```text
//! INIT ──all inputs valid──▶ STANDBY ──operator arm──▶ ACTIVE
//!   ▲                          │  ▲                      │
//!   │                          │  └──────disarm──────────┘
//!   │          any receive check fails, bad controller output, foreign sender,
//!   │          limiter check fails, operator heartbeat lost (ACTIVE)
//!   │                          ▼
//!   └────operator reset──── FAULT (latched)      ESTOP (latched; any state)
//!                           ESTOP ──operator reset──▶ INIT
//! ```
//!
//! The same receive checks as the Python supervisor of before (timeout, CRC,
//! counter repeat/jump with resynchronisation, length, range, fault bits, frozen
//! values), with ranges compared in raw integer units. New: the operator input
//! is checked like a sensor (CRC, length, counter repeat; `bad_frames_limit`
//! bad frames make it invalid) and, with `operator_timeout` set, is a dead-man
//! heartbeat: ACTIVE needs a valid operator frame at most that old.

use crate::codec::{Decoded, MAX_SIGNALS};
use crate::error::{DeployError, Result};

/// Slack on time comparisons, so a gap of exactly the timeout is not a timeout.
const EPS_T: f64 = 1e-9;

/// The number of actuator commands.
pub const N_OUT: usize = 4;

/// Supervisor state (the HOST_STATUS `STATE` signal).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum State {
    /// Waiting for every input to be valid.
    Init = 0,
    /// Inputs valid, not armed.
    Standby = 1,
    /// Commanding the actuators.
    Active = 2,
    /// Latched fault.
    Fault = 3,
    /// Latched e-stop.
    Estop = 4,
}

impl State {
    /// The DBC name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Init => "INIT",
            Self::Standby => "STANDBY",
            Self::Active => "ACTIVE",
            Self::Fault => "FAULT",
            Self::Estop => "ESTOP",
        }
    }

    /// From the DBC code.
    pub fn from_code(c: u8) -> Option<Self> {
        [
            Self::Init,
            Self::Standby,
            Self::Active,
            Self::Fault,
            Self::Estop,
        ]
        .get(usize::from(c))
        .copied()
    }

    /// FAULT or ESTOP.
    pub fn latched(self) -> bool {
        matches!(self, Self::Fault | Self::Estop)
    }
}

/// SUSP_CMD `MODE`: SAFE frames carry zero speeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Mode {
    /// Zero speeds.
    Safe = 0,
    /// Commanded speeds.
    Active = 1,
}

impl Mode {
    /// The name (as in the Python `Mode` enum).
    pub fn name(self) -> &'static str {
        match self {
            Self::Safe => "SAFE",
            Self::Active => "ACTIVE",
        }
    }
}

/// The fault code latched with FAULT or ESTOP (HOST_STATUS `FAULT_CODE`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Fault {
    None = 0,
    Timeout = 1,
    BadFrames = 2,
    Range = 3,
    Frozen = 4,
    Actuator = 5,
    OutputNonfinite = 6,
    OutputShape = 7,
    OutputLate = 8,
    ControllerError = 9,
    ForeignSender = 10,
    LimitCheck = 11,
    OperatorEstop = 12,
    Interrupted = 13,
    /// No valid OPERATOR_CMD within the heartbeat timeout while ACTIVE.
    OperatorTimeout = 14,
    /// `bad_frames_limit` bad OPERATOR_CMD frames (CRC, length, repeated counter).
    OperatorBadFrames = 15,
}

/// Every fault code, in code order.
pub const FAULTS: [Fault; 16] = [
    Fault::None,
    Fault::Timeout,
    Fault::BadFrames,
    Fault::Range,
    Fault::Frozen,
    Fault::Actuator,
    Fault::OutputNonfinite,
    Fault::OutputShape,
    Fault::OutputLate,
    Fault::ControllerError,
    Fault::ForeignSender,
    Fault::LimitCheck,
    Fault::OperatorEstop,
    Fault::Interrupted,
    Fault::OperatorTimeout,
    Fault::OperatorBadFrames,
];

impl Fault {
    /// The name (as in the Python `Fault` enum).
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "NONE",
            Self::Timeout => "TIMEOUT",
            Self::BadFrames => "BAD_FRAMES",
            Self::Range => "RANGE",
            Self::Frozen => "FROZEN",
            Self::Actuator => "ACTUATOR",
            Self::OutputNonfinite => "OUTPUT_NONFINITE",
            Self::OutputShape => "OUTPUT_SHAPE",
            Self::OutputLate => "OUTPUT_LATE",
            Self::ControllerError => "CONTROLLER_ERROR",
            Self::ForeignSender => "FOREIGN_SENDER",
            Self::LimitCheck => "LIMIT_CHECK",
            Self::OperatorEstop => "OPERATOR_ESTOP",
            Self::Interrupted => "INTERRUPTED",
            Self::OperatorTimeout => "OPERATOR_TIMEOUT",
            Self::OperatorBadFrames => "OPERATOR_BAD_FRAMES",
        }
    }

    /// From the code.
    pub fn from_code(c: u8) -> Option<Self> {
        FAULTS.get(usize::from(c)).copied()
    }
}

/// What kind of event was logged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventKind {
    /// A state change.
    Transition,
    /// An input lost or recovered outside STANDBY/ACTIVE.
    Input,
    /// An operator request that changed nothing, or a rejected operator frame.
    Operator,
    /// A further cause while latched (one per fault kind).
    Note,
}

impl EventKind {
    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Transition => "transition",
            Self::Input => "input",
            Self::Operator => "operator",
            Self::Note => "note",
        }
    }
}

/// A logged supervisor event.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// When (the injected clock).
    pub t: f64,
    /// Its kind.
    pub kind: EventKind,
    /// The state before.
    pub old: State,
    /// The state after.
    pub new: State,
    /// The fault involved (None: none).
    pub fault: Fault,
    /// Why.
    pub reason: String,
}

impl Event {
    /// One line: `[kind] OLD->NEW: reason (fault X)`.
    pub fn message(&self) -> String {
        let head = if self.old == self.new {
            self.new.name().to_string()
        } else {
            format!("{}->{}", self.old.name(), self.new.name())
        };
        let fault = if self.fault == Fault::None {
            String::new()
        } else {
            format!(" (fault {})", self.fault.name())
        };
        format!("[{}] {head}: {}{fault}", self.kind.name(), self.reason)
    }
}

/// A received message the supervisor checks; ranges in raw units.
#[derive(Debug, Clone, PartialEq)]
pub struct InputSpec {
    /// The message name (for events).
    pub name: String,
    /// The codec's message index.
    pub msg: usize,
    /// Its nominal period, s.
    pub period: f64,
    /// (signal index, raw lo, raw hi, signal name): a value outside invalidates the input.
    pub ranges: Vec<(usize, i64, i64, String)>,
    /// Fault-bit signals that must read 0.
    pub zero_signals: Vec<(usize, String)>,
    /// Signals whose repetition over `frozen_frames` frames means a frozen sensor.
    pub frozen_signals: Vec<usize>,
}

/// The operator panel input (OPERATOR_CMD).
#[derive(Debug, Clone, PartialEq)]
pub struct OperatorSpec {
    /// The codec's message index.
    pub msg: usize,
    /// The index of the ESTOP signal (a level).
    pub estop: usize,
    /// The index of the REQUEST signal (1 arm, 2 disarm, 3 reset, 4 e-stop).
    pub request: usize,
    /// The dead-man heartbeat: ACTIVE needs a valid operator frame at most this old, s
    /// (None: no heartbeat, e.g. automatic arming on a virtual bus).
    pub timeout: Option<f64>,
}

/// Limits and check parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SupervisorConfig {
    /// The receive checks, in RX_VALID bit order.
    pub inputs: Vec<InputSpec>,
    /// The control period, s.
    pub period: f64,
    /// Speed limit, m/s.
    pub v_max: f64,
    /// Rate limit, m/s².
    pub a_max: f64,
    /// Sensor timeout, in periods of the input.
    pub timeout_periods: f64,
    /// Bad frames that make an input invalid.
    pub bad_frames_limit: u32,
    /// Consecutive good frames that make it valid again.
    pub recover_frames: u32,
    /// Identical frames that mean a frozen sensor.
    pub frozen_frames: u32,
    /// The largest accepted counter step.
    pub max_counter_delta: u8,
    /// Counter modulo (16).
    pub counter_modulo: u8,
    /// Controller output deadline after its inputs, s (None: one period).
    pub deadline: Option<f64>,
    /// Our own message indices (a received one → FOREIGN_SENDER).
    pub own_messages: Vec<(usize, String)>,
    /// The operator input, if any.
    pub operator: Option<OperatorSpec>,
}

fn check(field: &str, ok: bool, value: impl std::fmt::Display, allowed: &str) -> Result<()> {
    if ok {
        Ok(())
    } else {
        Err(DeployError::invalid(field, value, allowed))
    }
}

impl SupervisorConfig {
    /// Checks every field (finite and in range).
    pub fn validate(&self) -> Result<()> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        check(
            "period",
            pos(self.period),
            self.period,
            "a finite number > 0 (s)",
        )?;
        check(
            "v_max",
            pos(self.v_max),
            self.v_max,
            "a finite number > 0 (m/s)",
        )?;
        check(
            "a_max",
            pos(self.a_max),
            self.a_max,
            "a finite number > 0 (m/s²)",
        )?;
        check(
            "timeout_periods",
            pos(self.timeout_periods),
            self.timeout_periods,
            "a finite number > 0",
        )?;
        check(
            "bad_frames_limit",
            self.bad_frames_limit >= 1,
            self.bad_frames_limit,
            ">= 1",
        )?;
        check(
            "recover_frames",
            self.recover_frames >= 1,
            self.recover_frames,
            ">= 1",
        )?;
        check(
            "frozen_frames",
            self.frozen_frames >= 2,
            self.frozen_frames,
            ">= 2",
        )?;
        check(
            "counter_modulo",
            self.counter_modulo >= 2,
            self.counter_modulo,
            ">= 2",
        )?;
        check(
            "max_counter_delta",
            self.max_counter_delta >= 1 && self.max_counter_delta < self.counter_modulo,
            self.max_counter_delta,
            "1 .. counter_modulo-1",
        )?;
        if let Some(d) = self.deadline {
            check("deadline", pos(d), d, "None or a finite number > 0 (s)")?;
        }
        for inp in &self.inputs {
            check(
                "input period",
                pos(inp.period),
                inp.period,
                "a finite number > 0 (s)",
            )?;
        }
        if let Some(op) = &self.operator {
            if let Some(t) = op.timeout {
                check("operator_timeout", pos(t), t, "a finite number > 0 (s)")?;
            }
        }
        Ok(())
    }

    /// The largest speed change between consecutive ACTIVE commands, a_max·dt.
    pub fn max_step(&self) -> f64 {
        self.a_max * self.period
    }
}

/// The supervised command of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    /// SUSP_CMD mode.
    pub mode: Mode,
    /// The speeds to send, m/s.
    pub speeds: [f64; N_OUT],
    /// The state after this tick.
    pub state: State,
    /// The latched fault.
    pub fault: Fault,
    /// Whether the limiter changed the command.
    pub limited: bool,
    /// Bit i: input i valid.
    pub rx_valid_mask: u32,
}

/// Clamp to ±v_max, then limit the change from `prev` to ±max_step.
pub fn limit_command(
    v: &[f64; N_OUT],
    prev: &[f64; N_OUT],
    v_max: f64,
    max_step: f64,
) -> [f64; N_OUT] {
    let mut out = [0.0; N_OUT];
    for i in 0..N_OUT {
        let c = v[i].clamp(-v_max, v_max);
        out[i] = prev[i] + (c - prev[i]).clamp(-max_step, max_step);
    }
    out
}

/// Receive-check state of one input.
#[derive(Debug, Clone, PartialEq)]
struct InputState {
    last_good_t: Option<f64>,
    last_counter: Option<u8>,
    bad: u32,
    good_streak: u32,
    link_ok: bool,
    condition: Option<Fault>,
    timed_out: bool,
    frozen_values: [i64; MAX_SIGNALS],
    frozen_count: u32,
    accepted: u64,
    rejected: u64,
}

impl InputState {
    fn new() -> Self {
        Self {
            last_good_t: None,
            last_counter: None,
            bad: 0,
            good_streak: 0,
            link_ok: true,
            condition: None,
            timed_out: false,
            frozen_values: [i64::MIN; MAX_SIGNALS],
            frozen_count: 0,
            accepted: 0,
            rejected: 0,
        }
    }
}

/// The name of the operator input in [`Supervisor::input_stats`].
pub const OPERATOR_INPUT: &str = "OPERATOR_CMD";

/// Per-input statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct InputStats {
    /// The message name.
    pub name: String,
    /// Frames accepted.
    pub accepted: u64,
    /// Frames rejected.
    pub rejected: u64,
    /// Valid now.
    pub valid: bool,
}

/// What an operator frame asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OperatorAction {
    /// A rejected frame.
    Rejected,
    /// A valid frame with no request.
    None,
    /// Arm (granted or not).
    Arm(bool),
    /// Disarm.
    Disarm,
    /// Reset.
    Reset,
    /// E-stop.
    Estop,
}

/// The events a supervisor keeps. An input that flaps while the car waits in INIT or STANDBY
/// logs two events a loss for as long as it waits, so the history is bounded: later events are
/// counted ([`Supervisor::events_dropped`]), except the first one that latches a fault, which
/// the report names. One note says where the history stops.
pub const EVENTS_KEPT: usize = 4096;

/// The deploy path's safety state machine.
#[derive(Debug, Clone)]
pub struct Supervisor {
    cfg: SupervisorConfig,
    state: State,
    fault: Fault,
    events: Vec<Event>,
    /// Events kept so far, drained or not (the bound is on the history, not on the buffer).
    events_kept: usize,
    events_dropped: u64,
    latch_kept: bool,
    inputs: Vec<InputState>,
    operator: InputState,
    prev: [f64; N_OUT],
    deadline: f64,
    limited_count: u64,
    foreign_frames: u64,
    noted: Vec<Fault>,
}

impl Supervisor {
    /// A supervisor in INIT (the config is validated).
    pub fn new(cfg: SupervisorConfig) -> Result<Self> {
        cfg.validate()?;
        let n = cfg.inputs.len();
        if n > 32 {
            return Err(DeployError::invalid("inputs", n, "at most 32 inputs"));
        }
        let deadline = cfg.deadline.unwrap_or(cfg.period);
        Ok(Self {
            inputs: vec![InputState::new(); n],
            operator: InputState::new(),
            cfg,
            state: State::Init,
            fault: Fault::None,
            events: Vec::with_capacity(256),
            events_kept: 0,
            events_dropped: 0,
            latch_kept: false,
            prev: [0.0; N_OUT],
            deadline,
            limited_count: 0,
            foreign_frames: 0,
            noted: Vec::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SupervisorConfig {
        &self.cfg
    }

    /// The state.
    pub fn state(&self) -> State {
        self.state
    }

    /// The latched fault (None outside FAULT/ESTOP).
    pub fn fault(&self) -> Fault {
        self.fault
    }

    /// Every event so far.
    pub fn events(&self) -> &[Event] {
        &self.events
    }

    /// Events not kept: logged after the first [`EVENTS_KEPT`] (the state changed all the same).
    pub fn events_dropped(&self) -> u64 {
        self.events_dropped
    }

    /// Takes the events logged since the last call (the log drains them).
    pub fn drain_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    /// Commands the limiter changed.
    pub fn limited_count(&self) -> u64 {
        self.limited_count
    }

    /// Frames of our own ids that we did not send.
    pub fn foreign_frames(&self) -> u64 {
        self.foreign_frames
    }

    /// Rejected operator frames.
    pub fn operator_frames_rejected(&self) -> u64 {
        self.operator.rejected
    }

    fn timeout(&self, i: usize) -> f64 {
        self.cfg.timeout_periods * self.cfg.inputs[i].period
    }

    fn valid(&self, i: usize, now: f64) -> bool {
        let s = &self.inputs[i];
        match s.last_good_t {
            Some(t) => {
                !s.timed_out
                    && now - t <= self.timeout(i) + EPS_T
                    && s.link_ok
                    && s.condition.is_none()
            }
            None => false,
        }
    }

    /// Whether every receive check passes now.
    pub fn inputs_valid(&self, now: f64) -> bool {
        (0..self.inputs.len()).all(|i| self.valid(i, now))
    }

    /// Whether the operator input is valid now (always with no heartbeat configured,
    /// unless its frames went bad).
    pub fn operator_valid(&self, now: f64) -> bool {
        let Some(op) = &self.cfg.operator else {
            return true;
        };
        let s = &self.operator;
        if !s.link_ok {
            return false;
        }
        match op.timeout {
            None => true,
            Some(tmo) => s.last_good_t.is_some_and(|t| now - t <= tmo + EPS_T),
        }
    }

    /// Bit i set: input i valid now.
    pub fn rx_valid_mask(&self, now: f64) -> u32 {
        (0..self.inputs.len())
            .filter(|&i| self.valid(i, now))
            .fold(0, |m, i| m | (1 << i))
    }

    /// Per input: accepted and rejected frames, and whether it is valid now; the operator
    /// input (`OPERATOR_CMD`) last, when one is configured.
    pub fn input_stats(&self, now: f64) -> Vec<InputStats> {
        let operator = self.cfg.operator.as_ref().map(|_| InputStats {
            name: OPERATOR_INPUT.into(),
            accepted: self.operator.accepted,
            rejected: self.operator.rejected,
            valid: self.operator_valid(now),
        });
        (0..self.inputs.len())
            .map(|i| InputStats {
                name: self.cfg.inputs[i].name.clone(),
                accepted: self.inputs[i].accepted,
                rejected: self.inputs[i].rejected,
                valid: self.valid(i, now),
            })
            .chain(operator)
            .collect()
    }

    // -- events and transitions --------------------------------------------------------------
    fn log(&mut self, now: f64, kind: EventKind, new: State, fault: Fault, reason: String) {
        let ev = Event {
            t: now,
            kind,
            old: self.state,
            new,
            fault,
            reason,
        };
        self.state = new;
        let latches = kind == EventKind::Transition
            && new.latched()
            && !matches!(fault, Fault::None | Fault::Interrupted);
        let first_latch = latches && !self.latch_kept;
        if self.events_kept >= EVENTS_KEPT && !first_latch {
            self.events_dropped += 1;
            return;
        }
        self.latch_kept |= latches;
        self.events_kept += 1;
        self.events.push(ev);
        if self.events_kept == EVENTS_KEPT {
            self.events.push(Event {
                t: now,
                kind: EventKind::Note,
                old: new,
                new,
                fault: Fault::None,
                reason: format!(
                    "event history full ({EVENTS_KEPT} kept): later events are counted in \
                     events_dropped"
                ),
            });
        }
    }

    fn trip(&mut self, now: f64, fault: Fault, reason: String) {
        if self.state.latched() {
            if !self.noted.contains(&fault) {
                self.noted.push(fault);
                let st = self.state;
                self.log(
                    now,
                    EventKind::Note,
                    st,
                    fault,
                    format!("while latched: {reason}"),
                );
            }
            return;
        }
        self.fault = fault;
        self.log(now, EventKind::Transition, State::Fault, fault, reason);
    }

    fn input_lost(&mut self, now: f64, i: usize, fault: Fault, reason: &str) {
        let why = format!("{}: {reason}", self.cfg.inputs[i].name);
        if matches!(self.state, State::Standby | State::Active) {
            self.trip(now, fault, why);
        } else {
            let st = self.state;
            self.log(now, EventKind::Input, st, fault, why);
        }
    }

    // -- receive path ------------------------------------------------------------------------
    /// Checks one received frame at `now`; returns whether its values may be used.
    pub fn on_frame(&mut self, f: &Decoded, now: f64) -> bool {
        if let Some((_, name)) = self.cfg.own_messages.iter().find(|(m, _)| *m == f.msg) {
            let name = name.clone();
            self.foreign_frames += 1;
            self.trip(
                now,
                Fault::ForeignSender,
                format!("a frame {name} that this host did not send"),
            );
            return false;
        }
        if self.cfg.operator.as_ref().is_some_and(|o| o.msg == f.msg) {
            let a = self.on_operator(f, now);
            return !matches!(a, OperatorAction::Rejected);
        }
        let Some(i) = self.cfg.inputs.iter().position(|s| s.msg == f.msg) else {
            return false;
        };
        let cfg = &self.cfg;
        let modulo = cfg.counter_modulo;
        let max_delta = cfg.max_counter_delta;
        let (limit, recover) = (cfg.bad_frames_limit, cfg.recover_frames);
        let inp = &mut self.inputs[i];
        let mut reason = String::new();
        if !f.length_ok {
            reason = "wrong frame length".into();
        } else if !f.crc_ok {
            reason = "CRC mismatch".into();
        } else if let Some(c) = f.counter {
            if let Some(last) = inp.last_counter {
                // In u8 without overflow for any modulo (c % m + m overflowed for m > 128).
                let (c_m, last_m) = (c % modulo, last % modulo);
                let delta = if c_m >= last_m {
                    c_m - last_m
                } else {
                    modulo - (last_m - c_m)
                };
                if delta == 0 {
                    reason = format!("counter repeated ({c})");
                } else if delta > max_delta {
                    reason = format!("counter jumped {last}->{c}");
                }
            }
            // Resynchronise on every frame whose CRC holds, as AUTOSAR E2E does.
            inp.last_counter = Some(c);
        }
        if !reason.is_empty() {
            inp.rejected += 1;
            inp.bad += 1;
            inp.good_streak = 0;
            if inp.link_ok && inp.bad >= limit {
                inp.link_ok = false;
                let bad = inp.bad;
                self.input_lost(
                    now,
                    i,
                    Fault::BadFrames,
                    &format!("{bad} bad frames, last: {reason}"),
                );
            }
            return false;
        }
        inp.good_streak += 1;
        let mut recovered = false;
        if inp.good_streak >= recover {
            inp.bad = 0;
            if !inp.link_ok {
                inp.link_ok = true;
                recovered = true;
            }
        }
        if recovered {
            let st = self.state;
            let name = self.cfg.inputs[i].name.clone();
            self.log(
                now,
                EventKind::Input,
                st,
                Fault::None,
                format!("{name}: recovered"),
            );
        }
        if let Some((fault, why)) = self.value_checks(i, f) {
            let inp = &mut self.inputs[i];
            inp.rejected += 1;
            let first = inp.condition.is_none();
            inp.condition = Some(fault);
            if first {
                self.input_lost(now, i, fault, &why);
            }
            return false;
        }
        let inp = &mut self.inputs[i];
        inp.condition = None;
        inp.last_good_t = Some(now);
        inp.timed_out = false;
        inp.accepted += 1;
        inp.link_ok
    }

    fn value_checks(&mut self, i: usize, f: &Decoded) -> Option<(Fault, String)> {
        let spec = &self.cfg.inputs[i];
        for (sig, lo, hi, name) in &spec.ranges {
            let v = f.raw.get(*sig).copied().unwrap_or(i64::MIN);
            if !(*lo..=*hi).contains(&v) {
                return Some((
                    Fault::Range,
                    format!("{name} = raw {v} outside raw [{lo}, {hi}]"),
                ));
            }
        }
        for (sig, name) in &spec.zero_signals {
            let v = f.raw.get(*sig).copied().unwrap_or(0);
            if v != 0 {
                return Some((Fault::Actuator, format!("{name} = {v} (fault bits set)")));
            }
        }
        if !spec.frozen_signals.is_empty() {
            let mut values = [i64::MIN; MAX_SIGNALS];
            for (k, &sig) in spec.frozen_signals.iter().enumerate().take(MAX_SIGNALS) {
                values[k] = f.raw.get(sig).copied().unwrap_or(i64::MIN);
            }
            let frozen_frames = self.cfg.frozen_frames;
            let inp = &mut self.inputs[i];
            if values == inp.frozen_values {
                inp.frozen_count += 1;
            } else {
                inp.frozen_values = values;
                inp.frozen_count = 1;
            }
            if inp.frozen_count >= frozen_frames {
                return Some((
                    Fault::Frozen,
                    format!("values unchanged over {} frames", inp.frozen_count),
                ));
            }
        }
        None
    }

    fn on_operator(&mut self, f: &Decoded, now: f64) -> OperatorAction {
        let Some(op) = self.cfg.operator.clone() else {
            return OperatorAction::Rejected;
        };
        let (limit, recover) = (self.cfg.bad_frames_limit, self.cfg.recover_frames);
        let s = &mut self.operator;
        let mut reason = "";
        if !f.length_ok {
            reason = "wrong frame length";
        } else if !f.crc_ok {
            reason = "CRC mismatch";
        } else if let Some(c) = f.counter {
            if s.last_counter == Some(c) {
                reason = "counter repeated";
            }
            s.last_counter = Some(c);
        }
        if !reason.is_empty() {
            // Not silently dropped: counted, logged, and after `bad_frames_limit` the input is invalid.
            s.rejected += 1;
            s.bad += 1;
            s.good_streak = 0;
            let lost = s.link_ok && s.bad >= limit;
            let bad = s.bad;
            if lost {
                s.link_ok = false;
            }
            let st = self.state;
            self.log(
                now,
                EventKind::Operator,
                st,
                Fault::None,
                format!("operator frame rejected ({reason})"),
            );
            if lost && self.state == State::Active {
                self.trip(
                    now,
                    Fault::OperatorBadFrames,
                    format!("OPERATOR_CMD: {bad} bad frames, last: {reason}"),
                );
            }
            return OperatorAction::Rejected;
        }
        s.good_streak += 1;
        if s.good_streak >= recover {
            s.bad = 0;
            s.link_ok = true;
        }
        s.accepted += 1;
        s.last_good_t = Some(now);
        if f.raw.get(op.estop).copied().unwrap_or(0) != 0 {
            self.estop(now, "operator e-stop frame", Fault::OperatorEstop);
            return OperatorAction::Estop;
        }
        match f.raw.get(op.request).copied().unwrap_or(0) {
            1 => OperatorAction::Arm(self.arm(now)),
            2 => {
                self.disarm(now);
                OperatorAction::Disarm
            }
            3 => {
                self.reset(now);
                OperatorAction::Reset
            }
            4 => {
                self.estop(now, "operator e-stop request", Fault::OperatorEstop);
                OperatorAction::Estop
            }
            _ => OperatorAction::None,
        }
    }

    /// Flags inputs whose last good frame is older than their timeout, and the
    /// operator heartbeat while ACTIVE (also run by [`Supervisor::step`]).
    pub fn check_timeouts(&mut self, now: f64) {
        for i in 0..self.inputs.len() {
            let tmo = self.timeout(i);
            let s = &self.inputs[i];
            if let Some(t) = s.last_good_t {
                if !s.timed_out && now - t > tmo + EPS_T {
                    self.inputs[i].timed_out = true;
                    self.input_lost(
                        now,
                        i,
                        Fault::Timeout,
                        &format!("no valid frame for {:.4} s > {tmo:.4} s", now - t),
                    );
                }
            }
        }
        if self.state == State::Active && !self.operator_valid(now) {
            let why = if self.operator.link_ok {
                let age = self.operator.last_good_t.map_or(f64::INFINITY, |t| now - t);
                (
                    Fault::OperatorTimeout,
                    format!("OPERATOR_CMD heartbeat lost ({age:.4} s)"),
                )
            } else {
                (
                    Fault::OperatorBadFrames,
                    "OPERATOR_CMD invalid (bad frames)".to_string(),
                )
            };
            self.trip(now, why.0, why.1);
        }
    }

    // -- operator ----------------------------------------------------------------------------
    /// Operator arm: STANDBY → ACTIVE when every receive check (and the operator input) is valid.
    pub fn arm(&mut self, now: f64) -> bool {
        if self.state == State::Standby && self.inputs_valid(now) && self.operator_valid(now) {
            // `prev` stays the last sent command: zero after any SAFE tick, and after a disarm
            // and re-arm within one tick the rate limit still holds from what the car last got.
            self.log(
                now,
                EventKind::Transition,
                State::Active,
                Fault::None,
                "operator arm".into(),
            );
            return true;
        }
        let st = self.state;
        let why = if st == State::Standby && !self.operator_valid(now) {
            "arm refused: operator input not valid".to_string()
        } else {
            format!("arm refused in {}", st.name())
        };
        self.log(now, EventKind::Operator, st, Fault::None, why);
        false
    }

    /// Operator disarm: ACTIVE → STANDBY.
    pub fn disarm(&mut self, now: f64) {
        if self.state == State::Active {
            self.log(
                now,
                EventKind::Transition,
                State::Standby,
                Fault::None,
                "operator disarm".into(),
            );
        }
    }

    /// E-stop from any state; latched until [`Supervisor::reset`].
    pub fn estop(&mut self, now: f64, reason: &str, fault: Fault) {
        if self.state != State::Estop {
            self.fault = fault;
            self.log(
                now,
                EventKind::Transition,
                State::Estop,
                fault,
                reason.into(),
            );
        }
    }

    /// Operator reset: FAULT or ESTOP → INIT; clears the latched fault and the value conditions.
    pub fn reset(&mut self, now: f64) {
        if self.state.latched() {
            for s in &mut self.inputs {
                s.condition = None;
                s.frozen_count = 0;
                s.frozen_values = [i64::MIN; MAX_SIGNALS];
            }
            self.fault = Fault::None;
            self.noted.clear();
            self.log(
                now,
                EventKind::Transition,
                State::Init,
                Fault::None,
                "operator reset".into(),
            );
        }
    }

    // -- tick --------------------------------------------------------------------------------
    fn output_problem(
        &self,
        command: Option<&[f64]>,
        inputs_time: Option<f64>,
        now: f64,
    ) -> Option<(Fault, String)> {
        let Some(cmd) = command else {
            return Some((
                Fault::ControllerError,
                "the controller raised or returned nothing".into(),
            ));
        };
        if cmd.len() != N_OUT {
            return Some((
                Fault::OutputShape,
                format!("controller output shape ({},) != ({N_OUT},)", cmd.len()),
            ));
        }
        if !cmd.iter().all(|v| v.is_finite()) {
            return Some((
                Fault::OutputNonfinite,
                format!("controller output {cmd:?} is not finite"),
            ));
        }
        if let Some(ti) = inputs_time {
            let age = now - ti;
            if age > self.deadline {
                return Some((
                    Fault::OutputLate,
                    format!(
                        "controller output {:.3} ms after its inputs > {:.3} ms",
                        age * 1e3,
                        self.deadline * 1e3
                    ),
                ));
            }
        }
        None
    }

    /// One tick at `now`: check the controller's speed command (None: it failed)
    /// and return what to send. `inputs_time`: when this tick's inputs were complete.
    pub fn step(&mut self, command: Option<&[f64]>, inputs_time: Option<f64>, now: f64) -> Output {
        self.check_timeouts(now);
        let mut limited = false;
        let mut speeds = [0.0; N_OUT];
        if matches!(self.state, State::Standby | State::Active) {
            if let Some((fault, why)) = self.output_problem(command, inputs_time, now) {
                self.trip(now, fault, why);
            }
        }
        if self.state == State::Active {
            let mut desired = [0.0; N_OUT];
            if let Some(c) = command {
                for (d, &v) in desired.iter_mut().zip(c.iter()) {
                    *d = v;
                }
            }
            let lim = limit_command(&desired, &self.prev, self.cfg.v_max, self.cfg.max_step());
            match verify_command(&lim, &self.prev, self.cfg.v_max, self.cfg.max_step()) {
                Some(bad) => self.trip(now, Fault::LimitCheck, bad),
                None => {
                    speeds = lim;
                    limited = speeds
                        .iter()
                        .zip(desired.iter())
                        .any(|(a, b)| (a - b).abs() > 1e-12);
                    self.limited_count += u64::from(limited);
                }
            }
        }
        if self.state != State::Active {
            speeds = [0.0; N_OUT];
        }
        if self.state == State::Init && self.inputs_valid(now) {
            self.log(
                now,
                EventKind::Transition,
                State::Standby,
                Fault::None,
                "all receive checks valid".into(),
            );
        }
        self.prev = speeds;
        self.output(speeds, limited, now)
    }

    fn output(&self, speeds: [f64; N_OUT], limited: bool, now: f64) -> Output {
        let mode = if self.state == State::Active {
            Mode::Active
        } else {
            Mode::Safe
        };
        Output {
            mode,
            speeds,
            state: self.state,
            fault: self.fault,
            limited,
            rx_valid_mask: self.rx_valid_mask(now),
        }
    }

    /// Shutdown: the SAFE output whose HOST_STATUS carries the real state.
    ///
    /// A latched FAULT or ESTOP keeps its state and code; a clean end (`clean`)
    /// disarms to STANDBY; an interruption (signal, fatal error) of an unlatched
    /// session latches ESTOP with [`Fault::Interrupted`].
    pub fn shutdown(&mut self, now: f64, reason: &str, clean: bool) -> Output {
        if !self.state.latched() {
            if clean {
                self.disarm(now);
            } else {
                self.estop(now, reason, Fault::Interrupted);
            }
        }
        self.prev = [0.0; N_OUT];
        self.output([0.0; N_OUT], false, now)
    }

    /// Shutdown as before (Ctrl-C, fatal error): latch ESTOP (unless latched) and return SAFE.
    pub fn interrupt(&mut self, now: f64, reason: &str) -> Output {
        self.shutdown(now, reason, false)
    }
}

/// The independent check of a limited command, written apart from [`limit_command`]: every
/// entry finite, within ±`v_max`, and at most `max_step` from `prev` (1e-9 slack). `None`: it
/// holds; else the first violation. The supervisor latches `LIMIT_CHECK` on a violation.
pub fn verify_command(
    v: &[f64; N_OUT],
    prev: &[f64; N_OUT],
    v_max: f64,
    max_step: f64,
) -> Option<String> {
    let tol = 1e-9;
    for (i, (&x, &p)) in v.iter().zip(prev.iter()).enumerate() {
        if !x.is_finite() || x.abs() > v_max + tol {
            return Some(format!("limited command {i} = {x} outside ±{v_max}"));
        }
        if (x - p).abs() > max_step + tol {
            return Some(format!(
                "limited command {i} moved {} > {max_step} in one period",
                x - p
            ));
        }
    }
    None
}

/// The invariant violations in a sequence of supervised outputs (empty: none).
pub fn check_outputs(outputs: &[Output], v_max: f64, max_step: f64) -> Vec<String> {
    let tol = 1e-9;
    let mut problems = Vec::new();
    let mut prev: Option<&Output> = None;
    for (k, out) in outputs.iter().enumerate() {
        let v = &out.speeds;
        let vmax = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        if !v.iter().all(|x| x.is_finite()) || vmax > v_max + tol {
            problems.push(format!("output {k}: {v:?} outside ±{v_max}"));
        }
        if out.mode != Mode::Active && v.iter().any(|&x| x != 0.0) {
            problems.push(format!("output {k}: nonzero {v:?} in SAFE"));
        }
        if out.mode == Mode::Active && out.state != State::Active {
            problems.push(format!("output {k}: mode ACTIVE in {}", out.state.name()));
        }
        if let Some(p) = prev {
            let step = v
                .iter()
                .zip(p.speeds.iter())
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            if p.mode == Mode::Active && out.mode == Mode::Active && step > max_step + tol {
                problems.push(format!("output {k}: speed step {step} > {max_step}"));
            }
            if p.mode != Mode::Active && out.mode == Mode::Active && vmax > max_step + tol {
                problems.push(format!(
                    "output {k}: first ACTIVE command steps more than {max_step}"
                ));
            }
        }
        prev = Some(out);
    }
    problems
}
