#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! Per-car randomization: deterministic per seed, and each car equals a nominal
//! batch built with the parameters it drew.

use taps_env_core::randomize::{Distribution, Randomization};
use taps_env_core::sim::stat;
use taps_env_core::{AutoReset, BatchSim, Scenario, SimConfig, StepOut};

fn randomized() -> Randomization {
    Randomization {
        params: vec![
            (
                "m_b".into(),
                Distribution::Uniform {
                    low: 130.0,
                    high: 190.0,
                },
            ),
            (
                "k_s".into(),
                Distribution::Scale {
                    low: 0.8,
                    high: 1.2,
                },
            ),
            (
                "speed".into(),
                Distribution::Uniform {
                    low: 0.8,
                    high: 1.5,
                },
            ),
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
    assert!(
        masses.windows(2).any(|w| w[0] != w[1]),
        "cars must differ: {masses:?}"
    );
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
                row.iter()
                    .zip(&obs)
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "car {i} step {k}: obs differ"
            );
            let srow = &bs[i * stat::N..(i + 1) * stat::N];
            assert!(srow
                .iter()
                .zip(&stats)
                .all(|(x, y)| x.to_bits() == y.to_bits()));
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
        params: vec![(
            "m_b".into(),
            Distribution::Uniform {
                low: -5.0,
                high: 100.0,
            },
        )],
    };
    assert!(BatchSim::new(cfg(bad, AutoReset::Disabled), 2).is_err());
}

mod nonlinear_batch {
    use super::*;
    use taps_env_core::sim::Plant;

    fn plant_cfg(plant: Plant, scenario: &str, amplitude: f64) -> SimConfig {
        let mut scenario = Scenario::parse(scenario).unwrap();
        scenario.duration = 3.0;
        if let taps_env_core::Road::SingleSide { amplitude: a, .. } = &mut scenario.road {
            *a = amplitude;
        }
        SimConfig {
            scenario,
            plant,
            ..SimConfig::default()
        }
    }

    #[test]
    fn nonlinear_batch_tracks_the_linear_one_at_small_amplitude() {
        let nl = Plant::Nonlinear(Default::default());
        let mut a = BatchSim::new(plant_cfg(Plant::Linear, "single-side/zero", 0.001), 3).unwrap();
        let mut b = BatchSim::new(plant_cfg(nl, "single-side/zero", 0.001), 3).unwrap();
        let steps = 300;
        let mut obs_a = vec![0.0f32; 3 * a.layout().dim];
        let mut obs_b = obs_a.clone();
        let (mut sa, mut sb) = (vec![0.0; 3 * stat::N], vec![0.0; 3 * stat::N]);
        let (mut da, mut db) = (vec![0u8; 3], vec![0u8; 3]);
        a.reset(&[1, 2, 3], &mut obs_a).unwrap();
        b.reset(&[1, 2, 3], &mut obs_b).unwrap();
        let mut peak = 0.0f64;
        let mut worst = 0.0f64;
        for k in 0..steps {
            let acts: Vec<f32> = (0..3)
                .flat_map(|c| action(c, k).map(|v| v * 0.008))
                .collect();
            a.step(
                &acts,
                StepOut {
                    obs: &mut obs_a,
                    stats: &mut sa,
                    done: &mut da,
                },
            )
            .unwrap();
            b.step(
                &acts,
                StepOut {
                    obs: &mut obs_b,
                    stats: &mut sb,
                    done: &mut db,
                },
            )
            .unwrap();
            for c in 0..3 {
                let (xa, xb) = (a.state(c).unwrap(), b.state(c).unwrap());
                for i in [0usize, 2, 4] {
                    peak = peak.max(xa[i].abs());
                    worst = worst.max((xa[i] - xb[i]).abs());
                }
            }
        }
        assert!(peak > 1e-4, "the test must excite the car: peak {peak}");
        assert!(
            worst <= 0.02 * peak,
            "nonlinear vs linear attitude: {worst:e} against peak {peak:e}"
        );
    }

    #[test]
    fn actuator_delay_is_randomized_on_the_nonlinear_plant_only() {
        let delay = Randomization {
            params: vec![(
                "actuator_delay".into(),
                Distribution::Uniform {
                    low: 0.0,
                    high: 0.05,
                },
            )],
        };
        let nl = Plant::Nonlinear(Default::default());
        let mut cfg = plant_cfg(nl, "single-side/zero", 0.05);
        cfg.randomize = delay.clone();
        let mut sim = BatchSim::new(cfg.clone(), 4).unwrap();
        let a = run(&mut sim, &[1, 2, 3, 4], 100);
        let mut again = BatchSim::new(cfg.clone(), 4).unwrap();
        assert!(a == run(&mut again, &[1, 2, 3, 4], 100));
        let linear = SimConfig {
            plant: Plant::Linear,
            ..cfg.clone()
        };
        assert!(BatchSim::new(linear, 1).is_err());
        cfg.randomize.params[0].1 = Distribution::Uniform {
            low: 0.0,
            high: 0.5,
        };
        let err = BatchSim::new(cfg, 1).unwrap_err().to_string();
        assert!(err.contains("0.2"), "{err}");
    }

    #[test]
    fn nonlinear_batch_reports_lift_off_and_is_deterministic() {
        let nl = Plant::Nonlinear(Default::default());
        let mut cfg = plant_cfg(nl, "bump/zero", 0.0);
        if let taps_env_core::Road::Bump { height, length, .. } = &mut cfg.scenario.road {
            *height = 0.15;
            *length = 0.3;
        }
        cfg.params.speed = 3.0;
        let run_once = || {
            let mut sim = BatchSim::new(cfg.clone(), 2).unwrap();
            run(&mut sim, &[4, 5], 200)
        };
        let (r1, r2) = (run_once(), run_once());
        assert!(r1 == r2);
        let lifted: f64 = r1.iter().map(|(_, s)| s[stat::LIFT_OFF]).sum();
        assert!(lifted > 0.0, "a 0.15 m bump at 3 m/s must lift a wheel");
    }
}

#[test]
fn road_scale_multiplies_each_cars_road_by_its_draw() {
    let scaled = Randomization {
        params: vec![(
            "road_scale".into(),
            Distribution::Uniform {
                low: 0.5,
                high: 2.0,
            },
        )],
    };
    let seeds: Vec<u64> = (0..5).map(|i| 40 + i).collect();
    let mut a = BatchSim::new(cfg(Randomization::default(), AutoReset::Disabled), 5).unwrap();
    let mut b = BatchSim::new(cfg(scaled, AutoReset::Disabled), 5).unwrap();
    let (ra, rb) = (run(&mut a, &seeds, 80), run(&mut b, &seeds, 80));
    let mut factors = Vec::new();
    for car in 0..5 {
        let mut ratio = None;
        for ((_, sa), (_, sb)) in ra.iter().zip(&rb) {
            let (wa, wb) = (
                sa[car * stat::N + stat::ROAD],
                sb[car * stat::N + stat::ROAD],
            );
            if wa.abs() > 1e-6 {
                let r = wb / wa;
                let r0 = *ratio.get_or_insert(r);
                assert!(
                    (r - r0).abs() < 1e-12,
                    "car {car}: the factor must be constant"
                );
            }
        }
        let r = ratio.expect("the road must rise");
        assert!((0.5..=2.0).contains(&r));
        factors.push(r);
    }
    assert!(factors.windows(2).any(|w| w[0] != w[1]));
    let bad = Randomization {
        params: vec![(
            "road_scale".into(),
            Distribution::Uniform {
                low: -1.0,
                high: 2.0,
            },
        )],
    };
    assert!(BatchSim::new(cfg(bad, AutoReset::Disabled), 1).is_err());
}
