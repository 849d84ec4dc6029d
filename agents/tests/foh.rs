#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

//! The first-order-hold road model (`ControlModel::road_hold = RoadHold::Foh`):
//! `x⁺ = A x + B u + D_k w_k + D_{k+1} w_{k+1}`, the road as the env's plant
//! integrates it by default.

mod common;

use nalgebra::{DMatrix, DVector};
use taps_agents::{ControlModel, Lqr, LqrMode, Mpc, MpcOptions, MpcStatus};
use taps_env_core::model::{NU, NW, NX, NY, UP, UPD};
use taps_env_core::sim::{stat, StepOut};
use taps_env_core::{
    BatchSim, CostWeights, ObsLayout, ObsMode, RoadHold, Scenario, SimConfig, VehicleParams,
};

const DT: f64 = 0.01;

fn foh_model(p: &VehicleParams) -> ControlModel {
    ControlModel::new(p, DT, &CostWeights::default())
        .unwrap()
        .with_road_hold(RoadHold::Foh)
        .unwrap()
}

/// One FOH step of the internal model, from the discrete model's own matrices.
fn foh_step(cm: &ControlModel, x: &[f64], u: &[f64], w0: &[f64], w1: &[f64]) -> Vec<f64> {
    let m = &cm.model;
    let v = |s: &[f64]| DVector::from_column_slice(s);
    let xn = &m.ad * v(x) + &m.bd * v(u) + (&m.dd - &m.gamma1) * v(w0) + &m.gamma1 * v(w1);
    xn.as_slice().to_vec()
}

/// A time-varying road: the rows k..k+rows of phase-shifted sines (m).
fn sine_road(rows: usize, k0: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(rows * NW);
    for r in 0..rows {
        let t = (k0 + r) as f64 * DT;
        for j in 0..NW {
            let w = 2.0 * std::f64::consts::PI * (1.3 + 0.4 * j as f64);
            out.push(0.02 * (w * t + 0.7 * j as f64).sin());
        }
    }
    out
}

fn row(v: &[f64], r: usize, cols: usize) -> &[f64] {
    &v[r * cols..(r + 1) * cols]
}

#[test]
fn agents_follow_the_plants_road_hold_and_foh_weights_are_the_plants() {
    let cm = common::default_model();
    assert_eq!(cm.road_hold, RoadHold::Zoh);
    let (dk, dk1) = cm.road_weights();
    assert_eq!(dk, cm.model.dd);
    assert!(dk1.iter().all(|v| *v == 0.0));
    let foh = cm.clone().with_road_hold(RoadHold::Foh).unwrap();
    assert_eq!(foh.road_weights(), cm.model.road_weights(RoadHold::Foh));
    // from_config follows the plant (FOH by default, ZOH when the plant holds the road).
    let cfg = SimConfig::default();
    assert_eq!(cfg.road_hold, RoadHold::Foh);
    assert_eq!(
        Lqr::from_config(&cfg, LqrMode::Frozen).unwrap().road_hold(),
        RoadHold::Foh
    );
    let mpc = Mpc::from_config(&cfg, 20, MpcOptions::default()).unwrap();
    assert_eq!((mpc.road_hold(), mpc.road_rows()), (RoadHold::Foh, 21));
    let zoh_plant = SimConfig {
        road_hold: RoadHold::Zoh,
        ..SimConfig::default()
    };
    let mpc = Mpc::from_config(&zoh_plant, 20, MpcOptions::default()).unwrap();
    assert_eq!((mpc.road_hold(), mpc.road_rows()), (RoadHold::Zoh, 20));
    assert_eq!(
        Lqr::from_config(&zoh_plant, LqrMode::Frozen)
            .unwrap()
            .road_hold(),
        RoadHold::Zoh
    );
    let mpc = Mpc::from_config_with_road(&cfg, 20, MpcOptions::default(), RoadHold::Foh).unwrap();
    assert_eq!((mpc.road_hold(), mpc.road_rows()), (RoadHold::Foh, 21));
    assert_eq!(mpc.lqr().road_hold(), RoadHold::Foh);
}

#[test]
fn zoh_road_model_is_the_default_bit_for_bit() {
    // An explicit ZOH model gives exactly the default agents' moves.
    let n = 20;
    let p = VehicleParams::default();
    let layout = ObsLayout::new(ObsMode::Full, n).unwrap();
    let zoh = common::default_model()
        .with_road_hold(RoadHold::Zoh)
        .unwrap();
    let mut st = 5u64;
    let x: Vec<f64> = (0..NX).map(|_| 0.003 * common::rand_pm1(&mut st)).collect();
    let reference: Vec<f64> = (0..(n + 1) * NY)
        .map(|_| 0.004 * common::rand_pm1(&mut st))
        .collect();
    let road = sine_road(n + 1, 3);
    for mode in [LqrMode::Frozen, LqrMode::Preview { steps: n }] {
        let a = Lqr::new(&p, DT, &CostWeights::default(), &layout, mode).unwrap();
        let b = Lqr::from_model(&zoh, &layout, false, mode).unwrap();
        assert_eq!(
            a.control(&x, &reference, &road).unwrap(),
            b.control(&x, &reference, &road).unwrap()
        );
    }
    let mut a = Mpc::new(
        &p,
        DT,
        &CostWeights::default(),
        &layout,
        n,
        MpcOptions::default(),
    )
    .unwrap();
    let mut b = Mpc::from_model(zoh, &layout, false, n, MpcOptions::default()).unwrap();
    assert_eq!(
        a.solve(&x, &reference, &road).unwrap(),
        b.solve(&x, &reference, &road).unwrap()
    );
    assert_eq!(a.last_plan(), b.last_plan());
}

#[test]
fn foh_mpc_prediction_is_the_foh_plants_next_state() {
    // The env's plant with its default FOH road; the MPC predicts x(k+1) for the
    // applied (f32) action from the plant's own f64 state and road samples.
    let horizon = 20;
    let cfg = SimConfig {
        scenario: Scenario::parse("sine/zero").unwrap(),
        road_hold: RoadHold::Foh,
        preview_steps: horizon,
        ..SimConfig::default()
    };
    let mut mpc =
        Mpc::from_config_with_road(&cfg, horizon, MpcOptions::default(), RoadHold::Foh).unwrap();
    let zoh_mpc =
        Mpc::from_config_with_road(&cfg, horizon, MpcOptions::default(), RoadHold::Zoh).unwrap();
    let travel = cfg.params.travel_limit;
    let mut sim = BatchSim::new(cfg, 1).unwrap();
    let dim = sim.layout().dim;
    let mut obs = vec![0.0f32; dim];
    sim.reset(&[0], &mut obs).unwrap();
    let mut stats = vec![0.0; stat::N];
    let mut done = [0u8];
    let mut action = [0.0f32; NU];
    let road_of = |stats: &[f64]| -> Vec<f64> { stats[stat::ROAD..stat::ROAD + NW].to_vec() };
    // Step 0 with u = 0 to learn w(1) exactly (the stats give the road at the new step).
    sim.step(
        &action,
        StepOut {
            obs: &mut obs,
            stats: &mut stats,
            done: &mut done,
        },
    )
    .unwrap();
    let mut w_now = road_of(&stats);
    let (mut worst, mut worst_zoh, mut moved) = (0.0f64, 0.0f64, 0.0f64);
    for _ in 1..300 {
        let x = sim.state(0).unwrap();
        let step = mpc.solve_obs(&obs).unwrap();
        assert_eq!(step.status, MpcStatus::Unconstrained);
        for (a, u) in action.iter_mut().zip(&step.u) {
            *a = (u / travel) as f32;
        }
        let mut plan = mpc.last_plan().to_vec();
        for j in 0..NU {
            plan[j] = f64::from(action[j]).clamp(-1.0, 1.0) * travel;
            moved = moved.max(plan[j].abs());
        }
        // The preview rows beyond 1 do not enter x(k+1).
        let (_, _, mut road) = taps_agents::ObsReader::new(sim.layout(), false, "test")
            .unwrap()
            .split(&obs)
            .unwrap();
        sim.step(
            &action,
            StepOut {
                obs: &mut obs,
                stats: &mut stats,
                done: &mut done,
            },
        )
        .unwrap();
        assert_eq!(stats[stat::SAT_TRAVEL] + stats[stat::SAT_SPEED], 0.0);
        let w_next = road_of(&stats);
        road[..NW].copy_from_slice(&w_now);
        road[NW..2 * NW].copy_from_slice(&w_next);
        let pred = mpc.predict(&x, &road, &plan).unwrap();
        let zoh_pred = zoh_mpc.predict(&x, &road, &plan).unwrap();
        let x1 = sim.state(0).unwrap();
        worst = worst.max(common::max_abs_diff(&pred[0], &x1));
        worst_zoh = worst_zoh.max(common::max_abs_diff(&zoh_pred[0], &x1));
        w_now = w_next;
    }
    assert!(worst < 1e-12, "FOH prediction vs FOH plant: {worst}");
    assert!(moved > 1e-3, "the test needs nonzero moves: {moved}");
    assert!(
        worst_zoh > 1e-6,
        "the ZOH prediction should miss the FOH plant: {worst_zoh}"
    );
}

#[test]
fn long_horizon_foh_mpc_first_move_equals_foh_preview_lqr_on_a_sine_road() {
    let n = 300;
    let p = VehicleParams::default();
    let layout = ObsLayout::new(ObsMode::Full, n).unwrap();
    let cm = foh_model(&p);
    let lqr = Lqr::from_model(&cm, &layout, false, LqrMode::Preview { steps: n }).unwrap();
    let mut mpc = Mpc::from_model(cm, &layout, false, n, MpcOptions::default()).unwrap();
    let mut zoh_mpc = Mpc::new(
        &p,
        DT,
        &CostWeights::default(),
        &layout,
        n,
        MpcOptions::default(),
    )
    .unwrap();
    let y_d = [0.002, 0.0, 0.003, 0.0, -0.002, 0.0];
    let reference = common::repeat_row(&y_d, n + 1);
    let road = sine_road(n + 1, 17);
    let ul = common::assert_first_move_matches_lqr(&lqr, &mut mpc, &reference, &road);
    // The road model matters here: the ZOH MPC's move is far from the FOH LQR's.
    let uz = zoh_mpc
        .solve(&common::first_move_state(), &reference, &road)
        .unwrap()
        .u;
    assert!(common::max_abs_diff(&ul, &uz) > 1e-4, "{ul:?} vs {uz:?}");
}

#[test]
fn foh_lqr_is_eqs_20_and_22_with_the_foh_road_term() {
    let s = 12;
    let p = VehicleParams::default();
    let layout = ObsLayout::new(ObsMode::Full, s).unwrap();
    let cm = foh_model(&p);
    let mut st = 8u64;
    let x: Vec<f64> = (0..NX).map(|_| 0.003 * common::rand_pm1(&mut st)).collect();
    let reference: Vec<f64> = (0..(s + 1) * NY)
        .map(|_| 0.004 * common::rand_pm1(&mut st))
        .collect();
    let road: Vec<f64> = (0..(s + 1) * NW)
        .map(|_| 0.004 * common::rand_pm1(&mut st))
        .collect();
    // Preview: b_S frozen at row S, eq. 20 back to b_1, eq. 22 with w(k), w(k+1).
    let c = Lqr::from_model(&cm, &layout, false, LqrMode::Preview { steps: s }).unwrap();
    let mut b = c
        .frozen_b(row(&road, s, NW), row(&reference, s, NY))
        .unwrap();
    for j in (1..s).rev() {
        b = c
            .b_step_road(
                &b,
                row(&road, j, NW),
                row(&road, j + 1, NW),
                row(&reference, j, NY),
            )
            .unwrap();
    }
    let u_ref = c
        .u_from_b_road(&x, row(&road, 0, NW), row(&road, 1, NW), &b)
        .unwrap();
    let u = c.control(&x, &reference, &road).unwrap();
    let scale = u_ref.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(scale > 1e-5);
    assert!(common::max_abs_diff(&u, &u_ref) < 1e-10 * scale.max(1.0));

    // Frozen (eq. 22's b(k+1)): b frozen at row 1, d_k from rows 0 and 1.
    let f = Lqr::from_model(&cm, &layout, false, LqrMode::Frozen).unwrap();
    assert_eq!(f.preview_rows(), 1);
    let b0 = f
        .frozen_b(row(&road, 1, NW), row(&reference, 1, NY))
        .unwrap();
    let u_ref = f
        .u_from_b_road(&x, row(&road, 0, NW), row(&road, 1, NW), &b0)
        .unwrap();
    let u = f.control(&x, &reference, &road).unwrap();
    assert!(common::max_abs_diff(&u, &u_ref) < 1e-12);

    // With a constant road the frozen FOH LQR is the frozen ZOH LQR (D_k + D_{k+1} = D_d).
    let zoh = Lqr::from_model(&common::default_model(), &layout, false, LqrMode::Frozen).unwrap();
    let flat = common::repeat_row(row(&road, 0, NW), s + 1);
    let uf = f.control(&x, &reference, &flat).unwrap();
    let uz = zoh.control(&x, &reference, &flat).unwrap();
    assert!(common::max_abs_diff(&uf, &uz) < 1e-12, "{uf:?} vs {uz:?}");

    // FOH frozen mode reads w(k+1): an env without preview is too short.
    let short = ObsLayout::new(ObsMode::Full, 0).unwrap();
    assert!(matches!(
        Lqr::from_model(&cm, &short, false, LqrMode::Frozen),
        Err(taps_agents::AgentError::PreviewTooShort { needed: 1, .. })
    ));
}

#[test]
fn foh_unconstrained_plan_minimizes_the_foh_horizon_cost() {
    let n = 15;
    let p = VehicleParams::default();
    let layout = ObsLayout::new(ObsMode::Full, n).unwrap();
    let cm = foh_model(&p);
    let mut mpc = Mpc::from_model(cm.clone(), &layout, false, n, MpcOptions::default()).unwrap();
    let mut st = 77u64;
    let x: Vec<f64> = (0..NX).map(|_| 0.003 * common::rand_pm1(&mut st)).collect();
    let reference: Vec<f64> = (0..(n + 1) * NY)
        .map(|_| 0.004 * common::rand_pm1(&mut st))
        .collect();
    let road: Vec<f64> = (0..(n + 1) * NW)
        .map(|_| 0.004 * common::rand_pm1(&mut st))
        .collect();
    let cost = |plan: &[f64]| {
        let mut xs = x.clone();
        let mut j = 0.0;
        for i in 0..n {
            let u = row(plan, i, NU);
            xs = foh_step(&cm, &xs, u, row(&road, i, NW), row(&road, i + 1, NW));
            let y = &cm.model.c * DVector::from_column_slice(&xs);
            for k in 0..NY {
                let e = reference[NY * (i + 1) + k] - y[k];
                j += cm.weights.q[k] * e * e;
            }
            for k in 0..NU {
                j += cm.weights.r[k] * u[k] * u[k];
            }
        }
        j
    };
    let step = mpc.solve(&x, &reference, &road).unwrap();
    assert_eq!(step.status, MpcStatus::Unconstrained);
    let plan = mpc.last_plan().to_vec();
    let j0 = cost(&plan);
    for trial in 0..8 {
        let d: Vec<f64> = (0..plan.len())
            .map(|_| 0.01 * common::rand_pm1(&mut st))
            .collect();
        let plus: Vec<f64> = plan.iter().zip(&d).map(|(a, b)| a + b).collect();
        let minus: Vec<f64> = plan.iter().zip(&d).map(|(a, b)| a - b).collect();
        let (jp, jm) = (cost(&plus), cost(&minus));
        let slope = 0.5 * (jp - jm);
        let curvature = 0.5 * (jp + jm) - j0;
        assert!(curvature > 0.0);
        assert!(
            slope.abs() < 1e-7 * curvature,
            "trial {trial}: slope {slope} vs curvature {curvature}"
        );
    }
    // predict() is the FOH model, step by step.
    let pred = mpc.predict(&x, &road, &plan).unwrap();
    let mut xs = x.clone();
    for (i, p) in pred.iter().enumerate() {
        xs = foh_step(
            &cm,
            &xs,
            row(&plan, i, NU),
            row(&road, i, NW),
            row(&road, i + 1, NW),
        );
        assert!(common::max_abs_diff(p, &xs) < 1e-15, "step {i}");
    }
    // FOH reads road rows 0..N: N rows are too few.
    assert!(mpc.predict(&x, &road[..n * NW], &plan).is_err());
    assert!(mpc.solve(&x, &reference, &road[..n * NW]).is_err());
}

#[test]
fn foh_state_constraints_are_the_foh_predictions() {
    // s = S_z [x; W] + S_u U from the exported QP equals the states predict() gives.
    let n = 10;
    let p = VehicleParams::vehicle();
    let layout = ObsLayout::new(ObsMode::Full, n).unwrap();
    let cm = foh_model(&p);
    let opts = MpcOptions {
        speed_constraints: true,
        travel_state_constraints: true,
        ..MpcOptions::default()
    };
    let mpc = Mpc::from_model(cm, &layout, false, n, opts).unwrap();
    let mut st = 4u64;
    let x: Vec<f64> = (0..NX).map(|_| 0.01 * common::rand_pm1(&mut st)).collect();
    let reference: Vec<f64> = (0..(n + 1) * NY)
        .map(|_| 0.01 * common::rand_pm1(&mut st))
        .collect();
    let road: Vec<f64> = (0..(n + 1) * NW)
        .map(|_| 0.02 * common::rand_pm1(&mut st))
        .collect();
    let obs = common::make_obs(&layout, &x, &reference, &road);
    let (xo, _, road_o) = taps_agents::ObsReader::new(&layout, false, "test")
        .unwrap()
        .split(&obs)
        .unwrap();
    let qp = mpc.qp_from_obs(&obs).unwrap();
    let nu_tot = NU * n;
    let plan: Vec<f64> = (0..nu_tot)
        .map(|_| 0.05 * common::rand_pm1(&mut st))
        .collect();
    let pred = mpc.predict(&xo, &road_o, &plan).unwrap();
    let travel = p.travel_limit * (1.0 - taps_agents::mpc::STATE_CONSTRAINT_MARGIN);
    let v = p.speed_limit.unwrap();
    let speed = v * (1.0 - taps_agents::mpc::STATE_CONSTRAINT_MARGIN);
    let step_lim = v * DT * (1.0 - taps_agents::mpc::STATE_CONSTRAINT_MARGIN);
    let u = DVector::from_column_slice(&plan);
    let ns = (qp.a.nrows() - 2 * nu_tot) / 2;
    assert_eq!(ns, 3 * NU * n);
    let s_u: DMatrix<f64> = qp.a.rows(2 * nu_tot, ns).into_owned();
    let s_u_u = &s_u * &u;
    let mut r = 0;
    let mut worst = 0.0f64;
    for i in 0..n {
        for act in 0..NU {
            let prev = if i == 0 {
                xo[UP + act]
            } else {
                pred[i - 1][UP + act]
            };
            let want = [
                (travel, pred[i][UP + act]),
                (speed, pred[i][UPD + act]),
                (step_lim, pred[i][UP + act] - prev),
            ];
            for (lim, s) in want {
                // b = lim − s0, so s = S_u U + s0 = S_u U + lim − b.
                let got = s_u_u[r] + lim - qp.b[2 * nu_tot + r];
                worst = worst.max((got - s).abs());
                r += 1;
            }
        }
    }
    assert_eq!(r, ns);
    assert!(worst < 1e-12, "constraint rows vs predictions: {worst}");
}
