//! Helpers shared by the integration tests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use nalgebra::{DMatrix, DVector};
use taps_agents::ControlModel;
use taps_env_core::model::{NU, NW, NX, NY};
use taps_env_core::{CostWeights, ObsLayout, VehicleParams};

/// The default model at 100 Hz.
pub fn default_model() -> ControlModel {
    ControlModel::new(&VehicleParams::default(), 0.01, &CostWeights::default()).unwrap()
}

/// Builds a full-mode observation (SI) from x, reference rows and road rows.
pub fn make_obs(layout: &ObsLayout, x: &[f64], reference: &[f64], road: &[f64]) -> Vec<f32> {
    let mut obs = vec![0.0f32; layout.dim];
    let s = layout.block("state").unwrap();
    for j in 0..NX {
        obs[s.start + j] = x[j] as f32;
    }
    let r = layout.block("reference").unwrap();
    for (i, v) in reference.iter().take(r.len()).enumerate() {
        obs[r.start + i] = *v as f32;
    }
    let w = layout.block("road").unwrap();
    for (i, v) in road.iter().take(w.len()).enumerate() {
        obs[w.start + i] = *v as f32;
    }
    obs
}

/// `rows` copies of a constant row.
pub fn repeat_row(row: &[f64], rows: usize) -> Vec<f64> {
    (0..rows).flat_map(|_| row.iter().copied()).collect()
}

/// A deterministic pseudo-random number in [-1, 1) (splitmix64).
pub fn rand_pm1(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

/// One step of the internal model (eq. 9): x⁺ = A x + B u + D w.
pub fn model_step(cm: &ControlModel, x: &[f64], u: &[f64], w: &[f64]) -> Vec<f64> {
    let m = &cm.model;
    let xn = &m.ad * DVector::from_column_slice(x)
        + &m.bd * DVector::from_column_slice(u)
        + &m.dd * DVector::from_column_slice(w);
    xn.as_slice().to_vec()
}

/// The MPC cost Σ_{i=1..N} e(k+i)ᵀQe(k+i) + Σ_{i=0..N−1} uᵀRu of a plan, by simulation.
pub fn horizon_cost(
    cm: &ControlModel,
    x: &[f64],
    reference: &[f64],
    road: &[f64],
    plan: &[f64],
) -> f64 {
    let n = plan.len() / NU;
    let mut xs = x.to_vec();
    let mut j = 0.0;
    for i in 0..n {
        let u = &plan[NU * i..NU * (i + 1)];
        xs = model_step(cm, &xs, u, &road[NW * i..NW * (i + 1)]);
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
}

/// Max |a − b| over two slices.
pub fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Relative Frobenius distance ‖a − b‖ / max(‖a‖, ‖b‖, tiny).
pub fn rel_diff(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).norm() / a.norm().max(b.norm()).max(1e-300)
}

/// From a small random state, MPC's first move equals LQR's to 1e-6 (unconstrained, nonzero);
/// returns that move.
pub fn assert_first_move_matches_lqr(
    lqr: &taps_agents::Lqr,
    mpc: &mut taps_agents::Mpc,
    reference: &[f64],
    road: &[f64],
) -> [f64; NU] {
    let x = first_move_state();
    let ul = lqr.control(&x, reference, road).unwrap();
    let step = mpc.solve(&x, reference, road).unwrap();
    assert_eq!(step.status, taps_agents::MpcStatus::Unconstrained);
    let d = max_abs_diff(&ul, &step.u);
    assert!(d < 1e-6, "MPC {:?} vs LQR {ul:?}: {d}", step.u);
    assert!(
        ul.iter().any(|v| v.abs() > 1e-4),
        "the test needs a nonzero move: {ul:?}"
    );
    ul
}

/// The small random state used by [`assert_first_move_matches_lqr`].
pub fn first_move_state() -> Vec<f64> {
    let mut st = 21u64;
    (0..NX).map(|_| 0.002 * rand_pm1(&mut st)).collect()
}

/// Rewrites an exported MLP policy (`ModelProto` bytes) to hidden layers of `width` units with
/// pseudo-random weights (uniform ±1/√fan-in, as a fresh torch layer): the same graph, ops and
/// normalization as the export, for timing and checking a width we do not ship.
pub fn resize_hidden_layers(bytes: &[u8], width: usize, seed: u64) -> Vec<u8> {
    use prost::Message;
    let mut proto = tract_onnx::pb::ModelProto::decode(bytes).unwrap();
    let graph = proto.graph.as_mut().unwrap();
    let dense: Vec<(String, String)> = graph
        .node
        .iter()
        .filter(|n| n.op_type == "Gemm")
        .map(|n| (n.input[1].clone(), n.input[2].clone()))
        .collect();
    assert!(dense.len() >= 2, "not an MLP: {} Gemm nodes", dense.len());
    let mut state = seed;
    let last = dense.len() - 1;
    for (i, (weight, bias)) in dense.iter().enumerate() {
        let init = |name: &str| {
            graph
                .initializer
                .iter()
                .position(|t| t.name == name)
                .unwrap()
        };
        let (wi, bi) = (init(weight), init(bias));
        // Gemm weights are (out, in) with transB=1, as torch exports them.
        let dims = graph.initializer[wi].dims.clone();
        let out = if i == last { dims[0] } else { width as i64 };
        let fan_in = if i == 0 { dims[1] } else { width as i64 };
        let bound = 1.0 / (fan_in as f64).sqrt();
        let mut fill = |t: &mut tract_onnx::pb::TensorProto, shape: Vec<i64>| {
            let n: i64 = shape.iter().product();
            t.dims = shape;
            t.float_data.clear();
            t.raw_data = (0..n)
                .flat_map(|_| ((rand_pm1(&mut state) * bound) as f32).to_le_bytes())
                .collect();
        };
        fill(&mut graph.initializer[wi], vec![out, fan_in]);
        fill(&mut graph.initializer[bi], vec![out]);
    }
    proto.encode_to_vec()
}
