"""Speed of the exported policies: ``OnnxPolicy`` (tract, Rust) against SB3's ``predict`` (torch CPU).

For each shipped policy with a ``policy.onnx`` (default: ppo and sac), in one run:

- single observation: median and p99 latency of one ``predict(obs)`` call (µs), and the ratio
  SB3 / ONNX (the goal: ONNX ≤ 20 µs and ≥ 5× faster);
- batch 1024: observations per second of one ``predict(batch)`` call, and the ratio ONNX / SB3
  (the goal: ≥ 1, no slower).

Observations are real ones (a passive episode of iso-c/zero) so VecNormalize and the action clip
see their usual inputs. Both paths run with the same thread count (``--threads``, default 1, the
deploy loop's case); torch's is set with ``torch.set_num_threads``. Nothing is asserted: the
numbers are printed as one Markdown table. Usage: ``python benchmarks/onnx.py [--quick] [--threads N]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np


def latencies(fn, obs: np.ndarray, seconds: float) -> list[float]:
    """Per-call seconds of ``fn(obs[i])`` cycling over the rows, after a warm-up."""
    for i in range(50):
        fn(obs[i % len(obs)])
    out, t_end, i = [], time.perf_counter() + seconds, 0
    while time.perf_counter() < t_end:
        o = obs[i % len(obs)]
        t0 = time.perf_counter()
        fn(o)
        out.append(time.perf_counter() - t0)
        i += 1
    return out


def throughput(fn, batch: np.ndarray, seconds: float) -> float:
    """Observations per second of ``fn(batch)``: the best of 3 windows after a warm-up."""
    for _ in range(3):
        fn(batch)
    best = 0.0
    for _ in range(3):
        n, t0 = 0, time.perf_counter()
        while (dt := time.perf_counter() - t0) < seconds / 3:
            fn(batch)
            n += 1
        best = max(best, n * len(batch) / dt)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short windows (a smoke run)")
    ap.add_argument("--threads", type=int, default=1, help="threads for torch and rayon")
    ap.add_argument("--policies", default="ppo,sac")
    args = ap.parse_args()
    os.environ.setdefault("RAYON_NUM_THREADS", str(args.threads))
    import torch

    torch.set_num_threads(args.threads)
    from taps_gym.agents import OnnxPolicy
    from taps_gym.scenarios import load_suite
    from taps_gym.train import load_policy, shipped_policies

    secs = 0.5 if args.quick else 3.0
    rows = []
    for name in args.policies.split(","):
        d = shipped_policies()[name]
        onnx_policy, sb3 = OnnxPolicy(d / "policy.onnx"), load_policy(d)
        spec = load_suite("paper")["iso-c/zero"]
        env = spec.make_vec(num_envs=8, **onnx_policy.env_options)
        obs, _ = env.reset(seed=list(range(8)))
        seen = []
        for _ in range(160):
            seen.append(obs.copy())
            obs, *_ = env.step(np.zeros((8, 4), dtype=np.float32))
        env.close()
        real = np.concatenate(seen).astype(np.float32)
        batch = np.ascontiguousarray(np.resize(real, (1024, real.shape[1])))

        def sb3_predict(o, sb3=sb3):
            return sb3.predict(o, deterministic=True)

        single = {}
        for label, fn in (("onnx", onnx_policy.predict), ("sb3", sb3_predict)):
            lat = latencies(fn, real, secs)
            single[label] = (statistics.median(lat) * 1e6, float(np.percentile(lat, 99)) * 1e6)
        thr = {
            label: throughput(fn, batch, secs)
            for label, fn in (("onnx", onnx_policy.predict), ("sb3", sb3_predict))
        }
        err = float(np.abs(onnx_policy.predict(batch)[0] - sb3_predict(batch)[0]).max())
        rows.append((name, single, thr, err))

    print(
        f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores, threads={args.threads}, torch {torch.__version__}\n"
    )
    print(
        "| policy | single obs ONNX p50 / p99 (µs) | SB3 p50 / p99 (µs) | SB3 / ONNX | batch 1024 ONNX (obs/s) | SB3 (obs/s) | ONNX / SB3 | max abs diff |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, single, thr, err in rows:
        o, s = single["onnx"], single["sb3"]
        print(
            f"| {name} | {o[0]:.1f} / {o[1]:.1f} | {s[0]:.1f} / {s[1]:.1f} | {s[0] / o[0]:.1f}× "
            f"| {thr['onnx']:.3g} | {thr['sb3']:.3g} | {thr['onnx'] / thr['sb3']:.2f}× | {err:.1g} |"
        )


if __name__ == "__main__":
    main()
