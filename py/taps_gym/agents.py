"""Reference controllers with Stable-Baselines3's ``predict`` call shape.

``Passive``, ``LQR`` and ``MPC`` read only the observation (through the env's
``obs_layout``) and return the same action an RL policy would, so an
evaluation or deploy loop never branches on the kind of agent::

    mpc = MPC.from_env(env, horizon=20)
    action, _ = mpc.predict(obs, deterministic=True)   # (obs_dim,) -> (4,), or (N, obs_dim) -> (N, 4)

The controllers are built for the env's own model, cost (Q, R) and layout. Their
internal model holds the road between samples the way the env's plant does
(``road_hold``: first-order hold by default); ``road_model="zoh"`` asks for the
paper's eq. 9, ``road_model="foh"`` for the piecewise-linear road whatever the plant.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from taps_gym import _core
from taps_gym.config import ObsLayout, build_sim, layout_of
from taps_gym.errors import ConfigError, ObservationError

__all__ = ["LQR", "MPC", "OnnxPolicy", "Passive", "solve_dare"]


def _sim_of(env: Any) -> tuple[_core.Sim, bool]:
    """The Rust simulator behind a Gymnasium env, vector env, SB3 adapter or their wrappers."""
    seen = 0
    while seen < 32:
        if hasattr(env, "_sim"):
            return env._sim, bool(getattr(env, "options", {}).get("scaled", False))
        inner = getattr(env, "unwrapped", None)
        if inner is not None and inner is not env:
            env = inner
        elif hasattr(env, "venv"):
            env = env.venv
        elif hasattr(env, "env"):
            env = env.env
        else:
            break
        seen += 1
    raise ConfigError(f"cannot build an agent from {type(env).__name__}: it is not a taps_gym environment")


#: The spellings of an on/off agent option, any case (as ``taps-deploy``'s agent specs).
FLAG_TRUE = ("true", "1", "yes", "on")
FLAG_FALSE = ("false", "0", "no", "off")


def flag(name: str, value: Any) -> bool:
    """An on/off agent option: a bool, 0 or 1, or a spelling of ``FLAG_TRUE``/``FLAG_FALSE``
    (``"mpc:speed_constraints=no"`` from the registry). Anything else is a ``ConfigError`` that
    names the option: a typo never switches a constraint off (or, as ``bool("no")``, on)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and int(value) in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in FLAG_TRUE + FLAG_FALSE:
        return value.strip().lower() in FLAG_TRUE
    allowed = ", ".join(f"{on}, {off}" for on, off in zip(FLAG_TRUE, FLAG_FALSE, strict=True))
    raise ConfigError(f"invalid value for agent option `{name}`: {value!r} (allowed: a bool or {allowed})")


class _Agent:
    """Common ``predict`` of the reference agents: one observation or a batch."""

    name = "agent"

    def __init__(self, layout: ObsLayout):
        self.obs_layout = layout
        self.obs_dim = layout.dim

    def _act(self, obs: np.ndarray, actions: np.ndarray) -> None:
        raise NotImplementedError

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Actions for ``observation`` ``(obs_dim,)`` or ``(N, obs_dim)``; ``state`` is passed through.

        Raises:
            ObservationError: wrong shape, a non-finite entry, or a layout the agent cannot read.
        """
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs.reshape(1, -1) if single else obs
        if batch.ndim != 2 or batch.shape[1] != self.obs_dim:
            raise ObservationError(
                f"`obs` has the wrong shape: expected ({self.obs_dim},) or (N, {self.obs_dim}), got {obs.shape}"
            )
        actions = np.empty((batch.shape[0], 4), dtype=np.float32)
        self._act(np.ascontiguousarray(batch), actions)
        return (actions[0] if single else actions), state

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        return self.predict(observation)[0]

    @classmethod
    def from_env(cls, env: Any, **kwargs: Any):
        """Build the agent for ``env``'s model, cost and observation layout."""
        sim, scaled = _sim_of(env)
        return cls(sim, layout_of(sim, scaled), **kwargs)

    @classmethod
    def from_spec(
        cls,
        scenario: str = "single-side/zero",
        agent_options: dict[str, Any] | None = None,
        **env_options: Any,
    ):
        """Build the agent for the env that ``FullCarEnv(scenario, **env_options)`` would be."""
        sim = build_sim(scenario, 1, autoreset="disabled", **env_options)
        return cls(sim, layout_of(sim, bool(env_options.get("scaled", False))), **(agent_options or {}))


class Passive(_Agent):
    """The passive car: u = 0, the actuators hold still. Works in any observation mode."""

    name = "passive"

    def __init__(self, sim: _core.Sim | None = None, layout: ObsLayout | None = None):
        if layout is None:
            raise ConfigError("Passive needs an observation layout: use Passive.from_env(env)")
        super().__init__(layout)

    def _act(self, obs: np.ndarray, actions: np.ndarray) -> None:
        if not np.isfinite(obs).all():
            row, col = np.argwhere(~np.isfinite(obs))[0]
            raise ObservationError(
                f"`obs` holds a non-finite value at row {row}, index {col} (allowed: finite numbers)"
            )
        actions[:] = 0.0


class LQR(_Agent):
    """LQR tracking (eqs. 13–22): gain from the DARE with CᵀQC and R, road feedforward, tracking term b.

    Args:
        mode: ``"frozen"`` (default) holds y_d and w constant over the future, exact for constant
            signals; ``"preview"`` runs the b recursion of eq. 20 over the previewed road and reference.
        preview_steps: steps of preview used by ``"preview"`` (default: all the env gives).
        road_model: the internal model's road between samples. ``None`` (default) follows the env's
            plant (``road_hold``, ``"foh"`` unless set). ``"zoh"`` holds it constant, the paper's
            eq. 9 (``x⁺ = A x + B u + D_d w_k``); ``"foh"`` takes it as piecewise linear, as the
            plant does by default (``x⁺ = A x + B u + D_k w_k + D_{k+1} w_{k+1}``): the road term
            of eqs. 20 and 22 then also reads the next road sample w(k+1) of the preview. Raises
            ``UnknownNameError`` for other names.

    Frozen mode follows eq. 22: u(k) takes b(k+1), the tracking term built from y_d(k+1) and
    w(k+1) (the second rows of the previews), held constant beyond. The env therefore needs
    ``preview_steps >= 1``; 0 raises ``ConfigError`` naming ``preview_steps``.
    """

    name = "lqr"

    def __init__(
        self,
        sim: _core.Sim,
        layout: ObsLayout,
        mode: str = "frozen",
        preview_steps: int | None = None,
        road_model: str | None = None,
    ):
        super().__init__(layout)
        self._inner = _core.LqrAgent(
            sim,
            mode=mode,
            preview_steps=preview_steps,
            road_model=None if road_model is None else str(road_model),
        )
        self.mode = self._inner.mode
        self.road_model = self._inner.road_model

    def _act(self, obs: np.ndarray, actions: np.ndarray) -> None:
        self._inner.act(obs, actions)

    def riccati(self) -> dict[str, Any]:
        """P, K, the closed-loop spectral radius, the DARE residual and iterations."""
        return self._inner.riccati()


class MPC(_Agent):
    """Condensed MPC (eqs. 23–30) over a horizon of N steps, on a dual active-set QP solver.

    The road and reference previews come from the observation, so the env's
    ``preview_steps`` must be at least ``horizon``. The actuator travel is a box
    constraint on the demands; ``speed_constraints`` and ``travel_state_constraints``
    add the actuator speed and travel as linear constraints on the predicted LPF
    states. When no constraint binds the unconstrained solution is used directly.
    Otherwise the active-set solver (warm-started from the previous step's active
    set) solves the QP; after its iteration cap clarabel solves it instead. An
    infeasible constraint set (an actuator already past a limit it cannot meet)
    solves the box-only QP ("relaxed"). Every path is counted in :meth:`stats`.

    Args:
        horizon: N, default 20.
        speed_constraints: constrain |u̇'| ≤ v_max. ``None`` (default): on when the env declares a
            speed limit (``preset="vehicle"``) on the linear plant. Off on the nonlinear plant (the
            robustness track): its dead time and per-car limits make the nominal constraint model
            destabilize some cars (measured in docs/model.md); pass ``True`` to enforce them anyway.
        travel_state_constraints: constrain the predicted extensions |u'| ≤ travel. ``None``
            (default): as ``speed_constraints``.
        threads: worker threads for batches (None: all cores; 1: serial).
        road_model: the prediction model's road between samples. ``None`` (default) follows the
            env's plant (``road_hold``, ``"foh"`` unless set); ``"zoh"`` holds it constant, the
            paper's eq. 9; ``"foh"`` takes it as piecewise linear
            (``x⁺ = A x + B u + D_k w_k + D_{k+1} w_{k+1}``), so the prediction reads road rows
            0..N of the preview instead of 0..N−1 (the same ``preview_steps >= horizon``
            suffices). The fallback LQR uses the same road model. Raises ``UnknownNameError``
            for other names.
        solver: ``"active-set"`` (default) or ``"clarabel"`` (the interior-point reference).
        warm_start: start each active-set solve from the previous step's active set (default on).
    """

    name = "mpc"

    def __init__(
        self,
        sim: _core.Sim,
        layout: ObsLayout,
        horizon: int = 20,
        speed_constraints: bool | None = None,
        travel_state_constraints: bool | None = None,
        threads: int | None = None,
        road_model: str | None = None,
        solver: str = "active-set",
        warm_start: bool = True,
    ):
        super().__init__(layout)
        opt = lambda name, v: None if v is None else flag(name, v)  # noqa: E731
        self._inner = _core.MpcAgent(
            sim,
            horizon=int(horizon),
            speed_constraints=opt("speed_constraints", speed_constraints),
            travel_state_constraints=opt("travel_state_constraints", travel_state_constraints),
            threads=threads,
            road_model=None if road_model is None else str(road_model),
            solver=str(solver),
            warm_start=flag("warm_start", warm_start),
        )
        self.horizon = int(horizon)
        self.road_model = self._inner.road_model
        self.solver = self._inner.solver
        self.speed_constraints, self.travel_state_constraints = self._inner.constraints

    def _act(self, obs: np.ndarray, actions: np.ndarray) -> None:
        self._inner.act(obs, actions)

    def stats(self) -> dict[str, int]:
        """Counters over all rows: steps, unconstrained, solved, clarabel_fallbacks, relaxed,
        fallbacks (the clamped LQR action), iterations (active set) and clarabel_iterations."""
        return self._inner.stats()

    def last_status(self) -> list[str]:
        """Status of each row's last step: ``"unconstrained"``, ``"solved"``, ``"clarabel-fallback"``,
        ``"relaxed"`` or ``"fallback"``."""
        return self._inner.last_status()

    def last_plan(self, row: int = 0) -> np.ndarray:
        """The whole plan U of the row's last step, shape (horizon, 4), in metres."""
        return np.asarray(self._inner.last_plan(row)).reshape(self.horizon, 4)

    def qp(self, observation: np.ndarray) -> dict[str, np.ndarray]:
        """The QP of one step: ``min ½UᵀHU + qᵀU s.t. A U ≤ b`` (for cross-checks)."""
        return self._inner.qp(np.ascontiguousarray(observation, dtype=np.float32))


class OnnxPolicy(_Agent):
    """An exported RL policy (``taps export POLICY --onnx OUT``) run in Rust; no torch.

    An MLP graph (what ``taps export`` writes) runs on a direct evaluator that agreed with
    ``tract-onnx`` on probe observations at load; any other graph runs on tract. The direct
    evaluator computes a batch row by row, so an action is bit-identical whatever the batch size.

    The graph maps the env's raw observation to the env's action, with the policy's observation
    normalization and action squashing inside, so ``predict`` gives SB3's
    ``predict(deterministic=True)`` of the exported policy (to 1e-5)::

        policy = OnnxPolicy("taps_gym/data/policies/ppo/policy.onnx")
        env = FullCarEnv("iso-c/zero", **policy.env_options)
        action, _ = policy.predict(obs)      # (obs_dim,) -> (4,), or (N, obs_dim) -> (N, 4)

    Attributes:
        path: the file.
        metadata: the file's ``taps.*`` metadata (``taps.obs_dim``, ``taps.suites``, ...).
        env_options: the env options the policy needs: ``scaled``, ``preview_steps``, ``obs_mode``.
        suites: the suites the policy was made for.
        algo: the SB3 algorithm it was trained with.
        backend: ``"mlp"`` (the direct evaluator) or ``"tract"``.
        tract_reason: why the graph runs on tract (``None`` on the direct evaluator).

    Raises:
        ConfigError: a missing, truncated or invalid file, a graph that is not
            ``(N, obs_dim) -> (N, 4)``, or missing ``taps.*`` metadata (a file not written by
            ``taps export``, whose normalization and observation options are unknown).
    """

    name = "onnx"

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._inner = _core.OnnxAgent(str(self.path))
        self.metadata: dict[str, str] = dict(self._inner.metadata())
        self.obs_dim = int(self._inner.obs_dim)
        self.action_dim = int(self._inner.action_dim)
        self.observation_dim = self.obs_dim
        m = self.metadata
        self.env_options: dict[str, Any] = {
            "scaled": m["taps.scaled"] == "true",
            "preview_steps": int(m["taps.preview_steps"]),
            "obs_mode": m["taps.obs_mode"],
        }
        self.suites: list[str] = [s for s in m["taps.suites"].split(",") if s]
        self.algo = m.get("taps.algo", "")
        self.backend: str = self._inner.backend
        self.tract_reason: str | None = self._inner.tract_reason
        self._layout: ObsLayout | None = None

    def __repr__(self) -> str:
        return f"OnnxPolicy({str(self.path)!r}, algo={self.algo!r}, env_options={self.env_options})"

    @property
    def obs_layout(self) -> ObsLayout:  # type: ignore[override]
        """The layout of the observation the policy reads (built on first use)."""
        if self._layout is None:
            sim = build_sim("flat/step", 1, autoreset="disabled", **self.env_options)
            self._layout = layout_of(sim, bool(self.env_options["scaled"]))
        return self._layout

    @obs_layout.setter
    def obs_layout(self, value: ObsLayout | None) -> None:
        self._layout = value

    def _act(self, obs: np.ndarray, actions: np.ndarray) -> None:
        self._inner.act(obs, actions)

    def check_env(self, env: Any) -> None:
        """Raise :class:`ConfigError` naming the dimension or option where ``env`` does not fit the policy."""
        obs_space = getattr(env, "single_observation_space", None) or env.observation_space
        layout = getattr(env, "obs_layout", None) or getattr(
            getattr(env, "unwrapped", None), "obs_layout", None
        )
        dim = int(np.prod(obs_space.shape))
        where = f"ONNX policy {self.path.name}"
        if dim != self.obs_dim:
            raise ConfigError(
                f"{where}: expects observation dim {self.obs_dim} "
                f"({', '.join(f'{k}={v!r}' for k, v in self.env_options.items())}), env gives {dim}"
            )
        if layout is not None and bool(layout.scaled) != bool(self.env_options["scaled"]):
            raise ConfigError(
                f"{where}: made for scaled={self.env_options['scaled']} observations, env gives scaled={layout.scaled}"
            )

    @classmethod
    def from_env(cls, env: Any, path: str | Path | None = None, **kwargs: Any) -> OnnxPolicy:
        """Load ``path`` and check that ``env`` gives the observation it reads (raises ``ConfigError``)."""
        if path is None:
            raise ConfigError("OnnxPolicy.from_env needs `path`, the exported .onnx file")
        policy = cls(path, **kwargs)
        policy.check_env(env)
        return policy

    @classmethod
    def from_spec(  # type: ignore[override]
        cls,
        scenario: str = "single-side/zero",
        agent_options: dict[str, Any] | None = None,
        **env_options: Any,
    ) -> OnnxPolicy:
        """Load ``agent_options["path"]`` for the env ``FullCarEnv(scenario, **env_options)`` would be."""
        opts = dict(agent_options or {})
        policy = cls(opts.pop("path", None) or "", **opts)
        sim = build_sim(scenario, 1, autoreset="disabled", **{**policy.env_options, **env_options})
        if sim.obs_dim != policy.obs_dim:
            raise ConfigError(
                f"ONNX policy {policy.path.name}: expects observation dim {policy.obs_dim}, "
                f"the env of {scenario!r} with {env_options} gives {sim.obs_dim}"
            )
        return policy


def solve_dare(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> dict[str, Any]:
    """The stabilizing solution P of ``P = AᵀPA − AᵀPB(R+BᵀPB)⁻¹BᵀPA + Q`` (structured doubling).

    Returns P, K = (R+BᵀPB)⁻¹BᵀPA, the relative residual, the closed-loop spectral radius and the
    iteration count. Raises ``NumericalError`` when (A, B) is not stabilizable.
    """
    f = lambda m: np.ascontiguousarray(np.atleast_2d(np.asarray(m, dtype=np.float64)))  # noqa: E731
    return _core.solve_dare(f(a), f(b), f(q), f(r))
