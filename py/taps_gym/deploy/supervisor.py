"""The safety supervisor of the deploy path (docs/design.md §9): a pure state machine on an injected clock.

This module is a thin Python face of the Rust supervisor (``deploy/src/supervisor.rs``,
through ``taps_gym._core.DeploySupervisor``): the ``taps-deploy`` binary and every Python
tool (the Python loop, replay, tests) run the same receive checks, limiter and state machine.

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
  length, plausible range (the DBC's, compared in raw integer units), fault bits,
  frozen value (IMU messages). A rejected frame is not used;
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
- A frame carrying one of our own ids (SUSP_CMD, HOST_STATUS) → FAULT.
- OPERATOR_CMD frames arm, disarm, reset and e-stop; with ``operator_timeout`` they are
  a dead-man heartbeat while ACTIVE (``Fault.OPERATOR_TIMEOUT``).
- Every transition is logged as an :class:`Event` with its reason.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Any

import numpy as np

from taps_gym import _core
from taps_gym.errors import ConfigError

__all__ = [
    "Event",
    "Fault",
    "Frame",
    "Mode",
    "Output",
    "State",
    "Supervisor",
    "SupervisorConfig",
    "check_outputs",
]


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
    OPERATOR_TIMEOUT = 14
    OPERATOR_BAD_FRAMES = 15


@dataclass(frozen=True)
class Frame:
    """One decoded CAN frame as the supervisor sees it (the codec builds these).

    ``signals`` are physical values; ``raw`` the raw integers when the frame came off the
    bus (the supervisor then checks those; frames built by hand are rounded to raw units).
    """

    name: str
    t: float
    signals: Mapping[str, float]
    counter: int | None = None
    crc_ok: bool = True
    length_ok: bool = True
    raw: Mapping[str, int] | None = None


@dataclass(frozen=True)
class SupervisorConfig:
    """Limits and check parameters (validated by the Rust supervisor). ``deadline`` defaults to one period.

    Args:
        period: the control period, s.
        v_max: the speed command limit, m/s (at most the DBC's 0.3).
        a_max: the command's rate limit, m/s² (a step of at most ``a_max·period``).
        timeout_periods: an input times out after this many of its periods.
        bad_frames_limit: bad frames (CRC, length, counter) that make an input invalid.
        recover_frames: consecutive good frames that make it valid again.
        frozen_frames: bit-identical IMU frames that mean a frozen sensor.
        max_counter_delta: the largest counter jump accepted (1..15).
        deadline: the latest controller output after its inputs, s (None: one period).
        operator_timeout: the OPERATOR_CMD heartbeat timeout while ACTIVE, s (None: no heartbeat).
    """

    period: float = 0.01
    v_max: float = 0.3
    a_max: float = 20.0
    timeout_periods: float = 5.0
    bad_frames_limit: int = 3
    recover_frames: int = 5
    frozen_frames: int = 10
    max_counter_delta: int = 2
    deadline: float | None = None
    operator_timeout: float | None = None

    def __post_init__(self) -> None:
        # The integer fields' types are checked here (the binding takes u32/u8); their ranges in Rust.
        for f, top in (("bad_frames_limit", 2**32), ("recover_frames", 2**32), ("frozen_frames", 2**32),
                       ("max_counter_delta", 2**8)):  # fmt: skip
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < top:
                raise ConfigError(f"invalid value for supervisor `{f}`: {v!r} (allowed: an integer >= 1)")
        self._build()  # the Rust supervisor validates every field (names the field and its range)

    def _build(self) -> Any:
        return _core.DeploySupervisor(**{f.name: getattr(self, f.name) for f in fields(self)})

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


#: The controller output the Rust supervisor rejects by shape (what the wrong shape maps to).
_BAD_SHAPE: list[float] = []


class Supervisor:
    """The deploy path's safety state machine on the TAPS message set; ``clock`` returns the time in s.

    ``on_event`` is called with every kept :class:`Event` as it happens, and ``events`` keeps
    them: a bounded history (see :attr:`events_dropped`).
    """

    N_OUTPUTS = 4

    def __init__(
        self,
        config: SupervisorConfig,
        clock: Callable[[], float],
        on_event: Callable[[Event], None] | None = None,
    ):
        self.config = config
        self._clock = clock
        self._on_event = on_event
        self._rs = config._build()
        self.events: list[Event] = []

    # -- state -------------------------------------------------------------------------------
    @property
    def state(self) -> State:
        return State(self._rs.state)

    @property
    def fault(self) -> Fault:
        return Fault(self._rs.fault)

    @property
    def limited_count(self) -> int:
        """ACTIVE ticks whose command the limiter changed."""
        return int(self._rs.limited_count)

    @property
    def foreign_frames(self) -> int:
        """Frames that carried one of this host's own ids."""
        return int(self._rs.foreign_frames)

    @property
    def events_dropped(self) -> int:
        """Events not kept: the history holds the first ``EVENTS_KEPT`` (4096) and the first
        that latched a fault; the state machine is the same without them."""
        return int(self._rs.events_dropped)

    def inputs_valid(self) -> bool:
        """Whether every receive check passes now."""
        return bool(self._rs.inputs_valid(self._clock()))

    def rx_valid_mask(self) -> int:
        """Bit i set: sensor input i (in SENSOR_MESSAGES order) is valid now."""
        return int(self._rs.rx_valid_mask(self._clock()))

    def input_stats(self) -> dict[str, dict[str, Any]]:
        """Per input: accepted and rejected frames, and whether it is valid now (the sensor
        messages, then ``OPERATOR_CMD``)."""
        return {
            name: {"accepted": acc, "rejected": rej, "valid": valid}
            for name, acc, rej, valid in self._rs.input_stats(self._clock())
        }

    def _events(self) -> None:
        for t, kind, old, new, fault, reason in self._rs.drain_events():
            ev = Event(t, kind, State(old), State(new), Fault(fault), reason)
            self.events.append(ev)
            if self._on_event is not None:
                self._on_event(ev)

    def _output(self, o: tuple[int, Sequence[float], int, int, bool, int]) -> Output:
        self._events()
        mode, speeds, state, fault, limited, mask = o
        return Output(
            Mode(mode), np.array(speeds, dtype=np.float64), State(state), Fault(fault), limited, mask
        )

    # -- receive path ------------------------------------------------------------------------
    def on_frame(self, frame: Frame) -> bool:
        """Check one received frame; returns whether its values may be used.

        Frames of messages outside the DBC are ignored (``False``).
        """
        raw = frame.raw is not None
        values = frame.raw if frame.raw is not None else frame.signals
        ok = self._rs.on_decoded(
            frame.name,
            {k: float(v) for k, v in values.items()},
            None if frame.counter is None else int(frame.counter) % 256,
            bool(frame.crc_ok),
            bool(frame.length_ok),
            self._clock(),
            raw,
        )
        self._events()
        return bool(ok)

    def check_timeouts(self) -> None:
        """Flag inputs whose last good frame is older than their timeout (also run by :meth:`step`)."""
        self._rs.check_timeouts(self._clock())
        self._events()

    # -- operator ----------------------------------------------------------------------------
    def arm(self) -> bool:
        """Operator arm: STANDBY → ACTIVE when every receive check is valid."""
        ok = bool(self._rs.arm(self._clock()))
        self._events()
        return ok

    def disarm(self) -> None:
        """Operator disarm: ACTIVE → STANDBY."""
        self._rs.disarm(self._clock())
        self._events()

    def estop(self, reason: str = "operator e-stop", fault: Fault = Fault.OPERATOR_ESTOP) -> None:
        """E-stop from any state; latched until :meth:`reset`."""
        self._rs.estop(self._clock(), reason, int(fault))
        self._events()

    def reset(self) -> None:
        """Operator reset: FAULT or ESTOP → INIT; clears the latched fault and the value conditions."""
        self._rs.reset(self._clock())
        self._events()

    # -- tick --------------------------------------------------------------------------------
    def step(self, command: Any, inputs_time: float | None = None) -> Output:
        """One tick: check the controller's speed command and return what to send.

        Args:
            command: the controller's actuator speed command, shape (4,), in m/s;
                ``None`` when the controller raised.
            inputs_time: when this tick's inputs were complete (clock time); the output is late
                when ``clock() - inputs_time > deadline``.
        """
        speeds: list[float] | None = None
        if command is not None:
            try:
                arr = np.asarray(command, dtype=np.float64)
            except (TypeError, ValueError):
                arr = np.zeros(0)  # not numeric: the supervisor's shape check answers
            speeds = arr.tolist() if arr.ndim == 1 else _BAD_SHAPE
        return self._output(self._rs.step(speeds, inputs_time, self._clock()))

    def shutdown(self, reason: str, clean: bool) -> Output:
        """The SAFE output at the end: a clean end disarms, anything else latches ESTOP INTERRUPTED."""
        return self._output(self._rs.shutdown(self._clock(), reason, clean))

    def interrupt(self, reason: str) -> Output:
        """Shutdown (Ctrl-C, fatal error): latch ESTOP and return the SAFE output."""
        return self._output(self._rs.interrupt(self._clock(), reason))


def check_outputs(outputs: Sequence[Output], v_max: float, max_step: float, tol: float = 1e-9) -> list[str]:
    """The invariant violations in a sequence of supervised outputs (empty: none).

    Every output finite and within ±v_max; outside ACTIVE exactly zero; between
    consecutive ACTIVE outputs a change of at most ``max_step`` (a_max·dt). Written apart
    from the Rust supervisor, as the tests' independent oracle of its outputs.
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
