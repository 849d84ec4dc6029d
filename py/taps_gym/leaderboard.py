"""The benchmark leaderboard: every agent on the same seeded scenarios, scored by its distance
to the best possible.

Agents are named by a registry entry (``passive``, ``lqr``, ``lqr:mode=preview``,
``mpc``, ``mpc:horizon=50``, the shipped ``ppo`` and ``sac``), by a path to an
SB3 ``.zip``, or by ``onnx:PATH`` (an exported policy, run without torch, with an optional
manifest beside it: :func:`taps_gym.registry.onnx_manifest`). A shipped policy runs through
its ``policy.onnx`` when torch is not installed, and declares the suites it was made for
(``config.json`` ``suites``): ``--agents all`` takes only the agents that fit the suite, and
naming one on another suite warns. Each scenario's seeds run as one batch of the native vector env.

The score of a run is its episode cost J (the unscaled eq. 12 cost with the env's Q and R).
Each scenario and seed also gets the clairvoyant bound J* (:mod:`taps_gym.bound`): the exact
optimum of the same cost with the whole road and reference known. The headline is the regret
J/J* (>= 1): the rank is the geometric mean over scenarios of each agent's mean regret, with a
95 % stratified-bootstrap interval (:mod:`taps_gym.stats`, rliable's method), and agents whose
intervals overlap share a rank band. J/J_passive stays as a column (the paper reports
reductions), with the interquartile mean of the regret, a performance profile of the regret
and the probability of improvement of every pair of agents.

Results are written after every scenario, so an interrupted run keeps every finished
scenario on disk. Every result carries the suite hash (:mod:`taps_gym.provenance`); runs of
the same suite merge into one page (:func:`merge_results`, ``taps leaderboard --merge``).
"""

from __future__ import annotations

import base64
import csv
import dataclasses
import json
import math
import platform
import subprocess
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from taps_gym import metrics, stats
from taps_gym.bound import BoundResult, cached_bounds, check_against_bound
from taps_gym.errors import ConfigError
from taps_gym.provenance import scenario_hash, scenario_record, suite_hash
from taps_gym.registry import (  # the registry owns the agent names
    AgentFactory,
    available_agents,
    command_line,
    parse_agent,
    portable_path,
    resolve_agent,
)
from taps_gym.rollout import Trajectory, rollout
from taps_gym.scenarios import ScenarioSpec, Suite

#: The attitude axes of the tables, in the leaderboard's column order: (name, column of y, unit).
AXES = tuple((name, *metrics.SIGNALS[name]) for name in ("heave", "pitch", "roll"))


@dataclass
class Row:
    """The result of one agent on one scenario."""

    agent: str
    scenario: str
    seeds: list[int]
    J_mean: float
    J_std: float
    J_per_seed: list[float]
    metrics: dict[str, float]
    J_norm: float = float("nan")
    #: The clairvoyant bound of each seed (empty when the run computed none).
    J_star_per_seed: list[float] = field(default_factory=list)
    #: Actuator-limit events (travel and speed) of each seed's run: J* bounds the runs with none.
    saturated_per_seed: list[int] = field(default_factory=list)

    @property
    def regret_per_seed(self) -> list[float]:
        """J/J* of each seed (empty without a bound)."""
        return [j / js for j, js in zip(self.J_per_seed, self.J_star_per_seed, strict=False) if js > 0]

    @property
    def regret(self) -> float:
        """The mean over seeds of J/J* (NaN without a bound)."""
        r = self.regret_per_seed
        return float(np.mean(r)) if r else float("nan")

    def flat(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "agent": self.agent,
            "scenario": self.scenario,
            "J_mean": self.J_mean,
            "J_std": self.J_std,
            "J_norm": self.J_norm,
            "J_star_mean": float(np.mean(self.J_star_per_seed)) if self.J_star_per_seed else float("nan"),
            "regret": self.regret,
            "seeds": " ".join(map(str, self.seeds)),
        }
        out.update(self.metrics)
        return out

    def to_json(self) -> dict[str, Any]:
        """The JSON form: :meth:`flat` plus the per-seed lists."""
        return {
            **self.flat(),
            "J_per_seed": self.J_per_seed,
            "J_star_per_seed": self.J_star_per_seed,
            "saturated_per_seed": self.saturated_per_seed,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Row:
        """A row read back from :meth:`to_json` (a result file)."""
        known = {"agent", "scenario", "J_mean", "J_std", "J_norm", "J_star_mean", "regret", "seeds"}
        lists = {"J_per_seed", "J_star_per_seed", "saturated_per_seed"}
        seeds = d.get("seeds", "")
        return cls(
            agent=str(d["agent"]),
            scenario=str(d["scenario"]),
            seeds=[int(s) for s in (seeds.split() if isinstance(seeds, str) else seeds)],
            J_mean=float(d["J_mean"]),
            J_std=float(d["J_std"]),
            J_per_seed=[float(v) for v in d.get("J_per_seed", [])],
            metrics={k: v for k, v in d.items() if k not in known | lists},
            J_norm=float(d.get("J_norm", float("nan"))),
            J_star_per_seed=[float(v) for v in d.get("J_star_per_seed", [])],
            saturated_per_seed=[int(v) for v in d.get("saturated_per_seed", [])],
        )


#: The leaderboard's column of each per-signal metric of :func:`taps_gym.metrics.run_metrics`
#: (``heave_rms``, ``pitch_sine_A``, ...); a metric the run did not compute has no column.
SIGNAL_COLUMNS = {
    "rms": "rms", "peak": "peak", "rmse": "rmse", "cos": "cos",
    "A": "sine_A", "phase": "sine_phase", "omega": "sine_omega", "offset": "sine_offset", "sse": "sine_sse",
    "final": "final", "overshoot": "overshoot_pct", "settling": "settling_s",
}  # fmt: skip
#: Per-signal metrics that compare with the reference, so are left out on a zero reference.
_TRACKING = ("rmse", "cos")


def scenario_metrics(spec: ScenarioSpec, traj: Trajectory) -> dict[str, float]:
    """The domain metrics of a batch of episodes, seed means of :func:`taps_gym.metrics.run_metrics`."""
    run = metrics.run_metrics(spec, traj)
    out: dict[str, float] = {}
    for name, _, _ in AXES:
        for metric, column in SIGNAL_COLUMNS.items():
            if metric in run.signals[name] and not (spec.reference == "zero" and metric in _TRACKING):
                out[f"{name}_{column}"] = run.mean(name, metric)
    out["act_travel_max"] = run.act_travel_max
    out["act_speed_peak"] = run.act_speed_peak
    out["act_energy"] = float(run.act_energy.mean())
    out["clipped"] = float(run.clipped.mean())
    out["sat_travel"] = float(run.saturated_travel.mean())
    out["sat_speed"] = float(run.saturated_speed.mean())
    out["compute_us_p50"] = run.compute_us_p50
    out["compute_us_p99"] = run.compute_us_p99
    return out


def evaluate(spec: ScenarioSpec, factory: AgentFactory, seeds: Sequence[int]) -> tuple[Row, Trajectory]:
    """Run one agent on one scenario over ``seeds`` (one batch) and score it."""
    env = spec.make_vec(num_envs=len(seeds), **factory.env_options)
    agent = factory.build(env)
    env.close()
    traj = rollout(spec, agent, list(seeds), **factory.env_options)
    j = traj.cost
    row = Row(
        agent=factory.name,
        scenario=spec.key,
        seeds=list(seeds),
        J_mean=float(j.mean()),
        J_std=float(j.std(ddof=1)) if j.size > 1 else 0.0,
        J_per_seed=[float(v) for v in j],
        metrics=scenario_metrics(spec, traj),
    )
    # The robustness track's tail: the mean J of the worst 10 % of seeds (at least one).
    worst = np.sort(j)[::-1][: max(1, math.ceil(0.1 * j.size))]
    row.metrics["J_worst_decile"] = float(worst.mean())
    # Seeds whose car left its validity envelope (the nonlinear plant's termination): their J
    # runs on into the autoreset episode, so the row says how many there were.
    row.metrics["terminated"] = int((traj.terminated_step >= 0).sum())
    row.saturated_per_seed = [
        int(v) for v in (traj.saturated_travel.sum(axis=0) + traj.saturated_speed.sum(axis=0))
    ]
    return row, traj


def attach_bound(row: Row, bound: BoundResult, traj: Trajectory | None = None) -> None:
    """Give ``row`` its seeds' J* and check the runs J* bounds (:func:`taps_gym.bound.check_against_bound`).

    J* bounds a run on the linear plant whose actuator limits never acted and that did not
    terminate; the others are scored against it but not checked.
    """
    if list(bound.seeds) != list(row.seeds):
        raise ConfigError(
            f"the bound of {row.scenario!r} is for seeds {bound.seeds}, the row for {row.seeds}"
        )
    row.J_star_per_seed = [float(v) for v in bound.j_star]
    terminated = (
        np.asarray(traj.terminated_step) >= 0 if traj is not None else np.zeros(len(row.seeds), dtype=bool)
    )
    saturated = np.asarray(row.saturated_per_seed or [0] * len(row.seeds)) > 0
    checked = ~terminated & ~saturated & (bound.kind == "exact")
    check_against_bound(row.agent, row.scenario, row.seeds, np.asarray(row.J_per_seed), bound, checked)


def provenance(suite: Suite, agents: Sequence[str], seeds: Sequence[int]) -> dict[str, Any]:
    """What makes a leaderboard row reproducible: versions, seeds, commit, command."""
    import gymnasium

    import taps_gym

    versions = {
        "taps_gym": taps_gym.__version__,
        "taps_gym_core_build": taps_gym.CORE_BUILD,
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    versions["gymnasium"] = gymnasium.__version__
    for mod in ("stable_baselines3", "torch"):
        try:
            versions[mod] = __import__(mod).__version__
        except ImportError:  # pragma: no cover
            versions[mod] = "not installed"
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).parent,
        ).stdout.strip()
        dirty = bool(
            subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                cwd=Path(__file__).parent,
            ).stdout.strip()
        )
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = "unknown", False
    return {
        "suite": suite.name,
        "suite_path": portable_path(suite.path),
        "suite_hash": suite_hash(suite),
        "scenarios": {s.key: scenario_record(s) for s in suite},
        "plants": sorted({s.plant for s in suite}),
        "agents": list(agents),
        "seeds": list(seeds),
        "git_commit": commit,
        "git_dirty": dirty,
        "versions": versions,
        "command": command_line(),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


#: Bootstrap resamples of every interval on the page, and its confidence.
BOOTSTRAP_REPS = 2000
CONFIDENCE = 0.95


@dataclass(frozen=True)
class AgentSummary:
    """One agent over the suite: the page's first table."""

    agent: str
    #: The geometric mean over scenarios of the mean regret J/J*, with its interval (None without bounds).
    regret: stats.Interval | None
    #: The interquartile mean of the regret over every (scenario, seed), with its interval.
    regret_iqm: stats.Interval | None
    #: The mean over scenarios of J/J_passive (the previous headline; the paper reports reductions).
    mean_J_over_passive: float
    scenarios: int
    #: The best and worst rank the agent can hold given the intervals (shared when they overlap).
    band: tuple[int, int] = (0, 0)

    def to_json(self) -> dict[str, Any]:
        def iv(i: stats.Interval | None) -> dict[str, float] | None:
            return None if i is None else {"point": i.point, "lo": i.lo, "hi": i.hi}

        return {
            "agent": self.agent,
            "band": list(self.band),
            "regret_geomean": iv(self.regret),
            "regret_iqm": iv(self.regret_iqm),
            "mean_J_over_passive": self.mean_J_over_passive,
            "scenarios": self.scenarios,
        }


def format_regret(v: float) -> str:
    """A regret J/J* for the tables: 4 decimals near 1 (where agents differ), 3 digits above 10."""
    if not math.isfinite(v):
        return "–"
    return f"{v:.4f}" if v < 10 else f"{v:.3g}"


@dataclass
class Leaderboard:
    """Rows of a run, the bounds, the per-agent ranking, and where they are written."""

    suite: Suite
    agents: list[str]
    seeds: list[int]
    out: Path | None
    rows: list[Row] = field(default_factory=list)
    figures: dict[str, Path] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    complete: bool = False
    #: The clairvoyant bound of each scenario (by key), when the run computed them.
    bounds: dict[str, BoundResult] = field(default_factory=dict)
    #: Where each agent comes from (:func:`taps_gym.registry.AgentFactory.origin`).
    origins: dict[str, dict[str, Any]] = field(default_factory=dict)

    def normalize(self) -> None:
        passive = {r.scenario: r for r in self.rows if r.agent == "passive"}
        for r in self.rows:
            p = passive.get(r.scenario)
            r.J_norm = r.J_mean / p.J_mean if p is not None and p.J_mean else float("nan")
            for name, _, _ in AXES:
                if p is not None and f"{name}_rms" in r.metrics:
                    base = p.metrics[f"{name}_rms"]
                    # A passive RMS of round-off (roll on a road the same under both tracks, any
                    # axis on a flat road) has no reduction to report.
                    r.metrics[f"{name}_rms_reduction"] = (
                        metrics.reduction(r.metrics[f"{name}_rms"], base)
                        if abs(base) > 1e-9
                        else float("nan")
                    )

    def _regret_tasks(self, agent: str) -> list[np.ndarray]:
        """The agent's per-seed regrets, one array per scenario that has a bound."""
        return [np.asarray(r.regret_per_seed) for r in self.rows if r.agent == agent and r.regret_per_seed]

    def _scored_scenarios(self) -> list[str]:
        """The scenarios every agent finished with a bound: the common ground of the regret table."""
        scen = list(dict.fromkeys(r.scenario for r in self.rows))
        done = [
            s
            for s in scen
            if all(
                any(r.agent == a and r.scenario == s and r.regret_per_seed for r in self.rows)
                for a in self.agents
            )
        ]
        return done

    def summaries(self) -> list[AgentSummary]:
        """Every agent's summary, best first: by regret where the bounds exist, else by J/J_passive."""
        common = set(self._scored_scenarios())
        out = []
        for a in self.agents:
            norms = [r.J_norm for r in self.rows if r.agent == a and math.isfinite(r.J_norm)]
            tasks = [
                np.asarray(r.regret_per_seed) for r in self.rows if r.agent == a and r.scenario in common
            ]
            regret = iqm = None
            if tasks:
                regret = stats.stratified_bootstrap(
                    tasks, stats.geometric_mean_of_task_means, reps=BOOTSTRAP_REPS, confidence=CONFIDENCE
                )
                iqm = stats.stratified_bootstrap(
                    tasks, stats.iqm_of_runs, reps=BOOTSTRAP_REPS, confidence=CONFIDENCE
                )
            out.append(
                AgentSummary(
                    agent=a,
                    regret=regret,
                    regret_iqm=iqm,
                    mean_J_over_passive=float(np.mean(norms)) if norms else float("nan"),
                    scenarios=len(tasks) if tasks else len(norms),
                )
            )
        with_regret = {s.agent: s.regret for s in out if s.regret is not None}
        bands = stats.rank_bands(with_regret) if with_regret else {}

        def key(s: AgentSummary) -> tuple[bool, float]:
            v = s.regret.point if s.regret is not None else s.mean_J_over_passive
            return (not math.isfinite(v), v if math.isfinite(v) else 0.0)

        ordered = sorted(out, key=key)
        if not bands:  # no bounds: the ranks of J/J_passive, without intervals
            bands = {s.agent: (i, i) for i, s in enumerate(ordered, 1)}
        return [dataclasses.replace(s, band=bands.get(s.agent, (0, 0))) for s in ordered]

    def ranking(self) -> list[tuple[str, float, int]]:
        """(agent, mean J/J_passive over scenarios, scenarios), in the order of :meth:`summaries`."""
        return [(s.agent, s.mean_J_over_passive, s.scenarios) for s in self.summaries()]

    def improvement(self) -> tuple[list[str], np.ndarray] | None:
        """P(row agent's regret is below the column agent's), over the scenarios all agents share."""
        common = set(self._scored_scenarios())
        if not common:
            return None
        scores = {
            a: [np.asarray(r.regret_per_seed) for r in self.rows if r.agent == a and r.scenario in common]
            for a in self.agents
        }
        return list(scores), stats.improvement_matrix(scores)

    def markdown(
        self,
        summaries: list[AgentSummary] | None = None,
        poi: tuple[list[str], np.ndarray] | None = None,
    ) -> str:
        """The page as Markdown; ``summaries`` and ``poi`` are :meth:`summaries` and
        :meth:`improvement` when the caller has them (they bootstrap: computed once per write)."""
        lines = [f"# Leaderboard: suite `{self.suite.name}`", ""]
        if not self.complete:
            lines += ["*Partial: the run was interrupted; finished scenarios only.*", ""]
        for w in self.info.get("warnings", []):
            lines += [f"*Warning: {w}*", ""]
        summaries = self.summaries() if summaries is None else summaries
        pct = f"{CONFIDENCE:.0%}"
        if any(s.regret is not None for s in summaries):
            kinds = {b.kind for b in self.bounds.values()}
            lines += [
                f"Regret J/J\\* (1 is the clairvoyant optimum; {pct} stratified-bootstrap intervals over "
                "seeds within scenarios). Agents whose intervals overlap share a rank band.",
                "",
                f"| rank | agent | J/J\\* (geometric mean) [{pct}] | IQM J/J\\* [{pct}] | mean J / J_passive | scenarios |",
                "|---:|---|---:|---:|---:|---:|",
            ]

            def iv(i: stats.Interval | None) -> str:
                if i is None:
                    return "–"
                if i.lo == i.hi:
                    return f"{format_regret(i.point)} (no spread)"
                return f"{format_regret(i.point)} [{format_regret(i.lo)}, {format_regret(i.hi)}]"

            for s in summaries:
                lines.append(
                    f"| {stats.format_rank_band(s.band)} | {s.agent} | {iv(s.regret)} | {iv(s.regret_iqm)} "
                    f"| {s.mean_J_over_passive:.4g} | {s.scenarios} |"
                )
            if "linearized" in kinds:
                lines += [
                    "",
                    "*On the nonlinear plant J\\* is the optimum of the linearized car (each car's drawn "
                    "parameters, no dead time): a reference point, not a bound.*",
                ]
        else:
            lines += ["| rank | agent | mean J / J_passive | scenarios |", "|---:|---|---:|---:|"]
            for s in summaries:
                lines.append(
                    f"| {stats.format_rank_band(s.band)} | {s.agent} | {s.mean_J_over_passive:.4g} | {s.scenarios} |"
                )
        scen = list(dict.fromkeys(r.scenario for r in self.rows))

        def table(
            title: str, cell: Callable[[Row], str], extra: tuple[str, Callable[[str], str]] | None = None
        ) -> list[str]:
            """One per-scenario table: a row per scenario, a column per agent."""
            head = [extra[0]] if extra else []
            out = ["", f"## {title}", "", "| scenario | " + " | ".join([*head, *self.agents]) + " |"]
            out.append("|---|" + "---:|" * (len(self.agents) + len(head)))
            for s in scen:
                cells = [extra[1](s)] if extra else []
                for a in self.agents:
                    r = next((x for x in self.rows if x.agent == a and x.scenario == s), None)
                    cells.append("–" if r is None else cell(r))
                out.append(f"| {s} | " + " | ".join(cells) + " |")
            return out

        if self.bounds:

            def j_star(s: str) -> str:
                b = self.bounds.get(s)
                if b is None:
                    return "–"
                mark = "" if b.kind == "exact" else " (lin.)"
                return f"{np.mean(b.j_star):.6g}{mark}"

            lines += table(
                "Regret per scenario (mean J/J\\* over seeds; J\\*: mean over seeds)",
                lambda r: format_regret(r.regret),
                ("J*", j_star),
            )
        lines += table(
            "Per scenario (mean J ± std over seeds; J / J_passive)",
            lambda r: f"{r.J_mean:.6g}{format_spread_suffix(r.J_std, r.J_mean)} ({r.J_norm:.3g})",
        )
        if any("J_worst_decile" in r.metrics for r in self.rows):
            lines += table(
                "Worst-decile J (mean J of the worst 10 % of seeds)",
                lambda r: f"{r.metrics['J_worst_decile']:.4g}",
            )
        lines += table(
            "Attitude RMS over the fit window (heave m / pitch rad / roll rad)",
            lambda r: (
                f"{r.metrics['heave_rms']:.3g} / {r.metrics['pitch_rms']:.3g} / {r.metrics['roll_rms']:.3g}"
            ),
        )
        lines += table(
            "RMS reductions against passive (heave / pitch / roll, the paper's Table 7 form)",
            lambda r: " / ".join(
                _percent(r.metrics.get(f"{name}_rms_reduction", float("nan"))) for name, _, _ in AXES
            ),
        )
        poi = self.improvement() if poi is None else poi
        if poi is not None and len(poi[0]) > 1:
            names, m = poi
            lines += [
                "",
                "## Probability of improvement (P(row's J/J\\* < column's), rliable's method)",
                "",
                "| agent | " + " | ".join(names) + " |",
                "|---|" + "---:|" * len(names),
            ]
            for i, a in enumerate(names):
                lines.append(
                    f"| {a} | "
                    + " | ".join("–" if i == j else f"{m[i, j]:.2f}" for j in range(len(names)))
                    + " |"
                )
        if self.origins:
            lines += [
                "",
                "## Agents",
                "",
                "| agent | source | files (SHA-256) | made for |",
                "|---|---|---|---|",
            ]
            for a in self.agents:
                o = self.origins.get(a, {})
                files = (
                    ", ".join(f"{f['name']} `{f['sha256'][:12]}`" for f in o.get("files", {}).values()) or "–"
                )
                suites = ", ".join(o.get("suites") or []) or "any"
                lines.append(f"| {a} | {o.get('source', '–')} | {files} | {suites} |")
        prov = self.info
        lines += [
            "",
            f"Seeds {self.seeds}; suite hash `{prov.get('suite_hash', '?')}`; commit `{prov.get('git_commit', '?')}`"
            + (" (dirty)" if prov.get("git_dirty") else "")
            + f"; taps_gym {prov.get('versions', {}).get('taps_gym', '?')}.",
        ]
        return "\n".join(lines) + "\n"

    def to_json(
        self,
        summaries: list[AgentSummary] | None = None,
        poi: tuple[list[str], np.ndarray] | None = None,
    ) -> dict[str, Any]:
        """The result file's content (``leaderboard.json``); arguments as for :meth:`markdown`."""
        summaries = self.summaries() if summaries is None else summaries
        poi = self.improvement() if poi is None else poi
        return {
            "provenance": {**self.info, "origins": self.origins},
            "complete": self.complete,
            "ranking": [s.to_json() for s in summaries],
            "bounds": {k: b.to_dict() for k, b in self.bounds.items()},
            "probability_of_improvement": None
            if poi is None
            else {"agents": poi[0], "matrix": poi[1].tolist()},
            "rows": [r.to_json() for r in self.rows],
        }

    def write(self) -> None:
        """Write CSV, JSON, Markdown and HTML with what is finished so far."""
        if self.out is None:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        self.normalize()
        flat = [r.flat() for r in self.rows]
        keys = list(dict.fromkeys(k for f in flat for k in f))
        tmp = self.out / "leaderboard.csv.tmp"
        with tmp.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=keys)
            w.writeheader()
            w.writerows(flat)
        tmp.replace(self.out / "leaderboard.csv")
        summaries, poi = self.summaries(), self.improvement()
        doc = self.to_json(summaries, poi)
        (self.out / "leaderboard.json").write_text(json.dumps(doc, indent=2, allow_nan=True))
        md = self.markdown(summaries, poi)
        (self.out / "leaderboard.md").write_text(md)
        top: dict[str, Path] = {}
        profile = self.plot_regret_profile(self.out / "regret_profile.png")
        if profile is not None:
            top["regret profile"] = profile
        if poi is not None and len(poi[0]) > 1:
            top["probability of improvement"] = stats.plot_improvement_matrix(
                poi[0], poi[1], self.out / "improvement.png", title="P(row better than column), J/J*"
            )
        summary = plot_summary(self.rows, self.agents, self.out / "summary.png") if self.rows else None
        if summary is not None:
            top["summary"] = summary
        (self.out / "index.html").write_text(render_html(md, self.figures, self.out, top=top))

    def plot_regret_profile(self, path: Path) -> Path | None:
        """The performance profile of the regret: the fraction of runs within J/J* <= τ per agent."""
        tasks = {a: self._regret_tasks(a) for a in self.agents}
        tasks = {a: t for a, t in tasks.items() if t}
        if not tasks:
            return None
        hi = max(float(np.max(np.concatenate(t))) for t in tasks.values())
        taus = np.geomspace(1.0, max(hi * 1.05, 1.0 + 1e-3), 200)
        profiles = {
            a: (taus, *stats.performance_profile_interval(t, taus, reps=500, confidence=CONFIDENCE))
            for a, t in tasks.items()
        }
        return stats.plot_performance_profile(profiles, path, xlabel="J / J*")


def _percent(v: float) -> str:
    return f"{v:.0%}" if math.isfinite(v) else "–"


def format_spread(std: float, mean: float) -> str:
    """A seed spread for the tables: ``0`` when it is round-off (below 1e-6 of the mean: batched
    float32 inference alone gives ~1e-8), else 2 digits."""
    if not math.isfinite(std):
        return "nan"
    if std <= 1e-6 * max(abs(mean), 1e-300):
        return "0"
    return f"{std:.2g}"


def format_spread_suffix(std: float, mean: float) -> str:
    """`` ± spread`` for a cell, or nothing when the seeds did not spread (:func:`format_spread` is 0)."""
    spread = format_spread(std, mean)
    return "" if spread == "0" else f" ± {spread}"


def _md_table_to_html(md: str) -> str:
    html, in_table = [], False
    for line in md.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if all(set(c) <= set("-:") for c in cells):
                continue
            tag = "th" if not in_table else "td"
            if not in_table:
                html.append("<table>")
                in_table = True
            html.append("<tr>" + "".join(f"<{tag}>{c}</{tag}>" for c in cells) + "</tr>")
        else:
            if in_table:
                html.append("</table>")
                in_table = False
            if line.startswith("## "):
                html.append(f"<h2>{line[3:]}</h2>")
            elif line.startswith("# "):
                html.append(f"<h1>{line[2:]}</h1>")
            elif line.strip():
                html.append(f"<p>{line.replace('`', '')}</p>")
    if in_table:
        html.append("</table>")
    return "\n".join(html)


def render_html(
    md: str,
    figures: dict[str, Path],
    out: Path,
    summary: Path | None = None,
    top: dict[str, Path] | None = None,
) -> str:
    """A self-contained page: the figures of the whole suite (``top``: the regret profile, the
    probability of improvement, the summary), the tables, and every scenario's plot, embedded as
    base64 (opens offline).

    A figure path may be absolute, relative to the working directory (as ``run_leaderboard`` makes
    them from a relative ``out``), or relative to ``out``.
    """

    def embed(title: str, path: Path | None) -> str:
        if path is None:
            return ""
        p = Path(path)
        if not p.is_file() and not p.is_absolute():
            p = Path(out) / p
        if not p.is_file():
            return ""
        data = base64.b64encode(p.read_bytes()).decode()
        return f'<h3>{title}</h3><img alt="{title}" src="data:image/png;base64,{data}"/>'

    imgs = [embed(scen, path) for scen, path in figures.items()]
    heads = {
        "regret profile": "Performance profile of the regret J/J*",
        "probability of improvement": "Probability of improvement",
        "summary": "Summary: J / J_passive per scenario",
    }
    suite_figs = dict(top or {})
    if summary is not None:
        suite_figs.setdefault("summary", summary)
    blocks = []
    for name, path in suite_figs.items():
        img = embed(name, path)
        if img:
            blocks.append(f"<h2>{heads.get(name, name)}</h2>{img}")
    top_html = "".join(blocks)
    style = (
        "body{font-family:sans-serif;margin:2em;max-width:1200px}table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #ccc;padding:4px 8px;text-align:right}td:first-child,th:first-child{text-align:left}"
        "img{max-width:100%}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>taps-gym leaderboard</title>"
        f"<style>{style}</style></head><body>{top_html}{_md_table_to_html(md)}<h2>Plots</h2>{''.join(imgs)}</body></html>"
    )


def plot_summary(rows: Sequence[Row], agents: Sequence[str], path: Path) -> Path | None:
    """J/J_passive per scenario (x) and agent (markers), log scale; bars span the per-seed ratios.

    The per-seed ratio divides each seed's J by passive's J on the same seed. Returns ``None``
    when there is nothing to plot (no passive row yet).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    passive = {r.scenario: r for r in rows if r.agent == "passive"}
    scen = [s for s in dict.fromkeys(r.scenario for r in rows) if s in passive]
    shown = [a for a in agents if a != "passive"]
    if not scen or not shown:
        return None
    fig, ax = plt.subplots(figsize=(max(6.0, 0.8 * len(scen) + 2), 4.2), dpi=80)
    width = 0.8 / len(shown)
    for k, a in enumerate(shown):
        xs, mid, lo, hi = [], [], [], []
        for i, s in enumerate(scen):
            r = next((x for x in rows if x.agent == a and x.scenario == s), None)
            p = passive[s]
            if r is None or not p.J_mean > 0:
                continue
            per_seed = [
                j / pj for j, pj in zip(r.J_per_seed, p.J_per_seed, strict=False) if pj > 0 and j > 0
            ] or [r.J_mean / p.J_mean]
            m = r.J_mean / p.J_mean
            if not m > 0:
                continue
            xs.append(i - 0.4 + width * (k + 0.5))
            mid.append(m)
            lo.append(max(m - min(per_seed), 0.0))
            hi.append(max(max(per_seed) - m, 0.0))
        if xs:
            ax.errorbar(xs, mid, yerr=[lo, hi], fmt="o", ms=5, capsize=3, lw=1, label=a)
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="passive")
    ax.set_yscale("log")
    ax.set_xticks(range(len(scen)))
    ax.set_xticklabels(scen, rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("J / J_passive (log)")
    ax.grid(alpha=0.3, which="both", axis="y")
    ax.legend(fontsize=8, ncol=min(4, len(shown) + 1), loc="best")
    ax.set_title("Mean J / J_passive per scenario; bars: min–max over seeds")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_scenario(spec: ScenarioSpec, trajs: dict[str, Trajectory], path: Path) -> Path:
    """Heave, roll, pitch and actuator 1 against the reference for every agent (seed 0), like the paper's figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(8, 7.5), sharex=True, dpi=80)
    panels = (("heave z [m]", 0), ("roll φ [rad]", 4), ("pitch θ [rad]", 2))
    any_traj = next(iter(trajs.values()))
    for ax, (label, col) in zip(axes, panels, strict=False):
        ax.plot(any_traj.t, any_traj.reference[:, 0, col], "k--", lw=1.2, label="reference")
        for name, tr in trajs.items():
            ax.plot(tr.t, tr.y[:, 0, col], lw=1.0, label=name)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for name, tr in trajs.items():
        axes[3].plot(tr.t, tr.actuator[:, 0, 0], lw=1.0, label=name)
    axes[3].set_ylabel("actuator 1 u' [m]")
    axes[3].set_xlabel("time [s]")
    axes[3].grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=3)
    fig.suptitle(spec.key)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


class Executor(Protocol):
    """Where a leaderboard's evaluations run: :class:`LocalExecutor` here, or
    :class:`taps_gym.distributed.RayExecutor` on a Ray cluster.

    :meth:`submit` is called for every (scenario, agent) before the first :meth:`result`,
    so an executor may start them all at once; :meth:`result` is called scenario by scenario.
    """

    def submit(self, suite: Suite, spec: ScenarioSpec, agent: AgentFactory, seeds: list[int]) -> Any:
        """Start (or queue) one agent on one scenario; returns a handle for :meth:`result`."""
        ...

    def result(self, handle: Any) -> tuple[Row, Trajectory]:
        """The scored row and the trajectories of a submitted evaluation (waits for it)."""
        ...


class LocalExecutor:
    """Runs each evaluation in this process when its result is asked for (so an interrupt keeps
    the finished scenarios)."""

    def submit(
        self, suite: Suite, spec: ScenarioSpec, agent: AgentFactory, seeds: list[int]
    ) -> tuple[ScenarioSpec, AgentFactory, list[int]]:
        return spec, agent, list(seeds)

    def result(self, handle: tuple[ScenarioSpec, AgentFactory, list[int]]) -> tuple[Row, Trajectory]:
        return evaluate(*handle)


def run_leaderboard(
    suite: Suite,
    agents: Sequence[str],
    seeds: int | Sequence[int],
    out: Path | None,
    plots: bool = True,
    on_progress: Callable[[str, int, int], None] | None = None,
    executor: Executor | None = None,
    bounds: bool = True,
) -> Leaderboard:
    """Evaluate ``agents`` on every scenario of ``suite``; write the outputs after every scenario.

    ``executor`` runs the evaluations (default :class:`LocalExecutor`; a
    :class:`taps_gym.distributed.RayExecutor` fans them out over a Ray cluster). With
    ``bounds`` (the default) every scenario and seed gets its clairvoyant bound J*
    (:func:`taps_gym.bound.cached_bounds`) and every run is scored by its regret J/J*; a
    run that J* bounds and that costs less than J* fails the run
    (:class:`taps_gym.bound.BoundViolation`, naming the agent, scenario and seed).
    """
    names = list(agents)
    if "passive" not in [parse_agent(a)[0] for a in names]:
        names = ["passive", *names]  # the normalization baseline
    factories = [resolve_agent(a) for a in names]
    notes = [w for f in factories if (w := f.check_suite(suite.name)) is not None]
    for w in notes:
        warnings.warn(w, UserWarning, stacklevel=2)
    seed_list = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
    if not seed_list:
        raise ConfigError("`seeds` must be >= 1")
    board = Leaderboard(suite=suite, agents=names, seeds=seed_list, out=out)
    board.info = provenance(suite, names, seed_list)
    board.info["warnings"] = notes
    board.origins = {f.name: f.origin for f in factories}
    timing = board.info.setdefault("seconds", {"bounds": 0.0, "agents": {f.name: 0.0 for f in factories}})
    runner: Executor = executor if executor is not None else LocalExecutor()
    handles = {
        (spec.key, f.name): runner.submit(suite, spec, f, seed_list) for spec in suite for f in factories
    }
    total = len(handles)
    done = 0
    try:
        for spec in suite:
            bound = None
            if bounds:
                t0 = time.perf_counter()
                bound = cached_bounds(spec, seed_list, scenario_hash(spec))
                timing["bounds"] += time.perf_counter() - t0
                board.bounds[spec.key] = bound
            trajs: dict[str, Trajectory] = {}
            for f in factories:
                t0 = time.perf_counter()
                row, traj = runner.result(handles[spec.key, f.name])
                timing["agents"][f.name] += time.perf_counter() - t0
                if bound is not None:
                    attach_bound(row, bound, traj)
                board.rows.append(row)
                trajs[f.name] = traj
                done += 1
                if on_progress is not None:
                    on_progress(f"{spec.key} {f.name}", done, total)
            if plots and out is not None:
                board.figures[spec.key] = plot_scenario(spec, trajs, out / "plots" / f"{_slug(spec.key)}.png")
            board.write()
        board.complete = True
    finally:
        board.write()
    return board


def load_result(path: str | Path) -> dict[str, Any]:
    """A leaderboard result file (``leaderboard.json``, or the folder holding it), checked to be one."""
    p = Path(path)
    if p.is_dir():
        p = p / "leaderboard.json"
    try:
        doc = json.loads(p.read_text())
    except OSError as e:
        raise ConfigError(f"cannot read the result {str(p)!r}: {e.strerror or e}") from None
    except ValueError as e:
        raise ConfigError(f"the result {str(p)!r} is not JSON: {e}") from None
    if not isinstance(doc, dict) or "rows" not in doc or "provenance" not in doc:
        raise ConfigError(f"{str(p)!r} is not a leaderboard result (no `rows` and `provenance`)")
    return doc


def merge_results(paths: Sequence[str | Path], out: Path | None) -> Leaderboard:
    """One page from several runs of the same suite (``taps leaderboard --merge A B ...``).

    The runs must agree on the suite hash and the seeds; the first names the suite, and each
    agent must come from one run only. A mismatch is a :class:`~taps_gym.errors.ConfigError`
    that names what differs (the scenario and field, or the seeds, or the agent).
    """
    if len(paths) < 2:
        raise ConfigError(f"`--merge` needs two results or more, got {len(paths)}")
    docs = [(str(p), load_result(p)) for p in paths]
    first_name, first = docs[0]
    prov0 = first["provenance"]
    for name, doc in docs[1:]:
        prov = doc["provenance"]
        if prov.get("suite_hash") != prov0.get("suite_hash"):
            raise ConfigError(
                f"cannot merge {name!r} into {first_name!r}: different suites "
                f"(suite hash {prov.get('suite_hash')} against {prov0.get('suite_hash')}; "
                f"{_suite_difference(prov0, prov)})"
            )
        if list(prov.get("seeds", [])) != list(prov0.get("seeds", [])):
            raise ConfigError(
                f"cannot merge {name!r} into {first_name!r}: different seeds "
                f"({prov.get('seeds')} against {prov0.get('seeds')})"
            )
    agents: list[str] = []
    rows: list[Row] = []
    origins: dict[str, Any] = {}
    source: dict[str, str] = {}
    for name, doc in docs:
        run_agents = list(dict.fromkeys(r["agent"] for r in doc["rows"]))
        for a in run_agents:
            if a in source and a != "passive":
                raise ConfigError(
                    f"agent {a!r} is in both {source[a]!r} and {name!r}: merge runs of different agents"
                )
            if a in source:  # passive is in every run: keep the first run's rows
                continue
            source[a] = name
            agents.append(a)
            rows += [Row.from_json(r) for r in doc["rows"] if r["agent"] == a]
            o = doc["provenance"].get("origins", {}).get(a)
            if o is not None:
                origins[a] = o
    scen = [str(k) for k in prov0.get("scenarios", {})] or list(dict.fromkeys(r.scenario for r in rows))
    suite = Suite(name=str(prov0.get("suite", "merged")), description="merged", scenarios=())
    board = Leaderboard(suite=suite, agents=agents, seeds=list(prov0.get("seeds", [])), out=out)
    board.rows = sorted(
        rows,
        key=lambda r: (scen.index(r.scenario) if r.scenario in scen else len(scen), agents.index(r.agent)),
    )
    board.bounds = {k: BoundResult.from_dict(v) for k, v in (first.get("bounds") or {}).items()}
    board.origins = origins
    board.info = {**prov0, "merged_from": [Path(n).name for n, _ in docs], "agents": agents}
    board.complete = all(doc.get("complete") for _, doc in docs)
    board.write()
    return board


def _suite_difference(a: dict[str, Any], b: dict[str, Any]) -> str:
    """The first difference of two results' scenarios, in words."""
    sa, sb = a.get("scenarios") or {}, b.get("scenarios") or {}
    if list(sa) != list(sb):
        return f"scenarios {list(sa)} against {list(sb)}"
    for key in sa:
        for field_name in sorted(set(sa[key]) | set(sb[key])):
            if sa[key].get(field_name) != sb[key].get(field_name):
                return f"scenario {key!r}: {field_name} {sa[key].get(field_name)!r} against {sb[key].get(field_name)!r}"
    va, vb = a.get("versions", {}).get("taps_gym"), b.get("versions", {}).get("taps_gym")
    if va != vb:
        return f"taps_gym {va} against {vb}"
    return "the scenario records agree; the hashes were made by different versions"


def _slug(name: str) -> str:
    return name.replace("/", "__").replace("@", "_at_").replace("+", "_")


__all__ = [
    "AgentFactory",
    "AgentSummary",
    "Executor",
    "Leaderboard",
    "LocalExecutor",
    "Row",
    "attach_bound",
    "available_agents",
    "evaluate",
    "load_result",
    "merge_results",
    "parse_agent",
    "plot_summary",
    "render_html",
    "resolve_agent",
    "run_leaderboard",
    "scenario_metrics",
]
