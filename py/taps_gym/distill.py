"""MPC-distilled RL policies: behaviour cloning and DAgger into an SB3 policy (``taps distill``).

The expert is the default ``mpc`` (:class:`taps_gym.agents.MPC`, the plant-consistent,
constrained controller), one per scenario batch of a :class:`~taps_gym.train.SuiteVecEnv`,
run with ``predict`` on the whole batch. The student is the actor of an SB3 PPO
``ActorCriticPolicy`` (``MlpPolicy``), built from the same zoo-style YAML as ``taps train``
(``py/taps_gym/data/rl/ppo-mpc.yml``), so the result is an ordinary PPO run that ``load_policy``,
``taps eval``, the leaderboard and ``taps train --init`` read.

The loop (:func:`distill`):

1. **Expert data.** Every car of the suite VecEnv (every scenario, roads seeded from
   ``SeedSequence([seed, scenario])``, 5 s episodes) drives with the MPC for ``expert_steps``
   vector steps, optionally with Gaussian noise on the executed action (``expert_noise``, so the
   data covers states slightly off the expert's path); each observation is labelled with the
   MPC's action for it.
2. **Observation normalization.** The mean and variance of the expert observations become a
   frozen ``VecNormalize`` (observations only), saved as ``vecnormalize.pkl``.
3. **Behaviour cloning.** The actor mean (``mlp_extractor.policy_net`` then ``action_net``) is
   trained on the MSE to the expert action with Adam. Every scenario weighs the same
   (``scenario_weight=True``): each sample's squared error is divided by its scenario's mean
   squared expert action, so the small actions of iso-c/zero count as much as the large
   tracking actions. The value head stays untrained (``taps train --init`` fits it first:
   :mod:`taps_gym.training.finetune`).
4. **DAgger.** Each round rolls out the β-mixture (per car and step the expert's action with
   probability β, else the student's deterministic action; β = ``beta`` × ``beta_decay``^round),
   labels every visited state with the MPC, adds it to the data set and retrains on all of it.
5. **Evaluation.** After BC and after every round, the student and the MPC are scored on the
   held-out seeds ``EVAL_SEED_BASE + i`` (as in ``taps train``); the round with the lowest mean
   J/J_MPC is saved as the run (``model.zip``, ``config.json``, ``vecnormalize.pkl``).

**SAC students** (``algo="sac"``, ``taps distill --algo sac``, ``py/taps_gym/data/rl/sac-mpc.yml``):
the same loop trains SB3 SAC's actor, whose deterministic action is ``tanh`` of its mean, on
the MSE to the MPC action in the env's action space (the box is [-1, 1], so there is no
rescaling). BC trains the mean only; the actor's log-std output is set to the constant
``distill.log_std`` (its layer's weights zero), so fine-tuning starts with small exploration
noise. The critics stay untrained: ``taps train --algo sac --init`` freezes the actor for
``actor_warmup`` env steps while they learn (:mod:`taps_gym.training.finetune`).

The ``imitation`` library is not used: ``pip install --dry-run imitation`` (1.0.1) in the
project's venv would downgrade stable-baselines3 2.9.2 to 2.2.1 and gymnasium 1.4.0 to 0.29.1
(its pins) and add about 45 packages (sacred, datasets, optuna, pandas, pyarrow, ...). The
BC/DAgger loop here is about a hundred lines on SB3's own policy class.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from taps_gym import registry
from taps_gym.errors import ConfigError, checked_number
from taps_gym.scenarios import Suite, load_suite

__all__ = ["DISTILL_DEFAULTS", "Dataset", "bc_fit", "collect", "distill", "load_distill_config"]

DISTILL_DEFAULTS: dict[str, Any] = {
    "expert_steps": 1000,
    "expert_noise": 0.05,
    "rounds": 4,
    "round_steps": 500,
    "beta": 0.5,
    "beta_decay": 0.5,
    "epochs": 30,
    "round_epochs": 15,
    "batch_size": 256,
    "learning_rate": 1e-3,
    "scenario_weight": True,
    "log_std": -3.0,
}
"""The ``distill`` section's keys and defaults (see :func:`distill`; ``log_std`` is for SAC only)."""

DISTILL_ALGOS = ("ppo", "sac")
"""The students :func:`distill` trains: PPO's ``ActorCriticPolicy`` or SAC's actor."""


class Dataset:
    """Aggregated (observation, expert action, scenario index) triples."""

    def __init__(self) -> None:
        self.obs: list[np.ndarray] = []
        self.act: list[np.ndarray] = []
        self.scen: list[np.ndarray] = []

    def add(self, obs: np.ndarray, act: np.ndarray, scen: np.ndarray) -> None:
        self.obs.append(np.asarray(obs, dtype=np.float32).reshape(-1, obs.shape[-1]))
        self.act.append(np.asarray(act, dtype=np.float32).reshape(-1, 4))
        self.scen.append(np.asarray(scen, dtype=np.int64).reshape(-1))

    def __len__(self) -> int:
        return int(sum(a.shape[0] for a in self.act))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.concatenate(self.obs), np.concatenate(self.act), np.concatenate(self.scen)


def experts_for(venv: Any, horizon: int | None = None) -> list[Any]:
    """One default MPC per scenario batch of a :class:`~taps_gym.train.SuiteVecEnv` (serial)."""
    from taps_gym.agents import MPC

    h = horizon or min(20, int(venv.env_options.get("preview_steps", 20)))
    return [MPC.from_env(sub, horizon=h, threads=1) for sub in venv.subs]


def expert_actions(venv: Any, experts: Sequence[Any], obs: np.ndarray) -> np.ndarray:
    """The experts' actions for a whole batch of the suite VecEnv's observations."""
    out = np.empty((obs.shape[0], 4), dtype=np.float32)
    for mpc, sl in zip(experts, venv._slices, strict=True):
        out[sl] = mpc.predict(obs[sl])[0]
    return out


def collect(
    venv: Any,
    experts: Sequence[Any],
    steps: int,
    *,
    student: Callable[[np.ndarray], np.ndarray] | None = None,
    beta: float = 1.0,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
    obs: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Drive the suite VecEnv for ``steps`` vector steps and label every state with the expert.

    Each car and step executes the expert's action with probability ``beta``, else
    ``student(obs)`` (needed when ``beta < 1``), plus N(0, ``noise``²) and clipped to [-1, 1].
    Starts from ``obs`` (None: a reset). Returns ``(observations, expert actions, scenario index
    per row, executed-by-student mask, the last observation)``, rows step by step.
    """
    if beta < 1.0 and student is None:
        raise ConfigError(f"invalid value for `beta`: {beta!r} without a student (allowed: 1.0)")
    rng = rng or np.random.default_rng(0)
    if obs is None:
        obs = venv.reset()
    n = venv.num_envs
    scen = np.asarray(venv._owner, dtype=np.int64)
    o_all = np.empty((steps, n, obs.shape[1]), dtype=np.float32)
    a_all = np.empty((steps, n, 4), dtype=np.float32)
    by_student = np.zeros((steps, n), dtype=bool)
    for k in range(steps):
        expert = expert_actions(venv, experts, obs)
        o_all[k], a_all[k] = obs, expert
        act = expert
        if beta < 1.0 and student is not None:
            mask = rng.random(n) >= beta
            if mask.any():
                act = expert.copy()
                act[mask] = np.asarray(student(obs), dtype=np.float32).reshape(n, 4)[mask]
            by_student[k] = mask
        if noise > 0:
            act = act + rng.normal(0.0, noise, size=act.shape).astype(np.float32)
        act = np.clip(act, -1.0, 1.0).astype(np.float32)
        obs, _, _, _ = venv.step(act)
    scen_all = np.broadcast_to(scen, (steps, n))
    return (
        o_all.reshape(-1, o_all.shape[-1]),
        a_all.reshape(-1, 4),
        np.ascontiguousarray(scen_all).reshape(-1),
        by_student.reshape(-1),
        obs,
    )


def actor_mean(policy: Any, obs_t: Any) -> Any:
    """The deterministic action of an SB3 policy for a tensor batch, in the env's action space.

    PPO's ``ActorCriticPolicy``: the Gaussian mean (the env clips it to [-1, 1]). SAC's
    policy: ``tanh`` of the actor's mean (the action box is [-1, 1], so no rescaling).
    """
    actor = getattr(policy, "actor", None)
    if actor is not None:
        return actor(obs_t, deterministic=True)
    features = policy.extract_features(obs_t, policy.pi_features_extractor)
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def actor_parameters(policy: Any) -> list[Any]:
    """The parameters behind :func:`actor_mean` (what BC trains): never a critic's or a log-std's."""
    actor = getattr(policy, "actor", None)
    if actor is not None:
        return [*actor.features_extractor.parameters(), *actor.latent_pi.parameters(), *actor.mu.parameters()]
    return [
        *policy.mlp_extractor.policy_net.parameters(),
        *policy.action_net.parameters(),
        *policy.pi_features_extractor.parameters(),
    ]


def set_sac_log_std(policy: Any, log_std: float) -> None:
    """Make a SAC actor's log-std output the constant ``log_std`` (its layer's weights 0, bias ``log_std``).

    BC trains only the mean; a distilled SAC actor would otherwise explore with the random
    initial log-std (std about 1 before the tanh) once SAC fine-tunes it.
    """
    import torch

    with torch.no_grad():
        policy.actor.log_std.weight.zero_()
        policy.actor.log_std.bias.fill_(float(log_std))


def bc_fit(
    policy: Any,
    obs: np.ndarray,
    act: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    epochs: int = 10,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    seed: int = 0,
    optimizer: Any = None,
) -> tuple[list[float], Any]:
    """Train the actor mean of ``policy`` on the (weighted) MSE to ``act``; returns (loss per epoch, optimizer).

    ``obs`` are the observations as the policy sees them (already normalized). The loss of an
    epoch is the weighted mean over the epoch's batches, before each update.
    """
    import torch

    if obs.shape[0] != act.shape[0] or obs.shape[0] == 0:
        raise ConfigError(
            f"bc_fit: {obs.shape[0]} observations and {act.shape[0]} actions (allowed: equal, > 0)"
        )
    params = actor_parameters(policy)
    opt = optimizer or torch.optim.Adam(params, lr=learning_rate)
    o = torch.as_tensor(obs, dtype=torch.float32)
    a = torch.as_tensor(act, dtype=torch.float32)
    w = torch.as_tensor(np.ones(obs.shape[0]) if weights is None else weights, dtype=torch.float32).reshape(
        -1, 1
    )
    gen = torch.Generator().manual_seed(int(seed))
    n = o.shape[0]
    losses = []
    policy.set_training_mode(True)
    for _ in range(int(epochs)):
        perm = torch.randperm(n, generator=gen)
        total, weight = 0.0, 0.0
        for start in range(0, n, int(batch_size)):
            idx = perm[start : start + int(batch_size)]
            err = ((actor_mean(policy, o[idx]) - a[idx]) ** 2 * w[idx]).mean()
            opt.zero_grad()
            err.backward()
            opt.step()
            total += err.item() * idx.numel()
            weight += idx.numel()
        losses.append(total / weight)
    policy.set_training_mode(False)
    return losses, opt


def imitation_loss(policy: Any, obs: np.ndarray, act: np.ndarray, weights: np.ndarray | None = None) -> float:
    """The (weighted) MSE of the policy's deterministic action to ``act`` on normalized ``obs``."""
    import torch

    with torch.no_grad():
        pred = actor_mean(policy, torch.as_tensor(obs, dtype=torch.float32)).numpy()
    err = (pred - act) ** 2
    if weights is not None:
        err = err * weights.reshape(-1, 1)
    return float(err.mean())


def scenario_weights(act: np.ndarray, scen: np.ndarray, k: int) -> np.ndarray:
    """Per-row weight 1 / (its scenario's mean squared expert action), normalized to mean 1."""
    scale = np.ones(k)
    for j in range(k):
        rows = act[scen == j]
        if rows.size:
            scale[j] = 1.0 / max(float((rows.astype(np.float64) ** 2).mean()), 1e-12)
    w = scale[scen]
    return w / w.mean()


def load_distill_config(
    config: str | Path | None = None, overrides: dict[str, Any] | None = None, algo: str = "ppo"
) -> tuple[dict[str, Any], dict[str, Any], Path]:
    """The algorithm's section and the ``distill`` section of ``rl/{algo}-mpc.yml`` of the package data (or ``config``)."""
    import yaml

    from taps_gym.train import load_hyperparams, rl_dir

    if algo not in DISTILL_ALGOS:
        raise ConfigError(f"invalid value for `algo`: {algo!r} (allowed: {', '.join(DISTILL_ALGOS)})")
    path = Path(config) if config is not None else rl_dir() / f"{algo}-mpc.yml"
    hp, path = load_hyperparams(algo, path)
    data = yaml.safe_load(path.read_text()) or {}
    section = dict(data.get("distill") or {})
    section.update(overrides or {})
    unknown = sorted(set(section) - set(DISTILL_DEFAULTS))
    if unknown:
        raise ConfigError(
            f"{path}: unknown `distill` key `{unknown[0]}` (allowed: {', '.join(DISTILL_DEFAULTS)})"
        )
    cfg = {**DISTILL_DEFAULTS, **section}
    for key, (low, high, kind) in _RANGES.items():
        cfg[key] = checked_number(str(path), f"distill.{key}", cfg[key], kind, low, high)
    if not isinstance(cfg["scenario_weight"], bool):
        raise ConfigError(
            f"{path}: invalid value for `distill.scenario_weight`: {cfg['scenario_weight']!r} (allowed: true, false)"
        )
    return hp, cfg, path


_RANGES: dict[str, tuple[float, float, type]] = {
    "expert_steps": (1, 10**7, int),
    "expert_noise": (0.0, 1.0, float),
    "rounds": (0, 1000, int),
    "round_steps": (1, 10**7, int),
    "beta": (0.0, 1.0, float),
    "beta_decay": (0.0, 1.0, float),
    "epochs": (1, 10**5, int),
    "round_epochs": (1, 10**5, int),
    "batch_size": (1, 10**7, int),
    "learning_rate": (1e-12, 1.0, float),
    "log_std": (-20.0, 2.0, float),
}


def distill(
    suite: str | Suite = "paper",
    seed: int = 0,
    out: str | Path | None = None,
    *,
    config: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    hyperparams: dict[str, Any] | None = None,
    n_envs: int | None = None,
    eval_seeds: int = 2,
    torch_threads: int = 1,
    log: Callable[[str], None] | None = print,
    algo: str = "ppo",
) -> Path:
    """Distill the default MPC into a PPO (or SAC) policy by BC + DAgger on every scenario of ``suite``.

    Args:
        suite: the training suite (name, TOML path or :class:`Suite`, e.g. from
            ``with_randomization`` for the robustness track).
        seed: seeds torch, the mixture draws and the training roads (``SeedSequence([seed, j])``).
        out: the run directory (default ``runs/ppo-mpc-{seed}``); must not hold a run.
        config: the YAML (default ``py/taps_gym/data/rl/ppo-mpc.yml``): its ``taps_gym/FullCar-v0``
            section builds the PPO model and env as in ``taps train``; its ``distill`` section
            sets :data:`DISTILL_DEFAULTS`.
        overrides: keys of the ``distill`` section, e.g. ``{"rounds": 1}``.
        hyperparams: overrides of the PPO section, e.g. ``{"policy_kwargs": ...}``.
        n_envs: cars in all (None: the YAML's ``n_envs``).
        eval_seeds: held-out seeds per scenario in each evaluation (0: none, keep the last round).
        torch_threads: ``torch.set_num_threads`` for the run.
        log: where progress lines go (None: silent).
        algo: ``"ppo"`` (the actor mean of an ``ActorCriticPolicy``) or ``"sac"`` (the SAC actor's
            deterministic action, ``tanh`` of its mean, on the MSE in the env's action space; its
            log-std output is set to the constant ``distill.log_std`` and its critics stay
            untrained, for ``taps train --algo sac --init``). The default config is
            ``rl/{algo}-mpc.yml``.

    Saves ``model.zip`` (PPO or SAC), ``vecnormalize.pkl`` and ``config.json`` (``"algo": "ppo"``, the
    distill settings, the loss and evaluation history, data-set sizes and wall time) in ``out``.
    """
    import torch
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import VecNormalize

    from taps_gym.train import (
        EVAL_SEED_BASE,
        MpcEvalCallback,
        SuiteVecEnv,
        _jsonable,
        _versions,
        make_model,
        split_hyperparams,
    )

    t0 = time.perf_counter()
    algo = str(algo).lower()
    out = Path(out) if out is not None else Path("runs") / f"{algo}-mpc-{seed}"
    hp, cfg, hp_path = load_distill_config(config, overrides, algo)
    if (out / "model.zip").exists():
        raise ConfigError(f"{out} already holds a run: choose another out")
    hp.update(hyperparams or {})
    if n_envs:
        hp["n_envs"] = int(n_envs)
    parts = split_hyperparams(algo, hp, str(hp_path))
    suite_obj = suite if isinstance(suite, Suite) else load_suite(suite)
    env_kwargs = dict(parts["env_kwargs"])
    scenarios = env_kwargs.pop("scenarios", None)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xD15]))
    threads_before = torch.get_num_threads()
    torch.set_num_threads(int(torch_threads))
    try:
        base = SuiteVecEnv(suite_obj, int(parts["n_envs"]), seed=seed, scenarios=scenarios, **env_kwargs)
        k = len(base.specs)
        experts = experts_for(base)
        say = log or (lambda _line: None)
        say(
            f"[distill] {suite_obj.name}: {base.num_envs} cars over {k} scenarios, obs dim "
            f"{base.observation_space.shape[0]}, expert mpc (N={experts[0].horizon}) -> {out}"
        )
        data = Dataset()
        o, a, s, _, last = collect(
            base, experts, int(cfg["expert_steps"]), noise=float(cfg["expert_noise"]), rng=rng
        )
        data.add(o, a, s)
        # Frozen observation normalization from the expert data (saved as vecnormalize.pkl).
        venv = VecNormalize(base, norm_obs=True, norm_reward=False, training=False)
        venv.obs_rms.mean = o.astype(np.float64).mean(axis=0)
        venv.obs_rms.var = o.astype(np.float64).var(axis=0)
        venv.obs_rms.count = float(o.shape[0])
        parts["kwargs"].pop("action_noise", None)
        model = make_model(parts, venv, seed=seed)
        model.set_logger(Logger(folder=None, output_formats=[]))
        policy = model.policy
        if algo == "sac":
            set_sac_log_std(policy, cfg["log_std"])

        def student(x: np.ndarray) -> np.ndarray:
            return model.predict(venv.normalize_obs(x), deterministic=True)[0]

        evaluator = None
        seeds = [EVAL_SEED_BASE + i for i in range(int(eval_seeds))]
        overrides_eval = {**base.env_options, "threads": 1}
        if base.duration is not None:
            overrides_eval["duration"] = base.duration
        if seeds:
            evaluator = MpcEvalCallback(list(base.specs), seeds, overrides_eval, 1, log=None)
            evaluator.init_callback(model)
        history: list[dict[str, Any]] = []
        best: dict[str, Any] = {"ratio": float("inf")}
        opt = None

        def fit(epochs: int) -> list[float]:
            nonlocal opt
            obs_all, act_all, scen_all = data.arrays()
            w = scenario_weights(act_all, scen_all, k) if cfg["scenario_weight"] else None
            losses, opt = bc_fit(
                policy, venv.normalize_obs(obs_all), act_all, weights=w, epochs=epochs,
                batch_size=int(cfg["batch_size"]), learning_rate=float(cfg["learning_rate"]),
                seed=int(rng.integers(0, 2**31)), optimizer=opt,
            )  # fmt: skip
            return losses

        def record(stage: str, losses: list[float], beta: float, student_rows: int) -> None:
            entry: dict[str, Any] = {
                "stage": stage, "beta": beta, "samples": len(data), "student_rows": student_rows,
                "loss_first": losses[0], "loss_last": losses[-1], "wall_time_s": round(time.perf_counter() - t0, 1),
            }  # fmt: skip
            if evaluator is not None:
                ev = evaluator.evaluate()
                entry.update({k2: ev[k2] for k2 in ("cost_ratio_vs_mpc", "cost_ratio_vs_mpc_gmean", "cost_ratio_vs_passive", "scenarios")})  # fmt: skip
                if ev["cost_ratio_vs_mpc"] < best["ratio"]:
                    best.update(ratio=ev["cost_ratio_vs_mpc"], stage=stage)
                    save(entry)
            history.append(entry)
            msg = (
                f"[distill] {stage:>8}: {len(data):>8,d} samples, loss {losses[0]:.3g} -> {losses[-1]:.3g}, "
                f"{time.perf_counter() - t0:6.0f} s"
            )
            if evaluator is not None:
                msg += f"   J/J_mpc {entry['cost_ratio_vs_mpc']:.3g} (gmean {entry['cost_ratio_vs_mpc_gmean']:.3g})"
            say(msg)

        def save(entry: dict[str, Any] | None) -> None:
            out.mkdir(parents=True, exist_ok=True)
            model.save(out / "model.zip")
            venv.save(str(out / "vecnormalize.pkl"))
            rec = {
                "algo": algo,
                "method": "distill",
                "expert": f"mpc (horizon={experts[0].horizon}, road_model={experts[0].road_model})",
                "suite": suite_obj.name,
                "suite_path": registry.portable_path(suite_obj.path) or suite_obj.name,
                "scenarios": [sp.name for sp in base.specs],
                "seed": int(seed),
                "status": "best" if entry is not None else "done",
                "stage": None if entry is None else entry["stage"],
                "hyperparameter_file": registry.portable_path(hp_path),
                "hyperparameters": _jsonable(hp),
                "distill": _jsonable(cfg),
                "n_envs": base.num_envs,
                "normalize": {"norm_obs": True, "norm_reward": False, "frozen": "expert data"},
                "env_options": dict(base.env_options),
                "train_env": {"duration": base.duration, "seeds": "SeedSequence([seed, j])"},
                "observation_dim": int(base.observation_space.shape[0]),
                "action_dim": 4,
                "eval": {"seeds": seeds, "env_overrides": {kk: v for kk, v in overrides_eval.items() if kk != "threads"}},
                "history": history + ([entry] if entry is not None and entry not in history else []),
                "wall_time_s": round(time.perf_counter() - t0, 1),
                "versions": _versions(),
                "command": registry.command_line(),
            }  # fmt: skip
            (out / "config.json").write_text(json.dumps(_jsonable(rec), indent=2) + "\n")

        record("bc", fit(int(cfg["epochs"])), 1.0, 0)
        beta = float(cfg["beta"])
        for r in range(int(cfg["rounds"])):
            o, a, s, by_student, last = collect(
                base, experts, int(cfg["round_steps"]), student=student, beta=beta, rng=rng, obs=last
            )
            data.add(o, a, s)
            record(f"dagger{r + 1}", fit(int(cfg["round_epochs"])), beta, int(by_student.sum()))
            beta *= float(cfg["beta_decay"])
        if evaluator is None:
            save(None)
        else:  # the saved model is the best round's; its config gets the whole history
            rec = json.loads((out / "config.json").read_text())
            rec["history"] = _jsonable(history)
            rec["wall_time_s"] = round(time.perf_counter() - t0, 1)
            (out / "config.json").write_text(json.dumps(rec, indent=2) + "\n")
        base.close()
        say(
            f"[distill] saved {out / 'model.zip'} (stage {best.get('stage', history[-1]['stage'])}), "
            f"{time.perf_counter() - t0:.0f} s in all"
        )
    finally:
        torch.set_num_threads(threads_before)
    return out
