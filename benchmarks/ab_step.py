"""Compares the batched step of two builds of the extension in one process.

Runs in separate processes (``throughput.py --against``) see this shared VM change speed between
them by ±10 %. This script loads both ``_core`` builds into one process under two module names.
It alternates rounds of ``calls`` steps between them, and the order flips every round. The
table gives each build's minimum and median µs per call and the median of the per-round ratios
(other / this: above 1 means this build is faster). A build compared with itself gives
1.00 ± 0.01 at 1 500 rounds.

Usage: ``python benchmarks/ab_step.py OTHER_CORE_SO [--this THIS_CORE_SO] [--rounds 1500]
[--calls 20] [--fields]``. OTHER_CORE_SO is the other build's ``taps_gym/_core.abi3.so``, e.g.
unzipped from its wheel; THIS_CORE_SO (default: the installed ``taps_gym._core``) lets two builds
be compared without installing either, e.g. ``target/release/lib_core.so`` from
``cargo build --release -p taps-py``.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import time
from pathlib import Path
from types import ModuleType

import numpy as np
import taps_gym._core as this_core

SCENARIO = "single-side/zero"


def load(name: str, path: Path) -> ModuleType:
    """Imports the extension at ``path`` as module ``name`` (its init function is ``PyInit__core``)."""
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"not an extension module: {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def stepper(core: ModuleType, n: int, fields: bool):
    """One build's batch and a function that times ``calls`` steps of it, µs per call."""
    sim = core.Sim({"scenario": SCENARIO, "num_envs": n, "autoreset": "next_step", "threads": 1})
    obs = np.zeros((n, sim.obs_dim), np.float32)
    stats = np.zeros((n, 30))
    done = np.zeros(n, np.uint8)
    sim.reset(list(range(n)), obs)
    actions = np.zeros((n, 4), np.float32)
    counts = np.zeros((n, 6), np.int64)
    # Older builds took the fields (and `done`) or the counts as arguments.
    signature = core.Sim.step_fields.__text_signature__ or ""
    takes_masks, takes_counts = "reward" in signature, "counts" in signature

    def run(calls: int) -> float:
        t = time.perf_counter()
        for _ in range(calls):
            if fields and takes_masks:
                # As the vector env of such a build calls it: fresh field arrays every step.
                reward, term, trunc = np.empty(n), np.empty(n, bool), np.empty(n, bool)
                sim.step_fields(actions, obs, stats, done, reward, term, trunc, counts)
            elif fields and takes_counts:
                sim.step_fields(actions, obs, stats, counts)
            elif fields:
                sim.step_fields(actions, obs, stats)
            else:
                sim.step(actions, obs, stats, done)
        return (time.perf_counter() - t) / calls * 1e6

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("other", type=Path, help="the other build's _core.abi3.so")
    parser.add_argument("--this", type=Path, help="this build's _core.abi3.so (default: the installed one)")
    parser.add_argument("--rounds", type=int, default=1500)
    parser.add_argument("--calls", type=int, default=20, help="steps per round and build")
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--fields", action="store_true", help="time step_fields, as the vector env does")
    args = parser.parse_args()
    this = this_core if args.this is None else load("taps_gym_this._core", args.this)
    this_run = stepper(this, args.num_envs, args.fields)
    other_run = stepper(load("taps_gym_other._core", args.other), args.num_envs, args.fields)
    this_t, other_t, ratios = [], [], []
    for r in range(args.rounds):
        if r % 2:
            a, b = this_run(args.calls), other_run(args.calls)
        else:
            b, a = other_run(args.calls), this_run(args.calls)
        this_t.append(a)
        other_t.append(b)
        ratios.append(b / a)
    q = statistics.quantiles(ratios, n=4)
    call = "step_fields" if args.fields else "step"
    print(f"N = {args.num_envs}, one thread, {args.rounds} rounds of {args.calls} `{call}` calls per build")
    print("| build | min µs/call | median µs/call |\n|---|---:|---:|")
    print(
        f"| this ({Path(this.__file__ or '').parent}) | {min(this_t):.1f} | {statistics.median(this_t):.1f} |"
    )
    print(f"| other ({args.other.parent}) | {min(other_t):.1f} | {statistics.median(other_t):.1f} |")
    print(
        f"other / this, median of rounds: {statistics.median(ratios):.3f} (quartiles {q[0]:.3f}, {q[2]:.3f})"
    )


if __name__ == "__main__":
    main()
