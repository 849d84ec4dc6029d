"""The benchmark leaderboard: every agent on the same seeded scenarios.

Agents are named by a registry entry (``passive``, ``lqr``, ``lqr:mode=preview``,
``mpc``, ``mpc:horizon=50``, the shipped ``ppo`` and ``sac``), by a path to an
SB3 ``.zip``, or by ``onnx:PATH`` (an exported policy, run without torch). A
shipped policy runs through its ``policy.onnx`` when torch is not installed, and
declares the suites it was made for (``config.json`` ``suites``): ``--agents all``
takes only the agents that fit the suite, and naming one on another suite warns. Each scenario's seeds run as one batch of the native vector env.
The score of a scenario is the mean episode cost J (the unscaled eq. 12 cost
with the env's Q and R) with its spread over seeds; the overall rank is the mean
over scenarios of J normalized by passive's J on the same scenario.

Results are written after every scenario, so an interrupted run keeps every
finished scenario on disk.
"""

from __future__ import annotations

import base64
import csv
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

from taps_gym import metrics
from taps_gym.errors import ConfigError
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

    def flat(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "agent": self.agent,
            "scenario": self.scenario,
            "J_mean": self.J_mean,
            "J_std": self.J_std,
            "J_norm": self.J_norm,
            "seeds": " ".join(map(str, self.seeds)),
        }
        out.update(self.metrics)
        return out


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
    return row, traj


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
        "agents": list(agents),
        "seeds": list(seeds),
        "git_commit": commit,
        "git_dirty": dirty,
        "versions": versions,
        "command": command_line(),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


@dataclass
class Leaderboard:
    """Rows of a run, the per-agent ranking, and where they are written."""

    suite: Suite
    agents: list[str]
    seeds: list[int]
    out: Path | None
    rows: list[Row] = field(default_factory=list)
    figures: dict[str, Path] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    complete: bool = False

    def normalize(self) -> None:
        passive = {r.scenario: r.J_mean for r in self.rows if r.agent == "passive"}
        for r in self.rows:
            base = passive.get(r.scenario)
            r.J_norm = r.J_mean / base if base else float("nan")
            for name, _, _ in AXES:
                p = next((x for x in self.rows if x.agent == "passive" and x.scenario == r.scenario), None)
                if p is not None and f"{name}_rms" in r.metrics:
                    r.metrics[f"{name}_rms_reduction"] = metrics.reduction(
                        r.metrics[f"{name}_rms"], p.metrics[f"{name}_rms"]
                    )

    def ranking(self) -> list[tuple[str, float, int]]:
        """(agent, mean J/J_passive over scenarios, scenarios) sorted best first."""
        out = []
        for a in self.agents:
            vals = [r.J_norm for r in self.rows if r.agent == a and math.isfinite(r.J_norm)]
            out.append((a, float(np.mean(vals)) if vals else float("nan"), len(vals)))
        return sorted(out, key=lambda x: (math.isnan(x[1]), x[1]))

    def markdown(self) -> str:
        lines = [f"# Leaderboard: suite `{self.suite.name}`", ""]
        if not self.complete:
            lines += ["*Partial: the run was interrupted; finished scenarios only.*", ""]
        for w in self.info.get("warnings", []):
            lines += [f"*Warning: {w}*", ""]
        lines += ["| rank | agent | mean J / J_passive | scenarios |", "|---:|---|---:|---:|"]
        for i, (a, v, n) in enumerate(self.ranking(), 1):
            lines.append(f"| {i} | {a} | {v:.4g} | {n} |")
        scen = list(dict.fromkeys(r.scenario for r in self.rows))

        def table(title: str, cell: Callable[[Row], str]) -> list[str]:
            """One per-scenario table: a row per scenario, a column per agent."""
            out = ["", f"## {title}", "", "| scenario | " + " | ".join(self.agents) + " |"]
            out.append("|---|" + "---:|" * len(self.agents))
            for s in scen:
                cells = []
                for a in self.agents:
                    r = next((x for x in self.rows if x.agent == a and x.scenario == s), None)
                    cells.append("–" if r is None else cell(r))
                out.append(f"| {s} | " + " | ".join(cells) + " |")
            return out

        lines += table(
            "Per scenario (mean J ± std over seeds; J / J_passive)",
            lambda r: f"{r.J_mean:.4g} ± {format_spread(r.J_std, r.J_mean)} ({r.J_norm:.3g})",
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
        prov = self.info
        lines += [
            "",
            f"Seeds {self.seeds}; commit `{prov.get('git_commit', '?')}`"
            + (" (dirty)" if prov.get("git_dirty") else "")
            + f"; taps_gym {prov.get('versions', {}).get('taps_gym', '?')}.",
        ]
        return "\n".join(lines) + "\n"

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
        doc = {
            "provenance": self.info,
            "complete": self.complete,
            "ranking": [{"agent": a, "mean_J_over_passive": v, "scenarios": n} for a, v, n in self.ranking()],
            "rows": [{**r.flat(), "J_per_seed": r.J_per_seed} for r in self.rows],
        }
        (self.out / "leaderboard.json").write_text(json.dumps(doc, indent=2, allow_nan=True))
        md = self.markdown()
        (self.out / "leaderboard.md").write_text(md)
        summary = None
        if self.figures:
            summary = plot_summary(self.rows, self.agents, self.out / "summary.png")
        (self.out / "index.html").write_text(render_html(md, self.figures, self.out, summary))


def format_spread(std: float, mean: float) -> str:
    """A seed spread for the tables: ``0`` when it is round-off (below 1e-9 of the mean), else 2 digits."""
    if not math.isfinite(std):
        return "nan"
    if std <= 1e-9 * max(abs(mean), 1e-300):
        return "0"
    return f"{std:.2g}"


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


def render_html(md: str, figures: dict[str, Path], out: Path, summary: Path | None = None) -> str:
    """A self-contained page: the summary figure, the tables, and every plot embedded as base64 (opens offline).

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
    top = embed("summary", summary)
    top = f"<h2>Summary: J / J_passive per scenario</h2>{top}" if top else ""
    style = (
        "body{font-family:sans-serif;margin:2em;max-width:1200px}table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #ccc;padding:4px 8px;text-align:right}td:first-child,th:first-child{text-align:left}"
        "img{max-width:100%}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>taps-gym leaderboard</title>"
        f"<style>{style}</style></head><body>{top}{_md_table_to_html(md)}<h2>Plots</h2>{''.join(imgs)}</body></html>"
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
) -> Leaderboard:
    """Evaluate ``agents`` on every scenario of ``suite``; write the outputs after every scenario.

    ``executor`` runs the evaluations (default :class:`LocalExecutor`; a
    :class:`taps_gym.distributed.RayExecutor` fans them out over a Ray cluster).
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
    runner: Executor = executor if executor is not None else LocalExecutor()
    handles = {
        (spec.key, f.name): runner.submit(suite, spec, f, seed_list) for spec in suite for f in factories
    }
    total = len(handles)
    done = 0
    try:
        for spec in suite:
            trajs: dict[str, Trajectory] = {}
            for f in factories:
                row, traj = runner.result(handles[spec.key, f.name])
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


def _slug(name: str) -> str:
    return name.replace("/", "__").replace("@", "_at_").replace("+", "_")


__all__ = [
    "AgentFactory",
    "Executor",
    "Leaderboard",
    "LocalExecutor",
    "Row",
    "available_agents",
    "evaluate",
    "parse_agent",
    "plot_summary",
    "render_html",
    "resolve_agent",
    "run_leaderboard",
    "scenario_metrics",
]
