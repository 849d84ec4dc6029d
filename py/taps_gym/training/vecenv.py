"""The training env: a suite as one SB3 ``VecEnv`` (:class:`SuiteVecEnv`), and the reward it returns.

Reward scaling (the only place RL sees a transformed cost)
----------------------------------------------------------
The env's reward is ``−(eᵀQe + uᵀRu)`` per step (docs/design.md §6). With the default
Q = 4e4 on the attitude errors, a car that does not track the paper's step or
sine references (0.05 m, 0.1 rad, 0.2 rad) pays about 1e3 per step, random
actions 1e3–4e3, MPC 0.05–15. :class:`SuiteVecEnv` multiplies the reward that
SB3 learns from by ``reward_scale`` = :data:`REWARD_SCALE` = 1e-3, so the
untrained (near-passive) policy sees rewards of O(1) per step and, with
γ = 0.99, values of O(100); a good policy sees O(0.01). The scale is linear, so
the optimal policy is unchanged. Rewards logged by SB3 (``rollout/ep_rew_mean``)
are scaled; every info dict carries the unscaled stage cost in ``info["cost"]``
and, at an episode's end, the unscaled episode cost J in
``info["episode_cost"]`` (logged as ``rollout/ep_cost_mean``). Evaluations, the
eval callback and the leaderboard always score the unscaled J.

Per-scenario scales (:data:`SCENARIO_SCALES`): ``reward_scale="passive"`` divides each
scenario's reward by the passive car's mean stage cost on it, so every scenario weighs the
same at the passive level; ``reward_scale="mpc"`` divides it by the default MPC's, so the
summed return is the training-length analogue of the mean J/J_MPC that the evaluations
report. Both weight up the small-cost iso-c/zero case, where the linear scale leaves RL far
behind MPC. Measured on the paper suite (PPO, ``py/taps_gym/data/rl/ppo.yml``, seed 0, 300 k steps,
the same for all three; held-out seeds 10000-10001, 5 s episodes; py/taps_gym/data/policies/README.md
has the per-scenario table), the linear scale learned fastest: geometric mean J/J_MPC 15.2
against 77 (``"mpc"``) and 101 (``"passive"``), and it was also best on iso-c/zero itself
(111 against 457 and 282). An earlier 1 M-step trial of ``"passive"`` agrees (47 against 4.5).
So the linear :data:`REWARD_SCALE` stays the default; the MPC-distilled policy
(:mod:`taps_gym.distill`) is how iso-c/zero gets close to MPC (1.7x on the leaderboard).

Training episodes
-----------------
Training episodes last ``duration`` = :data:`TRAIN_DURATION` = 5 s (500 steps)
instead of the scenario's 15 or 60 s: the paper's step reference switches at
1 s and its sine reference has a 2 s period, so 5 s holds every event of the
suite while giving 3–12× more episode starts per step. Episode ends are
truncations (``TimeLimit.truncated``), so values are bootstrapped and the
policy still learns the infinite-horizon behaviour. Each car's road and noise
come from seeds derived from the training seed (``numpy.random.SeedSequence``),
so training never sees the evaluation seeds 0..4 or 10 000+ (except with a
probability of about 2⁻⁵⁰). Observations are ``scaled=True`` (divided by the
nominal scales of ``obs_layout``).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from taps_gym import _core
from taps_gym.config import SEED_MASK, STAT
from taps_gym.errors import ActionError, ConfigError
from taps_gym.extras import requires
from taps_gym.scenarios import ScenarioSpec, Suite, load_suite

with requires("rl", "training (taps_gym.train)"):
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

    from taps_gym.sb3 import TapsVecEnv

REWARD_SCALE = 1e-3
"""Factor on the reward SB3 learns from (see the module doc); the leaderboard scores the unscaled J."""
SCENARIO_SCALES = ("passive", "mpc")
"""``reward_scale`` names of the per-scenario scales: 1 / that agent's mean stage cost on the scenario."""
TRAIN_DURATION = 5.0
"""Length of a training episode in seconds (None in :class:`SuiteVecEnv` keeps each scenario's)."""

_SEED_BITS = (1 << 62) - 1


def _derive_seed(*entropy: int) -> int:
    return int(np.random.SeedSequence([int(e) & SEED_MASK for e in entropy]).generate_state(
        2, np.uint32
    ).view(np.uint64)[0]) & _SEED_BITS  # fmt: skip


class SuiteVecEnv(VecEnv):
    """All scenarios of a suite as one SB3 ``VecEnv``: ``n_envs`` cars split over the scenarios.

    Scenario j gets ``n_envs // k`` cars (the first ``n_envs % k`` one more), as one
    :class:`~taps_gym.sb3.TapsVecEnv` batch; car order is scenario by scenario
    (``scenario_of_env`` names each car's scenario).

    Args:
        suite: a :class:`~taps_gym.scenarios.Suite`, a built-in suite name or a TOML path.
        n_envs: cars in all, at least one per scenario.
        seed: seeds the roads and noise (see :meth:`seed`); None draws fresh entropy.
        reward_scale: factor on the reward returned to SB3 (default :data:`REWARD_SCALE`;
            the module doc says why), or a per-scenario scale: ``"passive"``, 1 / the passive
            car's mean stage cost on the scenario, or ``"mpc"``, 1 / the default MPC's (see
            :data:`SCENARIO_SCALES`). ``info["cost"]`` keeps the unscaled stage cost.
        duration: episode length in seconds (default :data:`TRAIN_DURATION`), capped at each
            scenario's own duration; None keeps each scenario's duration.
        scenarios: names (or labels) of the suite's scenarios to use (None: all).
        scaled, preview_steps, obs_mode: observation options, as in ``FullCarEnv``
            (``scaled=True`` by default: observations divided by their nominal scales).
        threads: Rust worker threads per batch (default 1).
        **options: any other ``FullCarEnv`` option, applied to every scenario.
    """

    def __init__(
        self,
        suite: Suite | str = "paper",
        n_envs: int = 22,
        *,
        seed: int | None = None,
        reward_scale: float | str = REWARD_SCALE,
        duration: float | None = TRAIN_DURATION,
        scenarios: Sequence[str] | None = None,
        scaled: bool = True,
        preview_steps: int = 20,
        obs_mode: str = "full",
        threads: int | None = 1,
        **options: Any,
    ):
        self.suite = suite if isinstance(suite, Suite) else load_suite(suite)
        self.specs: list[ScenarioSpec] = (
            [self.suite[s] for s in scenarios] if scenarios else list(self.suite.scenarios)
        )
        k = len(self.specs)
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < k:
            raise ConfigError(
                f"invalid value for `n_envs`: {n_envs!r} (allowed: an integer >= {k}, "
                f"one car per scenario of suite {self.suite.name!r})"
            )
        if reward_scale not in SCENARIO_SCALES:
            try:
                reward_scale = float(reward_scale)
            except (TypeError, ValueError):
                reward_scale = float("nan")
            if not (np.isfinite(reward_scale) and reward_scale > 0):
                raise ConfigError(
                    f"invalid value for `reward_scale`: {reward_scale!r} (allowed: a number > 0, 'passive' or 'mpc')"
                )
        self.reward_scale: float | str = reward_scale
        self.duration = None if duration is None else float(duration)
        self.env_options: dict[str, Any] = {
            "scaled": bool(scaled), "preview_steps": int(preview_steps), "obs_mode": str(obs_mode),
        }  # fmt: skip
        sizes = [n_envs // k + (1 if j < n_envs % k else 0) for j in range(k)]
        self.subs: list[TapsVecEnv] = []
        for spec, n in zip(self.specs, sizes, strict=True):
            kw = spec.env_kwargs(**self.env_options, threads=threads, **options)
            if self.duration is not None:
                kw["duration"] = min(self.duration, spec.duration)
            scenario = kw.pop("scenario")
            self.subs.append(TapsVecEnv(num_envs=n, scenario=scenario, **kw))
        first = self.subs[0]
        for spec, sub in zip(self.specs, self.subs, strict=True):
            if sub.observation_space.shape != first.observation_space.shape:
                raise ConfigError(
                    f"scenario {spec.name!r} has observation dim {sub.observation_space.shape[0]}, "
                    f"{self.specs[0].name!r} has {first.observation_space.shape[0]}: a suite must share one layout"
                )
        bounds = np.cumsum([0, *sizes])
        self._slices = [slice(int(a), int(b)) for a, b in itertools.pairwise(bounds)]
        self._owner = np.repeat(np.arange(k), sizes)
        self.render_mode = None
        super().__init__(int(n_envs), first.observation_space, first.action_space)
        self.obs_layout = first.obs_layout
        self.dt = first.dt
        self.scenario_of_env: list[str] = [self.specs[j].name for j in self._owner]
        self._infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        self._ep_cost = np.zeros(self.num_envs)
        self._dirty: list[int] = []
        self.scenario_reward_scale: dict[str, float] = self._scales(seed)
        self._scale = np.array(
            [self.scenario_reward_scale[n] for n in self.scenario_of_env], dtype=np.float32
        )
        self._actions: np.ndarray | None = None
        self.seed(seed)

    # -- VecEnv API

    def seed(self, seed: int | None = None) -> list[int | None]:
        """Seeds scenario j's batch with ``SeedSequence([seed, j])`` (car i of it: that + i) at the next reset."""
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        bases = [_derive_seed(seed, j) for j in range(len(self.subs))]
        for sub, base in zip(self.subs, bases, strict=True):
            sub.seed(base)
        return [bases[j] + (i - self._slices[j].start) for i, j in enumerate(self._owner)]

    def reset(self) -> np.ndarray:
        obs = np.concatenate([sub.reset() for sub in self.subs])
        self._ep_cost[:] = 0.0
        for info in self._infos:
            info.clear()
        self._dirty.clear()
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, 4):
            raise ActionError(
                f"`action` has the wrong shape: expected ({self.num_envs}, 4), got {actions.shape}"
            )
        self._actions = np.ascontiguousarray(actions, dtype=np.float32)

    def step_wait(self):
        # Steps each scenario's Rust batch straight into row blocks of one fresh array (SB3 keeps
        # references to the observations it is given), with the same-step reset of TapsVecEnv.
        actions, self._actions = self._actions, None
        if actions is None:
            raise ActionError("step_wait() called without step_async()")
        n = self.num_envs
        obs = np.empty((n, self.observation_space.shape[0]), dtype=np.float32)
        stats = np.empty((n, STAT["N"]), dtype=np.float64)
        flags = np.empty(n, dtype=np.uint8)
        for sub, sl in zip(self.subs, self._slices, strict=True):
            sub._sim.step(actions[sl], obs[sl], stats[sl], flags[sl])
        infos = self._infos
        for i in self._dirty:
            infos[i].pop("terminal_observation", None)
            infos[i].pop("TimeLimit.truncated", None)
            infos[i].pop("episode_cost", None)
        self._dirty.clear()
        cost = -stats[:, STAT["REWARD"]]
        self._ep_cost += cost
        for info, c in zip(infos, cost.tolist(), strict=True):
            info["cost"] = c
        dones = (flags & (_core.DONE_TRUNCATED | _core.DONE_TERMINATED)) != 0
        ended = np.flatnonzero(dones)
        if ended.size:
            terminal: dict[int, np.ndarray] = {}
            for i in ended.tolist():
                j = int(self._owner[i])
                if j not in terminal:
                    terminal[j] = self.subs[j]._sim.terminal_obs()
                info = infos[i]
                info["terminal_observation"] = terminal[j][i - self._slices[j].start]
                info["TimeLimit.truncated"] = bool(flags[i] & _core.DONE_TRUNCATED) and not bool(
                    flags[i] & _core.DONE_TERMINATED
                )
                info["episode_cost"] = float(self._ep_cost[i])
                self._ep_cost[i] = 0.0
                self._dirty.append(i)
        rewards = stats[:, STAT["REWARD"]].astype(np.float32) * self._scale  # float32, as TapsVecEnv's
        return obs, rewards, dones, infos

    def close(self) -> None:
        for sub in self.subs:
            sub.close()

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.subs[self._owner[i]], attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for j in sorted({int(self._owner[i]) for i in self._indices(indices)}):
            setattr(self.subs[j], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs):
        out = []
        for i in self._indices(indices):
            sub = self.subs[self._owner[i]]
            out.append(getattr(sub, method_name)(*method_args, **method_kwargs))
        return out

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]

    def _scales(self, seed: int | None) -> dict[str, float]:
        """Reward factor per scenario: ``reward_scale``, or 1 / (the passive or MPC mean stage cost).

        The mean is over 4 episodes of the training length on seeds derived from ``seed``
        (``SeedSequence([seed, j, 1])``), never the evaluation seeds.
        """
        if self.reward_scale not in SCENARIO_SCALES:
            return {spec.name: float(self.reward_scale) for spec in self.specs}
        from taps_gym.agents import MPC
        from taps_gym.rollout import rollout

        out = {}
        for j, (spec, sub) in enumerate(zip(self.specs, self.subs, strict=True)):
            seeds = [_derive_seed(0 if seed is None else seed, j, 1) + i for i in range(4)]
            kw = {"duration": sub.max_episode_steps * sub.dt, **self.env_options, "threads": 1}
            agent = None
            if self.reward_scale == "mpc":
                agent = MPC.from_env(sub, horizon=min(20, self.env_options["preview_steps"]), threads=1)
            traj = rollout(spec, agent, seeds, **kw)
            mean = float((traj.cost_tracking + traj.cost_control).mean())
            out[spec.name] = 1.0 / max(mean, 1e-12)
        return out
