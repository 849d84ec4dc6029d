#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use taps_agents::{
    act_batch, Agent, AgentError, Lqr, LqrMode, Mpc, MpcOptions, MpcStatus, Passive,
};
use taps_env_core::model::NU;
use taps_env_core::sim::StepOut;
use taps_env_core::{BatchSim, Scenario, SimConfig, VehicleParams};

fn config(scenario: &str) -> SimConfig {
    SimConfig {
        scenario: Scenario::parse(scenario).unwrap(),
        ..SimConfig::default()
    }
}

/// Observations of `n` cars over `steps` steps of a scenario under passive actions
/// plus a per-car offset, so rows differ.
fn observation_rows(cfg: &SimConfig, n: usize, steps: usize) -> Vec<Vec<f32>> {
    let mut sim = BatchSim::new(cfg.clone(), n).unwrap();
    let dim = sim.layout().dim;
    let mut obs = vec![0.0f32; n * dim];
    let seeds: Vec<u64> = (0..n as u64).collect();
    sim.reset(&seeds, &mut obs).unwrap();
    let mut stats = vec![0.0; n * taps_env_core::sim::stat::N];
    let mut done = vec![0u8; n];
    let mut out = vec![obs.clone()];
    let mut st = 1u64;
    for _ in 0..steps {
        let actions: Vec<f32> = (0..n * NU)
            .map(|_| (0.5 * common::rand_pm1(&mut st)) as f32)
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
        out.push(obs.clone());
    }
    out
}

#[test]
fn lqr_batch_is_bitwise_equal_to_per_row() {
    let cfg = config("single-side/step");
    let n = 13;
    for mode in [LqrMode::Frozen, LqrMode::Preview { steps: 20 }] {
        let proto = Lqr::from_config(&cfg, mode).unwrap();
        let mut agents = vec![proto.clone(); n];
        let mut single = proto.clone();
        let mut nonzero = false;
        for obs in observation_rows(&cfg, n, 30).iter().step_by(7) {
            let dim = proto.obs_dim();
            let mut batch = vec![0.0f32; n * NU];
            act_batch(&mut agents, obs, &mut batch).unwrap();
            let mut shared = vec![0.0f32; n * NU];
            proto.action_rows(obs, &mut shared).unwrap();
            for i in 0..n {
                let mut a = [0.0f32; NU];
                single.act(&obs[i * dim..(i + 1) * dim], &mut a).unwrap();
                for j in 0..NU {
                    assert_eq!(batch[i * NU + j].to_bits(), a[j].to_bits());
                    assert_eq!(shared[i * NU + j].to_bits(), a[j].to_bits());
                }
            }
            nonzero |= batch.iter().any(|v| *v != 0.0);
        }
        assert!(nonzero, "the rows should give nonzero actions");
    }
}

#[test]
fn mpc_batch_matches_serial_instances() {
    // flat/step: the 1 s step makes some rows bind the box (solver) and others not.
    let cfg = SimConfig {
        scenario: Scenario::parse("flat/step").unwrap(),
        params: VehicleParams::vehicle(),
        ..SimConfig::default()
    };
    let opts = MpcOptions {
        speed_constraints: true,
        travel_state_constraints: true,
        ..MpcOptions::default()
    };
    let n = 6;
    let proto = Mpc::from_config(&cfg, 20, opts).unwrap();
    let mut batch_agents = proto.replicas(n).unwrap();
    let mut serial_agents: Vec<Mpc> = (0..n)
        .map(|_| Mpc::from_config(&cfg, 20, opts).unwrap())
        .collect();
    let dim = proto.obs_dim();
    let rows = observation_rows(&cfg, n, 115);
    let mut solved = 0;
    for obs in rows.iter().skip(90) {
        let mut batch = vec![0.0f32; n * NU];
        act_batch(&mut batch_agents, obs, &mut batch).unwrap();
        for i in 0..n {
            let mut a = [0.0f32; NU];
            serial_agents[i]
                .act(&obs[i * dim..(i + 1) * dim], &mut a)
                .unwrap();
            for j in 0..NU {
                let d = (f64::from(batch[i * NU + j]) - f64::from(a[j])).abs();
                assert!(
                    d <= 1e-9,
                    "row {i} actuator {j}: {} vs {}",
                    batch[i * NU + j],
                    a[j]
                );
            }
            if serial_agents[i].last_step().map(|s| s.status) == Some(MpcStatus::Solved) {
                solved += 1;
            }
        }
    }
    assert!(solved > 0, "the test should exercise the QP solver");
    for (b, s) in batch_agents.iter().zip(&serial_agents) {
        assert_eq!(b.stats(), s.stats());
    }
}

#[test]
fn boxed_agents_batch_and_shape_errors() {
    let cfg = config("sine/zero");
    let mut agents: Vec<Box<dyn Agent>> = vec![
        Box::new(Passive::from_config(&cfg).unwrap()),
        Box::new(Lqr::from_config(&cfg, LqrMode::Frozen).unwrap()),
        Box::new(Mpc::from_config(&cfg, 20, MpcOptions::default()).unwrap()),
    ];
    let obs_rows = observation_rows(&cfg, 3, 50);
    let obs = obs_rows.last().unwrap();
    let mut actions = vec![1.0f32; 3 * NU];
    act_batch(&mut agents, obs, &mut actions).unwrap();
    assert!(actions[..NU].iter().all(|a| *a == 0.0));
    assert!(actions[NU..].iter().any(|a| *a != 0.0));
    let mut short = vec![0.0f32; 2 * NU];
    assert!(matches!(
        act_batch(&mut agents, obs, &mut short),
        Err(AgentError::Shape {
            field: "actions",
            ..
        })
    ));
    assert!(matches!(
        act_batch(&mut agents, &obs[1..], &mut actions),
        Err(AgentError::Shape { field: "obs", .. })
    ));
}
