//! The real-time loop of `taps-deploy`.
//!
//! - Absolute-time schedule on `CLOCK_MONOTONIC`: `clock_nanosleep(TIMER_ABSTIME)`
//!   until shortly before the window, then a short spin.
//! - Per tick: receive until the sensor set is complete (then drain what is
//!   queued) or the window's deadline, run the host pipeline, send SUSP_CMD and
//!   HOST_STATUS. The statistics go into buffers reserved before the loop; the
//!   tick allocates only when the supervisor logs an event.
//! - A stop request (any of [`stop_signals`], through [`install_signal_flag`]) is
//!   checked at the tick boundary only, so a tick is never split: the counters stay
//!   continuous and the shutdown's SAFE frames follow a complete tick.
//! - `--fault-exit`: after a latched FAULT/ESTOP, SAFE frames for that long,
//!   then exit 3; the hold restarts after every reset and re-arm.
//! - `--log`: the MCAP session log (the Python loop's topics and schemas). After each tick's
//!   send the loop hands a plain-data record of the tick to a writer thread over a bounded
//!   queue; the writer builds the JSON and writes the MCAP at normal priority. A full queue
//!   drops that tick's record (counted in the report's reason); a write that fails stops the
//!   log, never the car.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::Duration;

use nix::sys::time::TimeSpec;
use nix::time::{clock_gettime, clock_nanosleep, ClockId, ClockNanosleepFlags};
use serde_json::{json, Value};

use crate::bus::Bus;
use crate::codec::CanFrame;
use crate::error::{DeployError, Result};
use crate::host::{preset_params, Host, HostConfig, TickResult};
use crate::log::{attitude_quaternion, json_list, SessionLog};
use crate::supervisor::{Event, EventKind, Fault, State};
use taps_env_core::model::NX;
use taps_env_core::{EnvError, VehicleParams};

/// Exit codes (as `taps deploy`).
pub mod exit {
    /// Scenario done.
    pub const OK: i32 = 0;
    /// A fatal error (bus failure).
    pub const FATAL: i32 = 1;
    /// Bad arguments or configuration.
    pub const BAD_ARGS: i32 = 2;
    /// A latched FAULT/ESTOP (after `--fault-exit` of SAFE frames).
    pub const LATCHED: i32 = 3;
    /// Not ACTIVE within `--max-wait`.
    pub const NOT_ACTIVE: i32 = 4;
    /// Stopped by SIGINT/SIGTERM.
    pub const INTERRUPTED: i32 = 130;
}

/// How the session arms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmMode {
    /// Once STANDBY for `arm_delay` (virtual/socketcand, or explicitly allowed).
    Auto,
    /// Only on an OPERATOR_CMD arm request.
    Operator,
}

/// A deploy session.
#[derive(Debug, Clone, PartialEq)]
pub struct RunConfig {
    /// The host.
    pub host: HostConfig,
    /// Loop rate, Hz.
    pub rate: f64,
    /// Arming.
    pub arm: ArmMode,
    /// Seconds in STANDBY before the automatic arm.
    pub arm_delay: f64,
    /// Give up if not ACTIVE after this long, s.
    pub max_wait: f64,
    /// SAFE frames this long after a latched FAULT/ESTOP, then exit 3.
    pub fault_exit: f64,
    /// Spin this long before each window, s.
    pub spin: f64,
}

fn now_s() -> f64 {
    clock_gettime(ClockId::CLOCK_MONOTONIC)
        .map(|t| t.tv_sec() as f64 + t.tv_nsec() as f64 * 1e-9)
        .unwrap_or(0.0)
}

/// The monotonic clock, s.
pub fn monotonic() -> f64 {
    now_s()
}

/// Sleeps until the absolute monotonic time `t` (s) minus `spin`, then spins until `t`.
pub fn sleep_until(t: f64, spin: f64) {
    let wake = t - spin;
    if wake > now_s() {
        let sec = wake.floor();
        let ts = TimeSpec::new(sec as i64, ((wake - sec) * 1e9) as i64);
        // EINTR (a signal) ends the sleep early; the spin and the loop's checks handle it.
        let _ = clock_nanosleep(
            ClockId::CLOCK_MONOTONIC,
            ClockNanosleepFlags::TIMER_ABSTIME,
            &ts,
        );
    }
    while now_s() < t {
        std::hint::spin_loop();
    }
}

/// The signals that stop a deploy session at the next tick boundary, with the shutdown's
/// SAFE frames: every signal whose default action would end or suspend the process and that
/// can be caught. So a hangup (a dropped ssh session), a stray `kill -USR1`, a CPU-time
/// limit or a Ctrl-Z never leaves the car between ticks without them. SIGKILL and SIGSTOP
/// cannot be caught; SIGPIPE is ignored by the Rust runtime (a write returns EPIPE);
/// SIGTTIN/SIGTTOU are left alone (a caught one makes a background terminal write retry).
/// The Python loop takes the same list through the bindings.
pub fn stop_signals() -> Vec<i32> {
    use nix::libc;
    let mut signals = vec![
        libc::SIGHUP,
        libc::SIGINT,
        libc::SIGQUIT,
        libc::SIGTERM,
        libc::SIGUSR1,
        libc::SIGUSR2,
        libc::SIGALRM,
        libc::SIGTSTP,
        libc::SIGXCPU,
        libc::SIGXFSZ,
        libc::SIGVTALRM,
        libc::SIGPROF,
        libc::SIGIO,
    ];
    #[cfg(any(target_os = "linux", target_os = "android"))]
    {
        signals.extend([libc::SIGPWR, libc::SIGSTKFLT]);
        // The real-time signals the C library leaves to applications.
        signals.extend(libc::SIGRTMIN()..=libc::SIGRTMAX());
    }
    signals
}

/// A flag set by any of [`stop_signals`] (checked at tick boundaries).
pub fn install_signal_flag() -> Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in stop_signals() {
        signal_hook::flag::register(sig, Arc::clone(&flag))?;
    }
    Ok(flag)
}

/// Percentiles of a sample (n, p50, p99, max), NaN-free.
pub fn percentiles(x: &[f64]) -> Value {
    let mut a: Vec<f64> = x.iter().copied().filter(|v| v.is_finite()).collect();
    if a.is_empty() {
        return json!({"n": 0, "p50": null, "p99": null, "max": null});
    }
    a.sort_by(f64::total_cmp);
    // Linear interpolation between closest ranks, as numpy's default.
    let q = |p: f64| {
        let pos = p * (a.len() - 1) as f64;
        let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
        a[lo] + (a[hi] - a[lo]) * (pos - lo as f64)
    };
    json!({"n": a.len(), "p50": q(0.5), "p99": q(0.99), "max": a[a.len() - 1]})
}

/// What a session did and how well it kept time (the `taps deploy` report).
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// Exit code.
    pub exit_code: i32,
    /// Why it ended.
    pub reason: String,
    /// Ticks run.
    pub ticks: u64,
    /// ACTIVE ticks.
    pub active_ticks: u64,
    /// Ticks without a complete sensor set.
    pub incomplete_ticks: u64,
    /// Ticks that sent after their window.
    pub late_ticks: u64,
    /// The state before the shutdown.
    pub final_state: String,
    /// The fault that latched first.
    pub fault: String,
    /// The event lines.
    pub events: Vec<String>,
    /// Supervisor events not kept (after its first `EVENTS_KEPT`).
    pub events_dropped: u64,
    /// |period − dt| of consecutive controller sends, s.
    pub jitter: Vec<f64>,
    /// Last sensor frame → command, s.
    pub latency: Vec<f64>,
    /// Inputs taken → command sent, s.
    pub exec: Vec<f64>,
    /// Wake-up lateness, s.
    pub wake: Vec<f64>,
    /// Agent compute time, s.
    pub compute: Vec<f64>,
    /// Limited commands.
    pub limited: u64,
    /// Per-input statistics.
    pub inputs: Value,
    /// Bus protocol errors survived.
    pub bus_errors: u64,
    /// The last HOST_STATUS sent (state, fault code).
    pub last_status: (String, String),
    /// The peak resident memory of the process, KiB (Linux `VmHWM`).
    pub max_rss_kib: Option<u64>,
    /// The MCAP log written (None: none).
    pub log: Option<String>,
    /// Messages in the log.
    pub log_messages: u64,
}

/// The peak resident memory of this process in KiB (`VmHWM` of /proc/self/status).
pub fn max_rss_kib() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_ascii_whitespace().nth(1)?.parse().ok()
}

impl Report {
    /// The JSON report (the Python report's fields, plus `bus_errors`, `compute_s`, `runtime`).
    pub fn to_json(&self) -> Value {
        json!({
            "exit_code": self.exit_code,
            "reason": self.reason,
            "ticks": self.ticks,
            "active_ticks": self.active_ticks,
            "incomplete_ticks": self.incomplete_ticks,
            "late_ticks": self.late_ticks,
            "final_state": self.final_state,
            "fault": self.fault,
            "events": self.events,
            "events_dropped": self.events_dropped,
            "jitter_s": percentiles(&self.jitter),
            "latency_s": percentiles(&self.latency),
            "exec_s": percentiles(&self.exec),
            "wake_s": percentiles(&self.wake),
            "compute_s": percentiles(&self.compute),
            "limited": self.limited,
            "inputs": self.inputs,
            "log": self.log,
            "log_messages": self.log_messages,
            "bus_errors": self.bus_errors,
            "last_status": {"state": self.last_status.0, "fault": self.last_status.1},
            "runtime": "rust",
            "max_rss_kib": self.max_rss_kib,
        })
    }
}

/// Checks the session's numbers: every one finite and in range.
pub fn validate(cfg: &RunConfig) -> Result<()> {
    let r = cfg.rate;
    if !(r.is_finite() && r > 0.0 && r <= 10_000.0) {
        return Err(DeployError::invalid(
            "--rate",
            r,
            "a finite number in (0, 10000] Hz",
        ));
    }
    let ranges: [(&str, f64, f64, f64); 4] = [
        ("--arm-delay", cfg.arm_delay, 0.0, 3600.0),
        ("--max-wait", cfg.max_wait, 0.0, 86_400.0),
        ("--fault-exit", cfg.fault_exit, 0.0, 3600.0),
        ("--spin", cfg.spin, 0.0, 0.01),
    ];
    for (name, v, lo, hi) in ranges {
        if !(v.is_finite() && v >= lo && v <= hi) {
            return Err(DeployError::invalid(
                name,
                v,
                format!("a finite number in [{lo}, {hi}] s"),
            ));
        }
    }
    Ok(())
}

struct Stats {
    send_times: Vec<f64>,
    last_control_send: Option<f64>,
}

/// Runs a session on `bus` until the scenario is done, a latched fault has held
/// `fault_exit`, `max_wait` passed without ACTIVE, or `stop` is set.
pub fn run(cfg: &RunConfig, bus: &mut dyn Bus, stop: &AtomicBool) -> Result<Report> {
    let host = build_host(cfg)?;
    run_host(cfg, host, bus, stop)
}

/// The session's host (validates the config; the host's dt is 1/rate).
pub fn build_host(cfg: &RunConfig) -> Result<Host> {
    validate(cfg)?;
    let mut hc = cfg.host.clone();
    hc.dt = 1.0 / cfg.rate;
    validate_rate(&preset_params(&hc.preset)?, cfg.rate, "--rate")?;
    Host::new(&hc)
}

/// Checks that the period dt = 1/`rate` resolves the model of `params`
/// ([`taps_env_core::discretize::validate_dt`]), naming the rate as the user gave it: `field`
/// (the binary's `--rate`, the Python loop's `rate`), not the model's `dt`.
pub fn validate_rate(params: &VehicleParams, rate: f64, field: &str) -> Result<()> {
    match taps_env_core::discretize::validate_dt(params, 1.0 / rate) {
        Ok(()) => Ok(()),
        Err(EnvError::InvalidParameter { allowed, .. }) => Err(DeployError::invalid(
            field,
            rate,
            format!("a rate whose period dt = 1/rate meets {allowed}"),
        )),
        Err(e) => Err(e.into()),
    }
}

/// [`run`] with a host built by [`build_host`].
pub fn run_host(
    cfg: &RunConfig,
    host: Host,
    bus: &mut dyn Bus,
    stop: &AtomicBool,
) -> Result<Report> {
    run_host_logged(cfg, host, bus, stop, None)
}

/// Frames of one tick kept for `/can/frames` (a tick normally receives the car's seven).
const RX_LOG: usize = 64;
/// Tick records the log writer may lag behind the loop before the loop drops records.
const LOG_QUEUE: usize = 256;

/// One tick as the log needs it: plain data, so the loop neither formats nor allocates for
/// the log; the writer thread builds the JSON and writes the MCAP.
#[derive(Debug, Clone, Copy)]
struct TickRecord {
    tick: u64,
    t_sent: f64,
    res: TickResult,
    x_hat: [f64; NX],
    road_hat: [f64; 4],
    period_s: Option<f64>,
    latency_s: Option<f64>,
    exec_s: f64,
    complete: bool,
    window_offset_s: Option<f64>,
    queue_s: Option<f64>,
    rx: [(f64, CanFrame); RX_LOG],
    n_rx: usize,
}

/// What the loop sends the writer. Not boxed: a box would allocate every tick, while the
/// bounded queue's slots are allocated once.
#[allow(clippy::large_enum_variant)]
enum LogMsg {
    Tick(TickRecord),
    /// A supervisor event (formatted on the loop thread: events are rare and already allocate).
    Event {
        t: f64,
        level: u8,
        message: String,
    },
}

/// The loop's end of the session log: a bounded queue to the writer thread. A full queue
/// drops the tick's record (counted), never blocks the car; a failed writer stops the log.
struct Logger {
    tx: Option<SyncSender<LogMsg>>,
    writer: std::thread::JoinHandle<(SessionLog, Option<String>)>,
    events_sent: usize,
    dropped: u64,
}

/// The writer thread's state: the log, the wall-clock origin, the message names by id.
struct LogWriter {
    log: SessionLog,
    wall_start_ns: u64,
    start: f64,
    names: Vec<(u32, String)>,
    failed: Option<String>,
}

impl LogWriter {
    fn ns(&self, t: f64) -> u64 {
        self.wall_start_ns
            .saturating_add(((t - self.start).max(0.0) * 1e9) as u64)
    }

    fn write(&mut self, topic: &str, ns: u64, msg: Value) {
        if self.failed.is_none() {
            if let Err(e) = self.log.write(topic, ns, msg) {
                self.failed = Some(e.to_string());
            }
        }
    }

    /// `/can/frames`: one frame received (`rx`, at its time) or sent (`tx`).
    fn frame(&mut self, dir: &str, t: f64, f: &CanFrame) {
        let ns = self.ns(t);
        let name = self
            .names
            .iter()
            .find(|(id, _)| *id == f.id)
            .map(|(_, n)| n.clone());
        let data: String = f.data[..usize::from(f.len.min(8))]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        let msg = json!({"dir": dir, "id": f.id, "name": name, "data": data,
            "bus_time": ns as f64 * 1e-9});
        self.write("/can/frames", ns, msg);
    }

    /// One tick's messages (the Python loop's `_log_tick` and `timing`).
    fn tick(&mut self, r: &TickRecord) {
        for (t, f) in &r.rx[..r.n_rx.min(RX_LOG)] {
            self.frame("rx", *t, f);
        }
        for f in &r.res.frames {
            self.frame("tx", r.t_sent, f);
        }
        let ns = self.ns(r.t_sent);
        let (res, tick) = (&r.res, r.tick);
        let out = &res.output;
        let sensors: Vec<f64> = if res.complete {
            res.sensors.to_vec()
        } else {
            vec![f64::NAN; res.sensors.len()]
        };
        let q = if sensors[..3].iter().all(|v| v.is_finite()) {
            attitude_quaternion(sensors[1], sensors[2])
        } else {
            [0.0, 0.0, 0.0, 1.0]
        };
        let z = if sensors[0].is_finite() {
            sensors[0]
        } else {
            0.0
        };
        let messages = [
            (
                "/body/state",
                json!({"tick": tick, "episode": 0, "active": out.state == State::Active,
                "sensors": json_list(&sensors), "complete": res.complete}),
            ),
            (
                "/attitude",
                json!({"frame_id": "base_link", "pose": {
                "position": {"x": 0.0, "y": 0.0, "z": z},
                "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}}}),
            ),
            (
                "/reference",
                json!({"tick": tick, "episode": 0, "y_d": json_list(&res.y_d)}),
            ),
            (
                "/estimate",
                json!({"tick": tick, "episode": 0, "x": json_list(&r.x_hat),
                "road": json_list(&r.road_hat)}),
            ),
            (
                "/command/agent",
                json!({"tick": tick, "episode": 0, "action": json_list(&res.action),
                "u": json_list(&res.u), "v_desired": json_list(&res.v_desired), "ok": res.agent_ok,
                "compute_s": res.compute_s}),
            ),
            (
                "/command/supervised",
                json!({"tick": tick, "episode": 0, "mode": out.mode.name(),
                "state": out.state.name(), "fault": out.fault.name(), "v": json_list(&res.v_sent),
                "u_applied": json_list(&res.u_applied), "limited": out.limited}),
            ),
            (
                "/timing",
                json!({"tick": tick, "period_s": r.period_s, "latency_s": r.latency_s,
                "exec_s": r.exec_s, "complete": r.complete, "window_offset_s": r.window_offset_s,
                "queue_s": r.queue_s}),
            ),
        ];
        for (topic, msg) in messages {
            self.write(topic, ns, msg);
        }
    }

    /// Writes what the loop sends until it hangs up; returns the log and the first error.
    fn run(mut self, rx: Receiver<LogMsg>) -> (SessionLog, Option<String>) {
        // Inherited SCHED_FIFO would let the writer compete with the loop: back to normal.
        let _ = normal_priority();
        for msg in rx {
            match msg {
                LogMsg::Tick(r) => self.tick(&r),
                LogMsg::Event { t, level, message } => {
                    let ns = self.ns(t);
                    let msg = json!({"level": level, "message": message, "name": "supervisor",
                        "file": "", "line": 0});
                    self.write("/supervisor/events", ns, msg);
                }
            }
            if self.failed.is_some() {
                break; // the loop sees the hang-up and stops sending
            }
        }
        (self.log, self.failed)
    }
}

impl Logger {
    fn start(log: SessionLog, wall_start_ns: u64, start: f64, host: &Host) -> Result<Self> {
        let names = host
            .proto
            .codec
            .messages()
            .iter()
            .map(|m| (m.id, m.name.clone()))
            .collect();
        let writer = LogWriter {
            log,
            wall_start_ns,
            start,
            names,
            failed: None,
        };
        let (tx, rx) = sync_channel(LOG_QUEUE);
        let handle = std::thread::Builder::new()
            .name("taps-log".into())
            .spawn(move || writer.run(rx))
            .map_err(|e| DeployError::Log(format!("log writer thread: {e}")))?;
        Ok(Self {
            tx: Some(tx),
            writer: handle,
            events_sent: 0,
            dropped: 0,
        })
    }

    fn send(&mut self, msg: LogMsg) {
        let Some(tx) = &self.tx else { return };
        match tx.try_send(msg) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.dropped += 1,
            Err(TrySendError::Disconnected(_)) => self.tx = None,
        }
    }

    /// The supervisor events not yet sent, as foxglove.Log (the Python loop's levels).
    fn events(&mut self, events: &[Event]) {
        for e in events.iter().skip(self.events_sent) {
            // The Python loop's levels: transitions and notes WARNING, the rest INFO.
            let level = match e.kind {
                EventKind::Transition | EventKind::Note => 3,
                EventKind::Input | EventKind::Operator => 2,
            };
            self.send(LogMsg::Event {
                t: e.t,
                level,
                message: e.message(),
            });
        }
        self.events_sent = events.len();
    }

    /// Hangs up, waits for the writer and closes the log: (messages, what went wrong).
    fn finish(mut self) -> (Option<(String, u64)>, Option<String>) {
        self.tx = None;
        let dropped = self.dropped;
        let Ok((log, failed)) = self.writer.join() else {
            return (None, Some("the log writer thread panicked".into()));
        };
        let path = log.path().to_string();
        let mut problem = failed;
        let done = match log.finish() {
            Ok(n) => Some((path, n)),
            Err(e) => {
                problem.get_or_insert(e.to_string());
                None
            }
        };
        if dropped > 0 {
            let note = format!("{dropped} tick records dropped (the writer fell behind)");
            problem = Some(match problem {
                Some(p) => format!("{p}; {note}"),
                None => note,
            });
        }
        (done, problem)
    }
}

fn normal_priority() -> std::result::Result<(), String> {
    use thread_priority::unix::{
        set_thread_priority_and_policy, thread_native_id, NormalThreadSchedulePolicy,
        ThreadSchedulePolicy,
    };
    use thread_priority::ThreadPriority;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(0u8.try_into().map_err(|e| format!("{e:?}"))?),
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
    )
    .map_err(|e| format!("{e:?}"))
}

/// [`run_host`] that also writes the MCAP session log `log` (see the module docs).
pub fn run_host_logged(
    cfg: &RunConfig,
    mut host: Host,
    bus: &mut dyn Bus,
    stop: &AtomicBool,
    log: Option<SessionLog>,
) -> Result<Report> {
    validate(cfg)?;
    let mut hc = cfg.host.clone();
    hc.dt = 1.0 / cfg.rate;
    let period = hc.dt;
    let guard = 0.1 * period;
    let target = 0.2 * period;
    let max_slew = 0.05 * period;
    let active_needed = (hc.duration / period).round() as u64;
    // Reserve every statistics buffer for the longest session, so the tick never grows one.
    let cap =
        (((hc.duration + cfg.max_wait + cfg.fault_exit) / period) as usize + 64).min(10_000_000);
    let mut rep = Report {
        jitter: Vec::with_capacity(cap),
        latency: Vec::with_capacity(cap),
        exec: Vec::with_capacity(cap),
        wake: Vec::with_capacity(cap),
        compute: Vec::with_capacity(cap),
        ..Report::default()
    };
    let mut st = Stats {
        send_times: Vec::with_capacity(cap),
        last_control_send: None,
    };
    let push = |v: &mut Vec<f64>, x: f64| {
        if v.len() < v.capacity() {
            v.push(x);
        }
    };
    let clock = || now_s();
    // Optional per-tick trace (window, wake, arrival, sent, complete) for timing studies.
    let trace_path = std::env::var("TAPS_DEPLOY_TRACE").ok();
    let mut trace: Vec<[f64; 5]> = Vec::with_capacity(if trace_path.is_some() { cap } else { 0 });
    let start = now_s();
    let wall_start_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
    let mut logger = match log {
        Some(log) => Some(Logger::start(log, wall_start_ns, start, &host)?),
        None => None,
    };
    // The frames a tick received, for `/can/frames` (the first RX_LOG of them).
    let mut rx_frames = [(0.0, CanFrame::default()); RX_LOG];
    let mut prev_send: Option<f64> = None;
    let mut window = start;
    let mut standby_since: Option<f64> = None;
    let mut fault_since: Option<f64> = None;
    let mut armed_once = false;
    let mut clean = false;
    let mut fatal: Option<DeployError> = None;
    loop {
        // The tick boundary: the only place a stop request is honoured.
        if stop.load(Ordering::SeqCst) {
            rep.exit_code = exit::INTERRUPTED;
            rep.reason = "interrupted (signal)".into();
            break;
        }
        let deadline = window + period - guard;
        push(&mut rep.wake, (now_s() - window).max(0.0));
        // Receive until complete (then drain what is queued) or the deadline.
        let mut arrival = now_s();
        let mut taken = arrival;
        let mut got_complete = false;
        let mut n_rx = 0usize;
        for _ in 0..256 {
            let now = now_s();
            let timeout = if host.complete() {
                Duration::ZERO
            } else {
                Duration::from_secs_f64((deadline - now).max(0.0))
            };
            let frame = match bus.recv(timeout) {
                Ok(f) => f,
                Err(e) => {
                    fatal = Some(e);
                    break;
                }
            };
            let Some(frame) = frame else {
                if host.complete() || now_s() >= deadline {
                    break;
                }
                continue;
            };
            let t_rx = now_s();
            if logger.is_some() && n_rx < RX_LOG {
                rx_frames[n_rx] = (t_rx, frame);
                n_rx += 1;
            }
            let was = host.complete();
            host.on_frame(&frame, t_rx);
            if host.complete() && !was {
                arrival = t_rx;
                taken = t_rx;
                got_complete = true;
            }
        }
        if fatal.is_some() {
            rep.exit_code = exit::FATAL;
            break;
        }
        let complete = got_complete && host.complete();
        let t_inputs = if complete { arrival } else { now_s() };
        if !complete {
            taken = t_inputs;
        }
        if now_s() > window + period {
            host.late_ticks += 1;
        }
        let res = host.tick(t_inputs, &clock)?;
        for f in &res.frames {
            if let Err(e) = bus.send(f) {
                fatal = Some(e);
                break;
            }
        }
        if fatal.is_some() {
            rep.exit_code = exit::FATAL;
            break;
        }
        let t_sent = now_s();
        push(&mut st.send_times, t_sent);
        if trace.len() < trace.capacity() {
            trace.push([
                window - start,
                t_inputs - start,
                arrival - start,
                t_sent - start,
                f64::from(u8::from(complete)),
            ]);
        }
        if let Some(lg) = logger.as_mut() {
            lg.send(LogMsg::Tick(TickRecord {
                tick: rep.ticks,
                t_sent,
                res,
                x_hat: host.x_hat(),
                road_hat: host.road_hat(),
                period_s: prev_send.map(|p| t_sent - p),
                latency_s: complete.then_some(t_sent - arrival),
                exec_s: t_sent - taken,
                complete,
                window_offset_s: complete.then_some(arrival - window),
                queue_s: complete.then_some(taken - arrival),
                rx: rx_frames,
                n_rx,
            }));
            lg.events(host.sup.events());
        }
        prev_send = Some(t_sent);
        let state = res.output.state;
        if matches!(state, State::Standby | State::Active) {
            if let Some(prev) = st.last_control_send {
                push(&mut rep.jitter, ((t_sent - prev) - period).abs());
            }
            st.last_control_send = Some(t_sent);
            push(&mut rep.exec, t_sent - taken);
            push(&mut rep.compute, res.compute_s);
            if complete {
                push(&mut rep.latency, t_sent - arrival);
            }
        } else {
            st.last_control_send = None;
        }
        rep.incomplete_ticks += u64::from(!complete);
        rep.ticks += 1;
        let now = now_s();
        // Automatic arming (only where allowed): once after arm_delay in STANDBY.
        if state == State::Standby {
            let since = *standby_since.get_or_insert(now);
            if cfg.arm == ArmMode::Auto && !armed_once && now - since >= cfg.arm_delay {
                armed_once = host.sup.arm(now);
            }
        } else {
            standby_since = None;
        }
        if host.active_ticks >= active_needed {
            rep.reason = format!("scenario done ({} ACTIVE ticks)", host.active_ticks);
            clean = true;
            break;
        }
        if state.latched() {
            let since = *fault_since.get_or_insert(now);
            if now - since >= cfg.fault_exit {
                rep.exit_code = exit::LATCHED;
                rep.reason = format!("latched {}: {}", state.name(), host.sup.fault().name());
                break;
            }
        } else {
            // A reset ends the hold: a later fault holds SAFE for fault_exit again.
            fault_since = None;
        }
        if host.active_ticks == 0 && now - start > cfg.max_wait {
            rep.exit_code = exit::NOT_ACTIVE;
            rep.reason = format!(
                "not ACTIVE after {} s (state {})",
                cfg.max_wait,
                state.name()
            );
            break;
        }
        // The next window, slewed towards the sensor phase.
        let mut slew = 0.0;
        if complete {
            let offset = arrival - window;
            if !(0.05 * period..=0.6 * period).contains(&offset) {
                slew = (0.5 * (offset - target)).clamp(-max_slew, max_slew);
            }
        }
        window += period + slew;
        let now = now_s();
        if window < now - period {
            window = now; // far behind (a stall): restart the schedule
        } else if window > now {
            sleep_until(window, cfg.spin);
        }
    }
    // Shutdown: the state before it is the report's; the frames carry the real state.
    rep.final_state = host.sup.state().name().into();
    rep.fault = host
        .sup
        .events()
        .iter()
        .find(|e| e.fault != Fault::Interrupted && e.fault != Fault::None && e.new.latched())
        .map_or("NONE", |e| e.fault.name())
        .into();
    let reason = if rep.reason.is_empty() {
        "stopped".to_string()
    } else {
        rep.reason.clone()
    };
    if let Some(e) = &fatal {
        rep.reason = format!("fatal: {e}");
    }
    for i in 0..3 {
        let frames = host.shutdown_frames(now_s(), &format!("shutdown: {reason}"), clean)?;
        if let Some((s, f)) = host.proto.host_status_of(&frames[1]) {
            rep.last_status = (
                State::from_code(s).map_or("?", State::name).into(),
                Fault::from_code(f).map_or("?", Fault::name).into(),
            );
        }
        let mut sent = true;
        for f in &frames {
            if bus.send(f).is_err() {
                sent = false;
            }
        }
        if !sent {
            rep.reason.push_str("; SAFE frames not sent (bus error)");
            break;
        }
        if i < 2 {
            std::thread::sleep(Duration::from_secs_f64(period));
        }
    }
    if let Some(mut lg) = logger {
        lg.events(host.sup.events());
        let (done, problem) = lg.finish();
        if let Some((path, n)) = done {
            rep.log = Some(path);
            rep.log_messages = n;
        }
        if let Some(e) = problem {
            rep.reason.push_str(&format!("; log: {e}"));
        }
    }
    rep.active_ticks = host.active_ticks;
    rep.late_ticks = host.late_ticks;
    rep.limited = host.sup.limited_count();
    rep.events_dropped = host.sup.events_dropped();
    rep.bus_errors = bus.errors();
    rep.max_rss_kib = max_rss_kib();
    if let Some(path) = trace_path {
        let text: String = trace
            .iter()
            .map(|r| format!("{:.6} {:.6} {:.6} {:.6} {}\n", r[0], r[1], r[2], r[3], r[4]))
            .collect();
        if std::fs::write(&path, text).is_err() {
            rep.reason.push_str("; trace not written");
        }
    }
    rep.events = host
        .sup
        .events()
        .iter()
        .map(|e| format!("{:9.4} {}", e.t - start, e.message()))
        .collect();
    let now = now_s();
    rep.inputs = Value::Object(
        host.sup
            .input_stats(now)
            .into_iter()
            .map(|s| {
                (
                    s.name,
                    json!({"accepted": s.accepted, "rejected": s.rejected, "valid": s.valid}),
                )
            })
            .collect(),
    );
    Ok(rep)
}

/// The ids of the CPUs this process may be pinned to (`--cpu`).
pub fn available_cpus() -> Vec<usize> {
    core_affinity::get_core_ids()
        .unwrap_or_default()
        .into_iter()
        .map(|id| id.id)
        .collect()
}

/// SCHED_FIFO at `priority` (1..99) for this thread; 0 does nothing. Best effort: a note on failure.
pub fn realtime(priority: u8, cpu: Option<usize>, mlock: bool, notes: &mut Vec<String>) {
    if priority > 0 {
        match thread_priority_fifo(priority) {
            Ok(()) => {}
            Err(e) => notes.push(format!("real-time priority {priority} not set: {e}")),
        }
    }
    if let Some(c) = cpu {
        let ids = core_affinity::get_core_ids().unwrap_or_default();
        match ids.into_iter().find(|id| id.id == c) {
            Some(id) => {
                if !core_affinity::set_for_current(id) {
                    notes.push(format!("CPU pinning to {c} failed"));
                }
            }
            None => notes.push(format!("CPU {c} not available for pinning")),
        }
    }
    if mlock {
        use nix::sys::mman::{mlockall, MlockAllFlags};
        if let Err(e) = mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            notes.push(format!("mlockall failed: {e}"));
        }
    }
}

fn thread_priority_fifo(priority: u8) -> std::result::Result<(), String> {
    use thread_priority::unix::{
        set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy,
        ThreadSchedulePolicy,
    };
    use thread_priority::{ThreadPriority, ThreadPriorityValue};
    let value = ThreadPriorityValue::try_from(priority.min(99)).map_err(|e| e.to_string())?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| format!("{e:?}"))
}
