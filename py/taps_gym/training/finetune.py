"""Fine-tuning from a saved policy (``taps train --init``): value-head fitting and frozen observation statistics.

Frozen observation statistics (``freeze_obs_stats`` in the YAML, default on with ``--init``)
---------------------------------------------------------------------------------------------
``--init`` copies the source's ``VecNormalize`` observation mean and variance (a distilled
policy's are frozen statistics of the expert data). PPO's ``VecNormalize`` would keep updating
them from the fine-tuning rollouts, which changes the actor's input, and so its actions, without
any gradient step: measured on the shipped ``ppo-mpc`` (paper suite, held-out seeds
10000-10001, 5 s episodes), 50 k env steps of statistics updates alone took its mean J/J_MPC
from 1.076 to 1.135. :func:`freeze_obs_stats` swaps in statistics that do not update
(:class:`FrozenRunningMeanStd`, pickled as SB3's plain ``RunningMeanStd``); the reward
normalization keeps updating.

Value-head fitting (``value_fit`` in the YAML, default on with ``--init``)
--------------------------------------------------------------------------

A policy distilled from the MPC (:mod:`taps_gym.distill`) has a trained actor and an untrained
value head. PPO started from it computes its first advantages from that value head, so its
first updates push the good actor in random directions (measured: held-out J/J_MPC 1.08 ->
1.23 after 200 k steps of fine-tuning). :func:`fit_value_head` fits the value head alone
first, with the actor frozen:

1. roll out the initial policy (its stochastic actions, as PPO's rollouts) in the training
   env for ``steps`` vector steps, in the reward scale PPO will see (the ``VecNormalize``
   reward normalization keeps updating, its observation statistics stay frozen);
2. the targets are the GAE(λ = 1) returns, i.e. the discounted Monte-Carlo returns
   ``Σ γ^k r_{t+k}``, bootstrapped with the current value head only where the data ends:
   at a truncated episode end (as PPO does) and at the end of the rollout. The rewards are
   the env's, divided by the reward normalization's scale at the end of the rollout (see
   :func:`rollout_returns`), so every target of a round has the scale PPO will start with;
3. ``epochs`` epochs of Adam on the MSE between the value head and those targets, on the
   value head's parameters only (``mlp_extractor.value_net`` and ``value_net``);
4. repeat ``rounds`` times on fresh rollouts, so the bootstraps of later rounds come from a
   fitted value head.

Each round's explained variance is measured on its fresh rollout *before* that round's fit,
so it is an out-of-sample score of the previous round's value head.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from taps_gym.errors import ConfigError, checked_number
from taps_gym.extras import requires

with requires("rl", "fine-tuning (taps_gym.train)"):
    from stable_baselines3.common.running_mean_std import RunningMeanStd

__all__ = [
    "ACTOR_WARMUP",
    "VALUE_FIT_DEFAULTS",
    "FrozenRunningMeanStd",
    "fit_value_head",
    "freeze_actor_until",
    "freeze_obs_stats",
    "parse_value_fit",
    "rollout_returns",
    "value_parameters",
]

VALUE_FIT_DEFAULTS: dict[str, Any] = {
    "rounds": 8,
    "steps": 512,
    "epochs": 20,
    "batch_size": 512,
    "learning_rate": 1e-3,
}
"""The ``value_fit`` keys and their defaults (see :func:`fit_value_head`)."""

ACTOR_WARMUP = 20_000
"""Env steps at the start of an off-policy ``--init`` run with the actor frozen (``actor_warmup``)."""

_LIMITS: dict[str, tuple[type, float, float]] = {
    "rounds": (int, 1, 1000),
    "steps": (int, 1, 1_000_000),
    "epochs": (int, 1, 10_000),
    "batch_size": (int, 1, 10_000_000),
    "learning_rate": (float, 1e-9, 1.0),
}


def parse_value_fit(value: Any, where: str = "hyperparameters") -> dict[str, Any] | None:
    """The ``value_fit`` entry as fit options: True (defaults), False/None (off) or a dict of overrides."""
    if value is None or value is False:
        return None
    if value is True:
        return dict(VALUE_FIT_DEFAULTS)
    if not isinstance(value, dict):
        raise ConfigError(
            f"{where}: `value_fit` = {value!r} (allowed: true, false or dict(rounds=..., steps=..., ...))"
        )
    out = dict(VALUE_FIT_DEFAULTS)
    for key, v in value.items():
        if key not in _LIMITS:
            raise ConfigError(
                f"{where}: unknown `value_fit` key `{key}` (allowed: {', '.join(sorted(_LIMITS))})"
            )
        kind, low, high = _LIMITS[key]
        out[key] = checked_number(where, f"value_fit.{key}", v, kind, low, high)
    return out


class FrozenRunningMeanStd(RunningMeanStd):
    """A copy of an SB3 ``RunningMeanStd`` whose ``update`` does nothing; it pickles as the plain class."""

    def __init__(self, source: RunningMeanStd):
        super().__init__(shape=np.shape(source.mean))
        self.mean = np.array(source.mean, dtype=np.float64, copy=True)
        self.var = np.array(source.var, dtype=np.float64, copy=True)
        self.count = float(source.count)

    def update(self, arr: np.ndarray) -> None:
        """Frozen: the statistics stay as copied."""

    def __reduce_ex__(self, protocol: Any) -> Any:
        # Rebuilt as SB3's RunningMeanStd with these statistics: saved files need no taps_gym class.
        return (RunningMeanStd, (1e-4, tuple(np.shape(self.mean))), dict(self.__dict__))


def freeze_obs_stats(vec_normalize: Any) -> None:
    """Stop a ``VecNormalize``'s observation statistics from updating (its reward statistics still do)."""
    vec_normalize.obs_rms = FrozenRunningMeanStd(vec_normalize.obs_rms)


def freeze_actor_until(model: Any, steps: int) -> None:
    """SAC/TD3 from ``--init``: no actor (or entropy-coefficient) update in the first ``steps`` env steps.

    The critics of a distilled actor start untrained; SAC's first actor updates would follow
    their random gradients. While ``model.num_timesteps <= steps`` the actor's optimizer (and SAC's
    entropy-coefficient optimizer) skip their ``step``, so only the critics learn, from the
    distilled actor's own transitions; then both run as usual. (SB3 recomputes the learning
    rate every update, so a zero learning rate would not hold.)
    """
    opts = [model.actor.optimizer]
    if getattr(model, "ent_coef_optimizer", None) is not None:
        opts.append(model.ent_coef_optimizer)
    for opt in opts:
        step = opt.step

        def gated(*args: Any, _step: Any = step, **kwargs: Any) -> Any:
            if model.num_timesteps <= steps:
                return None
            return _step(*args, **kwargs)

        opt.step = gated


def value_parameters(policy: Any) -> list[Any]:
    """The parameters of an SB3 ``ActorCriticPolicy``'s value head (not shared with the actor)."""
    params = list(policy.mlp_extractor.value_net.parameters()) + list(policy.value_net.parameters())
    if not getattr(policy, "share_features_extractor", True):
        params += list(policy.vf_features_extractor.parameters())
    return params


class _FrozenObsStats:
    """Within the block, a ``VecNormalize``'s observation statistics do not update (its reward ones do)."""

    def __init__(self, vec_normalize: Any):
        self.vn = vec_normalize

    def __enter__(self) -> None:
        if self.vn is not None:
            self.saved = self.vn.obs_rms
            self.vn.obs_rms = FrozenRunningMeanStd(self.saved)

    def __exit__(self, *exc: Any) -> None:
        if self.vn is not None:
            self.vn.obs_rms = self.saved


def rollout_returns(
    model: Any, venv: Any, steps: int, obs: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Roll out ``model``'s stochastic policy in ``venv`` for ``steps`` vector steps.

    Returns ``obs`` (T, N, D) as the policy saw them, ``values`` (T, N) the value head's
    predictions at collection time, ``returns`` (T, N) the GAE(λ = 1) targets (discounted
    rewards, bootstrapped with the value head at truncations and after the last step),
    ``rewards`` (T, N) the rewards in the targets' scale and ``last_obs``.

    With a reward-normalizing ``VecNormalize`` in ``venv``, its statistics keep updating (as
    in PPO's rollouts), but every reward of the rollout is divided by the *final* scale
    ``sqrt(ret_rms.var + ε)`` (and clipped as ``VecNormalize`` clips), so all targets share
    one scale, the one PPO starts with. The observation statistics stay frozen.
    """
    import torch

    policy = model.policy
    gamma = float(model.gamma)
    low, high = model.action_space.low, model.action_space.high
    vn = model.get_vec_normalize_env()
    with _FrozenObsStats(vn):
        if obs is None:
            obs = venv.reset()
        n = venv.num_envs
        o_all = np.empty((steps, n, obs.shape[1]), dtype=np.float32)
        r_all = np.empty((steps, n), dtype=np.float64)
        boot = np.zeros((steps, n), dtype=np.float64)
        v_all = np.empty((steps, n), dtype=np.float64)
        done_all = np.empty((steps, n), dtype=bool)
        policy.set_training_mode(False)
        for k in range(steps):
            with torch.no_grad():
                actions, values, _ = policy(policy.obs_to_tensor(obs)[0])
            o_all[k], v_all[k] = obs, values.cpu().numpy().reshape(-1)
            obs, rewards, dones, infos = venv.step(np.clip(actions.cpu().numpy(), low, high))
            r_all[k] = vn.get_original_reward() if vn is not None else rewards
            for i in np.flatnonzero(dones).tolist():
                info = infos[i]
                if info.get("TimeLimit.truncated", False) and info.get("terminal_observation") is not None:
                    with torch.no_grad():
                        term = policy.predict_values(policy.obs_to_tensor(info["terminal_observation"])[0])
                    boot[k, i] = gamma * float(term.reshape(-1)[0])
            done_all[k] = dones
        with torch.no_grad():
            nxt = policy.predict_values(policy.obs_to_tensor(obs)[0]).cpu().numpy().reshape(-1)
    if vn is not None and vn.norm_reward:
        r_all = np.clip(r_all / np.sqrt(vn.ret_rms.var + vn.epsilon), -vn.clip_reward, vn.clip_reward)
    returns = np.empty_like(r_all)
    acc = nxt.astype(np.float64)
    for k in range(steps - 1, -1, -1):
        acc = r_all[k] + boot[k] + gamma * acc * (~done_all[k])
        returns[k] = acc
    return {"obs": o_all, "values": v_all, "returns": returns, "rewards": r_all, "last_obs": obs}


def explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    """``1 − Var(target − pred) / Var(target)`` (SB3's definition; NaN when the target is constant)."""
    var = float(np.var(target))
    return float("nan") if var == 0 else 1.0 - float(np.var(target - pred)) / var


def fit_value_head(
    model: Any,
    venv: Any,
    *,
    rounds: int = VALUE_FIT_DEFAULTS["rounds"],
    steps: int = VALUE_FIT_DEFAULTS["steps"],
    epochs: int = VALUE_FIT_DEFAULTS["epochs"],
    batch_size: int = VALUE_FIT_DEFAULTS["batch_size"],
    learning_rate: float = VALUE_FIT_DEFAULTS["learning_rate"],
    seed: int = 0,
    log: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Fit a PPO model's value head to its own policy's returns in ``venv``; the actor stays as it is.

    See the module doc for the method. Only :func:`value_parameters` get gradients (the
    actor's weights and ``log_std`` are bit-identical afterwards), and the observation
    statistics of ``venv``'s ``VecNormalize`` are restored. Returns one entry per round:
    ``explained_variance`` of the value head before the round's fit on its fresh rollout,
    ``loss`` (first and last epoch's mean MSE), ``env_steps``.
    """
    import torch

    policy = model.policy
    params = value_parameters(policy)
    optim = torch.optim.Adam(params, lr=float(learning_rate))
    rng = np.random.default_rng(seed)
    history: list[dict[str, Any]] = []
    obs = None
    for r in range(int(rounds)):
        data = rollout_returns(model, venv, int(steps), obs)
        obs = data["last_obs"]
        x = torch.as_tensor(data["obs"].reshape(-1, data["obs"].shape[-1]))
        y = torch.as_tensor(data["returns"].reshape(-1), dtype=torch.float32)
        ev = explained_variance(data["values"].reshape(-1), data["returns"].reshape(-1))
        policy.set_training_mode(True)
        losses = []
        for _ in range(int(epochs)):
            perm = torch.as_tensor(rng.permutation(len(y)))
            total = 0.0
            for start in range(0, len(y), int(batch_size)):
                idx = perm[start : start + int(batch_size)]
                features = policy.extract_features(x[idx], policy.vf_features_extractor)
                pred = policy.value_net(policy.mlp_extractor.forward_critic(features)).reshape(-1)
                loss = torch.nn.functional.mse_loss(pred, y[idx])
                optim.zero_grad()
                loss.backward()
                optim.step()
                total += float(loss.detach()) * len(idx)
            losses.append(total / len(y))
        policy.set_training_mode(False)
        entry = {
            "round": r + 1,
            "explained_variance": round(ev, 4),
            "loss": [losses[0], losses[-1]],
            "env_steps": int(steps) * venv.num_envs,
        }
        history.append(entry)
        if log:
            log(
                f"[value fit] round {r + 1}/{rounds}: explained variance before {ev:.3f}, "
                f"MSE {losses[0]:.3g} -> {losses[-1]:.3g}"
            )
    return history
