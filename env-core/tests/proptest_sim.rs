//! Property test: no finite action sequence drives the simulator to a non-finite
//! state, observation or statistics row.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use taps_env_core::model::NU;
use taps_env_core::sim::stat;
use taps_env_core::{BatchSim, Scenario, SimConfig, StepOut};

const STEPS: usize = 200;

/// Any finite f32: mostly in -1e6..1e6, sometimes an edge value or any finite magnitude.
fn finite_action() -> impl Strategy<Value = f32> {
    prop_oneof![
        6 => -1e6f32..1e6f32,
        1 => prop::sample::select(vec![
            0.0f32, -0.0, 1.0, -1.0, 1e6, -1e6, f32::MAX, f32::MIN, f32::MIN_POSITIVE,
            f32::EPSILON,
        ]),
        1 => prop::num::f32::NORMAL | prop::num::f32::SUBNORMAL | prop::num::f32::ZERO,
    ]
}

fn run(scenario: &str, seed: u64, actions: &[f32]) -> Result<(), TestCaseError> {
    let cfg = SimConfig {
        scenario: Scenario::parse(scenario).unwrap(),
        ..SimConfig::default()
    };
    let mut sim = BatchSim::new(cfg, 1).unwrap();
    let dim = sim.layout().dim;
    let mut obs = vec![0.0f32; dim];
    let mut stats = vec![0.0f64; stat::N];
    let mut done = vec![0u8; 1];
    sim.reset(&[seed], &mut obs).unwrap();
    for (k, a) in actions.chunks(NU).enumerate() {
        let r = sim.step(
            a,
            StepOut {
                obs: &mut obs,
                stats: &mut stats,
                done: &mut done,
            },
        );
        prop_assert!(r.is_ok(), "{scenario}, step {k}: {r:?}");
        let x = sim.state(0).unwrap();
        prop_assert!(
            x.iter().all(|v| v.is_finite()),
            "{scenario}, step {k}: state {x:?}"
        );
        prop_assert!(
            obs.iter().all(|v| v.is_finite()),
            "{scenario}, step {k}: obs"
        );
        prop_assert!(
            stats.iter().all(|v| v.is_finite()),
            "{scenario}, step {k}: stats {stats:?}"
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn finite_actions_keep_everything_finite(
        actions in prop::collection::vec(finite_action(), STEPS * NU),
        seed in any::<u64>(),
    ) {
        for scenario in ["flat/zero", "iso-c/zero"] {
            run(scenario, seed, &actions)?;
        }
    }
}
