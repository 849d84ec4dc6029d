#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

//! `OnnxPolicy` on the shipped exports (`py/taps_gym/data/policies/*/policy.onnx`): metadata, batch
//! consistency, the agent trait, and the named errors for bad files and bad observations.
//! That its actions equal onnxruntime's and SB3's is checked from Python (tests/test_onnx.py).

use std::path::PathBuf;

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
        let mut one = [0f32; 4];
        let mut moved = 0.0f32;
        for (r, o) in obs.chunks(p.obs_dim()).enumerate() {
            p.action(o, &mut one).unwrap();
            for j in 0..4 {
                let (a, b) = (one[j], batch[r * 4 + j]);
                assert!(
                    (a - b).abs() <= 1e-6,
                    "{name} row {r} action {j}: {a} vs {b}"
                );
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
