"""taps_gym.paper: the paper's values are data, the cases run, the tables line up and the claims hold."""

from __future__ import annotations

import math

import numpy as np
import pytest
from taps_gym import leaderboard, metrics, paper
from taps_gym.cli import app
from typer.testing import CliRunner

CASES = ["flat/step", "sine/sine", "single-side/zero"]


@pytest.fixture(scope="module")
def results() -> dict[str, paper.CaseResult]:
    return paper.run_cases(seeds=1, scenarios=CASES)


def test_paper_values_are_data() -> None:
    for t in paper.PAPER_TABLES.values():
        assert t.scenario in paper.FIGURES
        assert t.figure == paper.FIGURES[t.scenario]
        for agent, signals in t.values.items():
            assert agent in paper.AGENTS
            for signal, cells in signals.items():
                assert signal in paper.SIGNALS
                assert set(cells) == set(t.metrics)
                assert all(v is None or math.isfinite(v) for v in cells.values())
    # Derived cells: Table 6's φ − φ_passive is the difference of the two published phases.
    t6 = paper.PAPER_TABLES["table6"].values
    for agent in ("lqr", "mpc"):
        for signal in paper.SIGNALS:
            want = t6[agent][signal]["phase"] - t6["passive"][signal]["phase"]
            assert paper.paper_value("table6", agent, signal, "dphase") == pytest.approx(want, abs=1e-15)
    assert paper.paper_value("table6", "passive", "heave", "dphase") == 0.0
    # Table 2's numbers and Table 4's fit cells are not in the paper's text; quoting one is an error.
    assert all(
        c is None for cells in paper.PAPER_TABLES["table2"].values["lqr"].values() for c in cells.values()
    )
    with pytest.raises(KeyError, match="table4 gives no A"):
        paper.paper_cell("table4", "lqr", "heave", "A")


def test_prose_reads_the_data_table(results, monkeypatch) -> None:
    """Change a published cell and the report's prose follows: no number is retyped there."""
    t7 = paper.PAPER_TABLES["table7"].values
    monkeypatch.setitem(t7["lqr"]["heave"], "offset_reduction", 12.5)
    monkeypatch.setitem(t7["mpc"]["roll"], "reduction", 11.25)
    statements = {s.paper for s in paper.paper_statements(results)}
    assert any("reduces it by 12.5% heave" in s for s in statements), statements
    comps = paper.compare(results)
    md = paper.render_markdown(results, comps, paper.check_claims(results), [], ablation=None)
    assert "leaves 88% and" in md  # 100 − 12.5, rounded
    assert "close to the paper's 11.25% and" in md
    monkeypatch.setitem(paper.PAPER_TABLE11["lqr"], "lateral_acc", (0.5 * 1.3573, 0.1478))
    rows = [paper.Table11Row("sine/zero", a, 1.0, 1.0, 1.0, 1.0) for a in paper.AGENTS]
    assert "the paper's 24–50 % peak reductions" in paper.table11_markdown(rows)


def _overshoot_and_settling(t, y, target, t_step, band=0.02):
    """An independent step analysis: the samples after the step, by a plain loop."""
    peak_excess, last_out = 0.0, None
    for tk, yk in zip(t, y, strict=True):
        if tk < t_step:
            continue
        peak_excess = max(peak_excess, (yk - target) * np.sign(target))
        if abs(yk - target) > band * abs(target):
            last_out = tk
    after = t[t >= t_step]
    settle = 0.0 if last_out is None else after[np.searchsorted(after, last_out) + 1] - t_step
    return 100 * peak_excess / abs(target), settle


def test_run_cases_metrics(results: dict[str, paper.CaseResult]) -> None:
    assert list(results) == CASES
    step = results["flat/step"]
    assert set(step.runs) == {"lqr", "mpc"}  # no passive car in the stationary cases
    assert step.runs["lqr"].y.shape == (1500, 1, 6)
    for agent in ("lqr", "mpc"):
        run = step.runs[agent]
        for signal, (_, col, _) in paper.SIGNALS.items():
            m = step.metrics[agent][signal]
            y, ref = run.y[:, 0, col], run.reference[:, 0, col]
            target = ref[-1]
            t_step = run.t[np.flatnonzero(ref)[0]]
            overshoot, settling = _overshoot_and_settling(run.t, y, target, t_step)
            assert m["overshoot"] == pytest.approx(overshoot, rel=1e-12, abs=1e-12)
            assert m["settling"] == pytest.approx(settling, rel=1e-12)
            n_after = int((run.t >= t_step).sum())  # the window after the step: 1–15 s
            assert m["final"] == pytest.approx(y[-(n_after // 10) :].mean(), rel=1e-12)
    side = results["single-side/zero"]
    assert set(side.runs) == set(paper.AGENTS)
    # In the window the linear plant is in its periodic steady state: a sinusoid whose amplitude
    # and mean are half the peak-to-peak and the mid-range, independently of the least-squares fit.
    omega = 2 * math.pi * 1.0 / 0.75  # the suite's car drives 1 m/s over the default 0.75 m wavelength
    for agent in paper.AGENTS:
        run = side.runs[agent]
        win = (run.t >= 5.0) & (run.t <= 15.0)
        for signal, (_, col, _) in paper.SIGNALS.items():
            y = run.y[win, 0, col]
            m = side.metrics[agent][signal]
            assert m["omega"] == pytest.approx(omega, rel=1e-12)
            assert m["A"] == pytest.approx((y.max() - y.min()) / 2, rel=2e-3)
            assert m["offset"] == pytest.approx((y.max() + y.min()) / 2, abs=2e-3 * m["A"])
    sine = results["sine/sine"]
    for agent in ("lqr", "mpc"):
        assert sine.metrics[agent]["heave"]["omega"] == pytest.approx(math.pi, rel=1e-3)


def test_compare_rows(results: dict[str, paper.CaseResult]) -> None:
    comps = {c.key: c for c in paper.compare(results)}
    assert set(comps) == {"table2", "table5", "table6", "table7"}
    t6 = comps["table6"]
    assert [(r.agent, r.signal) for r in t6.rows] == [(a, s) for a in paper.AGENTS for s in paper.SIGNALS]
    for row in t6.rows:
        assert set(row.cells) == set(t6.metrics)
        ours, published = row.cells["A"]
        assert ours is not None and ours > 0 and published is not None and published > 0
    side = results["single-side/zero"]
    for row in comps["table7"].rows:
        ours, published = row.cells["reduction"]
        amp = {a: side.metrics[a][row.signal]["A"] for a in ("passive", row.agent)}
        assert ours == pytest.approx(100 * (1 - amp[row.agent] / amp["passive"]), rel=1e-12)
        assert published == paper.PAPER_TABLES["table7"].values[row.agent][row.signal]["reduction"]
    assert all(row.cells["final"][1] is None for row in comps["table2"].rows)
    md = paper.comparison_markdown(t6)
    assert md.count("\n") == 1 + len(t6.rows)
    assert "A ours | A paper" in md


def test_claims_hold(results: dict[str, paper.CaseResult]) -> None:
    claims = paper.check_claims(results)
    assert len(claims) == 2
    for claim in claims:
        assert [d[0] for d in claim.details] == ["sine/sine", "single-side/zero"]
        assert claim.holds, claim.details
    side = results["single-side/zero"]
    for signal in paper.SIGNALS:
        a = {agent: side.metrics[agent][signal]["A"] for agent in paper.AGENTS}
        assert a["mpc"] < a["lqr"] < a["passive"]


def test_plot_case_is_small(results: dict[str, paper.CaseResult], tmp_path) -> None:
    path = paper.plot_case(results["single-side/zero"], tmp_path / "figures" / "case.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert path.stat().st_size < 250_000


@pytest.mark.slow
def test_cli_quick(tmp_path) -> None:
    result = CliRunner().invoke(app, ["paper", "--quick", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    md = (tmp_path / "paper-reproduction.md").read_text()
    for n in range(2, 11):
        assert f"**Table {n}.**" in md
    assert "## Where we differ, and why" in md
    assert "does NOT hold" not in md
    assert not (tmp_path / "figures").exists()
    assert "Table 6" in result.output


def test_sine_fit_recovers_a_known_sinusoid() -> None:
    t = np.arange(1, 1001) * 0.01
    y = 0.03 * np.sin(5.0 * t + 0.7) + 0.01
    for fit in (metrics.sine_fit(t, y, 5.0), metrics.sine_fit(t, y)):
        assert fit.amplitude == pytest.approx(0.03, rel=1e-9)
        assert fit.phase == pytest.approx(0.7, abs=1e-8)
        assert fit.omega == pytest.approx(5.0, rel=1e-9)
        assert fit.offset == pytest.approx(0.01, abs=1e-10)
        assert fit.sse < 1e-20
    # A phase past π comes back wrapped, the same angle.
    assert metrics.wrap_phase(0.7 + 2 * math.pi) == pytest.approx(0.7)
    assert metrics.wrap_phase(math.pi + 0.1) == pytest.approx(-math.pi + 0.1)


def test_step_metrics_on_analytic_responses() -> None:
    dt, t_step, tau, target = 1e-3, 1.0, 0.2, 0.05
    t = np.arange(0, 6001) * dt
    s = np.clip(t - t_step, 0, None)
    first = target * (1 - np.exp(-s / tau))  # first order: no overshoot, 2 % reached at τ·ln 50
    r = metrics.step_response(t, first, target, t_step)
    assert r.overshoot_pct == 0.0
    assert r.settling_time == pytest.approx(tau * math.log(50), abs=dt)
    assert r.final_value == pytest.approx(target, rel=1e-9)
    zeta, wn = 0.3, 10.0  # second order: overshoot exp(−ζπ/√(1−ζ²))
    wd = wn * math.sqrt(1 - zeta**2)
    second = target * (1 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta * wn / wd * np.sin(wd * s)))
    r2 = metrics.step_response(t, second, target, t_step)
    assert r2.overshoot_pct == pytest.approx(
        100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-4
    )
    # The envelope bound exp(−ζωn·t)/√(1−ζ²) = 2 % gives an upper bound on the settling time.
    bound = math.log(50 / math.sqrt(1 - zeta**2)) / (zeta * wn)
    assert 0.8 * bound < r2.settling_time <= bound + dt


@pytest.mark.parametrize(("road_options", "speed"), [({}, None), ({"wavelength": 1.0}, 2.0)])
def test_road_omega_is_the_road_the_simulator_drives(road_options, speed) -> None:
    """2π·speed/wavelength from the spec equals the frequency of the road the wheels see."""
    from taps_gym.rollout import rollout
    from taps_gym.scenarios import ScenarioSpec

    params = {} if speed is None else {"speed": speed}
    spec = ScenarioSpec(
        "sine/zero", duration=4.0, fit_window=(1.0, 4.0), road_options=road_options, params=params
    )
    traj = rollout(spec, None, [0])
    win = metrics.window(spec, traj.t)
    fit = metrics.sine_fit(traj.t[win], traj.road[win, 0, 0])
    assert fit.omega == pytest.approx(metrics.road_omega(spec), rel=1e-6)
    assert metrics.road_omega(spec) == pytest.approx(
        2 * math.pi * (speed or 1.0) / road_options.get("wavelength", 0.75)
    )


@pytest.mark.parametrize("name", ["single-side/zero", "iso-c/step", "sine/sine"])
def test_one_trajectory_gives_the_same_numbers_in_both_reports(name) -> None:
    """The leaderboard's row and ``taps paper``'s case read one metrics function: identical numbers."""
    from taps_gym.rollout import rollout
    from taps_gym.scenarios import ScenarioSpec

    spec = ScenarioSpec(name, duration=6.0, fit_window=(2.0, 6.0), seeds=2)
    traj = rollout(spec, paper.make_policy("lqr", spec), [0, 1])
    board = leaderboard.scenario_metrics(spec, traj)
    case = paper.case_result(spec, {"lqr": traj})
    shared = 0
    for signal in paper.SIGNALS:
        for metric, column in leaderboard.SIGNAL_COLUMNS.items():
            key = f"{signal}_{column}"
            if key in board:
                assert board[key] == case.get("lqr", signal, metric), key
                shared += 1
            else:
                assert metric in ("rmse", "cos") or math.isnan(case.get("lqr", signal, metric)), key
    assert shared >= 3 * 3
    assert board["sat_travel"] == case.saturated["lqr"]
    assert float(traj.cost.mean()) == case.cost["lqr"]
