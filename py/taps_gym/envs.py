"""The single-car Gymnasium environment ``taps_gym/FullCar-v0``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from taps_gym import _core
from taps_gym.config import STAT, ObsLayout, build_sim, checked_seed, info_from_stats, layout_of, reject_fixed


class FullCarEnv(gym.Env):
    """Body-attitude control of an all-terrain vehicle with tandem active–passive suspension.

    ## Description
    The 11-DOF linear full-car model of Jia et al. (TAPS): a body with heave,
    pitch and roll on four wheels, each corner with a passive spring–damper in
    series with an electric actuator behind a second-order low-pass filter. The
    car drives at constant speed over a road (flat, sine, single-side sine, ISO
    8608 random, bump, pothole or a measured profile) while the agent commands
    the four actuator extensions to make heave, pitch and roll track a
    reference. The plant is discretized exactly (zero-order hold on the
    command, first-order hold on the road) at ``dt`` = 0.01 s. See
    ``docs/model.md`` for every equation.

    ## Action Space
    ``Box(-1, 1, (4,), float32)``: the actuator extension demands u₁..u₄
    (front-left, front-right, rear-left, rear-right) divided by the travel
    limit (0.25 m). Values outside [-1, 1] are clipped and counted in
    ``info["clipped"]``; NaN, inf or a wrong shape raise ``ActionError``.

    ## Observation Space
    ``Box(-inf, inf, (obs_dim,), float32)`` in SI units (or divided by nominal
    scales with ``scaled=True``). ``env.unwrapped.obs_layout`` names every block.
    In the default ``"full"`` mode: the state x (22: z, ż, θ, θ̇, φ, φ̇, wheel
    heights and speeds, actuator extensions and speeds), then the reference
    y_d = [z, z̈, θ, θ̈, φ, φ̈] for steps k..k+H, then the road heights under the
    four wheels for k..k+H (H = ``preview_steps``, 20 by default; 232 entries).
    The ``"sensor"`` mode holds only what the car measures (attitude, rates,
    accelerations, actuator positions and speeds) and the reference preview.

    ## Rewards
    The negative of the paper's stage cost (eq. 12): ``r = −(eᵀQe + uᵀRu)`` with
    ``e = y_d − y`` after the step and u the applied demand in metres;
    ``Q = diag(4e4, 0.04, 4e4, 0.04, 4e4, 0.04)``, ``R = 100·I`` by default.
    The terms are in ``info["cost_tracking"]`` and ``info["cost_control"]``.

    ## Starting State
    Static equilibrium on the road under the wheels at x = 0 (flat for the
    built-in roads). ``reset(seed=...)`` fixes the random road.

    ## Rendering
    ``render_mode="rgb_array"`` returns a 160 × 320 image: a front view (roll) and a side
    view (pitch) of the body over the road, displacements exaggerated five times.

    ## Episode End
    Truncation after the scenario's duration (15 s, 1500 steps by default).
    The linear plant never terminates; ``plant="nonlinear"`` terminates when the car
    leaves its validity envelope (pitch or roll beyond 45°, or a non-finite state;
    docs/model.md).

    ## Arguments
    - ``scenario``: ``"{road}/{reference}"``, e.g. ``"single-side/zero"``, ``"iso-c/step"``.
    - ``render_mode``: None or ``"rgb_array"``.

    The keyword options, generated from the Rust ``SimSpec`` (an unknown one raises
    ``UnknownNameError`` naming the closest):

    {options}

    ## Info
    ``y``, ``reference``, ``road``, ``u``, the cost terms, and the counts ``clipped``,
    ``saturated_travel`` and ``saturated_speed`` of this step. With ``randomize``, the
    reset info holds ``car_params``: what the car drew (also ``env.car_params()``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}  # noqa: RUF012

    def __init__(self, scenario: str = "single-side/zero", render_mode: str | None = None, **options: Any):
        if render_mode not in (None, *self.metadata["render_modes"]):
            from taps_gym.errors import ConfigError

            raise ConfigError(
                f"invalid value for `render_mode`: {render_mode!r} (allowed: None, 'rgb_array')"
            )
        self.render_mode = render_mode
        reject_fixed(options)
        self._sim = build_sim(scenario, 1, autoreset="disabled", **options)
        self.scenario = self._sim.scenario_name
        self.obs_layout: ObsLayout = layout_of(self._sim, bool(options.get("scaled", False)))
        dim = self._sim.obs_dim
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.dt: float = self._sim.dt
        self.max_episode_steps: int = self._sim.episode_steps
        q, r = self._sim.weights()
        self.Q, self.R = np.diag(q), np.diag(r)
        self.params: dict[str, Any] = self._sim.params()
        self.options = dict(options)
        self._obs = np.zeros((1, dim), dtype=np.float32)
        self._stats = np.zeros((1, STAT["N"]), dtype=np.float64)
        self._done = np.zeros(1, dtype=np.uint8)
        self._seeded = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        car_seed = None if seed is None else checked_seed(seed)
        super().reset(seed=seed)
        row = self._obs[0]
        if car_seed is not None:
            self._sim.reset_one(0, car_seed, row)
        elif not self._seeded:
            self._sim.reset_one(0, int(self.np_random.integers(0, 2**63)), row)
        else:
            # The next seed of the car's own stream: the same episodes as an autoresetting vector env.
            self._sim.reset_next(0, row)
        self._seeded = True
        info: dict[str, Any] = {"step": 0}
        if self.options.get("randomize"):
            info["car_params"] = self.car_params()
        return row.copy(), info

    def car_params(self) -> dict[str, Any]:
        """The parameters the car runs with this episode: its draw when ``randomize`` is set.

        ``self.params`` stays the nominal set the draws are made around.
        """
        return self._sim.car_params(0)

    def step(self, action):
        if not isinstance(action, np.ndarray) or action.dtype not in (np.float32, np.float64):
            action = np.asarray(action, dtype=np.float32)
        if action.shape != (4,):
            from taps_gym.errors import ActionError

            raise ActionError(f"`action` has the wrong shape: expected (4,), got {action.shape}")
        self._sim.step(np.ascontiguousarray(action), self._obs, self._stats, self._done)
        stats = self._stats[0].copy()
        # terminated: the nonlinear car left its validity envelope (docs/model.md); truncated: the time limit.
        terminated = bool(self._done[0] & _core.DONE_TERMINATED)
        truncated = bool(self._done[0] & _core.DONE_TRUNCATED)
        return (
            self._obs[0].copy(),
            float(stats[STAT["REWARD"]]),
            terminated,
            truncated,
            info_from_stats(stats),
        )

    def render(self):
        """With ``render_mode="rgb_array"``: front and side views of the body (displacements x5)."""
        if self.render_mode != "rgb_array":
            return None
        from taps_gym.render import render_attitude

        return render_attitude(self.state, self._stats[0, STAT["ROAD"] : STAT["ROAD"] + 4], self.params)

    @property
    def state(self) -> np.ndarray:
        """The full state x (``NX`` = 22 entries, float64; names in ``taps_gym.config.STATE_NAMES``)."""
        return self._sim.state(0)

    def linear_system(self):
        """The model matrices of this env's parameters and ``dt``."""
        from taps_gym.model import linear_system

        return linear_system(self.params, self.dt)


if FullCarEnv.__doc__:  # stripped under python -OO
    from taps_gym.config import options_docstring

    FullCarEnv.__doc__ = FullCarEnv.__doc__.replace("    {options}", options_docstring())
