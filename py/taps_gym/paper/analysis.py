"""Running the paper's cases and checking its tables and claims on our numbers.

:func:`run_case` / :func:`run_cases` roll the agents out; every number comes from
:func:`taps_gym.metrics.run_metrics`, the function the leaderboard uses too.
:func:`compare` sets them next to the published tables, :func:`check_claims` and
:func:`paper_statements` check the paper's conclusions, :func:`road_hold_ablation`
and :func:`table11` run the diagnosis and the nonlinear plant's Table 11.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from taps_gym import metrics
from taps_gym.paper.data import (
    AGENTS,
    FIGURES,
    PAPER_TABLES,
    SIGNALS,
    TABLE11_CASES,
    Cell,
    PaperTable,
    paper_cell,
    paper_value,
)
from taps_gym.rollout import Trajectory, rollout
from taps_gym.scenarios import ScenarioSpec, Suite, load_suite

#: The paper's controllers: eq. 9's road held over each sample, the box on u only. The
#: registry's ``lqr``/``mpc`` follow the plant's road hold instead (stronger baselines).
PAPER_AGENT_OPTIONS: dict[str, dict[str, object]] = {
    "lqr": {"road_model": "zoh"},
    "mpc": {"road_model": "zoh", "speed_constraints": False, "travel_state_constraints": False},
}
MPC_HORIZON = 20
ROAD_CASES = tuple(
    f"{road}/{ref}" for road in ("sine", "single-side", "iso-c") for ref in ("zero", "step", "sine")
)
#: Table 11's road (§4.1.5): a sine of 0.05 m and 1 m wavelength.
TABLE11_ROAD = {"amplitude": 0.05, "wavelength": 1.0}
# A channel whose error stays below this (m or rad) in every agent is not excited (roll on a two-track road).
QUIET = 1e-9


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

    def reduction(self, agent: str, signal: str, metric: str) -> float:
        """The paper's reduction (%) of a seed-mean metric against the passive car's."""
        return 100.0 * metrics.reduction(self.get(agent, signal, metric), self.get("passive", signal, metric))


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


def case_result(
    spec: ScenarioSpec, runs: dict[str, Trajectory], seconds: dict[str, float] | None = None
) -> CaseResult:
    """The paper's metrics of the trajectories ``runs`` (agent → one batch of episodes on ``spec``)."""
    reports = {a: metrics.run_metrics(spec, tr) for a, tr in runs.items()}
    return CaseResult(
        spec=spec,
        runs=dict(runs),
        metrics={a: r.means() for a, r in reports.items()},
        per_seed={a: r.signals for a, r in reports.items()},
        cost={a: float(r.cost.mean()) for a, r in reports.items()},
        saturated={a: float(r.saturated_travel.mean()) for a, r in reports.items()},
        seconds=dict(seconds or {}),
    )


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
    seconds: dict[str, float] = {}
    for agent in names:
        t0 = time.perf_counter()
        policy = make_policy(agent, spec, horizon)
        cb = None if on_step is None else (lambda k, n, agent=agent: on_step(agent, k, n))
        runs[agent] = rollout(spec, policy, seed_list, on_step=cb)
        seconds[agent] = time.perf_counter() - t0
    return case_result(spec, runs, seconds)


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
        return metrics.wrap_phase(case.get(agent, signal, "phase") - case.get("passive", signal, "phase"))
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
                    m: (_ours(case, table, agent, signal, m), paper_value(key, agent, signal, m))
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
        red = {a: [c.reduction(a, s, "A") for s in ("heave", "pitch")] for a in ("lqr", "mpc")}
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
        dl = [c.reduction("lqr", s, "offset") for s in ("heave", "roll")]
        out.append(
            Statement(
                "§4.1.3",
                "LQR leaves part of the mean offset (reduces it by "
                f"{paper_cell('table7', 'lqr', 'heave', 'offset_reduction'):g}% heave, "
                f"{paper_cell('table7', 'lqr', 'roll', 'offset_reduction'):g}% roll); MPC brings it to ~0",
                f"LQR mean reduction heave {dl[0]:.1f}%, roll {dl[1]:.1f}%; MPC means "
                f"{c.get('mpc', 'heave', 'offset'):.2g} m, {c.get('mpc', 'roll', 'offset'):.2g} rad",
                bool(dl[0] < 95 and dl[1] < 50),
            )
        )
        lead = {
            a: np.mean([_ours(c, PAPER_TABLES["table6"], a, s, "dphase") for s in SIGNALS])
            for a in ("lqr", "mpc")
        }
        published = {
            a: np.mean([paper_cell("table6", a, s, "dphase") for s in SIGNALS]) for a in ("lqr", "mpc")
        }
        out.append(
            Statement(
                "§4.1.3",
                f"MPC has a large phase lead (mean φ − φ_passive ≈ {published['mpc']:.2f} rad against "
                f"{published['lqr']:.2f} rad for LQR)",
                f"mean φ − φ_passive LQR {lead['lqr']:.2f} rad, MPC {lead['mpc']:.2f} rad",
                bool(lead["mpc"] - lead["lqr"] > 0.5),
            )
        )
    if "iso-c/zero" in r:
        c = r["iso-c/zero"]
        red = {a: c.reduction(a, "pitch", "rms") for a in ("lqr", "mpc")}
        out.append(
            Statement(
                "§4.1.4",
                "On the ISO road LQR reduces pitch RMS only modestly "
                f"({paper_cell('table9', 'lqr', 'pitch', 'reduction'):g}%), MPC much more "
                f"({paper_cell('table9', 'mpc', 'pitch', 'reduction'):g}%)",
                f"pitch RMS reduction LQR {red['lqr']:.1f}%, MPC {red['mpc']:.1f}%", bool(red["lqr"] < 60),
            )
        )  # fmt: skip
    return out


# --------------------------------------------------------------------------- road-hold ablation

HOLD_CASES = ("sine/zero", "single-side/zero")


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
            m = metrics.run_metrics(case.spec, traj)
            amps[agent] = {sig: float(m.signals[sig]["A"][0]) for sig in SIGNALS}
        excited = [sig for sig in SIGNALS if case.get("passive", sig, "A") > QUIET]
        red: dict[str, dict[str, dict[str, float]]] = {"foh": {}, "zoh": {}}
        for agent in ("lqr", "mpc"):
            red["foh"][agent] = {sig: case.reduction(agent, sig, "A") for sig in excited}
            red["zoh"][agent] = {
                sig: 100 * metrics.reduction(amps[agent][sig], amps["passive"][sig]) for sig in excited
            }
        out.append(HoldAblation(name, red))
    return out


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
            road_options=dict(TABLE11_ROAD),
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
            mask = metrics.window(spec, traj.t)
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
