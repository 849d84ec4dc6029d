"""The safety supervisor of the deploy path (docs/design.md §9): a pure state machine on an injected clock.

No I/O happens here. The deploy loop hands the supervisor every decoded frame
(:meth:`Supervisor.on_frame`) and, once per tick, the controller's actuator speed
command (:meth:`Supervisor.step`); the supervisor answers with the command to send.

States::

    INIT ──all inputs valid──▶ STANDBY ──operator arm──▶ ACTIVE
      ▲                          │  ▲                      │
      │                          │  └──────disarm──────────┘
      │                  any receive check fails, bad controller output,
      │                  foreign sender on our id, limiter check fails
      │                          ▼
      └────operator reset──── FAULT (latched)      ESTOP (latched; any state, operator e-stop)
                              ESTOP ──operator reset──▶ INIT

- ACTIVE only on an operator arm, and only while every receive check is valid.
- Receive checks per input: timeout (default 5 of its periods), CRC, counter
  (a repeated counter or a jump over ``max_counter_delta`` rejects the frame), frame
  length, plausible range, fault bits, frozen value. A rejected frame is not used;
  ``bad_frames_limit`` bad frames make the input invalid, ``recover_frames``
  consecutive good frames make it valid again. A range, fault-bit or frozen-value
  violation invalidates the input at once.
- An invalid input in STANDBY or ACTIVE latches FAULT; in INIT it only delays STANDBY.
- Controller output checks (STANDBY and ACTIVE): ``None`` (the controller raised),
  the wrong shape, a non-finite entry, or later than ``deadline`` after the tick's
  inputs → FAULT.
- The command is clamped to ±v_max and rate-limited to a_max·dt; then an
  independent check verifies the limited command. A failure → FAULT.
- Outside ACTIVE the output is exactly zero with mode SAFE.
- A frame carrying one of our own ids (``own_messages``) → FAULT.
- Every transition is logged as an :class:`Event` with its reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

__all__ = [
    "Event",
    "Fault",
    "Frame",
    "InputSpec",
    "Mode",
    "Output",
    "State",
    "Supervisor",
    "SupervisorConfig",
    "limit_command",
]


#: Slack on time comparisons, so a gap of exactly the timeout is not a timeout in floating point.
_EPS_T = 1e-9


class State(IntEnum):
    """Supervisor state (the HOST_STATUS ``STATE`` signal)."""

    INIT = 0
    STANDBY = 1
    ACTIVE = 2
    FAULT = 3
    ESTOP = 4


class Mode(IntEnum):
    """SUSP_CMD ``MODE``: SAFE frames carry zero speeds."""

    SAFE = 0
    ACTIVE = 1


class Fault(IntEnum):
    """The fault code latched with FAULT or ESTOP (the HOST_STATUS ``FAULT_CODE`` signal)."""

    NONE = 0
    TIMEOUT = 1
    BAD_FRAMES = 2
    RANGE = 3
    FROZEN = 4
    ACTUATOR = 5
    OUTPUT_NONFINITE = 6
    OUTPUT_SHAPE = 7
    OUTPUT_LATE = 8
    CONTROLLER_ERROR = 9
    FOREIGN_SENDER = 10
    LIMIT_CHECK = 11
    OPERATOR_ESTOP = 12
    INTERRUPTED = 13


@dataclass(frozen=True)
class Frame:
    """One decoded CAN frame as the supervisor sees it (the codec builds these)."""

    name: str
    t: float
    signals: Mapping[str, float]
    counter: int | None = None
    crc_ok: bool = True
    length_ok: bool = True


@dataclass(frozen=True)
class InputSpec:
    """A received message the supervisor checks.

    Args:
        name: the DBC message name.
        period: its nominal period, s (the timeout is ``timeout_periods`` of these).
        ranges: plausible [lo, hi] per signal; a value outside (or non-finite) invalidates the input.
        zero_signals: fault-bit signals that must read 0 (else ``Fault.ACTUATOR``).
        frozen_signals: signals whose bit-identical repetition over ``frozen_frames`` frames
            means a frozen sensor (empty: no frozen check).
    """

    name: str
    period: float = 0.01
    ranges: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    zero_signals: tuple[str, ...] = ()
    frozen_signals: tuple[str, ...] = ()


@dataclass(frozen=True)
class SupervisorConfig:
    """Limits and check parameters. ``deadline`` defaults to one period."""

    inputs: tuple[InputSpec, ...] = ()
    period: float = 0.01
    v_max: float = 0.3
    a_max: float = 20.0
    n_outputs: int = 4
    timeout_periods: float = 5.0
    bad_frames_limit: int = 3
    recover_frames: int = 5
    frozen_frames: int = 10
    max_counter_delta: int = 2
    counter_modulo: int = 16
    deadline: float | None = None
    own_messages: tuple[str, ...] = ("SUSP_CMD", "HOST_STATUS")
    operator_message: str = "OPERATOR_CMD"

    def __post_init__(self) -> None:
        checks = [
            ("period", self.period > 0 and math.isfinite(self.period), "> 0"),
            ("v_max", self.v_max > 0 and math.isfinite(self.v_max), "> 0"),
            ("a_max", self.a_max > 0 and math.isfinite(self.a_max), "> 0"),
            ("n_outputs", self.n_outputs >= 1, ">= 1"),
            ("timeout_periods", self.timeout_periods > 0, "> 0"),
            ("bad_frames_limit", self.bad_frames_limit >= 1, ">= 1"),
            ("recover_frames", self.recover_frames >= 1, ">= 1"),
            ("frozen_frames", self.frozen_frames >= 2, ">= 2"),
            ("max_counter_delta", 1 <= self.max_counter_delta < self.counter_modulo, "1 .. counter_modulo-1"),
            ("deadline", self.deadline is None or self.deadline > 0, "None or > 0"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                from taps_gym.errors import ConfigError

                raise ConfigError(
                    f"invalid value for supervisor `{name}`: {getattr(self, name)!r} (allowed: {allowed})"
                )

    @property
    def max_step(self) -> float:
        """The largest speed change between consecutive ACTIVE commands, a_max·dt."""
        return self.a_max * self.period


@dataclass(frozen=True)
class Event:
    """A logged supervisor event: a transition (``old`` != ``new``) or an input/operator note."""

    t: float
    kind: str
    old: State
    new: State
    fault: Fault
    reason: str

    def message(self) -> str:
        head = f"{self.old.name}->{self.new.name}" if self.old != self.new else self.new.name
        return f"[{self.kind}] {head}: {self.reason}" + (f" (fault {self.fault.name})" if self.fault else "")


@dataclass(frozen=True)
class Output:
    """The supervised command of one tick."""

    mode: Mode
    speeds: np.ndarray
    state: State
    fault: Fault
    limited: bool
    rx_valid_mask: int


def limit_command(v: np.ndarray, prev: np.ndarray, v_max: float, max_step: float) -> np.ndarray:
    """Clamp to ±v_max, then limit the change from ``prev`` to ±max_step."""
    clamped = np.clip(v, -v_max, v_max)
    return prev + np.clip(clamped - prev, -max_step, max_step)


class _Input:
    """Receive-check state of one input."""

    def __init__(self, spec: InputSpec, bit: int):
        self.spec = spec
        self.bit = bit
        self.last_good_t: float | None = None
        self.last_counter: int | None = None
        self.bad = 0
        self.good_streak = 0
        self.link_ok = True
        self.condition: Fault | None = None
        self.timed_out = False
        self.frozen_values: tuple[float, ...] | None = None
        self.frozen_count = 0
        self.accepted = 0
        self.rejected = 0
        self.values: Mapping[str, float] = {}


class Supervisor:
    """The deploy path's safety state machine. ``clock`` returns the time in s (injected)."""

    def __init__(
        self,
        config: SupervisorConfig,
        clock: Callable[[], float],
        on_event: Callable[[Event], None] | None = None,
    ):
        self.config = config
        self._clock = clock
        self._on_event = on_event
        self._limit = limit_command
        self.state = State.INIT
        self.fault = Fault.NONE
        self.events: list[Event] = []
        self._inputs = {spec.name: _Input(spec, i) for i, spec in enumerate(config.inputs)}
        self._prev = np.zeros(config.n_outputs)
        self._deadline = config.deadline if config.deadline is not None else config.period
        self.limited_count = 0
        self.foreign_frames = 0
        self._noted: set[Fault] = set()

    # -- queries -----------------------------------------------------------------------------
    def _valid(self, inp: _Input, t: float) -> bool:
        return (
            inp.last_good_t is not None
            and not inp.timed_out
            and t - inp.last_good_t <= self._timeout(inp) + _EPS_T
            and inp.link_ok
            and inp.condition is None
        )

    def _timeout(self, inp: _Input) -> float:
        return self.config.timeout_periods * inp.spec.period

    def inputs_valid(self) -> bool:
        """Whether every receive check passes now."""
        t = self._clock()
        return all(self._valid(inp, t) for inp in self._inputs.values())

    def rx_valid_mask(self) -> int:
        """Bit i set: input i (in config order) is valid now."""
        t = self._clock()
        return sum(1 << inp.bit for inp in self._inputs.values() if self._valid(inp, t))

    def input_stats(self) -> dict[str, dict[str, Any]]:
        """Per input: accepted and rejected frames, and whether it is valid now."""
        t = self._clock()
        return {
            name: {"accepted": inp.accepted, "rejected": inp.rejected, "valid": self._valid(inp, t)}
            for name, inp in self._inputs.items()
        }

    # -- events and transitions --------------------------------------------------------------
    def _log(self, kind: str, new: State, fault: Fault, reason: str) -> None:
        ev = Event(self._clock(), kind, self.state, new, fault, reason)
        self.state = new
        self.events.append(ev)
        if self._on_event is not None:
            self._on_event(ev)

    def _trip(self, fault: Fault, reason: str) -> None:
        """Latch FAULT (ESTOP stays ESTOP; an existing FAULT keeps its first code)."""
        if self.state in (State.FAULT, State.ESTOP):
            # One note per kind of fault while latched: a persistent cause must not flood the log.
            if fault not in self._noted:
                self._noted.add(fault)
                self._log("note", self.state, fault, f"while latched: {reason}")
            return
        self.fault = fault
        self._log("transition", State.FAULT, fault, reason)

    def _input_lost(self, inp: _Input, fault: Fault, reason: str) -> None:
        if self.state in (State.STANDBY, State.ACTIVE):
            self._trip(fault, f"{inp.spec.name}: {reason}")
        else:
            self._log("input", self.state, fault, f"{inp.spec.name}: {reason}")

    # -- receive path ------------------------------------------------------------------------
    def on_frame(self, frame: Frame) -> bool:
        """Check one received frame; returns whether its values may be used."""
        cfg = self.config
        if frame.name in cfg.own_messages:
            self.foreign_frames += 1
            self._trip(Fault.FOREIGN_SENDER, f"a frame {frame.name} that this host did not send")
            return False
        if frame.name == cfg.operator_message:
            return self._operator(frame)
        inp = self._inputs.get(frame.name)
        if inp is None:
            return False
        reason = ""
        if not frame.length_ok:
            reason = "wrong frame length"
        elif not frame.crc_ok:
            reason = "CRC mismatch"
        elif frame.counter is not None:
            if inp.last_counter is not None:
                delta = (frame.counter - inp.last_counter) % cfg.counter_modulo
                if delta == 0:
                    reason = f"counter repeated ({frame.counter})"
                elif delta > cfg.max_counter_delta:
                    reason = f"counter jumped {inp.last_counter}->{frame.counter}"
            # Resynchronise on every frame whose CRC holds, as AUTOSAR E2E does.
            inp.last_counter = frame.counter
        if reason:
            inp.rejected += 1
            inp.bad += 1
            inp.good_streak = 0
            if inp.link_ok and inp.bad >= cfg.bad_frames_limit:
                inp.link_ok = False
                self._input_lost(inp, Fault.BAD_FRAMES, f"{inp.bad} bad frames, last: {reason}")
            return False
        inp.good_streak += 1
        if inp.good_streak >= cfg.recover_frames:
            inp.bad = 0
            if not inp.link_ok:
                inp.link_ok = True
                self._log("input", self.state, Fault.NONE, f"{inp.spec.name}: recovered")
        condition = self._value_checks(inp, frame)
        if condition is not None:
            fault, why = condition
            inp.rejected += 1
            first = inp.condition is None
            inp.condition = fault
            if first:
                self._input_lost(inp, fault, why)
            return False
        inp.condition = None
        inp.last_good_t = self._clock()
        inp.timed_out = False
        inp.accepted += 1
        inp.values = frame.signals
        return inp.link_ok

    def _value_checks(self, inp: _Input, frame: Frame) -> tuple[Fault, str] | None:
        spec = inp.spec
        for sig, (lo, hi) in spec.ranges.items():
            v = frame.signals.get(sig, math.nan)
            if not (math.isfinite(v) and lo <= v <= hi):
                return Fault.RANGE, f"{sig} = {v} outside [{lo}, {hi}]"
        for sig in spec.zero_signals:
            if frame.signals.get(sig, 0) != 0:
                return Fault.ACTUATOR, f"{sig} = {frame.signals.get(sig)} (fault bits set)"
        if spec.frozen_signals:
            values = tuple(frame.signals.get(s, math.nan) for s in spec.frozen_signals)
            if values == inp.frozen_values:
                inp.frozen_count += 1
            else:
                inp.frozen_values = values
                inp.frozen_count = 1
            if inp.frozen_count >= self.config.frozen_frames:
                return Fault.FROZEN, f"{spec.frozen_signals} unchanged over {inp.frozen_count} frames"
        return None

    def _operator(self, frame: Frame) -> bool:
        if not (frame.crc_ok and frame.length_ok):
            self._log("operator", self.state, Fault.NONE, "operator frame rejected (CRC or length)")
            return False
        if frame.signals.get("ESTOP", 0):
            self.estop("operator e-stop frame")
            return True
        request = int(frame.signals.get("REQUEST", 0))
        actions: dict[int, Callable[[], Any]] = {1: self.arm, 2: self.disarm, 3: self.reset}
        if request in actions:
            actions[request]()
        elif request == 4:
            self.estop("operator e-stop request")
        return True

    def check_timeouts(self) -> None:
        """Flag inputs whose last good frame is older than their timeout (also run by :meth:`step`)."""
        t = self._clock()
        for inp in self._inputs.values():
            if (
                inp.last_good_t is not None
                and not inp.timed_out
                and t - inp.last_good_t > self._timeout(inp) + _EPS_T
            ):
                inp.timed_out = True
                self._input_lost(
                    inp,
                    Fault.TIMEOUT,
                    f"no valid frame for {t - inp.last_good_t:.4f} s > {self._timeout(inp):.4f} s",
                )

    # -- operator ----------------------------------------------------------------------------
    def arm(self) -> bool:
        """Operator arm: STANDBY → ACTIVE when every receive check is valid."""
        if self.state == State.STANDBY and self.inputs_valid():
            self._prev = np.zeros(self.config.n_outputs)
            self._log("transition", State.ACTIVE, Fault.NONE, "operator arm")
            return True
        self._log("operator", self.state, Fault.NONE, f"arm refused in {self.state.name}")
        return False

    def disarm(self) -> None:
        """Operator disarm: ACTIVE → STANDBY."""
        if self.state == State.ACTIVE:
            self._log("transition", State.STANDBY, Fault.NONE, "operator disarm")

    def estop(self, reason: str = "operator e-stop", fault: Fault = Fault.OPERATOR_ESTOP) -> None:
        """E-stop from any state; latched until :meth:`reset`."""
        if self.state != State.ESTOP:
            self.fault = fault
            self._log("transition", State.ESTOP, fault, reason)

    def reset(self) -> None:
        """Operator reset: FAULT or ESTOP → INIT; clears the latched fault and the value conditions."""
        if self.state in (State.FAULT, State.ESTOP):
            for inp in self._inputs.values():
                inp.condition = None
                inp.frozen_count = 0
                inp.frozen_values = None
            self.fault = Fault.NONE
            self._noted.clear()
            self._log("transition", State.INIT, Fault.NONE, "operator reset")

    # -- tick --------------------------------------------------------------------------------
    def _zero(self) -> np.ndarray:
        return np.zeros(self.config.n_outputs)

    def _output_problem(self, command: Any, inputs_time: float | None) -> tuple[Fault, str] | None:
        if command is None:
            return Fault.CONTROLLER_ERROR, "the controller raised or returned nothing"
        try:
            arr = np.asarray(command, dtype=np.float64)
        except (TypeError, ValueError):
            return Fault.OUTPUT_SHAPE, f"controller output of type {type(command).__name__} is not numeric"
        if arr.shape != (self.config.n_outputs,):
            return Fault.OUTPUT_SHAPE, f"controller output shape {arr.shape} != ({self.config.n_outputs},)"
        if not np.isfinite(arr).all():
            return Fault.OUTPUT_NONFINITE, f"controller output {arr.tolist()} is not finite"
        if inputs_time is not None:
            age = self._clock() - inputs_time
            if age > self._deadline:
                return (
                    Fault.OUTPUT_LATE,
                    f"controller output {age * 1e3:.3f} ms after its inputs > {self._deadline * 1e3:.3f} ms",
                )
        return None

    def _verify(self, v: np.ndarray, prev: np.ndarray) -> str | None:
        """Independent check of the limited command, in plain floats."""
        cfg = self.config
        values = [float(x) for x in np.ravel(v)]
        if len(values) != cfg.n_outputs:
            return f"limited command has {len(values)} entries"
        tol = 1e-9
        for i, x in enumerate(values):
            if not math.isfinite(x) or abs(x) > cfg.v_max + tol:
                return f"limited command {i} = {x} outside ±{cfg.v_max}"
            if abs(x - float(prev[i])) > cfg.max_step + tol:
                return f"limited command {i} moved {x - float(prev[i])} > {cfg.max_step} in one period"
        return None

    def step(self, command: Any, inputs_time: float | None = None) -> Output:
        """One tick: check the controller's speed command and return what to send.

        Args:
            command: the controller's actuator speed command, shape (n_outputs,), in m/s;
                ``None`` when the controller raised.
            inputs_time: when this tick's inputs were complete (clock time); the output is late
                when ``clock() - inputs_time > deadline``.
        """
        self.check_timeouts()
        limited = False
        speeds = self._zero()
        if self.state in (State.STANDBY, State.ACTIVE):
            problem = self._output_problem(command, inputs_time)
            if problem is not None:
                self._trip(*problem)
        if self.state == State.ACTIVE:
            desired = np.asarray(command, dtype=np.float64)
            speeds = self._limit(desired, self._prev, self.config.v_max, self.config.max_step)
            bad = self._verify(speeds, self._prev)
            if bad is not None:
                self._trip(Fault.LIMIT_CHECK, bad)
                speeds = self._zero()
            else:
                limited = bool(np.any(np.abs(speeds - desired) > 1e-12))
                self.limited_count += int(limited)
        if self.state != State.ACTIVE:
            speeds = self._zero()
        # After the checks: the controller's first checked output is the next tick's.
        if self.state == State.INIT and self.inputs_valid():
            self._log("transition", State.STANDBY, Fault.NONE, "all receive checks valid")
        self._prev = speeds.copy()
        mode = Mode.ACTIVE if self.state == State.ACTIVE else Mode.SAFE
        return Output(mode, speeds, self.state, self.fault, limited, self.rx_valid_mask())

    def interrupt(self, reason: str) -> Output:
        """Shutdown (Ctrl-C, fatal error): latch ESTOP and return the SAFE output."""
        self.estop(reason, Fault.INTERRUPTED)
        self._prev = self._zero()
        return Output(Mode.SAFE, self._zero(), self.state, self.fault, False, self.rx_valid_mask())


def default_inputs(
    period: float = 0.01, ranges: Mapping[str, Mapping[str, tuple[float, float]]] | None = None
) -> tuple[InputSpec, ...]:
    """The receive checks of the TAPS message set (ranges: the DBC's signal ranges by message)."""
    ranges = ranges or {}
    imu = {
        "BODY_ATTITUDE": ("ROLL", "PITCH", "HEAVE"),
        "BODY_RATES": ("HEAVE_RATE", "PITCH_RATE", "ROLL_RATE"),
        "BODY_ACCEL": ("HEAVE_ACCEL", "PITCH_ACCEL", "ROLL_ACCEL"),
    }
    specs: list[InputSpec] = []
    for name, sigs in imu.items():
        r = dict(ranges.get(name, {}))
        if name == "BODY_ATTITUDE":
            r["QUALITY"] = (1.0, 15.0)
        specs.append(InputSpec(name, period, r, (), sigs))
    for i in range(1, 5):
        name = f"ACT_STATUS_{i}"
        specs.append(InputSpec(name, period, dict(ranges.get(name, {})), (f"ACT_FAULTS_{i}",), ()))
    return tuple(specs)


def check_outputs(outputs: Sequence[Output], v_max: float, max_step: float, tol: float = 1e-9) -> list[str]:
    """The invariant violations in a sequence of supervised outputs (empty: none).

    Every output finite and within ±v_max; outside ACTIVE exactly zero; between
    consecutive ACTIVE outputs a change of at most ``max_step`` (a_max·dt).
    """
    problems: list[str] = []
    prev: Output | None = None
    for k, out in enumerate(outputs):
        v = np.asarray(out.speeds, dtype=np.float64)
        if not np.isfinite(v).all() or np.abs(v).max(initial=0.0) > v_max + tol:
            problems.append(f"output {k}: {v.tolist()} outside ±{v_max}")
        if out.mode != Mode.ACTIVE and np.any(v != 0.0):
            problems.append(f"output {k}: nonzero {v.tolist()} in mode {out.mode.name}")
        if out.mode == Mode.ACTIVE and out.state != State.ACTIVE:
            problems.append(f"output {k}: mode ACTIVE in state {out.state.name}")
        if prev is not None and prev.mode == Mode.ACTIVE and out.mode == Mode.ACTIVE:
            step = np.abs(v - np.asarray(prev.speeds)).max(initial=0.0)
            if step > max_step + tol:
                problems.append(f"output {k}: speed step {step} > {max_step}")
        if prev is not None and prev.mode != Mode.ACTIVE and out.mode == Mode.ACTIVE:
            if np.abs(v).max(initial=0.0) > max_step + tol:
                problems.append(f"output {k}: first ACTIVE command {v.tolist()} steps more than {max_step}")
        prev = out
    return problems
