//! The batch's plants behind one trait: the nonlinear batch reports what its own car reports
//! (speed and travel saturation included), and a car that leaves the nonlinear plant's
//! validity envelope terminates (and is reset by the autoreset modes); the linear plant never
//! terminates.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use taps_env_core::model::{NU, NX, PH, TH};
use taps_env_core::nonlinear::{NonlinearCar, NonlinearParams, MAX_ATTITUDE};
use taps_env_core::sim::{done, stat, Plant};
use taps_env_core::{AutoReset, BatchSim, Scenario, SimConfig, StepOut, VehicleParams};

struct Run {
    sim: BatchSim,
    obs: Vec<f32>,
    stats: Vec<f64>,
    done: Vec<u8>,
}

impl Run {
    fn new(cfg: SimConfig, n: usize, seeds: &[u64]) -> Self {
        let mut sim = BatchSim::new(cfg, n).unwrap();
        let dim = sim.layout().dim;
        let mut obs = vec![0.0; n * dim];
        sim.reset(seeds, &mut obs).unwrap();
        Self {
            sim,
            obs,
            stats: vec![0.0; n * stat::N],
            done: vec![0; n],
        }
    }

    fn step(&mut self, actions: &[f32]) {
        self.sim
            .step(
                actions,
                StepOut {
                    obs: &mut self.obs,
                    stats: &mut self.stats,
                    done: &mut self.done,
                },
            )
            .unwrap();
    }

    fn stat(&self, car: usize, col: usize) -> f64 {
        self.stats[car * stat::N + col]
    }
}

fn flat(plant: Plant, params: VehicleParams, autoreset: AutoReset) -> SimConfig {
    let mut scenario = Scenario::parse("flat/zero").unwrap();
    scenario.duration = 4.0;
    SimConfig {
        scenario,
        params,
        plant,
        autoreset,
        ..SimConfig::default()
    }
}

/// A bang-bang demand that flips every `period` steps: fast enough to hit the speed limit.
fn bang(k: usize, period: usize) -> f32 {
    if (k / period) % 2 == 0 {
        1.0
    } else {
        -1.0
    }
}

#[test]
fn nonlinear_batch_reports_speed_and_travel_saturation_as_its_car_does() {
    let params = VehicleParams::vehicle();
    assert!(params.speed_limit.is_some());
    let options = NonlinearParams::default();
    let cfg = flat(Plant::Nonlinear(options), params, AutoReset::Disabled);
    // 3 cars: one block with padding lanes.
    let mut run = Run::new(cfg, 3, &[7, 8, 9]);
    let mut car = NonlinearCar::new(
        &NonlinearParams {
            base: params,
            ..options
        },
        0.01,
    )
    .unwrap();
    car.reset([0.0; 4], 0);
    let (mut speed, mut travel) = (0.0, 0.0);
    for k in 0..300 {
        let a = bang(k, 20);
        // Car 1 drives the pattern; cars 0 and 2 stay at rest.
        let mut acts = vec![0.0f32; 3 * NU];
        acts[NU..2 * NU].copy_from_slice(&[a, -a, a, -a]);
        run.step(&acts);
        let u = [a, -a, a, -a].map(|v| f64::from(v) * params.travel_limit);
        let rep = car.step(u, [0.0; 4], [0.0; 4]);
        let count = |b: [bool; 4]| b.iter().filter(|b| **b).count() as f64;
        assert_eq!(
            run.stat(1, stat::SAT_SPEED),
            count(rep.speed_limited),
            "step {k}"
        );
        assert_eq!(
            run.stat(1, stat::SAT_TRAVEL),
            count(rep.travel_limited),
            "step {k}"
        );
        let x = run.sim.state(1).unwrap();
        let bits = |v: &[f64; NX]| v.map(f64::to_bits);
        assert_eq!(bits(&x), bits(&car.state()), "step {k}");
        speed += run.stat(1, stat::SAT_SPEED);
        travel += run.stat(1, stat::SAT_TRAVEL);
        for idle in [0, 2] {
            assert_eq!(run.stat(idle, stat::SAT_SPEED), 0.0);
            assert_eq!(run.stat(idle, stat::SAT_TRAVEL), 0.0);
        }
    }
    // Full-travel reversals at 0.5 m per 0.2 s need 2.5 m/s, far above the 0.3 m/s limit.
    assert!(speed > 100.0, "the speed limit must act: {speed}");
    // The speed limit keeps the servo from reaching its travel in 0.2 s.
    assert_eq!(travel, 0.0);
}

/// A narrow car (0.3 m track) whose left actuators extend and right ones retract: the
/// commanded 0.5 m height difference over 0.3 m is more than the car can roll, so it rolls
/// past the envelope.
fn roll_over_cfg(plant: Plant, autoreset: AutoReset) -> SimConfig {
    let params = VehicleParams {
        b_f: 0.3,
        b_r: 0.3,
        ..VehicleParams::default()
    };
    flat(plant, params, autoreset)
}

const ROLL: [f32; 4] = [1.0, -1.0, 1.0, -1.0];

#[test]
fn a_car_that_rolls_past_the_envelope_terminates_and_resets_next_step() {
    let cfg = roll_over_cfg(
        Plant::Nonlinear(NonlinearParams::default()),
        AutoReset::NextStep,
    );
    let mut run = Run::new(cfg, 2, &[1, 2]);
    let mut ended = None;
    for k in 0..400 {
        // Car 0 rolls; car 1 stays at rest.
        let mut acts = ROLL.to_vec();
        acts.extend([0.0; NU]);
        run.step(&acts);
        let x = run.sim.state(0).unwrap();
        let outside = x[PH].abs() > MAX_ATTITUDE || x[TH].abs() > MAX_ATTITUDE;
        assert_eq!(
            run.done[0] & done::TERMINATED != 0,
            outside,
            "step {k}: roll {}",
            x[PH]
        );
        assert_eq!(run.done[1], 0);
        assert!(x.iter().all(|v| v.is_finite()));
        assert!(run.obs.iter().all(|v| v.is_finite()));
        if outside {
            assert!(x[PH] > MAX_ATTITUDE, "left side up: {}", x[PH]);
            assert_eq!(run.done[0] & done::TRUNCATED, 0);
            ended = Some(k);
            break;
        }
    }
    let k = ended.expect("the narrow car must roll past 45 degrees");
    assert!(k > 5, "it rolls over, not at once: step {k}");
    // NEXT_STEP: the next step resets the car, ignores its action and reports no termination.
    run.step(&[ROLL, [0.0; 4]].concat());
    assert_eq!(run.done[0], done::RESET);
    assert_eq!(run.sim.step_index(0).unwrap(), 0);
    assert_eq!(run.sim.state(0).unwrap(), [0.0; NX]);
}

#[test]
fn same_step_autoreset_keeps_the_terminal_observation() {
    let cfg = roll_over_cfg(
        Plant::Nonlinear(NonlinearParams::default()),
        AutoReset::SameStep,
    );
    let mut run = Run::new(cfg, 1, &[3]);
    let dim = run.sim.layout().dim;
    let mut last = Vec::new();
    for _ in 0..400 {
        run.step(&ROLL);
        if run.done[0] & done::TERMINATED != 0 {
            break;
        }
        last = run.obs.clone();
    }
    assert_ne!(run.done[0] & done::TERMINATED, 0, "the car must terminate");
    let terminal = &run.sim.terminal_obs()[..dim];
    // The terminal observation is the rolled-over state, the returned one the fresh reset.
    assert!(f64::from(terminal[PH]) > MAX_ATTITUDE);
    assert!(f64::from(last[PH]) <= MAX_ATTITUDE);
    assert_eq!(&run.obs[..NX], &[0.0f32; NX][..]);
    assert_eq!(run.sim.step_index(0).unwrap(), 0);
}

#[test]
fn the_linear_plant_never_terminates() {
    // The same command on the linear plant rolls it far past 45 degrees (it is linear).
    let cfg = roll_over_cfg(Plant::Linear, AutoReset::Disabled);
    let mut run = Run::new(cfg, 1, &[1]);
    let mut peak = 0.0f64;
    for _ in 0..400 {
        run.step(&ROLL);
        assert_eq!(run.done[0] & done::TERMINATED, 0);
        peak = peak.max(run.sim.state(0).unwrap()[PH].abs());
    }
    assert!(peak > MAX_ATTITUDE, "linear roll {peak}");
}
