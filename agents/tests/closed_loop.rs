#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

//! Closed loop in the env's own simulator (FOH road, actuator saturation):
//! the mean per-step cost −mean(reward) of LQR and MPC against passive.

use taps_agents::{act_batch, Agent, Lqr, LqrMode, Mpc, MpcOptions, MpcStats, Passive};
use taps_env_core::model::NU;
use taps_env_core::sim::{stat, StepOut};
use taps_env_core::{BatchSim, Scenario, SimConfig, VehicleParams};

fn config(scenario: &str) -> SimConfig {
    SimConfig {
        scenario: Scenario::parse(scenario).unwrap(),
        ..SimConfig::default()
    }
}

/// Runs one episode of every car; returns the mean cost per step over cars and steps,
/// and the plant's speed-saturation count.
fn episode_cost<A: Agent>(cfg: &SimConfig, agents: &mut [A], seeds: &[u64]) -> (f64, f64) {
    let n = agents.len();
    let mut sim = BatchSim::new(cfg.clone(), n).unwrap();
    let dim = sim.layout().dim;
    let mut obs = vec![0.0f32; n * dim];
    sim.reset(seeds, &mut obs).unwrap();
    let mut actions = vec![0.0f32; n * NU];
    let mut stats = vec![0.0; n * stat::N];
    let mut done = vec![0u8; n];
    let steps = sim.episode_steps();
    let mut total = 0.0;
    let mut sat = 0.0;
    for _ in 0..steps {
        act_batch(agents, &obs, &mut actions).unwrap();
        sim.step(
            &actions,
            StepOut {
                obs: &mut obs,
                stats: &mut stats,
                done: &mut done,
            },
        )
        .unwrap();
        for i in 0..n {
            total -= stats[i * stat::N + stat::REWARD];
            sat += stats[i * stat::N + stat::SAT_SPEED];
        }
    }
    assert!(done
        .iter()
        .all(|d| d & taps_env_core::sim::done::TRUNCATED != 0));
    (total / (n * steps) as f64, sat)
}

struct Costs {
    passive: f64,
    lqr: f64,
    lqr_preview: f64,
    mpc: f64,
    mpc_stats: MpcStats,
}

fn costs(scenario: &str) -> Costs {
    let cfg = config(scenario);
    let seeds = [0u64, 1];
    let n = seeds.len();
    let mut passive = vec![Passive::from_config(&cfg).unwrap(); n];
    let mut lqr = vec![Lqr::from_config(&cfg, LqrMode::Frozen).unwrap(); n];
    let mut lqr_p = vec![
        Lqr::from_config(
            &cfg,
            LqrMode::Preview {
                steps: cfg.preview_steps
            }
        )
        .unwrap();
        n
    ];
    let mut mpc = Mpc::from_config(&cfg, 20, MpcOptions::default())
        .unwrap()
        .replicas(n)
        .unwrap();
    let c = Costs {
        passive: episode_cost(&cfg, &mut passive, &seeds).0,
        lqr: episode_cost(&cfg, &mut lqr, &seeds).0,
        lqr_preview: episode_cost(&cfg, &mut lqr_p, &seeds).0,
        mpc: episode_cost(&cfg, &mut mpc, &seeds).0,
        mpc_stats: mpc.iter().fold(MpcStats::default(), |mut acc, m| {
            let s = m.stats();
            acc.steps += s.steps;
            acc.unconstrained += s.unconstrained;
            acc.solved += s.solved;
            acc.fallbacks += s.fallbacks;
            acc.iterations += s.iterations;
            acc
        }),
    };
    println!(
        "{scenario:>18}: passive {:.6e}  lqr(frozen) {:.6e}  lqr(preview) {:.6e}  mpc(N=20) {:.6e}  mpc {:?}",
        c.passive, c.lqr, c.lqr_preview, c.mpc, c.mpc_stats
    );
    c
}

#[test]
fn lqr_and_mpc_beat_passive_on_single_side() {
    let c = costs("single-side/zero");
    assert!(c.lqr < c.passive, "LQR {} vs passive {}", c.lqr, c.passive);
    assert!(c.lqr_preview < c.passive);
    assert!(c.mpc < c.passive, "MPC {} vs passive {}", c.mpc, c.passive);
    assert_eq!(c.mpc_stats.fallbacks, 0);
}

#[test]
fn lqr_and_mpc_beat_passive_on_sine() {
    let c = costs("sine/zero");
    assert!(c.lqr < c.passive, "LQR {} vs passive {}", c.lqr, c.passive);
    assert!(c.lqr_preview < c.passive);
    assert!(c.mpc < c.passive, "MPC {} vs passive {}", c.mpc, c.passive);
    assert_eq!(c.mpc_stats.fallbacks, 0);
}

#[test]
fn lqr_and_mpc_beat_passive_on_flat_step_and_iso_c() {
    for scenario in ["flat/step", "iso-c/zero"] {
        let c = costs(scenario);
        assert!(
            c.lqr < c.passive,
            "{scenario}: LQR {} vs passive {}",
            c.lqr,
            c.passive
        );
        assert!(
            c.mpc < c.passive,
            "{scenario}: MPC {} vs passive {}",
            c.mpc,
            c.passive
        );
    }
}

#[test]
fn speed_constrained_mpc_keeps_the_vehicle_actuators_within_their_speed_limit() {
    // The vehicle preset limits the actuator speed to 0.3 m/s; on the sine road
    // LQR and the box-only MPC run into it, the speed-constrained MPC does not.
    let cfg = SimConfig {
        scenario: Scenario::parse("sine/zero").unwrap(),
        params: VehicleParams::vehicle(),
        ..SimConfig::default()
    };
    let seeds = [0u64];
    let (c_lqr, sat_lqr) = episode_cost(
        &cfg,
        &mut [Lqr::from_config(&cfg, LqrMode::Frozen).unwrap()],
        &seeds,
    );
    let (c_box, sat_box) = episode_cost(
        &cfg,
        &mut [Mpc::from_config(&cfg, 20, MpcOptions::default()).unwrap()],
        &seeds,
    );
    let opts = MpcOptions {
        speed_constraints: true,
        travel_state_constraints: true,
        ..MpcOptions::default()
    };
    let mut mpc = [Mpc::from_config(&cfg, 20, opts).unwrap()];
    let (c_speed, sat_speed) = episode_cost(&cfg, &mut mpc, &seeds);
    println!(
        "vehicle sine/zero: lqr {c_lqr:.6e} (speed sat {sat_lqr}), mpc box {c_box:.6e} (sat {sat_box}), \
         mpc speed {c_speed:.6e} (sat {sat_speed}) {:?}",
        mpc[0].stats()
    );
    assert!(
        sat_lqr > 0.0 && sat_box > 0.0,
        "the test needs the limit to bind"
    );
    assert_eq!(sat_speed, 0.0);
    let s = mpc[0].stats();
    assert_eq!(
        (s.fallbacks, s.relaxed, s.clarabel_fallbacks),
        (0, 0, 0),
        "{s:?}"
    );
    assert!(s.solved > 0, "the active-set solver should have run: {s:?}");
    assert!(c_speed < c_box, "{c_speed} vs {c_box}");
}
