"""Share of SB3 PPO and SAC training wall time spent in the env (the goal is under 5 %).

Builds each algorithm exactly as ``taps train`` does (``rl/{algo}.yml`` of the package data, the
paper suite's :class:`taps_gym.train.SuiteVecEnv`, ``VecMonitor`` and the YAML's
``VecNormalize``), puts a timer around the env's ``reset`` and ``step_async``/``step_wait``
(the Rust batch, the SB3 adapters and the suite concatenation), and trains for a few
thousand steps on one torch thread. SAC starts learning after 1 000 steps here (the YAML
says 5 000) so most of the run is spent training, as in a real run.

    .venv/bin/python benchmarks/train_profile.py [--ppo-steps 11264] [--sac-steps 6000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor, VecNormalize
from taps_gym.train import SuiteVecEnv, load_hyperparams, make_model, split_hyperparams


class TimedVecEnv(VecEnvWrapper):
    """Accumulates the wall time spent inside the wrapped VecEnv."""

    def __init__(self, venv):
        super().__init__(venv)
        self.seconds = 0.0
        self.steps = 0

    def reset(self):
        t0 = time.perf_counter()
        obs = self.venv.reset()
        self.seconds += time.perf_counter() - t0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        t0 = time.perf_counter()
        self.venv.step_async(actions)
        self.seconds += time.perf_counter() - t0

    def step_wait(self):
        t0 = time.perf_counter()
        out = self.venv.step_wait()
        self.seconds += time.perf_counter() - t0
        self.steps += self.num_envs
        return out


def profile(algo: str, steps: int, overrides: dict) -> dict:
    hp, path = load_hyperparams(algo, overrides=overrides)
    parts = split_hyperparams(algo, hp, str(path))
    env_kwargs = dict(parts["env_kwargs"])
    timed = TimedVecEnv(SuiteVecEnv("paper", int(parts["n_envs"]), seed=0, **env_kwargs))
    venv = VecMonitor(timed)
    if parts["normalize"] is not None:
        venv = VecNormalize(venv, **parts["normalize"])
    model = make_model(parts, venv, seed=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - t0
    return {
        "algo": algo,
        "n_envs": timed.num_envs,
        "steps": model.num_timesteps,
        "wall_s": wall,
        "env_s": timed.seconds,
        "share": timed.seconds / wall,
        "us_per_env_step": 1e6 * timed.seconds / max(timed.steps, 1),
        "steps_per_s": model.num_timesteps / wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ppo-steps", type=int, default=11_264, help="2 PPO updates of 22 x 256 steps")
    ap.add_argument("--sac-steps", type=int, default=6_000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = [
        profile("ppo", args.ppo_steps, {}),
        profile("sac", args.sac_steps, {"learning_starts": 1000}),
    ]
    print(
        f"{'algo':<5} {'envs':>4} {'steps':>7} {'wall s':>7} {'env s':>6} {'env share':>9} {'µs/car-step':>11} {'steps/s':>8}"
    )
    for r in rows:
        print(
            f"{r['algo']:<5} {r['n_envs']:>4} {r['steps']:>7} {r['wall_s']:>7.2f} {r['env_s']:>6.2f} "
            f"{100 * r['share']:>8.2f}% {r['us_per_env_step']:>11.2f} {r['steps_per_s']:>8.0f}"
        )
    worst = max(r["share"] for r in rows)
    print(f"goal: env share < 5% -> {'met' if worst < 0.05 else 'NOT met'} (worst {100 * worst:.2f}%)")


if __name__ == "__main__":
    main()
