//! Time per 1500-step episode of the clairvoyant bound: the structured solver, clarabel (the
//! reference) and, for comparison, the MPC agent's closed loop on the same episode.
//!
//! `cargo run --release -p taps-agents --example bound_speed [episodes]`
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

use std::time::Instant;

use taps_agents::bound::BoundSolver;
use taps_agents::{clairvoyant_bound, Agent, BoundOptions, Mpc, MpcOptions};
use taps_env_core::model::NU;
use taps_env_core::sim::{stat, StepOut};
use taps_env_core::{BatchSim, Scenario, SimConfig, VehicleParams};

fn config(params: VehicleParams) -> SimConfig {
    let mut scenario = Scenario::parse("sine/step").unwrap();
    scenario.duration = 15.0;
    SimConfig {
        scenario,
        params,
        ..SimConfig::default()
    }
}

/// One MPC closed loop over the episode of `seed`; returns its cost.
fn mpc_episode(cfg: &SimConfig, seed: u64) -> f64 {
    let mut sim = BatchSim::new(cfg.clone(), 1).unwrap();
    let mut obs = vec![0.0f32; sim.layout().dim];
    sim.reset(&[seed], &mut obs).unwrap();
    let mut mpc = Mpc::from_config(cfg, 20, MpcOptions::default()).unwrap();
    let mut stats = vec![0.0; stat::N];
    let mut done = [0u8];
    let mut action = [0.0f32; NU];
    let mut cost = 0.0;
    while done[0] == 0 {
        mpc.act(&obs, &mut action).unwrap();
        sim.step(
            &action,
            StepOut {
                obs: &mut obs,
                stats: &mut stats,
                done: &mut done,
            },
        )
        .unwrap();
        cost -= stats[stat::REWARD];
    }
    cost
}

fn main() {
    let episodes: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    for (name, params) in [
        ("default", VehicleParams::default()),
        ("vehicle", VehicleParams::vehicle()),
    ] {
        let cfg = config(params);
        let (mut t_fast, mut t_ref, mut t_mpc) = (0.0, 0.0, 0.0);
        for seed in 0..episodes {
            let mut sim = BatchSim::new(cfg.clone(), 1).unwrap();
            let mut obs = vec![0.0f32; sim.layout().dim];
            sim.reset(&[seed], &mut obs).unwrap();
            let s = sim.episode_signals(0).unwrap();
            let t0 = Instant::now();
            let fast = clairvoyant_bound(&cfg, &s, BoundOptions::default()).unwrap();
            t_fast += t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let reference = clairvoyant_bound(
                &cfg,
                &s,
                BoundOptions {
                    solver: BoundSolver::Clarabel,
                    ..BoundOptions::default()
                },
            )
            .unwrap();
            t_ref += t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let j_mpc = mpc_episode(&cfg, seed);
            t_mpc += t0.elapsed().as_secs_f64();
            let du = fast
                .u
                .iter()
                .zip(&reference.u)
                .flat_map(|(a, b)| a.iter().zip(b).map(|(a, b)| (a - b).abs()))
                .fold(0.0, f64::max);
            println!(
                "{name} seed {seed} ({} steps): {} {} it J* {:.12e} (lower {:.3e} rel), \
                 clarabel {} it rel diff {:.2e}, plans {du:.1e} m; MPC J {j_mpc:.6e}",
                s.reference.len(),
                fast.method.name(),
                fast.iterations,
                fast.j_star,
                (fast.j_star - fast.lower) / fast.j_star,
                reference.iterations,
                (fast.j_star - reference.j_star) / reference.j_star,
            );
        }
        let e = episodes as f64;
        println!(
            "{name}: per episode structured {:.1} ms, clarabel {:.1} ms, MPC closed loop {:.1} ms; \
             structured / MPC = {:.2}, clarabel / structured = {:.1}",
            1e3 * t_fast / e,
            1e3 * t_ref / e,
            1e3 * t_mpc / e,
            t_fast / t_mpc,
            t_ref / t_fast
        );
    }
}
