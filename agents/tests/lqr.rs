#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use nalgebra::{DMatrix, DVector};
use taps_agents::{Agent, AgentError, Lqr, LqrMode};
use taps_env_core::model::{NU, NW, NX, NY};
use taps_env_core::{CostWeights, ObsLayout, ObsMode, VehicleParams};

const DT: f64 = 0.01;

fn lqr(h: usize, mode: LqrMode) -> Lqr {
    let layout = ObsLayout::new(ObsMode::Full, h).unwrap();
    Lqr::new(
        &VehicleParams::default(),
        DT,
        &CostWeights::default(),
        &layout,
        mode,
    )
    .unwrap()
}

const Y_D: [f64; NY] = [0.01, 0.0, -0.02, 0.0, 0.015, 0.0];
const W: [f64; NW] = [0.02, -0.01, 0.005, 0.03];

/// Rows k and k+1 of a preview holding `row` constant (what frozen mode reads).
fn two(row: &[f64]) -> Vec<f64> {
    common::repeat_row(row, 2)
}

#[test]
fn closed_loop_is_stable_and_regulates_to_zero() {
    let c = lqr(1, LqrMode::Frozen);
    assert!(c.dare().spectral_radius < 1.0);
    let cm = common::default_model();
    let mut st = 7u64;
    let mut x: Vec<f64> = (0..NX).map(|_| 0.01 * common::rand_pm1(&mut st)).collect();
    let zero_ref = [0.0; NY];
    let zero_w = [0.0; NW];
    let n0: f64 = x.iter().map(|v| v * v).sum::<f64>().sqrt();
    for _ in 0..2000 {
        let u = c.control(&x, &two(&zero_ref), &two(&zero_w)).unwrap();
        x = common::model_step(&cm, &x, &u, &zero_w);
    }
    let n1: f64 = x.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(n1 < 1e-12 * n0.max(1.0), "|x| went {n0} -> {n1}");
}

#[test]
fn frozen_b_is_the_fixed_point_of_eq_20() {
    let c = lqr(1, LqrMode::Frozen);
    let frozen = c.frozen_b(&W, &Y_D).unwrap();
    let mut b = DVector::zeros(NX);
    for _ in 0..3000 {
        b = c.b_step(&b, &W, &Y_D).unwrap();
    }
    let d = (&b - &frozen).norm() / frozen.norm();
    assert!(d < 1e-10, "iterated eq. 20 vs closed form: {d}");
}

#[test]
fn frozen_control_is_eq_22_with_the_frozen_b() {
    // Eq. 22: u(k) = −G[PA x(k) + PD w(k) + b(k+1)], b(k+1) frozen at y_d(k+1), w(k+1).
    let c = lqr(1, LqrMode::Frozen);
    let mut st = 3u64;
    let x: Vec<f64> = (0..NX).map(|_| 0.02 * common::rand_pm1(&mut st)).collect();
    let y_now = [0.0, 0.0, 0.01, 0.0, -0.03, 0.0];
    let w_now = [0.0, 0.01, -0.02, 0.0];
    let reference = [&y_now[..], &Y_D[..]].concat();
    let road = [&w_now[..], &W[..]].concat();
    let u = c.control(&x, &reference, &road).unwrap();
    let b = c.frozen_b(&W, &Y_D).unwrap();
    let u22 = c.u_from_b(&x, &w_now, &b).unwrap();
    assert!(
        common::max_abs_diff(&u, &u22)
            < 1e-12 * (1.0 + u22.iter().map(|v| v.abs()).fold(0.0, f64::max))
    );
    // The current reference row does not enter at all.
    let other = [&[0.5; NY][..], &Y_D[..]].concat();
    assert_eq!(c.control(&x, &other, &road).unwrap(), u);
    // Without a preview row there is no y_d(k+1): a named error.
    let short = ObsLayout::new(ObsMode::Full, 0).unwrap();
    assert!(matches!(
        Lqr::new(
            &VehicleParams::default(),
            DT,
            &CostWeights::default(),
            &short,
            LqrMode::Frozen
        ),
        Err(AgentError::PreviewTooShort {
            needed: 1,
            got: 0,
            ..
        })
    ));
}

#[test]
fn preview_mode_runs_eq_20_backwards_over_the_preview() {
    let s = 15;
    let c = lqr(s, LqrMode::Preview { steps: s });
    let mut st = 11u64;
    let x: Vec<f64> = (0..NX).map(|_| 0.02 * common::rand_pm1(&mut st)).collect();
    let reference: Vec<f64> = (0..(s + 1) * NY)
        .map(|_| 0.05 * common::rand_pm1(&mut st))
        .collect();
    let road: Vec<f64> = (0..(s + 1) * NW)
        .map(|_| 0.05 * common::rand_pm1(&mut st))
        .collect();
    let row = |v: &[f64], i: usize, w: usize| v[i * w..(i + 1) * w].to_vec();
    // Terminal b at row S is the frozen b of the last previewed values, then eq. 20 down to row 1.
    let mut b = c
        .frozen_b(&row(&road, s, NW), &row(&reference, s, NY))
        .unwrap();
    for j in (1..s).rev() {
        b = c
            .b_step(&b, &row(&road, j, NW), &row(&reference, j, NY))
            .unwrap();
    }
    let u_ref = c.u_from_b(&x, &row(&road, 0, NW), &b).unwrap();
    let u = c.control(&x, &reference, &road).unwrap();
    let scale = u_ref.iter().map(|v| v.abs()).fold(0.0, f64::max);
    assert!(
        common::max_abs_diff(&u, &u_ref) < 1e-10 * (1.0 + scale),
        "{u:?} vs {u_ref:?}"
    );
}

#[test]
fn preview_mode_equals_frozen_for_constant_signals() {
    let h = 20;
    let p = lqr(h, LqrMode::Preview { steps: h });
    let f = lqr(h, LqrMode::Frozen);
    let mut st = 5u64;
    let x: Vec<f64> = (0..NX).map(|_| 0.02 * common::rand_pm1(&mut st)).collect();
    let reference = common::repeat_row(&Y_D, h + 1);
    let road = common::repeat_row(&W, h + 1);
    let up = p.control(&x, &reference, &road).unwrap();
    let uf = f.control(&x, &reference, &road).unwrap();
    assert!(common::max_abs_diff(&up, &uf) < 1e-10, "{up:?} vs {uf:?}");
}

/// The minimizer of eᵀQe + uᵀRu subject to x = Ax + Bu + Dw, by its KKT system.
fn optimal_steady_state(y_d: &[f64], w: &[f64]) -> (DVector<f64>, DVector<f64>) {
    let cm = common::default_model();
    let m = &cm.model;
    let n = NX + NU + NX;
    let mut k = DMatrix::<f64>::zeros(n, n);
    let mut rhs = DVector::<f64>::zeros(n);
    let q = cm.q_output();
    let ctqc = m.c.transpose() * &q * &m.c;
    let ima = DMatrix::<f64>::identity(NX, NX) - &m.ad;
    // ∂/∂x: 2CᵀQ(Cx − y_d) + (I − A)ᵀλ = 0
    k.view_mut((0, 0), (NX, NX)).copy_from(&(&ctqc * 2.0));
    k.view_mut((0, NX + NU), (NX, NX))
        .copy_from(&ima.transpose());
    rhs.rows_mut(0, NX)
        .copy_from(&(m.c.transpose() * &q * DVector::from_column_slice(y_d) * 2.0));
    // ∂/∂u: 2Ru − Bᵀλ = 0
    k.view_mut((NX, NX), (NU, NU))
        .copy_from(&(cm.r_input() * 2.0));
    k.view_mut((NX, NX + NU), (NU, NX))
        .copy_from(&(-m.bd.transpose()));
    // (I − A)x − Bu = Dw
    k.view_mut((NX + NU, 0), (NX, NX)).copy_from(&ima);
    k.view_mut((NX + NU, NX), (NX, NU)).copy_from(&(-&m.bd));
    rhs.rows_mut(NX + NU, NX)
        .copy_from(&(&m.dd * DVector::from_column_slice(w)));
    let sol = k.lu().solve(&rhs).unwrap();
    (sol.rows(0, NX).into_owned(), sol.rows(NX, NU).into_owned())
}

#[test]
fn closed_loop_converges_to_the_optimal_steady_state() {
    let c = lqr(1, LqrMode::Frozen);
    let cm = common::default_model();
    let mut x = vec![0.0; NX];
    let mut u = [0.0; NU];
    for _ in 0..4000 {
        u = c.control(&x, &two(&Y_D), &two(&W)).unwrap();
        x = common::model_step(&cm, &x, &u, &W);
    }
    let (xs, us) = optimal_steady_state(&Y_D, &W);
    let dx = common::max_abs_diff(&x, xs.as_slice());
    let du = common::max_abs_diff(&u, us.as_slice());
    let sx = xs.amax();
    let su = us.amax();
    assert!(
        dx < 1e-9 * sx.max(1e-3),
        "state: max diff {dx} (scale {sx})"
    );
    assert!(
        du < 1e-9 * su.max(1e-3),
        "input: max diff {du} (scale {su})"
    );
    // It is a real equilibrium of the internal model.
    let xn = common::model_step(&cm, xs.as_slice(), us.as_slice(), &W);
    assert!(common::max_abs_diff(&xn, xs.as_slice()) < 1e-12);
}

#[test]
fn act_clips_the_action_to_the_unit_box() {
    let h = 1;
    let layout = ObsLayout::new(ObsMode::Full, h).unwrap();
    let mut c = lqr(h, LqrMode::Frozen);
    // A huge heave reference demands far more than the travel.
    let obs = common::make_obs(
        &layout,
        &[0.0; NX],
        &two(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        &two(&[0.0; NW]),
    );
    let mut a = [0.0f32; NU];
    c.act(&obs, &mut a).unwrap();
    let u = c.control_obs(&obs).unwrap();
    for (ai, ui) in a.iter().zip(u) {
        assert!(ai.abs() <= 1.0);
        if (ui / c.travel_limit()).abs() > 1.0 {
            assert_eq!(ai.abs(), 1.0);
        } else {
            assert!((f64::from(*ai) - ui / c.travel_limit()).abs() < 1e-6);
        }
    }
    assert!(u.iter().any(|v| v.abs() > c.travel_limit()), "{u:?}");
}

#[test]
fn preview_longer_than_the_layout_is_a_named_error() {
    let layout = ObsLayout::new(ObsMode::Full, 5).unwrap();
    let e = Lqr::new(
        &VehicleParams::default(),
        DT,
        &CostWeights::default(),
        &layout,
        LqrMode::Preview { steps: 6 },
    );
    assert!(matches!(
        e,
        Err(AgentError::PreviewTooShort {
            got: 5,
            needed: 6,
            ..
        })
    ));
    assert!(matches!(
        LqrMode::parse("lookahead", 5),
        Err(AgentError::InvalidParameter { ref field, .. }) if field == "mode"
    ));
    assert_eq!(
        LqrMode::parse("preview", 5).unwrap(),
        LqrMode::Preview { steps: 5 }
    );
}

#[test]
fn sensor_layout_is_a_named_error() {
    let layout = ObsLayout::new(ObsMode::Sensor, 20).unwrap();
    let e = Lqr::new(
        &VehicleParams::default(),
        DT,
        &CostWeights::default(),
        &layout,
        LqrMode::Frozen,
    );
    assert!(
        matches!(
            e,
            Err(AgentError::MissingBlock {
                block: "state",
                mode: "sensor",
                ..
            })
        ),
        "{e:?}"
    );
}
