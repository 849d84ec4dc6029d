"""The clairvoyant bound J*: the env's own episode, an independent dense QP, every agent above it,
its cache, and the leaderboard's regret, provenance and merge built on it."""

from __future__ import annotations

import dataclasses
import json
import shutil

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp
from conftest import foh_gamma1, numpy_model, write_profile, zoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from taps_gym import bound as bd
from taps_gym import leaderboard as lb
from taps_gym.errors import ConfigError
from taps_gym.provenance import suite_hash
from taps_gym.registry import data_dir, resolve_agent
from taps_gym.scenarios import ScenarioSpec, load_suite

UP, UPD, NU = 14, 18, 4


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    """Each test computes its own bounds (no cache shared with other tests or the user)."""
    monkeypatch.setenv("TAPS_CACHE_DIR", str(tmp_path / "cache"))


def _spec(name: str, duration: float, **kw) -> ScenarioSpec:
    return ScenarioSpec(name=name, duration=duration, fit_window=(0.0, duration), **kw)


def dense_bound(signals: dict, dt: float, q: np.ndarray, r: np.ndarray) -> float:
    """J* as one dense QP in U = [u(0); ...; u(T-1)] on the NumPy model (conftest, from the
    equations, discretized with scipy's expm), solved by clarabel's Python build: shares no code
    with the Rust bound but the episode's signals."""
    p = signals["params"]
    A, B, D, C = numpy_model(p)
    Ad, Bd, Dd = zoh(A, B, D, dt)
    g1 = foh_gamma1(A, D, dt)
    Dk, Dk1 = Dd - g1, g1
    road, ref, x0 = signals["road"], signals["reference"], signals["x0"]
    T, nx = ref.shape[0], A.shape[0]
    # States x(1..T) = Phi U + free.
    free = np.zeros((T, nx))
    x = x0.copy()
    for k in range(T):
        x = Ad @ x + Dk @ road[k] + Dk1 @ road[k + 1]
        free[k] = x
    Phi = np.zeros((T * nx, T * NU))
    col = Bd.copy()
    for lag in range(T):  # x(k+1) gets Ad^lag Bd u(k - lag)
        for k in range(lag, T):
            Phi[k * nx : (k + 1) * nx, (k - lag) * NU : (k - lag + 1) * NU] = col
        col = Ad @ col
    Cbar = np.kron(np.eye(T), C)
    G = Cbar @ Phi
    e0 = ref.reshape(-1) - Cbar @ free.reshape(-1)
    Qbar = np.tile(q, T)
    Rbar = np.tile(r, T)
    P = 2 * (G.T @ (Qbar[:, None] * G) + np.diag(Rbar))
    qv = -2 * G.T @ (Qbar * e0)
    const = float(e0 @ (Qbar * e0))
    travel = p["travel_limit"]
    rows, rhs = [np.eye(T * NU), -np.eye(T * NU)], [np.full(T * NU, travel)] * 2

    def pick(idx: int) -> tuple[np.ndarray, np.ndarray]:
        sel = np.arange(T) * nx + idx
        return Phi[sel], free.reshape(-1)[sel]

    speed = p.get("speed_limit")
    for j in range(NU):
        pos, pos0 = pick(UP + j)
        rows += [pos, -pos]
        rhs += [travel - pos0, travel + pos0]
        if speed is not None and np.isfinite(speed):
            vel, vel0 = pick(UPD + j)
            rows += [vel, -vel]
            rhs += [speed - vel0, speed + vel0]
            prev = np.vstack([np.zeros((1, T * NU)), pos[:-1]])
            prev0 = np.concatenate([[x0[UP + j]], pos0[:-1]])
            mv, mv0 = pos - prev, pos0 - prev0
            rows += [mv, -mv]
            rhs += [speed * dt - mv0, speed * dt + mv0]
    Aineq = np.vstack(rows)
    b = np.concatenate(rhs)
    settings_ = clarabel.DefaultSettings()
    settings_.verbose = False
    settings_.tol_gap_abs = settings_.tol_gap_rel = settings_.tol_feas = 1e-11
    solver = clarabel.DefaultSolver(
        sp.csc_matrix(np.triu(P)), qv, sp.csc_matrix(Aineq), b, [clarabel.NonnegativeConeT(b.size)], settings_
    )
    sol = solver.solve()
    assert str(sol.status) == "Solved", sol.status
    u = np.asarray(sol.x)
    return float(0.5 * u @ P @ u + qv @ u + const)


def _weights(spec: ScenarioSpec) -> tuple[np.ndarray, np.ndarray]:
    env = spec.make_vec(num_envs=1)
    q, r = np.diag(env.Q).copy(), np.diag(env.R).copy()
    env.close()
    return q, r


CASES = [
    ("flat/step", "default"),
    ("sine/step", "default"),  # the box binds
    ("sine/sine", "default"),
    ("single-side/sine", "default"),
    ("iso-c/step", "default"),
    ("bump/zero", "default"),
    ("pothole/step", "default"),
    ("single-side/sine", "vehicle"),  # the speed limit binds
    ("sine/step", "vehicle"),
]


@pytest.mark.parametrize(("name", "preset"), CASES)
def test_the_bound_is_the_dense_qp_optimum_on_every_road_kind(name, preset):
    spec = _spec(name, 1.5, preset=preset)
    got = bd.clairvoyant_bound(spec, [3], signals=True)
    want = dense_bound(got.signals[0], spec.dt, *_weights(spec))
    assert got.j_star[0] == pytest.approx(want, rel=1e-6), (got.method, got.j_star[0], want)
    assert got.lower[0] <= got.j_star[0] * (1 + 1e-12)
    assert got.max_violation[0] < 1e-7


def test_the_bound_is_the_dense_qp_optimum_on_a_measured_profile(tmp_path):
    x = np.arange(0.0, 40.0, 0.05)
    rows = np.column_stack([x, 0.04 * np.sin(2.1 * x) + 0.01 * np.sin(7.3 * x), 0.03 * np.cos(1.7 * x)])
    path = write_profile(tmp_path / "profile.csv", rows)
    spec = _spec("profile/step", 1.5, road_options={"path": str(path)})
    got = bd.clairvoyant_bound(spec, [0], signals=True)
    want = dense_bound(got.signals[0], spec.dt, *_weights(spec))
    assert got.j_star[0] == pytest.approx(want, rel=1e-6), (got.method, got.j_star[0], want)


def test_the_episode_the_bound_reads_is_the_envs_own():
    spec = _spec("iso-c/sine", 1.0, preset="vehicle")
    got = bd.clairvoyant_bound(spec, [7], signals=True).signals[0]
    env = spec.make_vec(num_envs=1)
    env.reset(seed=[7])
    assert np.array_equal(env._sim.state(0), got["x0"])
    steps = env.max_episode_steps
    assert got["road"].shape == (steps + 1, 4) and got["reference"].shape == (steps, 6)
    for k in range(steps):
        _, _, _, _, info = env.step(np.zeros((1, 4), dtype=np.float32))
        assert np.array_equal(info["road"][0], got["road"][k + 1]), k
        assert np.array_equal(info["reference"][0], got["reference"][k]), k
    env.close()


def test_the_plan_costs_j_star_on_the_env():
    spec = _spec("sine/step", 2.0)
    b = bd.clairvoyant_bound(spec, [0], plans=True)
    assert b.method == ["structured"]
    env = spec.make_vec(num_envs=1)
    env.reset(seed=[0])
    travel = env.params["travel_limit"]
    cost = 0.0
    for u in b.plans[0]:
        _, reward, _, _, _ = env.step((u / travel).astype(np.float32)[None, :])
        cost -= float(reward[0])
    env.close()
    # The env runs the plan in float32 actions: within 1e-5 of J*, and never far below it.
    assert cost == pytest.approx(b.j_star[0], rel=1e-5)


def _runs(spec: ScenarioSpec, agents: list[str], seeds: list[int]) -> dict[str, lb.Row]:
    return {a: lb.evaluate(spec, resolve_agent(a), seeds)[0] for a in agents}


SUITE_CASES = [
    ("paper", "sine/step", {}),
    ("paper", "iso-c/step", {}),
    ("extended", "iso-b/zero", {}),
    ("extended", "bump/zero", {}),
    # The robustness track's randomized cars on the linear plant, where J* is exact for each car.
    ("robustness", "single-side/sine", {"plant": "linear", "plant_options": {}}),
    ("robustness", "iso-c/step", {"plant": "linear", "plant_options": {}}),
]


@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), case=st.sampled_from(SUITE_CASES))
def test_every_agent_costs_at_least_the_bound(seed, case):
    suite, name, change = case
    base = next(s for s in load_suite(suite) if s.name == name)
    if change.get("plant") == "linear":  # the linear plant has no dead time to draw
        change = {**change, "randomize": {k: v for k, v in base.randomize.items() if k != "actuator_delay"}}
    spec = dataclasses.replace(base, duration=2.0, fit_window=(0.0, 2.0), **change)
    b = bd.clairvoyant_bound(spec, [seed])
    for agent, row in _runs(spec, ["passive", "lqr", "mpc"], [seed]).items():
        assert row.J_per_seed[0] >= b.j_star[0] * (1 - bd.BOUND_RTOL), (agent, name, seed)
        lb.attach_bound(row, b)  # raises BoundViolation where J* bounds the run


def test_longer_mpc_horizons_approach_the_bound():
    from taps_gym.agents import MPC
    from taps_gym.rollout import rollout

    spec = _spec("single-side/step", 3.0)
    j_star = bd.clairvoyant_bound(spec, [0]).j_star[0]
    regrets = []
    for n in (5, 20, 60):
        env = spec.make_vec(num_envs=1, preview_steps=n)
        mpc = MPC.from_env(env, horizon=n)
        env.close()
        regrets.append(rollout(spec, mpc, [0], preview_steps=n).cost[0] / j_star)
    assert all(r >= 1 - 1e-9 for r in regrets)
    assert regrets[0] > regrets[1] > regrets[2]
    assert regrets[2] < 1.001


def test_a_cost_below_the_bound_fails_naming_agent_scenario_and_seed():
    b = bd.clairvoyant_bound(_spec("flat/step", 1.0), [4, 5])
    costs = np.array([b.j_star[0] * (1 - 1e-3), b.j_star[1]])
    with pytest.raises(bd.BoundViolation, match=r"agent 'x' on scenario 'flat/step', seed 4"):
        bd.check_against_bound("x", "flat/step", [4, 5], costs, b, np.array([True, True]))
    # A run J* does not bound (saturated, or the nonlinear plant) is not checked.
    bd.check_against_bound("x", "flat/step", [4, 5], costs, b, np.array([False, True]))


def test_bounds_are_cached_per_scenario_hash(tmp_path, monkeypatch):
    spec = _spec("sine/step", 1.0)
    first = bd.cached_bounds(spec, [0, 1], "h1")
    monkeypatch.setattr(bd, "clairvoyant_bound", lambda *a, **k: pytest.fail("recomputed a cached bound"))
    again = bd.cached_bounds(spec, [1, 0], "h1")
    assert list(again.j_star) == [first.j_star[1], first.j_star[0]]
    # Another hash is another scenario; a corrupt cache file is recomputed, not trusted.
    monkeypatch.undo()
    monkeypatch.setenv("TAPS_CACHE_DIR", str(tmp_path / "cache"))
    path = next((tmp_path / "cache" / "bounds").glob("h1-*.json"))
    path.write_text("{not json")
    assert list(bd.cached_bounds(spec, [0, 1], "h1").j_star) == list(first.j_star)


def test_bad_seeds_and_threads_are_named():
    with pytest.raises(ConfigError, match="seed"):
        bd.clairvoyant_bound(_spec("flat/step", 1.0), [-1])
    with pytest.raises(ConfigError, match="`threads`: 0"):
        bd.clairvoyant_bound(_spec("flat/step", 1.0), [0], threads=0)
    one = bd.clairvoyant_bound(_spec("sine/step", 1.0), [0, 1], threads=1)
    assert list(one.j_star) == list(bd.clairvoyant_bound(_spec("sine/step", 1.0), [0, 1]).j_star)


# --------------------------------------------------------------------------- the leaderboard on the bound


def _suite(duration: float = 1.0):
    s = load_suite("smoke")
    scen = tuple(
        dataclasses.replace(x, duration=duration, fit_window=(0.0, duration)) for x in s.scenarios[:2]
    )
    return dataclasses.replace(s, scenarios=scen)


def test_the_first_table_ranks_by_regret_with_intervals_and_bands(tmp_path):
    board = lb.run_leaderboard(_suite(), ["passive", "lqr", "mpc"], 3, tmp_path, plots=False)
    summaries = {s.agent: s for s in board.summaries()}
    for s in summaries.values():
        assert s.regret is not None and s.regret.lo <= s.regret.point <= s.regret.hi
        assert s.regret.lo >= 1 - bd.BOUND_RTOL
    assert summaries["mpc"].band == (1, 1) and summaries["passive"].band[0] == 3
    md = (tmp_path / "leaderboard.md").read_text()
    first = md.split("## ")[0]
    assert "J/J\\* (geometric mean)" in first and "mean J / J_passive" in first
    # Deterministic roads: no spread is printed as an interval.
    assert "(no spread)" in first
    doc = json.loads((tmp_path / "leaderboard.json").read_text())
    assert doc["provenance"]["suite_hash"] == suite_hash(board.suite)
    assert set(doc["bounds"]) == {s.key for s in board.suite}
    assert doc["ranking"][0]["agent"] == "mpc" and doc["ranking"][0]["regret_geomean"]["point"] >= 1
    assert doc["probability_of_improvement"]["agents"] == ["passive", "lqr", "mpc"]


def test_the_suite_hash_changes_with_any_scenario_option():
    a, b = _suite(1.0), _suite(1.5)
    assert suite_hash(a) == suite_hash(_suite(1.0)) and suite_hash(a) != suite_hash(b)
    renamed = dataclasses.replace(a, name="other", path=None)
    assert suite_hash(renamed) == suite_hash(a)  # the scenarios, not the file, define a suite


def test_merge_combines_runs_of_the_same_suite_and_refuses_others(tmp_path):
    lb.run_leaderboard(_suite(), ["passive", "lqr"], 2, tmp_path / "a", plots=False)
    lb.run_leaderboard(_suite(), ["passive", "mpc"], 2, tmp_path / "b", plots=False)
    merged = lb.merge_results([tmp_path / "a", tmp_path / "b" / "leaderboard.json"], tmp_path / "m")
    assert merged.agents == ["passive", "lqr", "mpc"]
    assert {s.agent for s in merged.summaries()} == {"passive", "lqr", "mpc"}
    assert "mpc" in (tmp_path / "m" / "leaderboard.md").read_text()
    lb.run_leaderboard(_suite(1.5), ["passive", "mpc"], 2, tmp_path / "c", plots=False)
    with pytest.raises(
        ConfigError, match=r"different suites.*duration 1\.5 against 1\.0|duration 1\.0 against 1\.5"
    ):
        lb.merge_results([tmp_path / "a", tmp_path / "c"], tmp_path / "m2")
    lb.run_leaderboard(_suite(), ["passive", "mpc"], [5, 6], tmp_path / "d", plots=False)
    with pytest.raises(ConfigError, match="different seeds"):
        lb.merge_results([tmp_path / "a", tmp_path / "d"], tmp_path / "m3")
    with pytest.raises(ConfigError, match="agent 'lqr' is in both"):
        lb.merge_results([tmp_path / "a", tmp_path / "a"], tmp_path / "m4")
    (tmp_path / "junk.json").write_text("[1, 2]")
    with pytest.raises(ConfigError, match="not a leaderboard result"):
        lb.merge_results([tmp_path / "a", tmp_path / "junk.json"], tmp_path / "m5")


def test_an_external_onnx_policy_with_a_manifest_says_where_it_came_from(tmp_path):
    src = data_dir("policies", "ppo", "policy.onnx")
    if not src.is_file():
        pytest.skip("no shipped ONNX policy")
    onnx = tmp_path / "theirs.onnx"
    shutil.copy(src, onnx)
    (tmp_path / "theirs.json").write_text(
        json.dumps({"name": "their-ppo", "suites": ["paper", "smoke"], "source": "lab X, run 17"})
    )
    board = lb.run_leaderboard(_suite(), [f"onnx:{onnx}"], 1, tmp_path / "out", plots=False)
    origin = board.origins[f"onnx:{onnx}"]
    assert origin["source"] == "ONNX file" and origin["manifest"]["source"] == "lab X, run 17"
    assert origin["files"]["onnx"]["name"] == "theirs.onnx" and len(origin["files"]["onnx"]["sha256"]) == 64
    md = (tmp_path / "out" / "leaderboard.md").read_text()
    assert "## Agents" in md and origin["files"]["onnx"]["sha256"][:12] in md
    assert str(tmp_path) not in (tmp_path / "out" / "leaderboard.json").read_text().replace(
        f"onnx:{onnx}", ""
    )
    (tmp_path / "theirs.json").write_text(json.dumps({"name": "x", "observation": {"preview_steps": 3}}))
    with pytest.raises(ConfigError, match=r"observation\.preview_steps"):
        resolve_agent(f"onnx:{onnx}")
    (tmp_path / "theirs.json").write_text(json.dumps({"nam": "x"}))
    with pytest.raises(ConfigError, match="unknown key"):
        resolve_agent(f"onnx:{onnx}")
