"""``taps sim-car --randomize`` (a drawn car, seeded like an env's), the ``jitter`` fault, and
``taps eval --record`` (the evaluated episodes as MCAP, through ``taps record``'s recorder)."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import numpy as np
import pytest
from taps_gym.deploy.codec import SENSOR_MESSAGES
from taps_gym.deploy.harness import run_closed_loop
from taps_gym.deploy.mcaplog import read_log
from taps_gym.deploy.simcar import SimCar, SimCarConfig, parse_fault
from taps_gym.deploy.supervisor import Fault, Mode, Output, State, check_outputs
from taps_gym.scenarios import load_suite
from typer.testing import CliRunner

ROBUST = load_suite("robustness").scenarios[0]


def _car(seed: int = 0, **kw) -> SimCar:
    """A sim-car with the robustness track's randomization (``kw`` overrides), its bus closed."""
    suite = {"randomize": ROBUST.randomize, "plant": ROBUST.plant, "plant_options": ROBUST.plant_options}
    car = SimCar(
        SimCarConfig(
            channel=f"extras-{uuid.uuid4().hex[:6]}", seed=seed, preset=ROBUST.preset, **{**suite, **kw}
        )
    )
    car.bus.shutdown()
    return car


# --------------------------------------------------------------------------- --randomize


def test_randomized_car_draws_its_parameters_from_the_seed_like_an_env():
    from taps_gym import FullCarEnv

    a, b, c = _car(3), _car(3), _car(4)
    nominal = a.model.params
    drawn = a.report.car_params
    assert drawn == b.report.car_params, "the draw is reproducible per seed"
    assert drawn != c.report.car_params, "another seed draws another car"
    for name in ("m_b", "k_s", "c_s", "omega_c", "speed_limit"):
        assert drawn[name] != nominal[name], name
    lo, hi = ROBUST.randomize["m_b"][1:]
    assert lo <= drawn["m_b"] <= hi
    # The same car an env of the suite's scenario draws for that seed.
    env = FullCarEnv(
        "single-side/zero", duration=0.1, randomize=ROBUST.randomize, plant=ROBUST.plant,
        plant_options=ROBUST.plant_options, preset=ROBUST.preset,
    )  # fmt: skip
    env.reset(seed=3)
    assert env._sim.car_params(0) == drawn
    # The accelerometers measure the drawn car; a car without randomization reports the nominal one.
    assert not np.allclose(a.model.cs, _car(3, randomize=None).model.cs)
    assert _car(3, randomize=None).report.car_params == nominal


def test_sim_car_cli_randomize_records_the_draw(tmp_path):
    from taps_gym.cli import app

    report, log = tmp_path / "car.json", tmp_path / "car.mcap"
    args = ["sim-car", "--channel", f"extras-{uuid.uuid4().hex[:6]}", "--max-time", "0.05", "--seed", "3"]
    res = CliRunner().invoke(
        app, [*args, "--randomize", "robustness", "--report", str(report), "--log", str(log)]
    )
    assert res.exit_code == 0, res.output
    rep = json.loads(report.read_text())
    assert rep["car_params"] == _car(3).report.car_params
    (_, session), *_ = read_log(log)["/session"]
    cfg = session["config"]
    assert cfg["car_params"] == rep["car_params"] and cfg["plant"] == "nonlinear"
    assert cfg["randomize"]["m_b"] == ["uniform", 130.0, 190.0]
    bad = CliRunner().invoke(app, [*args, "--randomize", "no-such-suite"])
    assert bad.exit_code == 2 and "unknown suite" in bad.output


# --------------------------------------------------------------------------- jitter


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class _RecordingBus:
    def __init__(self, clock: _Clock) -> None:
        self.clock, self.sent = clock, []

    def send(self, msg, timeout=None) -> None:
        self.sent.append((self.clock(), msg))

    def recv(self, timeout=None):
        return None

    def shutdown(self) -> None:
        pass


def _jittered_sends(seed: int, spread: float = 0.004) -> list[tuple[float, str, int]]:
    """Two periods of sensor frames through the jitter: (send time, message, counter) each."""
    clock = _Clock()
    bus = _RecordingBus(clock)
    car = SimCar(SimCarConfig(seed=seed, faults=[parse_fault(f"jitter={spread}")]), bus=bus, clock=clock)  # type: ignore[arg-type]
    codec = car.model.codec
    for tick in range(2):
        clock.t = tick * 0.001  # the second batch comes out while the first is still held back
        car._dispatch(car._publish(tick, 0.0), 0.0)
    assert len(car._held) + len(bus.sent) == 2 * len(SENSOR_MESSAGES)
    due = sorted(d for d, _, _ in car._held)
    for t in due:  # the car's wait between periods sends each frame when it comes due
        clock.t = t
        car._release(t)
    assert not car._held and car.report.jittered == 2 * len(SENSOR_MESSAGES)
    out = []
    for t, msg in bus.sent:
        frame = codec.decode(msg, t)
        out.append((t, frame.name, frame.counter))
    return out


def test_jitter_holds_each_frame_back_by_a_seeded_uniform_delay():
    sends = _jittered_sends(seed=7)
    first = {n: t for t, n, _ in reversed(sends)}  # each message's first frame, sent at ≥ 0
    delays = np.array(list(first.values()))
    assert np.all((delays >= 0.0) & (delays <= 0.004)) and np.ptp(delays) > 0.0005
    # A message's frames keep their order (the counters of each message increase).
    for name in SENSOR_MESSAGES:
        counters = [c for _, n, c in sends if n == name]
        assert len(counters) == 2 and counters[1] == (counters[0] + 1) % 16, (name, counters)
    # Reproducible per seed, and another seed draws other delays.
    assert _jittered_sends(seed=7) == sends
    assert [t for t, *_ in _jittered_sends(seed=8)] != [t for t, *_ in sends]


def test_jitter_parsing():
    assert parse_fault("jitter=0.004") == parse_fault("jitter=0.004@0")
    assert parse_fault("jitter:BODY_RATES=0.002@1-2").target == "BODY_RATES"
    for bad, match in [("jitter", "needs =VALUE"), ("jitter:FOO=0.1", "target"), ("jitter=2", "0..1 s")]:
        with pytest.raises(Exception, match=match):
            parse_fault(bad)


def _outputs(log: Path) -> list[Output]:
    return [
        Output(Mode[m["mode"]], np.array(m["v"], dtype=float), State[m["state"]], Fault.NONE, m["limited"], 0)
        for _, m in read_log(log)["/command/supervised"]
    ]


def test_closed_loop_with_jitter_stays_valid_and_frames_spread_out(tmp_path):
    run = run_closed_loop("virtual", tmp_path, duration=1.0, faults=["jitter=0.004"], car_log=False)
    d = run.deploy
    assert d["exit_code"] == 0 and d["fault"] == "NONE", d["events"]
    assert d["active_ticks"] == 100 and run.car["jittered"] > 0
    assert check_outputs(_outputs(run.deploy_log), 0.3, 20.0 * 0.01) == []
    # The n-th frames of the seven sensor messages left the car in one period; jittered, they
    # reach the host spread over the jitter window (the range of 7 uniform draws on [0, 4 ms]).
    times: dict[str, list[float]] = {n: [] for n in SENSOR_MESSAGES}
    for _, m in read_log(run.deploy_log)["/can/frames"]:
        if m["dir"] == "rx" and m["name"] in times:
            times[m["name"]].append(m["bus_time"])
    n = min(len(v) for v in times.values())
    assert n >= 100
    spread = np.ptp(np.array([v[:n] for v in times.values()]), axis=0)
    print(
        f"\nper-period arrival spread: median {np.median(spread) * 1e3:.2f} ms, max {spread.max() * 1e3:.2f} ms"
    )
    assert np.median(spread) > 0.0015


# --------------------------------------------------------------------------- eval --record


def test_eval_record_writes_the_evaluated_episodes_as_mcap(tmp_path):
    from mcap.reader import make_reader
    from taps_gym.cli import app

    out, js = tmp_path / "ep.mcap", tmp_path / "eval.json"
    res = CliRunner().invoke(
        app, ["eval", "mpc", "--suite", "smoke", "--seeds", "1", "--record", str(out), "--json", str(js)]
    )
    assert res.exit_code == 0, res.output
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        counts = {summary.channels[i].topic: c for i, c in summary.statistics.channel_message_counts.items()}
        body = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/body/state"])]
    assert counts["/body/state"] == len(body) == 3 * 200  # three 2-s scenarios, one seed
    assert {b["episode"] for b in body} == {0, 1, 2} and len(body[0]["sensors"]) == 17
    session = read_log(out)["/session"][0][1]
    assert session["kind"] == "sim" and session["config"]["agent"] == "mpc"
    # The recorded episodes are the evaluated ones: the same cost J per scenario.
    results = json.loads(js.read_text())["results"]
    line = " ".join(res.output.split())
    for name, row in results.items():
        assert f"{name}: J={row['mpc']:.4g}" in line, (name, row)
    bad = CliRunner().invoke(
        app, ["eval", "mpc", "--suite", "smoke", "--record", str(tmp_path / "no" / "x.mcap")]
    )
    assert bad.exit_code == 2 and "does not exist" in " ".join(bad.output.split())
