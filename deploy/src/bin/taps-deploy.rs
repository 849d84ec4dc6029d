//! `taps-deploy`: the deploy runtime on the vehicle computer (no Python at run time).
//!
//! The flags, exit codes and JSON report are those of `taps deploy`:
//! 0 scenario done, 1 fatal (bus), 2 bad arguments, 3 latched FAULT/ESTOP after
//! `--fault-exit` of SAFE frames, 4 not ACTIVE within `--max-wait`, 130 stopped by a signal
//! (SIGINT, SIGTERM, SIGHUP, … : `runtime::stop_signals`).

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use clap::Parser;
use taps_deploy::bus::{Bus, InProcBus, SocketcandBus};
use taps_deploy::error::{DeployError, Result};
use taps_deploy::host::{preset_params, HostConfig};
use taps_deploy::log::SessionLog;
use taps_deploy::runtime::{self, exit, ArmMode, RunConfig};
use taps_deploy::simcar::SimCar;

/// `println!` that cannot panic: a closed, broken or full stdout (`| head`, `/dev/full`)
/// loses the table, never the session's exit code.
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout().lock(), $($arg)*);
    }};
}

/// `eprintln!` that cannot panic (as [`out!`], for stderr).
macro_rules! err {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr().lock(), $($arg)*);
    }};
}

#[derive(Debug, Parser)]
#[command(
    name = "taps-deploy",
    allow_negative_numbers = true,
    args_override_self = true,
    about = "Run an agent on the car over CAN: estimate, predict, supervise, send, at a fixed rate"
)]
struct Args {
    /// passive, lqr, mpc, or with options: mpc:horizon=30, lqr:mode=frozen; onnx:PATH runs a
    /// policy exported by `taps export POLICY --onnx PATH`
    #[arg(long, default_value = "mpc")]
    agent: String,
    /// virtual (in-process, with --sim-car), socketcand, socketcan
    #[arg(long, default_value = "virtual")]
    interface: String,
    /// bus channel (socketcan: the interface, e.g. can0)
    #[arg(long, default_value = "car0")]
    channel: String,
    /// bit rate (set on the interface itself for socketcan)
    #[arg(long, default_value_t = 500_000)]
    bitrate: u32,
    /// extra bus argument key=value (socketcand: host=127.0.0.1, port=29536)
    #[arg(long = "bus-arg")]
    bus_arg: Vec<String>,
    /// reference: zero, step, sine (or sums: step+sine); with options NAME:key=value,...:
    /// sine:theta=0.05,phi=0.05,z=0,period=2 or step:z=0,theta=0.1,phi=0.1,t_step=1
    #[arg(long, default_value = "step")]
    reference: String,
    /// seconds of ACTIVE control (the scenario's length)
    #[arg(long, default_value_t = 20.0)]
    duration: f64,
    /// loop rate, Hz
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// model parameter preset of the agent and estimator: default, vehicle
    #[arg(long, default_value = "vehicle")]
    preset: String,
    /// supervisor speed limit, m/s (0: the preset's, else 0.3)
    #[arg(long, default_value_t = 0.0)]
    v_max: f64,
    /// supervisor rate limit, m/s² (the command changes ≤ a_max·dt per tick)
    #[arg(long, default_value_t = 20.0)]
    a_max: f64,
    /// sensor timeout in periods
    #[arg(long, default_value_t = 5.0)]
    timeout_periods: f64,
    /// controller output deadline after its inputs, s (0: one period)
    #[arg(long, default_value_t = 0.0)]
    deadline: f64,
    /// CSV road profile (x,left,right in m) the car drives at the preset's speed: the road
    /// preview reads it ahead of the wheels
    #[arg(long, default_value = "")]
    road_profile: String,
    /// without a profile: hold the estimated road, or zero
    #[arg(long, default_value = "hold")]
    road_preview: String,
    /// arming: auto (once STANDBY for --arm-delay; only on virtual and on socketcand at a
    /// loopback host unless --allow-auto-arm) or operator (OPERATOR_CMD ARM). Default: auto on
    /// virtual and on socketcand at 127.0.0.0/8, ::1 or localhost, operator elsewhere.
    #[arg(long)]
    arm: Option<String>,
    /// the same as --arm operator
    #[arg(long, default_value_t = false)]
    no_arm: bool,
    /// allow --arm auto on a real interface: the car arms without an operator
    #[arg(long, default_value_t = false)]
    allow_auto_arm: bool,
    /// operator dead-man heartbeat, s: ACTIVE needs a valid OPERATOR_CMD at most this old
    /// (0: none; default 0.5 with --arm operator, none with --arm auto)
    #[arg(long)]
    operator_timeout: Option<f64>,
    /// seconds in STANDBY before the automatic arm
    #[arg(long, default_value_t = 0.1)]
    arm_delay: f64,
    /// give up if not ACTIVE after this many seconds
    #[arg(long, default_value_t = 10.0)]
    max_wait: f64,
    /// after a latched FAULT/ESTOP, send SAFE this long, then exit 3
    #[arg(long, default_value_t = 0.5)]
    fault_exit: f64,
    /// MCAP log of the session (the Python loop's topics and schemas)
    #[arg(long, default_value = "")]
    log: String,
    /// JSON report of the session
    #[arg(long, default_value = "")]
    report: String,
    /// SCHED_FIFO priority 1..99 (needs the privilege; 0: normal)
    #[arg(long, default_value_t = 0)]
    rt_priority: u8,
    /// pin the loop to this CPU
    #[arg(long)]
    cpu: Option<usize>,
    /// lock the process's memory (mlockall)
    #[arg(long, default_value_t = false)]
    mlock: bool,
    /// spin this long before each window, s
    #[arg(long, default_value_t = 0.0002)]
    spin: f64,
    /// also run the built-in car (linear plant) on this road in this process: flat
    #[arg(long)]
    sim_car: Option<String>,
    /// print the report as JSON on stdout instead of the table
    #[arg(long, default_value_t = false)]
    json: bool,
    /// the process that started this one (`taps deploy` sets it): on Linux the session stops
    /// (SAFE frames, exit 130) when that process dies, and does not start if it already has
    #[arg(long)]
    parent_pid: Option<u32>,
}

fn bus_arg(args: &Args, key: &str) -> Result<Option<String>> {
    for item in &args.bus_arg {
        let (k, v) = item.split_once('=').ok_or_else(|| {
            DeployError::invalid("--bus-arg", item, "key=value, e.g. host=127.0.0.1")
        })?;
        if k.trim() == key {
            return Ok(Some(v.trim().to_string()));
        }
    }
    Ok(None)
}

#[cfg(not(feature = "socketcan"))]
fn no_socketcan() -> DeployError {
    DeployError::invalid(
        "--interface",
        "socketcan",
        "virtual, socketcand (this build lacks the `socketcan` feature)",
    )
}

/// A socketcand TCP port: 1..=65535 (0 would mean "any port" to a listener, nothing to a client).
fn socketcand_port(v: &str) -> Result<u16> {
    match v.trim().parse::<u16>() {
        Ok(p) if p > 0 => Ok(p),
        _ => Err(DeployError::invalid(
            "--bus-arg port",
            v,
            "an integer 1..=65535",
        )),
    }
}

fn finite_in(name: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<f64> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(DeployError::invalid(
            name,
            v,
            format!("a finite number in [{lo}, {hi}] {unit}"),
        ))
    }
}

/// Whether `host` is this machine's loopback: 127.0.0.0/8, ::1 or `localhost`.
fn loopback_host(host: &str) -> bool {
    let host = host.trim();
    host.eq_ignore_ascii_case("localhost")
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// Whether the session may arm by itself: on the in-process bus, and on a socketcand hub at a
/// loopback host (a socketcand daemon elsewhere bridges a real bus). The Python side's
/// `taps_gym.deploy.arming.auto_arm_allowed` is the same rule.
fn auto_arm_allowed(args: &Args) -> Result<bool> {
    Ok(match args.interface.as_str() {
        "virtual" => true,
        "socketcand" => {
            loopback_host(&bus_arg(args, "host")?.unwrap_or_else(|| "127.0.0.1".into()))
        }
        _ => false,
    })
}

/// `--parent-pid`: on Linux the kernel sends SIGTERM (a stop signal: SAFE frames, exit 130)
/// when the parent dies (`PR_SET_PDEATHSIG`). Then the parent is checked: one that died
/// before the request was made has left this process to another parent, and it must not start.
fn watch_parent(pid: u32) -> std::result::Result<(), String> {
    #[cfg(target_os = "linux")]
    nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM)
        .map_err(|e| format!("PR_SET_PDEATHSIG: {e}"))?;
    let ppid = nix::unistd::getppid().as_raw();
    if u32::try_from(ppid).ok() != Some(pid) {
        return Err(format!(
            "--parent-pid {pid}: that process is gone (the parent is now {ppid})"
        ));
    }
    Ok(())
}

fn config(args: &Args) -> Result<RunConfig> {
    let auto_allowed = auto_arm_allowed(args)?;
    if !matches!(
        args.interface.as_str(),
        "virtual" | "socketcand" | "socketcan"
    ) {
        return Err(DeployError::invalid(
            "--interface",
            &args.interface,
            "virtual, socketcand, socketcan",
        ));
    }
    let arm = match (args.arm.as_deref(), args.no_arm) {
        (Some(_), true) => {
            return Err(DeployError::invalid(
                "--no-arm",
                "with --arm",
                "one of --arm and --no-arm",
            ))
        }
        (_, true) | (Some("operator"), _) => ArmMode::Operator,
        (Some("auto"), _) => ArmMode::Auto,
        (None, _) if auto_allowed => ArmMode::Auto,
        (None, _) => ArmMode::Operator,
        (Some(other), _) => return Err(DeployError::invalid("--arm", other, "auto, operator")),
    };
    // A build without SocketCAN refuses it here, with the other bad arguments (exit 2), not as
    // a bus that failed to open (exit 1).
    #[cfg(not(feature = "socketcan"))]
    if args.interface == "socketcan" {
        return Err(no_socketcan());
    }
    if arm == ArmMode::Auto && !auto_allowed && !args.allow_auto_arm {
        return Err(DeployError::invalid(
            "--arm",
            format!("auto on {}", args.interface),
            "auto only on virtual and on socketcand at a loopback host (127.0.0.0/8, ::1, \
             localhost), or with --allow-auto-arm (the car then arms without an operator)",
        ));
    }
    let operator_timeout = match args.operator_timeout {
        Some(t) => {
            finite_in("--operator-timeout", t, 0.0, 60.0, "s")?;
            (t > 0.0).then_some(t)
        }
        None => (arm == ArmMode::Operator).then_some(0.5),
    };
    if let Some(road) = &args.sim_car {
        if road != "flat" || args.interface != "virtual" {
            return Err(DeployError::invalid(
                "--sim-car",
                format!("{road:?}"),
                "flat, with --interface virtual",
            ));
        }
    }
    finite_in("--duration", args.duration, 1e-3, 86_400.0, "s")?;
    let v_max = finite_in("--v-max", args.v_max, 0.0, 0.5, "m/s")?;
    finite_in("--a-max", args.a_max, 1e-6, 1e6, "m/s²")?;
    finite_in(
        "--timeout-periods",
        args.timeout_periods,
        1e-3,
        1e6,
        "periods",
    )?;
    let deadline = finite_in("--deadline", args.deadline, 0.0, 10.0, "s")?;
    if args.rt_priority > 99 {
        return Err(DeployError::invalid(
            "--rt-priority",
            args.rt_priority,
            "0..=99",
        ));
    }
    if args.bitrate == 0 {
        return Err(DeployError::invalid("--bitrate", 0, "> 0 bit/s"));
    }
    if let Some(c) = args.cpu {
        // Pinning is best effort (a note), but a CPU that is not there is a typo, not a privilege.
        let cpus = runtime::available_cpus();
        if !cpus.contains(&c) {
            let list: Vec<String> = cpus.iter().map(ToString::to_string).collect();
            return Err(DeployError::invalid(
                "--cpu",
                c,
                format!("a CPU this process may run on: {}", list.join(", ")),
            ));
        }
    }
    if !args.report.is_empty() {
        // Found out now, not after the session: the report would be lost. Opened to append, so
        // that an earlier report at that path survives until this session writes its own.
        std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(&args.report)
            .map_err(|e| {
                DeployError::invalid(
                    "--report",
                    &args.report,
                    format!("a writable file path ({e})"),
                )
            })?;
    }
    preset_params(&args.preset)?;
    for item in &args.bus_arg {
        let (k, v) = item.split_once('=').ok_or_else(|| {
            DeployError::invalid("--bus-arg", item, "key=value, e.g. host=127.0.0.1")
        })?;
        match k.trim() {
            "host" => {}
            "port" => {
                socketcand_port(v)?;
            }
            other => {
                return Err(DeployError::invalid(
                    "--bus-arg",
                    other,
                    "host, port (socketcand)",
                ))
            }
        }
    }
    let cfg = RunConfig {
        host: HostConfig {
            agent: args.agent.clone(),
            reference: args.reference.clone(),
            preset: args.preset.clone(),
            dt: 0.01,
            preview_steps: 20,
            duration: args.duration,
            road_profile: (!args.road_profile.is_empty()).then(|| args.road_profile.clone()),
            road_preview: args.road_preview.clone(),
            v_max: (v_max > 0.0).then_some(v_max),
            a_max: args.a_max,
            timeout_periods: args.timeout_periods,
            deadline: (deadline > 0.0).then_some(deadline),
            operator_timeout,
        },
        rate: args.rate,
        arm,
        arm_delay: args.arm_delay,
        max_wait: args.max_wait,
        fault_exit: args.fault_exit,
        spin: args.spin,
    };
    runtime::validate(&cfg)?;
    Ok(cfg)
}

fn open_bus(args: &Args) -> Result<Box<dyn Bus>> {
    match args.interface.as_str() {
        "socketcand" => {
            let host = bus_arg(args, "host")?.unwrap_or_else(|| "127.0.0.1".into());
            let port_s = bus_arg(args, "port")?.unwrap_or_else(|| "29536".into());
            let port = socketcand_port(&port_s)?;
            Ok(Box::new(SocketcandBus::connect(
                &host,
                port,
                &args.channel,
                Duration::from_secs(5),
            )?))
        }
        #[cfg(feature = "socketcan")]
        "socketcan" => Ok(Box::new(taps_deploy::bus::SocketCanBus::open(
            &args.channel,
        )?)),
        #[cfg(not(feature = "socketcan"))]
        "socketcan" => Err(no_socketcan()),
        _ => Ok(Box::new(InProcBus::new())),
    }
}

/// The in-process car on its own thread. With `rt_priority` it runs under SCHED_FIFO like the
/// loop (a car's ECUs are real-time): otherwise its late frames, not the host, set the jitter.
fn spawn_car(
    bus: &InProcBus,
    cfg: &RunConfig,
    done: Arc<AtomicBool>,
    rt_priority: u8,
) -> Result<()> {
    let mut end = bus.endpoint();
    let params = preset_params(&cfg.host.preset)?;
    let period = 1.0 / cfg.rate;
    let mut car = SimCar::new(&params, period)?;
    std::thread::Builder::new()
        .name("sim-car".into())
        .spawn(move || {
            let mut notes = Vec::new();
            runtime::realtime(rt_priority, None, false, &mut notes);
            let mut t = runtime::monotonic();
            while !done.load(Ordering::SeqCst) {
                let now = runtime::monotonic();
                while let Ok(Some(f)) = end.recv(Duration::ZERO) {
                    car.on_frame(&f, now);
                }
                let v = car.command_speeds(now);
                car.step(&v);
                if let Ok(frames) = car.frames() {
                    for f in &frames {
                        let _ = end.send(f);
                    }
                }
                t += period;
                runtime::sleep_until(t, 0.0);
            }
        })?;
    Ok(())
}

fn ms(v: &serde_json::Value, key: &str) -> String {
    v.get(key)
        .and_then(serde_json::Value::as_f64)
        .map_or("–".into(), |x| format!("{:.3}", x * 1e3))
}

fn main() -> ExitCode {
    let args = Args::parse();
    // First: a stop signal from here on (the parent's death included) ends the session with
    // SAFE frames, or before the bus opens, never with the default action (a Ctrl-Z during the
    // start-up would suspend the process).
    let stop = match runtime::install_signal_flag() {
        Ok(s) => s,
        Err(e) => {
            err!("error: signal handlers: {e}");
            return ExitCode::from(exit::FATAL as u8);
        }
    };
    if let Some(pid) = args.parent_pid {
        if let Err(e) = watch_parent(pid) {
            err!("error: {e}");
            return ExitCode::from(exit::INTERRUPTED as u8);
        }
    }
    let cfg = match config(&args) {
        Ok(c) => c,
        Err(e) => {
            err!("error: {e}");
            return ExitCode::from(exit::BAD_ARGS as u8);
        }
    };
    let host = match runtime::build_host(&cfg) {
        Ok(h) => h,
        Err(e) => {
            err!("error: {e}");
            return ExitCode::from(exit::BAD_ARGS as u8);
        }
    };
    if stop.load(Ordering::SeqCst) {
        err!("taps-deploy: stopped by a signal before the bus was opened");
        return ExitCode::from(exit::INTERRUPTED as u8);
    }
    let mut bus = match open_bus(&args) {
        Ok(b) => b,
        Err(e) => {
            err!("error: {e}");
            return ExitCode::from(exit::FATAL as u8);
        }
    };
    let car_done = Arc::new(AtomicBool::new(false));
    if args.sim_car.as_deref() == Some("flat") {
        // The in-process bus: the car shares the host's hub.
        let hub = InProcBus::new();
        if let Err(e) = spawn_car(&hub, &cfg, Arc::clone(&car_done), args.rt_priority) {
            err!("error: sim-car: {e}");
            return ExitCode::from(exit::FATAL as u8);
        }
        bus = Box::new(hub);
    }
    let mut notes = Vec::new();
    runtime::realtime(args.rt_priority, args.cpu, args.mlock, &mut notes);
    for note in &notes {
        // Also in the report's events; said here so that a table run does not hide them.
        err!("warning: {note}");
    }
    err!(
        "taps-deploy {} on {}:{} at {} Hz (arm {:?}); Ctrl-C sends SAFE and stops",
        args.agent,
        args.interface,
        args.channel,
        args.rate,
        cfg.arm
    );
    let log = if args.log.is_empty() {
        None
    } else {
        let config = serde_json::json!({
            "runtime": "rust", "agent": args.agent, "reference": args.reference,
            "duration": args.duration, "rate": args.rate, "preset": args.preset,
            "interface": args.interface, "channel": args.channel, "v_max": host.v_max,
            "a_max": args.a_max, "timeout_periods": args.timeout_periods,
            "road_preview": args.road_preview, "road_profile": args.road_profile,
        });
        match SessionLog::create(std::path::Path::new(&args.log), "deploy", config) {
            Ok(l) => Some(l),
            Err(e) => {
                err!("error: {e}");
                return ExitCode::from(exit::BAD_ARGS as u8);
            }
        }
    };
    let rep = match runtime::run_host_logged(&cfg, host, bus.as_mut(), &stop, log) {
        Ok(r) => r,
        Err(e) => {
            car_done.store(true, Ordering::SeqCst);
            err!("error: {e}");
            return ExitCode::from(exit::FATAL as u8);
        }
    };
    car_done.store(true, Ordering::SeqCst);
    let mut j = rep.to_json();
    if let Some(obj) = j.as_object_mut() {
        let mut ev: Vec<serde_json::Value> = notes.into_iter().map(Into::into).collect();
        if let Some(serde_json::Value::Array(e)) = obj.get("events") {
            ev.extend(e.iter().cloned());
        }
        obj.insert("events".into(), ev.into());
    }
    let mut exit_code = rep.exit_code;
    if !args.report.is_empty() {
        let text = serde_json::to_string_pretty(&j).unwrap_or_default();
        if let Err(e) = std::fs::write(&args.report, text) {
            // The session is over and its SAFE frames sent; what is lost is the report, so a
            // session that was otherwise fine fails (a full disk, a path gone since the start).
            err!("error: report {}: {e}", args.report);
            if exit_code == exit::OK {
                exit_code = exit::FATAL;
            }
        }
    }
    if args.json {
        out!("{}", serde_json::to_string(&j).unwrap_or_default());
    } else {
        for line in &rep.events {
            out!("{line}");
        }
        out!(
            "deploy: {} (final {}, fault {})",
            rep.reason,
            rep.final_state,
            rep.fault
        );
        out!(
            "{:>24} {:>7} {:>9} {:>9} {:>9}",
            "",
            "n",
            "p50 [ms]",
            "p99 [ms]",
            "max [ms]"
        );
        for (name, key) in [
            ("period jitter", "jitter_s"),
            ("sensor→command latency", "latency_s"),
            ("execution", "exec_s"),
            ("wake-up lateness", "wake_s"),
        ] {
            let s = &j[key];
            out!(
                "{name:>24} {:>7} {:>9} {:>9} {:>9}",
                s["n"],
                ms(s, "p50"),
                ms(s, "p99"),
                ms(s, "max")
            );
        }
        out!(
            "ticks {}, ACTIVE {}, incomplete {}, late {}, limited {}, bus errors {}",
            rep.ticks,
            rep.active_ticks,
            rep.incomplete_ticks,
            rep.late_ticks,
            rep.limited,
            rep.bus_errors
        );
    }
    ExitCode::from(exit_code.clamp(0, 255) as u8)
}
