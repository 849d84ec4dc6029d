"""``taps deploy`` against ``taps sim-car`` closed loop, over the in-process virtual bus (two threads)
and over a socketcand hub on 127.0.0.1 (two separate processes). No timing asserts: timing is
reported, the loop's correctness is asserted.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from taps_gym import _core
from taps_gym.deploy import harness
from taps_gym.deploy.estimator import evaluate_estimator
from taps_gym.deploy.harness import car_attitude_errors, run_closed_loop
from taps_gym.deploy.host import CarConfig, HostConfig, run_lockstep
from taps_gym.deploy.mcaplog import read_log
from taps_gym.deploy.supervisor import Fault, Mode, Output, State, check_outputs

#: These loops run in real time against a real-time car (threads or processes). On a loaded
#: machine a run can miss periods and trip a timeout the test did not inject, so a failing run is
#: retried twice (pytest-rerunfailures); a real defect fails all three runs.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=1)

TRANSPORTS = list(harness.TRANSPORTS)
DURATION = 2.0
#: Relative tolerance of the attitude RMS over CAN against the same loop without a bus.
RMS_RTOL = 0.10


def _outputs(log: Path) -> list[Output]:
    return [
        Output(Mode[m["mode"]], np.array(m["v"], dtype=float), State[m["state"]], Fault.NONE, m["limited"], 0)
        for _, m in read_log(log)["/command/supervised"]
    ]


def _summary(run) -> str:
    d = run.deploy
    return (
        f"{run.transport}: exit {d.get('exit_code')} {d.get('reason')}; ticks {d.get('ticks')}, "
        f"incomplete {d.get('incomplete_ticks')}, car stale {run.car.get('stale_ticks')}, "
        f"car commands {run.car.get('commands')} (bad {run.car.get('bad_commands')}, {run.car.get('reason')}); "
        f"jitter p99 {d.get('jitter_s', {}).get('p99', float('nan')) * 1e3:.2f} ms, "
        f"latency p99 {d.get('latency_s', {}).get('p99', float('nan')) * 1e3:.2f} ms; {run.wall_s:.1f} s"
    )


@pytest.fixture(scope="module")
def lockstep():
    return run_lockstep(
        HostConfig(agent="lqr", reference="zero", duration=DURATION), CarConfig(road="single-side")
    )


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_closed_loop_over_can_reproduces_the_simulated_controller(transport, tmp_path, lockstep):
    run = run_closed_loop(
        transport, tmp_path, agent="lqr", reference="zero", road="single-side", duration=DURATION
    )
    print("\n" + _summary(run))
    d = run.deploy
    assert d["exit_code"] == 0, run.output or d
    assert d["active_ticks"] == round(DURATION / 0.01) and d["fault"] == "NONE", d["events"]
    assert run.car["commands"] >= d["active_ticks"] and run.car["bad_commands"] == 0
    n = d["active_ticks"]
    err = car_attitude_errors(run.car_log, n)
    assert len(err) == n
    can_rms = np.sqrt(np.mean(err**2, axis=0))
    lock_rms = lockstep.rms_error()[[0, 2, 4]]
    env = evaluate_estimator("lqr", "single-side/zero", duration=DURATION, env_options={"preset": "vehicle"})
    print(f"{'attitude RMS':24} {'heave [m]':>10} {'pitch [rad]':>12} {'roll [rad]':>11}")
    print(f"{'CAN closed loop':24} {can_rms[0]:10.4g} {can_rms[1]:12.4g} {can_rms[2]:11.4g}")
    print(f"{'lockstep (no bus)':24} {lock_rms[0]:10.4g} {lock_rms[1]:12.4g} {lock_rms[2]:11.4g}")
    e, f = env["estimated"], env["full"]
    print(f"{'env + estimator':24} {e['rms_z']:10.4g} {e['rms_theta']:12.4g} {e['rms_phi']:11.4g}")
    print(f"{'env, full state':24} {f['rms_z']:10.4g} {f['rms_theta']:12.4g} {f['rms_phi']:11.4g}")
    # Pitch and roll, the controlled attitude, within 10 % of the same loop without a bus and of the env.
    np.testing.assert_allclose(can_rms[1:], lock_rms[1:], rtol=RMS_RTOL)
    np.testing.assert_allclose(can_rms[1:], [e["rms_theta"], e["rms_phi"]], rtol=RMS_RTOL)
    # Every command sent obeys the supervisor's invariants.
    assert check_outputs(_outputs(run.deploy_log), 0.3, 20.0 * 0.01) == []


FAULTS = [
    ("drop:BODY_RATES@0.3", "TIMEOUT"),
    ("corrupt-crc:ACT_STATUS_2@0.3", "BAD_FRAMES"),
    ("foreign@0.3", "FOREIGN_SENDER"),
    ("slow:BODY_ACCEL=8@0.3", "TIMEOUT"),
    ("repeat-counter:BODY_ATTITUDE@0.3", "BAD_FRAMES"),
    ("freeze:BODY_ATTITUDE@0.3", "FROZEN"),
    ("range:PITCH_RATE@0.3", "RANGE"),
    ("actuator:3@0.3", "ACTUATOR"),
    ("delay:ACT_STATUS_1=0.2@0.3", "TIMEOUT"),
]
CROSS_PROCESS_FAULTS = {"drop:BODY_RATES@0.3", "corrupt-crc:ACT_STATUS_2@0.3", "foreign@0.3"}


@pytest.mark.parametrize(
    ("transport", "fault", "code"),
    [("virtual", f, c) for f, c in FAULTS]
    + [("socketcand", f, c) for f, c in FAULTS if f in CROSS_PROCESS_FAULTS],
)
def test_injected_faults_latch_fault_and_the_car_gets_safe_frames(transport, fault, code, tmp_path):
    run = run_closed_loop(transport, tmp_path, duration=3.0, faults=[fault], car_log=False)
    print("\n" + _summary(run))
    d = run.deploy
    assert d["exit_code"] == 3, run.output or d
    assert d["fault"] == code, d["events"]
    # It faulted after the fault started (0.3 s of plant time) and well before the end.
    assert 20 <= d["active_ticks"] < 100, d["events"]
    outs = _outputs(run.deploy_log)
    assert check_outputs(outs, 0.3, 0.2) == []
    first = next(i for i, o in enumerate(outs) if o.state == State.FAULT)
    assert all(o.mode == Mode.SAFE and not o.speeds.any() for o in outs[first:])


@pytest.mark.parametrize("transport", ["virtual"])
def test_noise_and_bus_load_are_tolerated(transport, tmp_path):
    run = run_closed_loop(
        transport, tmp_path, duration=1.0, faults=["noise=3", "bus-load=0.0002"], car_log=False
    )
    print("\n" + _summary(run))
    assert run.deploy["exit_code"] == 0 and run.deploy["fault"] == "NONE", run.deploy["events"]


class _FailingBus:
    """A virtual bus whose receive breaks after a while (a pulled USB interface); sends are recorded."""

    def __init__(self, channel: str, fail_after: int):
        import can

        self.inner = can.Bus(interface="virtual", channel=channel)
        self.fail_after = fail_after
        self.calls = 0
        self.sent: list = []

    def recv(self, timeout=None):
        import can

        self.calls += 1
        if self.calls > self.fail_after:
            raise can.CanOperationError("interface gone")
        return self.inner.recv(timeout)

    def send(self, msg, timeout=None):
        self.sent.append(msg)
        self.inner.send(msg, timeout)

    def shutdown(self):
        self.inner.shutdown()


def test_a_fatal_error_sends_safe_frames_then_closes_the_log(tmp_path):
    import threading
    import uuid

    import can
    from taps_gym.deploy.codec import Codec
    from taps_gym.deploy.loop import DeployConfig, DeployLoop
    from taps_gym.deploy.simcar import SimCar, SimCarConfig

    channel = f"fatal-{uuid.uuid4().hex[:6]}"
    car = SimCar(
        SimCarConfig(interface="virtual", channel=channel, idle_exit=0.3, max_time=20, precise_timing=False)
    )
    bus = _FailingBus(channel, fail_after=400)
    log = tmp_path / "fatal.mcap"
    loop = DeployLoop(
        DeployConfig(
            agent="lqr",
            reference="zero",
            duration=10.0,
            channel=channel,
            log=str(log),
            timeout_periods=10,
            deadline=0.1,
        ),
        bus=bus,  # type: ignore[arg-type]
    )
    th = threading.Thread(target=car.run, daemon=True)
    th.start()
    with pytest.raises(can.CanOperationError):
        loop.run()
    th.join(timeout=10)
    bus.shutdown()
    assert loop.report.exit_code == 1 and "interface gone" in loop.report.reason
    codec = Codec()
    last = [codec.decode(m, 0.0) for m in bus.sent if m.arbitration_id == codec.frame_id("SUSP_CMD")][-3:]
    assert all(f.signals["MODE"] == 0 and not any(f.signals[f"V_CMD_{i}"] for i in range(1, 5)) for f in last)
    data = read_log(log)
    assert not data.truncated and data["/command/supervised"]
    assert car.model.cmd.mode == Mode.SAFE


class _SignallingBus(_FailingBus):
    """A virtual bus that sends `signum` to this process from inside a send, the middle of a tick."""

    def __init__(self, channel: str, signal_at: int, signum: int):
        super().__init__(channel, fail_after=10**9)
        self.signal_at = signal_at
        self.signum = signum
        self.signalled_after: int | None = None

    def send(self, msg, timeout=None):
        import os

        super().send(msg, timeout)
        if self.signalled_after is None and len(self.sent) >= self.signal_at and msg.arbitration_id == 0x100:
            self.signalled_after = len(self.sent)
            os.kill(os.getpid(), self.signum)


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP", "SIGUSR1", "SIGTSTP"])
def test_a_stop_signal_in_the_middle_of_a_tick_is_honoured_at_the_tick_boundary(tmp_path, signame):
    """SIGTERM, and the signals whose default action would kill (SIGHUP, SIGUSR1) or suspend
    (SIGTSTP) the Python loop between ticks: each is the Rust runtime's stop list's."""
    import signal
    import threading
    import uuid

    from taps_gym.deploy.codec import Codec
    from taps_gym.deploy.loop import DeployConfig, DeployLoop
    from taps_gym.deploy.simcar import SimCar, SimCarConfig

    codec = Codec()
    assert codec.frame_id("SUSP_CMD") == 0x100  # the id _SignallingBus signals after
    channel = f"sigterm-{uuid.uuid4().hex[:6]}"
    car = SimCar(
        SimCarConfig(interface="virtual", channel=channel, idle_exit=0.3, max_time=20, precise_timing=False)
    )
    signum = getattr(signal, signame)
    assert signum in _core.deploy_stop_signals()
    # A handler of the test's own, which the loop must replace while it runs: a loop that did
    # not would run to its end (and fail below) instead of killing or suspending pytest.
    missed: list[int] = []

    def before(n: int, _frame: object) -> None:
        missed.append(n)

    original = signal.signal(signum, before)
    bus = _SignallingBus(channel, signal_at=300, signum=signum)
    loop = DeployLoop(
        DeployConfig(
            agent="lqr", reference="zero", duration=10.0, channel=channel, timeout_periods=10, deadline=0.1
        ),
        bus=bus,  # type: ignore[arg-type]
    )
    th = threading.Thread(target=car.run, daemon=True)
    th.start()
    try:
        rep = loop.run()  # the loop runs in the main thread, so it owns the signal handlers
        assert signal.getsignal(signum) == before  # the loop gives the handler back
    finally:
        signal.signal(signum, original)
    th.join(timeout=10)
    bus.shutdown()
    assert not missed, f"{signame} reached the test's handler, not the loop's"
    assert rep.exit_code == 130 and rep.reason == "interrupted", rep.to_dict()
    frames = [codec.decode(m, 0.0) for m in bus.sent]
    names = [f.name for f in frames]
    at = bus.signalled_after
    assert at is not None and names[at - 1] == "SUSP_CMD"
    # The tick the signal hit still sent its HOST_STATUS: no MODE ACTIVE command without it.
    assert names[at] == "HOST_STATUS", names[at - 2 : at + 2]
    assert frames[at - 1].signals["MODE"] != 0  # it was an ACTIVE command
    # Every tick sent SUSP_CMD then HOST_STATUS, with counters that never skip.
    assert names == ["SUSP_CMD", "HOST_STATUS"] * (len(names) // 2)
    for name in ("SUSP_CMD", "HOST_STATUS"):
        counters = [f.counter for f in frames if f.name == name]
        assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters)), name
    # Then SAFE frames, three of them.
    last = [f for f in frames if f.name == "SUSP_CMD"][-3:]
    assert all(f.signals["MODE"] == 0 and not any(f.signals[f"V_CMD_{i}"] for i in range(1, 5)) for f in last)


# --------------------------------------------------------------------------- arming

#: A TEST-NET-3 address (RFC 5737): a socketcand daemon on another host, i.e. a real bus. No test
#: connects to it: every use below is refused before a bus opens, under `no_connections`.
REMOTE = "203.0.113.7"


def _refuse_connections(mp: pytest.MonkeyPatch) -> None:
    """From here on any connection or subprocess of this process fails the test before it is made."""
    import socket
    import subprocess

    def refuse(*args, **kwargs):
        raise AssertionError(f"a connection or process was attempted: {args!r}")

    mp.setattr(socket.socket, "connect", refuse)
    mp.setattr(socket.socket, "connect_ex", refuse)
    mp.setattr(socket, "create_connection", refuse)
    mp.setattr(subprocess, "Popen", refuse)


@pytest.fixture
def no_connections(monkeypatch):
    _refuse_connections(monkeypatch)


@pytest.mark.parametrize(
    ("interface", "bus_kwargs", "allowed"),
    [
        ("virtual", {}, True),
        ("socketcand", {}, True),  # the default host, 127.0.0.1
        ("socketcand", {"host": "127.0.0.1", "port": 29536}, True),
        ("socketcand", {"host": "127.5.5.5"}, True),
        ("socketcand", {"host": "::1"}, True),
        ("socketcand", {"host": "localhost"}, True),
        ("socketcand", {"host": REMOTE}, False),
        ("socketcand", {"host": "128.0.0.1"}, False),
        ("socketcand", {"host": "::ffff:127.0.0.1"}, False),
        ("socketcand", {"host": "car.example"}, False),
        ("socketcand", {"host": 2130706433}, False),  # an int is not a host name (127.0.0.1 as a number)
        ("socketcan", {}, False),
        ("kvaser", {}, False),
        ("pcan", {}, False),
    ],
)
def test_auto_arm_is_allowed_only_where_no_car_can_be_reached(interface, bus_kwargs, allowed):
    from taps_gym.deploy.arming import auto_arm_allowed
    from taps_gym.deploy.loop import DeployConfig

    assert auto_arm_allowed(interface, bus_kwargs) is allowed
    # DeployConfig's default (arm=None) is the rule's decision; --no-arm is always allowed.
    assert DeployConfig(interface=interface, bus_kwargs=dict(bus_kwargs)).arm is allowed
    assert DeployConfig(interface=interface, bus_kwargs=dict(bus_kwargs), arm=False).arm is False


@pytest.mark.parametrize(("interface", "bus_kwargs"), [("socketcan", {}), ("socketcand", {"host": REMOTE})])
def test_explicit_automatic_arming_on_a_real_bus_is_a_config_error(interface, bus_kwargs, no_connections):
    from taps_gym.deploy.loop import DeployConfig, DeployLoop
    from taps_gym.errors import ConfigError

    with pytest.raises(ConfigError, match=r"invalid value for `arm`: True on .*\(allowed: .*loopback"):
        DeployConfig(interface=interface, bus_kwargs=bus_kwargs, arm=True)
    cfg = DeployConfig(interface=interface, bus_kwargs=bus_kwargs)
    cfg.arm = True  # changed after validation: the loop refuses it too, before it opens a bus
    with pytest.raises(ConfigError, match="`arm`"):
        DeployLoop(cfg)


def test_the_python_loop_does_not_arm_itself_on_a_remote_socketcand(no_connections):
    """The session's config says socketcand at another host (its bus is handed in: a virtual one
    with the HIL car, so nothing connects). It waits for an operator in STANDBY and gives up
    after --max-wait (exit 4); it used to arm after --arm-delay and drive the car."""
    import threading
    import uuid

    import can
    from taps_gym.deploy.loop import DeployConfig, DeployLoop
    from taps_gym.deploy.simcar import SimCar, SimCarConfig

    channel = f"remote-{uuid.uuid4().hex[:6]}"
    car = SimCar(
        SimCarConfig(interface="virtual", channel=channel, idle_exit=0.3, max_time=20, precise_timing=False)
    )
    cfg = DeployConfig(
        agent="lqr", reference="zero", duration=0.3, max_wait=0.6, interface="socketcand",
        bus_kwargs={"host": REMOTE}, channel=channel, timeout_periods=10, deadline=0.1,
    )  # fmt: skip
    assert cfg.arm is False
    bus = can.Bus(interface="virtual", channel=channel)
    th = threading.Thread(target=car.run, daemon=True)
    th.start()
    try:
        rep = DeployLoop(cfg, bus=bus).run()
    finally:
        th.join(timeout=10)
        bus.shutdown()
    assert rep.exit_code == 4 and rep.active_ticks == 0, rep.to_dict()
    assert rep.final_state == "STANDBY", rep.to_dict()


def test_taps_deploy_refuses_arm_on_a_remote_socketcand_before_any_connection(monkeypatch):
    """In this process first, where any connection or process fails the test: `--arm` on socketcand
    at another host exits 2 in one line naming `arm` (each runtime); without `--arm` the session is
    configured to wait for the operator (the binary gets --no-arm). Only then the default command
    (`--runtime auto`) with `--arm` as a process: it exits during validation, before any bus."""
    import subprocess
    import sys

    from taps_gym import cli
    from taps_gym.errors import BusError
    from typer.testing import CliRunner

    real_popen = subprocess.Popen
    base = ["deploy", "--interface", "socketcand", "--bus-arg", f"host={REMOTE}", "--agent", "lqr",
            "--duration", "0.2", "--max-wait", "0.2"]  # fmt: skip
    seen: dict = {}

    def fake_rust_run(options, bus_args=(), timeout=None):
        seen["options"] = options
        return 4

    class FakeLoop:
        def __init__(self, cfg, *args, **kwargs):
            seen["cfg"] = cfg
            raise BusError("a stand-in: no bus opened")

    runner = CliRunner()
    with monkeypatch.context() as m:
        _refuse_connections(m)
        for runtime in ("auto", "python", "rust"):
            res = runner.invoke(cli.app, [*base, "--runtime", runtime, "--arm"])
            assert res.exit_code == 2, (runtime, res.output, res.exception)
            errors = [line for line in res.output.splitlines() if line.startswith("error:")]
            assert len(errors) == 1 and "`arm`" in errors[0] and REMOTE in errors[0], res.output
        # Without --arm: operator arming, decided before the bus (the stand-ins stop there).
        m.setattr("taps_gym.deploy.rust.run", fake_rust_run)
        m.setattr("taps_gym.deploy.loop.DeployLoop", FakeLoop)
        res = runner.invoke(cli.app, [*base, "--runtime", "rust"])
        assert res.exit_code == 4 and seen["options"]["no_arm"] is True, (res.output, seen)
        res = runner.invoke(cli.app, [*base, "--runtime", "python"])
        assert res.exit_code == 1 and seen["cfg"].arm is False, (res.output, seen)
    assert subprocess.Popen is real_popen
    run = subprocess.run(
        [sys.executable, "-m", "taps_gym.cli", *base, "--runtime", "auto", "--arm"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    out = run.stdout + run.stderr
    assert run.returncode == 2, out
    errors = [line for line in out.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "`arm`" in errors[0] and "Traceback" not in out, out
