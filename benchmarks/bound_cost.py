"""The cost of the clairvoyant bound J* against the cost of running the MPC agent, per suite.

The goal (the leaderboard issue): computing every scenario's and seed's J* costs at most 2x
running ``mpc`` on the same suite. Both are measured in this run, scenario by scenario and
alternating, on the same seeds, with a fresh bound cache, as wall time of this process (the
bound's seeds run in parallel on the rayon pool, as in the leaderboard; ``--threads 1`` makes
both single-threaded).

    python benchmarks/bound_cost.py [--suite paper] [--seeds 5] [--threads N]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from taps_gym.bound import clairvoyant_bound
from taps_gym.leaderboard import evaluate
from taps_gym.registry import resolve_agent
from taps_gym.scenarios import load_suite


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", default="paper")
    p.add_argument("--seeds", type=int, default=None, help="seeds 0..n-1 (default: the suite's)")
    p.add_argument("--threads", type=int, default=None, help="the bound's threads (default: all)")
    args = p.parse_args()
    os.environ["TAPS_CACHE_DIR"] = tempfile.mkdtemp(prefix="taps-bound-bench-")
    suite = load_suite(args.suite)
    mpc = resolve_agent("mpc")
    print(f"suite {suite.name}: J* (fresh) against the mpc agent, wall seconds, same seeds")
    print(f"{'scenario':20s} {'seeds':>5s} {'J*':>8s} {'mpc':>8s} {'ratio':>6s}  methods")
    total_b = total_m = 0.0
    for spec in suite:
        seeds = list(range(args.seeds or spec.seeds))
        t0 = time.perf_counter()
        b = clairvoyant_bound(spec, seeds, threads=args.threads)
        tb = time.perf_counter() - t0
        t0 = time.perf_counter()
        evaluate(spec, mpc, seeds)
        tm = time.perf_counter() - t0
        total_b, total_m = total_b + tb, total_m + tm
        methods = ",".join(sorted(set(b.method)))
        print(f"{spec.key:20s} {len(seeds):5d} {tb:8.2f} {tm:8.2f} {tb / tm:6.2f}  {methods}")
    print(f"{'total':20s} {'':5s} {total_b:8.2f} {total_m:8.2f} {total_b / total_m:6.2f}  (goal: <= 2)")


if __name__ == "__main__":
    main()
