#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! Per-car randomization: deterministic per seed, and each car equals a nominal
//! batch built with the parameters it drew.

use taps_env_core::randomize::{Distribution, Randomization};
use taps_env_core::sim::stat;
use taps_env_core::{AutoReset, BatchSim, Scenario, SimConfig, StepOut};

fn randomized() -> Randomization {
    Randomization {
        params: vec![
            ("m_b".into(), Distribution::Uniform { low: 130.0, high: 190.0 }),
            ("k_s".into(), Distribution::Scale { low: 0.8, high: 1.2 }),
            ("speed".into(), Distribution::Uniform { low: 0.8, high: 1.5 }),
        ],
    }
}

fn cfg(rand: Randomization, autoreset: AutoReset) -> SimConfig {
    SimConfig {
        scenario: Scenario {
            duration: 1.0,
            ..Scenario::parse("iso-c/sine").unwrap()
        },
        randomize: rand,
        autoreset,
        ..SimConfig::default()
    }
}

fn action(car: usize, k: usize) -> [f32; 4] {
    let v = ((car * 7919 + k * 104_729) % 1000) as f32 / 500.0 - 1.0;
    [v, -v, 0.5 * v, -0.25 * v]
}

/// Runs `steps` steps and returns (obs rows, stats rows) of every car per step.
fn run(sim: &mut BatchSim, seeds: &[u64], steps: usize) -> Vec<(Vec<f32>, Vec<f64>)> {
    let n = sim.num_cars();
    let dim = sim.layout().dim;
    let mut obs = vec![0.0f32; n * dim];
    let mut stats = vec![0.0; n * stat::N];
    let mut done = vec![0u8; n];
    sim.reset(seeds, &mut obs).unwrap();
    let mut out = Vec::new();
    for k in 0..steps {
        let acts: Vec<f32> = (0..n).flat_map(|c| action(c, k)).collect();
        sim.step(
            &acts,
            StepOut {
                obs: &mut obs,
                stats: &mut stats,
                done: &mut done,
            },
        )
        .unwrap();
        out.push((obs.clone(), stats.clone()));
    }
    out
}

#[test]
fn cars_draw_their_own_parameters_deterministically() {
    let seeds: Vec<u64> = (0..12).map(|i| 500 + i).collect();
    let mut a = BatchSim::new(cfg(randomized(), AutoReset::NextStep), 12).unwrap();
    let mut b = BatchSim::new(cfg(randomized(), AutoReset::NextStep), 12).unwrap();
    let ra = run(&mut a, &seeds, 250);
    let rb = run(&mut b, &seeds, 250);
    for ((oa, sa), (ob, sb)) in ra.iter().zip(&rb) {
        assert!(oa.iter().zip(ob).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert!(sa.iter().zip(sb).all(|(x, y)| x.to_bits() == y.to_bits()));
    }
    let masses: Vec<f64> = (0..12).map(|i| a.car_params(i).unwrap().m_b).collect();
    assert!(masses.iter().all(|m| (130.0..=190.0).contains(m)));
    assert!(masses.windows(2).any(|w| w[0] != w[1]), "cars must differ: {masses:?}");
}

#[test]
fn each_car_equals_a_nominal_car_with_its_drawn_parameters() {
    let seeds: Vec<u64> = (0..9).map(|i| 77 + i).collect();
    let mut batch = BatchSim::new(cfg(randomized(), AutoReset::Disabled), 9).unwrap();
    let got = run(&mut batch, &seeds, 100);
    let dim = batch.layout().dim;
    for (i, &seed) in seeds.iter().enumerate() {
        let params = batch.car_params(i).unwrap();
        let mut single = BatchSim::new(
            SimConfig {
                params,
                ..cfg(Randomization::default(), AutoReset::Disabled)
            },
            1,
        )
        .unwrap();
        let mut obs = vec![0.0f32; dim];
        let mut stats = vec![0.0; stat::N];
        let mut done = vec![0u8; 1];
        single.reset(&[seed], &mut obs).unwrap();
        for (k, (bo, bs)) in got.iter().enumerate() {
            single
                .step(
                    &action(i, k),
                    StepOut {
                        obs: &mut obs,
                        stats: &mut stats,
                        done: &mut done,
                    },
                )
                .unwrap();
            let row = &bo[i * dim..(i + 1) * dim];
            assert!(
                row.iter().zip(&obs).all(|(x, y)| x.to_bits() == y.to_bits()),
                "car {i} step {k}: obs differ"
            );
            let srow = &bs[i * stat::N..(i + 1) * stat::N];
            assert!(srow.iter().zip(&stats).all(|(x, y)| x.to_bits() == y.to_bits()));
        }
    }
}

#[test]
fn randomized_batch_is_thread_count_independent() {
    let seeds: Vec<u64> = (0..300).collect();
    let mut one = BatchSim::new(
        SimConfig {
            threads: Some(1),
            ..cfg(randomized(), AutoReset::NextStep)
        },
        300,
    )
    .unwrap();
    let mut two = BatchSim::new(
        SimConfig {
            threads: Some(2),
            ..cfg(randomized(), AutoReset::NextStep)
        },
        300,
    )
    .unwrap();
    let a = run(&mut one, &seeds, 120);
    let b = run(&mut two, &seeds, 120);
    assert!(a == b);
}

#[test]
fn invalid_ranges_are_rejected_at_construction() {
    let bad = Randomization {
        params: vec![("m_b".into(), Distribution::Uniform { low: -5.0, high: 100.0 })],
    };
    assert!(BatchSim::new(cfg(bad, AutoReset::Disabled), 2).is_err());
}
