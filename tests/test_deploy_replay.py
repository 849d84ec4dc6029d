"""``taps replay`` on deploy sessions and on ``taps record`` sim episodes (one MCAP schema for both)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from taps_gym.deploy.harness import run_closed_loop
from taps_gym.deploy.mcaplog import read_log
from taps_gym.deploy.record import record_suite
from taps_gym.deploy.replay import replay
from taps_gym.errors import ConfigError


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    run = run_closed_loop(
        "virtual", tmp_path_factory.mktemp("replay"), agent="lqr", duration=1.0, car_log=False
    )
    assert run.deploy["exit_code"] == 0, run.deploy
    return run.deploy_log


def test_replay_of_a_nominal_log_with_its_own_agent_reproduces_it(session):
    rep = replay(session, "lqr")
    assert rep.kind == "deploy" and rep.logged_agent == "lqr"
    assert rep.violations == 0, rep.to_dict()
    assert rep.active_replay == rep.active_logged == 100 and rep.state_mismatches == 0
    assert rep.u_diff_max < 1e-9 and rep.v_diff_max < 1e-9
    assert rep.limited_replay == rep.limited_logged


@pytest.mark.parametrize("agent", ["mpc", "passive", "mpc:horizon=10"])
def test_replay_with_another_agent_reports_what_it_would_have_commanded(session, agent):
    rep = replay(session, agent)
    assert rep.violations == 0, rep.to_dict()
    assert rep.ticks > 100 and rep.active_replay == rep.active_logged
    assert rep.u_diff_max > 1e-6  # a different controller commands differently
    print(
        f"\n{agent}: u diff RMS {rep.u_diff_rms:.3g} m, v diff max {rep.v_diff_max:.3g} m/s, limited {rep.limited_replay}"
    )


def test_record_writes_sim_episodes_in_the_same_schema_and_replays(tmp_path):
    path = tmp_path / "episodes.mcap"
    s = record_suite("mpc", "smoke", path, seeds=1)
    assert s.episodes == 3 and s.steps == 600
    data = read_log(path)
    assert data.session["kind"] == "sim" and not data.truncated
    for topic in (
        "/body/state",
        "/reference",
        "/estimate",
        "/command/agent",
        "/command/supervised",
        "/attitude",
    ):
        assert len(data[topic]) == 600, topic
    assert {"x", "y", "sensors"} <= set(data["/body/state"][0][1])
    same = replay(path, "mpc")
    assert same.kind == "sim" and same.episodes == 3 and same.violations == 0, same.to_dict()
    assert same.u_diff_max < 1e-6
    est = replay(path, "mpc", sim_input="estimator")
    assert est.violations == 0 and est.u_diff_max > same.u_diff_max
    with pytest.raises(ConfigError):
        replay(path, "mpc", sim_input="bogus")


def test_cli_record_and_replay(tmp_path, session):
    out = tmp_path / "ep.mcap"
    r = subprocess.run(
        [sys.executable, "-m", "taps_gym.cli", "record", "lqr", "--suite", "smoke", "--record", str(out), "--seeds", "1"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert "3 episodes" in r.stdout
    for log in (out, session):
        r = subprocess.run(
            [sys.executable, "-m", "taps_gym.cli", "replay", str(log), "--agent", "lqr", "--json", str(tmp_path / "r.json")],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert r.returncode == 0, r.stdout + r.stderr
        assert "violations" in r.stdout
    r = subprocess.run(
        [sys.executable, "-m", "taps_gym.cli", "replay", str(tmp_path / "nope.mcap")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
