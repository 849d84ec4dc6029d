"""Training callbacks: checkpoints that keep one replay buffer, and the periodic evaluation
against MPC on held-out seeds (:func:`MpcEvalCallback`)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from taps_gym.scenarios import ScenarioSpec

EVAL_SEED_BASE = 10_000
"""The eval callback's held-out seeds are ``EVAL_SEED_BASE + i``."""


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
            # The mean J of the training episodes that ended since the last line; before the
            # first episode ends (episodes longer than the evaluation interval) there is none,
            # said as such rather than as NaN.
            ep_text = "– (no episode ended yet)"
            if self._ep_costs:
                ep_cost = float(np.mean(self._ep_costs))
                self.logger.record("rollout/ep_cost_mean", ep_cost)
                ep_text = f"{ep_cost:.4g} ({len(self._ep_costs)} episodes)"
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
                    f"train ep J {ep_text}{'   *best' if best else ''}"
                )
            return entry

    return Checkpoints, MpcEval


def MpcEvalCallback(*args: Any, **kwargs: Any):
    """The evaluation callback of :func:`train` (see its ``MpcEval`` docstring)."""
    return _make_callbacks()[1](*args, **kwargs)
