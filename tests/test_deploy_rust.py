"""The Rust deploy runtime (`taps-deploy`) against `taps sim-car` over the socketcand hub.

Bad arguments, the closed loop with explicit-state shutdown frames, faults injected from
the car side, SIGTERM, and protocol garbage on the hub: never a traceback, always the
documented exit code.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import run_with_unwritable_stdout, signal_after
from taps_gym import _core
from taps_gym.deploy.harness import run_closed_loop
from taps_gym.deploy.hub import SocketcandHub
from taps_gym.deploy.rust import EXIT_CODES, deploy_command

#: These loops run in real time against a real-time car (threads or processes). On a loaded
#: machine a run can miss periods and trip a timeout the test did not inject, so a failing run is
#: retried twice (pytest-rerunfailures); a real defect fails all three runs.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=1)

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "args",
    [
        ["--rate", "0"],
        ["--rate", "nan"],
        ["--max-wait", "nan"],
        ["--fault-exit", "nan"],
        ["--fault-exit", "-1"],
        ["--duration", "inf"],
        ["--arm-delay", "nan"],
        ["--v-max", "0.6"],
        ["--operator-timeout", "nan"],
        ["--interface", "socketcan", "--arm", "auto"],
        ["--agent", "nonsense"],
        ["--bus-arg", "port=abc"],
        ["--bus-arg", "port=0"],
        ["--bus-arg", "port=65536"],
        # The test build lacks the `socketcan` feature: a bad argument, not a bus that failed.
        ["--interface", "socketcan", "--no-arm"],
        ["--bus-arg", "nokey"],
        ["--rate", "abc"],
        ["--cpu", "4096"],
        ["--report", "/nonexistent/dir/report.json"],
        ["--agent", "mpc:horizon=0"],
        ["--agent", "mpc:horizon=1001"],
        ["--agent", "mpc:horizon=abc"],
    ],
)
def test_bad_arguments_exit_2_with_one_line(binary: Path, args: list[str]):
    run = subprocess.run([str(binary), *args], capture_output=True, text=True, timeout=30)
    assert run.returncode == 2, run.stdout + run.stderr
    assert "Traceback" not in run.stderr and "panicked" not in run.stderr
    if args != ["--rate", "abc"]:  # clap's own usage error has a usage block
        assert len(run.stderr.strip().splitlines()) == 1, run.stderr
        assert "invalid value for" in run.stderr


@pytest.mark.parametrize(
    ("args", "shown"),
    [
        (["--duration", "1e300"], "`--duration`: 1e300 ("),
        (["--rate=-1e-300"], "`--rate`: -1e-300 ("),
        (["--rate", "1e300"], "`--rate`: 1e300 ("),
        (["--max-wait=-4e200"], "`--max-wait`: -4e200 ("),
    ],
)
def test_a_huge_or_tiny_number_is_named_in_exponent_form(binary: Path, args: list[str], shown: str):
    """The error repeats the value as given, not its 300 digits (one short line)."""
    run = subprocess.run(
        [str(binary), "--sim-car", "flat", *args], capture_output=True, text=True, timeout=30
    )
    assert run.returncode == 2, run.stdout + run.stderr
    assert shown in run.stderr and len(run.stderr) < 200, run.stderr


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (
            ["--sim-car", "flat", "--rate", "30"],
            "invalid value for `--rate`: 30 (allowed: a rate whose period",
        ),
        (["--sim-car", "flat", "--rate", "0.001"], "invalid value for `--rate`: 0.001 ("),
        (["--sim-car="], 'invalid value for `--sim-car`: "" ('),
        (["--sim-car", "sine"], 'invalid value for `--sim-car`: "sine" ('),
    ],
)
def test_a_flag_the_model_refuses_is_named_as_given(binary: Path, args: list[str], named: str):
    """A rate too slow for the actuator model names `--rate` (not the model's `dt`); an empty
    `--sim-car` is refused, not taken as "no car" (which waited --max-wait for a car)."""
    run = subprocess.run([str(binary), *args], capture_output=True, text=True, timeout=30)
    assert run.returncode == 2, run.stdout + run.stderr
    assert named in run.stderr and "`dt`" not in run.stderr, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1, run.stderr


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--reference", "sine:theta=nan"], "reference.theta"),
        (["--reference", "sine:theta"], "reference"),
        (["--reference", "sine:amp=1"], "amp"),
        (["--reference", "zero:z=1"], "`z`"),
        (["--reference", "custom"], "reference"),
        (["--reference", "sine:period=0"], "reference.period"),
        (["--reference", "step:theta=1e9"], "reference.theta"),
        (["--reference", "sine:z=1000"], "reference.z"),
        (["--road-profile", "/nonexistent/road.csv"], "/nonexistent/road.csv"),
    ],
)
def test_a_bad_reference_or_road_profile_exits_2_naming_it(binary: Path, args: list[str], named: str):
    run = subprocess.run([str(binary), *args, "--duration", "1"], capture_output=True, text=True, timeout=30)
    assert run.returncode == 2, run.stdout + run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and named in run.stderr, run.stderr


def test_an_mpc_horizon_beyond_the_default_preview_extends_the_preview(binary: Path, tmp_path: Path):
    """`--agent mpc:horizon=30` (the example of `--help`) runs: the host previews 30 steps."""
    report = tmp_path / "report.json"
    run = subprocess.run(
        [
            str(binary),
            "--agent",
            "mpc:horizon=30",
            "--sim-car",
            "flat",
            "--duration",
            "0.3",
            "--report",
            str(report),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    rep = json.loads(report.read_text())
    assert rep["active_ticks"] == 30 and rep["fault"] == "NONE", rep


@pytest.mark.parametrize("signame", ["SIGHUP", "SIGUSR1", "SIGTSTP", "SIGXCPU", "SIGRTMIN"])
def test_every_stop_signal_stops_at_a_tick_boundary_with_safe_frames(
    binary: Path, tmp_path: Path, signame: str
):
    """Not only SIGTERM/SIGINT: a hangup (a dropped ssh session), a stray USR1, a Ctrl-Z, a CPU
    limit or a real-time signal ends the session like Ctrl-C (exit 130, ESTOP/INTERRUPTED last),
    where their default action would kill or suspend the loop without SAFE frames."""
    sig = getattr(signal, signame)
    assert sig in _core.deploy_stop_signals()
    report = tmp_path / "report.json"
    dep = subprocess.Popen(
        [str(binary), "--agent", "lqr", "--sim-car", "flat", "--duration", "60", "--report", str(report)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip
    out = signal_after(dep, sig, delay=1.5)
    assert dep.returncode == 130, out
    assert "panicked" not in out
    rep = json.loads(report.read_text())
    assert rep["reason"] == "interrupted (signal)" and rep["active_ticks"] > 0, rep
    assert rep["last_status"] == {"state": "ESTOP", "fault": "INTERRUPTED"}


@pytest.mark.parametrize("stdout", ["/dev/full", "closed pipe"])
def test_an_unwritable_stdout_loses_the_table_not_the_exit_code(binary: Path, tmp_path: Path, stdout: str):
    """The table after the session goes to a full device or a pipe whose reader is gone: the
    session still ends with its own exit code, and no panic."""
    report = tmp_path / "report.json"
    args = [str(binary), "--agent", "lqr", "--sim-car", "flat", "--duration", "0.3", "--report", str(report)]
    code, err = run_with_unwritable_stdout(args, stdout)
    assert code == 0, err
    assert "panicked" not in err
    assert json.loads(report.read_text())["active_ticks"] == 30


def test_no_hub_is_a_fatal_bus_error_exit_1(binary: Path):
    with socket.socket() as s:  # a free port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    run = subprocess.run(
        [str(binary), "--interface", "socketcand", "--bus-arg", f"port={port}"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert run.returncode == 1, run.stderr
    assert run.stderr.strip().splitlines()[-1].startswith("error: ") and "panicked" not in run.stderr


def test_the_binary_arms_by_itself_only_on_socketcand_at_a_loopback_host(binary: Path):
    """`--arm auto` on socketcand: at 127.5.5.5 (loopback) it passes validation and finds no hub
    there (exit 1); at a TEST-NET address, a daemon on another host, it is refused in one line
    naming `--arm` (exit 2). The refused case also has port 0, which the binary refuses before it
    opens any bus, so that even a binary without the arming check connects nowhere."""
    with socket.socket() as s:  # a free port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = [str(binary), "--interface", "socketcand", "--arm", "auto", "--max-wait", "0.2"]
    run = subprocess.run(
        [*args, "--bus-arg", "host=127.5.5.5", "--bus-arg", f"port={port}"], capture_output=True, text=True,
        timeout=30,
    )  # fmt: skip
    assert run.returncode == 1 and "--arm" not in run.stderr, run.stderr
    # Port 0 ends the run in validation (shown at a loopback host first), so the TEST-NET host
    # below is never connected to, whatever the arming rule says.
    run = subprocess.run(
        [str(binary), "--interface", "socketcand", "--bus-arg", "host=127.0.0.1", "--bus-arg", "port=0"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert run.returncode == 2 and "invalid value for `--bus-arg port`: 0" in run.stderr, run.stderr
    remote = ["--bus-arg", "host=203.0.113.7", "--bus-arg", "port=0"]
    run = subprocess.run([*args, *remote], capture_output=True, text=True, timeout=30)
    assert run.returncode == 2, run.stderr
    [line] = run.stderr.strip().splitlines()
    assert line.startswith("error: invalid value for `--arm`: auto on socketcand"), line
    assert "loopback" in line, line


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_the_binarys_process_gets_sigterm_when_taps_deploy_dies():
    """The hook `taps deploy` runs in its child before the exec: the child (here a probe in place
    of the binary) has SIGTERM as its parent-death signal; and a child whose parent is already
    gone when the hook runs exits at once (130) instead of running the binary."""
    from taps_gym.deploy.rust import _die_with_parent

    probe = "import ctypes; s = ctypes.c_int(); ctypes.CDLL(None).prctl(2, ctypes.byref(s), 0, 0, 0); print(s.value)"
    run = subprocess.run(
        [sys.executable, "-c", probe], preexec_fn=_die_with_parent(os.getpid()), capture_output=True, text=True,
        timeout=30,
    )  # fmt: skip
    assert run.stdout.strip() == str(int(signal.SIGTERM)), run.stdout + run.stderr
    orphan = subprocess.run(
        [sys.executable, "-c", "print('ran')"], preexec_fn=_die_with_parent(-1), capture_output=True, text=True,
        timeout=30,
    )  # fmt: skip
    assert orphan.returncode == 130 and "ran" not in orphan.stdout


def test_deploy_command_line():
    cmd = deploy_command(
        "taps-deploy", {"agent": "lqr", "rate": 100.0, "no_arm": True, "log": None}, ["port=1"]
    )
    assert cmd == ["taps-deploy", "--agent", "lqr", "--rate", "100.0", "--no-arm", "--bus-arg", "port=1"]
    assert EXIT_CODES[2] == "bad arguments"


def test_closed_loop_against_sim_car_and_the_last_status_is_the_real_state(binary: Path, tmp_path: Path):
    run = run_closed_loop(
        "socketcand", tmp_path, agent="lqr", reference="step", road="flat", duration=1.5, runtime="rust",
        timeout=60, car_log=False,
    )  # fmt: skip
    d = run.deploy
    assert run.returncodes == (0, 0), run.output
    assert d["exit_code"] == 0 and d["active_ticks"] == 150, d
    assert d["runtime"] == "rust" and d["fault"] == "NONE"
    # A clean end: the last HOST_STATUS reads STANDBY with no fault (not ESTOP/INTERRUPTED).
    assert d["last_status"] == {"state": "STANDBY", "fault": "NONE"}
    assert run.car["commands"] > 100 and run.car["bad_commands"] == 0


@pytest.mark.parametrize(
    ("fault", "code"),
    [
        ("corrupt-crc:BODY_RATES@2.5", "BAD_FRAMES"),
        ("drop:BODY_ACCEL@2.5", "TIMEOUT"),
        ("actuator:2@2.5", "ACTUATOR"),
        ("foreign@2.5", "FOREIGN_SENDER"),
    ],
)
def test_faults_from_the_car_latch_and_exit_3(binary: Path, tmp_path: Path, fault: str, code: str):
    run = run_closed_loop(
        "socketcand", tmp_path, agent="lqr", reference="zero", road="flat", duration=30.0, runtime="rust",
        timeout=60, car_log=False, faults=[fault], fault_exit=0.2,
    )  # fmt: skip
    d = run.deploy
    assert run.returncodes[0] == 3, run.output
    assert d["fault"] == code, d["events"]
    # The car's last view keeps the real state and code.
    assert d["last_status"] == {"state": "FAULT", "fault": code}
    assert "Traceback" not in run.output["deploy"]


def test_sigterm_sends_safe_frames_and_exits_130(binary: Path, tmp_path: Path):
    report = tmp_path / "report.json"
    with SocketcandHub(max_lifetime=90, idle_exit=5) as hub:
        bus = ["--interface", "socketcand", "--channel", "can0", "--bus-arg", "host=127.0.0.1",
               "--bus-arg", f"port={hub.port}"]  # fmt: skip
        car = subprocess.Popen(
            [sys.executable, "-m", "taps_gym.cli", "sim-car", *bus, "--road", "flat", "--idle-exit", "0.5",
             "--max-time", "60", "--report", str(tmp_path / "car.json")],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        dep = subprocess.Popen(
            [str(binary), *bus, "--agent", "lqr", "--reference", "zero", "--duration", "60",
             "--timeout-periods", "10", "--deadline", "0.1", "--report", str(report)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        try:
            time.sleep(4.0)
            dep.send_signal(signal.SIGTERM)
            out, _ = dep.communicate(timeout=20)
        finally:
            if dep.poll() is None:
                dep.kill()
            car.communicate(timeout=20)
    assert dep.returncode == 130, out
    rep = json.loads(report.read_text())
    assert rep["reason"] == "interrupted (signal)" and rep["active_ticks"] > 0, rep
    assert rep["last_status"] == {"state": "ESTOP", "fault": "INTERRUPTED"}
    car_rep = json.loads((tmp_path / "car.json").read_text())
    assert car_rep["bad_commands"] == 0, car_rep


def test_protocol_garbage_on_the_hub_is_counted_not_fatal(binary: Path, tmp_path: Path):
    report = tmp_path / "report.json"
    with SocketcandHub(max_lifetime=60, idle_exit=5, check_ids=False) as hub:
        dep = subprocess.Popen(
            [str(binary), "--interface", "socketcand", "--channel", "can0", "--bus-arg", "host=127.0.0.1",
             "--bus-arg", f"port={hub.port}", "--max-wait", "2.0", "--report", str(report)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        time.sleep(1.0)
        with socket.create_connection(("127.0.0.1", hub.port), timeout=5) as s:
            s.recv(64)
            s.sendall(b"< open can0 >")
            s.recv(64)
            s.sendall(b"< rawmode >")
            s.recv(64)
            time.sleep(0.3)
            for _ in range(5):
                s.sendall(b"< send 1G0 2 01 02 >< send 110 3 01 02 03 >")
            time.sleep(0.5)
        out, _ = dep.communicate(timeout=20)
    assert dep.returncode == 4, out  # no car: not ACTIVE within --max-wait, no crash
    rep = json.loads(report.read_text())
    assert rep["bus_errors"] >= 1, rep
    assert "Traceback" not in out and "panicked" not in out


def test_taps_deploy_runs_the_binary_by_default(binary: Path, tmp_path: Path):
    """`taps deploy` (auto) runs taps-deploy: bad numbers exit 2 with the binary's one-line message."""
    run = subprocess.run(
        [sys.executable, "-m", "taps_gym.cli", "deploy", "--rate", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2 and "invalid value for `--rate`" in run.stderr, run.stdout + run.stderr
    report = tmp_path / "r.json"
    run = subprocess.run(
        [sys.executable, "-m", "taps_gym.cli", "deploy", "--max-wait", "0.3", "--report", str(report)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert run.returncode == 4, run.stdout + run.stderr  # virtual bus, no car: never ACTIVE
    assert json.loads(report.read_text())["runtime"] == "rust"


def test_operator_arming_and_heartbeat_loss_over_the_hub(binary: Path, tmp_path: Path):
    """Explicit arming from an operator panel (the car's `operator` fault kind sends OPERATOR_CMD
    every 50 ms for 4 s, ARM while STANDBY); when the panel falls silent the dead-man heartbeat
    (0.3 s) latches FAULT OPERATOR_TIMEOUT."""
    run = run_closed_loop(
        "socketcand", tmp_path, agent="lqr", reference="zero", road="flat", duration=60.0, runtime="rust",
        timeout=60, car_log=False, faults=["operator=0.05@0-4"], fault_exit=0.2,
        deploy_args=["--arm", "operator", "--operator-timeout", "0.3"],
    )  # fmt: skip
    d = run.deploy
    assert run.returncodes[0] == 3, run.output
    assert d["active_ticks"] > 50, d["events"]
    assert any("operator arm" in e for e in d["events"]), d["events"]
    assert d["fault"] == "OPERATOR_TIMEOUT" and d["last_status"] == {
        "state": "FAULT",
        "fault": "OPERATOR_TIMEOUT",
    }


def test_no_operator_no_arming_on_explicit_arm(binary: Path, tmp_path: Path):
    run = run_closed_loop(
        "socketcand", tmp_path, agent="lqr", reference="zero", road="flat", duration=5.0, runtime="rust",
        timeout=60, car_log=False, deploy_args=["--arm", "operator", "--max-wait", "2.5"],
    )  # fmt: skip
    assert run.returncodes[0] == 4, run.output
    assert run.deploy["active_ticks"] == 0


def test_a_shipped_policy_runs_in_the_binary_as_its_onnx_export(binary: Path, tmp_path: Path):
    """`taps deploy --agent ppo-mpc` on the Rust runtime: the binary runs the policy's ONNX export
    (observation layout and scaling from its metadata). Over CAN its pitch and roll RMS agree with
    the Python host's lockstep loop running the same policy through the registry, and are far below
    the passive car's."""
    from taps_gym.deploy.harness import car_attitude_errors
    from taps_gym.deploy.host import CarConfig, HostConfig, run_lockstep
    from taps_gym.registry import deploy_agent_spec

    spec = deploy_agent_spec("ppo-mpc")
    assert spec.startswith("onnx:") and spec.endswith("policy.onnx")
    assert deploy_agent_spec("lqr") == "lqr"
    duration = 2.0
    run = run_closed_loop(
        "socketcand", tmp_path, agent=spec, reference="zero", road="single-side", duration=duration,
        runtime="rust",
    )  # fmt: skip
    assert run.returncodes[0] == 0 and run.deploy["fault"] == "NONE", run.output
    n = run.deploy["active_ticks"]
    can_rms = np.sqrt(np.mean(car_attitude_errors(run.car_log, n) ** 2, axis=0))
    car = CarConfig(road="single-side")
    rms = {
        a: run_lockstep(HostConfig(agent=a, reference="zero", duration=duration), car).rms_error()[[0, 2, 4]]
        for a in ("ppo-mpc", "passive")
    }
    print(f"CAN (Rust, ONNX) {can_rms}; lockstep ppo-mpc {rms['ppo-mpc']}; passive {rms['passive']}")
    np.testing.assert_allclose(can_rms[1:], rms["ppo-mpc"][1:], rtol=0.15)
    assert (can_rms[1:] < 0.5 * rms["passive"][1:]).all()


def test_the_binary_writes_the_session_log_on_the_shared_schemas(binary: Path, tmp_path: Path):
    """`taps-deploy --log`: every topic of log_schemas.json, one message per tick on the tick
    topics with the schema's required fields, supervised commands that obey the supervisor's
    invariants, the session's transitions as events, and the report naming the file."""
    from taps_gym.deploy.mcaplog import SCHEMAS, TOPICS, read_log
    from taps_gym.deploy.supervisor import Fault, Mode, Output, State, check_outputs

    run = run_closed_loop(
        "socketcand", tmp_path, agent="lqr", reference="zero", road="single-side", duration=1.0,
        runtime="rust", car_log=False,
    )  # fmt: skip
    d = run.deploy
    assert run.returncodes[0] == 0, run.output
    assert d["log"] == str(run.deploy_log) and d["log_messages"] > 0
    data = read_log(run.deploy_log)
    assert not data.truncated, data.error
    assert sum(len(v) for v in data.topics.values()) == d["log_messages"]
    [(_, session)] = data.topics["/session"]
    assert session["kind"] == "deploy" and session["config"]["runtime"] == "rust"
    for topic in (
        "/body/state",
        "/reference",
        "/estimate",
        "/command/agent",
        "/command/supervised",
        "/timing",
    ):
        msgs = [m for _, m in data.topics[topic]]
        assert [m["tick"] for m in msgs] == list(range(d["ticks"])), topic
        required = SCHEMAS[TOPICS[topic]]["required"]
        assert all(all(k in m for k in required) for m in msgs), topic
    sup = [m for _, m in data.topics["/command/supervised"]]
    outs = [
        Output(Mode[m["mode"]], np.array(m["v"]), State[m["state"]], Fault[m["fault"]], m["limited"], 0)
        for m in sup
    ]
    assert check_outputs(outs, 0.3, 20.0 * 0.01) == []
    assert sum(o.state == State.ACTIVE for o in outs) == d["active_ticks"]
    from taps_gym.envs import FullCarEnv

    travel = FullCarEnv(preset="vehicle").car_params()["travel_limit"]
    agent = [m for _, m in data.topics["/command/agent"]]
    np.testing.assert_allclose(
        [m["u"] for m in agent], np.clip([m["action"] for m in agent], -1, 1) * travel, rtol=1e-12
    )
    events = [m["message"] for _, m in data.topics["/supervisor/events"]]
    assert any("INIT->STANDBY" in e for e in events) and any("STANDBY->ACTIVE" in e for e in events)
    stamps = [t for t, _ in data.topics["/timing"]]
    assert stamps == sorted(stamps) and (stamps[-1] - stamps[0]) / 1e9 >= 0.9 * d["ticks"] * 0.01
    # /can/frames: two frames sent per tick, SUSP_CMD then HOST_STATUS; each SUSP_CMD decodes to the
    # speeds the supervised command logged; the car's seven sensor messages were received.
    import can
    from taps_gym.deploy.codec import Codec

    frames = [m for _, m in data.topics["/can/frames"]]
    tx = [m for m in frames if m["dir"] == "tx"]
    assert [m["name"] for m in tx] == ["SUSP_CMD", "HOST_STATUS"] * d["ticks"]
    codec = Codec()
    cmd = [
        codec.decode(
            can.Message(arbitration_id=m["id"], data=bytes.fromhex(m["data"]), is_extended_id=False), 0.0
        )
        for m in tx
        if m["name"] == "SUSP_CMD"
    ]
    assert all(f is not None and f.crc_ok for f in cmd)
    v_frames = np.array([[f.signals[f"V_CMD_{i}"] for i in range(1, 5)] for f in cmd if f is not None])
    np.testing.assert_allclose(v_frames, [m["v"] for m in sup], atol=1e-3)
    rx_names = {m["name"] for m in frames if m["dir"] == "rx"}
    assert {
        "BODY_ATTITUDE",
        "BODY_RATES",
        "BODY_ACCEL",
        *(f"ACT_STATUS_{i}" for i in range(1, 5)),
    } <= rx_names


def test_taps_deploy_runtime_rust_passes_sim_car_to_the_binary(binary: Path, tmp_path: Path):
    """`taps deploy --runtime rust --sim-car flat` runs the binary's in-process car (it used to
    drop `--sim-car` and wait for a car that never came: exit 4); another road is refused by
    the binary in one line (exit 2)."""
    env = {**os.environ, "TAPS_DEPLOY_BIN": str(binary)}
    report = tmp_path / "report.json"
    base = [
        sys.executable,
        "-m",
        "taps_gym.cli",
        "deploy",
        "--agent",
        "lqr",
        "--runtime",
        "rust",
        "--duration",
        "0.3",
    ]
    run = subprocess.run(
        [*base, "--sim-car", "flat", "--report", str(report)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert json.loads(report.read_text())["active_ticks"] == 30
    bad = subprocess.run([*base, "--sim-car", "sine"], capture_output=True, text=True, timeout=120, env=env)
    assert bad.returncode == 2 and "`--sim-car`" in bad.stderr, bad.stdout + bad.stderr
