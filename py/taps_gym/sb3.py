"""A Stable-Baselines3 ``VecEnv`` over the native batch.

SB3 expects a same-step reset: when an episode ends, ``step_wait`` already
returns the next episode's first observation and keeps the last one in
``info["terminal_observation"]``, with ``info["TimeLimit.truncated"]`` so the
value of a truncated state is bootstrapped. The Rust batch does that reset
itself; this adapter only touches the info dicts of the cars that ended, and
reuses the list of dicts between steps.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from taps_gym import _core
from taps_gym.config import STAT, ObsLayout, build_sim, layout_of
from taps_gym.errors import ActionError
from taps_gym.extras import requires
from taps_gym.vector import seeds_for

with requires("rl", "taps_gym.sb3 (the Stable-Baselines3 VecEnv)"):
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices


class TapsVecEnv(VecEnv):
    """``num_envs`` TAPS cars as an SB3 ``VecEnv`` (same options as ``FullCarEnv``)."""

    def __init__(self, num_envs: int = 1, scenario: str = "single-side/zero", **options: Any):
        self._sim = build_sim(scenario, num_envs, autoreset="same_step", **options)
        dim = self._sim.obs_dim
        self.render_mode = None  # before VecEnv.__init__, which warns when it is missing
        super().__init__(
            self._sim.num_envs,
            spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32),
            spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32),
        )
        self.scenario = self._sim.scenario_name
        self.obs_layout: ObsLayout = layout_of(self._sim, bool(options.get("scaled", False)))
        self.dt: float = self._sim.dt
        self.max_episode_steps: int = self._sim.episode_steps
        q, r = self._sim.weights()
        self.Q, self.R = np.diag(q), np.diag(r)
        self.options = dict(options)
        self._actions: np.ndarray | None = None
        self._infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        self._dirty: list[int] = []
        self._rng = np.random.default_rng()

    def reset(self) -> np.ndarray:
        seeds = [s if s is not None else int(self._rng.integers(0, 2**63)) for s in self._seeds]
        obs = np.empty((self.num_envs, self._sim.obs_dim), dtype=np.float32)
        self._sim.reset(seeds_for(seeds, self.num_envs, self._rng), obs)
        self._reset_seeds()
        self._reset_options()
        self._clear_infos()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        if actions.dtype not in (np.float32, np.float64):
            actions = actions.astype(np.float32)
        if actions.shape != (self.num_envs, 4):
            raise ActionError(
                f"`action` has the wrong shape: expected ({self.num_envs}, 4), got {actions.shape}"
            )
        self._actions = np.ascontiguousarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise ActionError("step_wait() called without step_async()")
        obs = np.empty((self.num_envs, self._sim.obs_dim), dtype=np.float32)
        stats = np.empty((self.num_envs, STAT["N"]), dtype=np.float64)
        done = np.empty(self.num_envs, dtype=np.uint8)
        self._sim.step(self._actions, obs, stats, done)
        self._actions = None
        self._clear_infos()
        dones = (done & (_core.DONE_TRUNCATED | _core.DONE_TERMINATED)) != 0
        ended = np.flatnonzero(dones)
        if ended.size:
            terminal = self._sim.terminal_obs()
            for i in ended:
                info = self._infos[i]
                info["terminal_observation"] = terminal[i]
                info["TimeLimit.truncated"] = bool(done[i] & _core.DONE_TRUNCATED) and not bool(
                    done[i] & _core.DONE_TERMINATED
                )
                self._dirty.append(int(i))
        rewards = stats[:, STAT["REWARD"]].astype(np.float32)
        return obs, rewards, dones, self._infos

    def _clear_infos(self) -> None:
        for i in self._dirty:
            self._infos[i].clear()
        self._dirty.clear()

    def close(self) -> None:
        pass

    def _indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs):
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]

    def state(self, i: int) -> np.ndarray:
        """The full 22-entry state of car ``i``."""
        return self._sim.state(int(i))
