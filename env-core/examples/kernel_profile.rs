//! Where the batched step spends its time: env-steps/s of `BatchSim::step` at N = 1024 on one
//! thread for the benchmark's scenario, and for variants that drop one part of the work
//! (road preview, reference preview, …), next to the store bandwidth of the same buffers.
//! Rates are per second of this thread's CPU time, so a busy machine slows them little;
//! each runs for SECONDS of CPU time.
//!
//! `cargo run --release -p taps-env-core --example kernel_profile [-- SECONDS]`
//! (`KERNEL_PROFILE_ONLY=i` runs variant i alone, `KERNEL_PROFILE_FIELDS=1` with the
//! vector env's field arrays)
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

use std::time::Instant;

/// CPU time of this thread, s (`/proc/thread-self/schedstat`): rates per CPU second do not
/// depend on how busy the machine is. Falls back to wall time where it is not readable.
fn cpu_seconds(wall: &Instant) -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .map_or_else(|| wall.elapsed().as_secs_f64(), |ns| ns as f64 * 1e-9)
}

use taps_env_core::observation::ObsMode;
use taps_env_core::sim::{stat, Plant, StepFields};
use taps_env_core::{AutoReset, BatchSim, Scenario, SimConfig, StepOut};

const N: usize = 1024;

fn rate(cfg: SimConfig, seconds: f64) -> f64 {
    let mut sim = BatchSim::new(cfg, N).unwrap();
    let dim = sim.layout().dim;
    let mut obs = vec![0.0f32; N * dim];
    let mut stats = vec![0.0f64; N * stat::N];
    let mut done = vec![0u8; N];
    let seeds: Vec<u64> = (0..N as u64).collect();
    sim.reset(&seeds, &mut obs).unwrap();
    let actions = vec![0.0f32; N * 4];
    // KERNEL_PROFILE_FIELDS=1 steps as the vector env does, with the per-car field arrays.
    let with_fields = std::env::var("KERNEL_PROFILE_FIELDS").is_ok_and(|v| v == "1");
    let (mut reward, mut terminated, mut truncated) =
        (vec![0.0; N], vec![false; N], vec![false; N]);
    let wall = Instant::now();
    let t0 = cpu_seconds(&wall);
    let mut steps = 0usize;
    while cpu_seconds(&wall) - t0 < seconds {
        steps += 50;
        for _ in 0..50 {
            let fields = with_fields.then(|| StepFields {
                reward: &mut reward,
                terminated: &mut terminated,
                truncated: &mut truncated,
            });
            sim.step_fields(
                &actions,
                StepOut {
                    obs: &mut obs,
                    stats: &mut stats,
                    done: &mut done,
                },
                fields,
            )
            .unwrap();
        }
    }
    (steps * N) as f64 / (cpu_seconds(&wall) - t0)
}

fn store(dim: usize, seconds: f64) -> f64 {
    let mut obs = vec![0.0f32; N * dim];
    let mut stats = vec![0.0f64; N * stat::N];
    let wall = Instant::now();
    let t0 = cpu_seconds(&wall);
    let mut steps = 0usize;
    let mut v = 0.0;
    while cpu_seconds(&wall) - t0 < seconds {
        steps += 50;
        for _ in 0..50 {
            v += 1.0;
            obs.iter_mut().for_each(|o| *o = v as f32);
            stats.iter_mut().for_each(|o| *o = v);
            std::hint::black_box(&obs);
            std::hint::black_box(&stats);
        }
    }
    (steps * N) as f64 / (cpu_seconds(&wall) - t0)
}

fn main() {
    let seconds: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.0);
    let base = SimConfig {
        scenario: Scenario::parse("single-side/zero").unwrap(),
        threads: Some(1),
        autoreset: AutoReset::NextStep,
        ..SimConfig::default()
    };
    let variants: Vec<(&str, SimConfig)> = vec![
        ("full obs, H=20 (the benchmark)", base.clone()),
        (
            "H=0 (no previews)",
            SimConfig {
                preview_steps: 0,
                ..base.clone()
            },
        ),
        (
            "sensor obs, H=20 (no road preview)",
            SimConfig {
                obs_mode: ObsMode::Sensor,
                ..base.clone()
            },
        ),
        (
            "iso-c/zero, full obs, H=20",
            SimConfig {
                scenario: Scenario::parse("iso-c/zero").unwrap(),
                ..base.clone()
            },
        ),
        (
            "nonlinear plant, full obs, H=20",
            SimConfig {
                plant: Plant::parse("nonlinear").unwrap(),
                ..base.clone()
            },
        ),
    ];
    let dim = BatchSim::new(base.clone(), 1).unwrap().layout().dim;
    let bw = store(dim, seconds);
    println!("store of the obs + stats buffers (N = {N}, dim = {dim}): {bw:.3e} rows/s");
    // KERNEL_PROFILE_ONLY=i runs variant i alone (for a profiler).
    let only: Option<usize> = std::env::var("KERNEL_PROFILE_ONLY")
        .ok()
        .and_then(|s| s.parse().ok());
    for (i, (name, cfg)) in variants.into_iter().enumerate() {
        if only.is_some_and(|o| o != i) {
            continue;
        }
        let r = rate(cfg, seconds);
        println!(
            "{name:40} {r:.3e} env-steps/s  ({:.1}% of store)",
            100.0 * r / bw
        );
    }
}
