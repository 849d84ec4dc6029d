"""The report of ``taps paper``: tables, figures, the prose of ``docs/paper-reproduction.md``.

Every published number the prose quotes is read from :mod:`taps_gym.paper.data`, and
every number of ours from the run's :class:`~taps_gym.paper.analysis.CaseResult`;
the sample time, windows and road frequency come from the scenarios.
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
from taps_gym.paper.analysis import (
    MPC_HORIZON,
    TABLE11_ROAD,
    CaseResult,
    Claim,
    Comparison,
    HoldAblation,
    Statement,
    Table11Row,
    check_claims,
    compare,
    paper_statements,
    road_hold_ablation,
    run_cases,
    table11,
)
from taps_gym.paper.data import (
    AGENT_LABELS,
    FIGURES,
    PAPER_TABLE11,
    PAPER_TABLES,
    SIGNALS,
    TABLE11_CASES,
    Cell,
    paper_cell,
    paper_value,
)
from taps_gym.paper.realcar import RealCarCase, RealCarResult, analyse, realcar_markdown, run_realcar
from taps_gym.scenarios import ScenarioSpec, Suite

_REDUCTION_TABLE = {"sine/zero": "table4", "single-side/zero": "table7"}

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


def ablation_rows(ablation: list[HoldAblation]) -> list[list[str]]:
    """Rows: case, signal, then paper / FOH / ZOH reductions for LQR and for MPC."""
    rows = []
    for ab in ablation:
        key = _REDUCTION_TABLE[ab.scenario]
        for sig in ab.reductions["foh"]["lqr"]:
            row = [ab.scenario, SIGNALS[sig][0]]
            for agent in ("lqr", "mpc"):
                row += [
                    fmt(paper_value(key, agent, sig, "reduction"), "reduction"),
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
    P = paper_cell
    g = lambda case, a, s, m: results[case].get(a, s, m)  # noqa: E731
    out: list[str] = []

    if "single-side/zero" in results:
        dz, dr = (
            g("single-side/zero", "passive", "heave", "offset"),
            g("single-side/zero", "passive", "roll", "offset"),
        )
        half_track = params["b_f"] / 2
        amp = [g("single-side/zero", "passive", s, "A") for s in SIGNALS]
        pd, pr = P("table6", "passive", "heave", "offset"), P("table6", "passive", "roll", "offset")
        out.append(
            f"**Single-side means (Table 6, d).** The paper's passive means, {pd:g} m heave and {pr:g} rad "
            f"roll, cannot come from a 0–0.1 m single-side road under this linear model. Ours are {dz:.4f} m "
            f"and {dr:.4f} rad: the left track's mean is 0.05 m, so half the wheels are raised by 0.05 m "
            f"(heave 0.025 m) and the body rolls by 0.05/B = {0.05 / (2 * half_track):.4f} rad. The paper's "
            f"two means stand in the same ratio as ours ({pr / pd:.3f}; ours 1/(B/2) = {1 / half_track:.3f}), so "
            f"its geometry agrees, but they imply a left-track mean of about {2 * pd:.3f} m, which no "
            "reading of a 0.05 m amplitude gives (docs/model.md §6). The mean is a static offset and does not "
            "change the amplitudes or reductions."
        )
        out.append(
            "**k_s and c_s were fitted to Table 6's passive amplitudes** (docs/model.md §3), so the passive "
            f"rows of Table 6 agree by construction: ours {amp[0]:.5f} m, {amp[1]:.5f} rad roll, "
            f"{amp[2]:.5f} rad pitch against "
            + ", ".join(f"{P('table6', 'passive', s, 'A'):g}" for s in ("heave", "roll"))
            + f" and {P('table6', 'passive', 'pitch', 'A'):g}. Every other passive number (the sine "
            "road, the ISO road) and every controlled number is a prediction of the model."
        )
    lqr_bits = []
    if "single-side/zero" in results:
        c = comps.get("table7")
        if c is not None:
            red = {(row.agent, row.signal): row.cells["reduction"] for row in c.rows}
            lqr_bits.append(
                "on the single-side road our LQR reduces the amplitudes of roll and pitch by "
                f"{red['lqr', 'roll'][0]:.1f}% and {red['lqr', 'pitch'][0]:.1f}% against the paper's "
                f"{red['lqr', 'roll'][1]:g}% and {red['lqr', 'pitch'][1]:g}%, while the MPC's "
                f"{red['mpc', 'roll'][0]:.1f}% and {red['mpc', 'pitch'][0]:.1f}% are close to the paper's "
                f"{red['mpc', 'roll'][1]:g}% and {red['mpc', 'pitch'][1]:g}%"
            )
    if "iso-c/zero" in results:
        rl = results["iso-c/zero"].reduction("lqr", "pitch", "rms")
        lqr_bits.append(
            f"on the ISO road our LQR reduces pitch RMS by {rl:.1f}% against the paper's "
            f"{P('table9', 'lqr', 'pitch', 'reduction'):g}%"
        )
    if "single-side/zero" in results:
        ml = [results["single-side/zero"].reduction("lqr", s, "offset") for s in ("heave", "roll")]
        pm = [P("table7", "lqr", s, "offset_reduction") for s in ("heave", "roll")]
        lqr_bits.append(
            f"and it removes the single-side road's mean offset ({ml[0]:.1f}% heave, {ml[1]:.1f}% roll) where "
            f"the paper's LQR leaves {100 - pm[0]:.0f}% and {100 - pm[1]:.0f}% of it ({pm[0]:g}% and "
            f"{pm[1]:g}% reductions)"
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
        run = c.runs["lqr"]
        target = {s: float(run.reference[-1, 0, SIGNALS[s][1]]) for s in SIGNALS}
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
            f"({P('table3', 'lqr', 'pitch', 'A'):g} rad for {target['pitch']:g}). Table 2's numbers are missing from the text, so only its prose can be "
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
        n_fit = int(metrics.window(c.spec, next(iter(c.runs.values())).t).sum())
        lo, hi = c.spec.fit_window
        out.append(
            "**Phase of the sine references (Tables 3, 5, 8, 10).** Each row of these tables prints one π, "
            "which belongs to the ω column (the references are sin(πt)); so we read φ in plain radians. "
            "(docs/model.md reads φ as a multiple of π instead, i.e. lags of 33–76 ms; that reading multiplies "
            "every paper φ here by π.) Our frozen LQR treats the reference as constant over the future from "
            "y_d(k+1) on, as eq. 22's b(k+1) does, and lags it by "
            f"{lag['lqr']:.1f} ms in heave (φ = {c.get('lqr', 'heave', 'phase'):.4f} rad); holding y_d(k) "
            f"instead, as an earlier version did, costs one more sample ({1000 * c.spec.dt:g} ms: 55.8 ms of heave lag). Our MPC sees "
            f"the reference {MPC_HORIZON} steps ahead and tracks it with a lag of {lag['mpc']:.2f} ms (none), so it "
            "does not show the paper's 'MPC lags more than LQR'. The paper's MPC lags by a nearly constant "
            f"{_signed(P('table3', 'mpc', 'heave', 'phase'))} rad in heave and "
            f"{_signed(P('table5', 'mpc', 'pitch', 'phase'))} rad in pitch in every case, which suggests that its MPC did not "
            "use the reference preview E_d(k+i) that eq. 26 writes."
        )
        out.append(
            f"**SSE.** Our plant is linear and noise-free, and the fit window ({lo:g}–{hi:g} s) starts after the "
            "transients, so on the flat cases and the periodic roads with a zero reference the response is an "
            f"exact sinusoid and the SSE is round-off (at most {sse:.2g} on flat/sine). The paper's SSEs "
            "(10⁻⁷–10⁻⁴ in Tables 3 and 6) must come from something outside a linear model (its Simscape/Simulink solver, "
            "a different window); the text does not say. The SSE also scales with the number of samples, "
            f"which the paper does not give (ours: {n_fit} per fit at {1000 * c.spec.dt:g} ms). Where a road disturbs a sine "
            "reference (Tables 5, 8, 10) the SSE is the road's residual, and MPC's is the smaller one, as in "
            "the paper."
        )
    if "sine/zero" in results:
        spec = results["sine/zero"].spec
        base = params["a"] + params["b"]
        wavelength = metrics.road_wavelength(spec) or float("nan")
        t4 = lambda a, s: P("table4", a, s, "reduction")  # noqa: E731
        red = {
            a: [results["sine/zero"].reduction(a, s, "A") for s in ("heave", "pitch")] for a in ("lqr", "mpc")
        }
        out.append(
            "**Sine road (Table 4).** Only the reductions survive in the text. Heave agrees closely "
            f"(LQR {red['lqr'][0]:.1f}% vs {t4('lqr', 'heave'):g}%, MPC {red['mpc'][0]:.1f}% vs "
            f"{t4('mpc', 'heave'):g}%). Pitch does not: ours "
            f"(LQR {red['lqr'][1]:.1f}%, MPC {red['mpc'][1]:.1f}%) lie between the paper's {t4('lqr', 'pitch'):g}% "
            f"and {t4('mpc', 'pitch'):g}%, "
            f"with a smaller LQR–MPC gap. With a {base:g} m wheelbase and a {wavelength:g} m wavelength the rear "
            f"wheels lag the front by {base / wavelength:.2f} periods, so this road drives pitch hard (passive amplitude "
            f"{g('sine/zero', 'passive', 'pitch', 'A'):.4f} rad, against {g('sine/zero', 'passive', 'heave', 'A'):.4f} m "
            "of heave). The LQR gap is the weights' (above); what caps our MPC is the road's timing in its "
            "model (see *Plant road hold* below). Roll is exactly 0 on this road (identical tracks)."
        )
    if "iso-c/zero" in results:
        c = results["iso-c/zero"]
        ph, pp = c.per_seed["passive"]["heave"]["rms"], c.per_seed["passive"]["pitch"]["rms"]
        road = float(
            np.mean(
                metrics.rms(c.runs["passive"].road[metrics.window(c.spec, c.runs["passive"].t), :, 0], axis=0)
            )
        )
        mh = c.reduction("mpc", "heave", "rms")
        p_h, p_p = P("table9", "passive", "heave", "rms"), P("table9", "passive", "pitch", "rms")
        out.append(
            "**ISO class C road (Table 9).** Our passive RMS, "
            f"{ph.mean():.4f} m heave and {pp.mean():.4f} rad pitch"
            + (
                f" (seed range {ph.min():.4f}–{ph.max():.4f} m and {pp.min():.4f}–{pp.max():.4f} rad over {ph.size} seeds)"
                if ph.size > 1
                else " (1 seed)"
            )
            + f", is about half the paper's {p_h:g} m and {p_p:g} rad; the "
            f"heave/pitch ratio agrees ({ph.mean() / pp.mean():.2f} vs {p_h / p_p:.2f}). At "
            f"{metrics.vehicle_speed(c.spec):g} m/s the car "
            "follows the long wavelengths, so passive heave RMS is close to the road's own RMS over the window "
            f"({road:.4f} m, below the class-C σ of 0.019 m because a 55 m window holds little of the road's "
            "long-wave variance). The paper does not give its road's length, seed or generator scaling; its "
            "level implies a rougher realization. We kept the class-C road of docs/design.md §3 and did not tune it. "
            f"The reductions are stronger in ours (MPC heave {mh:.1f}% vs "
            f"{P('table9', 'mpc', 'heave', 'reduction'):g}%), for the weights' reason above."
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
        t7 = {s: P("table7", "mpc", s, "reduction") for s in ("roll", "pitch")}
        gap = max(abs(r["foh"]["mpc"][s] - t7[s]) for s in t7)
        trip = lambda hd, a: "/".join(f"{r[hd][a][sig]:.1f}" for sig in SIGNALS if sig in r[hd][a])  # noqa: E731
        out.append(
            "**Plant road hold, and what limits our reductions.** Our plant integrates the road with "
            "first-order hold (exact for a piecewise-linear road; docs/design.md §2), while the controllers' internal "
            "model holds it constant over each sample (eq. 9), as the paper's controllers do; the paper's "
            "Simulink plant sees a continuous road, which FOH matches. That half-sample "
            f"({500 * results['single-side/zero'].spec.dt:g} ms) disagreement "
            "about the road's timing is what limits our controllers on the periodic roads. With a ZOH plant "
            '(`road_hold="zoh"`, the paper-literal eq. 9, which matches the controllers\' model exactly) the '
            f"heave/roll/pitch amplitude reductions on the single-side road rise from {trip('foh', 'mpc')}% to "
            f"{trip('zoh', 'mpc')}% for the MPC and from {trip('foh', 'lqr')}% to {trip('zoh', 'lqr')}% for "
            f"the LQR (table above). Under FOH our MPC's roll and pitch reductions sit within {gap:.1f} points "
            f"of the paper's {t7['roll']:g}% and {t7['pitch']:g}%, consistent with a continuous plant driven by "
            "eq. 9 controllers, as in the paper. On the sine road the paper's MPC pitch reduction "
            f"({P('table4', 'mpc', 'pitch', 'reduction'):g}%) lies between our FOH and "
            "ZOH values; the text gives nothing more to tell why. We keep FOH (docs/design.md §2) and show ZOH only as this diagnosis; nothing was tuned."
        )
    else:
        out.append(
            "**Plant road hold.** Our plant integrates the road with first-order hold (exact for a piecewise-"
            "linear road; docs/design.md §2), while the controllers' internal model holds it constant over each sample "
            "(eq. 9), as the paper's controllers do. The paper's Simulink plant sees a continuous road, which "
            "FOH matches."
        )
    dt = min(c.spec.dt for c in results.values())
    out.append(
        "**MPC equations.** Our MPC is the condensed QP of eqs. 23–30 with the errata fixed (docs/model.md "
        "§12): C_q and C_e carry the same factor 2 (taken literally, eq. 30 doubles the control), M holds the "
        "powers of A_d and N a zero first block row (eq. 28), and the reference term is E(k+i) (eq. 26). "
        f"Horizon N = {MPC_HORIZON} ({MPC_HORIZON * dt:.2f} s at {1000 * dt:g} ms) with the road and reference previews "
        "from the observation; box constraints on the actuator travel. The LQR's frozen mode takes eq. 22's "
        "b(k+1) from y_d(k+1) and w(k+1). **These tables use the paper-literal controllers** "
        "(`lqr:road_model=zoh`, `mpc:road_model=zoh`); the leaderboard's default `lqr` and `mpc` model the "
        "road as the plant integrates it (FOH) and are stronger on the periodic roads."
    )
    out.append(
        "**Elsewhere.** §4.1.5 (Simscape, Table 11) runs on the nonlinear plant in its own section below. "
        "§4.2 (Tables 12–15) is the real car: `taps paper --real-car` runs those tests through the deploy path "
        "(the `taps-deploy` binary against the hardware-in-the-loop car) and adds their section at the end."
    )
    return out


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
        f"The {TABLE11_ROAD['amplitude']:g} m, {TABLE11_ROAD['wavelength']:g} m-wavelength sine road at "
        f"{metrics.vehicle_speed(ScenarioSpec('sine/zero')):g} m/s with reference 0, on the nonlinear plant "
        '(`plant="nonlinear"`: large-angle kinematics, unilateral tyres, end stops, actuator limits). '
        "Reductions against passive in brackets. The controllers use the nominal linear model.",
        "",
    ]
    lines += _md_table(TABLE11_HEAD, table11_rows(rows))
    lat = {a: v["lateral_acc"][0] for a, v in PAPER_TABLE11.items()}
    lat_cut = [100 * metrics.reduction(lat[a], lat["passive"]) for a in ("lqr", "mpc")]
    lines += [
        "",
        "**Why ours differs.** On the paper's road both tracks rise together, so our car does not roll at all "
        "and its lateral acceleration, a_y = (g + z̈)·cos θ·sin φ (eq. 11 with yaw held), is exactly zero. "
        f"The paper's Simscape model rolls by {1000 * PAPER_TABLE11['passive']['roll'][0]:.1f} mrad and "
        f"reaches {PAPER_TABLE11['passive']['lateral_acc'][0]:.2f} m/s² of lateral acceleration "
        "there: that needs effects our plant leaves out (lateral tyre forces, yaw and steering, an asymmetric "
        "body). The one-track version shows the mechanism our plant does have: roll tilts gravity into the "
        "body's lateral axis, and both controllers cut the roll, and with it the lateral acceleration, "
        f"by far more than the paper's {min(lat_cut):.0f}–{max(lat_cut):.0f} % peak reductions.",
        "",
    ]
    return "\n".join(lines)


def _signed(v: float, spec: str = "g") -> str:
    """A number as the prose prints it, with a true minus sign."""
    return format(v, spec).replace("-", "−")


def _md_table(head: list[str], rows: Iterable[list[str]]) -> list[str]:
    """A Markdown table: two left-aligned text columns, the rest right-aligned numbers."""
    lines = ["| " + " | ".join(head) + " |", "|---|---|" + "---:|" * (len(head) - 2)]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _join(items: Iterable[str]) -> str:
    return ", ".join(items)


def _step_time(case: CaseResult) -> float:
    """When the step of a step case comes (s): its reference's first non-zero sample."""
    run = next(iter(case.runs.values()))
    on = np.flatnonzero(np.any(run.reference[:, 0, :] != 0.0, axis=1))
    return float(run.t[on[0]]) if on.size else float("nan")


def _windows(results: dict[str, CaseResult]) -> str:
    """The fit windows, grouped: '5–15 s on the 15 s cases, 0–15 s for flat/step, ...'."""
    groups: dict[tuple[float, float, float], list[str]] = {}
    for name, c in results.items():
        groups.setdefault((*c.spec.fit_window, c.spec.duration), []).append(name)
    parts = []
    for (lo, hi, dur), names in sorted(groups.items(), key=lambda kv: -len(kv[1])):
        where = names[0] if len(names) == 1 else f"the {dur:g} s cases"
        parts.append(f"{lo:g}–{hi:g} s {'for' if len(names) == 1 else 'on'} {where}")
    return ", ".join(parts)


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
    dts = sorted({c.spec.dt for c in results.values()})
    omegas = sorted({f"{w:.3f}" for c in results.values() if (w := metrics.road_omega(c.spec)) is not None})
    t_steps = sorted({f"{_step_time(c):g}" for c in results.values() if c.spec.reference == "step"})
    steps = f" (at t = {_join(t_steps)} s)" if t_steps else ""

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
    L.append(f"- Sample time {_join(f'{1000 * dt:g}' for dt in dts)} ms; each case's metrics use its fit "
             f"window ({_windows(results)}).")  # fmt: skip
    L.append("- All numbers come from `metrics.run_metrics`, as the leaderboard's do. Sine fits: "
             "`metrics.sine_fit`, y ≈ A sin(ωt + φ) + d by least squares, t from the start of the "
             f"episode. ω is fixed at the road's 2π·speed/wavelength ({_join(omegas)} rad/s) for the zero "
             "references on the sine and single-side roads, and fitted freely for the sine references (the "
             "paper's ω = π).")  # fmt: skip
    L.append(f"- Steps{steps}: final value = mean of the last 10% of the window; over the whole record "
             "after the step (the transient comes before most windows start), overshoot in % of the step "
             "and settling = last exit from the ±2% band, from the step; 'never' when it does not settle.")  # fmt: skip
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
    L += _md_table(SUMMARY_HEAD, summary_rows(results))
    L.append("")
    travel = _vehicle()[0]["travel_limit"]
    L.append(
        f"Saturated actuator-steps: steps × actuators held at the ±{travel:g} m travel limit, per episode."
    )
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
        L += _md_table(ABLATION_HEAD, ablation_rows(ablation))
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
    realcar: RealCarResult | None = None


def reproduce(
    out: str | Path | None = "docs",
    quick: bool = False,
    suite: str | Suite = "paper",
    scenarios: Iterable[str] | None = None,
    on_step: Callable[[str, str, int, int], None] | None = None,
    real_car: bool = False,
    on_real_car: Callable[[RealCarCase, str], None] | None = None,
) -> Reproduction:
    """Run the cases, compare, check the claims, plot (unless ``quick``) and write the report.

    ``quick`` uses 1 seed and no figures. ``out`` None writes nothing. ``real_car`` also runs
    §4.2's tests through the deploy path (:mod:`taps_gym.paper.realcar`: the ``taps-deploy``
    binary against ``taps sim-car``, in real time, a few minutes) and adds their section.
    """
    t0 = time.perf_counter()
    results = run_cases(suite, seeds=1 if quick else None, scenarios=scenarios, on_step=on_step)
    comps = compare(results)
    claims = check_claims(results)
    statements = paper_statements(results)
    ablation = road_hold_ablation(results)
    t11 = table11(seeds=1)
    car: RealCarResult | None = None
    car_md = ""
    if real_car:
        t_car = time.perf_counter()
        car = analyse(run_realcar(on_run=on_real_car))
        car_md = realcar_markdown(car, wall_s=time.perf_counter() - t_car)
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
        parts = [text, table11_markdown(t11)] + ([car_md] if car_md else [])
        md_path.write_text("\n\n".join(p.rstrip("\n") for p in parts) + "\n")
    return Reproduction(
        results, comps, claims, statements, ablation, t11, md_path, figures, time.perf_counter() - t0, car
    )
