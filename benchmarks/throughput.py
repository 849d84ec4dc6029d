"""Env-step throughput of taps-gym, as one table from one run.

Compares, on the same scenario (single-side/zero, full observation, H = 20):
- the native vector env at N = 1, 64, 1024, 4096 on one thread and on all threads;
- gymnasium's SyncVectorEnv over the single env at N = 64;
- a hand-batched NumPy implementation of the same equations at N = 1024;
- the single env's step time.

Every configuration is measured in interleaved rounds (round-robin, rotating order), so
the machine's drift hits all of them alike; the table gives the median, minimum and
maximum rate and the median of the per-round ratios to the baseline (native N = 1024,
one thread, copy=False), and the kernel's rate as a fraction of the store bandwidth
(numpy ``fill`` of the same N × 232 float32 buffer) measured in the same rounds.
Usage: ``python benchmarks/throughput.py [--seconds 6] [--rounds 9]``.

``--against DIR`` compares this build with another one in the same run instead: DIR holds
that build's ``taps_gym`` package (e.g. ``git archive main py/taps_gym`` plus its
``_core.abi3.so``). Each round runs the kernel configurations once under each build, in
separate processes and alternating order, timed by this thread's CPU time, and the table
gives the median of the per-round ratios (this build / the other).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import taps_gym
from _timing import interleaved, rate
from taps_gym.model import linear_system
from taps_gym.vector import FullCarVectorEnv

SCENARIO = "single-side/zero"


RANDOMIZE = {"m_b": ("uniform", 130, 190), "k_s": ("scale", 0.8, 1.2), "c_s": ("scale", 0.8, 1.2)}


def native(
    n: int, threads: int | None, seconds: float, randomize: dict | None = None, copy: bool = True
) -> float:
    env = FullCarVectorEnv(num_envs=n, scenario=SCENARIO, threads=threads, randomize=randomize, copy=copy)
    env.reset(seed=0)
    actions = np.zeros((n, 4), dtype=np.float32)
    return rate(lambda: env.step(actions), n, seconds)


def sync_vector(n: int, seconds: float) -> float:
    env = gym.vector.SyncVectorEnv([lambda: taps_gym.FullCarEnv(scenario=SCENARIO) for _ in range(n)])
    env.reset(seed=0)
    actions = np.zeros((n, 4), dtype=np.float32)
    return rate(lambda: env.step(actions), n, seconds)


class NumpyCars:
    """The same plant, road, preview, observation and reward, hand-batched in NumPy."""

    def __init__(self, n: int, horizon: int = 20):
        sys = linear_system(dt=0.01)
        self.ad, self.bd = sys.Ad.T.copy(), sys.Bd.T.copy()
        self.dk, self.dk1 = (sys.Dd - sys.Gamma1).T.copy(), sys.Gamma1.T.copy()
        self.c = sys.Cd.T.copy()
        self.q = np.array([4e4, 0.04, 4e4, 0.04, 4e4, 0.04])
        self.r = 100.0
        self.n, self.h = n, horizon
        self.delay = 130
        self.x = np.zeros((n, 22))
        self.k = np.zeros(n, dtype=np.int64)
        self.offsets = np.arange(horizon + 2)

    def road(self, steps: np.ndarray) -> np.ndarray:
        """Heights (…, 4) at integer steps: left track bumps, rear delayed by L/v."""

        def left(s):
            x = s * 0.01
            return np.where(x >= 0, 0.05 * (1 - np.cos(2 * np.pi * x / 0.75)), 0.0)

        out = np.zeros((*steps.shape, 4))
        out[..., 0] = left(steps)
        out[..., 2] = left(steps - self.delay)
        return out

    def step(self, u: np.ndarray):
        steps = self.k[:, None] + self.offsets[None, :]
        w = self.road(steps)  # N × (H+2) × 4
        u = np.clip(u, -1, 1) * 0.25
        self.x = self.x @ self.ad + u @ self.bd + w[:, 0] @ self.dk + w[:, 1] @ self.dk1
        self.k += 1
        y = self.x @ self.c
        reward = -((y * y) @ self.q + self.r * (u * u).sum(axis=1))
        ref = np.zeros((self.n, self.h + 1, 6))
        obs = np.concatenate([self.x, ref.reshape(self.n, -1), w[:, 1:].reshape(self.n, -1)], axis=1).astype(
            np.float32
        )
        return obs, reward


def numpy_rate(n: int, seconds: float) -> float:
    cars = NumpyCars(n)
    u = np.zeros((n, 4))
    return rate(lambda: cars.step(u), n, seconds)


def single_step_us(seconds: float) -> float:
    env = taps_gym.FullCarEnv(scenario=SCENARIO)
    env.reset(seed=0)
    a = np.zeros(4, dtype=np.float32)

    def step():
        _, _, _, trunc, _ = env.step(a)
        if trunc:
            env.reset()

    return 1e6 / rate(step, 1, seconds)


def native_runner(
    n: int, threads: int | None, randomize: dict | None = None, copy: bool = True
) -> tuple[Callable[[], object], int]:
    env = FullCarVectorEnv(num_envs=n, scenario=SCENARIO, threads=threads, randomize=randomize, copy=copy)
    env.reset(seed=0)
    actions = np.zeros((n, 4), dtype=np.float32)
    return (lambda: env.step(actions)), n


def store_runner(n: int, dim: int) -> tuple[Callable[[], object], int]:
    """numpy ``fill`` of an N × dim float32 buffer: the store bandwidth, in observations per second."""
    buf = np.empty((n, dim), dtype=np.float32)
    return (lambda: buf.fill(1.0)), n


BASELINE = "native N=1024, 1 thread, copy=False"


def kernel_runners() -> dict[str, tuple[Callable[[], object], int]]:
    """The kernel configurations of a build comparison (``--against``)."""
    dim = FullCarVectorEnv(num_envs=1, scenario=SCENARIO).single_observation_space.shape[0]
    return {
        BASELINE: native_runner(1024, 1, copy=False),
        "native N=1024, 1 thread": native_runner(1024, 1),
        "native N=1024, 1 thread, per-car randomized m_b, k_s, c_s": native_runner(1024, 1, RANDOMIZE),
        "native N=64, 1 thread, nonlinear plant": nonlinear_runner(64),
        "numpy fill of N=1024 observations (store bandwidth)": store_runner(1024, dim),
    }


def nonlinear_runner(n: int) -> tuple[Callable[[], object], int]:
    env = FullCarVectorEnv(num_envs=n, scenario=SCENARIO, threads=1, plant="nonlinear", copy=False)
    env.reset(seed=0)
    actions = np.zeros((n, 4), dtype=np.float32)
    return (lambda: env.step(actions)), n


def compare(against: str, rounds: int, seconds: float) -> None:
    """Kernel rates of this build and of the build in ``against``, alternating in one run."""
    here = os.path.dirname(os.path.abspath(taps_gym.__file__))
    builds = {"this": os.environ.get("PYTHONPATH", ""), "other": against}
    rates: dict[str, dict[str, list[float]]] = {b: {} for b in builds}
    for r in range(rounds):
        for b in list(builds)[r % 2 :] + list(builds)[: r % 2]:
            env = dict(os.environ, PYTHONPATH=builds[b])
            cmd = [sys.executable, os.path.abspath(__file__), "--kernel-round", str(seconds / rounds)]
            out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
            for name, v in json.loads(out.splitlines()[-1]).items():
                rates[b].setdefault(name, []).append(v)
    print(
        f"this build: {here}; other: {against}; {rounds} alternating rounds of {seconds / rounds:.2f} s "
        "of CPU time per configuration (every configuration runs on one thread, so rates are per "
        "CPU second and a busy machine changes them little)\n"
    )
    print("| configuration | this, median env-steps/s | other, median | this / other, median of rounds |")
    print("|---|---:|---:|---:|")
    for name, mine in rates["this"].items():
        other = rates["other"][name]
        ratio = statistics.median(a / b for a, b in zip(mine, other, strict=True))
        print(f"| {name} | {statistics.median(mine):,.0f} | {statistics.median(other):,.0f} | {ratio:.3f} |")
    store = "numpy fill of N=1024 observations (store bandwidth)"
    for b in builds:
        frac = statistics.median(x / y for x, y in zip(rates[b][BASELINE], rates[b][store], strict=True))
        copy = statistics.median(
            x / y for x, y in zip(rates[b][BASELINE], rates[b]["native N=1024, 1 thread"], strict=True)
        )
        print(
            f"{b}: baseline at {frac:.1%} of the store bandwidth; copy=True {copy:.2f}x slower than copy=False"
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=6.0, help="measurement time per configuration")
    p.add_argument("--rounds", type=int, default=9, help="interleaved rounds")
    p.add_argument("--against", metavar="DIR", help="compare the kernel with the taps_gym build in DIR")
    p.add_argument("--kernel-round", type=float, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.kernel_round is not None:
        res = interleaved(kernel_runners(), 1, args.kernel_round, clock=time.thread_time)
        print(json.dumps({name: sp.median for name, sp in res.items()}))
        return
    if args.against:
        compare(args.against, args.rounds, args.seconds)
        return
    cores = os.cpu_count() or 1
    runners: dict[str, tuple[Callable[[], object], int]] = {}
    for n in (1, 64, 1024, 4096):
        runners[f"native N={n}, 1 thread"] = native_runner(n, 1)
        runners[f"native N={n}, {cores} threads"] = native_runner(n, None)
    runners["native N=256, 1 thread, copy=False"] = native_runner(256, 1, copy=False)
    runners[BASELINE] = native_runner(1024, 1, copy=False)
    runners["native N=1024, 1 thread, per-car randomized m_b, k_s, c_s"] = native_runner(1024, 1, RANDOMIZE)
    runners["native N=64, 1 thread, nonlinear plant"] = nonlinear_runner(64)
    dim = FullCarVectorEnv(num_envs=1, scenario=SCENARIO).single_observation_space.shape[0]
    runners["numpy fill of N=1024 observations (store bandwidth)"] = store_runner(1024, dim)
    sync_env = gym.vector.SyncVectorEnv([lambda: taps_gym.FullCarEnv(scenario=SCENARIO) for _ in range(64)])
    sync_env.reset(seed=0)
    zeros64 = np.zeros((64, 4), dtype=np.float32)
    runners["gymnasium SyncVectorEnv over FullCarEnv, N=64"] = (lambda: sync_env.step(zeros64), 64)
    cars, u = NumpyCars(1024), np.zeros((1024, 4))
    runners["hand-batched NumPy, N=1024"] = (lambda: cars.step(u), 1024)
    single = taps_gym.FullCarEnv(scenario=SCENARIO)
    single.reset(seed=0)
    a = np.zeros(4, dtype=np.float32)

    def single_step():
        if single.step(a)[3]:
            single.reset()

    runners["single env (FullCarEnv.step)"] = (single_step, 1)

    res = interleaved(runners, args.rounds, args.seconds)
    base = res[BASELINE]
    print(
        f"scenario {SCENARIO}, full observation ({dim} floats), {cores} cores; {args.rounds} interleaved "
        f"rounds of {args.seconds / args.rounds:.2f} s per configuration\n"
    )
    print("| configuration | env-steps/s, median | min | max | median ratio to baseline |")
    print("|---|---:|---:|---:|---:|")
    for name, sp in res.items():
        ratios = [r / b for r, b in zip(sp.rates, base.rates, strict=True)]
        mark = " (baseline)" if name == BASELINE else ""
        print(
            f"| {name}{mark} | {sp.median:,.0f} | {sp.low:,.0f} | {sp.high:,.0f} | "
            f"{statistics.median(ratios):.3f} |"
        )
    print()

    def ratio(a: str, b: str) -> float:
        return statistics.median(x / y for x, y in zip(res[a].rates, res[b].rates, strict=True))

    store = res["numpy fill of N=1024 observations (store bandwidth)"]
    print(
        f"baseline: {base.median:,.0f} env-steps/s (goal ≥ 10,000,000), "
        f"{ratio(BASELINE, 'numpy fill of N=1024 observations (store bandwidth)'):.1%} of the store bandwidth "
        f"({store.median * dim * 4 / 1e9:.1f} GB/s)"
    )
    print(
        f"copy=True vs copy=False at N=1024, 1 thread: {1 / ratio('native N=1024, 1 thread', BASELINE):.2f}x slower (goal ≤ 1.3x)"
    )
    print(
        f"native baseline vs SyncVectorEnv N=64: {ratio(BASELINE, 'gymnasium SyncVectorEnv over FullCarEnv, N=64'):,.0f}x"
    )
    print(
        f"native baseline vs hand-batched NumPy N=1024: {ratio(BASELINE, 'hand-batched NumPy, N=1024'):,.1f}x"
    )
    print(
        "cost of per-car randomization at N=1024: "
        f"{1 / ratio('native N=1024, 1 thread, per-car randomized m_b, k_s, c_s', 'native N=1024, 1 thread'):.2f}x slower"
    )
    print(f"single env step: {1e6 / res['single env (FullCarEnv.step)'].median:.2f} µs")


if __name__ == "__main__":
    main()
