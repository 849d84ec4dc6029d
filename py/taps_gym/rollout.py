"""Run an agent on a scenario for whole episodes, one batch of seeds at a time.

Every evaluation (``taps demo``, ``taps paper``, the leaderboard) goes through
:func:`rollout`, so they all record the same signals the same way.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from taps_gym.scenarios import ScenarioSpec

#: The per-step info entries a trajectory records.
INFO_KEYS = (
    "y", "reference", "road", "u", "cost_tracking", "cost_control", "clipped", "saturated_travel",
    "saturated_speed", "lateral_acc",
)  # fmt: skip


class Policy(Protocol):
    """SB3's call shape: every agent (Passive, LQR, MPC, an SB3 model) has it."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ): ...


@dataclass
class Trajectory:
    """Signals of one batch of episodes: arrays are (steps, num_envs, ...) after the initial state."""

    scenario: str
    seeds: list[int]
    t: np.ndarray
    y: np.ndarray
    reference: np.ndarray
    road: np.ndarray
    u: np.ndarray
    reward: np.ndarray
    cost_tracking: np.ndarray
    cost_control: np.ndarray
    clipped: np.ndarray
    saturated_travel: np.ndarray
    saturated_speed: np.ndarray
    actuator: np.ndarray
    step_seconds: np.ndarray
    lateral_acc: np.ndarray
    #: Per env, the step at which the car left its validity envelope (the nonlinear plant's
    #: termination, docs/model.md), or −1; the env's later steps are a fresh episode.
    terminated_step: np.ndarray

    @property
    def cost(self) -> np.ndarray:
        """Episode cost J per env (the sum of eᵀQe + uᵀRu over the episode; after a termination
        the env's later steps are its next episode, see ``terminated_step``)."""
        return (self.cost_tracking + self.cost_control).sum(axis=0)


def rollout(
    spec: ScenarioSpec,
    policy: Policy | None = None,
    seeds: list[int] | None = None,
    on_step: Callable[[int, int], None] | None = None,
    **env_overrides: Any,
) -> Trajectory:
    """Run ``policy`` (None: passive, u = 0) for one episode on each seed, batched."""
    seeds = list(range(spec.seeds)) if seeds is None else list(seeds)
    env = spec.make_vec(num_envs=len(seeds), **env_overrides)
    obs, _ = env.reset(seed=seeds)
    n, steps = env.num_envs, env.max_episode_steps
    layout = env.obs_layout
    rec: dict[str, list[np.ndarray]] = {k: [] for k in (*INFO_KEYS, "reward", "actuator")}
    step_seconds = np.zeros(steps)
    terminated_step = np.full(n, -1, dtype=np.int64)
    zeros = np.zeros((n, 4), dtype=np.float32)
    act_cols = slice(14, 22)
    for k in range(steps):
        t0 = time.perf_counter()
        if policy is None:
            action = zeros
        else:
            action, _ = policy.predict(obs, deterministic=True)
        step_seconds[k] = time.perf_counter() - t0
        obs, reward, terminated, truncated, info = env.step(
            np.asarray(action, dtype=np.float32).reshape(n, 4)
        )
        terminated_step[(terminated_step < 0) & np.asarray(terminated, dtype=bool)] = k
        for key in INFO_KEYS:
            rec[key].append(np.asarray(info[key]))
        rec["reward"].append(reward)
        rec["actuator"].append(
            layout.unscale(obs)[:, layout["state"].slice][:, act_cols]
            if "state" in layout
            else np.stack([env.state(i)[act_cols] for i in range(n)])
        )
        if on_step is not None:
            on_step(k + 1, steps)
        if (np.asarray(truncated, dtype=bool) | (terminated_step >= 0)).all():
            break
    arrays = {k: np.stack(v) for k, v in rec.items()}
    t = np.arange(1, arrays["y"].shape[0] + 1) * env.dt
    env.close()
    return Trajectory(
        scenario=spec.name, seeds=seeds, t=t, step_seconds=step_seconds[: t.size],
        terminated_step=terminated_step, **arrays,
    )  # fmt: skip
