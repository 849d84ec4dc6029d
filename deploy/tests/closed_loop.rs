//! Closed loops: the host and the car through encoded frames (lockstep, fake clock) against
//! the ideal loop (the agent on the true state, no bus); the real-time runtime against the car
//! on two threads over the in-process bus, stopped at a random point; a local socketcand peer.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{Read, Write};
use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use nalgebra::DVector;
use taps_agents::ControlModel;
use taps_deploy::bus::{Bus, InProcBus, SocketcandBus};
use taps_deploy::codec::CanFrame;
use taps_deploy::estimator::ActuatorLpf;
use taps_deploy::host::{build_agent, preset_params, Host, HostConfig};
use taps_deploy::protocol::Protocol;
use taps_deploy::runtime::{self, exit, ArmMode, RunConfig};
use taps_deploy::simcar::SimCar;
use taps_deploy::supervisor::State;
use taps_env_core::{CostWeights, DiscreteModel, ObsLayout, ObsMode, Reference};

const DT: f64 = 0.01;

fn host_cfg(agent: &str, duration: f64) -> HostConfig {
    HostConfig {
        agent: agent.into(),
        reference: "step".into(),
        preset: "default".into(),
        duration,
        v_max: Some(0.5),
        a_max: 1e3,
        ..HostConfig::default()
    }
}

/// RMS of y_d − y for z, θ, φ over the run.
fn rms(ys: &[[f64; 6]], yds: &[[f64; 6]]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (j, idx) in [0usize, 2, 4].iter().enumerate() {
        let s: f64 = ys
            .iter()
            .zip(yds)
            .map(|(y, d)| (d[*idx] - y[*idx]).powi(2))
            .sum();
        out[j] = (s / ys.len() as f64).sqrt();
    }
    out
}

fn ideal(agent: &str, steps: usize) -> [f64; 3] {
    let params = preset_params("default").unwrap();
    let cm = ControlModel::new(&params, DT, &CostWeights::default()).unwrap();
    let layout = ObsLayout::new(ObsMode::Full, 20).unwrap();
    let mut a = build_agent(agent, &cm, &layout).unwrap();
    let m = DiscreteModel::new(&params, DT).unwrap();
    let table = Reference::parse("step").unwrap().table(DT, steps + 23);
    let mut x = DVector::zeros(22);
    let (mut ys, mut yds) = (Vec::new(), Vec::new());
    let mut obs = vec![0.0f32; layout.dim];
    for k in 0..steps {
        obs.fill(0.0);
        for i in 0..22 {
            obs[i] = x[i] as f32;
        }
        for j in 0..21 {
            for c in 0..6 {
                obs[22 + 6 * j + c] = table[k + j][c] as f32;
            }
        }
        let mut act = [0.0f32; 4];
        a.act(&obs, &mut act).unwrap();
        // The same speed-commanded actuator and speed clamp as the deploy path, on the true state.
        let lpf = ActuatorLpf::from_model(&m).unwrap();
        let mut u = DVector::zeros(4);
        for i in 0..4 {
            let ui = f64::from(act[i]).clamp(-1.0, 1.0) * params.travel_limit;
            let v = lpf
                .speed_for_demand(x[14 + i], x[18 + i], ui)
                .clamp(-0.5, 0.5);
            u[i] = lpf.demand_for_speed(x[14 + i], x[18 + i], v);
        }
        x = &m.ad * &x + &m.bd * u;
        let y = &m.c * &x;
        ys.push([y[0], y[1], y[2], y[3], y[4], y[5]]);
        yds.push(table[k + 1]);
    }
    rms(&ys, &yds)
}

fn lockstep(agent: &str, steps: usize) -> ([f64; 3], Host) {
    let mut host = Host::new(&host_cfg(agent, steps as f64 * DT)).unwrap();
    let mut car = SimCar::new(&preset_params("default").unwrap(), DT).unwrap();
    let mut t = 0.0;
    let (mut ys, mut yds) = (Vec::new(), Vec::new());
    let mut k = 0;
    while (host.active_ticks as usize) < steps && k < steps + 100 {
        for f in car.frames().unwrap() {
            host.on_frame(&f, t);
        }
        let now = t;
        let res = host.tick(t, &|| now).unwrap();
        if res.output.state == State::Standby && k >= 2 {
            host.sup.arm(t);
        }
        for f in &res.frames {
            car.on_frame(f, t);
        }
        t += DT;
        let v = car.command_speeds(t);
        car.step(&v);
        if res.active_index >= 0 {
            ys.push(car.y());
            yds.push(res.y_d);
        }
        assert!(!res.output.state.latched(), "{:?}", host.sup.events());
        k += 1;
    }
    assert_eq!(ys.len(), steps);
    // y after step k against the reference of step k+1, as the env's reward.
    let mut next = yds[1..].to_vec();
    next.push(yds[yds.len() - 1]);
    (rms(&ys, &next), host)
}

#[test]
fn lockstep_matches_the_ideal_closed_loop() {
    for agent in ["lqr", "mpc"] {
        let steps = 300;
        let want = ideal(agent, steps);
        let (got, host) = lockstep(agent, steps);
        for j in 0..3 {
            let rel = (got[j] - want[j]).abs() / want[j];
            assert!(
                rel < 0.005,
                "{agent}: output {j}: {} vs ideal {} ({rel})",
                got[j],
                want[j]
            );
        }
        assert!(host.kf.spectral_radius < 1.0);
    }
}

/// The shipped MPC-distilled policy as `onnx:PATH`: the host builds its scaled observation
/// from the ONNX metadata, and the loop tracks the step about as well as the MPC it imitates
/// (a wrong scaling or layout makes it no better than doing nothing).
#[test]
fn an_onnx_policy_runs_in_the_host_from_its_metadata() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../py/taps_gym/data/policies/ppo-mpc/policy.onnx"
    );
    let steps = 300;
    let (onnx, host) = lockstep(&format!("onnx:{path}"), steps);
    assert_eq!(host.agent_name(), "ONNX");
    let (mpc, _) = lockstep("mpc", steps);
    let (passive, _) = lockstep("passive", steps);
    for j in 0..3 {
        assert!(
            onnx[j] < 1.5 * mpc[j] && onnx[j] < 0.5 * passive[j],
            "output {j}: onnx {} mpc {} passive {}",
            onnx[j],
            mpc[j],
            passive[j]
        );
    }
    let bad = Host::new(&host_cfg("onnx:/nonexistent/policy.onnx", 1.0));
    assert!(bad.is_err());
}

fn run_cfg(duration: f64) -> RunConfig {
    RunConfig {
        host: HostConfig {
            agent: "lqr".into(),
            ..host_cfg("lqr", duration)
        },
        rate: 100.0,
        arm: ArmMode::Auto,
        arm_delay: 0.05,
        max_wait: 5.0,
        fault_exit: 0.1,
        spin: 0.0002,
    }
}

/// The car on its own thread: sends sensor frames every period, records every frame it gets.
fn car_thread(mut end: InProcBus, done: Arc<AtomicBool>) -> std::thread::JoinHandle<Vec<CanFrame>> {
    std::thread::spawn(move || {
        let mut car = SimCar::new(&preset_params("default").unwrap(), DT).unwrap();
        let mut got = Vec::new();
        let mut t = runtime::monotonic();
        let t_end = t + 20.0;
        while !done.load(Ordering::SeqCst) && runtime::monotonic() < t_end {
            let now = runtime::monotonic();
            while let Ok(Some(f)) = end.recv(Duration::ZERO) {
                car.on_frame(&f, now);
                got.push(f);
            }
            let v = car.command_speeds(now);
            car.step(&v);
            for f in car.frames().unwrap() {
                end.send(&f).unwrap();
            }
            t += DT;
            runtime::sleep_until(t, 0.0);
        }
        while let Ok(Some(f)) = end.recv(Duration::from_millis(50)) {
            got.push(f);
        }
        got
    })
}

/// Every SUSP_CMD and HOST_STATUS counter continues by +1 mod 16, and they alternate.
fn check_stream(p: &Protocol, frames: &[CanFrame]) -> Vec<(u8, u8, u8)> {
    let mut last: [Option<u8>; 2] = [None, None];
    let mut expect_cmd = true;
    let mut out = Vec::new();
    let mut mode = 0;
    for f in frames {
        let d = p.codec.decode(f).unwrap();
        assert!(d.crc_ok);
        let which = if d.msg == p.susp_cmd { 0 } else { 1 };
        assert_eq!(
            which == 0,
            expect_cmd,
            "SUSP_CMD and HOST_STATUS must alternate"
        );
        expect_cmd = !expect_cmd;
        let c = d.counter.unwrap();
        if let Some(l) = last[which] {
            assert_eq!(c, (l + 1) % 16, "counter skipped");
        }
        last[which] = Some(c);
        if which == 0 {
            mode = p.sent_speeds(f).unwrap().0;
        } else {
            let (s, fault) = p.host_status_of(f).unwrap();
            out.push((mode, s, fault));
        }
    }
    out
}

#[test]
fn runtime_against_the_car_on_two_threads() {
    let bus = InProcBus::new();
    let done = Arc::new(AtomicBool::new(false));
    let car = car_thread(bus.endpoint(), Arc::clone(&done));
    let mut host_bus = bus.clone();
    let stop = AtomicBool::new(false);
    let rep = runtime::run(&run_cfg(0.5), &mut host_bus, &stop).unwrap();
    done.store(true, Ordering::SeqCst);
    let frames = car.join().unwrap();
    assert_eq!(rep.exit_code, exit::OK, "{}: {:?}", rep.reason, rep.events);
    assert_eq!(rep.active_ticks, 50);
    let p = Protocol::new().unwrap();
    let stream = check_stream(&p, &frames);
    // The last three are the shutdown's SAFE frames with the real state: STANDBY, no fault.
    for &(mode, s, f) in &stream[stream.len() - 3..] {
        assert_eq!((mode, s, f), (0, State::Standby as u8, 0));
    }
    assert!(stream.iter().filter(|x| x.0 == 1).count() >= 50);
}

#[test]
fn stop_request_ends_at_a_tick_boundary_with_safe_frames() {
    for delay_ms in [230u64, 377, 415] {
        let bus = InProcBus::new();
        let done = Arc::new(AtomicBool::new(false));
        let car = car_thread(bus.endpoint(), Arc::clone(&done));
        let mut host_bus = bus.clone();
        let stop = Arc::new(AtomicBool::new(false));
        let s2 = Arc::clone(&stop);
        let killer = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(delay_ms));
            s2.store(true, Ordering::SeqCst);
        });
        let rep = runtime::run(&run_cfg(30.0), &mut host_bus, &stop).unwrap();
        killer.join().unwrap();
        done.store(true, Ordering::SeqCst);
        let frames = car.join().unwrap();
        assert_eq!(rep.exit_code, exit::INTERRUPTED);
        let p = Protocol::new().unwrap();
        let stream = check_stream(&p, &frames);
        let n = stream.len();
        for &(mode, s, f) in &stream[n - 3..] {
            assert_eq!(mode, 0, "SAFE at the end");
            assert_eq!(
                (s, f),
                (State::Estop as u8, 13),
                "ESTOP/INTERRUPTED after a signal"
            );
        }
    }
}

#[test]
fn socketcand_client_survives_non_hex_ids_and_garbage() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let server = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        s.write_all(b"< hi >").unwrap();
        let mut buf = [0u8; 256];
        let mut text = String::new();
        while !text.contains("rawmode") {
            let n = s.read(&mut buf).unwrap();
            text.push_str(&String::from_utf8_lossy(&buf[..n]));
            if text.contains("open") && !text.contains("sent-ok") {
                s.write_all(b"< ok >").unwrap();
                text.push_str("sent-ok");
            }
        }
        s.write_all(b"< ok >").unwrap();
        s.write_all(b"< frame 1G0 0.000 0102 >< frame 110 1.5 0102030405060708 >junk< frame 111 2.0 0 >< frame 112 2.0 010203040506070809 >< frame 7FF 3.0 >").unwrap();
        let mut sent = String::new();
        while !sent.contains('>') {
            let n = s.read(&mut buf).unwrap();
            sent.push_str(&String::from_utf8_lossy(&buf[..n]));
        }
        sent
    });
    let mut bus =
        SocketcandBus::connect("127.0.0.1", port, "car0", Duration::from_secs(2)).unwrap();
    let mut got = Vec::new();
    for _ in 0..10 {
        if let Some(f) = bus.recv(Duration::from_millis(100)).unwrap() {
            got.push(f);
        }
    }
    assert_eq!(got.len(), 2, "{got:?}");
    assert_eq!((got[0].id, got[0].len, got[0].data[7]), (0x110, 8, 8));
    assert_eq!((got[1].id, got[1].len), (0x7FF, 0));
    assert_eq!(
        bus.errors(),
        3,
        "non-hex id, odd digits, 9 bytes: {}",
        bus.last_error()
    );
    bus.send(&CanFrame::new(0x100, &[0xAB, 1])).unwrap();
    assert_eq!(server.join().unwrap().trim(), "< send 100 2 AB 01 >");
}

/// `--road-profile`: the road preview is the profile's heights ahead of the wheels. On a ramp
/// (left = x, right = −x, linear between its rows) the preview at step k has the closed form
/// FL = (k + i)·dx, RL = (k + i)·dx − L, with dx = speed·dt and L the wheelbase.
#[test]
fn a_road_profile_gives_the_preview_ahead_of_the_wheels() {
    let path = std::env::temp_dir().join(format!("taps-ramp-{}.csv", std::process::id()));
    std::fs::write(&path, "x,left,right\n-10,-10,10\n100,100,-100\n").unwrap();
    let cfg = HostConfig {
        road_profile: Some(path.to_string_lossy().into_owned()),
        ..host_cfg("passive", 5.0)
    };
    let mut host = Host::new(&cfg).unwrap();
    let params = preset_params("default").unwrap();
    let (dx, wheelbase) = (params.speed * DT, params.wheelbase());
    let h = cfg.preview_steps;
    let layout = ObsLayout::new(ObsMode::Full, h).unwrap();
    let road_at = layout.dim - (h + 1) * 4;
    let clock = || 0.0;
    for k in [0u64, 1, 2, 50, 200, 201] {
        host.active_ticks = k;
        host.tick(0.0, &clock).unwrap();
        let obs = host.observation();
        for i in 0..=h {
            let xf = (k as f64 + i as f64) * dx;
            let want = [xf, -xf, xf - wheelbase, wheelbase - xf];
            for (w, &v) in want.iter().enumerate() {
                let got = f64::from(obs[road_at + 4 * i + w]);
                assert!(
                    (got - v).abs() < 1e-5,
                    "k {k} row {i} wheel {w}: {got} vs {v}"
                );
            }
        }
    }
    // A missing file or a bad row is a named error, never a panic.
    let missing = HostConfig {
        road_profile: Some("/nonexistent/road.csv".into()),
        ..host_cfg("passive", 5.0)
    };
    assert!(Host::new(&missing)
        .unwrap_err()
        .to_string()
        .contains("road.csv"));
    std::fs::write(&path, "0,0,0\n1,abc,0\n").unwrap();
    assert!(Host::new(&cfg).unwrap_err().to_string().contains("line 2"));
    std::fs::remove_file(&path).ok();
}
