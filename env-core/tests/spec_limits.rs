//! The SimSpec, the memory checks and the streamed reference: no configuration
//! aborts the process, and an episode of any length runs in constant memory.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use serde_json::json;
use taps_env_core::model::{NU, NX, NY};
use taps_env_core::sim::{stat, REFERENCE_TABLE_ROWS};
use taps_env_core::{BatchSim, EnvError, Reference, SimSpec, StepOut};

fn build(v: serde_json::Value) -> taps_env_core::Result<BatchSim> {
    let (cfg, n) = SimSpec::from_value(&v)?.build()?;
    BatchSim::new(cfg, n)
}

struct Buffers {
    obs: Vec<f32>,
    stats: Vec<f64>,
    done: Vec<u8>,
}

impl Buffers {
    fn new(sim: &BatchSim) -> Self {
        let n = sim.num_cars();
        Self {
            obs: vec![0.0; n * sim.layout().dim],
            stats: vec![0.0; n * stat::N],
            done: vec![0; n],
        }
    }

    fn step(&mut self, sim: &mut BatchSim, a: &[f64]) -> taps_env_core::Result<()> {
        sim.step(
            a,
            StepOut {
                obs: &mut self.obs,
                stats: &mut self.stats,
                done: &mut self.done,
            },
        )
    }
}

#[test]
fn a_billion_second_episode_builds_and_steps() {
    // Used to abort: the reference was tabulated for all 1e11 steps (4.8 TB).
    let mut sim = build(json!({"scenario": "iso-c/zero", "duration": 1e9})).unwrap();
    assert_eq!(sim.episode_steps(), 100_000_000_000);
    let mut b = Buffers::new(&sim);
    sim.reset(&[3], &mut b.obs).unwrap();
    for _ in 0..10 {
        b.step(&mut sim, &[0.1; NU]).unwrap();
    }
    assert!(b.obs.iter().all(|v| v.is_finite()));
    assert_eq!(b.done[0], 0);
}

#[test]
fn too_many_cars_is_a_config_error_with_the_estimate_and_the_limit() {
    let e = build(json!({"scenario": "iso-c/zero", "num_envs": 10_000_000})).unwrap_err();
    let EnvError::MemoryLimit {
        estimate, limit, ..
    } = &e
    else {
        panic!("{e:?}")
    };
    assert_eq!(*limit, 16 << 30);
    // Each car holds at least its observation rows (232 f32, three times) and a 256-sample road ring.
    assert!(*estimate > 10_000_000 * (3 * 232 * 4 + 256 * 24), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("GiB") && msg.contains("memory_limit"), "{msg}");
    // A lower limit rejects a batch it used to accept.
    let small = build(json!({"num_envs": 64, "memory_limit": 1e-4})).unwrap_err();
    assert!(matches!(small, EnvError::MemoryLimit { .. }), "{small}");
    assert!(build(json!({"num_envs": 64})).is_ok());
}

#[test]
fn a_crawling_car_or_a_tiny_dt_is_a_named_error() {
    // 1.3 m wheelbase at 1e-9 m/s: a rear delay of 1e11 samples.
    let e = build(json!({"params": {"speed": 1e-9}})).unwrap_err();
    assert!(
        matches!(&e, EnvError::InvalidParameter { field, .. } if field == "params.speed"),
        "{e}"
    );
    let e = build(json!({"plant": "nonlinear", "dt": 1e-9,
                         "plant_options": {"actuator_delay": 0.2}}))
    .unwrap_err();
    assert!(matches!(&e, EnvError::InvalidParameter { .. }), "{e}");
    let e = build(json!({"plant": "nonlinear", "plant_options": {"substeps": 1_000_000_000_u64}}))
        .unwrap_err();
    assert!(
        matches!(&e, EnvError::InvalidParameter { field, .. } if field == "substeps"),
        "{e}"
    );
}

/// The reference preview past the table equals the closed form, row by row.
#[test]
fn the_reference_is_streamed_past_its_table() {
    let mut sim = build(json!({
        "scenario": "flat/step+sine", "duration": 1e6, "preview_steps": 5
    }))
    .unwrap();
    let reference = sim.config().scenario.reference.clone();
    let dt = sim.config().dt;
    let mut b = Buffers::new(&sim);
    sim.reset(&[0], &mut b.obs).unwrap();
    let at = NX;
    let check = |k: usize, obs: &[f32]| {
        for i in 0..=5 {
            let want = reference.at(k + i, dt);
            for j in 0..NY {
                assert_eq!(
                    obs[at + i * NY + j],
                    want[j] as f32,
                    "k {k} row {i} col {j}"
                );
            }
        }
    };
    check(0, &b.obs);
    for k in 1..=REFERENCE_TABLE_ROWS + 40 {
        b.step(&mut sim, &[0.0; NU]).unwrap();
        if k % 9973 == 0 || k + 8 >= REFERENCE_TABLE_ROWS {
            check(k, &b.obs);
            let y_ref = &b.stats[stat::REFERENCE..stat::REFERENCE + NY];
            assert_eq!(y_ref, &reference.at(k, dt)[..], "k {k}");
        }
    }
    assert!(matches!(reference, Reference::Combined(_)));
}

/// Within the table and after it, a short episode holds its last row past the end.
#[test]
fn the_preview_holds_the_last_row_after_the_episode() {
    let mut sim =
        build(json!({"scenario": "flat/sine", "duration": 0.05, "preview_steps": 10})).unwrap();
    let mut b = Buffers::new(&sim);
    sim.reset(&[0], &mut b.obs).unwrap();
    let reference = sim.config().scenario.reference.clone();
    // 5 steps + 10 preview + 2 rows: the last row is step 16, held after it.
    let last: Vec<f32> = reference.at(16, 0.01).iter().map(|v| *v as f32).collect();
    for _ in 0..8 {
        b.step(&mut sim, &[0.0; NU]).unwrap();
    }
    for i in 8..=10 {
        let row = &b.obs[NX + i * NY..NX + (i + 1) * NY];
        assert_eq!(row, &last[..], "preview row {i}");
    }
    assert_ne!(reference.at(16, 0.01), reference.at(18, 0.01));
}

fn nonlinear_spec(case: usize, amplitude: f64, delay: f64, scale: f64) -> serde_json::Value {
    let scenarios = ["sine/step", "bump/zero", "iso-e/sine", "single-side/zero"];
    let scenario = scenarios[case % scenarios.len()];
    let road_options = match scenario {
        "sine/step" | "single-side/zero" => json!({"amplitude": amplitude, "wavelength": 0.75}),
        "bump/zero" => json!({"height": amplitude * 4.0, "length": 0.3, "position": 0.5}),
        _ => json!({}),
    };
    json!({
        "scenario": scenario, "num_envs": 3, "duration": 2.0, "plant": "nonlinear",
        "road_options": road_options,
        "plant_options": {"actuator_delay": delay, "imu_noise": [0.01, 0.1, 1.0]},
        "randomize": {"m_b": ["scale", scale, scale], "k_s": ["scale", 2.0 - scale, 2.0 - scale],
                      "actuator_delay": ["uniform", 0.0, 0.2]},
        "obs_mode": if case % 2 == 0 { "full" } else { "sensor" },
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Large actions, lift-off (a road higher than the static tyre deflection), end stops
    /// and randomized parameters at the edges of their ranges: every step gives finite
    /// states, observations and rewards, or a named error; never a NaN.
    #[test]
    fn the_nonlinear_plant_stays_finite_or_says_why(
        case in 0usize..4,
        amplitude in prop::sample::select(vec![0.0, 0.05, 0.15, 0.4]),
        delay in prop::sample::select(vec![0.0, 0.05, 0.2]),
        scale in prop::sample::select(vec![0.5, 1.0, 1.5]),
        actions in prop::collection::vec(
            prop_oneof![4 => -1.0f64..1.0, 1 => prop::sample::select(vec![-1e9, 1e9, 5.0, -5.0])],
            3 * NU * 40,
        ),
        seed in any::<u64>(),
    ) {
        let mut sim = match build(nonlinear_spec(case, amplitude, delay, scale)) {
            Ok(sim) => sim,
            Err(e) => {
                prop_assert!(matches!(e, EnvError::InvalidParameter { .. }), "{e}");
                return Ok(());
            }
        };
        let mut b = Buffers::new(&sim);
        sim.reset(&[seed, seed ^ 1, seed ^ 2], &mut b.obs).unwrap();
        let mut lifted = 0.0;
        for _ in 0..5 {
            for (k, a) in actions.chunks(3 * NU).enumerate() {
                match b.step(&mut sim, a) {
                    Ok(()) => {}
                    Err(e @ EnvError::Numerical { .. }) => {
                        prop_assert!(e.to_string().contains("nonlinear"), "{e}");
                        return Ok(());
                    }
                    Err(e) => prop_assert!(false, "step {k}: {e}"),
                }
                prop_assert!(b.obs.iter().all(|v| v.is_finite()), "obs at step {k}");
                prop_assert!(b.stats.iter().all(|v| v.is_finite()), "stats at step {k}");
                for i in 0..3 {
                    prop_assert!(sim.state(i).unwrap().iter().all(|v| v.is_finite()));
                    lifted += b.stats[i * stat::N + stat::LIFT_OFF];
                }
            }
        }
        prop_assert!(lifted >= 0.0);
    }
}
