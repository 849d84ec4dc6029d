"""The ``taps`` command line: one entry point for the demo, evaluations and tools."""

from __future__ import annotations

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from taps_gym import metrics
from taps_gym.errors import TapsError
from taps_gym.rollout import rollout
from taps_gym.scenarios import load_suite

app = typer.Typer(
    add_completion=False, no_args_is_help=True, help="taps-gym: TAPS full-car attitude control."
)
# Wide enough for the metric tables when output is piped (CI logs, files).
console = Console(width=None if Console().is_terminal else 180)

ATTITUDE = (("heave", 0, "m"), ("pitch", 2, "rad"), ("roll", 4, "rad"))
ROAD_OMEGA = {"sine": 2 * np.pi / 0.75, "single-side": 2 * np.pi / 0.75}


@app.callback()
def _root() -> None:
    """taps-gym: TAPS full-car attitude control."""


def progress_bar() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description:<22}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
        console=console, transient=False,
    )  # fmt: skip


@app.command()
def demo(
    suite: str = typer.Option("paper", help="suite name or TOML path"),
    seeds: int = typer.Option(0, help="seeds per scenario (0: the suite's own)"),
) -> None:
    """Run the passive car through a suite and print heave, pitch and roll: RMS, peak and sine-fit amplitude."""
    try:
        s = load_suite(suite)
    except TapsError as e:
        console.print(f"[red]error:[/red] {e}")
        raise typer.Exit(2) from None
    table = Table(title=f"Passive TAPS car on suite '{s.name}' (window = fit window of each scenario)")
    table.add_column("scenario")
    for name, _, unit in ATTITUDE:
        table.add_column(f"{name} RMS [{unit}]", justify="right")
        table.add_column(f"{name} peak", justify="right")
        table.add_column(f"{name} sine A", justify="right")
    with progress_bar() as bar:
        for spec in s:
            task = bar.add_task(spec.name, total=1)
            n_seeds = seeds or spec.seeds
            traj = rollout(
                spec,
                None,
                list(range(n_seeds)),
                on_step=lambda k, n, task=task: bar.update(task, completed=k, total=n),
            )
            mask = (traj.t >= spec.fit_window[0]) & (traj.t <= spec.fit_window[1])
            omega = ROAD_OMEGA.get(spec.road)
            row = [spec.name]
            for _, col, _ in ATTITUDE:
                y = traj.y[mask, :, col]
                row.append(f"{metrics.rms(y, axis=0).mean():.4g}")
                row.append(f"{metrics.peak(y, axis=0).mean():.4g}")
                if omega is not None:
                    fits = [metrics.sine_fit(traj.t[mask], y[:, i], omega) for i in range(y.shape[1])]
                    row.append(f"{np.mean([f.amplitude for f in fits]):.4g}")
                else:
                    row.append("–")
            table.add_row(*row)
    console.print(table)


@app.command()
def leaderboard(
    suite: str = typer.Option("paper", help="suite name or TOML path"),
    agents: str = typer.Option(
        "passive,lqr,mpc", help="comma-separated agents: registry names or SB3 .zip paths"
    ),
    seeds: int = typer.Option(5, help="seeds per scenario (0, 1, ..., seeds-1)"),
    out: str = typer.Option("results", help="output folder"),
    plots: bool = typer.Option(True, help="write PNG plots per scenario"),
    ray: str = typer.Option(None, "--ray", help="Ray address: fan the scenarios out as Ray tasks"),
) -> None:
    """Run every agent on every scenario of a suite over the same seeds and write the leaderboard."""
    from pathlib import Path

    from taps_gym.leaderboard import run_leaderboard

    try:
        s = load_suite(suite)
        from taps_gym.leaderboard import available_agents

        names = [a.strip() for a in agents.split(",") if a.strip()]
        if names == ["all"]:
            names = available_agents()
        with progress_bar() as bar:
            task = bar.add_task("leaderboard", total=len(s) * (len(names) + ("passive" not in names)))

            def step(label: str, done: int, total: int) -> None:
                bar.update(task, completed=done, total=total, description=label[:22])

            board = run_leaderboard(
                s, names, seeds, Path(out), plots=plots, on_progress=step, ray_address=ray
            )
    except KeyboardInterrupt:
        console.print(f"[yellow]interrupted:[/yellow] finished scenarios are in {out}/")
        raise typer.Exit(130) from None
    except TapsError as e:
        console.print(f"[red]error:[/red] {e}")
        raise typer.Exit(2) from None
    console.print(board.markdown())
    console.print(f"wrote {out}/leaderboard.csv, leaderboard.json, leaderboard.md, index.html and plots/")


@app.command()
def paper(
    out: str = typer.Option("docs", help="folder for paper-reproduction.md and figures/"),
    quick: bool = typer.Option(False, "--quick", help="1 seed per case and no figures"),
) -> None:
    """Run the paper's simulation cases (§4.1) and print our numbers next to its Tables 2–10."""
    from taps_gym import paper as repro

    try:
        suite = load_suite("paper")
        with progress_bar() as bar:
            tasks = {
                spec.name: bar.add_task(spec.name, total=len(repro.agents_for(spec)))
                for spec in suite
                if spec.name in repro.FIGURES
            }

            def step(name: str, agent: str, k: int, n: int) -> None:
                agents = repro.agents_for(suite[name])
                bar.update(tasks[name], completed=agents.index(agent) + k / n)

            rep = repro.reproduce(out, quick=quick, suite=suite, on_step=step)
    except TapsError as e:
        console.print(f"[red]error:[/red] {e}")
        raise typer.Exit(2) from None
    for comp in rep.comparisons:
        console.print(repro.rich_table(comp))
    claims = Table(title="The paper's claims, checked on our runs", title_justify="left")
    for col in ("claim", "case", "holds", "numbers"):
        claims.add_column(col)
    for cl in rep.claims:
        verdict = "[green]holds[/green]" if cl.holds else "[red]does NOT hold[/red]"
        claims.add_row(f"{cl.text}: {verdict}", "", "", "")
        for case, ok, txt in cl.details:
            claims.add_row("", case, "yes" if ok else "[red]no[/red]", txt)
    console.print(claims)
    if rep.ablation:
        abl = Table(title="Amplitude reduction [%], plant road under FOH / ZOH", title_justify="left")
        for col in repro.ABLATION_HEAD:
            abl.add_column(col, justify="right")
        for row in repro.ablation_rows(rep.ablation):
            abl.add_row(*row)
        console.print(abl)
    figs = f" and {len(rep.figures)} figures in {out}/figures/" if rep.figures else ""
    console.print(f"wrote {rep.markdown}{figs} in {rep.runtime_s:.1f} s")


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
