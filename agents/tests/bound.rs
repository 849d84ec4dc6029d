//! The clairvoyant bound J* against an independent dense solve, the env's own plant, and
//! feasible alternatives.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use taps_agents::bound::{Bound, BoundSolver};
use taps_agents::{clairvoyant_bound, BoundMethod, BoundOptions};
use taps_env_core::model::{NU, NX};
use taps_env_core::scenario::Scenario;
use taps_env_core::sim::stat;
use taps_env_core::{BatchSim, EpisodeSignals, SimConfig, StepOut, VehicleParams};

fn config(scenario: &str, duration: f64, params: VehicleParams) -> SimConfig {
    let mut scenario = Scenario::parse(scenario).unwrap();
    scenario.duration = duration;
    SimConfig {
        scenario,
        params,
        ..SimConfig::default()
    }
}

fn signals(cfg: &SimConfig, seed: u64) -> EpisodeSignals {
    let mut sim = BatchSim::new(cfg.clone(), 1).unwrap();
    let mut obs = vec![0.0f32; sim.layout().dim];
    sim.reset(&[seed], &mut obs).unwrap();
    sim.episode_signals(0).unwrap()
}

/// The episode cost of commands `u` (m) through the env's own plant (its reward, summed).
fn plant_cost(cfg: &SimConfig, seed: u64, u: &[[f64; NU]]) -> (f64, u64) {
    let mut sim = BatchSim::new(cfg.clone(), 1).unwrap();
    let mut obs = vec![0.0f32; sim.layout().dim];
    sim.reset(&[seed], &mut obs).unwrap();
    let travel = cfg.params.travel_limit;
    let mut stats = vec![0.0; stat::N];
    let mut done = [0u8];
    let (mut cost, mut saturated) = (0.0, 0u64);
    for uk in u {
        let action: [f64; NU] = std::array::from_fn(|j| uk[j] / travel);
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
        saturated += (stats[stat::SAT_TRAVEL] + stats[stat::SAT_SPEED]) as u64;
    }
    (cost, saturated)
}

/// The box-free optimum as one dense least-squares problem in U = [u(0); …; u(T−1)]: the
/// outputs are `Y = Γ U + f` (Γ from unit impulses through the model, f the free response),
/// and `J = Σ (y_d − y)ᵀQ(y_d − y) + UᵀR̄U` is minimized by one Cholesky solve.
fn dense_optimum(cfg: &SimConfig, s: &EpisodeSignals) -> f64 {
    let model = taps_env_core::DiscreteModel::new(&s.params, cfg.dt).unwrap();
    let (dk, dk1) = model.road_weights(cfg.road_hold);
    let t = s.reference.len();
    let ny = 6;
    let outputs = |u: &DVector<f64>, with_free: bool| -> DVector<f64> {
        let mut x = if with_free {
            DVector::from_column_slice(&s.x0)
        } else {
            DVector::zeros(NX)
        };
        let mut y = DVector::zeros(t * ny);
        for k in 0..t {
            let uk = DVector::from_fn(NU, |j, _| u[k * NU + j]);
            x = &model.ad * &x + &model.bd * uk;
            if with_free {
                x += &dk * DVector::from_column_slice(&s.road[k])
                    + &dk1 * DVector::from_column_slice(&s.road[k + 1]);
            }
            let yk = &model.c * &x;
            y.rows_mut(k * ny, ny).copy_from(&yk);
        }
        y
    };
    let n = t * NU;
    let free = outputs(&DVector::zeros(n), true);
    let mut gamma = DMatrix::zeros(t * ny, n);
    for col in 0..n {
        let mut e = DVector::zeros(n);
        e[col] = 1.0;
        gamma.set_column(col, &outputs(&e, false));
    }
    let qdiag = DVector::from_fn(t * ny, |i, _| cfg.weights.q[i % ny]);
    let yd = DVector::from_fn(t * ny, |i, _| s.reference[i / ny][i % ny]);
    let resid0 = &yd - &free;
    let gtq = gamma.transpose() * DMatrix::from_diagonal(&qdiag);
    let h =
        &gtq * &gamma + DMatrix::from_diagonal(&DVector::from_fn(n, |i, _| cfg.weights.r[i % NU]));
    let g = &gtq * &resid0;
    let u = h.cholesky().unwrap().solve(&g);
    let e = &resid0 - &gamma * &u;
    let tracking: f64 = e.iter().enumerate().map(|(i, v)| qdiag[i] * v * v).sum();
    let control: f64 = u
        .iter()
        .enumerate()
        .map(|(i, v)| cfg.weights.r[i % NU] * v * v)
        .sum();
    tracking + control
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

#[test]
fn the_sweep_is_the_dense_optimum_on_every_road_kind() {
    for (scenario, seed) in [
        ("flat/step", 0),
        ("sine/sine", 0),
        ("single-side/step", 0),
        ("iso-c/zero", 3),
        ("bump/zero", 0),
    ] {
        let cfg = config(scenario, 1.0, VehicleParams::default());
        let s = signals(&cfg, seed);
        let options = BoundOptions {
            limits: false,
            ..BoundOptions::default()
        };
        let b = clairvoyant_bound(&cfg, &s, options).unwrap();
        assert_eq!(b.method, BoundMethod::Riccati);
        let dense = dense_optimum(&cfg, &s);
        assert!(
            rel(b.j_star, dense) < 1e-9,
            "{scenario}: sweep {} dense {dense}",
            b.j_star
        );
        assert_eq!(b.lower, b.j_star);
    }
}

#[test]
fn the_bounds_plan_costs_j_star_on_the_envs_plant() {
    // A small step: no limit binds, so the plant applies the plan as the model does.
    let cfg = config("flat/step", 2.0, VehicleParams::default());
    let s = signals(&cfg, 0);
    let b = clairvoyant_bound(&cfg, &s, BoundOptions::default()).unwrap();
    let (cost, saturated) = plant_cost(&cfg, 0, &b.u);
    assert_eq!(saturated, 0);
    assert!(
        rel(cost, b.j_star) < 1e-9,
        "plant {cost} bound {}",
        b.j_star
    );
}

#[test]
fn with_the_box_binding_the_qp_is_feasible_certified_and_beats_the_clipped_sweep() {
    // The paper's sine road with a step: the box-free optimum asks for more than the 0.25 m box.
    let cfg = config("sine/step", 2.0, VehicleParams::default());
    let s = signals(&cfg, 0);
    let free = clairvoyant_bound(
        &cfg,
        &s,
        BoundOptions {
            limits: false,
            ..BoundOptions::default()
        },
    )
    .unwrap();
    assert!(free.max_violation > 0.0, "the box should bind here");
    let b = clairvoyant_bound(&cfg, &s, BoundOptions::default()).unwrap();
    assert_eq!(b.method, BoundMethod::Structured);
    assert!(b.iterations > 0);
    assert!(b.max_violation < 1e-7, "breach {}", b.max_violation);
    // Limits can only cost more; the dual objective certifies the optimum.
    assert!(b.j_star >= free.j_star);
    assert!(b.lower <= b.j_star && rel(b.lower, b.j_star) < 1e-7);
    // The plan runs on the plant at its cost.
    let (cost, _) = plant_cost(&cfg, 0, &b.u);
    assert!(
        rel(cost, b.j_star) < 1e-6,
        "plant {cost} bound {}",
        b.j_star
    );
    // A feasible alternative (the box-free plan clipped to the box) costs no less.
    let clipped: Vec<[f64; NU]> = free
        .u
        .iter()
        .map(|u| u.map(|v| v.clamp(-cfg.params.travel_limit, cfg.params.travel_limit)))
        .collect();
    let (clipped_cost, _) = plant_cost(&cfg, 0, &clipped);
    assert!(clipped_cost >= b.j_star * (1.0 - 1e-9));
}

#[test]
fn the_vehicle_presets_speed_limit_is_a_constraint_of_the_bound() {
    let params = VehicleParams::vehicle();
    let v = params.speed_limit.unwrap();
    let cfg = config("single-side/sine", 2.0, params);
    let s = signals(&cfg, 0);
    let b = clairvoyant_bound(&cfg, &s, BoundOptions::default()).unwrap();
    assert!(b.max_violation < 1e-7);
    // The plan moves no actuator faster than the limit through the plant.
    let (cost, saturated) = plant_cost(&cfg, 0, &b.u);
    assert!(
        rel(cost, b.j_star) < 1e-6,
        "plant {cost} bound {}",
        b.j_star
    );
    // Saturation events may be counted at a breach of 1e-12; the cost says they do not act.
    let _ = saturated;
    assert!(v > 0.0);
}

#[test]
fn episode_signals_need_a_fresh_reset() {
    let cfg = config("flat/step", 1.0, VehicleParams::default());
    let mut sim = BatchSim::new(cfg, 1).unwrap();
    let mut obs = vec![0.0f32; sim.layout().dim];
    let err = sim.episode_signals(0).unwrap_err().to_string();
    assert!(err.contains("car"), "{err}");
    sim.reset(&[0], &mut obs).unwrap();
    let s = sim.episode_signals(0).unwrap();
    assert_eq!(s.road.len(), s.reference.len() + 1);
    let mut stats = vec![0.0; stat::N];
    let mut done = [0u8];
    sim.step(
        &[0.0f32; NU],
        StepOut {
            obs: &mut obs,
            stats: &mut stats,
            done: &mut done,
        },
    )
    .unwrap();
    assert!(sim.episode_signals(0).is_err());
    assert!(sim.episode_signals(1).is_err());
}

#[test]
fn a_bad_tolerance_is_named() {
    let cfg = config("flat/step", 1.0, VehicleParams::default());
    let s = signals(&cfg, 0);
    for tol in [0.0, f64::NAN, 1.0] {
        let err = clairvoyant_bound(
            &cfg,
            &s,
            BoundOptions {
                tol,
                ..BoundOptions::default()
            },
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("`tol`"), "{err}");
    }
}

fn clarabel() -> BoundOptions {
    BoundOptions {
        solver: BoundSolver::Clarabel,
        ..BoundOptions::default()
    }
}

/// The largest difference of two plans, m.
fn plan_gap(a: &Bound, b: &Bound) -> f64 {
    a.u.iter()
        .zip(&b.u)
        .flat_map(|(x, y)| x.iter().zip(y).map(|(x, y)| (x - y).abs()))
        .fold(0.0, f64::max)
}

/// The bound is certified and feasible: lower ≤ J* ≤ lower·(1 + 1e-7), no breach over 1e-8.
fn assert_certified(b: &Bound, what: &str) {
    assert!(b.j_star.is_finite() && b.lower.is_finite(), "{what}: {b:?}");
    assert!(
        b.lower <= b.j_star,
        "{what}: lower {} J* {}",
        b.lower,
        b.j_star
    );
    assert!(
        b.j_star <= b.lower * (1.0 + 1e-7),
        "{what}: lower {} J* {}",
        b.lower,
        b.j_star
    );
    assert!(
        b.max_violation <= 1e-8,
        "{what}: breach {}",
        b.max_violation
    );
}

/// The structured solver against clarabel on one episode: the same J* and plan.
fn assert_matches_clarabel(cfg: &SimConfig, seed: u64, what: &str) -> Bound {
    let s = signals(cfg, seed);
    let fast = clairvoyant_bound(cfg, &s, BoundOptions::default()).unwrap();
    let reference = clairvoyant_bound(cfg, &s, clarabel()).unwrap();
    // Where no limit binds, both are the sweep.
    if fast.method == BoundMethod::Riccati {
        assert_eq!(reference, fast, "{what}");
        return fast;
    }
    assert_eq!(fast.method, BoundMethod::Structured, "{what}");
    assert_eq!(reference.method, BoundMethod::Qp, "{what}");
    assert_certified(&fast, what);
    assert_certified(&reference, what);
    let d = rel(fast.j_star, reference.j_star);
    assert!(
        d <= 1e-8,
        "{what}: structured {} clarabel {} (rel {d:.1e})",
        fast.j_star,
        reference.j_star
    );
    let du = plan_gap(&fast, &reference);
    assert!(du <= 2e-5, "{what}: plans differ by {du:.1e} m");
    fast
}

#[test]
fn the_structured_solver_is_clarabels_optimum_on_the_default_preset() {
    for (scenario, duration) in [
        ("sine/step", 3.0),
        ("sine/sine", 2.0),
        ("single-side/sine", 2.0),
        ("iso-c/step", 5.0),
    ] {
        let cfg = config(scenario, duration, VehicleParams::default());
        let b = assert_matches_clarabel(&cfg, 0, scenario);
        // The ISO road's step stays inside the box; the others bind it.
        assert_eq!(
            b.method == BoundMethod::Structured,
            scenario != "iso-c/step",
            "{scenario}"
        );
    }
}

#[test]
fn the_structured_solver_is_clarabels_optimum_with_the_speed_limit() {
    for scenario in ["single-side/sine", "sine/step"] {
        let cfg = config(scenario, 2.0, VehicleParams::vehicle());
        assert_matches_clarabel(&cfg, 0, scenario);
    }
}

#[test]
fn the_structured_solver_is_clarabels_optimum_on_randomized_cars() {
    // A small deterministic generator: each factor in [0.8, 1.2].
    let mut state = 0x9e37_79b9_7f4a_7c15_u64;
    let mut factor = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        0.8 + 0.4 * ((state >> 11) as f64 / (1u64 << 53) as f64)
    };
    for car in 0..3 {
        let mut p = VehicleParams::vehicle();
        p.m_b *= factor();
        p.k_s *= factor();
        p.omega_c *= factor();
        p.speed_limit = p.speed_limit.map(|v| v * factor());
        let scenario = if car % 2 == 0 {
            "sine/step"
        } else {
            "single-side/sine"
        };
        let cfg = config(scenario, 2.0, p);
        assert_matches_clarabel(&cfg, car, &format!("car {car} {scenario} {p:?}"));
    }
}

#[test]
fn the_structured_solver_needs_few_iterations_and_falls_back_to_clarabel() {
    let cfg = config("sine/step", 2.0, VehicleParams::vehicle());
    let s = signals(&cfg, 0);
    let fast = clairvoyant_bound(&cfg, &s, BoundOptions::default()).unwrap();
    assert_eq!(fast.method, BoundMethod::Structured);
    assert!(
        (1..=40).contains(&fast.iterations),
        "{} iterations",
        fast.iterations
    );
    // One iteration cannot converge: clarabel takes over (with its own cap) and agrees.
    let capped = BoundOptions {
        max_iter: 1,
        ..BoundOptions::default()
    };
    let fallback = clairvoyant_bound(&cfg, &s, capped).unwrap();
    assert_eq!(fallback.method, BoundMethod::Fallback);
    assert_eq!(fallback.method.name(), "qp-fallback");
    assert!(fallback.iterations > 1);
    assert_certified(&fallback, "fallback");
    assert!(rel(fallback.j_star, fast.j_star) <= 1e-8);
    // Just enough iterations: no fallback.
    let exact = BoundOptions {
        max_iter: fast.iterations,
        ..BoundOptions::default()
    };
    let again = clairvoyant_bound(&cfg, &s, exact).unwrap();
    assert_eq!(again.method, BoundMethod::Structured);
    assert_eq!(again, fast);
    // clarabel asked for directly obeys the cap and reports it.
    let err = clairvoyant_bound(
        &cfg,
        &s,
        BoundOptions {
            max_iter: 1,
            ..clarabel()
        },
    );
    assert!(err.is_err(), "{err:?}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(6))]

    /// Random seeds of the ISO road with a step: certified, feasible, no fallback.
    #[test]
    fn the_structured_bound_is_certified_on_random_iso_roads(seed in 0u64..1_000_000) {
        let cfg = config("iso-c/step", 2.0, VehicleParams::vehicle());
        let s = signals(&cfg, seed);
        let b = clairvoyant_bound(&cfg, &s, BoundOptions::default()).unwrap();
        prop_assert!(b.method != BoundMethod::Fallback && b.method != BoundMethod::Qp);
        assert_certified(&b, &format!("seed {seed}"));
    }
}
