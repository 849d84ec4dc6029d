"""Training configuration: the rl-baselines3-zoo style hyperparameter files (``rl/{algo}.yml``
of the package data) and the SB3 model they build."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path
from typing import Any

import numpy as np

from taps_gym import registry
from taps_gym.errors import ConfigError

ALGOS = ("ppo", "sac", "td3")
ENV_ID = "taps_gym/FullCar-v0"
"""The section of a hyperparameter file that holds the hyperparameters."""


def rl_dir() -> Path:
    """Where the hyperparameter files live: the package's ``data/rl`` (:func:`taps_gym.registry.rl_dir`)."""
    return registry.rl_dir()


_DICT_KEYS = ("policy_kwargs", "env_kwargs", "normalize", "replay_buffer_kwargs", "value_fit")
_SPECIAL_KEYS = {
    "n_envs", "n_timesteps", "policy", "normalize", "env_kwargs", "noise_type", "noise_std", "value_fit",
    "freeze_obs_stats", "actor_warmup",
}  # fmt: skip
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
    ``env_kwargs`` (for :class:`SuiteVecEnv`), ``normalize`` (``VecNormalize`` kwargs or None),
    ``kwargs`` (for the algorithm; see :func:`make_model`), and three options of ``--init`` runs
    (:mod:`taps_gym.training.finetune`): ``value_fit`` (PPO: the options of ``fit_value_head``;
    ``value_fit: false`` in the YAML turns it off, default on), ``freeze_obs_stats`` (the copied
    ``VecNormalize`` observation statistics stay frozen; default true) and ``actor_warmup``
    (SAC/TD3: env steps before the actor updates, default :data:`~taps_gym.training.finetune.ACTOR_WARMUP`).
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
    from taps_gym.training.finetune import ACTOR_WARMUP, parse_value_fit

    value_fit = parse_value_fit(hp.get("value_fit", True), where)
    if value_fit is not None and algo != "ppo" and "value_fit" in hp:
        raise ConfigError(f"{where}: `value_fit` is for PPO (the value head), not {algo.upper()}")
    freeze = hp.get("freeze_obs_stats", True)
    if not isinstance(freeze, bool):
        raise ConfigError(f"{where}: `freeze_obs_stats` = {freeze!r} (allowed: true, false)")
    warmup = hp.get("actor_warmup", ACTOR_WARMUP)
    if (
        isinstance(warmup, bool)
        or not isinstance(warmup, (int, float))
        or warmup < 0
        or int(warmup) != warmup
    ):
        raise ConfigError(f"{where}: `actor_warmup` = {warmup!r} (allowed: an integer >= 0, env steps)")
    if "actor_warmup" in hp and algo == "ppo":
        raise ConfigError(
            f"{where}: `actor_warmup` is for SAC and TD3 (PPO fits its value head: `value_fit`)"
        )
    return {
        "cls": cls,
        "policy": hp.get("policy", "MlpPolicy"),
        "n_envs": n_envs,
        "n_timesteps": int(float(hp.get("n_timesteps", 100_000))),
        "env_kwargs": env_kwargs,
        "normalize": normalize,
        "kwargs": kwargs,
        "value_fit": value_fit if algo == "ppo" else None,
        "freeze_obs_stats": freeze,
        "actor_warmup": int(warmup),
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
