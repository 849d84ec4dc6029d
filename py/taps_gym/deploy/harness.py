"""Closed-loop runs of ``taps deploy`` against ``taps sim-car``: a public helper for tests and benchmarks.

:func:`run_closed_loop` runs one session, the deploy host and the simulated car on one
bus, and returns both reports (:class:`ClosedLoopRun`); :func:`car_attitude` and
:func:`car_attitude_errors` read the car's true attitude back from its MCAP log. ``tests/test_deploy_*.py`` and
``benchmarks/deploy_loop.py`` use them.

One runner, two transports (what differs between them is all in :class:`_Virtual` and
:class:`_Socketcand`; the session's settings are one :class:`Session`):

- ``"virtual"``: python-can's in-process virtual bus, deploy loop and car in two threads.
  While they run, the interpreter's GIL switch interval is shortened (so the two threads
  hand the GIL over quickly) and restored afterwards, also on error: nothing global is
  left changed.
- ``"socketcand"``: two separate processes (``python -m taps_gym.cli deploy``, or the Rust
  ``taps-deploy`` binary, and ``... sim-car``) sharing a bus through a
  :class:`~taps_gym.deploy.hub.SocketcandHub` on 127.0.0.1.

Every wait is bounded; the car stops by itself when the host falls silent and the hub
stops by itself when its clients are gone.

Example::

    from taps_gym.deploy.harness import car_attitude_errors, run_closed_loop

    run = run_closed_loop("virtual", "out", agent="lqr", duration=2.0)
    assert run.deploy["exit_code"] == 0
    err = car_attitude_errors(run.car_log, steps=200)
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

__all__ = [
    "TRANSPORTS",
    "ClosedLoopRun",
    "Session",
    "car_attitude",
    "car_attitude_errors",
    "run_closed_loop",
    "switch_interval",
]

#: The GIL switch interval (s) of a virtual-bus run: two Python threads share the GIL.
VIRTUAL_SWITCH_INTERVAL = 0.0005


@dataclass
class ClosedLoopRun:
    """The result of :func:`run_closed_loop`: both reports as dicts, the logs, the wall time,
    the exit codes (deploy, car) and, for processes, their output."""

    transport: str
    deploy: dict[str, Any]
    car: dict[str, Any]
    deploy_log: Path | None
    car_log: Path | None
    wall_s: float
    returncodes: tuple[int | None, int | None] = (None, None)
    output: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Session:
    """What one closed-loop run asks of both ends, whatever the transport (see :func:`run_closed_loop`)."""

    work: Path
    tag: str
    agent: str
    reference: str
    road: str
    duration: float
    faults: tuple[str, ...]
    deploy_log: Path | None
    car_log: Path | None
    fault_exit: float
    timeout: float
    rate: float
    noise: float
    timeout_periods: float
    deadline: float
    rt_priority: int
    runtime: str
    deploy_args: tuple[str, ...]
    car_args: tuple[str, ...] = ()


@dataclass
class _Ends:
    """What a transport returns: the two reports, exit codes and captured output."""

    deploy: dict[str, Any]
    car: dict[str, Any]
    returncodes: tuple[int | None, int | None]
    output: dict[str, str] = field(default_factory=dict)


class _Transport(Protocol):
    runtimes: tuple[str, ...]

    def run(self, s: Session) -> _Ends: ...


@contextlib.contextmanager
def switch_interval(seconds: float) -> Iterator[None]:
    """Set ``sys.setswitchinterval(seconds)`` inside the block and restore the previous value after it."""
    previous = sys.getswitchinterval()
    sys.setswitchinterval(seconds)
    try:
        yield
    finally:
        sys.setswitchinterval(previous)


class _Virtual:
    """Deploy loop and car as two threads of this process on python-can's virtual bus."""

    runtimes = ("python",)

    def run(self, s: Session) -> _Ends:
        from taps_gym.deploy.loop import DeployConfig, DeployLoop
        from taps_gym.deploy.simcar import SimCar, SimCarConfig, parse_fault

        channel = f"taps-{s.tag}"
        with switch_interval(VIRTUAL_SWITCH_INTERVAL):
            car = SimCar(
                SimCarConfig(
                    interface="virtual", channel=channel, road=s.road, faults=[parse_fault(f) for f in s.faults],
                    idle_exit=0.3, max_time=s.timeout, log=_str(s.car_log), noise=s.noise, dt=1.0 / s.rate,
                    precise_timing=False,  # a yielding spin would compete with the deploy thread for the GIL
                )
            )  # fmt: skip
            dep = DeployLoop(
                DeployConfig(
                    agent=s.agent, reference=s.reference, duration=s.duration, interface="virtual",
                    channel=channel, log=_str(s.deploy_log), fault_exit=s.fault_exit,
                    max_wait=min(10.0, s.timeout), rate=s.rate, timeout_periods=s.timeout_periods,
                    deadline=s.deadline, rt_priority=s.rt_priority,
                )
            )  # fmt: skip
            th = threading.Thread(target=car.run, name="sim-car", daemon=True)
            th.start()
            try:
                rep = dep.run()
            finally:
                th.join(timeout=10.0)
                if th.is_alive():
                    car.stop()
                    th.join(timeout=5.0)
        return _Ends(rep.to_dict(), car.report.to_dict(), (rep.exit_code, 0))


class _Socketcand:
    """Deploy host and car as two processes on a socketcand hub (127.0.0.1)."""

    runtimes = ("python", "rust")

    def run(self, s: Session) -> _Ends:
        from taps_gym.deploy.hub import SocketcandHub

        dep_rep, car_rep = s.work / f"deploy-{s.tag}.json", s.work / f"car-{s.tag}.json"
        with SocketcandHub(max_lifetime=s.timeout + 30, idle_exit=5.0) as hub:
            bus = ["--interface", "socketcand", "--channel", "can0",
                   "--bus-arg", "host=127.0.0.1", "--bus-arg", f"port={hub.port}"]  # fmt: skip
            car_cmd = _cli(
                "sim-car", *bus, "--road", s.road, "--idle-exit", "0.5", "--max-time", str(s.timeout),
                "--report", str(car_rep), "--noise", str(s.noise), *_opt("--log", s.car_log),
                *[a for f in s.faults for a in ("--fault", f)], "--rt-priority", str(s.rt_priority),
                *s.car_args,
            )  # fmt: skip
            head = (
                [str(_rust_binary()), *bus]
                if s.runtime == "rust"
                else _cli("deploy", "--runtime", "python", *bus)
            )
            dep_cmd = [
                *head, "--agent", s.agent, "--reference", s.reference, "--duration", str(s.duration),
                "--rate", str(s.rate), "--fault-exit", str(s.fault_exit), "--max-wait", str(min(15.0, s.timeout)),
                "--report", str(dep_rep), *_opt("--log", s.deploy_log),
                "--timeout-periods", str(s.timeout_periods), "--deadline", str(s.deadline),
                "--rt-priority", str(s.rt_priority), *s.deploy_args,
            ]  # fmt: skip
            car = subprocess.Popen(car_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            try:
                dep = subprocess.run(dep_cmd, capture_output=True, text=True, timeout=s.timeout)
            finally:
                try:
                    car_out, _ = car.communicate(timeout=15.0)
                except subprocess.TimeoutExpired:
                    car.kill()
                    car_out, _ = car.communicate()
        return _Ends(
            _read_json(dep_rep), _read_json(car_rep), (dep.returncode, car.returncode),
            {"deploy": dep.stdout + dep.stderr, "car": car_out},
        )  # fmt: skip


#: The transports by name.
TRANSPORTS: dict[str, _Transport] = {"virtual": _Virtual(), "socketcand": _Socketcand()}


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "taps_gym.cli", *args]


def _str(path: Path | None) -> str | None:
    return None if path is None else str(path)


def _opt(flag: str, path: Path | None) -> list[str]:
    return [] if path is None else [flag, str(path)]


def _read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.exists() else {}


def run_closed_loop(
    transport: str,
    workdir: str | Path,
    *,
    agent: str = "lqr",
    reference: str = "zero",
    road: str = "single-side",
    duration: float = 2.0,
    faults: Sequence[str] = (),
    log: bool = True,
    car_log: bool = True,
    fault_exit: float = 0.3,
    timeout: float = 60.0,
    rate: float = 100.0,
    noise: float = 1.0,
    timeout_periods: float = 10.0,
    deadline: float = 0.1,
    rt_priority: int = 0,
    runtime: str = "python",
    deploy_args: Sequence[str] = (),
    car_args: Sequence[str] = (),
) -> ClosedLoopRun:
    """One closed-loop session; returns both reports (as dicts) and the log paths.

    Args:
        transport: ``"virtual"`` (threads on python-can's virtual bus) or ``"socketcand"``
            (two processes on a local hub); see the module doc.
        workdir: where the logs (``deploy-TAG.mcap``, ``car-TAG.mcap``) and reports go.
        agent, reference, road, duration, rate, noise, fault_exit: as ``taps deploy`` /
            ``taps sim-car`` take them; ``faults`` are sim-car ``--fault`` specs.
        log, car_log: write the deploy host's and the car's MCAP logs.
        timeout: the bound (s) on the whole session and on the car's life.
        timeout_periods, deadline, rt_priority: the deploy supervisor's checks. The defaults of
            ``timeout_periods`` (10) and ``deadline`` (100 ms) are looser than the deploy
            defaults (5 periods, one period) so that a loaded test machine does not trip them.
        runtime: ``"rust"`` runs the ``taps-deploy`` binary as the host (socketcand transport
            only; its MCAP log has the Python loop's topics and schemas).
        deploy_args: extra arguments of the deploy command (socketcand transport).
        car_args: extra arguments of ``taps sim-car`` (socketcand transport), e.g.
            ``("--plant", "nonlinear")``.

    Raises:
        ValueError: an unknown transport or runtime, or a runtime the transport cannot run.
    """
    if transport not in TRANSPORTS:
        raise ValueError(f"unknown transport {transport!r} (allowed: {', '.join(TRANSPORTS)})")
    if runtime not in ("python", "rust"):
        raise ValueError(f"unknown runtime {runtime!r} (allowed: python, rust)")
    carrier = TRANSPORTS[transport]
    if runtime not in carrier.runtimes:
        raise ValueError("the Rust runtime runs as its own process: use transport 'socketcand'")
    if transport != "socketcand" and (deploy_args or car_args):
        raise ValueError("deploy_args and car_args are command-line arguments: use transport 'socketcand'")
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex[:8]
    session = Session(
        work=work, tag=tag, agent=agent, reference=reference, road=road, duration=duration,
        faults=tuple(faults), deploy_log=work / f"deploy-{tag}.mcap" if log else None,
        car_log=work / f"car-{tag}.mcap" if car_log else None, fault_exit=fault_exit, timeout=timeout,
        rate=rate, noise=noise, timeout_periods=timeout_periods, deadline=deadline,
        rt_priority=int(rt_priority), runtime=runtime, deploy_args=tuple(deploy_args), car_args=tuple(car_args),
    )  # fmt: skip
    t0 = time.perf_counter()
    ends = carrier.run(session)
    return ClosedLoopRun(
        transport, ends.deploy, ends.car, session.deploy_log, session.car_log, time.perf_counter() - t0,
        ends.returncodes, ends.output,
    )  # fmt: skip


def _rust_binary() -> Path:
    from taps_gym.deploy.rust import find_binary

    return find_binary()


def car_attitude(car_log: Path, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The plant steps k in 1..steps the car logged, and its true (z, θ, φ) after each ((n, 3))."""
    from taps_gym.deploy.mcaplog import read_log

    by_tick: dict[int, list[float]] = {}
    for _, m in read_log(car_log)["/body/state"]:
        k = int(m["tick"])
        if 1 <= k <= steps and "y" in m:
            by_tick[k] = [m["y"][0], m["y"][2], m["y"][4]]
    ticks = np.array(sorted(by_tick), dtype=np.int64)
    return ticks, np.array([by_tick[k] for k in ticks], dtype=np.float64).reshape(-1, 3)


def car_attitude_errors(car_log: Path, steps: int, y_d: np.ndarray | None = None) -> np.ndarray:
    """The car's true (z, θ, φ) after plant steps 1..steps, minus the reference ((steps, 3); default 0)."""
    _, y = car_attitude(car_log, steps)
    return y if y_d is None else y - y_d[: len(y)]
