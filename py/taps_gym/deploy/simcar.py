"""``taps sim-car``: the vehicle's ECUs on any python-can bus, with the env-core plant (HIL).

Every period the car takes the latest SUSP_CMD (CRC and counter checked; SAFE, or
no valid command for ``cmd_timeout_periods``, means zero speed), steps the plant
with the speed command (see :mod:`taps_gym.deploy.host` for the servo model), and
publishes BODY_ATTITUDE, BODY_RATES, BODY_ACCEL and ACT_STATUS_1..4 with sensor
noise. By default the plant waits at its initial state until the first ACTIVE
command, so the host's scenario clock and the road start together.

Fault injection (``--fault``, repeatable), ``KIND[:TARGET][=VALUE][@T0[-T1]]`` with
times in s of scenario time (plant steps × dt):

- ``drop:MSG`` stop sending MSG;             - ``slow:MSG=HZ`` send MSG at HZ only;
- ``delay:MSG=S`` send MSG S seconds late (rounded to periods);
- ``jitter[:MSG]=S`` hold each sensor frame (of MSG, or of every message) back by a random
  extra delay, uniform in [0, S] s, drawn from the car's seed (a message's frames keep their order);
- ``corrupt-crc:MSG`` wrong CRC;             - ``repeat-counter:MSG`` counter stuck;
- ``freeze:MSG`` repeat the last values;     - ``range:SIGNAL`` an out-of-range value;
- ``actuator:I`` fault bits on actuator I;   - ``foreign`` send a SUSP_CMD from the car;
- ``noise=SCALE`` extra sensor noise (× the default noise);
- ``bus-load=S`` a delay of S seconds before each frame (a loaded bus).

``randomize`` (``taps sim-car --randomize SUITE``: the plant, plant options, preset and
per-car randomization of the suite's first scenario) makes the car draw its parameters
from ``seed`` as an env's car does at reset; the report's ``car_params`` has the draw.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import can
import numpy as np

from taps_gym.deploy.codec import SENSOR_MESSAGES, SENSOR_SIGNALS
from taps_gym.deploy.host import CarConfig, CarModel
from taps_gym.deploy.loop import open_bus
from taps_gym.deploy.mcaplog import SessionLog
from taps_gym.deploy.supervisor import Mode
from taps_gym.errors import ConfigError

__all__ = ["FaultSpec", "SimCar", "SimCarConfig", "SimCarReport", "parse_fault"]

#: The jitter draws' own random stream (next to the car's seed), apart from the sensor noise.
JITTER_STREAM = 0x7A

FAULT_KINDS = (
    "drop", "slow", "delay", "jitter", "corrupt-crc", "repeat-counter", "freeze", "range", "actuator", "foreign", "noise",
    "bus-load", "operator",
)  # fmt: skip


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    target: str | None = None
    value: float | None = None
    t0: float = 0.0
    t1: float = math.inf

    def active(self, t: float) -> bool:
        return self.t0 <= t < self.t1


def parse_fault(text: str) -> FaultSpec:
    """``"drop:BODY_RATES@1.0"``, ``"delay:ACT_STATUS_2=0.03@1-2"``, ``"noise=3"``, ``"foreign@0.5"``."""
    body, _, when = text.partition("@")
    head, _, value = body.partition("=")
    kind, _, target = head.partition(":")
    kind = kind.strip()
    if kind not in FAULT_KINDS:
        raise ConfigError(f"unknown fault kind {kind!r} in {text!r}; valid: {', '.join(FAULT_KINDS)}")
    t0, t1 = 0.0, math.inf
    try:
        if when:
            a, _, b = when.partition("-")
            t0 = float(a)
            t1 = float(b) if b else math.inf
        val = float(value) if value else None
    except ValueError:
        raise ConfigError(
            f"fault {text!r}: times and values must be numbers (KIND[:TARGET][=VALUE][@T0[-T1]])"
        ) from None
    target = target.strip() or None
    names = set(SENSOR_MESSAGES)
    signals = {s for _, s in SENSOR_SIGNALS}
    if kind in ("drop", "slow", "delay", "corrupt-crc", "repeat-counter", "freeze") and target not in names:
        raise ConfigError(f"fault {text!r}: target must be one of {', '.join(SENSOR_MESSAGES)}")
    if kind == "jitter" and target is not None and target not in names:
        raise ConfigError(
            f"fault {text!r}: target must be one of {', '.join(SENSOR_MESSAGES)} (or none: all)"
        )
    if kind == "range" and target not in signals:
        raise ConfigError(f"fault {text!r}: target must be a sensor signal: {', '.join(sorted(signals))}")
    if kind == "actuator" and target not in ("1", "2", "3", "4"):
        raise ConfigError(f"fault {text!r}: target must be an actuator 1..4")
    if kind in ("slow", "delay", "jitter", "noise", "bus-load") and val is None:
        raise ConfigError(f"fault {text!r} needs =VALUE")
    if kind == "jitter" and val is not None and not 0.0 <= val <= 1.0:
        raise ConfigError(f"fault {text!r}: the jitter must be 0..1 s")
    if kind == "operator" and not (val is not None and 0.0 < val <= 10.0):
        raise ConfigError(f"fault {text!r}: the operator panel's heartbeat period must be 0 < VALUE <= 10 s")
    return FaultSpec(kind, target, val, t0, t1)


@dataclass
class SimCarConfig(CarConfig):
    """The HIL car on a bus."""

    interface: str = "virtual"
    channel: str = "car0"
    bitrate: int | None = 500_000
    bus_kwargs: dict[str, Any] = field(default_factory=dict)
    faults: list[FaultSpec] = field(default_factory=list)
    max_time: float = 120.0
    idle_exit: float = 1.0
    log: str | None = None
    report: str | None = None
    rt_priority: int = 0
    precise_timing: bool = True

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["faults"] = [f.__dict__ for f in self.faults]
        return d


@dataclass
class SimCarReport:
    ticks: int = 0
    plant_steps: int = 0
    commands: int = 0
    bad_commands: int = 0
    stale_ticks: int = 0
    overruns: int = 0
    saturated_speed: int = 0
    saturated_travel: int = 0
    jittered: int = 0
    reason: str = ""
    rms: dict[str, float] = field(default_factory=dict)
    #: The car's parameters (drawn from the seed when randomized, else the nominal ones).
    car_params: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class SimCar:
    """The car's ECUs. Pass ``bus`` to use an already open bus (it is not closed then)."""

    def __init__(
        self, cfg: SimCarConfig, bus: can.BusABC | None = None, clock: Callable[[], float] = time.perf_counter
    ):
        self.cfg = cfg
        self.clock = clock
        self.model = CarModel(cfg)
        self._own_bus = bus is None
        self.bus = (
            bus if bus is not None else open_bus(cfg.interface, cfg.channel, cfg.bitrate, **cfg.bus_kwargs)
        )
        self.report = SimCarReport(car_params=dict(self.model.car_params))
        self.log = (
            SessionLog(cfg.log, "sim-car", {**cfg.to_dict(), "car_params": self.report.car_params})
            if cfg.log
            else None
        )
        self._stop = threading.Event()
        self._pending: list[tuple[int, can.Message]] = []
        # Jittered frames, (due time on the car's clock, message name, frame), in sending order.
        self._held: list[tuple[float, str, can.Message]] = []
        self._jitter_rng = np.random.default_rng([cfg.seed, JITTER_STREAM])
        self._bus_load = 0.0
        self._operator_last = -math.inf
        self._frozen: dict[str, dict[str, float]] = {}
        self._last_sent: dict[str, int] = {}
        self._counter_stuck: dict[str, int] = {}
        self._t0_wall = time.time()
        self._t0 = clock()
        self._ys: list[np.ndarray] = []

    def stop(self) -> None:
        self._stop.set()

    def _sleep_until(self, t: float) -> None:
        """Sleep to within a millisecond of ``t``, then yield until ``t``: ECU-like publishing times."""
        remaining = t - self.clock()
        if not self.cfg.precise_timing:
            time.sleep(max(0.0, remaining))
            return
        if remaining > 0.0015:
            time.sleep(remaining - 0.001)
        while self.clock() < t:
            time.sleep(0)  # releases the GIL: the deploy thread of an in-process run keeps running

    def _wait(self, t: float) -> None:
        """Sleep until ``t``, sending each held-back (jittered) frame when it comes due."""
        while self._held and self._held[0][0] < t:
            self._sleep_until(self._held[0][0])
            self._release(self.clock())
        self._sleep_until(t)

    def _send(self, msg: can.Message) -> None:
        if self._bus_load > 0:
            time.sleep(self._bus_load)
        self.bus.send(msg)

    def _release(self, now: float) -> None:
        """Send the held-back frames due by ``now``, in order."""
        while self._held and self._held[0][0] <= now:
            self._send(self._held.pop(0)[2])

    def _jitter(self, name: str, t: float) -> float:
        """The largest active jitter bound for message ``name`` (0: none)."""
        bounds = [float(f.value or 0.0) for f in self._faults("jitter", t) if f.target in (None, name)]
        return max(bounds, default=0.0)

    def _dispatch(self, frames: list[can.Message], t_s: float) -> None:
        """Send this period's frames now, or hold each jittered one back by its random delay."""
        now = self.clock()
        self._release(now)
        for msg in frames:
            name = self.model.codec.name_of(msg.arbitration_id)
            spread = self._jitter(name, t_s) if name in SENSOR_MESSAGES else 0.0
            before = [due for due, n, _ in self._held if n == name]
            if spread <= 0.0 and not before:
                self._send(msg)
                continue
            due = now + (float(self._jitter_rng.uniform(0.0, spread)) if spread > 0.0 else 0.0)
            # A message's frames keep their order: none overtakes one held back before it.
            self._held.append((max([due, *before]), name, msg))
            self._held.sort(key=lambda h: h[0])  # stable: equal times keep the sending order
            if spread > 0.0:
                self.report.jittered += 1
        self._release(self.clock())

    def _operator_panel(self, t_wall: float) -> None:
        """``operator=PERIOD@T0-T1``: an operator panel that sends OPERATOR_CMD every PERIOD
        seconds of wall time in [T0, T1) (a dead-man heartbeat), with REQUEST ARM while the
        host reports STANDBY, else NONE. Outside the window it is silent (heartbeat lost)."""
        panels = [f for f in self.cfg.faults if f.kind == "operator" and f.active(t_wall)]
        if not panels:
            return
        period = min(float(f.value or 1.0) for f in panels)
        if t_wall - self._operator_last < period:
            return
        self._operator_last = t_wall
        request = 1 if self.model.cmd.host_state == 1 else 0
        self._send(self.model.codec.encode("OPERATOR_CMD", {"REQUEST": request, "ESTOP": 0}))

    def _ns(self, t: float) -> int:
        return int((self._t0_wall + (t - self._t0)) * 1e9)

    def _faults(self, kind: str, t: float) -> list[FaultSpec]:
        return [f for f in self.cfg.faults if f.kind == kind and f.active(t)]

    def _has(self, kind: str, target: str, t: float) -> FaultSpec | None:
        return next((f for f in self._faults(kind, t) if f.target == target), None)

    def _publish(self, tick: int, t_s: float) -> list[can.Message]:
        """Encode this period's sensor frames, with the active faults applied."""
        m, codec = self.model, self.model.codec
        sensors = m.measured()
        for f in self._faults("noise", t_s):
            sensors = sensors + m.rng.normal(0.0, 1.0, 17) * m.noise * float(f.value or 0.0)
        by_msg: dict[str, dict[str, float]] = {n: {} for n in SENSOR_MESSAGES}
        for (msg, sig), v in zip(SENSOR_SIGNALS, sensors, strict=True):
            lo, hi = codec.signal_ranges(msg)[sig]
            by_msg[msg][sig] = min(max(float(v), lo), hi)
        by_msg["BODY_ATTITUDE"]["QUALITY"] = int(self.cfg.quality)
        for i in range(1, 5):
            by_msg[f"ACT_STATUS_{i}"][f"ACT_FAULTS_{i}"] = 1 if self._has("actuator", str(i), t_s) else 0
        out: list[can.Message] = []
        for name in SENSOR_MESSAGES:
            if self._has("drop", name, t_s):
                continue
            slow = self._has("slow", name, t_s)
            if slow is not None and slow.value:
                every = max(1, round(1.0 / (slow.value * self.cfg.dt)))
                if tick - self._last_sent.get(name, -every) < every:
                    continue
            values = by_msg[name]
            if self._has("freeze", name, t_s):
                values = self._frozen.setdefault(name, dict(values))
            else:
                self._frozen.pop(name, None)
            strict = True
            for f in self._faults("range", t_s):
                if f.target in values:
                    _, hi = codec.signal_ranges(name)[f.target]
                    # Just beyond the range: two steps of resolution, still a representable raw value.
                    values = {**values, f.target: hi + 2 * codec.signal_scale(name, f.target)}
                    strict = False
            counter = None
            if self._has("repeat-counter", name, t_s):
                counter = self._counter_stuck.setdefault(name, 5)
            data = codec.payload(name, values, counter, strict=strict)
            if self._has("corrupt-crc", name, t_s):
                spec_crc = f"{name}_CRC"
                decoded = codec.db.get_message_by_name(name).decode(data, decode_choices=False)
                decoded[spec_crc] = int(decoded[spec_crc]) ^ 0x5A
                data = codec.db.get_message_by_name(name).encode(decoded, strict=False)
            msg = can.Message(arbitration_id=codec.frame_id(name), data=data, is_extended_id=False)
            self._last_sent[name] = tick
            delay = self._has("delay", name, t_s)
            if delay is not None and delay.value:
                self._pending.append((tick + max(1, round(delay.value / self.cfg.dt)), msg))
                continue
            out.append(msg)
        if self._faults("foreign", t_s):
            out.append(codec.encode("SUSP_CMD", {"MODE": 0, **{f"V_CMD_{i}": 0.0 for i in range(1, 5)}}))
        due = [p for p in self._pending if p[0] <= tick]
        self._pending = [p for p in self._pending if p[0] > tick]
        out.extend(msg for _, msg in due)
        return out

    def run(self) -> SimCarReport:
        cfg, m, rep = self.cfg, self.model, self.report
        dt = cfg.dt
        from taps_gym.deploy.loop import realtime

        realtime(cfg.rt_priority)
        start = self.clock()
        t_next = start
        tick = 0
        host_seen = False
        try:
            while not self._stop.is_set():
                now = self.clock()
                if now - start > cfg.max_time:
                    rep.reason = f"max_time {cfg.max_time} s"
                    break
                # Commands that arrived since the last period.
                while True:
                    msg = self.bus.recv(timeout=0.0)
                    if msg is None:
                        break
                    m.on_message(msg, self.clock())
                if m.cmd.last_host_t is not None:
                    host_seen = True
                if (
                    host_seen
                    and m.cmd.last_host_t is not None
                    and self.clock() - m.cmd.last_host_t > cfg.idle_exit
                ):
                    rep.reason = f"host silent for {cfg.idle_exit} s"
                    break
                if m.started:
                    if not m.cmd.new_command and m.cmd.mode == Mode.ACTIVE:
                        rep.stale_ticks += 1
                    m.cmd.new_command = False
                    m.step(m.command_speeds(self.clock()))
                    self._ys.append(m.y[[0, 2, 4]].copy())
                t_s = m.k * dt
                self._operator_panel(self.clock() - start)
                frames = self._publish(tick, t_s)
                self._bus_load = sum(float(f.value or 0.0) for f in self._faults("bus-load", t_s))
                self._dispatch(frames, t_s)
                if self.log is not None:
                    ns = self._ns(self.clock())
                    self.log.body(ns, m.k, m.sensors(), active=m.started, x=m.x, y=m.y)
                    self.log.supervised(
                        ns, m.k, m.cmd.mode.name, _host_state(m.cmd.host_state), str(m.cmd.host_fault),
                        m.command_speeds(self.clock()), m.u, False,
                    )  # fmt: skip
                tick += 1
                t_next += dt
                now = self.clock()
                if t_next < now - 5 * dt:
                    rep.overruns += 1
                    t_next = now
                elif t_next > now:
                    self._wait(t_next)
        except KeyboardInterrupt:
            rep.reason = "interrupted"
        except Exception as e:  # the bus failed, most often: the report says so, then it re-raises
            rep.reason = f"fatal: {type(e).__name__}: {e}"
            raise
        finally:
            rep.ticks = tick
            rep.plant_steps = m.k
            rep.commands = m.cmd.commands
            rep.bad_commands = m.cmd.bad_commands
            rep.saturated_speed = m.saturated_speed
            rep.saturated_travel = m.saturated_travel
            if self._ys:
                rms = np.sqrt(np.mean(np.square(self._ys), axis=0))
                rep.rms = {"z": float(rms[0]), "theta": float(rms[1]), "phi": float(rms[2])}
            if self.log is not None:
                self.log.close()
            if self._own_bus:
                self.bus.shutdown()
            if cfg.report:
                Path(cfg.report).write_text(json.dumps(rep.to_dict(), indent=2))
        return rep


def _host_state(code: int | None) -> str:
    names = ["INIT", "STANDBY", "ACTIVE", "FAULT", "ESTOP"]
    return names[code] if code is not None and 0 <= code < len(names) else "INIT"
