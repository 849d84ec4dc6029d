"""The host's per-tick work without I/O, and the HIL car's plant, plus a lockstep closed loop.

:class:`HostPipeline` is what ``taps deploy`` does each tick between receiving and
sending: decode and check frames, estimate, build the observation, predict, turn
the demand into an actuator speed through the LPF model, supervise, encode.
:class:`CarModel` is what ``taps sim-car`` does each tick: apply the latest speed
command to the env-core plant and encode the sensor frames.

Speed command ↔ plant (the one convention both sides share): the car's actuator
is the env's LPF. The host sends v = the LPF speed at the end of the period under
the agent's demand u, from its current estimate of the actuator state. The car's
servo model picks the demand that brings its own LPF to speed v at the end of the
period, u = (v − a10·u' − a11·u̇')/b1, and steps the env plant with it. With the
two actuator states equal this gives back u exactly, so the closed loop over CAN is
the env's closed loop up to the estimator, quantization and timing.

:func:`run_lockstep` runs both through encoded frames with no bus and no timing:
the deterministic reference for the closed loop over a real bus.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import can
import numpy as np

from taps_gym.config import ACTUATOR, ACTUATOR_SPEED, build_sim
from taps_gym.deploy.codec import SENSOR_MESSAGES, Codec, sensor_resolution
from taps_gym.deploy.estimator import (
    DEFAULT_SENSOR_NOISE,
    ActuatorLpf,
    ObservationBuilder,
    SteadyStateKalman,
    sensor_matrix,
)
from taps_gym.deploy.supervisor import Event, Frame, Mode, Output, State, Supervisor, SupervisorConfig
from taps_gym.errors import ConfigError
from taps_gym.model import linear_system

__all__ = [
    "CarConfig", "CarModel", "HostConfig", "HostPipeline", "TickResult", "run_lockstep",
]  # fmt: skip

DBC_V_MAX = 0.5


def _controller_agent(name: str) -> tuple[str, Any]:
    """The deploy controller's agent spec of an agent name, and a Python policy if it needs one.

    ``passive``, ``lqr``, ``mpc`` (with options) and ONNX files run in the Rust controller,
    as in the ``taps-deploy`` binary; a shipped policy runs as its ONNX export. Only an SB3
    zip or run directory runs in Python (torch): the controller then builds its observation.
    """
    from taps_gym.registry import deploy_agent_spec, resolve_agent

    spec = deploy_agent_spec(name)
    if spec.endswith(".onnx") and not spec.startswith("onnx:"):
        spec = f"onnx:{spec}"
    if spec.split(":", 1)[0].strip() in ("passive", "lqr", "mpc", "onnx"):
        return spec, None
    policy = getattr(resolve_agent(name), "policy", None)
    if policy is None:
        raise ConfigError(
            f"invalid value for `agent`: {name!r} (allowed: passive, lqr, mpc, onnx:PATH, a policy)"
        )
    return "passive", policy


@dataclass
class HostConfig:
    """What the host runs: the agent, the reference it tracks, the model and the limits."""

    agent: str = "mpc"
    reference: str = "step"
    reference_options: dict[str, Any] | None = None
    preset: str = "vehicle"
    params: dict[str, Any] | None = None
    dt: float = 0.01
    preview_steps: int = 20
    duration: float = 20.0
    road_profile: str | None = None
    road_preview: str = "hold"
    v_max: float | None = None
    a_max: float = 20.0
    timeout_periods: float = 5.0
    bad_frames_limit: int = 3
    recover_frames: int = 5
    frozen_frames: int = 10
    deadline: float | None = None
    sensor_noise: list[float] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class TickResult:
    """Everything one host tick computed (for the log and the loop's statistics)."""

    complete: bool
    sensors: np.ndarray
    x_hat: np.ndarray
    road_hat: np.ndarray
    y_d: np.ndarray
    action: np.ndarray | None
    u: np.ndarray | None
    v_desired: np.ndarray | None
    output: Output
    v_sent: np.ndarray
    u_applied: np.ndarray
    frames: list[can.Message]
    compute_s: float
    error: str = ""
    active_index: int = -1


class HostPipeline:
    """The host's tick logic on an injected clock (no I/O)."""

    def __init__(
        self,
        cfg: HostConfig,
        clock: Callable[[], float] = time.perf_counter,
        on_event: Callable[[Event], None] | None = None,
    ):
        self.cfg = cfg
        self.clock = clock
        self.codec = Codec()
        spec, self.policy = _controller_agent(cfg.agent)
        env_options = dict(getattr(self.policy, "env_options", {}) or {})
        if env_options.get("obs_mode", "full") != "full":
            raise ConfigError(
                f"invalid value for `agent`: {cfg.agent!r} reads the {env_options['obs_mode']!r} observation "
                "(allowed: a policy of the 'full' observation, which the estimator gives)"
            )
        self.builder = ObservationBuilder(
            spec,
            cfg.reference,
            reference_options=cfg.reference_options,
            dt=cfg.dt,
            duration=cfg.duration,
            preset=cfg.preset,
            params=cfg.params,
            preview_steps=int(env_options.get("preview_steps", cfg.preview_steps)),
            road_profile=cfg.road_profile,
            road_preview=cfg.road_preview,
            scaled=bool(env_options.get("scaled", False)),
        )
        self.layout = self.builder.layout
        if (
            self.policy is not None
            and getattr(self.policy, "observation_dim", self.layout.dim) != self.layout.dim
        ):
            raise ConfigError(
                f"invalid value for `agent`: {cfg.agent!r} expects observation dim {self.policy.observation_dim}, "
                f"the deploy observation has {self.layout.dim} (preview_steps={self.layout.preview_steps})"
            )
        self.params = self.builder.params
        self.dt = float(cfg.dt)
        self.system = linear_system(self.params, self.dt)
        noise = (
            DEFAULT_SENSOR_NOISE
            if cfg.sensor_noise is None
            else np.asarray(cfg.sensor_noise, dtype=np.float64)
        )
        self.kf = SteadyStateKalman(self.system, noise, resolution=sensor_resolution(self.codec))
        self.lpf = ActuatorLpf.from_system(self.system)
        v_max = cfg.v_max if cfg.v_max is not None else (self.params.get("speed_limit") or 0.3)
        if not 0 < v_max <= DBC_V_MAX:
            raise ConfigError(
                f"invalid value for `v_max`: {v_max} (allowed: 0 < v_max <= {DBC_V_MAX} m/s, the DBC range)"
            )
        self.sup_config = SupervisorConfig(
            period=self.dt,
            v_max=float(v_max),
            a_max=float(cfg.a_max),
            timeout_periods=cfg.timeout_periods,
            bad_frames_limit=cfg.bad_frames_limit,
            recover_frames=cfg.recover_frames,
            frozen_frames=cfg.frozen_frames,
            deadline=cfg.deadline,
        )
        self.sup = Supervisor(self.sup_config, clock, on_event)
        self.latest: dict[str, dict[str, float]] = {}
        self.fresh: set[str] = set()
        self.active_ticks = 0
        self.late_ticks = 0
        self.travel = float(self.params["travel_limit"])

    # -- receive -------------------------------------------------------------------------------
    def on_message(self, msg: can.Message, t: float | None = None) -> Frame | None:
        """Decode and check one received frame; a valid sensor frame updates the latest values."""
        frame = self.codec.decode(msg, self.clock() if t is None else t)
        if frame is None:
            return None
        if self.sup.on_frame(frame) and frame.name in SENSOR_MESSAGES:
            self.latest[frame.name] = dict(frame.signals)
            self.fresh.add(frame.name)
        return frame

    @property
    def complete(self) -> bool:
        """Whether a fresh valid frame of every sensor message arrived since the last tick."""
        return len(self.fresh) == len(SENSOR_MESSAGES)

    # -- tick ------------------------------------------------------------------------------------
    def tick(
        self,
        inputs_time: float | None = None,
        applied: np.ndarray | None = None,
        state: np.ndarray | None = None,
        road: np.ndarray | None = None,
    ) -> TickResult:
        """One control period: estimate, predict, supervise, encode (the frames are not sent here).

        Replay hooks: ``applied`` is the demand the car actually got this period (used for the
        estimator's time update instead of this tick's own command); ``state`` and ``road``
        ((H+1) × 4) replace the estimate and the road preview in the agent's observation.
        """
        inputs_time = self.clock() if inputs_time is None else inputs_time
        complete = self.complete
        sensors = self.codec.sensors_from(self.latest) if complete else np.full(17, np.nan)
        x_hat = self.kf.update(sensors if complete else None).copy()
        road_hat = self.kf.road.copy()
        if state is not None:
            x_hat = np.asarray(state, dtype=np.float64)
        obs = self.builder.build(x_hat, road_hat if road is None else road)
        y_d = self.builder.reference_now()
        pos, vel = x_hat[ACTUATOR], x_hat[ACTUATOR_SPEED]
        t0 = self.clock()
        action: np.ndarray | None = None
        u = v_des = None
        error = ""
        try:
            if self.policy is None:
                action = self.builder.act()
            else:
                raw, _ = self.policy.predict(obs, deterministic=True)
                action = np.asarray(raw, dtype=np.float64)
        except Exception as e:  # the supervisor turns a failing controller into FAULT
            error = f"{type(e).__name__}: {e}"
        compute = self.clock() - t0
        command: Any = None
        if action is not None:
            if action.shape == (4,):
                u = np.clip(action, -1.0, 1.0) * self.travel
                v_des = self.lpf.speed_for_demand(pos, vel, u)
                command = v_des
            else:
                command = action
        out = self.sup.step(command, inputs_time)
        frames = self.codec.command_frames(
            out, exec_time=self.clock() - inputs_time, late_ticks=self.late_ticks
        )
        v_sent = self.codec.sent_speeds(frames[0])
        u_applied = self.lpf.demand_for_speed(pos, vel, v_sent)
        self.kf.predict(u_applied if applied is None else np.asarray(applied, dtype=np.float64))
        index = -1
        if out.state == State.ACTIVE:
            index = self.active_ticks
            self.builder.advance()
            self.active_ticks += 1
        self.fresh.clear()
        return TickResult(
            complete,
            sensors,
            x_hat,
            road_hat,
            y_d,
            action,
            u,
            v_des,
            out,
            v_sent,
            u_applied,
            frames,
            compute,
            error,
            index,
        )

    def safe_frames(self, reason: str, clean: bool = False) -> list[can.Message]:
        """The SAFE frames of a shutdown: a clean end (``clean``) disarms to STANDBY, anything else
        latches ESTOP INTERRUPTED; a latched FAULT or ESTOP keeps its state, so the car's last
        HOST_STATUS is the real one."""
        out = self.sup.shutdown(reason, clean)
        return self.codec.command_frames(out, late_ticks=self.late_ticks)


@dataclass
class CarConfig:
    """The HIL car: road, plant parameters, sensor noise."""

    road: str = "single-side"
    road_options: dict[str, Any] | None = None
    preset: str = "vehicle"
    params: dict[str, Any] | None = None
    dt: float = 0.01
    duration: float = 3600.0
    seed: int = 0
    noise: float = 1.0
    sensor_noise: list[float] | None = None
    quality: int = 15
    cmd_timeout_periods: float = 5.0
    hold_until_active: bool = True
    plant: str = "linear"
    plant_options: dict[str, Any] | None = None
    #: Per-car parameter randomization, name → (kind, low, high) as an env's ``randomize``:
    #: the car draws its parameters from ``seed`` at reset, like an env's car.
    randomize: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class CarState:
    """What the car knows of the host's commands."""

    v: np.ndarray = field(default_factory=lambda: np.zeros(4))
    mode: Mode = Mode.SAFE
    last_cmd_t: float | None = None
    last_counter: int | None = None
    commands: int = 0
    bad_commands: int = 0
    host_state: int | None = None
    host_fault: int = 0
    last_host_t: float | None = None
    new_command: bool = False


class CarModel:
    """The env-core plant with the speed-commanded actuator and the car's sensor frames."""

    def __init__(self, cfg: CarConfig, rng_seed: int | None = None):
        self.cfg = cfg
        self.codec = Codec()
        self.sim = build_sim(
            f"{cfg.road}/zero",
            1,
            autoreset="disabled",
            dt=cfg.dt,
            duration=cfg.duration,
            obs_mode="full",
            preview_steps=0,
            preset=cfg.preset,
            params=cfg.params,
            road_options=cfg.road_options,
            plant=cfg.plant,
            plant_options=cfg.plant_options,
            randomize=cfg.randomize,
        )
        self._obs = np.zeros((1, self.sim.obs_dim), dtype=np.float32)
        self._stats = np.zeros((1, _stat("N")), dtype=np.float64)
        self._done = np.zeros(1, dtype=np.uint8)
        self.sim.reset([cfg.seed], self._obs)
        # The servo model is the nominal one (the shared speed ↔ demand convention, so the drawn
        # car answers the agent's demand as the env's drawn car does); the sensors measure the
        # drawn car (its accelerations).
        self.params = dict(self.sim.params())
        self.car_params = dict(self.sim.car_params(0))
        self.system = linear_system(self.params, cfg.dt)
        self.lpf = ActuatorLpf.from_system(self.system)
        self.cs = sensor_matrix(linear_system(self.car_params, cfg.dt) if cfg.randomize else self.system)
        self.travel = float(self.params["travel_limit"])
        noise = (
            DEFAULT_SENSOR_NOISE
            if cfg.sensor_noise is None
            else np.asarray(cfg.sensor_noise, dtype=np.float64)
        )
        self.noise = noise * cfg.noise
        self.rng = np.random.default_rng(cfg.seed if rng_seed is None else rng_seed)
        self.cmd = CarState()
        self.started = not cfg.hold_until_active
        self.k = 0
        self.y = np.zeros(6)
        self.u = np.zeros(4)
        self.saturated_speed = 0
        self.saturated_travel = 0
        self.cost = 0.0

    @property
    def x(self) -> np.ndarray:
        return self.sim.state(0)

    def sensors(self) -> np.ndarray:
        """The true sensor vector C_s x."""
        return self.cs @ self.x

    def measured(self) -> np.ndarray:
        return self.sensors() + self.rng.normal(0.0, 1.0, 17) * self.noise

    def on_message(self, msg: can.Message, t: float) -> None:
        """Take a SUSP_CMD (CRC and counter checked) or HOST_STATUS from the bus."""
        name = self.codec.name_of(msg.arbitration_id)
        if name not in ("SUSP_CMD", "HOST_STATUS"):
            return
        frame = self.codec.decode(msg, t)
        if frame is None or not (frame.crc_ok and frame.length_ok):
            self.cmd.bad_commands += 1
            return
        if name == "HOST_STATUS":
            self.cmd.host_state = int(frame.signals["STATE"])
            self.cmd.host_fault = int(frame.signals["FAULT_CODE"])
            self.cmd.last_host_t = t
            return
        if self.cmd.last_counter is not None and frame.counter == self.cmd.last_counter:
            self.cmd.bad_commands += 1
            return
        self.cmd.last_counter = frame.counter
        self.cmd.mode = Mode(int(frame.signals["MODE"]))
        self.cmd.v = np.array([frame.signals[f"V_CMD_{i}"] for i in range(1, 5)])
        self.cmd.last_cmd_t = t
        self.cmd.commands += 1
        self.cmd.new_command = True
        if self.cmd.mode == Mode.ACTIVE:
            self.started = True

    def command_speeds(self, t: float) -> np.ndarray:
        """The speeds the servo applies now: the latest ACTIVE command, zero when SAFE or stale."""
        c = self.cmd
        fresh = c.last_cmd_t is not None and t - c.last_cmd_t <= self.cfg.cmd_timeout_periods * self.cfg.dt
        return c.v.copy() if (fresh and c.mode == Mode.ACTIVE) else np.zeros(4)

    def step(self, v: np.ndarray) -> None:
        """One period of the plant with actuator speed command v (the servo model above)."""
        x = self.x
        u = self.lpf.demand_for_speed(x[ACTUATOR], x[ACTUATOR_SPEED], np.asarray(v, dtype=np.float64))
        action = np.clip(u / self.travel, -1.0, 1.0)
        self.sim.step(action, self._obs, self._stats, self._done)
        s = self._stats[0]
        y0 = _stat("Y")
        self.y = s[y0 : y0 + 6].copy()
        self.u = action * self.travel
        self.saturated_speed += int(s[_stat("SAT_SPEED")])
        self.saturated_travel += int(s[_stat("SAT_TRAVEL")])
        self.k += 1

    def frames(self, sensors: np.ndarray | None = None) -> list[can.Message]:
        return self.codec.sensor_frames(
            self.measured() if sensors is None else sensors, quality=self.cfg.quality
        )


def _stat(key: str) -> int:
    from taps_gym.config import STAT

    return int(STAT[key])


@dataclass
class LockstepResult:
    """A closed loop run with no bus: per ACTIVE step, the car's outputs and the host's commands."""

    y: np.ndarray
    y_d: np.ndarray
    u: np.ndarray
    v: np.ndarray
    states: list[str]
    events: list[Event]
    limited: int
    outputs: list[Output]

    def rms_error(self) -> np.ndarray:
        """RMS of y_d − y per output (6)."""
        return np.sqrt(np.mean((self.y_d - self.y) ** 2, axis=0))


def run_lockstep(
    host_cfg: HostConfig, car_cfg: CarConfig, steps: int | None = None, arm_after: int = 2
) -> LockstepResult:
    """Host and car through encoded frames, one period at a time, on a fake clock."""
    t = [0.0]

    def clock() -> float:
        return t[0]

    host = HostPipeline(host_cfg, clock)
    car = CarModel(car_cfg)
    steps = round(host_cfg.duration / host_cfg.dt) if steps is None else steps
    ys, yds, us, vs, states, outs = [], [], [], [], [], []
    tick = 0
    while host.active_ticks < steps and tick < steps + 100:
        for msg in car.frames():
            host.on_message(msg, t[0])
        res = host.tick(t[0])
        outs.append(res.output)
        states.append(res.output.state.name)
        if res.output.state == State.STANDBY and tick >= arm_after:
            host.sup.arm()
        for msg in res.frames:
            car.on_message(msg, t[0])
        t[0] += host.dt
        if car.started:
            car.step(car.command_speeds(t[0]))
        if res.active_index >= 0:
            ys.append(car.y.copy())
            yds.append(res.y_d)
            us.append(car.u.copy())
            vs.append(res.v_sent)
        if res.output.state in (State.FAULT, State.ESTOP):
            break
        tick += 1
    yd = np.array(yds) if yds else np.zeros((0, 6))
    # y after step k is compared with the reference of step k+1, as the env's reward does.
    yd_next = np.vstack([yd[1:], yd[-1:]]) if len(yd) else yd
    return LockstepResult(
        np.array(ys).reshape(-1, 6), yd_next, np.array(us).reshape(-1, 4), np.array(vs).reshape(-1, 4),
        states, list(host.sup.events), host.sup.limited_count, outs,
    )  # fmt: skip
