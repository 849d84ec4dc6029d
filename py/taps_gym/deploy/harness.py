"""Run ``taps deploy`` against ``taps sim-car`` closed loop, for tests and benchmarks.

Two transports:

- ``"virtual"``: python-can's in-process virtual bus, deploy loop and car in two threads;
- ``"socketcand"``: two separate processes (``python -m taps_gym.cli deploy`` and
  ``... sim-car``) sharing a bus through a :class:`~taps_gym.deploy.hub.SocketcandHub`
  on 127.0.0.1.

Every wait is bounded; the car stops by itself when the host falls silent and the hub
stops by itself when its clients are gone.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ClosedLoopRun", "car_attitude_errors", "run_closed_loop"]


@dataclass
class ClosedLoopRun:
    transport: str
    deploy: dict[str, Any]
    car: dict[str, Any]
    deploy_log: Path | None
    car_log: Path | None
    wall_s: float
    returncodes: tuple[int | None, int | None] = (None, None)
    output: dict[str, str] = field(default_factory=dict)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "taps_gym.cli", *args]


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
) -> ClosedLoopRun:
    """One closed-loop session; returns both reports (as dicts) and the log paths.

    ``runtime="rust"`` runs the ``taps-deploy`` binary as the host (socketcand transport
    only; it writes no MCAP log, so ``deploy_log`` is None). ``deploy_args`` are extra
    arguments of the deploy command.

    The defaults of ``timeout_periods`` (10) and ``deadline`` (100 ms) are looser than the deploy
    defaults (5 periods, one period) so that a loaded test machine does not trip them.
    """
    checks = {"timeout_periods": timeout_periods, "deadline": deadline, "rt_priority": rt_priority}
    if runtime not in ("python", "rust"):
        raise ValueError(f"unknown runtime {runtime!r} (allowed: python, rust)")
    if runtime == "rust" and transport != "socketcand":
        raise ValueError("the Rust runtime runs as its own process: use transport 'socketcand'")
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex[:8]
    dep_log = work / f"deploy-{tag}.mcap" if log else None
    c_log = work / f"car-{tag}.mcap" if car_log else None
    t0 = time.perf_counter()
    if runtime == "rust":
        dep_log = None
    if transport == "virtual":
        return _run_virtual(
            tag,
            agent,
            reference,
            road,
            duration,
            faults,
            dep_log,
            c_log,
            fault_exit,
            timeout,
            rate,
            noise,
            t0,
            checks,
        )
    if transport == "socketcand":
        return _run_processes(
            work, tag, agent, reference, road, duration, faults, dep_log, c_log, fault_exit, timeout, rate, noise, t0,
            checks, runtime, tuple(deploy_args),
        )  # fmt: skip
    raise ValueError(f"unknown transport {transport!r} (allowed: virtual, socketcand)")


def _run_virtual(
    tag: str,
    agent: str,
    reference: str,
    road: str,
    duration: float,
    faults: Sequence[str],
    dep_log: Path | None,
    c_log: Path | None,
    fault_exit: float,
    timeout: float,
    rate: float,
    noise: float,
    t0: float,
    checks: dict[str, float],
) -> ClosedLoopRun:
    from taps_gym.deploy.loop import DeployConfig, DeployLoop
    from taps_gym.deploy.simcar import SimCar, SimCarConfig, parse_fault

    channel = f"taps-{tag}"
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # two Python threads share the GIL: hand it over quickly
    try:
        car = SimCar(
            SimCarConfig(
                interface="virtual", channel=channel, road=road, faults=[parse_fault(f) for f in faults],
                idle_exit=0.3, max_time=timeout, log=str(c_log) if c_log else None, noise=noise, dt=1.0 / rate,
                precise_timing=False,  # a yielding spin would compete with the deploy thread for the GIL
            )
        )  # fmt: skip
        dep = DeployLoop(
            DeployConfig(
                agent=agent, reference=reference, duration=duration, interface="virtual", channel=channel,
                log=str(dep_log) if dep_log else None, fault_exit=fault_exit, max_wait=min(10.0, timeout), rate=rate,
                **checks,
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
    finally:
        sys.setswitchinterval(switch)
    return ClosedLoopRun(
        "virtual",
        rep.to_dict(),
        car.report.to_dict(),
        dep_log,
        c_log,
        time.perf_counter() - t0,
        (rep.exit_code, 0),
    )


def _run_processes(
    work: Path,
    tag: str,
    agent: str,
    reference: str,
    road: str,
    duration: float,
    faults: Sequence[str],
    dep_log: Path | None,
    c_log: Path | None,
    fault_exit: float,
    timeout: float,
    rate: float,
    noise: float,
    t0: float,
    checks: dict[str, float],
    runtime: str = "python",
    deploy_args: tuple[str, ...] = (),
) -> ClosedLoopRun:
    from taps_gym.deploy.hub import SocketcandHub

    dep_rep, car_rep = work / f"deploy-{tag}.json", work / f"car-{tag}.json"
    with SocketcandHub(max_lifetime=timeout + 30, idle_exit=5.0) as hub:
        bus = [
            "--interface",
            "socketcand",
            "--channel",
            "can0",
            "--bus-arg",
            "host=127.0.0.1",
            "--bus-arg",
            f"port={hub.port}",
        ]
        car_cmd = _cli(
            "sim-car", *bus, "--road", road, "--idle-exit", "0.5", "--max-time", str(timeout), "--report", str(car_rep),
            "--noise", str(noise), *(["--log", str(c_log)] if c_log else []), *[a for f in faults for a in ("--fault", f)],
            "--rt-priority", str(int(checks["rt_priority"])),
        )  # fmt: skip
        head = (
            [str(_rust_binary()), *bus] if runtime == "rust" else _cli("deploy", "--runtime", "python", *bus)
        )
        dep_cmd = [
            *head, "--agent", agent, "--reference", reference, "--duration", str(duration),
            "--rate", str(rate), "--fault-exit", str(fault_exit), "--max-wait", str(min(15.0, timeout)),
            "--report", str(dep_rep), *(["--log", str(dep_log)] if dep_log else []),
            "--timeout-periods", str(checks["timeout_periods"]), "--deadline", str(checks["deadline"]),
            "--rt-priority", str(int(checks["rt_priority"])), *deploy_args,
        ]  # fmt: skip
        car = subprocess.Popen(car_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            dep = subprocess.run(dep_cmd, capture_output=True, text=True, timeout=timeout)
        finally:
            try:
                car_out, _ = car.communicate(timeout=15.0)
            except subprocess.TimeoutExpired:
                car.kill()
                car_out, _ = car.communicate()
    deploy = json.loads(dep_rep.read_text()) if dep_rep.exists() else {}
    car_d = json.loads(car_rep.read_text()) if car_rep.exists() else {}
    return ClosedLoopRun(
        "socketcand", deploy, car_d, dep_log, c_log, time.perf_counter() - t0, (dep.returncode, car.returncode),
        {"deploy": dep.stdout + dep.stderr, "car": car_out},
    )  # fmt: skip


def _rust_binary() -> Path:
    from taps_gym.deploy.rust import find_binary

    return find_binary()


def car_attitude_errors(car_log: Path, steps: int, y_d: np.ndarray | None = None) -> np.ndarray:
    """The car's true (z, θ, φ) after plant steps 1..steps, minus the reference ((steps, 3); default 0)."""
    from taps_gym.deploy.mcaplog import read_log

    by_tick: dict[int, list[float]] = {}
    for _, m in read_log(car_log)["/body/state"]:
        k = int(m["tick"])
        if 1 <= k <= steps and "y" in m:
            by_tick[k] = [m["y"][0], m["y"][2], m["y"][4]]
    y = np.array([by_tick[k] for k in sorted(by_tick)], dtype=np.float64).reshape(-1, 3)
    return y if y_d is None else y - y_d[: len(y)]
