#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

//! `OnnxPolicy` on the shipped exports (`py/taps_gym/data/policies/*/policy.onnx`): metadata, batch
//! consistency, the agent trait, and the named errors for bad files and bad observations.
//! The direct MLP evaluator against tract on the same graphs, and its fallback to tract. That the actions equal onnxruntime's and SB3's is checked from Python
//! (tests/test_onnx.py).

use std::path::PathBuf;

mod common;

use prost::Message;
use taps_agents::{act_batch, Agent, AgentError, OnnxPolicy};
use taps_env_core::{ObsLayout, ObsMode};
use tract_onnx::pb::ModelProto;

fn shipped(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("py/taps_gym/data/policies")
        .join(name)
        .join("policy.onnx")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("taps-onnx-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Deterministic pseudo-random observations in [-2, 2] (a small LCG; no RNG crate needed).
fn observations(rows: usize, dim: usize, seed: u64) -> Vec<f32> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..rows * dim)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0
        })
        .collect()
}

#[test]
fn shipped_exports_declare_their_observation() {
    for (name, suite) in [
        ("ppo", "paper"),
        ("sac", "paper"),
        ("ppo-robust", "robustness"),
    ] {
        let p = OnnxPolicy::load(shipped(name)).unwrap();
        let m = p.meta();
        let layout = ObsLayout::new(ObsMode::Full, 20).unwrap();
        assert_eq!(m.obs_dim, layout.dim, "{name}");
        assert_eq!(
            (m.obs_mode, m.preview_steps, m.scaled),
            (ObsMode::Full, 20, true)
        );
        assert_eq!(m.action_dim, 4);
        assert!(
            m.suites.iter().any(|s| s == suite),
            "{name}: {:?}",
            m.suites
        );
        // Every shipped policy starts from a distilled student: frozen observation statistics
        // in the graph.
        assert_eq!(m.obs_normalization, "vecnormalize", "{name}");
        assert_eq!(p.obs_dim(), 232);
    }
}

#[test]
fn batch_rows_equal_single_observations_and_stay_in_the_action_box() {
    for name in ["ppo", "sac"] {
        let p = OnnxPolicy::load(shipped(name)).unwrap();
        let rows = 37;
        let obs = observations(rows, p.obs_dim(), 7);
        let mut batch = vec![0f32; rows * 4];
        p.action_rows(&obs, &mut batch).unwrap();
        assert_eq!(p.backend(), "mlp", "{name}: {:?}", p.tract_reason());
        let mut one = [0f32; 4];
        let mut moved = 0.0f32;
        for (r, o) in obs.chunks(p.obs_dim()).enumerate() {
            p.action(o, &mut one).unwrap();
            // Bit for bit: a row's action does not depend on the batch it came in.
            assert_eq!(one, batch[r * 4..r * 4 + 4], "{name} row {r}");
            for j in 0..4 {
                let a = one[j];
                assert!(
                    (-1.0..=1.0).contains(&a),
                    "{name}: action {a} outside [-1, 1]"
                );
                moved = moved.max(a.abs());
            }
        }
        // Not a constant graph: the actions depend on the observation.
        assert!(moved > 1e-3, "{name}: all actions ~0");
        let first = &batch[..4];
        assert!(
            batch.chunks(4).any(|a| a != first),
            "{name}: every row gave the same action"
        );
    }
}

#[test]
fn agent_trait_batches_match_action_rows() {
    let p = OnnxPolicy::load(shipped("sac")).unwrap();
    let rows = 8;
    let obs = observations(rows, p.obs_dim(), 3);
    let mut want = vec![0f32; rows * 4];
    p.action_rows(&obs, &mut want).unwrap();
    let mut agents = vec![p.clone(); rows];
    let mut got = vec![0f32; rows * 4];
    act_batch(&mut agents, &obs, &mut got).unwrap();
    for (a, b) in got.iter().zip(&want) {
        assert!((a - b).abs() <= 1e-6, "{a} vs {b}");
    }
    assert_eq!(agents[0].name(), "ONNX");
}

#[test]
fn wrong_observations_are_named_errors() {
    let mut p = OnnxPolicy::load(shipped("sac")).unwrap();
    let mut a = [0f32; 4];
    match p.act(&[0.0; 231], &mut a) {
        Err(AgentError::Shape {
            field: "obs",
            expected,
            ..
        }) => assert!(expected.contains("232")),
        other => panic!("expected a Shape error for obs, got {other:?}"),
    }
    let mut obs = observations(1, 232, 1);
    obs[5] = f32::NAN;
    match p.act(&obs, &mut a) {
        Err(AgentError::NonFinite { block, index, .. }) => {
            assert_eq!((block, index), ("state", 5));
        }
        other => panic!("expected NonFinite, got {other:?}"),
    }
    let obs = observations(2, 232, 1);
    let mut short = [0f32; 4];
    assert!(matches!(
        p.action_rows(&obs, &mut short),
        Err(AgentError::Shape { field: "obs", .. })
    ));
}

#[test]
fn bad_files_are_named_errors() {
    let bytes = std::fs::read(shipped("sac")).unwrap();
    // Missing file.
    match OnnxPolicy::load(tmp("does-not-exist.onnx")) {
        Err(AgentError::OnnxFile { path, .. }) => assert!(path.ends_with("does-not-exist.onnx")),
        other => panic!("expected OnnxFile, got {other:?}"),
    }
    // Truncated at several points: never a panic, always OnnxFile.
    for cut in [
        0usize,
        10,
        bytes.len() / 3,
        bytes.len() / 2,
        bytes.len() - 7,
    ] {
        let p = tmp(&format!("truncated-{cut}.onnx"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        match OnnxPolicy::load(&p) {
            Err(AgentError::OnnxFile { .. }) => {}
            other => panic!("cut at {cut}: expected OnnxFile, got {other:?}"),
        }
    }
    // Not ONNX at all.
    assert!(matches!(
        OnnxPolicy::from_bytes(b"PK\x03\x04 this is a zip, not a model", "model.zip"),
        Err(AgentError::OnnxFile { .. })
    ));
    // A valid graph without the export's metadata: its normalization is unknown.
    let mut proto = ModelProto::decode(bytes.as_slice()).unwrap();
    proto.metadata_props.clear();
    match OnnxPolicy::from_bytes(&proto.encode_to_vec(), "bare.onnx") {
        Err(AgentError::OnnxMetadata { key, .. }) => assert_eq!(key, "taps.format"),
        other => panic!("expected OnnxMetadata, got {other:?}"),
    }
    // Metadata that lies about the input width.
    let mut proto = ModelProto::decode(bytes.as_slice()).unwrap();
    for e in proto.metadata_props.iter_mut() {
        if e.key == "taps.obs_dim" {
            e.value = "231".into();
        }
    }
    match OnnxPolicy::from_bytes(&proto.encode_to_vec(), "lying.onnx") {
        Err(AgentError::OnnxFile { detail, .. }) => assert!(detail.contains("231"), "{detail}"),
        Err(AgentError::OnnxMetadata { key, .. }) => assert_eq!(key, "taps.obs_dim"),
        other => panic!("expected a named error, got {other:?}"),
    }
    // The normalization key removed alone is named.
    let mut proto = ModelProto::decode(bytes.as_slice()).unwrap();
    proto
        .metadata_props
        .retain(|e| e.key != "taps.obs_normalization");
    match OnnxPolicy::from_bytes(&proto.encode_to_vec(), "no-norm.onnx") {
        Err(AgentError::OnnxMetadata { key, .. }) => assert_eq!(key, "taps.obs_normalization"),
        other => panic!("expected OnnxMetadata, got {other:?}"),
    }
}

/// The largest |a − b| between the direct evaluator and tract over `rows` observations.
fn direct_vs_tract(bytes: &[u8], name: &str, rows: usize) -> f32 {
    let direct = OnnxPolicy::from_bytes(bytes, name).unwrap();
    assert_eq!(
        direct.backend(),
        "mlp",
        "{name}: {:?}",
        direct.tract_reason()
    );
    let tract = direct.clone().tract_only();
    assert_eq!(tract.backend(), "tract");
    let dim = direct.obs_dim();
    // Observations at the scales a car produces and far beyond (the graph clips them).
    let mut obs = observations(rows, dim, 11);
    for (r, row) in obs.chunks_mut(dim).enumerate() {
        let scale = 10f32.powi((r % 5) as i32 - 2);
        row.iter_mut().for_each(|v| *v *= scale);
    }
    let (mut a, mut b) = ([0f32; 4], [0f32; 4]);
    let mut worst = 0f32;
    let mut moved = 0f32;
    for row in obs.chunks(dim) {
        direct.action(row, &mut a).unwrap();
        tract.action(row, &mut b).unwrap();
        for j in 0..4 {
            worst = worst.max((a[j] - b[j]).abs());
            moved = moved.max((a[j] - a[0]).abs());
        }
    }
    assert!(
        moved > 1e-4,
        "{name}: the actions do not depend on the observation"
    );
    // A batch: tract as one graph run, the direct evaluator row by row.
    let (mut da, mut ta) = (vec![0f32; rows * 4], vec![0f32; rows * 4]);
    direct.action_rows(&obs, &mut da).unwrap();
    tract.action_rows(&obs, &mut ta).unwrap();
    for (x, y) in da.iter().zip(&ta) {
        worst = worst.max((x - y).abs());
    }
    worst
}

#[test]
fn direct_evaluator_runs_the_shipped_policies_as_tract_does() {
    for name in ["ppo", "sac", "ppo-robust", "ppo-mpc"] {
        let bytes = std::fs::read(shipped(name)).unwrap();
        let worst = direct_vs_tract(&bytes, name, 200);
        // tract sums in another order, with fused multiply-adds: ~1e-6 apart on these graphs.
        assert!(worst <= 1e-5, "{name}: direct vs tract differ by {worst}");
    }
}

#[test]
fn direct_evaluator_matches_tract_at_other_widths() {
    let bytes = std::fs::read(shipped("sac")).unwrap();
    for (width, seed) in [(64, 1u64), (17, 2), (300, 3)] {
        let resized = common::resize_hidden_layers(&bytes, width, seed);
        let worst = direct_vs_tract(&resized, &format!("sac-{width}"), 100);
        assert!(
            worst <= 1e-5,
            "width {width}: direct vs tract differ by {worst}"
        );
    }
}

/// The shipped policy `name` with `edit` applied to its first `op` node.
fn edit_first(name: &str, op: &str, edit: impl FnOnce(&mut tract_onnx::pb::NodeProto)) -> Vec<u8> {
    let bytes = std::fs::read(shipped(name)).unwrap();
    let mut proto = ModelProto::decode(bytes.as_slice()).unwrap();
    let graph = proto.graph.as_mut().unwrap();
    edit(graph.node.iter_mut().find(|n| n.op_type == op).unwrap());
    proto.encode_to_vec()
}

#[test]
fn a_graph_the_direct_evaluator_cannot_read_stays_on_tract() {
    // `Softplus` is an op tract runs and the direct evaluator does not.
    let softplus = edit_first("ppo", "Tanh", |tanh| tanh.op_type = "Softplus".into());
    let p = OnnxPolicy::from_bytes(&softplus, "softplus.onnx").unwrap();
    assert_eq!(p.backend(), "tract");
    assert_eq!(p.tract_reason(), Some("op Softplus"));
    let mut a = [0f32; 4];
    p.action(&observations(1, p.obs_dim(), 5), &mut a).unwrap();
    assert!(a.iter().all(|v| v.is_finite() && v.abs() <= 1.0), "{a:?}");
    // Batches of one and of many agree on tract too.
    let obs = observations(3, p.obs_dim(), 5);
    let mut rows = [0f32; 12];
    p.action_rows(&obs, &mut rows).unwrap();
    for (row, o) in rows.chunks(4).zip(obs.chunks(p.obs_dim())) {
        p.action(o, &mut a).unwrap();
        for (x, y) in row.iter().zip(&a) {
            assert!((x - y).abs() <= 1e-6, "{x} vs {y}");
        }
    }
}

#[test]
fn gemm_alpha_is_honoured() {
    // A Gemm with alpha = 0.5: the evaluator must scale as tract does to agree with it.
    let bytes = std::fs::read(shipped("sac")).unwrap();
    let halved = edit_first("sac", "Gemm", |gemm| {
        gemm.attribute.retain(|a| a.name != "alpha");
        gemm.attribute.push(tract_onnx::pb::AttributeProto {
            name: "alpha".into(),
            f: 0.5,
            r#type: 1,
            ..Default::default()
        });
    });
    let worst = direct_vs_tract(&halved, "alpha.onnx", 50);
    assert!(worst <= 1e-5, "alpha: {worst}");
    let original = OnnxPolicy::from_bytes(&bytes, "sac").unwrap();
    let changed = OnnxPolicy::from_bytes(&halved, "alpha.onnx").unwrap();
    let obs = observations(1, original.obs_dim(), 9);
    let (mut a, mut b) = ([0f32; 4], [0f32; 4]);
    original.action(&obs, &mut a).unwrap();
    changed.action(&obs, &mut b).unwrap();
    assert_ne!(a, b, "alpha must change the action");
}
