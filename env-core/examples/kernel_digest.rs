//! One digest of the batched kernel's outputs, to show two builds compute bit-identical
//! results: obs, stats and done bits of every car and step, for roads with a whole and a
//! fractional rear delay, ISO and profile roads, randomized parameters (speed and road
//! scale included), the nonlinear plant, every autoreset mode and runs past the episode
//! end, at a batch size with a SIMD body and a scalar tail.
//!
//! `cargo run --release -p taps-env-core --example kernel_digest`
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

use std::sync::Arc;

use taps_env_core::randomize::{Distribution, Randomization};
use taps_env_core::road::{Profile, Road};
use taps_env_core::sim::{stat, Plant};
use taps_env_core::{AutoReset, BatchSim, Scenario, SimConfig, StepOut, VehicleParams};

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn mix(h: &mut u64, v: u64) {
    *h ^= v;
    *h = h.wrapping_mul(0x0000_0100_0000_01B3);
}

fn run(name: &str, cfg: SimConfig, n: usize, steps: usize) -> u64 {
    let mut sim = BatchSim::new(cfg, n).unwrap();
    let dim = sim.layout().dim;
    let mut obs = vec![0.0f32; n * dim];
    let mut stats = vec![0.0f64; n * stat::N];
    let mut done = vec![0u8; n];
    let seeds: Vec<u64> = (0..n as u64).map(|i| 1000 + i).collect();
    sim.reset(&seeds, &mut obs).unwrap();
    let mut h = 0xCBF2_9CE4_8422_2325u64;
    obs.iter().for_each(|v| mix(&mut h, u64::from(v.to_bits())));
    for k in 0..steps {
        let actions: Vec<f32> = (0..n * 4)
            .map(|i| {
                let r = splitmix(((i as u64) << 32) ^ k as u64);
                2.5 * ((r >> 40) as f32 / (1u64 << 24) as f32) - 1.25
            })
            .collect();
        sim.step(
            &actions,
            StepOut {
                obs: &mut obs,
                stats: &mut stats,
                done: &mut done,
            },
        )
        .unwrap();
        obs.iter().for_each(|v| mix(&mut h, u64::from(v.to_bits())));
        stats.iter().for_each(|v| mix(&mut h, v.to_bits()));
        done.iter().for_each(|v| mix(&mut h, u64::from(*v)));
        sim.terminal_obs()
            .iter()
            .for_each(|v| mix(&mut h, u64::from(v.to_bits())));
    }
    println!("{name:48} {h:016x}");
    h
}

fn main() {
    let base = |scenario: &str| SimConfig {
        scenario: Scenario {
            duration: 3.0,
            ..Scenario::parse(scenario).unwrap()
        },
        threads: Some(1),
        autoreset: AutoReset::NextStep,
        ..SimConfig::default()
    };
    let profile = Profile::parse_csv(
        "-3,0.03,-0.01\n-1.2,0.0,0.02\n0,0.0,0.02\n0.7,0.04,-0.02\n2.5,0.01,0.0\n6,0.05,0.01\n",
        "digest.csv",
    )
    .unwrap();
    let profile_road = |cfg: SimConfig| SimConfig {
        scenario: Scenario {
            road: Road::Profile(Arc::new(profile.clone())),
            ..cfg.scenario
        },
        ..cfg
    };
    let fractional = VehicleParams {
        speed: 1.37,
        ..VehicleParams::default()
    };
    let randomize = Randomization {
        params: vec![
            (
                "m_b".into(),
                Distribution::parse("uniform", 130.0, 190.0, "m_b").unwrap(),
            ),
            (
                "speed".into(),
                Distribution::parse("uniform", 0.8, 1.3, "speed").unwrap(),
            ),
            (
                "road_scale".into(),
                Distribution::parse("uniform", 0.5, 1.5, "road_scale").unwrap(),
            ),
        ],
    };
    let cases: Vec<(&str, SimConfig, usize)> = vec![
        ("single-side/zero next-step", base("single-side/zero"), 700),
        (
            "single-side/zero same-step",
            SimConfig {
                autoreset: AutoReset::SameStep,
                ..base("single-side/zero")
            },
            700,
        ),
        (
            "single-side/step disabled, past the end",
            SimConfig {
                autoreset: AutoReset::Disabled,
                ..base("single-side/step")
            },
            700,
        ),
        (
            "sine/sine fractional delay",
            SimConfig {
                params: fractional,
                ..base("sine/sine")
            },
            700,
        ),
        (
            "sine/zero fractional delay, disabled",
            SimConfig {
                params: fractional,
                autoreset: AutoReset::Disabled,
                ..base("sine/zero")
            },
            700,
        ),
        ("iso-c/sine", base("iso-c/sine"), 700),
        (
            "bump/zero scaled obs, H=5",
            SimConfig {
                scaled: true,
                preview_steps: 5,
                ..base("bump/zero")
            },
            700,
        ),
        ("profile/sine", profile_road(base("flat/sine")), 700),
        (
            "profile/zero disabled, past the end",
            SimConfig {
                autoreset: AutoReset::Disabled,
                ..profile_road(base("flat/zero"))
            },
            700,
        ),
        (
            "single-side/zero randomized (speed, road scale)",
            SimConfig {
                randomize: randomize.clone(),
                ..base("single-side/zero")
            },
            700,
        ),
        (
            "profile randomized (speed, road scale)",
            SimConfig {
                randomize,
                ..profile_road(base("flat/step"))
            },
            700,
        ),
        (
            "single-side/sine nonlinear",
            SimConfig {
                plant: Plant::parse("nonlinear").unwrap(),
                ..base("single-side/sine")
            },
            400,
        ),
        (
            "single-side/zero sensor obs",
            SimConfig {
                obs_mode: taps_env_core::observation::ObsMode::Sensor,
                ..base("single-side/zero")
            },
            400,
        ),
    ];
    let mut all = 0xCBF2_9CE4_8422_2325u64;
    for (name, cfg, steps) in cases {
        mix(&mut all, run(name, cfg, 13, steps));
    }
    println!("{:48} {all:016x}", "all");
}
