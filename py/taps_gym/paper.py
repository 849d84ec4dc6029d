"""Reproduction of the paper's simulation study (Jia et al., §4.1: Tables 2–10, Figs. 11–21).

``taps paper`` runs the passive car, LQR (frozen, the default) and MPC (horizon 20)
on the ``paper`` suite's cases, computes the metrics each of the paper's tables
reports, prints them next to the published values and writes
``docs/paper-reproduction.md`` with one figure per case.

This module holds:

- :data:`PAPER_TABLES`: the published values of Tables 2–10 as data, transcribed
  from the paper's text. A cell the text does not give is ``None`` (Table 2's
  numbers and most of Table 4's did not survive the text extraction).
- :func:`run_case` / :func:`run_cases`: the rollouts and per-case metrics.
- :func:`compare`: the comparison tables (ours next to the paper's).
- :func:`check_claims` and :func:`paper_statements`: the paper's conclusions, checked
  on our numbers.
- :func:`plot_case` and :func:`render_markdown`: the figures and the report.
- :func:`reproduce`: all of the above, as ``taps paper`` runs it.

Symbols: the paper's D_V (vertical displacement) is our heave z, A_R (roll angle)
is φ and A_P (pitch angle) is θ.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from taps_gym import metrics
from taps_gym.rollout import Trajectory, rollout
from taps_gym.scenarios import ScenarioSpec, Suite, load_suite

__all__ = [
    "AGENTS",
    "PAPER_TABLES",
    "SIGNALS",
    "CaseResult",
    "Claim",
    "Comparison",
    "ComparisonRow",
    "HoldAblation",
    "PaperTable",
    "Statement",
    "check_claims",
    "compare",
    "paper_statements",
    "plot_case",
    "render_markdown",
    "reproduce",
    "road_hold_ablation",
    "run_case",
    "run_cases",
]

Cell = float | None

# Paper symbol → (our name, column of y = [z, z̈, θ, θ̈, φ, φ̈], unit), in the paper's row order.
SIGNALS: dict[str, tuple[str, int, str]] = {
    "heave": ("D_V", 0, "m"),
    "roll": ("A_R", 4, "rad"),
    "pitch": ("A_P", 2, "rad"),
}
AGENTS = ("passive", "lqr", "mpc")
#: The paper's controllers: eq. 9's road held over each sample, the box on u only. The
#: registry's ``lqr``/``mpc`` follow the plant's road hold instead (stronger baselines).
PAPER_AGENT_OPTIONS: dict[str, dict[str, object]] = {
    "lqr": {"road_model": "zoh"},
    "mpc": {"road_model": "zoh", "speed_constraints": False, "travel_state_constraints": False},
}
AGENT_LABELS = {"passive": "Passive", "lqr": "LQR", "mpc": "MPC"}
MPC_HORIZON = 20
# The sine and single-side roads: λ = 0.75 m at 1 m/s, a 0.75 s period (ω = 8.377 rad/s).
ROAD_OMEGA = 2 * math.pi / 0.75
ROAD_CASES = tuple(
    f"{road}/{ref}" for road in ("sine", "single-side", "iso-c") for ref in ("zero", "step", "sine")
)
# A channel whose error stays below this (m or rad) in every agent is not excited (roll on a two-track road).
QUIET = 1e-9

METRIC_LABELS = {
    "final": "final value",
    "overshoot": "overshoot [%]",
    "settling": "2% settling [s]",
    "A": "A",
    "phase": "φ [rad]",
    "dphase": "φ − φ_passive [rad]",
    "omega": "ω [rad/s]",
    "offset": "d",
    "sse": "SSE",
    "reduction": "reduction [%]",
    "offset_reduction": "mean reduction [%]",
    "rms": "RMS",
    "rmse": "RMS error",
}
PERCENT_METRICS = {"overshoot", "reduction", "offset_reduction"}


# --------------------------------------------------------------------------- the paper's values


@dataclass(frozen=True)
class PaperTable:
    """One table of the paper: its case, the metrics it reports and the published cells.

    ``values[agent][signal][metric]`` is the published number (SI units; phases in rad,
    percentages in %), or ``None`` where the paper's text does not give it.
    """

    key: str
    number: int | None
    scenario: str
    title: str
    figure: int
    metrics: tuple[str, ...]
    values: dict[str, dict[str, dict[str, Cell]]]
    note: str = ""

    @property
    def agents(self) -> tuple[str, ...]:
        return tuple(self.values)

    def signals(self, agent: str) -> tuple[str, ...]:
        return tuple(self.values[agent])

    @property
    def label(self) -> str:
        return f"Table {self.number}" if self.number is not None else f"Fig. {self.figure}"


def _rows(metric_names: tuple[str, ...], **rows: tuple[Cell, ...]) -> dict[str, dict[str, Cell]]:
    """``heave=(a, b, ...)`` → ``{"heave": {metric: value}}``."""
    return {sig: dict(zip(metric_names, vals, strict=True)) for sig, vals in rows.items()}


def _blank(metric_names: tuple[str, ...], signals: Iterable[str]) -> dict[str, dict[str, Cell]]:
    return {sig: dict.fromkeys(metric_names) for sig in signals}


_PI = math.pi
_STEP = ("final", "overshoot", "settling")
_SINE = ("A", "phase", "omega", "sse")
_ALL3 = ("heave", "roll", "pitch")
_T4 = ("A", "phase", "omega", "sse", "reduction")
_T6 = ("A", "phase", "dphase", "omega", "offset", "sse")
_T9 = ("rms", "reduction")
_ROADSTEP = ("final", "overshoot", "settling", "rmse")

# The phases of Tables 3, 5, 8 and 10 are printed with one "π" per row, which the ω column
# needs (the references are sin(πt)); so the φ column is read as plain radians.
PAPER_TABLES: dict[str, PaperTable] = {
    "table2": PaperTable(
        "table2", 2, "flat/step",
        "Stability value, overshoot and settling time tracking the step, stationary",
        11, _STEP,
        {"lqr": _blank(_STEP, _ALL3), "mpc": _blank(_STEP, _ALL3)},
        note="The text keeps Table 2's header and footnote only; its numbers are not in it. "
        "It says the LQR reacts faster and the MPC overshoots less in heave.",
    ),
    "table3": PaperTable(
        "table3", 3, "flat/sine",
        "Sine fit tracking the sine reference, stationary",
        12, _SINE,
        {
            "lqr": _rows(_SINE, heave=(0.0499, -0.03276, _PI, 2.70e-6), roll=(0.2, -0.04278, _PI, 9.48e-5),
                         pitch=(0.099, -0.04612, _PI, 4.52e-5)),
            "mpc": _rows(_SINE, heave=(0.05, -0.0757, _PI, 2.05e-5), roll=(0.2, -0.05527, _PI, 1.76e-4),
                         pitch=(0.1, -0.07395, _PI, 7.78e-5)),
        },
    ),
    "table4": PaperTable(
        "table4", 4, "sine/zero",
        "Sine fit tracking 0 on the sine road (ω fixed at the road's 8.377 rad/s)",
        13, _T4,
        {
            "passive": _blank(_T4, ("heave", "pitch")),
            "lqr": _rows(_T4, heave=(None, None, None, None, 89.4), pitch=(None, None, None, None, 41.5)),
            "mpc": _rows(_T4, heave=(None, None, None, None, 93.2), pitch=(None, None, None, None, 92.5)),
        },
        note="Table 4's cells are not in the text; the reductions of amplitude are quoted from its prose.",
    ),
    "fig14": PaperTable(
        "fig14", None, "sine/step", "Step reference on the sine road (the paper gives only the figure)",
        14, _ROADSTEP, {"lqr": _blank(_ROADSTEP, _ALL3), "mpc": _blank(_ROADSTEP, _ALL3)},
        note="RMS error over the fit window. The 2% band of the heave step is 1 mm; a response whose "
        "residual road vibration exceeds its band never settles ('never').",
    ),
    "table5": PaperTable(
        "table5", 5, "sine/sine",
        "Sine fit tracking the sine reference on the sine road",
        15, _SINE,
        {
            "lqr": _rows(_SINE, heave=(0.04992, 0.00092, _PI, 8.2e-3), roll=(None, None, None, None),
                         pitch=(0.1001, -0.01919, _PI, 0.611)),
            "mpc": _rows(_SINE, heave=(0.04998, -0.07638, _PI, 5.3e-4), roll=(None, None, None, None),
                         pitch=(0.1, -0.0726, _PI, 9.2e-3)),
        },
        note="The paper lists no roll row (both tracks are the same road).",
    ),
    "table6": PaperTable(
        "table6", 6, "single-side/zero",
        "Fit of A sin(ωt + φ) + d tracking 0 on the single-side road (ω = 8.377 rad/s)",
        16, _T6,
        {
            "passive": _rows(_T6, heave=(0.0189, 0.002544, None, 8.377, 0.0403, 1.205e-4),
                             roll=(0.029, -0.0906, None, 8.377, 0.0672, 2.507e-4),
                             pitch=(0.0298, 0.05423, None, 8.377, 5.6e-4, 3.153e-4)),
            "lqr": _rows(_T6, heave=(0.00205, 0.02315, None, 8.377, 0.005, 1.455e-6),
                         roll=(0.0203, -0.1548, None, 8.377, 0.0488, 1.113e-4),
                         pitch=(0.0179, -0.0064, None, 8.377, 3.3e-4, 1.069e-4)),
            "mpc": _rows(_T6, heave=(0.00129, 1.409, None, 8.377, 1.75e-5, 3.046e-7),
                         roll=(0.0057, 1.245, None, 8.377, 9.1e-5, 8.201e-6),
                         pitch=(0.0056, 1.391, None, 8.377, 7.7e-5, 5.837e-6)),
        },
        note="φ − φ_passive is derived (the paper's own column for it is blank): unlike φ it does not "
        "depend on where t = 0 lies.",
    ),
    "table7": PaperTable(
        "table7", 7, "single-side/zero",
        "Reduction of vibration amplitude (and of the mean) against passive, single-side road",
        16, ("reduction", "offset_reduction"),
        {
            "lqr": _rows(("reduction", "offset_reduction"), heave=(89.2, 87.6), roll=(30.1, 27.4),
                         pitch=(39.8, None)),
            "mpc": _rows(("reduction", "offset_reduction"), heave=(93.2, None), roll=(80.3, None),
                         pitch=(81.2, None)),
        },
        note="Amplitude reductions and the LQR's mean reductions as the prose quotes them; "
        "the MPC means are 'close to 0'.",
    ),
    "fig17": PaperTable(
        "fig17", None, "single-side/step", "Step reference on the single-side road (figure only)",
        17, _ROADSTEP, {"lqr": _blank(_ROADSTEP, _ALL3), "mpc": _blank(_ROADSTEP, _ALL3)},
        note="RMS error over the fit window.",
    ),
    "table8": PaperTable(
        "table8", 8, "single-side/sine",
        "Sine fit tracking the sine reference on the single-side road",
        18, _SINE,
        {
            "lqr": _rows(_SINE, heave=(0.04997, -0.02789, _PI, 0.0256), roll=(0.1996, -0.05191, _PI, 0.2512),
                         pitch=(0.0998, -0.03787, _PI, 0.1529)),
            "mpc": _rows(_SINE, heave=(0.04999, -0.07636, _PI, 5.314e-4), roll=(0.2, -0.05528, _PI, 1.825e-4),
                         pitch=(0.1, -0.0726, _PI, 9.23e-3)),
        },
    ),
    "table9": PaperTable(
        "table9", 9, "iso-c/zero",
        "RMS tracking 0 on the ISO class C road (60 s)",
        19, _T9,
        {
            "passive": _rows(_T9, heave=(0.0268, None), pitch=(0.0122, None)),
            "lqr": _rows(_T9, heave=(0.0034, 87.3), pitch=(0.0083, 32.0)),
            "mpc": _rows(_T9, heave=(3.8e-4, 98.0), pitch=(0.0015, 87.7)),
        },
        note="The paper lists no roll row (identical tracks).",
    ),
    "fig20": PaperTable(
        "fig20", None, "iso-c/step", "Step reference on the ISO class C road (figure only)",
        20, _ROADSTEP, {"lqr": _blank(_ROADSTEP, _ALL3), "mpc": _blank(_ROADSTEP, _ALL3)},
        note="RMS error over the fit window.",
    ),
    "table10": PaperTable(
        "table10", 10, "iso-c/sine",
        "Sine fit tracking the sine reference on the ISO class C road",
        21, _SINE,
        {
            "lqr": _rows(_SINE, heave=(0.05019, 0.0412, _PI, 0.01136), roll=(None, None, None, None),
                         pitch=(0.0957, -0.06278, _PI, 0.0586)),
            "mpc": _rows(_SINE, heave=(0.05002, -0.07642, _PI, 1.1e-4), roll=(None, None, None, None),
                         pitch=(0.1001, -0.1116, _PI, 2.5e-3)),
        },
        note="The paper lists no roll row (identical tracks).",
    ),
}  # fmt: skip

# The paper's figure of each case.
FIGURES: dict[str, int] = {
    "flat/step": 11, "flat/sine": 12, "sine/zero": 13, "sine/step": 14, "sine/sine": 15,
    "single-side/zero": 16, "single-side/step": 17, "single-side/sine": 18,
    "iso-c/zero": 19, "iso-c/step": 20, "iso-c/sine": 21,
}  # fmt: skip


def _paper_value(key: str, agent: str, signal: str, metric: str) -> Cell:
    """A published cell, with the derived φ − φ_passive of Table 6."""
    table = PAPER_TABLES[key]
    if metric == "dphase":
        if agent == "passive":
            return 0.0
        own = table.values.get(agent, {}).get(signal, {}).get("phase")
        ref = table.values.get("passive", {}).get(signal, {}).get("phase")
        return None if own is None or ref is None else own - ref
    return table.values.get(agent, {}).get(signal, {}).get(metric)


# --------------------------------------------------------------------------- running the cases


@dataclass
class CaseResult:
    """One scenario: the trajectories of each agent and their metrics, averaged over the seeds.

    ``metrics[agent][signal][metric]`` holds the seed mean; ``per_seed`` the values per seed.
    ``cost[agent]`` is the episode cost J (seed mean), ``saturated[agent]`` the actuator-steps
    held at the travel limit per episode, ``seconds[agent]`` the rollout's wall time.
    """

    spec: ScenarioSpec
    runs: dict[str, Trajectory]
    metrics: dict[str, dict[str, dict[str, float]]]
    per_seed: dict[str, dict[str, dict[str, np.ndarray]]]
    cost: dict[str, float]
    saturated: dict[str, float]
    seconds: dict[str, float]

    @property
    def name(self) -> str:
        return self.spec.name

    def get(self, agent: str, signal: str, metric: str) -> float:
        """A seed-mean metric, NaN when it was not computed."""
        return self.metrics.get(agent, {}).get(signal, {}).get(metric, float("nan"))


def agents_for(spec: ScenarioSpec) -> tuple[str, ...]:
    """The agents the paper shows for a case: no passive car in the stationary cases."""
    return ("lqr", "mpc") if spec.road == "flat" else AGENTS


def make_policy(agent: str, spec: ScenarioSpec, horizon: int = MPC_HORIZON):
    """Passive (None), LQR (frozen) or MPC built for the scenario's env."""
    from taps_gym.agents import LQR, MPC

    kw = spec.env_kwargs()
    kw.pop("scenario")
    if agent == "passive":
        return None
    if agent == "lqr":
        return LQR.from_spec(spec.name, PAPER_AGENT_OPTIONS["lqr"], **kw)
    if agent == "mpc":
        return MPC.from_spec(spec.name, {"horizon": horizon, **PAPER_AGENT_OPTIONS["mpc"]}, **kw)
    raise ValueError(f"unknown agent {agent!r} (allowed: {', '.join(AGENTS)})")


def _wrap(phase: float) -> float:
    return float((phase + math.pi) % (2 * math.pi) - math.pi)


def _signal_metrics(spec: ScenarioSpec, t: np.ndarray, y: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """The metrics of one signal of one episode (window = the scenario's fit window)."""
    lo, hi = spec.fit_window
    win = (t >= lo - 1e-9) & (t <= hi + 1e-9)
    tw, yw = t[win], y[win]
    out: dict[str, float] = {
        "rms": float(metrics.rms(yw)),
        "rmse": float(metrics.rmse(yw, ref[win])),
        "mean": float(yw.mean()),
    }
    fit = None
    if spec.reference == "zero" and spec.road in ("sine", "single-side"):
        fit = metrics.sine_fit(tw, yw, ROAD_OMEGA)
    elif spec.reference == "sine":
        fit = metrics.sine_fit(tw, yw)
    if fit is not None:
        out.update(A=fit.amplitude, phase=_wrap(fit.phase), omega=fit.omega, offset=fit.offset, sse=fit.sse)
    if spec.reference == "step":
        on = np.flatnonzero(ref != 0.0)
        if on.size:
            target, t_step = float(ref[-1]), float(t[on[0]])
            s = metrics.step_response(tw, yw, target, t_step)
            out.update(final=s.final_value, overshoot=s.overshoot_pct, settling=s.settling_time)
            # How far the response had moved before the step (a previewing controller anticipates it).
            before = t < t_step
            out["pre_step"] = float(y[before][-1] / target) if before.any() else 0.0
    return out


def _traj_metrics(spec: ScenarioSpec, traj: Trajectory) -> dict[str, dict[str, np.ndarray]]:
    n = traj.y.shape[1]
    out: dict[str, dict[str, np.ndarray]] = {}
    for signal, (_, col, _) in SIGNALS.items():
        rows = [_signal_metrics(spec, traj.t, traj.y[:, i, col], traj.reference[:, i, col]) for i in range(n)]
        out[signal] = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    return out


def run_case(
    spec: ScenarioSpec,
    seeds: int | Iterable[int] | None = None,
    agents: Iterable[str] | None = None,
    horizon: int = MPC_HORIZON,
    on_step: Callable[[str, int, int], None] | None = None,
) -> CaseResult:
    """Roll out each agent on ``spec`` (same seeds for all) and compute the paper's metrics.

    Args:
        seeds: a count (seeds 0..n−1), explicit seeds, or None for the suite's own count.
        agents: default: passive, LQR and MPC on road cases; LQR and MPC on the flat ones.
        on_step: ``on_step(agent, step, steps)`` after every step, for progress bars.
    """
    if seeds is None:
        seed_list = list(range(spec.seeds))
    elif isinstance(seeds, int):
        seed_list = list(range(seeds))
    else:
        seed_list = [int(s) for s in seeds]
    names = tuple(agents) if agents is not None else agents_for(spec)
    runs: dict[str, Trajectory] = {}
    per_seed: dict[str, dict[str, dict[str, np.ndarray]]] = {}
    seconds: dict[str, float] = {}
    for agent in names:
        t0 = time.perf_counter()
        policy = make_policy(agent, spec, horizon)
        cb = None if on_step is None else (lambda k, n, agent=agent: on_step(agent, k, n))
        traj = rollout(spec, policy, seed_list, on_step=cb)
        seconds[agent] = time.perf_counter() - t0
        runs[agent] = traj
        per_seed[agent] = _traj_metrics(spec, traj)
    means = {
        a: {s: {k: float(np.mean(v)) for k, v in m.items()} for s, m in sig.items()}
        for a, sig in per_seed.items()
    }
    return CaseResult(
        spec=spec,
        runs=runs,
        metrics=means,
        per_seed=per_seed,
        cost={a: float(tr.cost.mean()) for a, tr in runs.items()},
        saturated={a: float(tr.saturated_travel.sum(axis=0).mean()) for a, tr in runs.items()},
        seconds=seconds,
    )


def run_cases(
    suite: str | Suite = "paper",
    seeds: int | None = None,
    scenarios: Iterable[str | ScenarioSpec] | None = None,
    horizon: int = MPC_HORIZON,
    on_step: Callable[[str, str, int, int], None] | None = None,
) -> dict[str, CaseResult]:
    """Run the paper's cases of a suite: all of them, or the named ``scenarios``.

    ``seeds`` None uses each scenario's own count (5 in the paper suite); ``on_step`` is
    called as ``on_step(scenario, agent, step, steps)``.
    """
    s = load_suite(suite) if isinstance(suite, str) else suite
    if scenarios is None:
        specs = [spec for spec in s if spec.name in FIGURES]
    else:
        specs = [x if isinstance(x, ScenarioSpec) else s[x] for x in scenarios]
    out: dict[str, CaseResult] = {}
    for spec in specs:
        cb = None if on_step is None else (lambda a, k, n, name=spec.name: on_step(name, a, k, n))
        out[spec.name] = run_case(spec, seeds, horizon=horizon, on_step=cb)
    return out


# --------------------------------------------------------------------------- comparisons


@dataclass(frozen=True)
class ComparisonRow:
    """One agent × signal of a table: ``cells[metric] = (ours, paper)``."""

    agent: str
    signal: str
    unit: str
    cells: dict[str, tuple[Cell, Cell]]


@dataclass(frozen=True)
class Comparison:
    """A paper table (or a figure without a table) with our numbers next to the published ones."""

    key: str
    label: str
    scenario: str
    title: str
    figure: int
    metrics: tuple[str, ...]
    rows: tuple[ComparisonRow, ...]
    note: str = ""
    window: tuple[float, float] = (0.0, 0.0)
    seeds: int = 1


def _ours(case: CaseResult, table: PaperTable, agent: str, signal: str, metric: str) -> Cell:
    if agent not in case.metrics:
        return None
    if metric == "dphase":
        return _wrap(case.get(agent, signal, "phase") - case.get("passive", signal, "phase"))
    if metric in ("reduction", "offset_reduction"):
        base = {"reduction": "rms" if "rms" in table.metrics else "A", "offset_reduction": "offset"}[metric]
        passive = case.get("passive", signal, base)
        if agent == "passive" or not abs(passive) > QUIET:
            return None
        return 100.0 * metrics.reduction(case.get(agent, signal, base), passive)
    v = case.get(agent, signal, metric)
    return None if math.isnan(v) else v


def compare(results: dict[str, CaseResult]) -> list[Comparison]:
    """One comparison per paper table (and per road step figure) whose case is in ``results``."""
    out = []
    for key, table in PAPER_TABLES.items():
        case = results.get(table.scenario)
        if case is None:
            continue
        rows = []
        for agent in table.agents:
            for signal in table.signals(agent):
                cells = {
                    m: (_ours(case, table, agent, signal, m), _paper_value(key, agent, signal, m))
                    for m in table.metrics
                }
                rows.append(ComparisonRow(agent, signal, SIGNALS[signal][2], cells))
        out.append(
            Comparison(
                key=key,
                label=table.label,
                scenario=table.scenario,
                title=table.title,
                figure=table.figure,
                metrics=table.metrics,
                rows=tuple(rows),
                note=table.note,
                window=case.spec.fit_window,
                seeds=len(next(iter(case.runs.values())).seeds),
            )
        )
    return out


# --------------------------------------------------------------------------- claims


@dataclass(frozen=True)
class Claim:
    """One of the paper's conclusions, checked case by case on our numbers."""

    text: str
    holds: bool
    details: tuple[tuple[str, bool, str], ...]  # (case, holds, numbers)


def _excited(case: CaseResult, signal: str) -> bool:
    return max(case.get(a, signal, "rmse") for a in case.metrics) > QUIET


def _beats(case: CaseResult, better: str, worse: str) -> tuple[bool, str]:
    """Lower RMS error in every excited channel and a lower episode cost J."""
    ok = case.cost[better] < case.cost[worse]
    parts = [f"J {case.cost[better]:.4g} vs {case.cost[worse]:.4g}"]
    for signal in SIGNALS:
        if not _excited(case, signal):
            continue
        b, w = case.get(better, signal, "rmse"), case.get(worse, signal, "rmse")
        ok &= b < w
        parts.append(f"{signal} {b:.3g} vs {w:.3g}")
    return bool(ok), "; ".join(parts)


def check_claims(results: dict[str, CaseResult]) -> list[Claim]:
    """The paper's two headline claims on the road cases in ``results``.

    1. Both controllers beat passive on every road case.
    2. MPC beats LQR on every road case (the cases with a road disturbance).

    "Beats" means a lower RMS tracking error over the fit window in every excited channel
    (heave, roll, pitch; roll is not excited on the two-track roads with a zero reference)
    and a lower episode cost J = Σ eᵀQe + uᵀRu, both averaged over the seeds.
    """
    road = [results[n] for n in ROAD_CASES if n in results]
    passive_rows, mpc_rows = [], []
    for case in road:
        ok_l, txt_l = _beats(case, "lqr", "passive")
        ok_m, txt_m = _beats(case, "mpc", "passive")
        passive_rows.append((case.name, ok_l and ok_m, f"LQR: {txt_l}. MPC: {txt_m}"))
        ok, txt = _beats(case, "mpc", "lqr")
        mpc_rows.append((case.name, ok, f"MPC vs LQR: {txt}"))
    return [
        Claim(
            "Both LQR and MPC beat the passive car on every road case",
            all(r[1] for r in passive_rows),
            tuple(passive_rows),
        ),
        Claim("MPC beats LQR on every road case", all(r[1] for r in mpc_rows), tuple(mpc_rows)),
    ]


@dataclass(frozen=True)
class Statement:
    """A finer statement of the paper's prose, and what our run shows."""

    section: str
    paper: str
    ours: str
    agrees: bool | None


def paper_statements(results: dict[str, CaseResult]) -> list[Statement]:
    """The paper's qualitative statements per case, checked where our metrics allow."""
    out: list[Statement] = []
    r = results
    if "flat/step" in r:
        c = r["flat/step"]
        ts = {a: np.mean([c.get(a, s, "settling") for s in SIGNALS]) for a in ("lqr", "mpc")}
        each = {a: "/".join(f"{c.get(a, s, 'settling'):.2f}" for s in SIGNALS) for a in ("lqr", "mpc")}
        out.append(
            Statement(
                "§4.1.1",
                "LQR reacts faster than MPC (flat/step)",
                f"2% settling heave/roll/pitch LQR {each['lqr']} s, MPC {each['mpc']} s (means "
                f"{ts['lqr']:.3f} and {ts['mpc']:.3f} s); the MPC previews the "
                f"step and has moved {100 * c.get('mpc', 'heave', 'pre_step'):.0f}% of the heave step "
                "before it",
                bool(ts["lqr"] < ts["mpc"]),
            )
        )
        ol, om = c.get("lqr", "heave", "overshoot"), c.get("mpc", "heave", "overshoot")
        out.append(
            Statement(
                "§4.1.1", "MPC overshoots less than LQR in heave (flat/step)",
                f"heave overshoot LQR {ol:.2f}%, MPC {om:.2f}%", bool(om < ol),
            )
        )  # fmt: skip
    if "flat/sine" in r:
        c = r["flat/sine"]
        lag = {a: -np.mean([c.get(a, s, "phase") for s in SIGNALS]) / math.pi * 1000 for a in ("lqr", "mpc")}
        out.append(
            Statement(
                "§4.1.1",
                "MPC lags the sine reference more than LQR (flat/sine)",
                f"mean lag LQR {lag['lqr']:.1f} ms, MPC {lag['mpc']:.1f} ms",
                bool(lag["mpc"] > lag["lqr"]),
            )
        )
    if "sine/zero" in r:
        c = r["sine/zero"]
        red = {
            a: [
                100 * metrics.reduction(c.get(a, s, "A"), c.get("passive", s, "A"))
                for s in ("heave", "pitch")
            ]
            for a in ("lqr", "mpc")
        }
        out.append(
            Statement(
                "§4.1.2",
                "Heave is reduced more than pitch, and MPC reduces both more than LQR (sine/zero)",
                f"LQR heave {red['lqr'][0]:.1f}%, pitch {red['lqr'][1]:.1f}%; "
                f"MPC heave {red['mpc'][0]:.1f}%, pitch {red['mpc'][1]:.1f}%",
                bool(
                    all(h > p for h, p in red.values())
                    and all(m > q for m, q in zip(red["mpc"], red["lqr"], strict=True))
                ),
            )
        )
    if "sine/step" in r:
        c = r["sine/step"]
        el, em = c.get("lqr", "roll", "rmse"), c.get("mpc", "roll", "rmse")
        out.append(
            Statement(
                "§4.1.2", "Roll tracking on the sine road (step) is slightly better under LQR than MPC",
                f"roll RMS error LQR {el:.3g} rad, MPC {em:.3g} rad", bool(el < em),
            )
        )  # fmt: skip
    if "single-side/zero" in r:
        c = r["single-side/zero"]
        dl = [
            100 * metrics.reduction(c.get("lqr", s, "offset"), c.get("passive", s, "offset"))
            for s in ("heave", "roll")
        ]
        out.append(
            Statement(
                "§4.1.3",
                "LQR leaves part of the mean offset (reduces it by 87.6% heave, 27.4% roll); MPC brings it to ~0",
                f"LQR mean reduction heave {dl[0]:.1f}%, roll {dl[1]:.1f}%; MPC means "
                f"{c.get('mpc', 'heave', 'offset'):.2g} m, {c.get('mpc', 'roll', 'offset'):.2g} rad",
                bool(dl[0] < 95 and dl[1] < 50),
            )
        )
        lead = {
            a: np.mean([_ours(c, PAPER_TABLES["table6"], a, s, "dphase") for s in SIGNALS])
            for a in ("lqr", "mpc")
        }
        out.append(
            Statement(
                "§4.1.3",
                "MPC has a large phase lead (φ − φ_passive ≈ 1.35 rad against ≈ 0 for LQR)",
                f"mean φ − φ_passive LQR {lead['lqr']:.2f} rad, MPC {lead['mpc']:.2f} rad",
                bool(lead["mpc"] - lead["lqr"] > 0.5),
            )
        )
    if "iso-c/zero" in r:
        c = r["iso-c/zero"]
        red = {
            a: 100 * metrics.reduction(c.get(a, "pitch", "rms"), c.get("passive", "pitch", "rms"))
            for a in ("lqr", "mpc")
        }
        out.append(
            Statement(
                "§4.1.4", "On the ISO road LQR reduces pitch RMS only modestly (32%), MPC much more (87.7%)",
                f"pitch RMS reduction LQR {red['lqr']:.1f}%, MPC {red['mpc']:.1f}%", bool(red["lqr"] < 60),
            )
        )  # fmt: skip
    return out


# --------------------------------------------------------------------------- road-hold ablation

HOLD_CASES = ("sine/zero", "single-side/zero")
_REDUCTION_TABLE = {"sine/zero": "table4", "single-side/zero": "table7"}


@dataclass(frozen=True)
class HoldAblation:
    """Amplitude reductions (%) with the plant's road held by FOH (our default) or ZOH.

    The controllers' internal model is eq. 9 (road held over a sample) either way, so
    ``"zoh"`` is the plant that matches the controllers' model exactly.
    ``reductions[hold][agent][signal]``; only the channels the road excites.
    """

    scenario: str
    reductions: dict[str, dict[str, dict[str, float]]]


def road_hold_ablation(results: dict[str, CaseResult], horizon: int = MPC_HORIZON) -> list[HoldAblation]:
    """Re-run the periodic zero-reference road cases with a ZOH plant road (1 seed: they are deterministic)."""
    out = []
    for name in HOLD_CASES:
        case = results.get(name)
        if case is None or not all(a in case.metrics for a in AGENTS):
            continue
        amps = {}
        for agent in AGENTS:
            traj = rollout(case.spec, make_policy(agent, case.spec, horizon), [0], road_hold="zoh")
            m = _traj_metrics(case.spec, traj)
            amps[agent] = {sig: float(m[sig]["A"][0]) for sig in SIGNALS}
        excited = [sig for sig in SIGNALS if case.get("passive", sig, "A") > QUIET]
        red: dict[str, dict[str, dict[str, float]]] = {"foh": {}, "zoh": {}}
        for agent in ("lqr", "mpc"):
            red["foh"][agent] = {
                sig: 100 * metrics.reduction(case.get(agent, sig, "A"), case.get("passive", sig, "A"))
                for sig in excited
            }
            red["zoh"][agent] = {
                sig: 100 * metrics.reduction(amps[agent][sig], amps["passive"][sig]) for sig in excited
            }
        out.append(HoldAblation(name, red))
    return out


def ablation_rows(ablation: list[HoldAblation]) -> list[list[str]]:
    """Rows: case, signal, then paper / FOH / ZOH reductions for LQR and for MPC."""
    rows = []
    for ab in ablation:
        key = _REDUCTION_TABLE[ab.scenario]
        for sig in ab.reductions["foh"]["lqr"]:
            row = [ab.scenario, SIGNALS[sig][0]]
            for agent in ("lqr", "mpc"):
                row += [
                    fmt(_paper_value(key, agent, sig, "reduction"), "reduction"),
                    fmt(ab.reductions["foh"][agent][sig], "reduction"),
                    fmt(ab.reductions["zoh"][agent][sig], "reduction"),
                ]
            rows.append(row)
    return rows


ABLATION_HEAD = ["case", "signal", "LQR paper", "LQR ours, FOH plant", "LQR ours, ZOH plant",
                 "MPC paper", "MPC ours, FOH plant", "MPC ours, ZOH plant"]  # fmt: skip


# --------------------------------------------------------------------------- formatting


def fmt(value: Cell, metric: str = "") -> str:
    """A cell as text: '–' for a missing value, 'never' for an infinite settling time."""
    if value is None:
        return "–"
    v = float(value)
    if math.isnan(v):
        return "n/a"
    if math.isinf(v):
        return "never" if metric == "settling" else ("∞" if v > 0 else "−∞")
    if metric in PERCENT_METRICS:
        return f"{v:.1f}"
    if metric == "settling":
        return f"{v:.2f}"
    if v == 0.0:
        return "0"
    if abs(v) < 1e-3 or abs(v) >= 1e4:
        return f"{v:.3g}"
    return f"{v:.4g}"


def _signal_label(signal: str, unit: str) -> str:
    return f"{SIGNALS[signal][0]} ({signal}) [{unit}]"


def comparison_markdown(c: Comparison) -> str:
    """A comparison as a Markdown table: for each metric, 'ours' and 'paper' side by side."""
    head = ["agent", "signal"]
    for m in c.metrics:
        head += [f"{METRIC_LABELS[m]} ours", f"{METRIC_LABELS[m]} paper"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * 2 + "---:|" * (2 * len(c.metrics))]
    for row in c.rows:
        cells = [AGENT_LABELS[row.agent], _signal_label(row.signal, row.unit)]
        for m in c.metrics:
            ours, paper = row.cells[m]
            cells += [fmt(ours, m), fmt(paper, m)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def rich_table(c: Comparison):
    """A comparison as a rich Table (for the terminal)."""
    from rich.table import Table

    table = Table(title=f"{c.label}: {c.scenario} — {c.title}", title_justify="left")
    table.add_column("agent")
    table.add_column("signal")
    for m in c.metrics:
        table.add_column(f"{METRIC_LABELS[m]}\nours", justify="right", style="bold")
        table.add_column(f"{METRIC_LABELS[m]}\npaper", justify="right", style="dim")
    for row in c.rows:
        cells = [AGENT_LABELS[row.agent], f"{SIGNALS[row.signal][0]} [{row.unit}]"]
        for m in c.metrics:
            ours, paper = row.cells[m]
            cells += [fmt(ours, m), fmt(paper, m)]
        table.add_row(*cells)
    return table


def summary_rows(results: dict[str, CaseResult]) -> list[list[str]]:
    """Per case and agent: RMS error of heave, roll, pitch, the cost J and travel saturation."""
    rows = []
    for name, case in results.items():
        for agent in case.metrics:
            rows.append(
                [
                    name,
                    AGENT_LABELS[agent],
                    *(fmt(case.get(agent, s, "rmse")) for s in SIGNALS),
                    f"{case.cost[agent]:.4g}",
                    f"{case.saturated[agent]:.0f}",
                ]
            )
    return rows


SUMMARY_HEAD = ["case", "agent", "heave RMS error [m]", "roll RMS error [rad]", "pitch RMS error [rad]",
                "cost J", "saturated actuator-steps"]  # fmt: skip


# --------------------------------------------------------------------------- figures


def plot_case(case: CaseResult, path: str | Path, seed_index: int = 0) -> Path:
    """Heave, roll and pitch against time for the reference and each agent (the paper's Figs. 11–21)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    styles = {
        "passive": {"color": "0.55", "lw": 1.0},
        "lqr": {"color": "tab:blue", "lw": 1.1},
        "mpc": {"color": "tab:red", "lw": 1.1},
    }
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    any_traj = next(iter(case.runs.values()))
    for ax, (signal, (sym, col, unit)) in zip(axes, SIGNALS.items(), strict=True):
        t = any_traj.t
        ax.plot(t, any_traj.reference[:, seed_index, col], "k--", lw=1.0, label="reference")
        for agent, traj in case.runs.items():
            ax.plot(t, traj.y[:, seed_index, col], label=AGENT_LABELS[agent], **styles[agent])
        ax.set_ylabel(f"{signal} {sym} [{unit}]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", ncol=4, fontsize=8, frameon=False)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{case.name} (paper Fig. {FIGURES.get(case.name, '?')})", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def figure_name(scenario: str) -> str:
    return "paper-" + scenario.replace("/", "-") + ".png"


# --------------------------------------------------------------------------- the report


def _vehicle() -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    from taps_gym.envs import FullCarEnv

    env = FullCarEnv(scenario="flat/step")
    return env.params, np.diag(env.Q), np.diag(env.R)


def _differences(
    results: dict[str, CaseResult], comps: dict[str, Comparison], ablation: list[HoldAblation] | None = None
) -> list[str]:
    """The 'Where we differ, and why' section, with the numbers of this run."""
    params, q, rr = _vehicle()
    g = lambda case, a, s, m: results[case].get(a, s, m)  # noqa: E731
    out: list[str] = []

    if "single-side/zero" in results:
        dz, dr = (
            g("single-side/zero", "passive", "heave", "offset"),
            g("single-side/zero", "passive", "roll", "offset"),
        )
        half_track = params["b_f"] / 2
        amp = [g("single-side/zero", "passive", s, "A") for s in SIGNALS]
        out.append(
            "**Single-side means (Table 6, d).** The paper's passive means, 0.0403 m heave and 0.0672 rad "
            f"roll, cannot come from a 0–0.1 m single-side road under this linear model. Ours are {dz:.4f} m "
            f"and {dr:.4f} rad: the left track's mean is 0.05 m, so half the wheels are raised by 0.05 m "
            f"(heave 0.025 m) and the body rolls by 0.05/B = {0.05 / (2 * half_track):.4f} rad. The paper's "
            f"two means stand in the same ratio as ours ({0.0672 / 0.0403:.3f}; ours 1/(B/2) = {1 / half_track:.3f}), so "
            f"its geometry agrees, but they imply a left-track mean of about {2 * 0.0403:.3f} m, which no "
            "reading of a 0.05 m amplitude gives (docs/model.md §6). The mean is a static offset and does not "
            "change the amplitudes or reductions."
        )
        out.append(
            "**k_s and c_s were fitted to Table 6's passive amplitudes** (docs/model.md §3), so the passive "
            f"rows of Table 6 agree by construction: ours {amp[0]:.5f} m, {amp[1]:.5f} rad roll, "
            f"{amp[2]:.5f} rad pitch against 0.0189, 0.029 and 0.0298. Every other passive number (the sine "
            "road, the ISO road) and every controlled number is a prediction of the model."
        )
    lqr_bits = []
    if "single-side/zero" in results:
        c = comps.get("table7")
        if c is not None:
            red = {(row.agent, row.signal): row.cells["reduction"] for row in c.rows}
            lqr_bits.append(
                "on the single-side road our LQR reduces the amplitudes of roll and pitch by "
                f"{red['lqr', 'roll'][0]:.1f}% and {red['lqr', 'pitch'][0]:.1f}% against the paper's 30.1% and "
                f"39.8%, while the MPC's {red['mpc', 'roll'][0]:.1f}% and {red['mpc', 'pitch'][0]:.1f}% are "
                "close to the paper's 80.3% and 81.2%"
            )
    if "iso-c/zero" in results:
        rl = 100 * metrics.reduction(
            g("iso-c/zero", "lqr", "pitch", "rms"), g("iso-c/zero", "passive", "pitch", "rms")
        )
        lqr_bits.append(f"on the ISO road our LQR reduces pitch RMS by {rl:.1f}% against the paper's 32%")
    if "single-side/zero" in results:
        ml = [
            100
            * metrics.reduction(
                g("single-side/zero", "lqr", s, "offset"), g("single-side/zero", "passive", s, "offset")
            )
            for s in ("heave", "roll")
        ]
        lqr_bits.append(
            f"and it removes the single-side road's mean offset ({ml[0]:.1f}% heave, {ml[1]:.1f}% roll) where "
            "the paper's LQR leaves 12% and 73% of it (87.6% and 27.4% reductions)"
        )
    out.append(
        "**Weights.** Our LQR and MPC use one cost, Bryson's rule (docs/design.md §6): "
        f"Q = diag({', '.join(f'{v:g}' for v in q)}) on [z, z̈, θ, θ̈, φ, φ̈] and R = {rr[0]:g}·I. The "
        "paper's weights (its ρ) are not given. Our weights penalize 5 mm or 5 mrad as much as 0.1 m of "
        "actuator, which evidently gives a much stiffer LQR than the paper's: "
        + "; ".join(lqr_bits)
        + ". Our LQR implements eq. 20's road term through D (frozen w), which cancels the static road "
        "offset; the paper's LQR results look like a controller without that feedforward or with far lighter "
        "weights, and the paper does not say which. So the LQR–MPC gap is smaller in ours than in the paper, "
        "though MPC still wins everywhere (below)."
    )
    if "flat/step" in results:
        c = results["flat/step"]
        sums = {
            "heave": 4.0,
            "roll": 4 * (params["b_f"] / 2) ** 2,
            "pitch": 2 * (params["a"] ** 2 + params["b"] ** 2),
        }
        qq = {"heave": q[0], "pitch": q[2], "roll": q[4]}
        target = {"heave": 0.05, "roll": 0.2, "pitch": 0.1}
        pred = {s: target[s] * qq[s] / (qq[s] + rr[0] * sums[s]) for s in SIGNALS}
        out.append(
            "**Steady-state error of the step (Table 2).** Neither controller has integral action, and the "
            "cost trades tracking error against actuator use, so the final values fall short of the targets "
            "by target·RΣg²/(Q + RΣg²), with g the corner lever of each mode (1 for heave, ±B/2 for roll, "
            f"∓a, ±b for pitch): {pred['heave']:.5f} m, {pred['roll']:.4f} rad and {pred['pitch']:.5f} rad. "
            f"The LQR reaches {c.get('lqr', 'heave', 'final'):.5f} m, {c.get('lqr', 'roll', 'final'):.4f} rad "
            f"and {c.get('lqr', 'pitch', 'final'):.5f} rad, the MPC a hair closer "
            f"({c.get('mpc', 'heave', 'final'):.5f} m, {c.get('mpc', 'roll', 'final'):.4f} rad, "
            f"{c.get('mpc', 'pitch', 'final'):.5f} rad). The paper's Table 3 shows the same kind of shortfall in its LQR pitch amplitude "
            "(0.099 rad for 0.1). Table 2's numbers are missing from the text, so only its prose can be "
            f"compared: the MPC previews the reference over its horizon ({MPC_HORIZON} steps, "
            f"{MPC_HORIZON * c.spec.dt:.2f} s) and has already covered "
            f"{100 * c.get('mpc', 'heave', 'pre_step'):.0f}% of the heave step when the step comes; its "
            f"overshoot ({c.get('mpc', 'heave', 'overshoot'):.2f}% heave) is larger than the frozen LQR's "
            f"({c.get('lqr', 'heave', 'overshoot'):.2f}%), the reverse of the paper's statement."
        )
    if "flat/sine" in results:
        c = results["flat/sine"]
        lag = {a: -c.get(a, "heave", "phase") / math.pi * 1000 for a in ("lqr", "mpc")}
        sse = max(c.get(a, s, "sse") for a in ("lqr", "mpc") for s in SIGNALS)
        out.append(
            "**Phase of the sine references (Tables 3, 5, 8, 10).** Each row of these tables prints one π, "
            "which belongs to the ω column (the references are sin(πt)); so we read φ in plain radians. "
            "(docs/model.md reads φ as a multiple of π instead, i.e. lags of 33–76 ms; that reading multiplies "
            "every paper φ here by π.) Our frozen LQR treats the reference as constant over the future from "
            "y_d(k+1) on, as eq. 22's b(k+1) does, and lags it by "
            f"{lag['lqr']:.1f} ms in heave (φ = {c.get('lqr', 'heave', 'phase'):.4f} rad); holding y_d(k) "
            "instead, as an earlier version did, costs one more sample (10 ms: 55.8 ms of heave lag). Our MPC sees "
            f"the reference {MPC_HORIZON} steps ahead and tracks it with a lag of {lag['mpc']:.2f} ms (none), so it "
            "does not show the paper's 'MPC lags more than LQR'. The paper's MPC lags by a nearly constant "
            "−0.0757 rad in heave and −0.0726 rad in pitch in every case, which suggests that its MPC did not "
            "use the reference preview E_d(k+i) that eq. 26 writes."
        )
        out.append(
            "**SSE.** Our plant is linear and noise-free, and the fit window (5–15 s) starts after the "
            "transients, so on the flat cases and the periodic roads with a zero reference the response is an "
            f"exact sinusoid and the SSE is round-off (at most {sse:.2g} on flat/sine). The paper's SSEs "
            "(10⁻⁷–10⁻⁴ in Tables 3 and 6) must come from something outside a linear model (its Simscape/Simulink solver, "
            "a different window); the text does not say. The SSE also scales with the number of samples, "
            "which the paper does not give (ours: 1001 per fit at 10 ms). Where a road disturbs a sine "
            "reference (Tables 5, 8, 10) the SSE is the road's residual, and MPC's is the smaller one, as in "
            "the paper."
        )
    if "sine/zero" in results:
        red = {
            a: [
                100 * metrics.reduction(g("sine/zero", a, s, "A"), g("sine/zero", "passive", s, "A"))
                for s in ("heave", "pitch")
            ]
            for a in ("lqr", "mpc")
        }
        out.append(
            "**Sine road (Table 4).** Only the reductions survive in the text. Heave agrees closely "
            f"(LQR {red['lqr'][0]:.1f}% vs 89.4%, MPC {red['mpc'][0]:.1f}% vs 93.2%). Pitch does not: ours "
            f"(LQR {red['lqr'][1]:.1f}%, MPC {red['mpc'][1]:.1f}%) lie between the paper's 41.5% and 92.5%, "
            "with a smaller LQR–MPC gap. With a 1.3 m wheelbase and a 0.75 m wavelength the rear wheels lag "
            "the front by 1.73 periods, so this road drives pitch hard (passive amplitude "
            f"{g('sine/zero', 'passive', 'pitch', 'A'):.4f} rad, against {g('sine/zero', 'passive', 'heave', 'A'):.4f} m "
            "of heave). The LQR gap is the weights' (above); what caps our MPC is the road's timing in its "
            "model (see *Plant road hold* below). Roll is exactly 0 on this road (identical tracks)."
        )
    if "iso-c/zero" in results:
        c = results["iso-c/zero"]
        ph, pp = c.per_seed["passive"]["heave"]["rms"], c.per_seed["passive"]["pitch"]["rms"]
        road = float(
            np.mean(
                metrics.rms(
                    c.runs["passive"].road[(c.runs["passive"].t >= c.spec.fit_window[0]), :, 0], axis=0
                )
            )
        )
        mh = 100 * metrics.reduction(c.get("mpc", "heave", "rms"), c.get("passive", "heave", "rms"))
        out.append(
            "**ISO class C road (Table 9).** Our passive RMS, "
            f"{ph.mean():.4f} m heave and {pp.mean():.4f} rad pitch"
            + (
                f" (seed range {ph.min():.4f}–{ph.max():.4f} m and {pp.min():.4f}–{pp.max():.4f} rad over {ph.size} seeds)"
                if ph.size > 1
                else " (1 seed)"
            )
            + ", is about half the paper's 0.0268 m and 0.0122 rad; the "
            f"heave/pitch ratio agrees ({ph.mean() / pp.mean():.2f} vs {0.0268 / 0.0122:.2f}). At 1 m/s the car "
            "follows the long wavelengths, so passive heave RMS is close to the road's own RMS over the window "
            f"({road:.4f} m, below the class-C σ of 0.019 m because a 55 m window holds little of the road's "
            "long-wave variance). The paper does not give its road's length, seed or generator scaling; its "
            "level implies a rougher realization. We kept the class-C road of docs/design.md §3 and did not tune it. "
            f"The reductions are stronger in ours (MPC heave {mh:.1f}% vs 98%), for the weights' reason above."
        )
    sat = {n: results[n].saturated for n in results if any(v > 0 for v in results[n].saturated.values())}
    if sat:
        items = ", ".join(
            f"{n} (LQR {v.get('lqr', 0):.0f}, MPC {v.get('mpc', 0):.0f})" for n, v in sat.items()
        )
        out.append(
            "**Actuator travel.** The combined step reference needs 0.235 m at the rear-left actuator "
            f"(0.05 + 0.65·0.1 + 0.6·0.2), the sine reference as much at its peak, and a road on top pushes a "
            f"corner past the ±{params['travel_limit']:g} m travel limit. The plant then holds the actuator at "
            f"its stop for some actuator-steps per episode: {items}. The MPC constrains the demand u, not "
            "the filtered extension u', so it can overshoot the stop briefly too. The paper's Simulink model "
            "has no stated travel limit; this is where its step and sine cases on roads can differ from ours."
        )
    hold = {ab.scenario: ab for ab in (ablation or [])}
    if "single-side/zero" in hold:
        r = hold["single-side/zero"].reductions
        gap = max(abs(r["foh"]["mpc"]["roll"] - 80.3), abs(r["foh"]["mpc"]["pitch"] - 81.2))
        trip = lambda hd, a: "/".join(f"{r[hd][a][sig]:.1f}" for sig in SIGNALS if sig in r[hd][a])  # noqa: E731
        out.append(
            "**Plant road hold, and what limits our reductions.** Our plant integrates the road with "
            "first-order hold (exact for a piecewise-linear road; docs/design.md §2), while the controllers' internal "
            "model holds it constant over each sample (eq. 9), as the paper's controllers do; the paper's "
            "Simulink plant sees a continuous road, which FOH matches. That half-sample (5 ms) disagreement "
            "about the road's timing is what limits our controllers on the periodic roads. With a ZOH plant "
            '(`road_hold="zoh"`, the paper-literal eq. 9, which matches the controllers\' model exactly) the '
            f"heave/roll/pitch amplitude reductions on the single-side road rise from {trip('foh', 'mpc')}% to "
            f"{trip('zoh', 'mpc')}% for the MPC and from {trip('foh', 'lqr')}% to {trip('zoh', 'lqr')}% for "
            f"the LQR (table above). Under FOH our MPC's roll and pitch reductions sit within {gap:.1f} points "
            "of the paper's 80.3% and 81.2%, consistent with a continuous plant driven by eq. 9 controllers, "
            "as in the paper. On the sine road the paper's MPC pitch reduction (92.5%) lies between our FOH and "
            "ZOH values; the text gives nothing more to tell why. We keep FOH (docs/design.md §2) and show ZOH only as this diagnosis; nothing was tuned."
        )
    else:
        out.append(
            "**Plant road hold.** Our plant integrates the road with first-order hold (exact for a piecewise-"
            "linear road; docs/design.md §2), while the controllers' internal model holds it constant over each sample "
            "(eq. 9), as the paper's controllers do. The paper's Simulink plant sees a continuous road, which "
            "FOH matches."
        )
    out.append(
        "**MPC equations.** Our MPC is the condensed QP of eqs. 23–30 with the errata fixed (docs/model.md "
        "§12): C_q and C_e carry the same factor 2 (taken literally, eq. 30 doubles the control), M holds the "
        "powers of A_d and N a zero first block row (eq. 28), and the reference term is E(k+i) (eq. 26). "
        f"Horizon N = {MPC_HORIZON} ({MPC_HORIZON / 100:.2f} s at 10 ms) with the road and reference previews "
        "from the observation; box constraints on the actuator travel. The LQR's frozen mode takes eq. 22's "
        "b(k+1) from y_d(k+1) and w(k+1). **These tables use the paper-literal controllers** "
        "(`lqr:road_model=zoh`, `mpc:road_model=zoh`); the leaderboard's default `lqr` and `mpc` model the "
        "road as the plant integrates it (FOH) and are stronger on the periodic roads."
    )
    out.append(
        "**Not reproduced here.** §4.1.5 (Simscape, Table 11) runs on the nonlinear plant in its own section "
        "below; §4.2 (Tables 12–13) is the real car, which is the deploy path's business."
    )
    return out


# --------------------------------------------------------------------------- §4.1.5, Table 11

#: Table 11 (Simscape, sine road 0.05 m / 1 m, reference 0): (peak, RMS) of roll [rad] and lateral
#: acceleration [m/s²] for each agent, as printed.
PAPER_TABLE11: dict[str, dict[str, tuple[float, float]]] = {
    "passive": {"roll": (0.0016, 7.3283e-4), "lateral_acc": (1.3573, 0.2608)},
    "lqr": {"roll": (7.0566e-4, 2.8505e-4), "lateral_acc": (1.2219, 0.1478)},
    "mpc": {"roll": (6.1541e-4, 1.3936e-4), "lateral_acc": (1.0336, 0.1516)},
}
TABLE11_CASES = {
    "sine/zero": "both tracks (the paper's road)",
    "single-side/zero": "left track only",
}


@dataclass
class Table11Row:
    """Peak and RMS roll and lateral acceleration of one agent on the nonlinear plant."""

    case: str
    agent: str
    roll_peak: float
    roll_rms: float
    lat_peak: float
    lat_rms: float


def table11(seeds: int = 1, duration: float = 15.0, fit_start: float = 5.0) -> list[Table11Row]:
    """The Table 11 analogue: the 0.05 m, 1 m-wavelength sine road at 1 m/s, reference 0, nonlinear plant.

    Run on the paper's two-track road and on a one-track version of it: our plant has no
    lateral tyre forces, yaw or steering, so a two-track road excites no roll at all and the
    lateral acceleration (eq. 11, a_y = (g + z̈)·cos θ·sin φ) stays exactly zero there.
    """
    rows = []
    for name in TABLE11_CASES:
        spec = ScenarioSpec(
            name=name,
            duration=duration,
            fit_window=(fit_start, duration),
            seeds=seeds,
            road_options={"amplitude": 0.05, "wavelength": 1.0},
        )
        for agent in AGENTS:
            policy = None
            if agent != "passive":
                from taps_gym import agents as agent_classes

                cls = agent_classes.LQR if agent == "lqr" else agent_classes.MPC
                policy = cls.from_env(
                    spec.make_vec(num_envs=seeds, plant="nonlinear"), **PAPER_AGENT_OPTIONS[agent]
                )
            traj = rollout(spec, policy, list(range(seeds)), plant="nonlinear")
            mask = traj.t >= fit_start
            roll = traj.y[mask, :, 4]
            lat = traj.lateral_acc[mask]
            rows.append(
                Table11Row(
                    name,
                    agent,
                    float(metrics.peak(roll, axis=0).mean()),
                    float(metrics.rms(roll, axis=0).mean()),
                    float(metrics.peak(lat, axis=0).mean()),
                    float(metrics.rms(lat, axis=0).mean()),
                )
            )
    return rows


TABLE11_HEAD = ["road", "agent", "roll peak [rad]", "roll RMS [rad]", "a_y peak [m/s²]", "a_y RMS [m/s²]"]


def table11_rows(rows: list[Table11Row]) -> list[list[str]]:
    """Our rows with the reduction against passive, then the paper's."""
    out = []
    for r in rows:
        base = next(x for x in rows if x.case == r.case and x.agent == "passive")

        def cell(v: float, b: float, agent: str = r.agent) -> str:
            if agent == "passive" or b == 0:
                return f"{v:.4g}"
            return f"{v:.4g} ({100 * metrics.reduction(v, b):.1f}%)"

        out.append(
            [
                f"{r.case} ({TABLE11_CASES[r.case]})",
                AGENT_LABELS[r.agent],
                cell(r.roll_peak, base.roll_peak),
                cell(r.roll_rms, base.roll_rms),
                cell(r.lat_peak, base.lat_peak),
                cell(r.lat_rms, base.lat_rms),
            ]
        )
    for agent, vals in PAPER_TABLE11.items():
        p = PAPER_TABLE11["passive"]

        def pcell(key: str, i: int, vals=vals, agent=agent, p=p) -> str:
            v = vals[key][i]
            return (
                f"{v:.4g}"
                if agent == "passive"
                else f"{v:.4g} ({100 * metrics.reduction(v, p[key][i]):.1f}%)"
            )

        out.append(
            [
                "paper, Simscape",
                AGENT_LABELS[agent],
                pcell("roll", 0),
                pcell("roll", 1),
                pcell("lateral_acc", 0),
                pcell("lateral_acc", 1),
            ]
        )
    return out


def table11_markdown(rows: list[Table11Row]) -> str:
    """The Table 11 section of the report."""
    lines = [
        "## §4.1.5, Table 11: the nonlinear plant",
        "",
        "The 0.05 m, 1 m-wavelength sine road at 1 m/s with reference 0, on the nonlinear plant "
        '(`plant="nonlinear"`: large-angle kinematics, unilateral tyres, end stops, actuator limits). '
        "Reductions against passive in brackets. The controllers use the nominal linear model.",
        "",
        "| " + " | ".join(TABLE11_HEAD) + " |",
        "|---|---|" + "---:|" * (len(TABLE11_HEAD) - 2),
    ]
    lines += ["| " + " | ".join(r) + " |" for r in table11_rows(rows)]
    lines += [
        "",
        "**Why ours differs.** On the paper's road both tracks rise together, so our car does not roll at all "
        "and its lateral acceleration, a_y = (g + z̈)·cos θ·sin φ (eq. 11 with yaw held), is exactly zero. "
        "The paper's Simscape model rolls by 1.6 mrad and reaches 1.36 m/s² of lateral acceleration "
        "there: that needs effects our plant leaves out (lateral tyre forces, yaw and steering, an asymmetric "
        "body). The one-track version shows the mechanism our plant does have: roll tilts gravity into the "
        "body's lateral axis, and both controllers cut the roll, and with it the lateral acceleration, "
        "by far more than the paper's 10–24 % peak reductions.",
        "",
    ]
    return "\n".join(lines)


def render_markdown(
    results: dict[str, CaseResult],
    comps: list[Comparison],
    claims: list[Claim],
    statements: list[Statement],
    figures: dict[str, str] | None = None,
    runtime_s: float | None = None,
    quick: bool = False,
    ablation: list[HoldAblation] | None = None,
) -> str:
    """The report ``docs/paper-reproduction.md``."""
    figures = figures or {}
    by_key = {c.key: c for c in comps}
    seeds = sorted({len(next(iter(c.runs.values())).seeds) for c in results.values()})
    L: list[str] = []
    L.append("# Reproducing the paper's simulations (§4.1)")
    L.append("")
    L.append(
        "Generated by `taps paper` (`taps_gym.paper`); do not edit by hand. It runs the paper's simulated "
        "cases from the `paper` suite (`suites/paper.toml` of the package data) with the passive car, our LQR (frozen "
        f"y_d and w, the default) and our MPC (horizon {MPC_HORIZON}), and sets our numbers next to the ones "
        "published in Jia et al., Tables 2–10. Paper symbols: D_V is heave z, A_R roll φ, A_P pitch θ."
    )
    L.append("")
    L.append(
        f"- Seeds per case: {', '.join(map(str, seeds))} (the roads `sine` and `single-side` are deterministic; "
        "seeds matter only on the ISO road). Numbers are seed means."
    )
    L.append("- Sample time 10 ms; each case's metrics use its fit window (5–15 s on the 15 s cases, 0–15 s for "
             "flat/step, 5–60 s on the 60 s ISO RMS case).")  # fmt: skip
    L.append("- Sine fits: `metrics.sine_fit`, y ≈ A sin(ωt + φ) + d by least squares, t from the start of the "
             "episode. ω is fixed at the road's 8.377 rad/s for the zero references on the sine and single-side "
             "roads, and fitted freely for the sine references (the paper's ω = π).")  # fmt: skip
    L.append("- Steps (at t = 1 s): final value = mean of the last 10% of the window, overshoot in % of the "
             "step, settling = last exit from the ±2% band, from the step; 'never' when it does not settle.")  # fmt: skip
    L.append("- Reductions: 1 − |active|/|passive| of the fitted amplitude (Tables 4, 7) or RMS (Table 9).")
    L.append("- A '–' is a value the paper's text does not give. Cost J = Σ eᵀQe + uᵀRu over the episode.")
    if runtime_s is not None:
        L.append(f"- Runtime of this run: {runtime_s:.1f} s.")
    if quick:
        L.append("- **Quick run** (`--quick`): 1 seed per case and no figures.")
    L.append("")

    L.append("## The paper's claims")
    L.append("")
    for cl in claims:
        L.append(f"**{cl.text}: {'holds' if cl.holds else 'does NOT hold'}.**")
        L.append("")
        L.append("| case | holds | numbers (ours; RMS errors over the fit window) |")
        L.append("|---|---|---|")
        for case, ok, txt in cl.details:
            L.append(f"| {case} | {'yes' if ok else '**no**'} | {txt} |")
        L.append("")
    L.append(
        "'Beats' means a lower episode cost J and a lower RMS tracking error in every excited channel "
        "(roll is not excited by the two-track sine and ISO roads), seed means."
    )
    L.append("")
    if statements:
        L.append("### Finer statements of the paper's prose")
        L.append("")
        L.append("| § | paper | ours | agrees |")
        L.append("|---|---|---|---|")
        for s in statements:
            agree = "–" if s.agrees is None else ("yes" if s.agrees else "no")
            L.append(f"| {s.section} | {s.paper} | {s.ours} | {agree} |")
        L.append("")

    L.append("## Comparison, case by case")
    L.append("")
    for name in results:
        keys = [k for k, t in PAPER_TABLES.items() if t.scenario == name]
        L.append(f"### {name} (Fig. {FIGURES.get(name, '?')})")
        L.append("")
        for k in keys:
            c = by_key.get(k)
            if c is None:
                continue
            L.append(f"**{c.label}.** {c.title}.")
            L.append("")
            L.append(comparison_markdown(c))
            L.append("")
            if c.note:
                L.append(f"*{c.note}*")
                L.append("")
        if name in figures:
            L.append(f"![{name}]({figures[name]})")
            L.append("")

    L.append("## Tracking error and cost, all cases")
    L.append("")
    L.append("| " + " | ".join(SUMMARY_HEAD) + " |")
    L.append("|---|---|" + "---:|" * (len(SUMMARY_HEAD) - 2))
    for row in summary_rows(results):
        L.append("| " + " | ".join(row) + " |")
    L.append("")
    L.append("Saturated actuator-steps: steps × actuators held at the ±0.25 m travel limit, per episode.")
    L.append("")

    if ablation:
        L.append("## Diagnosis: the plant's road hold")
        L.append("")
        L.append(
            "Amplitude reductions [%] against passive on the periodic roads with a zero reference, with the "
            "plant's road under first-order hold (our default, as above) and under zero-order hold (eq. 9, the "
            "controllers' own model). The controllers are the same in both columns."
        )
        L.append("")
        L.append("| " + " | ".join(ABLATION_HEAD) + " |")
        L.append("|---|---|" + "---:|" * (len(ABLATION_HEAD) - 2))
        for row in ablation_rows(ablation):
            L.append("| " + " | ".join(row) + " |")
        L.append("")

    L.append("## Where we differ, and why")
    L.append("")
    for para in _differences(results, by_key, ablation):
        L.append(para)
        L.append("")
    return "\n".join(L).rstrip() + "\n"


# --------------------------------------------------------------------------- the whole run


@dataclass
class Reproduction:
    """Everything ``taps paper`` computed and wrote."""

    results: dict[str, CaseResult]
    comparisons: list[Comparison]
    claims: list[Claim]
    statements: list[Statement]
    ablation: list[HoldAblation]
    table11: list[Table11Row]
    markdown: Path | None
    figures: dict[str, Path] = field(default_factory=dict)
    runtime_s: float = 0.0


def reproduce(
    out: str | Path | None = "docs",
    quick: bool = False,
    suite: str | Suite = "paper",
    scenarios: Iterable[str] | None = None,
    on_step: Callable[[str, str, int, int], None] | None = None,
) -> Reproduction:
    """Run the cases, compare, check the claims, plot (unless ``quick``) and write the report.

    ``quick`` uses 1 seed and no figures. ``out`` None writes nothing.
    """
    t0 = time.perf_counter()
    results = run_cases(suite, seeds=1 if quick else None, scenarios=scenarios, on_step=on_step)
    comps = compare(results)
    claims = check_claims(results)
    statements = paper_statements(results)
    ablation = road_hold_ablation(results)
    t11 = table11(seeds=1)
    figures: dict[str, Path] = {}
    md_path = None
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        if not quick:
            for name, case in results.items():
                figures[name] = plot_case(case, out / "figures" / figure_name(name))
        runtime = time.perf_counter() - t0
        md_path = out / "paper-reproduction.md"
        rel = {n: p.relative_to(out).as_posix() for n, p in figures.items()}
        text = render_markdown(results, comps, claims, statements, rel, runtime, quick, ablation)
        md_path.write_text(text.rstrip("\n") + "\n\n" + table11_markdown(t11))
    return Reproduction(
        results, comps, claims, statements, ablation, t11, md_path, figures, time.perf_counter() - t0
    )
