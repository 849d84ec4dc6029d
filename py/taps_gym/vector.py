"""The native vector env: N cars stepped in one Rust call with the GIL released."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from taps_gym.config import (
    COUNT_KEYS,
    SEED_MASK,
    STAT,
    ObsLayout,
    build_sim,
    checked_seed,
    count_views,
    layout_of,
    reject_fixed,
    stat_views,
    step_field_counts,
)
from taps_gym.errors import ConfigError


def checked_seeds(seed: Any, num_envs: int) -> int | list[int | None] | None:
    """A vector env's ``seed`` argument, checked: None, an int, or num_envs ints or Nones.

    Raises ``ConfigError`` (naming the entry) before anything is drawn or reset.
    """
    if seed is None or isinstance(seed, (int, np.integer)):
        return None if seed is None else checked_seed(seed)
    if isinstance(seed, (str, bytes, float)) or not hasattr(seed, "__len__"):
        raise ConfigError(
            f"invalid value for `seed`: {seed!r} (allowed: an integer >= 0, a list of num_envs of them, or None)"
        )
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise ConfigError(f"`seed` list has {len(seeds)} entries (allowed: exactly num_envs = {num_envs})")
    return [None if s is None else checked_seed(s, f"seed[{i}]") for i, s in enumerate(seeds)]


def seeds_for(seed: Any, num_envs: int, rng: np.random.Generator) -> list[int]:
    """Gymnasium's convention: an int seeds car i with ``seed + i``; a list gives each car its own
    (None: drawn from ``rng``, as is every car's for ``seed=None``)."""
    return draw_seeds(checked_seeds(seed, num_envs), num_envs, rng)


def draw_seeds(checked: int | list[int | None] | None, num_envs: int, rng: np.random.Generator) -> list[int]:
    """:func:`seeds_for` of an argument already checked by :func:`checked_seeds`."""
    if isinstance(checked, int):
        return [(checked + i) & SEED_MASK for i in range(num_envs)]
    drawn = [int(s) for s in rng.integers(0, 2**63, size=num_envs)]
    if checked is None:
        return drawn
    return [drawn[i] if s is None else s for i, s in enumerate(checked)]


#: The action dtypes the kernel reads as they are.
_KERNEL_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


class FullCarVectorEnv(VectorEnv):
    """``num_envs`` TAPS cars of one scenario, stepped together in Rust.

    Same observation, action, reward and options as :class:`taps_gym.envs.FullCarEnv`;
    episodes autoreset with Gymnasium's ``NEXT_STEP`` mode (the step after a
    truncation or a termination resets that car, ignores its action and returns reward 0).
    ``terminated`` is set when a nonlinear car leaves its validity envelope (docs/model.md),
    ``truncated`` at the time limit.
    ``threads`` (None: all cores) sets the Rust worker threads; results do not depend on it.

    With ``copy=True`` (default, as in Gymnasium's ``SyncVectorEnv``) observations and
    infos are fresh arrays each step. ``copy=False`` returns the env's own observation buffer,
    and info values that are views of its own statistics and count rows, all overwritten by
    the next step: faster for loops that consume each step at once. Rewards, ``terminated``
    and ``truncated`` are fresh arrays either way (as in ``SyncVectorEnv``).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}  # noqa: RUF012

    def __init__(
        self, num_envs: int = 1, scenario: str = "single-side/zero", copy: bool = True, **options: Any
    ):
        options.pop("render_mode", None)
        self.copy = bool(copy)
        reject_fixed(options)
        self._sim = build_sim(scenario, num_envs, autoreset="next_step", **options)
        self.num_envs = self._sim.num_envs
        self.scenario = self._sim.scenario_name
        self.obs_layout: ObsLayout = layout_of(self._sim, bool(options.get("scaled", False)))
        dim = self._sim.obs_dim
        self.single_observation_space = spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.dt: float = self._sim.dt
        self.max_episode_steps: int = self._sim.episode_steps
        q, r = self._sim.weights()
        self.Q, self.R = np.diag(q), np.diag(r)
        self.params: dict[str, Any] = self._sim.params()
        self.options = dict(options)
        self.spec = None
        self._obs = np.zeros((self.num_envs, dim), dtype=np.float32)
        self._buffers = (
            np.zeros((self.num_envs, dim), dtype=np.float32),
            np.zeros((self.num_envs, STAT["N"]), dtype=np.float64),
        )
        self._all_true = np.ones(self.num_envs, dtype=bool)
        self._all_true.flags.writeable = False
        stats = self._buffers[1]
        # Gymnasium's `_key` masks: every car reports every key at every step (one read-only array).
        self._info_masks = {f"_{k}": self._all_true for k in (*stat_views(stats), *COUNT_KEYS)}
        # copy=False: the info of the reused stats and counts buffers, made once.
        self._reused_info = self._info(stats)
        self._was_reset = False

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        # Checked before anything changes. Gymnasium seeds its own generator with an int only;
        # a list seeds the cars directly.
        checked = checked_seeds(seed, self.num_envs)
        super().reset(seed=int(seed) if isinstance(seed, (int, np.integer)) else None)
        seeds = draw_seeds(checked, self.num_envs, self.np_random)
        mask = None if options is None else options.get("reset_mask")
        obs = np.empty((self.num_envs, self._sim.obs_dim), dtype=np.float32)
        if mask is None:
            self._sim.reset(seeds, obs)
        else:
            mask = np.asarray(mask, dtype=bool)
            if mask.shape != (self.num_envs,):
                raise ConfigError(f"`reset_mask` has shape {mask.shape} (allowed: ({self.num_envs},))")
            obs[:] = self._obs
            for i in np.flatnonzero(mask):
                row = np.empty(self._sim.obs_dim, dtype=np.float32)
                self._sim.reset_one(int(i), seeds[i], row)
                obs[i] = row
        self._obs = obs
        self._was_reset = True
        info: dict[str, Any] = {}
        if self.options.get("randomize"):
            # What each car drew: one array per parameter, as Gymnasium's vector infos.
            drawn = self.car_params()
            info["car_params"] = {k: np.array([p[k] for p in drawn]) for k in drawn[0]}
        return obs, info

    def step(self, actions):
        # The kernel reads float32 and float64 arrays of any layout and checks their shape;
        # anything else is converted (identity checks: this is in every step's fixed cost).
        if type(actions) is not np.ndarray or actions.dtype not in _KERNEL_DTYPES:
            actions = np.asarray(actions, dtype=np.float32)
        if self.copy:
            obs = np.empty((self.num_envs, self._sim.obs_dim), dtype=np.float32)
            stats = np.empty((self.num_envs, STAT["N"]), dtype=np.float64)
        else:
            obs, stats = self._buffers
        # The rewards and masks are fresh arrays every step (also with copy=False): callers keep them.
        rewards, terminated, truncated = self._sim.step_fields(actions, obs, stats)
        self._obs = obs
        # copy=False: the same arrays every step, overwritten by it; a fresh dict, so callers may
        # add keys.
        info = self._info(stats) if self.copy else dict(self._reused_info)
        return obs, rewards, terminated, truncated, info

    def _info(self, stats: np.ndarray) -> dict[str, np.ndarray]:
        """The step's info: views of its stats rows (the counts through their int64 view), and the masks."""
        return {**stat_views(stats), **count_views(step_field_counts(stats)), **self._info_masks}

    def state(self, i: int) -> np.ndarray:
        """The full state of car ``i`` (``NX`` = 22 entries, names in ``taps_gym.config.STATE_NAMES``)."""
        return self._sim.state(int(i))

    def car_params(self, i: int | None = None) -> dict[str, Any] | list[dict[str, Any]]:
        """The parameters car ``i`` runs with this episode (its draw when randomized); all cars for None.

        ``self.params`` are the nominal ones; with ``randomize`` each car draws its own at every reset.
        """
        if i is None:
            return [self._sim.car_params(k) for k in range(self.num_envs)]
        if not 0 <= int(i) < self.num_envs:
            raise ConfigError(f"invalid value for `i`: {i} (allowed: 0 <= i < num_envs = {self.num_envs})")
        return self._sim.car_params(int(i))

    def close_extras(self, **kwargs: Any) -> None:
        pass


def make_vector(num_envs: int = 1, **kwargs: Any) -> gym.vector.VectorEnv:
    """Vector entry point of ``taps_gym/FullCar-v0`` for ``gymnasium.make_vec``."""
    return FullCarVectorEnv(num_envs=num_envs, **kwargs)
