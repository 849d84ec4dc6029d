"""Reproduction of the paper's simulation study (Jia et al., §4.1: Tables 2–11, Figs. 11–21) and its real-car tests (§4.2).

``taps paper`` runs the passive car, LQR (frozen, the default) and MPC (horizon 20)
on the ``paper`` suite's cases, computes the metrics each of the paper's tables
reports, prints them next to the published values and writes
``docs/paper-reproduction.md`` with one figure per case.

The package has three parts, all re-exported here:

- :mod:`taps_gym.paper.data`: the published values of Tables 2–11 as data
  (:data:`PAPER_TABLES`, :data:`PAPER_TABLE11`), transcribed from the paper's text.
- :mod:`taps_gym.paper.analysis`: the rollouts and per-case metrics (:func:`run_case`,
  :func:`run_cases`, all numbers from :func:`taps_gym.metrics.run_metrics`), the
  comparison tables (:func:`compare`), the paper's conclusions checked on our numbers
  (:func:`check_claims`, :func:`paper_statements`), the road-hold diagnosis and Table 11.
- :mod:`taps_gym.paper.report`: the figures and the report (:func:`plot_case`,
  :func:`render_markdown`) and :func:`reproduce`, all of the above as ``taps paper`` runs it.
- :mod:`taps_gym.paper.realcar` (not re-exported): §4.2's real-car tests (Tables 12–15)
  through the deploy path, ``taps-deploy`` against the hardware-in-the-loop car, as
  ``taps paper --real-car`` runs them.

Symbols: the paper's D_V (vertical displacement) is our heave z, A_R (roll angle)
is φ and A_P (pitch angle) is θ.
"""

from __future__ import annotations

from taps_gym.paper.analysis import (
    HOLD_CASES,
    MPC_HORIZON,
    PAPER_AGENT_OPTIONS,
    QUIET,
    ROAD_CASES,
    CaseResult,
    Claim,
    Comparison,
    ComparisonRow,
    HoldAblation,
    Statement,
    Table11Row,
    agents_for,
    case_result,
    check_claims,
    compare,
    make_policy,
    paper_statements,
    road_hold_ablation,
    run_case,
    run_cases,
    table11,
)
from taps_gym.paper.data import (
    AGENT_LABELS,
    AGENTS,
    FIGURES,
    PAPER_TABLE11,
    PAPER_TABLES,
    SIGNALS,
    TABLE11_CASES,
    Cell,
    PaperTable,
    paper_cell,
    paper_value,
)
from taps_gym.paper.report import (
    ABLATION_HEAD,
    METRIC_LABELS,
    PERCENT_METRICS,
    SUMMARY_HEAD,
    TABLE11_HEAD,
    Reproduction,
    ablation_rows,
    comparison_markdown,
    figure_name,
    fmt,
    plot_case,
    render_markdown,
    reproduce,
    rich_table,
    summary_rows,
    table11_markdown,
    table11_rows,
)

__all__ = [
    "ABLATION_HEAD",
    "AGENTS",
    "AGENT_LABELS",
    "FIGURES",
    "HOLD_CASES",
    "METRIC_LABELS",
    "MPC_HORIZON",
    "PAPER_AGENT_OPTIONS",
    "PAPER_TABLE11",
    "PAPER_TABLES",
    "PERCENT_METRICS",
    "QUIET",
    "ROAD_CASES",
    "SIGNALS",
    "SUMMARY_HEAD",
    "TABLE11_CASES",
    "TABLE11_HEAD",
    "CaseResult",
    "Cell",
    "Claim",
    "Comparison",
    "ComparisonRow",
    "HoldAblation",
    "PaperTable",
    "Reproduction",
    "Statement",
    "Table11Row",
    "ablation_rows",
    "agents_for",
    "case_result",
    "check_claims",
    "compare",
    "comparison_markdown",
    "figure_name",
    "fmt",
    "make_policy",
    "paper_cell",
    "paper_statements",
    "paper_value",
    "plot_case",
    "render_markdown",
    "reproduce",
    "rich_table",
    "road_hold_ablation",
    "run_case",
    "run_cases",
    "summary_rows",
    "table11",
    "table11_markdown",
    "table11_rows",
]
