"""``taps deploy`` and ``taps sim-car`` as separate processes on a socketcand hub: crash and Ctrl-C."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import run_with_unwritable_stdout, signal_after
from taps_gym.deploy.codec import Codec
from taps_gym.deploy.hub import SocketcandHub
from taps_gym.deploy.mcaplog import read_log
from taps_gym.deploy.replay import replay
from taps_gym.deploy.socketcand import SocketcandBus

#: These loops run in real time against a real-time car (threads or processes). On a loaded
#: machine a run can miss periods and trip a timeout the test did not inject, so a failing run is
#: retried twice (pytest-rerunfailures); a real defect fails all three runs.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=1)

mcap_reader = pytest.importorskip("mcap.reader")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "taps_gym.cli", *args]


def _bus(hub: SocketcandHub) -> list[str]:
    return [
        "--interface",
        "socketcand",
        "--channel",
        "can0",
        "--bus-arg",
        "host=127.0.0.1",
        "--bus-arg",
        f"port={hub.port}",
    ]


def _wait_active(log: Path, timeout: float = 20.0) -> None:
    """Until the deploy log (flushed twice a second) shows ACTIVE ticks."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if log.exists():
            sup = read_log(log)["/command/supervised"]
            if sum(m["state"] == "ACTIVE" for _, m in sup) > 50:
                return
        time.sleep(0.2)
    raise AssertionError("deploy did not reach ACTIVE")


def _start(
    hub: SocketcandHub, tmp: Path, car_log: bool = False, runtime: str = "python"
) -> tuple[subprocess.Popen, subprocess.Popen, Path]:
    """`taps sim-car` and `taps deploy` (``runtime``: python, or rust with the `binary` fixture's
    build) on the hub, each a process."""
    car = subprocess.Popen(
        _cli("sim-car", *_bus(hub), "--idle-exit", "0.5", "--max-time", "60",
             *(["--log", str(tmp / "car.mcap")] if car_log else [])),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    log = tmp / "session.mcap"
    dep = subprocess.Popen(
        _cli("deploy", "--runtime", runtime, *_bus(hub), "--agent", "lqr", "--reference", "zero", "--duration", "30",
             "--timeout-periods", "10", "--deadline", "0.1", "--log", str(log), "--report", str(tmp / "report.json")),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    return car, dep, log


@contextlib.contextmanager
def _session(
    hub: SocketcandHub, tmp: Path, car_log: bool = False
) -> Iterator[tuple[subprocess.Popen, subprocess.Popen, Path]]:
    """The car and the deploy process of :func:`_start`; neither outlives the block."""
    car, dep, log = _start(hub, tmp, car_log)
    try:
        yield car, dep, log
    finally:
        if dep.poll() is None:
            dep.kill()
        car.communicate(timeout=20)


def _sigint(dep: subprocess.Popen) -> str:
    """Ctrl-C to the deploy process; its output once it has ended."""
    dep.send_signal(signal.SIGINT)
    return dep.communicate(timeout=20)[0]


def test_sigkill_of_the_deploy_process_leaves_a_readable_log_losing_at_most_one_second(tmp_path):
    with SocketcandHub(max_lifetime=90, idle_exit=5) as hub:
        car, dep, log = _start(hub, tmp_path)
        try:
            _wait_active(log)
            time.sleep(1.0)
            t_kill = time.time_ns()
            os.kill(dep.pid, signal.SIGKILL)
            dep.wait(timeout=10)
        finally:
            if dep.poll() is None:
                dep.kill()
            car.communicate(timeout=20)
    assert dep.returncode == -signal.SIGKILL
    data = read_log(log)
    lost = (t_kill - data.last_time_ns()) / 1e9
    ticks = [m["tick"] for _, m in data["/command/supervised"]]
    print(f"\ndeploy SIGKILL: {len(ticks)} ticks kept, last {lost:.3f} s lost, truncated {data.truncated}")
    assert lost <= 1.0
    assert ticks == list(range(len(ticks)))
    # The prefix replays.
    rep = replay(log, "lqr")
    assert rep.ticks == len(ticks) and rep.violations == 0 and rep.u_diff_max < 1e-9, rep.to_dict()
    assert rep.truncated == data.truncated
    # A killed host cannot send SAFE: the car's own command timeout zeroes its speeds.
    # (The car process exits once the host is silent; it did, or communicate() would have raised.)
    assert car.returncode == 0


def test_sigint_sends_safe_frames_and_closes_bus_and_log(tmp_path):
    with SocketcandHub(max_lifetime=90, idle_exit=5) as hub:
        with _session(hub, tmp_path, car_log=True) as (_car, dep, log):
            _wait_active(log)
            out = _sigint(dep)
    assert dep.returncode == 130, out
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["reason"] == "interrupted" and report["exit_code"] == 130
    # The log was closed: it has its summary and footer.
    with open(log, "rb") as f:
        summary = mcap_reader.make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > 0
    data = read_log(log)
    assert not data.truncated
    codec = Codec()
    tx = [
        bytes.fromhex(m["data"])
        for _, m in data["/can/frames"]
        if m["dir"] == "tx" and m["name"] == "SUSP_CMD"
    ]
    last = [codec.decode(_msg(codec, d), 0.0) for d in tx[-3:]]
    assert all(f is not None and f.crc_ok and f.signals["MODE"] == 0 for f in last)
    assert all(f.signals[f"V_CMD_{i}"] == 0 for f in last for i in range(1, 5))
    # And the car applied them: its last commands were SAFE.
    car_cmds = [m for _, m in read_log(tmp_path / "car.mcap")["/command/supervised"]]
    assert car_cmds[-1]["mode"] == "SAFE" and car_cmds[-1]["state"] == "ESTOP"
    assert "ACTIVE" in {m["mode"] for m in car_cmds}


def _msg(codec: Codec, data: bytes):
    import can

    return can.Message(arbitration_id=codec.frame_id("SUSP_CMD"), data=data, is_extended_id=False)


@pytest.mark.parametrize("stdout", ["/dev/full", "closed pipe"])
def test_an_unwritable_stdout_loses_the_output_not_the_session(tmp_path, stdout):
    """`taps deploy` (the Python loop) with its output on a full device or a pipe whose reader
    is gone: the session runs to its end with exit 0, no traceback, and the report is written."""
    report = tmp_path / "report.json"
    args = _cli(
        "deploy", "--agent", "lqr", "--sim-car", "flat", "--duration", "0.5", "--runtime", "python",
        "--report", str(report),
    )  # fmt: skip
    code, err = run_with_unwritable_stdout(args, stdout)
    assert code == 0, err
    assert "Traceback" not in err and "Error" not in err, err
    assert json.loads(report.read_text())["active_ticks"] == 50


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
@pytest.mark.parametrize("runtime", ["python", "rust"])
def test_a_report_that_cannot_be_written_fails_the_run_in_one_line(request, runtime):
    """The report goes to a full device: it opens (so the start check passes) and its write
    fails after the session. The run ends normally (SAFE frames sent), says so in one line
    naming the report, and exits 1: the report is lost, so the session did not succeed."""
    args = _cli(
        "deploy", "--agent", "passive", "--sim-car", "flat", "--duration", "0.3", "--runtime", runtime,
        "--report", "/dev/full",
    )  # fmt: skip
    if runtime == "rust":
        args = [str(request.getfixturevalue("binary")), *args[4:]]
        args.remove("--runtime")
        args.remove("rust")
    run = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert run.returncode == 1, run.stdout + run.stderr
    assert "Traceback" not in run.stderr, run.stderr
    errors = [line for line in run.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: report /dev/full: "), run.stderr


def test_sighup_stops_the_python_loop_with_safe_frames(tmp_path):
    """A dropped ssh session (SIGHUP) ends `taps deploy` like Ctrl-C: exit 130, report written."""
    report = tmp_path / "report.json"
    proc = subprocess.Popen(
        _cli("deploy", "--agent", "lqr", "--sim-car", "flat", "--duration", "60", "--runtime", "python",
             "--report", str(report)),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip
    out = signal_after(proc, signal.SIGHUP, delay=5.0)  # imports, bus, arming: stepping by then
    assert proc.returncode == 130, out
    assert "Traceback" not in out
    rep = json.loads(report.read_text())
    assert rep["reason"] == "interrupted" and rep["exit_code"] == 130, rep


def _one_error_line(out: str) -> str:
    """The one ``error:`` line of a command's output, with no traceback anywhere."""
    assert "Traceback" not in out, out
    errors = [line for line in out.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, out
    return errors[0]


@pytest.mark.parametrize("command", ["deploy", "sim-car"])
@pytest.mark.parametrize(
    ("bus", "code", "named"),
    [
        (["--interface", "socketcand", "--bus-arg", "port=0"], 2, "`--bus-arg port`: 0"),
        (["--interface", "socketcand", "--bus-arg", "port=99999"], 2, "`--bus-arg port`: 99999"),
        (["--interface", "socketcand", "--bus-arg", "port=abc"], 2, "`--bus-arg port`: 'abc'"),
        (["--interface", "nosuch"], 2, "bus nosuch:car0: Unknown interface"),
        # No such device (or no SocketCAN in this kernel): the arguments are good, the bus is not there.
        (["--interface", "socketcan", "--channel", "nocan0"], 1, "bus socketcan:nocan0: cannot open the bus"),
    ],
)
def test_a_bus_that_cannot_be_opened_is_one_line_not_a_traceback(command, bus, code, named):
    """Before, each of these ended `taps deploy --runtime python` and `taps sim-car` with a
    traceback from python-can (a TypeError for socketcand without host and port)."""
    extra = ["--runtime", "python", "--duration", "0.2", "--max-wait", "0.5"] if command == "deploy" else []
    run = subprocess.run(
        _cli(command, *bus, *extra, *(["--max-time", "0.5"] if command == "sim-car" else [])),
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    out = run.stdout + run.stderr
    assert run.returncode == code, out
    assert named in _one_error_line(out)


def test_socketcand_takes_the_binarys_default_host_and_port():
    """No --bus-arg: 127.0.0.1:29536, as taps-deploy (python-can itself has no defaults)."""
    from taps_gym.deploy.loop import open_bus
    from taps_gym.deploy.socketcand import SOCKETCAND_HOST, SOCKETCAND_PORT

    assert (SOCKETCAND_HOST, SOCKETCAND_PORT) == ("127.0.0.1", 29536)
    with SocketcandHub(port=0, max_lifetime=30, idle_exit=5) as hub:
        bus = open_bus("socketcand", "can0", port=str(hub.port))  # the host is the default one
        try:
            bus.send(Codec().encode("SUSP_CMD", {"MODE": 0, **{f"V_CMD_{i}": 0.0 for i in range(1, 5)}}))
        finally:
            bus.shutdown()
        time.sleep(0.3)
        assert hub.clients_seen == 1 and hub.frames == 1


def test_a_hub_that_goes_away_ends_the_session_with_safe_frames_tried_and_one_line(tmp_path):
    """The bus failing mid-session: exit 1, the report says why, the output says it in one line.
    Before, an EPIPE from the socket reached click, which took it for a closed stdout and exited
    1 silently (no table, no error); a reset connection gave a traceback."""
    hub = SocketcandHub(max_lifetime=90, idle_exit=5).start()
    car, dep, log = _start(hub, tmp_path)
    try:
        _wait_active(log)
        hub.stop()
        out, _ = dep.communicate(timeout=30)
        car_out, _ = car.communicate(timeout=30)
    finally:
        hub.stop()
        for p in (dep, car):
            if p.poll() is None:
                p.kill()
    assert dep.returncode == 1, out
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["exit_code"] == 1 and report["reason"].startswith("fatal: "), report
    assert _one_error_line(out).startswith("error: fatal: "), out
    assert "ticks " in out  # the table and the counts are printed after the error
    # The car saw the same bus go: one line and exit 1 (or its host fell silent first: exit 0).
    assert "Traceback" not in car_out, car_out
    assert car.returncode in (0, 1), car_out
    if car.returncode == 1:
        assert _one_error_line(car_out).startswith("error: sim-car: fatal: "), car_out


@pytest.mark.parametrize(
    ("args", "code", "named"),
    [
        (["--port", "99999"], 2, "`--port`: 99999"),
        (["--port", "-5"], 2, "`--port`: -5"),
        (["--max-lifetime", "nan"], 2, "`--max-lifetime`: nan"),
        (["--idle-exit", "-1"], 2, "`--idle-exit`: -1.0"),
    ],
)
def test_can_hub_bad_arguments_are_one_line(args, code, named):
    run = subprocess.run(_cli("can-hub", *args), capture_output=True, text=True, timeout=60)
    out = run.stdout + run.stderr
    assert run.returncode == code, out
    assert named in _one_error_line(out)


def test_can_hub_on_a_taken_port_is_one_line_exit_1():
    with SocketcandHub(port=0, max_lifetime=30, idle_exit=30) as hub:
        run = subprocess.run(
            _cli("can-hub", "--port", str(hub.port), "--max-lifetime", "1"),
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    out = run.stdout + run.stderr
    assert run.returncode == 1, out
    assert f"cannot listen on 127.0.0.1:{hub.port}" in _one_error_line(out)


def test_protocol_garbage_on_the_hub_is_counted_not_fatal_in_the_python_loop(tmp_path):
    """A peer on the hub sends frames with ids that are not hex. python-can's socketcand client
    raised on the first and on every receive after it (the session ended, exit 1); the deploy
    path's own client skips them and counts them in the report's `bus_errors`, as taps-deploy."""
    with SocketcandHub(max_lifetime=90, idle_exit=5, check_ids=False) as hub:
        with _session(hub, tmp_path) as (_car, dep, log):
            _wait_active(log)
            with socket.create_connection(("127.0.0.1", hub.port), timeout=5) as s:
                for command in (b"< open can0 >", b"< rawmode >"):
                    s.recv(64)
                    s.sendall(command)
                s.recv(64)
                time.sleep(0.3)  # the hub's grace period for a new client
                for _ in range(5):
                    s.sendall(b"< send 1G0 2 01 02 >< send XYZ 1 01 >")
                    time.sleep(0.05)
                time.sleep(0.5)
            out = _sigint(dep)
    assert dep.returncode == 130, out  # the session ran until it was stopped
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["bus_errors"] >= 10 and rep["fault"] == "NONE", rep


# --------------------------------------------------------------------------- taps deploy --runtime rust


PERIOD = 0.01  # the sessions' control period, s
#: After a SIGKILL of `taps deploy`, how long the binary may still send ACTIVE commands, s.
GRACE = 0.1


class _CommandRecorder:
    """Every SUSP_CMD on the hub, as (the hub's time.time() when it forwarded it, MODE): what the
    car sees. A listener only (it sends nothing)."""

    def __init__(self, hub: SocketcandHub):
        self.codec = Codec()
        self.commands: list[tuple[float, int]] = []
        self._bus = SocketcandBus(channel="can0", host="127.0.0.1", port=hub.port)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        cmd = self.codec.frame_id("SUSP_CMD")
        while not self._stop.is_set():
            msg = self._bus.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == cmd:
                frame = self.codec.decode(msg, 0.0)
                if frame is not None and frame.crc_ok:
                    self.commands.append((msg.timestamp, int(frame.signals["MODE"])))

    def wait_active(self, proc: subprocess.Popen, n: int = 50, timeout: float = 30.0) -> None:
        """Until ``n`` ACTIVE commands went by (``proc``, the deploy process, must not end first)."""
        end = time.monotonic() + timeout
        while sum(mode == 1 for _, mode in self.commands) < n:
            assert proc.poll() is None, f"deploy ended (exit {proc.returncode}) before ACTIVE"
            assert time.monotonic() < end, "no ACTIVE commands on the bus"
            time.sleep(0.05)

    def after(self, t: float) -> list[tuple[float, int]]:
        return [c for c in self.commands if c[0] > t]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._bus.shutdown()


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def _running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie is not: it sends nothing)."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] not in "ZX"
    except OSError:
        return False


def _is_process_of(pid: int, exe: Path) -> bool:
    """Whether ``pid`` runs ``exe`` (and is alive): never signal a pid that was reused."""
    try:
        return _running(pid) and Path(os.readlink(f"/proc/{pid}/exe")) == exe.resolve()
    except OSError:
        return False


@contextlib.contextmanager
def _rust_session(
    hub: SocketcandHub, tmp: Path, binary: Path
) -> Iterator[tuple[subprocess.Popen, int, _CommandRecorder]]:
    """`taps deploy --runtime rust` (the wrapper), the taps-deploy process it runs, and the
    commands on the hub, once the car is ACTIVE. No process outlives the block (an orphaned
    binary is killed, so that a failing test does not leave one driving the hub)."""
    recorder = _CommandRecorder(hub)
    car, dep, _log = _start(hub, tmp, runtime="rust")
    child = None
    try:
        recorder.wait_active(dep)
        [child] = _children(dep.pid)
        assert _is_process_of(child, binary)
        yield dep, child, recorder
    finally:
        if dep.poll() is None:
            dep.kill()
        if child is not None and _is_process_of(child, binary):
            os.kill(child, signal.SIGKILL)
        dep.communicate(timeout=20)
        car.communicate(timeout=20)
        recorder.close()


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGINT"])
def test_a_signal_to_taps_deploy_reaches_the_binary_which_sends_safe_frames(binary, tmp_path, signame):
    """SIGTERM or SIGINT to the `taps deploy --runtime rust` process only (not its group, as
    `kill PID` or a service manager sends it): the wrapper forwards it, the binary finishes its tick
    and sends SAFE, within 2 control periods at the bus, and the wrapper exits 130 once the binary
    has ended. Before, SIGTERM killed the wrapper alone (the binary went on driving the car until
    its scenario's end) and SIGINT made it SIGKILL the binary (no SAFE frame)."""
    with SocketcandHub(max_lifetime=90, idle_exit=5) as hub:
        with _rust_session(hub, tmp_path, binary) as (dep, child, recorder):
            t_signal = time.time()
            os.kill(dep.pid, getattr(signal, signame))
            out = dep.communicate(timeout=20)[0]
            assert not _running(child)
            time.sleep(0.1)
            after = recorder.after(t_signal)
    assert dep.returncode == 130, out
    safe = [t for t, mode in after if mode == 0]
    assert safe, f"no SAFE command after {signame}: {after[:5]}"
    latency = (safe[0] - t_signal) / PERIOD
    print(f"\n{signame} to taps deploy: first SAFE command {latency:.2f} periods later, {len(safe)} SAFE")
    assert latency <= 2.0
    assert all(mode == 0 for t, mode in after if t >= safe[0]), after  # no ACTIVE after the first SAFE
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["reason"] == "interrupted (signal)" and rep["last_status"]["state"] == "ESTOP", rep


def test_sigkill_of_taps_deploy_stops_the_binary_through_its_parent_death_signal(binary, tmp_path):
    """SIGKILL to the wrapper, which cannot forward it: the kernel sends the binary SIGTERM
    (PR_SET_PDEATHSIG), so no ACTIVE command follows the kill by more than a tick, SAFE frames do,
    and the binary is gone within a second. Before, the orphan went on for its whole scenario."""
    with SocketcandHub(max_lifetime=90, idle_exit=5) as hub:
        with _rust_session(hub, tmp_path, binary) as (dep, child, recorder):
            t_kill = time.time()
            os.kill(dep.pid, signal.SIGKILL)
            dep.wait(timeout=10)
            end = time.monotonic() + 1.0
            while _running(child) and time.monotonic() < end:
                time.sleep(0.01)
            gone = not _running(child)
            time.sleep(0.2)
            after = recorder.after(t_kill)
    assert gone, "taps-deploy outlived taps deploy by more than 1 s"
    active = [t - t_kill for t, mode in after if mode != 0]
    safe = [t - t_kill for t, mode in after if mode == 0]
    print(
        f"\nSIGKILL of taps deploy: {len(active)} ACTIVE commands after it (last "
        f"{max(active, default=0) / PERIOD:.2f} periods), first SAFE {safe[0] / PERIOD if safe else -1:.2f} periods"
    )
    # The tick in progress may still send ACTIVE (and the kernel tears the wrapper down before it
    # sends the signal: milliseconds, more on a loaded machine); the orphan went on for 30 s.
    assert max(active, default=0) <= GRACE, f"ACTIVE commands {max(active):.3f} s after the kill"
    assert safe and all(mode == 0 for t, mode in after if t - t_kill >= safe[0]), after
