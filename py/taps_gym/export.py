"""Export a trained SB3 policy to ONNX: the env's raw observation in, the env's action out.

SB3's own ``predict`` does work around the network that an exported graph must
do itself (its export guide says so): the saved ``VecNormalize`` statistics
normalize and clip the observation, and the action is clipped (PPO) or
tanh-squashed and rescaled to the action space (SAC, TD3). :func:`export_onnx`
puts all of it in the graph, so::

    taps export ppo --onnx policy.onnx
    OnnxPolicy("policy.onnx").predict(raw_obs)  ==  load_policy("ppo").predict(raw_obs, deterministic=True)

to 1e-5. Only the deterministic action is exported. The graph has one input
``obs`` ``(N, obs_dim)`` float32 and one output ``action`` ``(N, 4)`` float32.

The policy's facts go into the ONNX file's metadata (``metadata_props``), so the
file is the whole deployable policy (no sidecar to lose): ``taps.obs_dim``,
``taps.action_dim``, the env options it needs (``taps.obs_mode``,
``taps.preview_steps``, ``taps.scaled``), ``taps.obs_normalization``
(``"none"`` or ``"vecnormalize"``), the suites it was made for (``taps.suites``),
the algorithm and the source. ``OnnxPolicy`` (Rust, on ``tract-onnx``) refuses a
file without them.

Needs ``torch`` and ``onnx`` (the ``test`` extra); running the exported file needs neither.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from taps_gym.errors import ConfigError
from taps_gym.extras import requires

__all__ = ["DEFAULT_OPSET", "export_onnx", "policy_suites", "resolve_policy_path"]

DEFAULT_OPSET = 17
"""ONNX opset of the export (``tract-onnx`` reads opsets 9–18)."""

FORMAT = "1"


def resolve_policy_path(policy: str | Path) -> Path:
    """A shipped policy name (``ppo``, ``sac``, ...) or a run directory / SB3 ``.zip`` path → that path."""
    from taps_gym.train import shipped_policies

    shipped = shipped_policies()
    if isinstance(policy, str) and policy in shipped:
        return shipped[policy]
    p = Path(policy)
    if not p.exists():
        raise ConfigError(
            f"policy {str(policy)!r}: no such file or directory, and not a shipped policy "
            f"(shipped: {', '.join(shipped) or 'none'})"
        )
    return p


def policy_suites(config: dict[str, Any]) -> list[str]:
    """The suites a policy was made for: ``config.json``'s ``suites``, else its training suite."""
    suites = config.get("suites")
    if isinstance(suites, str):
        suites = [s.strip() for s in suites.split(",") if s.strip()]
    if suites:
        return [str(s) for s in suites]
    suite = config.get("suite")
    return [str(suite)] if suite else []


def _normalize_expected(config: dict[str, Any]) -> bool:
    """Whether the training run normalized observations (``normalize`` in the config)."""
    norm = config.get("normalize")
    if isinstance(norm, dict):
        return bool(norm.get("norm_obs", True))
    if isinstance(norm, str):
        return norm.strip().lower() not in ("", "false", "none", "0")
    return bool(norm)


def _graph_module(policy: Any) -> Any:
    """A torch module: raw observation → env action, for the policy's algorithm."""
    import torch
    from stable_baselines3.common.policies import BasePolicy
    from torch import nn

    model = policy.model
    sb3_policy = model.policy
    low = torch.as_tensor(np.asarray(model.action_space.low, dtype=np.float32))
    high = torch.as_tensor(np.asarray(model.action_space.high, dtype=np.float32))
    vn = policy.vec_normalize
    norm = vn is not None and bool(getattr(vn, "norm_obs", True))
    if norm:
        mean = np.asarray(vn.obs_rms.mean, dtype=np.float64)
        std = np.sqrt(np.asarray(vn.obs_rms.var, dtype=np.float64) + float(vn.epsilon))
        clip = float(vn.clip_obs)
    if getattr(sb3_policy, "use_sde", False):
        raise ConfigError(f"{policy.name}: policies trained with gSDE (use_sde=True) cannot be exported")

    class Graph(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.policy = sb3_policy
            self.register_buffer("low", low)
            self.register_buffer("high", high)
            if norm:
                self.register_buffer("mean", torch.as_tensor(mean.astype(np.float32)))
                self.register_buffer("std", torch.as_tensor(std.astype(np.float32)))

        def normalized(self, obs: torch.Tensor) -> torch.Tensor:
            if not norm:
                return obs
            return torch.clamp((obs - self.mean) / self.std, -clip, clip)

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            x = self.normalized(obs)
            p = self.policy
            if policy.algo == "ppo":
                # The actor's own features (ActorCriticPolicy.extract_features would return both).
                features = BasePolicy.extract_features(p, x, p.pi_features_extractor)
                latent = p.mlp_extractor.forward_actor(features)
                mean_action = p.action_net(latent)
                if p.squash_output:
                    return self.low + 0.5 * (torch.tanh(mean_action) + 1.0) * (self.high - self.low)
                return torch.maximum(torch.minimum(mean_action, self.high), self.low)
            actor = p.actor
            features = actor.extract_features(x, actor.features_extractor)
            if policy.algo == "sac":
                squashed = torch.tanh(actor.mu(actor.latent_pi(features)))
            else:  # td3: the actor's mu ends with tanh
                squashed = actor.mu(features)
            return self.low + 0.5 * (squashed + 1.0) * (self.high - self.low)

    return Graph().eval()


def _metadata(policy: Any, source: Path, suites: list[str], opset: int) -> dict[str, str]:
    import torch

    opts = policy.env_options
    if "obs_mode" not in opts or "preview_steps" not in opts:
        raise ConfigError(
            f"{policy.name}: the policy's env options {opts} lack obs_mode/preview_steps (config.json `env_options`)"
        )
    vn = policy.vec_normalize
    return {
        "taps.format": FORMAT,
        "taps.obs_dim": str(policy.observation_dim),
        "taps.action_dim": str(policy.action_dim),
        "taps.obs_mode": str(opts["obs_mode"]),
        "taps.preview_steps": str(int(opts["preview_steps"])),
        "taps.scaled": "true" if opts.get("scaled", False) else "false",
        "taps.obs_normalization": "vecnormalize"
        if vn is not None and getattr(vn, "norm_obs", True)
        else "none",
        "taps.obs_clip": str(float(vn.clip_obs)) if vn is not None else "none",
        "taps.suites": ",".join(suites),
        "taps.algo": policy.algo,
        "taps.name": policy.name,
        "taps.source": source.name if source.name != "model.zip" else f"{source.parent.name}/model.zip",
        "taps.exporter": f"torch {torch.__version__}, opset {opset}",
    }


def export_onnx(
    policy: str | Path,
    out: str | Path,
    suites: list[str] | None = None,
    opset: int = DEFAULT_OPSET,
    check_observations: int = 256,
) -> dict[str, Any]:
    """Export ``policy`` (a shipped name, a run directory or an SB3 zip) to the ONNX file ``out``.

    After writing, the file is loaded with :class:`taps_gym.agents.OnnxPolicy` (tract, in Rust) and
    compared with SB3's ``predict(deterministic=True)`` on ``check_observations`` random observations.

    Returns:
        ``{"path", "metadata", "max_abs_error"}``.

    Raises:
        ConfigError: a missing policy, a run that normalized observations but whose
            ``vecnormalize.pkl`` is missing, a gSDE policy, or an export that does not match SB3.
    """
    with requires("rl", "`taps export --onnx`"):
        import onnx
        import torch
    from taps_gym.agents import OnnxPolicy
    from taps_gym.train import _sidecars, load_policy

    src = resolve_policy_path(policy)
    zip_path, config_path, vecnorm_path = _sidecars(src)
    config = json.loads(config_path.read_text()) if config_path else {}
    if _normalize_expected(config) and vecnorm_path is None:
        raise ConfigError(
            f"{zip_path}: the run normalized observations (config.json `normalize`) but its "
            f"VecNormalize statistics are missing: expected {zip_path.with_name('vecnormalize.pkl')}; "
            "an export without them would feed the network unnormalized observations"
        )
    loaded = load_policy(src)
    declared = list(suites) if suites else policy_suites(config)
    module = _graph_module(loaded)
    meta = _metadata(loaded, zip_path, declared, opset)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros((1, loaded.observation_dim), dtype=torch.float32)
    with torch.no_grad(), warnings.catch_warnings():
        # The TorchScript exporter is deprecated but needs no extra package (dynamo needs onnxscript).
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            module,
            (dummy,),
            str(out),
            input_names=["obs"],
            output_names=["action"],
            dynamic_axes={"obs": {0: "N"}, "action": {0: "N"}},
            opset_version=int(opset),
            dynamo=False,
        )
    proto = onnx.load(str(out))
    del proto.metadata_props[:]
    for k, v in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = k, v
    proto.doc_string = (
        f"taps-gym policy {loaded.name} ({loaded.algo.upper()}): raw observation (N, {loaded.observation_dim}) "
        f"-> env action (N, {loaded.action_dim}); normalization and action squashing inside"
    )
    onnx.checker.check_model(proto)
    onnx.save(proto, str(out))

    err = 0.0
    if check_observations > 0:
        rng = np.random.default_rng(0)
        obs = rng.standard_normal((check_observations, loaded.observation_dim)).astype(np.float32)
        if not meta["taps.scaled"] == "true":
            obs *= 0.05
        ref, _ = loaded.predict(obs, deterministic=True)
        got, _ = OnnxPolicy(out).predict(obs)
        err = float(np.abs(np.asarray(got) - np.asarray(ref)).max())
        if not err <= 1e-5:
            raise ConfigError(f"{out}: the export differs from SB3's predict by {err:.3g} (allowed: <= 1e-5)")
    return {"path": out, "metadata": meta, "max_abs_error": err}
