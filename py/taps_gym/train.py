"""RL training with Stable-Baselines3 on the native batch (``taps train``), and loading what it saves.

This module is what ``taps train`` and ``taps eval`` run (docs/design.md §7, RL). The
suite VecEnv, the configuration and the callbacks live in :mod:`taps_gym.training`
and are re-exported here:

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

The reward scaling and the training episodes are described in :mod:`taps_gym.training.vecenv`.
"""

from __future__ import annotations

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

from taps_gym import registry
from taps_gym.config import NW, NX, NY
from taps_gym.errors import ConfigError, ObservationError, UnknownNameError
from taps_gym.scenarios import Suite, load_suite

# The training parts, re-exported (``_derive_seed`` for tests and distill, which seed like training).
from taps_gym.training.callbacks import EVAL_SEED_BASE, MpcEvalCallback, _make_callbacks
from taps_gym.training.config import ALGOS, ENV_ID, load_hyperparams, make_model, rl_dir, split_hyperparams
from taps_gym.training.finetune import (
    VALUE_FIT_DEFAULTS,
    fit_value_head,
    freeze_actor_until,
    freeze_obs_stats,
)
from taps_gym.training.vecenv import (
    REWARD_SCALE,
    SCENARIO_SCALES,
    TRAIN_DURATION,
    SuiteVecEnv,
    _derive_seed,
)

__all__ = [
    "ALGOS",
    "ENV_ID",
    "EVAL_SEED_BASE",
    "OBS_OPTIONS",
    "REWARD_SCALE",
    "SCENARIO_SCALES",
    "TRAIN_DURATION",
    "MpcEvalCallback",
    "SuiteVecEnv",
    "TrainedPolicy",
    "load_hyperparams",
    "load_policy",
    "make_model",
    "policies_dir",
    "rl_dir",
    "shipped_policies",
    "split_hyperparams",
    "train",
]

OBS_OPTIONS = ("scaled", "preview_steps", "obs_mode")
"""The env options that shape the observation: a policy must be evaluated with the ones it was trained with."""


def policies_dir() -> Path:
    """Where the shipped policies live: the package's ``data/policies``."""
    return registry.policies_dir()


def shipped_policies() -> dict[str, Path]:
    """The shipped policies with an SB3 zip: ``{name: directory}`` for every ``*/model.zip``."""
    return {n: d for n, d in registry.shipped_policies().items() if (d / "model.zip").is_file()}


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
    value_fit: bool | None = None,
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
        value_fit: with ``init`` and PPO, fit the value head to the initial policy's returns
            before PPO starts, the actor frozen (:mod:`taps_gym.training.finetune`). None: the
            YAML's ``value_fit`` (default on); False: off; True: on (the YAML's options or the defaults).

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
        value_fit_record: dict[str, Any] | None = previous.get("value_fit") if resume else None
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
                vn = model.get_vec_normalize_env()
                if parts["freeze_obs_stats"] and vn is not None:
                    freeze_obs_stats(vn)
                if log:
                    frozen = " (observation statistics frozen)" if parts["freeze_obs_stats"] and vn else ""
                    log(f"[{algo}] initialized from {init}{frozen}")
                if algo != "ppo" and parts["actor_warmup"] > 0:
                    freeze_actor_until(model, parts["actor_warmup"])
                    if log:
                        log(f"[{algo}] actor frozen for the first {parts['actor_warmup']:,d} steps")
                fit_opts = _value_fit_options(algo, parts["value_fit"], value_fit)
                if fit_opts is not None:
                    t_fit = time.perf_counter()
                    history = fit_value_head(model, venv, seed=seed, log=log, **fit_opts)
                    value_fit_record = {
                        "options": fit_opts,
                        "history": history,
                        "wall_time_s": round(time.perf_counter() - t_fit, 1),
                    }
        out.mkdir(parents=True, exist_ok=True)
        eval_specs = [suite_obj[s] for s in eval_scenarios] if eval_scenarios else list(base.specs)
        overrides = {**env_options, "threads": 1}
        if duration is not None:
            overrides["duration"] = duration
        wall_before = float(previous.get("wall_time_s", 0.0)) if resume else 0.0
        if value_fit_record is not None and not resume:
            wall_before += value_fit_record["wall_time_s"]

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
                "value_fit": value_fit_record,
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


def _value_fit_options(
    algo: str, from_yaml: dict[str, Any] | None, switch: bool | None
) -> dict[str, Any] | None:
    """The value fit's options for an ``--init`` run: the YAML's, unless ``switch`` turns it off or on."""
    if switch is False:
        return None
    if switch is True and algo != "ppo":
        raise ConfigError(f"--value-fit fits PPO's value head; {algo.upper()} has none")
    if switch is True and from_yaml is None:
        return dict(VALUE_FIT_DEFAULTS)
    return from_yaml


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
