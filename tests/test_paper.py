"""taps_gym.paper: the paper's values are data, the cases run, the tables line up and the claims hold."""

from __future__ import annotations

import math

import pytest
from taps_gym import paper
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
    v = {k: t.values for k, t in paper.PAPER_TABLES.items()}
    assert v["table6"]["passive"]["heave"]["A"] == 0.0189
    assert v["table6"]["passive"]["roll"]["offset"] == 0.0672
    assert v["table3"]["mpc"]["pitch"]["phase"] == -0.07395
    assert v["table7"]["mpc"]["roll"]["reduction"] == 80.3
    assert v["table9"]["lqr"]["heave"]["rms"] == 0.0034
    # Table 2's numbers and Table 4's fit cells are not in the paper's text.
    assert all(c is None for cells in v["table2"]["lqr"].values() for c in cells.values())
    assert v["table4"]["lqr"]["heave"]["A"] is None and v["table4"]["lqr"]["heave"]["reduction"] == 89.4


def test_run_cases_metrics(results: dict[str, paper.CaseResult]) -> None:
    assert list(results) == CASES
    step = results["flat/step"]
    assert set(step.runs) == {"lqr", "mpc"}  # no passive car in the stationary cases
    assert step.runs["lqr"].y.shape == (1500, 1, 6)
    for agent in ("lqr", "mpc"):
        for signal, target in (("heave", 0.05), ("roll", 0.2), ("pitch", 0.1)):
            m = step.metrics[agent][signal]
            assert m["final"] == pytest.approx(target, rel=0.02)
            assert 0.0 <= m["overshoot"] < 10.0
            assert 0.0 < m["settling"] < 1.0
    side = results["single-side/zero"]
    assert set(side.runs) == set(paper.AGENTS)
    # k_s, c_s were calibrated on Table 6's passive amplitudes.
    for signal, amp in (("heave", 0.0189), ("roll", 0.029), ("pitch", 0.0298)):
        assert side.metrics["passive"][signal]["A"] == pytest.approx(amp, rel=0.01)
        assert side.metrics["passive"][signal]["omega"] == pytest.approx(2 * math.pi / 0.75)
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
    for row in comps["table7"].rows:
        ours, published = row.cells["reduction"]
        assert ours is not None and 0 < ours < 100 and published is not None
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
