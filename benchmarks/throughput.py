"""Env-step throughput of taps-gym, as one table from one run.

Compares, on the same scenario (single-side/zero, full observation, H = 20):
- the native vector env at N = 1, 64, 1024, 4096 on one thread and on all threads;
- gymnasium's SyncVectorEnv over the single env at N = 64;
- a hand-batched NumPy implementation of the same equations at N = 1024;
- the single env's step time.

Ratios are against baselines measured in the same run (the machines are shared
and noisy). Usage: ``python benchmarks/throughput.py [--seconds 1.0]``.
"""

from __future__ import annotations

import argparse
import os

import gymnasium as gym
import numpy as np
import taps_gym
from _timing import rate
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=1.5, help="measurement time per row")
    args = p.parse_args()
    cores = os.cpu_count() or 1
    rows = []
    for n in (1, 64, 1024, 4096):
        rows.append((f"native vector env, N={n}, 1 thread", native(n, 1, args.seconds)))
        rows.append((f"native vector env, N={n}, {cores} threads", native(n, None, args.seconds)))
    rows.append(("native vector env, N=256, 1 thread, copy=False", native(256, 1, args.seconds, copy=False)))
    rows.append(
        ("native vector env, N=1024, 1 thread, copy=False", native(1024, 1, args.seconds, copy=False))
    )
    rows.append(
        (
            "native vector env, N=1024, 1 thread, per-car randomized m_b, k_s, c_s",
            native(1024, 1, args.seconds, RANDOMIZE),
        )
    )
    sync = sync_vector(64, args.seconds)
    rows.append(("gymnasium SyncVectorEnv over FullCarEnv, N=64", sync))
    npy = numpy_rate(1024, args.seconds)
    rows.append(("hand-batched NumPy, N=1024", npy))
    single = single_step_us(args.seconds)
    best_1024 = max(
        dict(rows)[k]
        for k in ("native vector env, N=1024, 1 thread", "native vector env, N=1024, 1 thread, copy=False")
    )
    best_any = max(r for _, r in rows)
    print(f"scenario {SCENARIO}, full observation (232 floats), {cores} cores\n")
    print("| configuration | env-steps/s |")
    print("|---|---:|")
    for name, r in rows:
        print(f"| {name} | {r:,.0f} |")
    print(f"| single env step | {single:.2f} µs |")
    print()
    print(
        f"native N=1024 1 thread vs SyncVectorEnv N=64: {best_1024 / sync:,.0f}x (best native: {best_any / sync:,.0f}x)"
    )
    print(f"native N=1024 1 thread vs NumPy N=1024:       {best_1024 / npy:,.1f}x")
    randomized = dict(rows)["native vector env, N=1024, 1 thread, per-car randomized m_b, k_s, c_s"]
    print(f"cost of per-car randomization at N=1024:      {best_1024 / randomized:,.2f}x slower")


if __name__ == "__main__":
    main()
