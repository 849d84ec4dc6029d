#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use taps_agents::{Agent, AgentError, Lqr, LqrMode, Mpc, MpcOptions, MpcStatus, QpSolverKind};
use taps_env_core::model::{NU, NW, NX, NY, UP, UPD};
use taps_env_core::{CostWeights, ObsLayout, ObsMode, VehicleParams};

const DT: f64 = 0.01;

fn mpc_with(p: &VehicleParams, h: usize, n: usize, opts: MpcOptions) -> Mpc {
    let layout = ObsLayout::new(ObsMode::Full, h).unwrap();
    Mpc::new(p, DT, &CostWeights::default(), &layout, n, opts).unwrap()
}

#[test]
fn long_horizon_mpc_first_move_equals_frozen_lqr() {
    let n = 300;
    let p = VehicleParams::default();
    let layout = ObsLayout::new(ObsMode::Full, n).unwrap();
    let lqr = Lqr::new(&p, DT, &CostWeights::default(), &layout, LqrMode::Frozen).unwrap();
    let mut mpc = mpc_with(&p, n, n, MpcOptions::default());
    let y_d = [0.002, 0.0, 0.003, 0.0, -0.002, 0.0];
    let w = [0.004, 0.0, 0.002, -0.001];
    let reference = common::repeat_row(&y_d, n + 1);
    let road = common::repeat_row(&w, n + 1);
    common::assert_first_move_matches_lqr(&lqr, &mut mpc, &reference, &road);
}

#[test]
fn unconstrained_plan_is_the_minimizer_of_the_horizon_cost() {
    // Independent of the condensed matrices: the simulated cost has zero
    // directional derivative at the plan (exact central differences of a quadratic).
    let n = 20;
    let cm = common::default_model();
    let mut mpc = mpc_with(&VehicleParams::default(), n, n, MpcOptions::default());
    let mut st = 99u64;
    let x: Vec<f64> = (0..NX).map(|_| 0.003 * common::rand_pm1(&mut st)).collect();
    let reference: Vec<f64> = (0..(n + 1) * NY)
        .map(|_| 0.004 * common::rand_pm1(&mut st))
        .collect();
    let road: Vec<f64> = (0..(n + 1) * NW)
        .map(|_| 0.004 * common::rand_pm1(&mut st))
        .collect();
    let step = mpc.solve(&x, &reference, &road).unwrap();
    assert_eq!(step.status, MpcStatus::Unconstrained);
    let plan = mpc.last_plan().to_vec();
    let j0 = common::horizon_cost(&cm, &x, &reference, &road, &plan);
    for trial in 0..8 {
        let d: Vec<f64> = (0..plan.len())
            .map(|_| 0.01 * common::rand_pm1(&mut st))
            .collect();
        let plus: Vec<f64> = plan.iter().zip(&d).map(|(a, b)| a + b).collect();
        let minus: Vec<f64> = plan.iter().zip(&d).map(|(a, b)| a - b).collect();
        let jp = common::horizon_cost(&cm, &x, &reference, &road, &plus);
        let jm = common::horizon_cost(&cm, &x, &reference, &road, &minus);
        let slope = 0.5 * (jp - jm);
        let curvature = 0.5 * (jp + jm) - j0;
        assert!(curvature > 0.0);
        assert!(
            slope.abs() < 1e-7 * curvature,
            "trial {trial}: slope {slope} vs curvature {curvature}"
        );
    }
    // And the predictions are the internal model's: x(k+1) = Ax + Bu + Dw(k).
    let pred = mpc.predict(&x, &road, &plan).unwrap();
    let x1 = common::model_step(&cm, &x, &plan[..NU], &road[..NW]);
    assert!(common::max_abs_diff(&pred[0], &x1) < 1e-15);
}

/// A step reference far beyond what the travel allows.
fn big_step(n: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let x = vec![0.0; NX];
    let reference = common::repeat_row(&[0.3, 0.0, 0.3, 0.0, 0.4, 0.0], n + 1);
    let road = vec![0.0; (n + 1) * NW];
    (x, reference, road)
}

#[test]
fn box_constraints_hold_when_they_bind() {
    let n = 20;
    let cm = common::default_model();
    let mut mpc = mpc_with(&VehicleParams::default(), n, n, MpcOptions::default());
    let (x, reference, road) = big_step(n);
    let step = mpc.solve(&x, &reference, &road).unwrap();
    assert_eq!(step.status, MpcStatus::Solved, "{step:?}");
    assert!(step.iterations > 0);
    let t = mpc.travel_limit();
    let plan = mpc.last_plan().to_vec();
    let worst = plan.iter().map(|v| v.abs()).fold(0.0, f64::max);
    assert!(worst <= t + 1e-6, "max |u| = {worst}");
    assert!(worst > t - 1e-4, "the box should bind: max |u| = {worst}");
    // The QP optimum is no worse than the clipped unconstrained minimizer (also feasible).
    let mut unc = mpc_with(&VehicleParams::default(), n, n, MpcOptions::default());
    let clipped: Vec<f64> = {
        // Recover the unconstrained plan from a fresh instance with the box effectively off.
        let p = VehicleParams {
            travel_limit: 1e3,
            ..VehicleParams::default()
        };
        let mut free = mpc_with(&p, n, n, MpcOptions::default());
        let s = free.solve(&x, &reference, &road).unwrap();
        assert_eq!(s.status, MpcStatus::Unconstrained);
        free.last_plan().iter().map(|v| v.clamp(-t, t)).collect()
    };
    let j_qp = common::horizon_cost(&cm, &x, &reference, &road, &plan);
    let j_clip = common::horizon_cost(&cm, &x, &reference, &road, &clipped);
    assert!(
        j_qp <= j_clip * (1.0 + 1e-9),
        "QP {j_qp} vs clipped {j_clip}"
    );
    let s2 = unc.solve(&x, &reference, &road).unwrap();
    assert_eq!(s2.status, MpcStatus::Solved);
    assert_eq!(unc.stats().solved, 1);
}

#[test]
fn actuator_travel_and_speed_constraints_hold_on_the_prediction() {
    let n = 20;
    let p = VehicleParams::vehicle();
    let vmax = p.speed_limit.unwrap();
    let opts = MpcOptions {
        speed_constraints: true,
        travel_state_constraints: true,
        ..MpcOptions::default()
    };
    let mut mpc = mpc_with(&p, n, n, opts);
    let (x, reference, road) = big_step(n);
    let step = mpc.solve(&x, &reference, &road).unwrap();
    assert_eq!(step.status, MpcStatus::Solved, "{step:?}");
    let plan = mpc.last_plan().to_vec();
    let pred = mpc.predict(&x, &road, &plan).unwrap();
    let mut max_speed: f64 = 0.0;
    let mut prev = x.clone();
    for xs in &pred {
        for a in 0..NU {
            let moved = xs[UP + a] - prev[UP + a];
            assert!(
                moved.abs() <= vmax * DT + 1e-6,
                "moved {moved} in one sample"
            );
            assert!(
                xs[UP + a].abs() <= p.travel_limit + 1e-6,
                "u' = {}",
                xs[UP + a]
            );
            assert!(xs[UPD + a].abs() <= vmax + 1e-6, "u'_dot = {}", xs[UPD + a]);
            max_speed = max_speed.max(xs[UPD + a].abs());
        }
        prev = xs.to_vec();
    }
    assert!(
        max_speed > vmax - 1e-4,
        "the speed limit should bind: {max_speed}"
    );
    for v in &plan {
        assert!(v.abs() <= p.travel_limit + 1e-6);
    }
    // Without the speed constraint the same problem exceeds v_max.
    let mut free = mpc_with(&p, n, n, MpcOptions::default());
    free.solve(&x, &reference, &road).unwrap();
    let pred = free.predict(&x, &road, free.last_plan()).unwrap();
    let fastest = pred
        .iter()
        .flat_map(|xs| (0..NU).map(move |a| xs[UPD + a].abs()))
        .fold(0.0, f64::max);
    assert!(fastest > vmax, "{fastest}");
}

#[test]
fn infeasible_constraints_solve_the_box_only_qp_and_count_it() {
    let n = 10;
    let p = VehicleParams::vehicle();
    // Actuators already moving at 20 m/s: the speed limit cannot hold one step later.
    let mut x = vec![0.0; NX];
    for a in 0..NU {
        x[UPD + a] = 20.0;
    }
    let reference = vec![0.0; (n + 1) * NY];
    let road = vec![0.0; (n + 1) * NW];
    // The documented answer: the QP with only the box on u, which the speed-free MPC solves.
    let mut box_only = mpc_with(&p, n, n, MpcOptions::default());
    let expected = box_only.solve(&x, &reference, &road).unwrap();
    assert_eq!(expected.status, MpcStatus::Solved);
    for solver in [QpSolverKind::ActiveSet, QpSolverKind::Clarabel] {
        let opts = MpcOptions {
            speed_constraints: true,
            travel_state_constraints: false,
            solver,
        };
        let mut mpc = mpc_with(&p, n, n, opts);
        let step = mpc.solve(&x, &reference, &road).unwrap();
        assert_eq!(step.status, MpcStatus::Relaxed, "{solver:?}: {step:?}");
        let s = mpc.stats();
        assert_eq!((s.relaxed, s.solved, s.fallbacks), (1, 0, 0), "{solver:?}");
        for (a, b) in step.u.iter().zip(expected.u) {
            assert!(
                (a - b).abs() < 1e-9,
                "{solver:?}: {:?} vs {:?}",
                step.u,
                expected.u
            );
        }
    }
}

#[test]
fn mpc_construction_errors_are_named() {
    let p = VehicleParams::default();
    let w = CostWeights::default();
    let short = ObsLayout::new(ObsMode::Full, 10).unwrap();
    assert!(matches!(
        Mpc::new(&p, DT, &w, &short, 20, MpcOptions::default()),
        Err(AgentError::PreviewTooShort {
            got: 10,
            needed: 20,
            ..
        })
    ));
    let layout = ObsLayout::new(ObsMode::Full, 20).unwrap();
    assert!(matches!(
        Mpc::new(&p, DT, &w, &layout, 0, MpcOptions::default()),
        Err(AgentError::InvalidParameter { ref field, .. }) if field == "horizon"
    ));
    let speed = MpcOptions {
        speed_constraints: true,
        ..MpcOptions::default()
    };
    assert!(matches!(
        Mpc::new(&p, DT, &w, &layout, 20, speed),
        Err(AgentError::InvalidParameter { ref field, .. }) if field == "speed_limit"
    ));
    let sensor = ObsLayout::new(ObsMode::Sensor, 20).unwrap();
    assert!(matches!(
        Mpc::new(&p, DT, &w, &sensor, 20, MpcOptions::default()),
        Err(AgentError::MissingBlock { block: "state", .. })
    ));
    assert!(matches!(
        Mpc::new(&p, 0.0, &w, &layout, 20, MpcOptions::default()),
        Err(AgentError::Env(_))
    ));
}

#[test]
fn act_matches_solve_and_reports_status() {
    let n = 20;
    let layout = ObsLayout::new(ObsMode::Full, n).unwrap();
    let mut mpc = mpc_with(&VehicleParams::default(), n, n, MpcOptions::default());
    let (x, reference, road) = big_step(n);
    let obs = common::make_obs(&layout, &x, &reference, &road);
    let mut a = [0.0f32; NU];
    mpc.act(&obs, &mut a).unwrap();
    let last = mpc.last_step().unwrap();
    assert_eq!(last.status, MpcStatus::Solved);
    for (ai, ui) in a.iter().zip(last.u) {
        assert!((f64::from(*ai) - ui / mpc.travel_limit()).abs() < 1e-6);
        assert!(ai.abs() <= 1.0);
    }
    let s = mpc.stats();
    assert_eq!(
        (s.steps, s.solved, s.unconstrained, s.fallbacks),
        (1, 1, 0, 0)
    );
    assert!(s.iterations > 0);
}
