"""``taps deploy``: the fixed-rate host loop on any python-can bus (docs/design.md §9).

Each tick: receive the car's frames, estimate, predict, supervise, encode, send.
Frames are sent from the loop itself (never ``send_periodic``), so commands stop
when the loop stops. On Ctrl-C, SIGTERM, SIGHUP (any of ``_core.deploy_stop_signals()``)
or a fatal error the loop sends SAFE frames, then closes the bus and the log.

Timing. The loop runs at ``rate`` with an absolute schedule. Within each period's
window it waits for the car's sensor set and acts as soon as the set is complete
(or at the window's deadline without it: the estimator then predicts and the
supervisor's timeout counts). The window is slewed slowly (at most 5 % of a period
per tick) so that the sensor set lands early in the window: the loop phase-locks to
the car without giving up its own rate. It measures

- ``jitter_s``: |interval between consecutive SUSP_CMD frames − period| (what the car sees;
  it includes the car's own publishing jitter, since the loop acts on the sensor set);
- ``latency_s``: from the bus timestamp of the frame that completed the sensor set to the
  send of SUSP_CMD;
- ``exec_s``: from taking that frame to the send (the host's own computation);
- ``wake_s``: how late the loop woke against its own schedule.
"""

from __future__ import annotations

import gc
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import can
import numpy as np

from taps_gym import _core
from taps_gym.deploy.arming import resolve_arm
from taps_gym.deploy.host import HostConfig, HostPipeline, TickResult
from taps_gym.deploy.mcaplog import SessionLog
from taps_gym.deploy.socketcand import SOCKETCAND_PORT, SocketcandBus
from taps_gym.deploy.supervisor import Event, Fault, State
from taps_gym.errors import BusError, ConfigError, checked_number

__all__ = ["DeployConfig", "DeployLoop", "DeployReport", "open_bus", "percentiles"]


def open_bus(interface: str, channel: str, bitrate: int | None = None, **kwargs: Any) -> can.BusABC:
    """A python-can bus (virtual, socketcan, kvaser, pcan, socketcand, ...).

    A bad interface name or bus argument raises :class:`~taps_gym.errors.ConfigError`; a bus
    that the arguments name but that cannot be opened (no such device, connection refused)
    raises :class:`~taps_gym.errors.BusError`. Both name the interface and channel.
    """
    where = f"bus {interface}:{channel}"
    chan: Any = (
        int(channel)
        if interface in ("kvaser", "ixxat", "vector", "neovi") and str(channel).isdigit()
        else channel
    )
    if interface == "socketcand":
        port = kwargs.get("port", SOCKETCAND_PORT)
        if isinstance(port, str) and port.strip().isdigit():
            port = int(port)
        kwargs["port"] = checked_number(where, "--bus-arg port", port, int, 1, 65535)
    if bitrate is not None and interface not in ("virtual", "socketcand", "socketcan"):
        kwargs["bitrate"] = int(bitrate)
    try:
        if interface == "socketcand":  # our client: a bad line on the bus is counted, not fatal
            return SocketcandBus(channel=chan, **kwargs)
        return can.Bus(interface=interface, channel=chan, **kwargs)
    except (can.CanInterfaceNotImplementedError, TypeError, ValueError) as e:
        # python-can's words for an unknown interface, a missing driver or a bad argument
        raise ConfigError(f"{where}: {e}") from e
    except (can.CanError, OSError) as e:
        raise BusError(f"{where}: cannot open the bus: {e}") from e


@dataclass
class DeployConfig(HostConfig):
    """A deploy session: the host config plus bus, rate, arming, logging and exit rules."""

    interface: str = "virtual"
    channel: str = "car0"
    bitrate: int | None = 500_000
    bus_kwargs: dict[str, Any] = field(default_factory=dict)
    rate: float = 100.0
    log: str | None = None
    report: str | None = None
    #: Automatic arming once STANDBY has held ``arm_delay``: None (the default) where
    #: :func:`~taps_gym.deploy.arming.auto_arm_allowed` (the virtual bus, socketcand at a loopback
    #: host), else only on an operator's OPERATOR_CMD ARM; False never; True only where allowed
    #: (elsewhere a :class:`~taps_gym.errors.ConfigError`). Resolved to a bool by validation.
    arm: bool | None = None
    arm_delay: float = 0.1
    max_wait: float = 10.0
    fault_exit: float = 0.5
    log_frames: bool = True
    rt_priority: int = 0

    def __post_init__(self) -> None:
        from taps_gym.errors import ConfigError

        limits = {
            "rate": (self.rate, 0.0, 10_000.0, False),
            "arm_delay": (self.arm_delay, 0.0, 3600.0, True),
            "max_wait": (self.max_wait, 0.0, 86_400.0, True),
            "fault_exit": (self.fault_exit, 0.0, 3600.0, True),
        }
        for name, (v, lo, hi, closed) in limits.items():
            ok = (
                isinstance(v, int | float)
                and math.isfinite(v)
                and (lo <= v if closed else lo < v)
                and v <= hi
            )
            if not ok:
                low = "[" if closed else "("
                raise ConfigError(
                    f"invalid value for `{name}`: {v!r} (allowed: a finite number in {low}{lo}, {hi}])"
                )
        # The period must resolve the actuator model: checked by the binary's own function.
        _core.deploy_check_rate(self.preset, self.params, float(self.rate), "rate")
        self.dt = 1.0 / float(self.rate)
        # No automatic arming on a bus that can reach a car (before any bus is opened).
        self.arm = resolve_arm(self.arm, self.interface, self.bus_kwargs)


def percentiles(x: list[float] | np.ndarray) -> dict[str, float]:
    a = np.asarray(x, dtype=np.float64)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"n": 0, "p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {
        "n": int(a.size),
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


@dataclass
class DeployReport:
    """What a deploy session did and how well it kept time."""

    exit_code: int = 0
    reason: str = ""
    ticks: int = 0
    active_ticks: int = 0
    incomplete_ticks: int = 0
    late_ticks: int = 0
    final_state: str = "INIT"
    fault: str = "NONE"
    events: list[str] = field(default_factory=list)
    #: Supervisor events not kept (its history is bounded, ``Supervisor.events_dropped``).
    events_dropped: int = 0
    #: Lines the bus client could not read and skipped (socketcand; as taps-deploy's report).
    bus_errors: int = 0
    jitter_s: dict[str, float] = field(default_factory=dict)
    latency_s: dict[str, float] = field(default_factory=dict)
    exec_s: dict[str, float] = field(default_factory=dict)
    wake_s: dict[str, float] = field(default_factory=dict)
    limited: int = 0
    inputs: dict[str, Any] = field(default_factory=dict)
    log: str | None = None
    log_messages: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_LEVEL = {"transition": 3, "input": 2, "operator": 2, "note": 3}


class DeployLoop:
    """The host loop. Pass ``bus`` to use an already open bus (it is not closed then)."""

    def __init__(
        self, cfg: DeployConfig, bus: can.BusABC | None = None, clock: Callable[[], float] = time.perf_counter
    ):
        if cfg.arm:  # the config may have been changed since it was validated
            resolve_arm(True, cfg.interface, cfg.bus_kwargs)
        self.cfg = cfg
        self.clock = clock
        self._events: list[Event] = []
        self.host = HostPipeline(cfg, clock, on_event=self._events.append)
        self._own_bus = bus is None
        self.bus = (
            bus if bus is not None else open_bus(cfg.interface, cfg.channel, cfg.bitrate, **cfg.bus_kwargs)
        )
        self.log: SessionLog | None = None
        if cfg.log:
            conf = cfg.to_dict()
            conf.update({"params": self.host.params, "v_max": self.host.sup_config.v_max, "dbc": "taps.dbc"})
            self.log = SessionLog(cfg.log, "deploy", conf)
        self.report = DeployReport(log=cfg.log)
        self._t0_wall = time.time()
        self._t0 = clock()
        self._stop = threading.Event()
        #: The signal that asked the loop to stop (SIGINT/SIGTERM), honoured at a tick boundary.
        self._signalled: int | None = None
        self._send_times: list[float] = []
        self._latencies: list[float] = []
        self._execs: list[float] = []
        self._wakes: list[float] = []
        self._notes: list[str] = []
        self._control_sends: list[float] = []
        self._last_flush = 0.0

    # -- time helpers ----------------------------------------------------------------------------
    def _ns(self, t: float) -> int:
        """Wall-clock nanoseconds of a loop-clock time (the log's time base)."""
        return int((self._t0_wall + (t - self._t0)) * 1e9)

    def stop(self) -> None:
        """Ask the loop to end after the current tick (thread-safe)."""
        self._stop.set()

    # -- one tick --------------------------------------------------------------------------------
    def _receive_until(self, deadline: float, max_frames: int = 256) -> tuple[bool, float, float]:
        """Receive until the sensor set is complete (then drain what is queued) or ``deadline``.

        Returns (complete, arrival, taken): the loop-clock times the completing frame reached the bus
        interface (from its bus timestamp when that is plausible, else when it was taken).
        """
        host = self.host
        arrival = taken = self.clock()
        for _ in range(max_frames):
            now = self.clock()
            timeout = 0.0 if host.complete else max(0.0, deadline - now)
            msg = self.bus.recv(timeout=timeout)
            if msg is None:
                if host.complete or self.clock() >= deadline:
                    break
                continue
            t_rx = self.clock()
            age = time.time() - msg.timestamp
            was_complete = host.complete
            frame = host.on_message(msg, t_rx)
            if self.log is not None and self.cfg.log_frames:
                self.log.frame(
                    self._ns(t_rx),
                    "rx",
                    msg.arbitration_id,
                    frame.name if frame else None,
                    msg.data,
                    msg.timestamp,
                )
            if host.complete and not was_complete:
                arrival = t_rx - age if 0.0 <= age < 1.0 else t_rx
                taken = t_rx
        return host.complete, arrival, taken

    def _send(self, frames: list[can.Message]) -> float:
        for f in frames:
            self.bus.send(f)
        t = self.clock()
        if self.log is not None and self.cfg.log_frames:
            for f in frames:
                self.log.frame(
                    self._ns(t),
                    "tx",
                    f.arbitration_id,
                    self.host.codec.name_of(f.arbitration_id),
                    f.data,
                    time.time(),
                )
        return t

    def _log_tick(self, t: float, tick: int, res: TickResult) -> None:
        log = self.log
        if log is None:
            return
        ns = self._ns(t)
        active = res.output.state == State.ACTIVE
        log.body(ns, tick, res.sensors, complete=res.complete, active=active)
        log.reference(ns, tick, res.y_d)
        log.estimate(ns, tick, res.x_hat, res.road_hat)
        log.agent(ns, tick, res.action, res.u, res.v_desired, ok=not res.error, compute_s=res.compute_s)
        out = res.output
        log.supervised(
            ns, tick, out.mode.name, out.state.name, out.fault.name, res.v_sent, res.u_applied, out.limited
        )
        for ev in self._events:
            log.event(self._ns(ev.t), _LEVEL.get(ev.kind, 2), ev.message())
        self._events.clear()
        if t - self._last_flush >= 0.5:
            log.flush()
            self._last_flush = t

    # -- the loop --------------------------------------------------------------------------------
    def run(self) -> DeployReport:
        """Run until the scenario's duration in ACTIVE, a latched fault, Ctrl-C or ``stop()``."""
        cfg, host = self.cfg, self.host
        period = host.dt
        guard = 0.1 * period
        target = 0.2 * period
        max_slew = 0.05 * period
        active_needed = round(cfg.duration / period)
        standby_since: float | None = None
        fault_since: float | None = None
        armed_once = False
        previous_handlers: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            # A signal sets a flag that the loop reads between ticks, as in the Rust runtime: an
            # exception raised mid-tick could split a tick (counters advanced, frames unsent) or
            # leave a library's lock held. A second signal raises, in case the loop is stuck.
            # The Rust runtime's list: every catchable signal that would end or suspend us.
            for signum in _core.deploy_stop_signals():
                previous_handlers[signum] = signal.signal(signum, self._on_signal)
        rep = self.report
        realtime(cfg.rt_priority, self._notes)
        # The garbage collector runs after each tick's send, not in the middle of one.
        gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.disable()
        start = self.clock()
        window = start
        tick = 0
        try:
            while not self._stop.is_set():
                if self._signalled is not None:
                    raise KeyboardInterrupt(f"signal {self._signalled}")
                deadline = window + period - guard
                self._wakes.append(max(0.0, self.clock() - window))
                complete, arrival, taken = self._receive_until(deadline)
                t_inputs = arrival if complete else self.clock()
                if not complete:
                    taken = t_inputs
                if self.clock() > window + period:
                    host.late_ticks += 1
                res = host.tick(t_inputs)
                t_sent = self._send(res.frames)
                # Statistics: every send for the log's periods; the timing statistics over the
                # ticks that run the controller (STANDBY, ACTIVE), not the start-up backlog.
                self._send_times.append(t_sent)
                if res.output.state in (State.STANDBY, State.ACTIVE):
                    self._control_sends.append(t_sent)
                    self._execs.append(t_sent - taken)
                    if complete:
                        self._latencies.append(t_sent - arrival)
                else:
                    self._control_sends.append(math.nan)
                rep.incomplete_ticks += int(not complete)
                self._log_tick(t_sent, tick, res)
                gc.collect(0)
                if self.log is not None:
                    prev = self._send_times[-2] if len(self._send_times) > 1 else None
                    self.log.timing(
                        self._ns(t_sent),
                        tick,
                        None if prev is None else t_sent - prev,
                        t_sent - arrival if complete else None,
                        t_sent - taken,
                        complete,
                        window_offset=arrival - window if complete else None,
                        queue=taken - arrival if complete else None,
                    )
                tick += 1
                # Automatic arming (only where allowed, see DeployConfig.arm): once after
                # arm_delay in STANDBY. Otherwise only an operator's OPERATOR_CMD ARM arms.
                state = res.output.state
                now = self.clock()
                if state == State.STANDBY:
                    standby_since = now if standby_since is None else standby_since
                    if cfg.arm and not armed_once and now - standby_since >= cfg.arm_delay:
                        armed_once = host.sup.arm()
                else:
                    standby_since = None
                if host.active_ticks >= active_needed:
                    rep.reason = f"scenario done ({host.active_ticks} ACTIVE ticks)"
                    break
                if state in (State.FAULT, State.ESTOP):
                    fault_since = now if fault_since is None else fault_since
                    if now - fault_since >= cfg.fault_exit:
                        rep.exit_code = 3
                        rep.reason = f"latched {state.name}: {host.sup.fault.name}"
                        break
                else:
                    fault_since = None  # after a reset and re-arm, a second fault holds SAFE again
                if host.active_ticks == 0 and now - start > cfg.max_wait:
                    rep.exit_code = 4
                    rep.reason = f"not ACTIVE after {cfg.max_wait} s (state {state.name})"
                    break
                # Schedule the next window, slewed towards the sensor phase.
                slew = 0.0
                if complete:
                    offset = arrival - window
                    if not (0.05 * period <= offset <= 0.6 * period):
                        slew = float(np.clip(0.5 * (offset - target), -max_slew, max_slew))
                window += period + slew
                now = self.clock()
                if window < now - period:  # far behind (a stall): restart the schedule
                    window = now
                elif window > now:
                    time.sleep(window - now)
        except KeyboardInterrupt:
            rep.exit_code = 130
            rep.reason = "interrupted"
        except Exception as e:
            rep.exit_code = 1
            rep.reason = f"fatal: {type(e).__name__}: {e}"
            raise
        finally:
            if gc_was_enabled:
                gc.enable()
            self._shutdown(rep)
            for signum, handler in previous_handlers.items():
                signal.signal(signum, handler)
        return rep

    def _on_signal(self, signum: int, frame: Any) -> None:
        if self._signalled is not None:
            raise KeyboardInterrupt(f"signal {signum} again")
        self._signalled = signum

    def _shutdown(self, rep: DeployReport) -> None:
        host = self.host
        state_before = host.sup.state  # the report's state: the shutdown's ESTOP is not informative
        reason = rep.reason or "stopped"
        try:
            for i in range(3):
                self._send(host.safe_frames(f"shutdown: {reason}", clean=rep.exit_code == 0))
                if i < 2:
                    time.sleep(host.dt)
        except Exception as e:  # the bus may be what failed; the car's own timeout then acts
            rep.reason += f"; SAFE frames not sent: {e}"
        sup = host.sup
        rep.ticks = len(self._send_times)
        rep.active_ticks = host.active_ticks
        rep.late_ticks = host.late_ticks
        rep.final_state = state_before.name
        final = [e for e in sup.events if e.fault != Fault.INTERRUPTED]
        # The fault that latched first (later ones are consequences or notes).
        rep.fault = next(
            (e.fault.name for e in final if e.fault and e.new in (State.FAULT, State.ESTOP)), "NONE"
        )
        rep.events = self._notes + [f"{e.t - self._t0:9.4f} {e.message()}" for e in sup.events]
        periods = np.diff(np.asarray(self._control_sends))
        periods = periods[np.isfinite(periods)]
        rep.jitter_s = percentiles(np.abs(periods - host.dt)) if periods.size else percentiles([])
        rep.latency_s = percentiles(self._latencies)
        rep.exec_s = percentiles(self._execs)
        rep.wake_s = percentiles(self._wakes)
        rep.limited = sup.limited_count
        rep.events_dropped = sup.events_dropped
        rep.bus_errors = int(getattr(self.bus, "errors", 0))
        rep.inputs = sup.input_stats()
        if self.log is not None:
            try:
                for ev in self._events:
                    self.log.event(self._ns(ev.t), _LEVEL.get(ev.kind, 2), ev.message())
                self._events.clear()
                rep.log_messages = self.log.messages
                self.log.close()
            except Exception as e:
                rep.reason += f"; log not closed: {e}"
        if self._own_bus:
            self.bus.shutdown()
        if self.cfg.report:
            try:
                Path(self.cfg.report).write_text(json.dumps(rep.to_dict(), indent=2, default=str))
            except OSError as e:
                # The session is over and its frames are sent; what is lost is the report, so
                # the run fails (exit 1) with one line instead of a traceback.
                print(f"error: report {self.cfg.report}: {e}", file=sys.stderr)
                rep.reason += f"; report not written: {e}"
                if rep.exit_code == 0:
                    rep.exit_code = 1


def realtime(priority: int, notes: list[str] | None = None) -> bool:
    """Best effort: SCHED_FIFO at ``priority`` (1..99) for this process; 0 does nothing."""
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        return True
    except (AttributeError, OSError, PermissionError) as e:
        if notes is not None:
            notes.append(f"real-time priority {priority} not set: {e}")
        return False
