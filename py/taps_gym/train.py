"""RL training with Stable-Baselines3 on the native batch (``taps train``), and loading what it saves.

This module is what ``taps train`` and ``taps eval`` run (docs/design.md §7, RL):

- :class:`SuiteVecEnv`: one SB3 ``VecEnv`` over every scenario of a suite. It
  splits ``n_envs`` cars over the scenarios, one Rust batch
  (:class:`taps_gym.sb3.TapsVecEnv`) per scenario, and steps them into one
  array of observations, rewards and dones, with one list of infos. Every
  batch shares one observation layout, so a single policy sees all of them.
- :func:`train`: reads the rl-baselines3-zoo style hyperparameters in
  ``rl/{algo}.yml`` of the package data, builds PPO, SAC or TD3, and trains with
  TensorBoard logs, checkpoints (and ``resume``), an optional ``VecNormalize``
  and a periodic evaluation against MPC on held-out seeds. The evaluation
  uses the training episode length; ``taps eval`` and the leaderboard use
  the suite's full durations.
- :func:`load_policy`: the saved model as an agent with SB3's ``predict``,
  which applies the saved observation normalization, knows the env options it
  was trained with (``env_options``) and checks its spaces against an env.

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

import ast
import inspect
import itertools
import json
import platform
import re
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from taps_gym import _core, registry
from taps_gym.config import NW, NX, NY, STAT
from taps_gym.errors import ActionError, ConfigError, ObservationError, UnknownNameError
from taps_gym.extras import requires
from taps_gym.scenarios import ScenarioSpec, Suite, load_suite

with requires("rl", "training (taps_gym.train)"):
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

    from taps_gym.sb3 import TapsVecEnv

__all__ = [
    "ALGOS",
    "EVAL_SEED_BASE",
    "REWARD_SCALE",
    "SCENARIO_SCALES",
    "TRAIN_DURATION",
    "MpcEvalCallback",
    "SuiteVecEnv",
    "TrainedPolicy",
    "load_hyperparams",
    "load_policy",
    "make_model",
    "shipped_policies",
    "split_hyperparams",
    "train",
]

REWARD_SCALE = 1e-3
SCENARIO_SCALES = ("passive", "mpc")
"""``reward_scale`` names of the per-scenario scales: 1 / that agent's mean stage cost on the scenario."""
"""Factor on the reward SB3 learns from (see the module doc); the leaderboard scores the unscaled J."""
TRAIN_DURATION = 5.0
"""Length of a training episode in seconds (None in :class:`SuiteVecEnv` keeps each scenario's)."""
EVAL_SEED_BASE = 10_000
"""The eval callback's held-out seeds are ``EVAL_SEED_BASE + i``."""
ALGOS = ("ppo", "sac", "td3")
ENV_ID = "taps_gym/FullCar-v0"
OBS_OPTIONS = ("scaled", "preview_steps", "obs_mode")
"""The env options that shape the observation: a policy must be evaluated with the ones it was trained with."""

_SEED_BITS = (1 << 62) - 1


def rl_dir() -> Path:
    """Where the hyperparameter files live: the package's ``data/rl`` (:func:`taps_gym.registry.rl_dir`)."""
    return registry.rl_dir()


def policies_dir() -> Path:
    """Where the shipped policies live: the package's ``data/policies``."""
    return registry.policies_dir()


def shipped_policies() -> dict[str, Path]:
    """The shipped policies with an SB3 zip: ``{name: directory}`` for every ``*/model.zip``."""
    return {n: d for n, d in registry.shipped_policies().items() if (d / "model.zip").is_file()}


def _derive_seed(*entropy: int) -> int:
    return int(np.random.SeedSequence([int(e) & 0xFFFF_FFFF_FFFF_FFFF for e in entropy]).generate_state(
        2, np.uint32
    ).view(np.uint64)[0]) & _SEED_BITS  # fmt: skip


# --------------------------------------------------------------------------- the training env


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


# --------------------------------------------------------------------------- hyperparameters

_DICT_KEYS = ("policy_kwargs", "env_kwargs", "normalize", "replay_buffer_kwargs")
_SPECIAL_KEYS = {"n_envs", "n_timesteps", "policy", "normalize", "env_kwargs", "noise_type", "noise_std"}
_ENV_KWARGS = {"duration", "reward_scale", "scaled", "preview_steps", "obs_mode", "scenarios"}


def _parse_dict(value: Any, key: str, where: str) -> Any:
    """A YAML mapping, or an rl-zoo string like ``"dict(net_arch=[64, 64], activation_fn=nn.Tanh)"``."""
    if not isinstance(value, str):
        return value
    import torch.nn as nn

    try:
        tree = ast.parse(value, mode="eval")
    except SyntaxError as e:
        raise ConfigError(f"{where}: `{key}` = {value!r} is not a Python expression: {e.msg}") from None
    allowed = (
        ast.Expression, ast.Call, ast.Name, ast.Load, ast.keyword, ast.Constant, ast.List, ast.Tuple,
        ast.Dict, ast.Attribute, ast.UnaryOp, ast.USub, ast.UAdd,
    )  # fmt: skip
    for node in ast.walk(tree):
        if not isinstance(node, allowed):
            raise ConfigError(
                f"{where}: `{key}` = {value!r} uses {type(node).__name__} (allowed: dict(...) literals)"
            )
        if isinstance(node, ast.Name) and node.id not in ("dict", "nn", "True", "False", "None"):
            raise ConfigError(
                f"{where}: `{key}` = {value!r} names {node.id!r} (allowed: dict, nn.<Activation>)"
            )
    return eval(compile(tree, where, "eval"), {"__builtins__": {}, "dict": dict, "nn": nn})


def _schedule(value: Any) -> Any:
    """rl-zoo's ``"lin_3e-4"``: linear decay from 3e-4 to 0 over the run."""
    if isinstance(value, str) and value.startswith("lin_"):
        from stable_baselines3.common.utils import LinearSchedule

        return LinearSchedule(float(value[4:]), 0.0, 1.0)
    return value


def load_hyperparams(
    algo: str, config: str | Path | None = None, overrides: dict[str, Any] | None = None
) -> tuple[dict[str, Any], Path]:
    """The ``taps_gym/FullCar-v0`` section of ``rl/{algo}.yml`` of the package data (or ``config``), with overrides."""
    import yaml

    path = Path(config) if config is not None else registry.hyperparameter_file(algo)
    if not path.is_file():
        raise ConfigError(f"hyperparameter file {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: invalid YAML: {e}") from None
    if ENV_ID not in data:
        raise ConfigError(f"{path}: no section {ENV_ID!r} (found: {', '.join(map(str, data)) or 'none'})")
    hp = dict(data[ENV_ID] or {})
    hp.update(overrides or {})
    return hp, path


def split_hyperparams(algo: str, hp: dict[str, Any], where: str = "hyperparameters") -> dict[str, Any]:
    """Validate a hyperparameter section and split it into env, normalize and algorithm parts.

    Returns a dict with ``cls`` (the SB3 class), ``policy``, ``n_envs``, ``n_timesteps``,
    ``env_kwargs`` (for :class:`SuiteVecEnv`), ``normalize`` (``VecNormalize`` kwargs or None)
    and ``kwargs`` (for the algorithm; see :func:`make_model`).
    """
    from stable_baselines3 import PPO, SAC, TD3

    cls = {"ppo": PPO, "sac": SAC, "td3": TD3}[algo]
    hp = {k: _parse_dict(v, k, where) if k in _DICT_KEYS else v for k, v in hp.items()}
    allowed = set(inspect.signature(cls.__init__).parameters) - {"self", "env", "_init_setup_model"}
    allowed -= {"tensorboard_log", "verbose", "seed", "device"}
    for key in hp:
        if key not in allowed and key not in _SPECIAL_KEYS:
            raise ConfigError(
                f"{where}: unknown hyperparameter `{key}` for {algo.upper()} "
                f"(allowed: {', '.join(sorted(allowed | _SPECIAL_KEYS))})"
            )
    env_kwargs = dict(hp.get("env_kwargs") or {})
    for key in env_kwargs:
        if key not in _ENV_KWARGS:
            raise ConfigError(
                f"{where}: unknown `env_kwargs` key `{key}` (allowed: {', '.join(sorted(_ENV_KWARGS))})"
            )
    normalize = hp.get("normalize", False)
    if isinstance(normalize, bool):
        normalize = {"norm_obs": True, "norm_reward": True} if normalize else None
    elif not isinstance(normalize, dict):
        raise ConfigError(
            f"{where}: `normalize` = {normalize!r} (allowed: true, false or dict(norm_obs=..., ...))"
        )
    kwargs = {k: _schedule(v) for k, v in hp.items() if k not in _SPECIAL_KEYS}
    if "noise_type" in hp:
        kwargs["action_noise"] = (hp["noise_type"], float(hp.get("noise_std", 0.1)))
    n_envs = hp.get("n_envs", 22)
    return {
        "cls": cls,
        "policy": hp.get("policy", "MlpPolicy"),
        "n_envs": n_envs,
        "n_timesteps": int(float(hp.get("n_timesteps", 100_000))),
        "env_kwargs": env_kwargs,
        "normalize": normalize,
        "kwargs": kwargs,
    }


def _action_noise(spec: tuple[str, float] | None, n_envs: int):
    if spec is None:
        return None
    from stable_baselines3.common.noise import (
        NormalActionNoise,
        OrnsteinUhlenbeckActionNoise,
        VectorizedActionNoise,
    )

    kind, std = spec
    kinds = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
    if kind not in kinds:
        raise ConfigError(f"invalid value for `noise_type`: {kind!r} (allowed: {', '.join(kinds)})")
    base = kinds[kind](mean=np.zeros(4), sigma=std * np.ones(4))
    return VectorizedActionNoise(base, n_envs) if n_envs > 1 else base


def make_model(
    parts: dict[str, Any],
    venv: Any,
    seed: int | None = 0,
    device: str = "cpu",
    tensorboard_log: str | None = None,
) -> Any:
    """A new SB3 model from :func:`split_hyperparams` output on ``venv`` (SB3's own logging off)."""
    kwargs = dict(parts["kwargs"])
    if "action_noise" in kwargs:
        kwargs["action_noise"] = _action_noise(kwargs["action_noise"], venv.num_envs)
    return parts["cls"](
        parts["policy"], venv, seed=seed, device=device, tensorboard_log=tensorboard_log, verbose=0, **kwargs
    )


# --------------------------------------------------------------------------- policies


class TrainedPolicy:
    """A saved SB3 model as an agent: SB3's ``predict``, with the saved ``VecNormalize`` applied.

    Attributes:
        model: the SB3 model (PPO, SAC or TD3).
        algo: ``"ppo"``, ``"sac"`` or ``"td3"``.
        env_options: the observation options it was trained with (``scaled``, ``preview_steps``,
            ``obs_mode``): pass them to the env, e.g. ``rollout(spec, policy, **policy.env_options)``.
        config: the run's ``config.json`` (empty when there was none).
        name: the directory (or file) name.
    """

    def __init__(
        self, model: Any, algo: str, config: dict[str, Any], vec_normalize: Any = None, name: str = ""
    ):
        self.model = model
        self.algo = algo
        self.config = config
        self.vec_normalize = vec_normalize
        self.name = name or algo
        self.observation_dim = int(np.prod(model.observation_space.shape))
        self.action_dim = int(np.prod(model.action_space.shape))
        opts = dict(config.get("env_options") or {})
        if not opts:
            # No config.json: assume the defaults of `taps train` and infer H from a full-mode dim.
            h = (self.observation_dim - NX) // (NY + NW) - 1
            opts = {"scaled": True, "preview_steps": max(h, 0), "obs_mode": "full"}
        self.env_options: dict[str, Any] = {k: opts[k] for k in OBS_OPTIONS if k in opts}

    def __repr__(self) -> str:
        return f"TrainedPolicy({self.name!r}, algo={self.algo!r}, env_options={self.env_options})"

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Actions for ``observation`` ``(obs_dim,)`` or ``(N, obs_dim)``, as SB3's ``predict``."""
        obs = np.asarray(observation, dtype=np.float32)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.observation_dim:
            raise ObservationError(
                f"`obs` has the wrong shape: model expects observation dim {self.observation_dim} "
                f"(({self.observation_dim},) or (N, {self.observation_dim})), got {obs.shape}"
            )
        if self.vec_normalize is not None:
            obs = self.vec_normalize.normalize_obs(obs)
        return self.model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        return self.predict(observation)[0]

    def check_env(self, env: Any) -> None:
        """Raise :class:`ConfigError` naming the dimension (or option) where ``env`` does not match the model."""
        obs_space = getattr(env, "single_observation_space", None) or env.observation_space
        act_space = getattr(env, "single_action_space", None) or env.action_space
        layout = getattr(env, "obs_layout", None) or getattr(
            getattr(env, "unwrapped", None), "obs_layout", None
        )
        where = f"{self.name} ({self.algo.upper()})"
        if not isinstance(act_space, spaces.Box):
            raise ConfigError(f"{where}: model has a Box action space, env gives {type(act_space).__name__}")
        obs_dim, act_dim = int(np.prod(obs_space.shape)), int(np.prod(act_space.shape))
        if obs_dim != self.observation_dim:
            env_desc = (
                f" (env: obs_mode={layout.mode!r}, preview_steps={layout.preview_steps})"
                if layout is not None
                else ""
            )
            raise ConfigError(
                f"{where}: model expects observation dim {self.observation_dim}, env gives {obs_dim}; "
                f"the model was trained with {_fmt_opts(self.env_options)}{env_desc}"
            )
        if act_dim != self.action_dim:
            raise ConfigError(f"{where}: model expects action dim {self.action_dim}, env gives {act_dim}")
        if (
            layout is not None
            and "scaled" in self.env_options
            and bool(layout.scaled) != bool(self.env_options["scaled"])
        ):
            raise ConfigError(
                f"{where}: model was trained on scaled={self.env_options['scaled']} observations, "
                f"env gives scaled={layout.scaled}"
            )


def _fmt_opts(opts: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in opts.items()) or "unknown options"


def _algo_classes() -> dict[str, Any]:
    from stable_baselines3 import PPO, SAC, TD3

    return {"ppo": PPO, "sac": SAC, "td3": TD3}


def _sidecars(path: Path) -> tuple[Path, Path | None, Path | None]:
    """The zip, its config.json and its VecNormalize pickle for a run dir, model zip or checkpoint zip."""
    if path.is_dir():
        path = path / "model.zip"
    if not path.is_file():
        raise ConfigError(f"policy {str(path)!r} does not exist (give a run directory or a model .zip)")
    d = path.parent
    m = re.fullmatch(r"(.*)_(\d+)_steps\.zip", path.name)
    if m and d.name == "checkpoints":
        config = d.parent / "config.json"
        vecnorm = d / f"{m.group(1)}_vecnormalize_{m.group(2)}_steps.pkl"
    elif path.name == "model.zip":
        config, vecnorm = d / "config.json", d / "vecnormalize.pkl"
    else:
        config, vecnorm = path.with_suffix(".json"), path.with_suffix(".vecnormalize.pkl")
    return path, (config if config.is_file() else None), (vecnorm if vecnorm.is_file() else None)


def load_policy(path: str | Path, env: Any = None, device: str = "cpu") -> TrainedPolicy:
    """Load a policy saved by :func:`train`: a run directory, its ``model.zip`` or a checkpoint zip.

    The algorithm comes from ``config.json`` next to the zip (or is found by trying PPO,
    SAC and TD3); ``vecnormalize.pkl`` next to it, when present, normalizes the observations.
    With ``env``, the spaces are checked (:meth:`TrainedPolicy.check_env`). SB3 zips and
    ``vecnormalize.pkl`` are unpickled on load: load only policies you trust.

    Raises:
        ConfigError: a missing file, a zip no algorithm loads, or spaces that do not match ``env``
            (the message names the dimension).
    """
    import pickle

    zip_path, config_path, vecnorm_path = _sidecars(Path(path))
    config: dict[str, Any] = json.loads(config_path.read_text()) if config_path else {}
    classes = _algo_classes()
    algo = str(config.get("algo", "")).lower()
    tried = [algo] if algo in classes else list(classes)
    model, errors = None, []
    for name in tried:
        try:
            model = classes[name].load(zip_path, device=device)
            algo = name
            break
        except Exception as e:  # try the next algorithm, report all below
            errors.append(f"{name.upper()}: {type(e).__name__}: {e}")
    if model is None:
        raise ConfigError(f"{zip_path}: no algorithm could load it ({'; '.join(errors)})")
    if not isinstance(model.action_space, spaces.Box) or not isinstance(model.observation_space, spaces.Box):
        raise ConfigError(
            f"{zip_path}: model has {type(model.observation_space).__name__} observations and "
            f"{type(model.action_space).__name__} actions (allowed: Box, Box)"
        )
    vec_normalize = None
    if vecnorm_path is not None:
        with open(vecnorm_path, "rb") as f:
            vec_normalize = pickle.load(f)
        vec_normalize.training = False
    name = zip_path.parent.name if zip_path.name == "model.zip" else zip_path.stem
    policy = TrainedPolicy(model, algo, config, vec_normalize, name=name)
    if env is not None:
        policy.check_env(env)
    return policy


class _LivePolicy:
    """The model being trained as an agent: SB3 ``predict`` through the live VecNormalize statistics."""

    def __init__(self, model: Any):
        self.model = model

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        vn = self.model.get_vec_normalize_env()
        obs = np.asarray(observation, dtype=np.float32)
        if vn is not None:
            obs = vn.normalize_obs(obs)
        return self.model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)


# --------------------------------------------------------------------------- callbacks


def _make_callbacks():
    """Callback classes, defined lazily so importing this module does not import torch."""
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

    class Checkpoints(CheckpointCallback):
        """SB3's CheckpointCallback that keeps only the newest replay buffer (they are large)."""

        def _on_step(self) -> bool:
            if self.n_calls % self.save_freq == 0:
                self.save_now()
            return True

        def save_now(self) -> None:
            n = self.n_calls
            self.n_calls = self.save_freq  # CheckpointCallback saves when n_calls % save_freq == 0
            super()._on_step()
            self.n_calls = n
            keep = self._checkpoint_path("replay_buffer_", extension="pkl")
            for p in Path(self.save_path).glob(f"{self.name_prefix}_replay_buffer_*_steps.pkl"):
                if str(p) != keep:
                    p.unlink()

    class MpcEval(BaseCallback):
        """Every ``every`` steps: run the policy and MPC on held-out seeds, log J_policy / J_mpc."""

        def __init__(
            self,
            specs: Sequence[ScenarioSpec],
            seeds: Sequence[int],
            env_overrides: dict[str, Any],
            every: int,
            best_dir: Path | None = None,
            on_best: Callable[[Path], None] | None = None,
            log: Callable[[str], None] | None = print,
            tag: str = "",
        ):
            super().__init__(verbose=0)
            self.specs, self.seeds, self.overrides = list(specs), list(seeds), dict(env_overrides)
            self.every, self.best_dir, self.on_best, self.log, self.tag = (
                int(every),
                best_dir,
                on_best,
                log,
                tag,
            )
            self.last_eval = 0
            self.best = float("inf")
            self.history: list[dict[str, Any]] = []
            self._ep_costs: list[float] = []
            self.reference: dict[str, dict[str, float]] = {}
            self._t0 = time.perf_counter()

        def _init_callback(self) -> None:
            from taps_gym.agents import MPC
            from taps_gym.rollout import rollout

            self.last_eval = self.model.num_timesteps
            for spec in self.specs:
                env = spec.make_vec(len(self.seeds), **self.overrides)
                horizon = min(20, int(self.overrides.get("preview_steps", 20)))
                mpc = MPC.from_env(env, horizon=horizon, threads=1)
                env.close()
                j_mpc = float(rollout(spec, mpc, self.seeds, **self.overrides).cost.mean())
                j_passive = float(rollout(spec, None, self.seeds, **self.overrides).cost.mean())
                self.reference[spec.name] = {"mpc": j_mpc, "passive": j_passive}

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                if "episode_cost" in info:
                    self._ep_costs.append(info["episode_cost"])
            if self.num_timesteps - self.last_eval >= self.every:
                self.evaluate()
            return True

        def evaluate(self) -> dict[str, Any]:
            from taps_gym.rollout import rollout

            self.last_eval = self.num_timesteps
            t0 = time.perf_counter()
            policy = _LivePolicy(self.model)
            per: dict[str, dict[str, float]] = {}
            for spec in self.specs:
                j = float(rollout(spec, policy, self.seeds, **self.overrides).cost.mean())
                ref = self.reference[spec.name]
                per[spec.name] = {"policy": j, "vs_mpc": j / ref["mpc"], "vs_passive": j / ref["passive"]}
            ratio = float(np.mean([p["vs_mpc"] for p in per.values()]))
            ratio_gm = float(np.exp(np.mean([np.log(p["vs_mpc"]) for p in per.values()])))
            ratio_p = float(np.mean([p["vs_passive"] for p in per.values()]))
            self.logger.record("eval/cost_ratio_vs_mpc", ratio)
            self.logger.record("eval/cost_ratio_vs_mpc_gmean", ratio_gm)
            self.logger.record("eval/cost_ratio_vs_passive", ratio_p)
            for name, p in per.items():
                self.logger.record(f"eval_scenario/{name}", p["vs_mpc"])
            ep_cost = float(np.mean(self._ep_costs)) if self._ep_costs else float("nan")
            if self._ep_costs:
                self.logger.record("rollout/ep_cost_mean", ep_cost)
            self._ep_costs.clear()
            self.logger.record("time/eval_seconds", time.perf_counter() - t0)
            self.logger.dump(self.num_timesteps)
            entry = {
                "timesteps": int(self.num_timesteps),
                "cost_ratio_vs_mpc": ratio,
                "cost_ratio_vs_mpc_gmean": ratio_gm,
                "cost_ratio_vs_passive": ratio_p,
                "scenarios": per,
            }
            self.history.append(entry)
            best = ratio < self.best
            if best:
                self.best = ratio
                if self.on_best is not None and self.best_dir is not None:
                    self.on_best(self.best_dir)
            if self.log is not None:
                self.log(
                    f"{self.tag}{self.num_timesteps:>10,d} steps {time.perf_counter() - self._t0:7.0f} s   "
                    f"J/J_mpc {ratio:8.3g} (gmean {ratio_gm:.3g})   J/J_passive {ratio_p:.3g}   "
                    f"train ep J {ep_cost:.4g}{'   *best' if best else ''}"
                )
            return entry

    return Checkpoints, MpcEval


def MpcEvalCallback(*args: Any, **kwargs: Any):
    """The evaluation callback of :func:`train` (see its ``MpcEval`` docstring)."""
    return _make_callbacks()[1](*args, **kwargs)


# --------------------------------------------------------------------------- train


def _latest_checkpoint(ckpt_dir: Path) -> tuple[Path, int] | None:
    found = []
    for p in ckpt_dir.glob("rl_model_*_steps.zip"):
        m = re.fullmatch(r"rl_model_(\d+)_steps\.zip", p.name)
        if m:
            found.append((int(m.group(1)), p))
    if not found:
        return None
    steps, path = max(found)
    return path, steps


def _versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    import taps_gym

    return {
        "taps_gym": taps_gym.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    return repr(value)


def train(
    algo: str,
    suite: str | Suite = "paper",
    timesteps: int | None = None,
    seed: int = 0,
    out: str | Path | None = None,
    *,
    config: str | Path | None = None,
    resume: bool = False,
    n_envs: int | None = None,
    hyperparams: dict[str, Any] | None = None,
    eval_every: int | None = None,
    eval_seeds: int | None = None,
    eval_scenarios: Sequence[str] | None = None,
    checkpoint_every: int | None = None,
    device: str = "cpu",
    torch_threads: int = 1,
    log: Callable[[str], None] | None = print,
    init: str | Path | None = None,
) -> Path:
    """Train PPO, SAC or TD3 on a suite and save the run in ``out``; returns ``out``.

    Args:
        algo: ``"ppo"``, ``"sac"`` or ``"td3"``.
        suite: the training suite (name, TOML path or :class:`Suite`); every scenario gets cars.
        timesteps: the run's total env steps (None: ``n_timesteps`` of the YAML). With ``resume``
            training continues until the model has this many steps.
        seed: seeds SB3 (torch, numpy) and the roads of the training cars.
        out: the run directory (default ``runs/{algo}-{seed}``).
        config: the hyperparameter YAML (default ``rl/{algo}.yml`` of the package data).
        resume: continue from the newest checkpoint in ``out/checkpoints`` (model, VecNormalize
            and replay buffer), with the run's recorded hyperparameters.
        n_envs: cars in all (None: the YAML's ``n_envs``).
        hyperparams: overrides of the YAML section, e.g. ``{"learning_rate": 1e-3}``.
        eval_every: env steps between evaluations (None: a tenth of the run, at least ``n_envs``).
        eval_seeds: held-out seeds per scenario, ``EVAL_SEED_BASE + i`` (None: 2, or the run's on resume).
        eval_scenarios: the scenarios to evaluate on (None: all of the suite).
        checkpoint_every: env steps between checkpoints (None: a tenth of the run).
        torch_threads: ``torch.set_num_threads`` for the run (1 on a shared machine).
        log: where progress lines go (None: silent).
        init: start a new run from the weights (and observation statistics) of a saved policy of
            the same algorithm and network, e.g. a ``taps distill`` run (fine-tuning).

    Saves ``out/model.zip``, ``out/vecnormalize.pkl`` (with ``normalize``), ``out/config.json``,
    TensorBoard logs in ``out/tb``, checkpoints in ``out/checkpoints`` and the best model of the
    evaluations in ``out/best``.
    """
    import torch
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    algo = str(algo).lower()
    if algo not in ALGOS:
        raise UnknownNameError(f"unknown algorithm {algo!r}; valid: {', '.join(ALGOS)}")
    out = Path(out) if out is not None else Path("runs") / f"{algo}-{seed}"
    ckpt_dir = out / "checkpoints"
    config_path = out / "config.json"
    previous: dict[str, Any] = json.loads(config_path.read_text()) if config_path.is_file() else {}
    latest = _latest_checkpoint(ckpt_dir) if ckpt_dir.is_dir() else None
    if resume and previous:
        if previous.get("algo") != algo:
            raise ConfigError(f"{config_path}: the run in {out} is {previous.get('algo')!r}, not {algo!r}")
        hp, hp_path = (
            dict(previous["hyperparameters"]),
            registry.from_portable(previous.get("hyperparameter_file", "config.json")),
        )
        hp.update(hyperparams or {})
        suite = previous["suite_path"] if isinstance(suite, str) and suite == previous.get("suite") else suite
        seed = int(previous.get("seed", seed))
    else:
        if not resume and (latest is not None or (out / "model.zip").exists()):
            raise ConfigError(
                f"{out} already holds a run: pass resume=True (--resume) to continue it, or choose another out"
            )
        hp, hp_path = load_hyperparams(algo, config, hyperparams)
    if n_envs:
        hp["n_envs"] = int(n_envs)
    parts = split_hyperparams(algo, hp, str(hp_path))
    total = int(timesteps) if timesteps else parts["n_timesteps"]
    suite_obj = suite if isinstance(suite, Suite) else load_suite(suite)
    n = int(parts["n_envs"])
    env_kwargs = dict(parts["env_kwargs"])
    scenarios = env_kwargs.pop("scenarios", None)

    threads_before = torch.get_num_threads()
    torch.set_num_threads(int(torch_threads))
    try:
        base = SuiteVecEnv(suite_obj, n, seed=seed, scenarios=scenarios, **env_kwargs)
        venv: Any = VecMonitor(base)
        env_options = dict(base.env_options)
        duration = base.duration
        resumed_from = None
        if resume and latest is not None:
            ckpt, steps = latest
            vn_path = ckpt_dir / f"rl_model_vecnormalize_{steps}_steps.pkl"
            if parts["normalize"] is not None:
                if not vn_path.is_file():
                    raise ConfigError(
                        f"{ckpt}: the run normalizes observations but {vn_path.name} is missing"
                    )
                venv = VecNormalize.load(str(vn_path), venv)
                venv.training = True
            model = parts["cls"].load(ckpt, env=venv, device=device, tensorboard_log=str(out / "tb"))
            rb = ckpt_dir / f"rl_model_replay_buffer_{steps}_steps.pkl"
            if hasattr(model, "replay_buffer") and rb.is_file():
                model.load_replay_buffer(rb)
            base.seed(_derive_seed(seed, model.num_timesteps))  # new roads, not a replay of the first ones
            resumed_from = str(ckpt)
            if log:
                log(f"resuming {algo.upper()} from {ckpt} ({model.num_timesteps:,d} steps)")
        else:
            if resume and log:
                log(f"nothing to resume in {ckpt_dir}: starting a new run")
            if parts["normalize"] is not None:
                venv = VecNormalize(venv, **parts["normalize"])
            model = make_model(parts, venv, seed=seed, device=device, tensorboard_log=str(out / "tb"))
            if init is not None:
                _init_from(model, venv, init, algo)
                if log:
                    log(f"[{algo}] initialized from {init}")
        out.mkdir(parents=True, exist_ok=True)
        eval_specs = [suite_obj[s] for s in eval_scenarios] if eval_scenarios else list(base.specs)
        overrides = {**env_options, "threads": 1}
        if duration is not None:
            overrides["duration"] = duration
        wall_before = float(previous.get("wall_time_s", 0.0)) if resume else 0.0

        def record(status: str, wall: float, evals: list[dict[str, Any]]) -> dict[str, Any]:
            return {
                "algo": algo,
                "suite": suite_obj.name,
                "suite_path": registry.portable_path(suite_obj.path) or suite_obj.name,
                "scenarios": [s.name for s in base.specs],
                "seed": int(seed),
                "timesteps": total,
                "num_timesteps": int(model.num_timesteps),
                "status": status,
                "hyperparameter_file": registry.portable_path(hp_path),
                "hyperparameters": _jsonable(hp),
                "n_envs": n,
                "normalize": parts["normalize"],
                "env_options": env_options,
                "train_env": {
                    "duration": duration,
                    "reward_scale": base.reward_scale,
                    "scenario_reward_scale": base.scenario_reward_scale,
                    "seeds": "SeedSequence([seed, j])",
                },
                "observation_dim": int(base.observation_space.shape[0]),
                "action_dim": 4,
                "eval": {
                    "seeds": [int(s) for s in eval_seeds_list],
                    "scenarios": [s.name for s in eval_specs],
                    "env_overrides": {k: v for k, v in overrides.items() if k != "threads"},
                    "history": (previous.get("eval", {}).get("history", []) if resume else []) + evals,
                },
                "resumed_from": resumed_from,
                "init": None if init is None else str(init),
                "wall_time_s": round(wall, 1),
                "versions": _versions(),
                "command": registry.command_line(),
            }

        if eval_seeds is None:
            eval_seeds = len(previous.get("eval", {}).get("seeds", [])) if resume and previous else 0
        eval_seeds_list = [EVAL_SEED_BASE + i for i in range(int(eval_seeds) or 2)]
        every = int(eval_every) if eval_every else max(total // 10, n)
        ckpt_every = int(checkpoint_every) if checkpoint_every else max(total // 10, n)
        t_start = time.perf_counter()
        Checkpoints, MpcEval = _make_callbacks()
        checkpoints = Checkpoints(
            save_freq=max(ckpt_every // n, 1), save_path=str(ckpt_dir),
            save_replay_buffer=True, save_vecnormalize=True,
        )  # fmt: skip

        def save_run(d: Path, status: str, evals: list[dict[str, Any]]) -> None:
            d.mkdir(parents=True, exist_ok=True)
            model.save(d / "model.zip")
            vn = model.get_vec_normalize_env()
            if vn is not None:
                vn.save(str(d / "vecnormalize.pkl"))
            rec = record(status, wall_before + time.perf_counter() - t_start, evals)
            (d / "config.json").write_text(json.dumps(rec, indent=2) + "\n")

        evaluator = MpcEval(
            eval_specs, eval_seeds_list, overrides, every, best_dir=out / "best",
            on_best=lambda d: save_run(d, "best", evaluator.history), log=log, tag=f"[{algo}] ",
        )  # fmt: skip
        if resume and previous:
            evaluator.best = min(
                (e["cost_ratio_vs_mpc"] for e in previous.get("eval", {}).get("history", [])),
                default=float("inf"),
            )
        config_path.write_text(json.dumps(record("running", wall_before, []), indent=2) + "\n")
        remaining = total - int(model.num_timesteps)
        if log:
            log(
                f"[{algo}] {suite_obj.name}: {n} cars over {len(base.specs)} scenarios, "
                f"obs dim {base.observation_space.shape[0]}, {remaining:,d} steps to go "
                f"(eval every {every:,d} on seeds {eval_seeds_list[0]}..{eval_seeds_list[-1]}) -> {out}"
            )
        if remaining > 0:
            model.learn(
                total_timesteps=remaining,
                callback=[checkpoints, evaluator],
                reset_num_timesteps=resumed_from is None,
                tb_log_name=algo,
            )
            if evaluator.last_eval != model.num_timesteps:
                evaluator.evaluate()
            checkpoints.save_now()
        save_run(out, "done", evaluator.history)
        venv.close()
        if log:
            wall = wall_before + time.perf_counter() - t_start
            log(
                f"[{algo}] saved {out / 'model.zip'} after {model.num_timesteps:,d} steps, {wall:.0f} s in all"
            )
    finally:
        torch.set_num_threads(threads_before)
    return out


def _init_from(model: Any, venv: Any, init: str | Path, algo: str) -> None:
    """Copy a saved policy's weights and observation statistics into a new model (``--init``)."""
    src = load_policy(init)
    if src.algo != algo:
        raise ConfigError(f"--init {init}: the policy is {src.algo.upper()}, the run is {algo.upper()}")
    try:
        model.policy.load_state_dict(src.model.policy.state_dict())
    except RuntimeError as e:
        first = str(e).strip().splitlines()[-1].strip()
        raise ConfigError(
            f"--init {init}: its network does not match the run's `policy_kwargs` ({first})"
        ) from None
    vn = model.get_vec_normalize_env()
    if src.vec_normalize is not None and vn is not None:
        vn.obs_rms = src.vec_normalize.obs_rms.copy()


def copy_run(run: str | Path, dest: str | Path) -> Path:
    """Copy what a policy needs (model.zip, config.json, vecnormalize.pkl) from a run dir to ``dest``."""
    run, dest = Path(run), Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("model.zip", "config.json", "vecnormalize.pkl"):
        if (run / name).is_file():
            shutil.copy2(run / name, dest / name)
    return dest
