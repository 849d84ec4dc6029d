//! Per-call latency of an exported policy, one observation at a time: the direct MLP evaluator
//! against tract on the same graph, interleaved in one run (issue 10: ≤ 0.1 ms p99 for a
//! [64, 64] policy in the deploy tick). Also the throughput on batches of 1024 rows (the direct
//! evaluator runs a batch row by row, tract as one graph run).
//!
//!     cargo run --release -p taps-agents --example onnx_latency [-- --calls 20000] [-- --write-64 PATH]
//!
//! `--write-64 PATH` writes the [64, 64] graph (the shipped `sac` export with 64-wide hidden
//! layers of seeded random weights) for `benchmarks/deploy_loop.py --agents PATH`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Instant;

use taps_agents::{Agent, OnnxPolicy};

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Microseconds per call of `p.action` over `calls` calls cycling through `obs` rows.
fn per_call_us(p: &OnnxPolicy, obs: &[f32], calls: usize) -> Vec<f64> {
    let dim = p.obs_dim();
    let rows = obs.len() / dim;
    let mut a = [0f32; 4];
    (0..calls)
        .map(|i| {
            let o = &obs[(i % rows) * dim..(i % rows + 1) * dim];
            let t0 = Instant::now();
            p.action(o, &mut a).unwrap();
            t0.elapsed().as_secs_f64() * 1e6
        })
        .collect()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .map(|i| args[i + 1].clone())
    };
    let calls: usize = flag("--calls").map_or(20_000, |v| v.parse().unwrap());
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../py/taps_gym/data/policies");
    let sac = std::fs::read(format!("{root}/sac/policy.onnx")).unwrap();
    let narrow = common::resize_hidden_layers(&sac, 64, 1);
    if let Some(path) = flag("--write-64") {
        std::fs::write(&path, &narrow).unwrap();
        println!("wrote the [64, 64] graph to {path}");
    }
    let mut state = 7u64;
    let obs: Vec<f32> = (0..64 * 232)
        .map(|_| common::rand_pm1(&mut state) as f32 * 2.0)
        .collect();
    println!("| policy | evaluator | p50 µs | p99 µs | max µs | batch 1024, rows/s |");
    println!("|---|---|---:|---:|---:|---:|");
    for (name, bytes) in [
        ("[64, 64]", narrow.as_slice()),
        ("sac [256, 256]", sac.as_slice()),
    ] {
        let direct = OnnxPolicy::from_bytes(bytes, name).unwrap();
        assert_eq!(direct.backend(), "mlp", "{:?}", direct.tract_reason());
        let tract = direct.clone().tract_only();
        // Interleaved blocks, so both see the same machine load.
        let (mut d, mut t) = (Vec::new(), Vec::new());
        for _ in 0..10 {
            d.extend(per_call_us(&direct, &obs, calls / 10));
            t.extend(per_call_us(&tract, &obs, calls / 10));
        }
        let batch: Vec<f32> = (0..1024)
            .flat_map(|i| obs[(i % 64) * 232..(i % 64 + 1) * 232].to_vec())
            .collect();
        let mut out = vec![0f32; 1024 * 4];
        for (label, mut v, p) in [("direct", d, &direct), ("tract", t, &tract)] {
            v.sort_by(f64::total_cmp);
            let t0 = Instant::now();
            let mut n = 0;
            while t0.elapsed().as_secs_f64() < 0.5 {
                p.action_rows(&batch, &mut out).unwrap();
                n += 1;
            }
            let rate = (n * 1024) as f64 / t0.elapsed().as_secs_f64();
            println!(
                "| {name} | {label} | {:.1} | {:.1} | {:.1} | {:.0} |",
                percentile(&v, 0.5),
                percentile(&v, 0.99),
                v[v.len() - 1],
                rate
            );
        }
    }
}
