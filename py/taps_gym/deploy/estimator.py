"""State estimation and observation building for the deploy path.

- :class:`SteadyStateKalman`: a steady-state Kalman filter on the discrete model
  (Ad, Bd, Dd at the deploy dt) that estimates the full 22-entry state from the
  17 sensor entries the car measures (attitude, rates, accelerations, actuator
  positions and speeds) and the applied demand. The road is unknown: it enters
  as process noise through Dd. The gain comes from the dual DARE. The filter is the
  deploy runtime's own (Rust, ``_core.DeployKalman``), so the Python loop and the
  ``taps-deploy`` binary share one implementation.
- :class:`ActuatorLpf`: the actuator low-pass filter (docs/design.md §2, eq. 6) per corner.
  The agent's action is the extension demand u; the car's servo takes a speed. The
  host sends the speed the LPF reaches at the end of the period under u, and maps
  a (supervised) speed back to the demand that produces it.
- :class:`ObservationBuilder`: the env's FULL-mode observation (same layout, same
  scaling) from the estimate, and the agent on it: the deploy runtime's controller,
  with the reference preview from the scenario spec (no simulator). The road preview
  comes from a road profile when one is given; without one it holds the estimated
  current road (``road_preview="hold"``, the default) or is zero (``"zero"``, which the
  agents cannot work with: they read the wheel states against the road they are told,
  see ``docs/deploy.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from taps_gym import _core
from taps_gym.config import ObsLayout, layout_of
from taps_gym.model import LinearSystem, linear_system

__all__ = [
    "DEFAULT_SENSOR_NOISE",
    "ActuatorLpf",
    "ObservationBuilder",
    "SteadyStateKalman",
    "evaluate_estimator",
    "sensor_matrix",
]

#: Default one-sigma sensor noise of the car (IMU and actuator encoders), in SI units, in sensor order.
DEFAULT_SENSOR_NOISE = np.array(
    [2e-5, 2e-4, 2e-4, 1e-3, 2e-3, 2e-3, 0.02, 0.05, 0.05] + [1e-5] * 4 + [1e-4] * 4, dtype=np.float64
)


def sensor_matrix(system: LinearSystem) -> np.ndarray:
    """C_s (17 × 22): the env's sensor entries as functions of the state (no feedthrough)."""
    return np.asarray(_core.deploy_sensor_matrix(dict(system.params), float(system.dt)), dtype=np.float64)


class SteadyStateKalman:
    """Current-estimate steady-state Kalman filter ``x̂(k|k)`` on the deploy model, with the road.

    The filter state is ``[x (22); w (4)]``: the car's state and the road heights under the
    four wheels, the road modelled as unknown first-order Gauss–Markov process noise
    ``w⁺ = ρ w + ξ`` (ρ close to 1; the warp combination of the road is not observable from
    the body, and ρ < 1 keeps it detectable). The car's state sees the road through Dd.
    The gain comes from the dual DARE. This is the deploy runtime's own filter
    (``taps_deploy::estimator::SteadyStateKalman``, through ``_core.DeployKalman``): the
    Python loop and the ``taps-deploy`` binary estimate with one implementation.

    Args:
        system: the model at the deploy dt (``linear_system(params, dt)``).
        sensor_noise: one-sigma noise of the 17 sensor entries (default: :data:`DEFAULT_SENSOR_NOISE`).
        road_step_sigma: one-sigma change of the road height per period, m.
        road_rho: ρ of the road model.
        process_sigma: a small extra white noise on every car state.
        resolution: quantization steps of the sensors (their variance step²/12 is added to R).

    Raises:
        ConfigError: a vector of the wrong length or with a non-finite entry, ρ outside (0, 1).
    """

    def __init__(
        self,
        system: LinearSystem,
        sensor_noise: np.ndarray | None = None,
        road_step_sigma: float = 0.005,
        road_rho: float = 0.995,
        process_sigma: float = 1e-5,
        resolution: np.ndarray | None = None,
    ):
        self.system = system
        self._rs = _core.DeployKalman(
            dict(system.params), float(system.dt),
            sensor_noise=None if sensor_noise is None else [float(v) for v in np.ravel(sensor_noise)],
            road_step_sigma=float(road_step_sigma), road_rho=float(road_rho), process_sigma=float(process_sigma),
            resolution=None if resolution is None else [float(v) for v in np.ravel(resolution)],
        )  # fmt: skip
        #: The gain (26 × 17): x̂(k|k) = x̂(k|k−1) + L (y − C x̂(k|k−1)).
        self.L = np.asarray(self._rs.gain, dtype=np.float64)
        self.Cx = sensor_matrix(system)
        self.C = np.hstack([self.Cx, np.zeros((17, 4))])
        self.spectral_radius = float(self._rs.spectral_radius)

    @property
    def x(self) -> np.ndarray:
        """The current estimate of the car's state (22)."""
        return np.asarray(self._rs.x, dtype=np.float64)

    @property
    def road(self) -> np.ndarray:
        """The current estimate of the road heights under the wheels (4)."""
        return np.asarray(self._rs.road, dtype=np.float64)

    @property
    def updates(self) -> int:
        """Measurement updates done."""
        return int(self._rs.updates)

    @property
    def skipped(self) -> int:
        """Periods without a complete sensor set (predict only)."""
        return int(self._rs.skipped)

    def reset(self, x0: np.ndarray | None = None) -> None:
        self._rs.reset(None if x0 is None else [float(v) for v in np.ravel(x0)])

    def update(self, y: np.ndarray | None) -> np.ndarray:
        """The measurement update with this period's sensors (None: no complete set, predict only)."""
        return np.asarray(
            self._rs.update(None if y is None else [float(v) for v in np.ravel(y)]), dtype=np.float64
        )

    def predict(self, u: np.ndarray) -> None:
        """The time update with the demand u applied over the period."""
        self._rs.predict([float(v) for v in np.ravel(u)])


@dataclass(frozen=True)
class ActuatorLpf:
    """The per-corner actuator LPF over one period: [u', u̇']⁺ = Φ [u', u̇'] + Γ u."""

    a00: float
    a01: float
    a10: float
    a11: float
    b0: float
    b1: float
    travel: float

    @classmethod
    def from_system(cls, system: LinearSystem) -> ActuatorLpf:
        ad, bd = system.Ad, system.Bd
        return cls(
            float(ad[14, 14]), float(ad[14, 18]), float(ad[18, 14]), float(ad[18, 18]),
            float(bd[14, 0]), float(bd[18, 0]), float(system.params["travel_limit"]),
        )  # fmt: skip

    def speed_for_demand(self, pos: np.ndarray, vel: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The actuator speed at the end of the period under demand u (the command the host sends)."""
        return self.a10 * pos + self.a11 * vel + self.b1 * u

    def demand_for_speed(self, pos: np.ndarray, vel: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The demand u that brings the actuator speed to v at the end of the period."""
        return (v - self.a10 * pos - self.a11 * vel) / self.b1

    def step(self, pos: np.ndarray, vel: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.a00 * pos + self.a01 * vel + self.b0 * u, self.a10 * pos + self.a11 * vel + self.b1 * u


class ObservationBuilder:
    """The agent's FULL-mode observation from an estimated state, and the agent on it.

    Both are the deploy runtime's controller (``_core.DeployController``, the code the
    ``taps-deploy`` binary runs): the agent is built from the model (parameters, dt, the
    cost and the layout), and the reference and road previews come from the scenario spec,
    with no simulator. ``agent="passive"`` with ``scaled`` set builds the observation for a
    Python policy (an SB3 zip) that reads it through :meth:`build`.
    """

    def __init__(
        self,
        agent: str = "passive",
        reference: str = "zero",
        *,
        dt: float = 0.01,
        duration: float = 60.0,
        preset: str = "default",
        params: dict[str, Any] | None = None,
        reference_options: dict[str, Any] | None = None,
        preview_steps: int = 20,
        road_profile: str | None = None,
        road_preview: str = "hold",
        scaled: bool = False,
    ):
        self.controller = _core.DeployController(
            agent,
            reference,
            reference_options=reference_options,
            preset=preset,
            params=params,
            dt=dt,
            preview_steps=preview_steps,
            duration=duration,
            road_profile=road_profile,
            road_preview=road_preview,
            scaled=scaled,
        )
        self.layout: ObsLayout = layout_of(self.controller, self.controller.scaled)
        self.k = 0

    @property
    def params(self) -> dict[str, Any]:
        """The vehicle parameters of the controller's model."""
        return dict(self.controller.params())

    def reference_now(self) -> np.ndarray:
        """y_d at the current step (6,)."""
        return np.asarray(self.controller.reference(self.k))

    def build(self, x_hat: np.ndarray, road: np.ndarray | None = None) -> np.ndarray:
        """The observation for ``x_hat`` at the current step (float32, the agent's layout).

        The road preview: the profile's when one was given; else ``road``: the estimated
        current road (4) held over the preview, or a whole preview ((H+1) × 4); else what
        ``road_preview`` says (the estimate held, or zero).
        """
        r = np.zeros(4) if road is None else np.asarray(road, dtype=np.float64)
        whole = r.ravel().tolist() if r.ndim == 2 else None
        held = r.tolist() if r.ndim == 1 else [0.0] * 4
        return self.controller.observe(np.asarray(x_hat, dtype=np.float64).tolist(), held, self.k, whole)

    def act(self) -> np.ndarray:
        """The agent's action (u / travel, 4) on the last observation built."""
        return np.asarray(self.controller.act())

    def advance(self) -> None:
        """Move the previews one period on (call once per ACTIVE period)."""
        self.k += 1


WAYS = ("full", "no_lookahead", "zero_road", "estimated")


def evaluate_estimator(
    agent_name: str,
    scenario: str,
    *,
    seeds: tuple[int, ...] = (0,),
    duration: float | None = None,
    sensor_noise: np.ndarray | None = None,
    noise_scale: float = 1.0,
    resolution: np.ndarray | None = None,
    env_options: dict[str, Any] | None = None,
    ways: tuple[str, ...] = WAYS,
) -> dict[str, dict[str, float]]:
    """Episode cost J and attitude tracking RMS of one agent on one scenario, several ways, in the env.

    - ``full``: the env's own observation (true state, true road preview);
    - ``no_lookahead``: the true state, the road preview held at the true current road;
    - ``zero_road``: the true state, the road preview all zero;
    - ``estimated``: what the deploy loop does: the Kalman estimate of the state and the
      current road from noisy (and, with ``resolution``, quantized) sensors, preview held.

    Returns ``{way: {"J": ..., "rms_z": ..., "rms_theta": ..., "rms_phi": ...}}`` averaged
    over seeds; the RMS is of the tracking error y_d − y over the whole episode.
    """
    from taps_gym.envs import FullCarEnv
    from taps_gym.registry import resolve_agent

    opts = dict(env_options or {})
    if duration is not None:
        opts["duration"] = duration
    factory = resolve_agent(agent_name)
    opts = {**factory.env_options, **opts}
    results: dict[str, list[dict[str, float]]] = {w: [] for w in ways}
    rng = np.random.default_rng(12345)
    for seed in seeds:
        for way in ways:
            env = FullCarEnv(scenario, **opts)
            agent = factory.build(env)
            system = linear_system(env.params, env.dt)
            layout = env.obs_layout
            noise = (DEFAULT_SENSOR_NOISE if sensor_noise is None else sensor_noise) * noise_scale
            kf = SteadyStateKalman(system, noise, resolution=resolution)
            scales = layout.scales() if layout.scaled else np.ones(layout.dim)
            st, rd = layout["state"].slice, layout["road"].slice
            rows = layout["road"].shape[0]
            obs, _ = env.reset(seed=seed)
            errs, J = [], 0.0
            for _ in range(env.max_episode_steps):
                o = layout.unscale(obs)
                if way == "no_lookahead":
                    o[rd] = np.tile(o[rd][:4], rows)
                elif way == "zero_road":
                    o[rd] = 0.0
                elif way == "estimated":
                    y = kf.Cx @ env.state + rng.normal(0.0, 1.0, 17) * noise
                    if resolution is not None:
                        y = np.round(y / resolution) * resolution
                    o[st] = kf.update(y)
                    o[rd] = np.tile(kf.road, rows)
                action, _ = agent.predict((o / scales).astype(np.float32), deterministic=True)
                action = np.clip(np.asarray(action, dtype=np.float64).reshape(4), -1.0, 1.0)
                kf.predict(action * env.params["travel_limit"])
                obs, reward, _, truncated, info = env.step(action.astype(np.float32))
                J -= reward
                errs.append(np.asarray(info["reference"], dtype=np.float64) - np.asarray(info["y"]))
                if truncated:
                    break
            e = np.array(errs)
            results[way].append(
                {
                    "J": J,
                    "rms_z": float(np.sqrt(np.mean(e[:, 0] ** 2))),
                    "rms_theta": float(np.sqrt(np.mean(e[:, 2] ** 2))),
                    "rms_phi": float(np.sqrt(np.mean(e[:, 4] ** 2))),
                }
            )
    return {way: {k: float(np.mean([r[k] for r in rows])) for k in rows[0]} for way, rows in results.items()}
