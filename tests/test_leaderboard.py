"""The leaderboard runner: files, determinism, interruption, names."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from taps_gym import leaderboard as lb
from taps_gym.errors import ConfigError, UnknownNameError
from taps_gym.scenarios import load_suite


@pytest.fixture(scope="module")
def smoke():
    return load_suite("smoke")


@pytest.fixture(scope="module")
def board(smoke, tmp_path_factory):
    out = tmp_path_factory.mktemp("lb")
    return lb.run_leaderboard(smoke, ["passive", "lqr", "mpc:horizon=10"], 2, out, plots=True)


def test_files_are_written_and_parse(board):
    out = board.out
    rows = list(csv.DictReader((out / "leaderboard.csv").open()))
    assert len(rows) == 3 * 3
    assert {r["agent"] for r in rows} == {"passive", "lqr", "mpc:horizon=10"}
    doc = json.loads((out / "leaderboard.json").read_text())
    assert doc["complete"] is True
    assert doc["provenance"]["seeds"] == [0, 1]
    assert "git_commit" in doc["provenance"] and "numpy" in doc["provenance"]["versions"]
    assert [r["agent"] for r in doc["ranking"]][-1] == "passive"
    md = (out / "leaderboard.md").read_text()
    assert "| rank | agent |" in md
    html = (out / "index.html").read_text()
    # one plot per scenario, the regret profile, the probability of improvement and the summary
    assert html.count("data:image/png;base64,") == 3 + 3
    assert len(list((out / "plots").glob("*.png"))) == 3


def test_scores_and_normalization(board):
    for r in board.rows:
        assert r.J_mean == pytest.approx(np.mean(r.J_per_seed))
        if r.agent == "passive":
            assert r.J_norm == pytest.approx(1.0)
    ranking = dict((a, v) for a, v, _ in board.ranking())
    assert ranking["lqr"] < 0.2 and ranking["mpc:horizon=10"] < 0.2
    iso = next(r for r in board.rows if r.agent == "lqr" and r.scenario == "iso-c/zero")
    assert iso.J_std > 0  # the two seeds give different roads
    step = next(r for r in board.rows if r.agent == "lqr" and r.scenario == "flat/step")
    assert step.metrics["heave_final"] == pytest.approx(0.05, rel=0.1)
    assert "roll_overshoot_pct" in step.metrics and "compute_us_p99" in step.metrics


def test_runner_is_deterministic(smoke):
    a = lb.run_leaderboard(smoke, ["passive", "lqr"], [3, 4], None, plots=False)
    b = lb.run_leaderboard(smoke, ["passive", "lqr"], [3, 4], None, plots=False)
    assert [r.J_per_seed for r in a.rows] == [r.J_per_seed for r in b.rows]


def test_interrupt_keeps_finished_scenarios(smoke, tmp_path, monkeypatch):
    real = lb.evaluate
    calls = {"n": 0}

    def flaky(spec, factory, seeds):
        calls["n"] += 1
        if spec.name == "iso-c/zero":
            raise KeyboardInterrupt
        return real(spec, factory, seeds)

    monkeypatch.setattr(lb, "evaluate", flaky)
    with pytest.raises(KeyboardInterrupt):
        lb.run_leaderboard(smoke, ["passive", "lqr"], 1, tmp_path, plots=False)
    rows = list(csv.DictReader((tmp_path / "leaderboard.csv").open()))
    assert {r["scenario"] for r in rows} == {"flat/step", "single-side/zero"}
    assert json.loads((tmp_path / "leaderboard.json").read_text())["complete"] is False
    assert "Partial" in (tmp_path / "leaderboard.md").read_text()


def test_bad_names_list_what_exists():
    with pytest.raises(UnknownNameError, match="passive"):
        lb.resolve_agent("dqn")
    with pytest.raises(ConfigError):
        lb.resolve_agent("missing/model.zip")
    with pytest.raises(UnknownNameError, match="paper"):
        load_suite("nonexistent-suite")
    with pytest.raises(UnknownNameError, match="flat/step"):
        load_suite("smoke")["moon/zero"]


def test_parse_agent_options():
    assert lb.parse_agent("mpc:horizon=50,speed_constraints=true") == (
        "mpc",
        {"horizon": 50, "speed_constraints": True},
    )
    assert lb.parse_agent("lqr:mode=preview") == ("lqr", {"mode": "preview"})
    with pytest.raises(ConfigError):
        lb.parse_agent("mpc:horizon")


def test_agent_lists_keep_each_agents_options_together():
    from taps_gym.registry import split_agents

    assert split_agents(
        "passive, mpc:horizon=50,speed_constraints=false,solver=clarabel,lqr:mode=preview,ppo"
    ) == [
        "passive",
        "mpc:horizon=50,speed_constraints=false,solver=clarabel",
        "lqr:mode=preview",
        "ppo",
    ]
    assert split_agents("mpc,runs/a=1/model.zip,lqr") == ["mpc", "runs/a=1/model.zip", "lqr"]
    assert split_agents("") == []


def test_suite_unknown_key_names_key_and_line(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(
        '[suite]\nname = "x"\n\n[[scenario]]\nname = "flat/step"\n\n[[scenario]]\nname = "sine/zero"\nduraton = 3\n'
    )
    with pytest.raises(ConfigError, match=r"bad.toml:9: unknown key `duraton`"):
        load_suite(p)
    p.write_text('[suite]\nnmae = "x"\n[[scenario]]\nname = "flat/step"\n')
    with pytest.raises(ConfigError, match=r":2: unknown key `nmae`"):
        load_suite(p)


def test_every_builtin_suite_loads():
    for name in ("paper", "smoke", "extended"):
        s = load_suite(name)
        assert len(s) > 0
        for spec in s:
            env = spec.make_vec(1)
            env.close()
    assert len(load_suite("paper")) == 11


def test_the_leaderboard_does_not_import_distributed():
    """The executor breaks the cycle: distributed imports the leaderboard, never the reverse."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(lb))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not any("distributed" in (m or "") for m in imported), imported


class _FakeRay:
    """Just enough of Ray for :class:`RayExecutor`: remote functions run when their result is fetched."""

    def __init__(self):
        self.submitted: list[tuple] = []

    def is_initialized(self):
        return True

    def remote(self, num_cpus):
        fake = self

        def wrap(fn):
            class Task:
                @staticmethod
                def remote(*args):
                    fake.submitted.append(args)
                    return fn, args

            return Task

        return wrap

    def get(self, handle):
        fn, args = handle
        return fn(*args)


def test_ray_executor_submits_everything_first_and_matches_local(smoke, monkeypatch):
    import sys

    from taps_gym import distributed

    fake = _FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    seen = []

    def progress(label, done, total):
        seen.append((len(fake.submitted), done, total))

    remote = lb.run_leaderboard(
        smoke,
        ["lqr"],
        [0, 1],
        None,
        plots=False,
        executor=distributed.RayExecutor("auto"),
        on_progress=progress,
    )
    local = lb.run_leaderboard(smoke, ["lqr"], [0, 1], None, plots=False)
    # Every (scenario, agent) went out, by the suite's registry name, before the first result came back.
    assert sorted(fake.submitted) == sorted(
        ("smoke", s.key, a, [0, 1]) for s in smoke for a in ("passive", "lqr")
    )
    assert seen[0] == (6, 1, 6) and seen[-1] == (6, 6, 6)
    assert [(r.agent, r.scenario, r.J_per_seed, r.metrics["heave_rms"]) for r in remote.rows] == [
        (r.agent, r.scenario, r.J_per_seed, r.metrics["heave_rms"]) for r in local.rows
    ]


def test_a_custom_executor_runs_every_evaluation(smoke):
    class Counting(lb.LocalExecutor):
        def __init__(self):
            self.results = 0

        def result(self, handle):
            self.results += 1
            return super().result(handle)

    ex = Counting()
    board = lb.run_leaderboard(smoke, ["passive"], [0], None, plots=False, executor=ex)
    assert ex.results == len(smoke) == len(board.rows)
