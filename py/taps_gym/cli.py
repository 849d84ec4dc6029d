"""The ``taps`` command line: one entry point for the demo, evaluations and tools."""

from __future__ import annotations

import logging
import os
import sys
from typing import Any

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from taps_gym import extras, metrics
from taps_gym.errors import BusError, MissingExtraError, TapsError
from taps_gym.registry import BUILTIN_AGENTS
from taps_gym.rollout import rollout
from taps_gym.scenarios import load_suite

app = typer.Typer(
    add_completion=False, no_args_is_help=True, help="taps-gym: TAPS full-car attitude control."
)
# Wide enough for the metric tables when output is piped (CI logs, files).
console = Console(width=None if Console().is_terminal else 180)

ATTITUDE = (("heave", 0, "m"), ("pitch", 2, "rad"), ("roll", 4, "rad"))


@app.callback()
def _root() -> None:
    """taps-gym: TAPS full-car attitude control."""


def _print_error(e: Exception | str) -> None:
    """``error: MESSAGE`` in one line, however long (not wrapped at the console's width; the
    message is not read as rich markup or emoji codes: `taps-gym[rl]` and a channel ``pcan:x:``
    stay as they are)."""
    console.print(f"[red]error:[/red] {escape(str(e))}", highlight=False, emoji=False, soft_wrap=True)


def _first_line(text: str) -> str:
    """The first line of ``text``, cut before any traceback in it (python-can puts the one of a
    socket error into its message)."""
    head = text.split("Traceback (most recent call last)")[0].strip()
    return head.splitlines()[0].strip() if head else text.strip()[:200]


class _OneLineLog(logging.Handler):
    """python-can's log records as one line each on stderr, without the traceback text it puts
    in them: a bus that fails says so once, it does not print a traceback at the operator."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            sys.stderr.write(f"{record.name}: {_first_line(record.getMessage())}\n")
        except Exception:  # a log line must never be what ends the command
            pass


def _need(extra: str, what: str) -> None:
    """Exit 2 with the one-line error naming the extra when ``extra`` is not installed."""
    if not extras.available(extra):
        _print_error(MissingExtraError(what, extra))
        raise typer.Exit(2)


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
        _print_error(e)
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
            omega = metrics.road_omega(spec)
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
    bounds: bool = typer.Option(
        True, "--bounds/--no-bounds", help="compute the clairvoyant bound J* and rank by regret J/J*"
    ),
    merge: list[str] = typer.Option(  # noqa: B008
        [],
        "--merge",
        help="merge these results (leaderboard.json or their folders) of the same suite into one page in --out; "
        "runs nothing",
    ),
) -> None:
    """Run every agent on every scenario of a suite over the same seeds and write the leaderboard.

    The first table ranks the agents by their regret J/J* (J* is the clairvoyant bound: the
    exact optimum of the episode cost with the whole road and reference known), with 95 %
    stratified-bootstrap intervals; agents whose intervals overlap share a rank band.
    """
    from pathlib import Path

    from taps_gym.bound import BoundViolation
    from taps_gym.leaderboard import merge_results, run_leaderboard

    if merge:
        try:
            board = merge_results(merge, Path(out))
        except TapsError as e:
            _print_error(e)
            raise typer.Exit(2) from None
        console.print(board.markdown())
        console.print(f"wrote the merged page of {len(merge)} runs to {out}/")
        return
    try:
        s = load_suite(suite)
        from taps_gym.registry import available_agents, split_agents

        names = split_agents(agents)
        if names == ["all"]:
            names = available_agents(s.name)  # only the shipped policies made for this suite
        with progress_bar() as bar:
            task = bar.add_task("leaderboard", total=len(s) * (len(names) + ("passive" not in names)))

            def step(label: str, done: int, total: int) -> None:
                bar.update(task, completed=done, total=total, description=label[:22])

            executor = None
            if ray is not None:
                from taps_gym.distributed import RayExecutor

                executor = RayExecutor(ray)
            board = run_leaderboard(
                s, names, seeds, Path(out), plots=plots, on_progress=step, executor=executor, bounds=bounds
            )
    except KeyboardInterrupt:
        console.print(f"[yellow]interrupted:[/yellow] finished scenarios are in {out}/")
        raise typer.Exit(130) from None
    except BoundViolation as e:  # not a bad argument: a bug, and the finished scenarios are on disk
        _print_error(e)
        raise typer.Exit(1) from None
    except TapsError as e:
        _print_error(e)
        raise typer.Exit(2) from None
    console.print(board.markdown())
    console.print(f"wrote {out}/leaderboard.csv, leaderboard.json, leaderboard.md, index.html and plots/")


@app.command()
def paper(
    out: str = typer.Option("docs", help="folder for paper-reproduction.md and figures/"),
    quick: bool = typer.Option(False, "--quick", help="1 seed per case and no figures"),
    real_car: bool = typer.Option(
        False,
        "--real-car",
        help="also run §4.2's real-car tests (Tables 12–15) through taps-deploy and sim-car",
    ),
) -> None:
    """Run the paper's simulation cases (§4.1) and print our numbers next to its Tables 2–11.

    With --real-car, also the real-car tests of §4.2 through the deploy path: the taps-deploy
    binary against taps sim-car (nonlinear plant, vehicle preset) over a local socketcand hub,
    in real time (about 3 minutes; needs the deploy extra and a release build of the binary,
    `cargo build --release -p taps-deploy`).
    """
    from taps_gym import paper as repro
    from taps_gym.deploy.rust import BinaryNotFound

    if real_car:
        _need("deploy", "`taps paper --real-car`")
    try:
        if real_car:
            from taps_gym.deploy.rust import find_binary

            if find_binary().parent.name == "debug":
                console.print(
                    "[yellow]note:[/yellow] taps-deploy is a debug build; its MPC may miss the 100 Hz "
                    "periods (build it with `cargo build --release -p taps-deploy`)"
                )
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

            car_task = None
            if real_car:
                from taps_gym.paper.realcar import REALCAR_CASES

                car_task = bar.add_task("real car (§4.2)", total=sum(len(c.agents) for c in REALCAR_CASES))

            def car_step(case, agent: str) -> None:
                if car_task is not None:
                    bar.update(car_task, advance=1, description=f"real car: {case.key} {agent}")

            rep = repro.reproduce(
                out, quick=quick, suite=suite, on_step=step, real_car=real_car, on_real_car=car_step
            )
    except TapsError as e:
        _print_error(e)
        raise typer.Exit(2) from None
    except BinaryNotFound as e:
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
    t11 = Table(title="§4.1.5 Table 11 on the nonlinear plant (reduction vs passive)", title_justify="left")
    for col in repro.TABLE11_HEAD:
        t11.add_column(col, justify="right")
    for row in repro.table11_rows(rep.table11):
        t11.add_row(*row)
    console.print(t11)
    if rep.realcar is not None:
        from taps_gym.paper import realcar

        for title, head, rows in (
            (
                "§4.2 Table 12: steps, stationary car (HIL, taps-deploy)",
                realcar.STEP_HEAD,
                realcar.step_rows(rep.realcar),
            ),
            ("§4.2 Table 13: 0.1 rad sine", realcar.SINE_HEAD, realcar.sine_rows(rep.realcar, 13)),
            ("§4.2 Table 14: 0.05 rad sine", realcar.SINE_HEAD, realcar.sine_rows(rep.realcar, 14)),
            ("§4.2 Table 15: single-side pavement", realcar.RMS_HEAD, realcar.rms_rows(rep.realcar)),
        ):
            tab = Table(title=title, title_justify="left")
            for col in head:
                tab.add_column(col, justify="right")
            for row in rows:
                tab.add_row(*row)
            console.print(tab)
        for st in realcar.statements(rep.realcar):
            verdict = "[green]agrees[/green]" if st.agrees else "[red]differs[/red]"
            console.print(f"Table {st.table}: {st.paper}: {verdict} ({st.ours})")
        if rep.realcar.failed:
            console.print("[red]sessions that failed:[/red] " + ", ".join(rep.realcar.failed))
    figs = f" and {len(rep.figures)} figures in {out}/figures/" if rep.figures else ""
    console.print(f"wrote {rep.markdown}{figs} in {rep.runtime_s:.1f} s")


# --------------------------------------------------------------------------- RL: train and eval
# (self-contained: imports live inside the commands so `taps demo` does not load torch)


def _parse_hyperparams(items: list[str]) -> dict:
    """``key=value`` pairs; each value is read as YAML (numbers, booleans, strings)."""
    import yaml

    from taps_gym.errors import ConfigError

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(
                f"invalid hyperparameter {item!r} (allowed: key=value, e.g. learning_rate=1e-3)"
            )
        out[key.strip()] = yaml.safe_load(value)
    return out


@app.command()
def train(
    algo: str = typer.Option(..., help="ppo, sac or td3"),
    suite: str = typer.Option("paper", help="training suite: name or TOML path"),
    timesteps: int = typer.Option(0, help="total env steps of the run (0: n_timesteps of the YAML)"),
    seed: int = typer.Option(0, help="seeds SB3 and the training roads"),
    out: str = typer.Option("", help="run directory (default runs/{algo}-{seed})"),
    resume: bool = typer.Option(False, "--resume", help="continue from the newest checkpoint in OUT"),
    n_envs: int = typer.Option(0, "--n-envs", help="cars in all (0: the YAML's n_envs)"),
    config: str = typer.Option("", help="hyperparameter YAML (default: the package's rl/{algo}.yml)"),
    hyperparams: list[str] = typer.Option(  # noqa: B008
        [], "--hyperparams", "-p", help="override a YAML key: -p learning_rate=1e-3 (repeatable)"
    ),
    eval_every: int = typer.Option(
        0, help="env steps between MPC-relative evaluations (0: a tenth of the run)"
    ),
    eval_seeds: int = typer.Option(0, help="held-out seeds (10000+) per scenario in each evaluation (0: 2)"),
    checkpoint_every: int = typer.Option(0, help="env steps between checkpoints (0: a tenth of the run)"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress lines"),
    randomize: str = typer.Option(
        "", help="a suite whose plant and per-car randomization the training cars take (e.g. robustness)"
    ),
    init: str = typer.Option("", help="start from a saved policy's weights (e.g. a `taps distill` run)"),
    value_fit: bool = typer.Option(
        None,
        "--value-fit/--no-value-fit",
        help="with --init (PPO): fit the value head to the initial policy's returns first, actor frozen "
        "(default: the YAML's `value_fit`, on)",
    ),
    ray: str = typer.Option(None, "--ray", help="Ray address (or 'local'): run a sweep as Ray Tune trials"),
    sweep_seeds: str = typer.Option("", help="with --ray: comma-separated seeds, one trial each"),
    sweep: list[str] = typer.Option(  # noqa: B008
        [], help="with --ray: a hyperparameter grid, KEY=V1,V2 (repeatable; crossed with the seeds)"
    ),
) -> None:
    """Train PPO, SAC or TD3 on a suite (TensorBoard in OUT/tb, checkpoints, eval against MPC)."""
    _need("rl", "`taps train`")
    from taps_gym import train as rl

    if randomize:
        from taps_gym.scenarios import with_randomization

        try:
            suite = with_randomization(load_suite(suite), load_suite(randomize))
        except TapsError as e:
            _print_error(e)
            raise typer.Exit(2) from None
    if ray is not None:
        _train_sweep(
            algo,
            suite,
            timesteps,
            seed,
            out,
            n_envs,
            config,
            hyperparams,
            eval_every,
            ray,
            sweep_seeds,
            sweep,
        )
        return
    try:
        path = rl.train(
            algo,
            suite,
            timesteps or None,
            seed,
            out or None,
            config=config or None,
            resume=resume,
            n_envs=n_envs or None,
            hyperparams=_parse_hyperparams(hyperparams),
            eval_every=eval_every or None,
            eval_seeds=eval_seeds or None,
            checkpoint_every=checkpoint_every or None,
            log=None if quiet else lambda line: console.print(line, markup=False, highlight=False),
            init=init or None,
            value_fit=value_fit,
        )
    except TapsError as e:
        _print_error(e)
        raise typer.Exit(2) from None
    console.print(f"model: {path / 'model.zip'}", markup=False, highlight=False)


def _train_sweep(
    algo, suite, timesteps, seed, out, n_envs, config, hyperparams, eval_every, ray, seeds, grid
):
    """Seeds × hyperparameter grid as Ray Tune trials; prints each trial's best J/J_MPC."""
    import itertools

    from taps_gym.distributed import sweep_on_ray

    seed_list = [int(s) for s in seeds.split(",") if s.strip()] or [seed]
    axes = []
    for item in grid:
        key, _, values = item.partition("=")
        if not values:
            console.print(f"[red]error:[/red] --sweep {item!r} must be KEY=V1,V2")
            raise typer.Exit(2)
        axes.append([(key, v) for v in values.split(",")])
    base = out or f"runs/{algo}-sweep"
    runs = []
    for s, combo in itertools.product(seed_list, itertools.product(*axes) if axes else [()]):
        hp = _parse_hyperparams([*hyperparams, *(f"{k}={v}" for k, v in combo)])
        tag = "-".join([f"seed{s}", *(f"{k}{v}" for k, v in combo)])
        runs.append(
            {
                "algo": algo,
                "suite": suite,
                "timesteps": timesteps or None,
                "seed": s,
                "out": f"{base}/{tag}",
                "config": config or None,
                "n_envs": n_envs or None,
                "hyperparams": hp,
                "eval_every": eval_every or None,
                "log": None,
            }
        )
    try:
        results = sweep_on_ray(ray, runs)
    except TapsError as e:
        _print_error(e)
        raise typer.Exit(2) from None
    table = Table(title=f"sweep of {len(runs)} {algo} runs on Ray")
    for col in ("run", "best J/J_mpc", "error"):
        table.add_column(col)
    for r in results:
        table.add_row(
            r["run"]["out"], f"{r.get('cost_ratio_vs_mpc', float('nan')):.4g}", str(r.get("error", ""))
        )
    console.print(table)


# --- taps distill (helper E: MPC-distilled policies; keep this block self-contained) ---
@app.command()
def distill(
    suite: str = typer.Option("paper", help="training suite: name or TOML path"),
    seed: int = typer.Option(0, help="seeds torch, the DAgger mixture and the training roads"),
    out: str = typer.Option("", help="run directory (default runs/ppo-mpc-{seed})"),
    config: str = typer.Option(
        "", help="YAML with the PPO and `distill` sections (default py/taps_gym/data/rl/ppo-mpc.yml)"
    ),
    option: list[str] = typer.Option(  # noqa: B008
        [], "--option", "-o", help="override a `distill` key: -o rounds=2 (repeatable)"
    ),
    hyperparams: list[str] = typer.Option(  # noqa: B008
        [], "--hyperparams", "-p", help="override a PPO key: -p n_envs=44 (repeatable)"
    ),
    n_envs: int = typer.Option(0, "--n-envs", help="cars in all (0: the YAML's n_envs)"),
    eval_seeds: int = typer.Option(2, help="held-out seeds (10000+) per scenario in each evaluation"),
    randomize: str = typer.Option(
        "", help="a suite whose plant and per-car randomization the training cars take (e.g. robustness)"
    ),
    quiet: bool = typer.Option(False, "--quiet", help="no progress lines"),
    algo: str = typer.Option("ppo", help="the student: ppo or sac (default config rl/{algo}-mpc.yml)"),
) -> None:
    """Distill the default MPC into a PPO (or SAC) policy: behaviour cloning, then DAgger rounds."""
    _need("rl", "`taps distill`")
    from taps_gym.distill import distill as run_distill

    try:
        target = load_suite(suite)
        if randomize:
            from taps_gym.scenarios import with_randomization

            target = with_randomization(target, load_suite(randomize))
        path = run_distill(
            target,
            seed,
            out or None,
            config=config or None,
            overrides=_parse_hyperparams(option),
            hyperparams=_parse_hyperparams(hyperparams),
            n_envs=n_envs or None,
            eval_seeds=eval_seeds,
            log=None if quiet else lambda line: console.print(line, markup=False, highlight=False),
            algo=algo,
        )
    except TapsError as e:
        _print_error(e)
        raise typer.Exit(2) from None
    console.print(f"model: {path / 'model.zip'}", markup=False, highlight=False)


# --- end of taps distill ---


def _eval_agent(name: str, threads: int):
    """``(label, make(spec, duration) -> (policy, env_overrides))`` for any registry name or saved policy."""
    from taps_gym.registry import resolve_agent

    factory = resolve_agent(name, threads=threads)

    def make(spec, duration):
        ov = {**factory.env_options, "threads": threads, **({"duration": duration} if duration else {})}
        env = spec.make_vec(1, **ov)
        agent = factory.build(env)
        env.close()
        return agent, ov

    return factory.label, make


@app.command("eval")
def eval_(
    agents: list[str] = typer.Argument(  # noqa: B008
        ..., help="agents as for the leaderboard: passive, lqr, mpc:horizon=50, ppo, sac, a run dir or .zip"
    ),
    suite: str = typer.Option("paper", help="suite name or TOML path"),
    seeds: int = typer.Option(0, help="seeds 0..N-1 per scenario (0: the suite's own)"),
    duration: float = typer.Option(0.0, help="episode length override in s (0: the suite's)"),
    threads: int = typer.Option(1, help="Rust worker threads for the env and MPC"),
    json_out: str = typer.Option("", "--json", help="also write the results to this JSON file"),
    record_out: str = typer.Option(
        "",
        "--record",
        help="also write the episodes as MCAP (as `taps record`; with several agents, one file each: "
        "PATH's stem + -AGENT)",
    ),
) -> None:
    """Evaluate agents on a suite: mean episode cost J (unscaled) per scenario and J/J_passive."""
    import json
    from pathlib import Path

    try:
        s = load_suite(suite)
        if record_out and not Path(record_out).resolve().parent.is_dir():
            from taps_gym.errors import ConfigError

            raise ConfigError(
                f"--record {record_out!r}: the folder {str(Path(record_out).parent)!r} does not exist"
            )
        made = [_eval_agent(a, threads) for a in agents]
        if len({label for label, _ in made}) < len(made):  # e.g. two runs' best/: label by the argument
            made = [
                (arg if label not in BUILTIN_AGENTS else label, make)
                for arg, (label, make) in zip(agents, made, strict=True)
            ]
    except TapsError as e:
        _print_error(e)
        raise typer.Exit(2) from None
    results: dict[str, dict[str, dict[str, float]]] = {}
    with progress_bar() as bar:
        for spec in s:
            n = seeds or spec.seeds
            seed_list = list(range(n))
            task = bar.add_task(spec.name, total=len(made) + 1)
            ov = {"threads": threads, **({"duration": duration} if duration else {})}
            j_passive = rollout(spec, None, seed_list, **ov).cost
            row = {"passive_J": float(j_passive.mean())}
            bar.update(task, advance=1)
            for label, make in made:
                try:
                    policy, overrides = make(spec, duration)
                except TapsError as e:
                    _print_error(e)
                    raise typer.Exit(2) from None
                j = rollout(spec, policy, seed_list, **overrides).cost
                row[label] = float(j.mean())
                bar.update(task, advance=1)
            results[spec.name] = row
    labels = [label for label, _ in made]
    table = Table(title=f"Episode cost J on suite '{s.name}' (mean over seeds; J/J_passive in brackets)")
    table.add_column("scenario")
    table.add_column("passive J", justify="right")
    for label in labels:
        table.add_column(f"{label} J", justify="right")

    def ratio(row: dict, label: str) -> float:
        # Passive costs nothing when the episode ends before its step or road starts.
        return row[label] / row["passive_J"] if row["passive_J"] > 0 else float("nan")

    for name, row in results.items():
        cells = [f"{row[label]:.4g} ({ratio(row, label):.3g})" for label in labels]
        table.add_row(name, f"{row['passive_J']:.4g}", *cells)
    means = [np.nanmean([ratio(row, label) for row in results.values()]) for label in labels]
    table.add_row("mean J/J_passive", "1", *[f"{m:.3g}" for m in means], end_section=True)
    console.print(table)
    if json_out:
        Path(json_out).write_text(
            json.dumps({"suite": s.name, "seeds": seeds, "results": results}, indent=2) + "\n"
        )
        console.print(f"wrote {json_out}", markup=False, highlight=False)
    if record_out:
        for arg, path in zip(agents, _record_paths(record_out, labels), strict=True):
            _record(arg, suite, path, seeds, duration)


def _record_paths(out: str, labels: list[str]) -> list[str]:
    """``out`` for one agent; else ``out``'s stem + ``-LABEL`` (made file-name safe and unique) each."""
    import re
    from pathlib import Path

    if len(labels) == 1:
        return [out]
    p = Path(out)
    safe = [re.sub(r"[^\w.-]+", "_", label).strip("_") or "agent" for label in labels]
    safe = [f"{n}-{i}" if safe.count(n) > 1 else n for i, n in enumerate(safe)]
    return [str(p.with_name(f"{p.stem}-{n}{p.suffix or '.mcap'}")) for n in safe]


def _record(agent: str, suite: str, out: str, seeds: int, duration: float = 0.0) -> None:
    """Write ``agent``'s episodes on ``suite`` as MCAP (``taps record``, ``taps eval --record``)."""
    from pathlib import Path

    from taps_gym.deploy.record import record_suite

    if Path(agent).is_dir():  # a run directory, as `taps eval` takes it
        agent = str(Path(agent) / "model.zip")
    try:
        s = record_suite(agent, suite, out, seeds=seeds, duration=duration or None)
    except TapsError as e:
        _print_error(e)
        raise typer.Exit(2) from None
    costs = ", ".join(f"{k}: J={v:.4g}" for k, v in s.cost.items())
    console.print(
        f"wrote {s.path}: {s.episodes} episodes, {s.steps} steps, {s.messages} messages ({costs})",
        highlight=False,
    )


# --------------------------------------------------------------------------- deploy path (docs/design.md §9)
# (self-contained: imports live inside the commands)


def _bus_args(items: list[str]) -> dict:
    """``key=value`` python-can bus arguments (``host=127.0.0.1``, ``port=29536``, ``fd=false``)."""
    from taps_gym.errors import ConfigError

    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"invalid bus argument {item!r} (allowed: key=value, e.g. host=127.0.0.1)")
        low = value.strip().lower()
        out[key.strip()] = {"true": True, "false": False}.get(
            low, int(value) if value.strip().isdigit() else value
        )
    return out


def _stats_row(name: str, s: dict) -> list[str]:
    f = lambda v: "–" if v != v else f"{v * 1e3:.3f}"  # noqa: E731
    return [
        name,
        str(s.get("n", 0)),
        f(s.get("p50", float("nan"))),
        f(s.get("p99", float("nan"))),
        f(s.get("max", float("nan"))),
    ]


@app.command("sim-car")
def sim_car(
    interface: str = typer.Option(
        "virtual", help="python-can interface: virtual, socketcan, kvaser, pcan, socketcand, ..."
    ),
    channel: str = typer.Option("car0", help="bus channel"),
    bitrate: int = typer.Option(500_000, help="bit rate (interfaces that take one)"),
    bus_arg: list[str] = typer.Option([], "--bus-arg", help="extra bus argument key=value (repeatable)"),  # noqa: B008
    road: str = typer.Option("single-side", help="the car's road: flat, sine, single-side, iso-c, bump, ..."),
    preset: str = typer.Option(
        "vehicle", help="plant parameter preset (vehicle: actuator speed limit 0.3 m/s)"
    ),
    plant: str = typer.Option("linear", help="plant model: linear (the env's) or nonlinear"),
    seed: int = typer.Option(0, help="road and noise seed"),
    noise: float = typer.Option(1.0, help="sensor noise, × the default IMU/encoder noise"),
    fault: list[str] = typer.Option(  # noqa: B008
        [], "--fault", help="fault injection KIND[:TARGET][=VALUE][@T0[-T1]] (repeatable, see docs/deploy.md)"
    ),
    hold: bool = typer.Option(
        True, "--hold/--no-hold", help="hold the plant at rest until the first ACTIVE command"
    ),
    max_time: float = typer.Option(120.0, help="stop after this many seconds"),
    idle_exit: float = typer.Option(1.0, help="stop when the host has been silent this long"),
    log: str = typer.Option("", help="MCAP log of the car's true state"),
    report: str = typer.Option("", help="JSON report of the run"),
    rt_priority: int = typer.Option(0, help="SCHED_FIFO priority 1..99 (needs the privilege; 0: normal)"),
    randomize: str = typer.Option(
        "",
        help="a suite (e.g. robustness) whose first scenario's plant, plant options, preset and per-car "
        "randomization the car takes (over --plant and --preset); it draws its parameters from --seed",
    ),
) -> None:
    """Play the car's ECUs on a CAN bus with the env-core plant (hardware-in-the-loop)."""
    _need("deploy", "`taps sim-car`")
    from taps_gym.deploy.simcar import SimCar, SimCarConfig, parse_fault
    from taps_gym.errors import ConfigError

    try:
        car_opts: dict = {"preset": preset, "plant": plant}
        if randomize:  # as `taps train --randomize`: the settings of the suite's first scenario
            src = load_suite(randomize)
            if not len(src):
                raise ConfigError(f"suite {src.name!r} has no scenarios to take a randomization from")
            ref = src.scenarios[0]
            car_opts = {
                "randomize": {k: list(v) for k, v in ref.randomize.items()} or None,
                "plant": ref.plant, "plant_options": dict(ref.plant_options) or None, "preset": ref.preset,
            }  # fmt: skip
        cfg = SimCarConfig(
            interface=interface, channel=channel, bitrate=bitrate, bus_kwargs=_bus_args(bus_arg), road=road,
            seed=seed, noise=noise, faults=[parse_fault(f) for f in fault], hold_until_active=hold,
            max_time=max_time, idle_exit=idle_exit, log=log or None, report=report or None, rt_priority=rt_priority,
            **car_opts,
        )  # fmt: skip
        car = SimCar(cfg)
    except BusError as e:  # the arguments are good, the bus is not there (as taps-deploy: exit 1)
        _print_error(e)
        raise typer.Exit(1) from None
    except TapsError as e:
        _print_error(e)
        raise typer.Exit(2) from None
    console.print(f"sim-car on {interface}:{channel}, road {road}; Ctrl-C to stop", highlight=False)
    try:
        rep = car.run()
    except Exception:  # the bus failed mid-run; the car's report says why: one line, exit 1
        _print_error(f"sim-car: {_first_line(car.report.reason)}")
        raise typer.Exit(1) from None
    console.print(f"sim-car: {rep.reason}; {rep.to_dict()}", markup=False, highlight=False)


@app.command()
def deploy(
    agent: str = typer.Option(
        "mpc",
        help="passive, lqr, mpc (options like mpc:horizon=30), a shipped policy (ppo-mpc), onnx:PATH or an SB3 .zip",
    ),
    interface: str = typer.Option(
        "virtual", help="python-can interface: virtual, socketcan, kvaser, pcan, socketcand, ..."
    ),
    channel: str = typer.Option("car0", help="bus channel (kvaser: the channel number)"),
    bitrate: int = typer.Option(500_000, help="bit rate (interfaces that take one)"),
    bus_arg: list[str] = typer.Option([], "--bus-arg", help="extra bus argument key=value (repeatable)"),  # noqa: B008
    reference: str = typer.Option(
        "step",
        help="reference: zero, step, sine, with options NAME:key=value,... (sine:theta=0.05,phi=0.05,z=0)",
    ),
    duration: float = typer.Option(20.0, help="seconds of ACTIVE control (the scenario's length)"),
    rate: float = typer.Option(100.0, help="loop rate, Hz"),
    preset: str = typer.Option("vehicle", help="model parameter preset of the agent and estimator"),
    v_max: float = typer.Option(0.0, help="supervisor speed limit, m/s (0: the preset's, else 0.3)"),
    a_max: float = typer.Option(
        20.0, help="supervisor rate limit, m/s² (the command changes ≤ a_max·dt per tick)"
    ),
    timeout_periods: float = typer.Option(5.0, help="sensor timeout in periods"),
    deadline: float = typer.Option(
        0.0, help="controller output deadline after its inputs, s (0: one period)"
    ),
    road_profile: str = typer.Option("", help="CSV road profile x,left,right for the road preview"),
    road_preview: str = typer.Option("hold", help="without a profile: hold the estimated road, or zero"),
    arm: bool | None = typer.Option(
        None,
        "--arm/--no-arm",
        help="arm automatically once STANDBY has held --arm-delay (--arm), or only on an operator's "
        "OPERATOR_CMD ARM (--no-arm). Default: automatic on the virtual bus and on socketcand at a "
        "loopback host (127.0.0.0/8, ::1, localhost), operator elsewhere; --arm anywhere else exits 2",
        show_default=False,
    ),
    arm_delay: float = typer.Option(0.1, help="seconds in STANDBY before the automatic arm"),
    max_wait: float = typer.Option(10.0, help="give up if not ACTIVE after this many seconds"),
    fault_exit: float = typer.Option(
        0.5, help="after a latched FAULT/ESTOP, send SAFE this long, then exit 3"
    ),
    log: str = typer.Option("", help="MCAP log of the session"),
    report: str = typer.Option("", help="JSON report of the session"),
    rt_priority: int = typer.Option(0, help="SCHED_FIFO priority 1..99 (needs the privilege; 0: normal)"),
    sim_car: str = typer.Option(
        "", help="also run `taps sim-car` on this road in this process (for the in-process virtual bus)"
    ),
    runtime: str = typer.Option(
        "auto",
        help="rust: the taps-deploy binary (shipped policies run as their ONNX export); python: the "
        "Python loop; auto: rust unless --sim-car or an SB3 zip needs the Python loop (or no "
        "binary is built)",
    ),
) -> None:
    """Run an agent on the car over CAN: estimate, predict, supervise, send, at a fixed rate."""
    _need("deploy", "`taps deploy`")
    from taps_gym.deploy import rust as rust_rt
    from taps_gym.deploy.arming import resolve_arm
    from taps_gym.deploy.loop import DeployConfig, DeployLoop

    if runtime not in ("auto", "rust", "python"):
        console.print(
            f"[red]error:[/red] invalid value for `--runtime`: {runtime!r} (allowed: auto, rust, python)"
        )
        raise typer.Exit(2)
    # Automatic arming only where nothing can reach a car: decided here, before either runtime
    # opens a bus, and passed to the binary as --no-arm (DeployConfig applies the same rule).
    try:
        arm = resolve_arm(arm, interface, _bus_args(bus_arg))
    except TapsError as e:
        _print_error(e)
        raise typer.Exit(2) from None
    needs_python = bool(sim_car or agent.endswith(".zip"))
    if runtime == "auto":
        try:
            rust_rt.find_binary()
            runtime = "python" if needs_python else "rust"
        except rust_rt.BinaryNotFound:
            runtime = "python"
    if runtime == "rust":
        from taps_gym.registry import deploy_agent_spec

        opts = {
            "agent": deploy_agent_spec(agent), "interface": interface, "channel": channel, "bitrate": bitrate, "reference": reference,
            "duration": duration, "rate": rate, "preset": preset, "v_max": v_max, "a_max": a_max,
            "timeout_periods": timeout_periods, "deadline": deadline, "road_preview": road_preview,
            "no_arm": not arm, "arm_delay": arm_delay, "max_wait": max_wait, "fault_exit": fault_exit,
            "report": report or None, "rt_priority": rt_priority, "log": log or None,
            "road_profile": road_profile or None,
            # The binary's own in-process car (flat road, virtual bus; it refuses anything else).
            "sim_car": sim_car or None,
        }  # fmt: skip
        try:
            code = rust_rt.run(opts, bus_arg)
        except rust_rt.BinaryNotFound as e:
            console.print(f"[red]error:[/red] {e}")
            raise typer.Exit(2) from None
        raise typer.Exit(code)

    try:
        cfg = DeployConfig(
            agent=agent, interface=interface, channel=channel, bitrate=bitrate, bus_kwargs=_bus_args(bus_arg),
            reference=reference, duration=duration, rate=rate, preset=preset, v_max=v_max or None, a_max=a_max,
            timeout_periods=timeout_periods, deadline=deadline or None, road_profile=road_profile or None,
            road_preview=road_preview, arm=arm, arm_delay=arm_delay,
            max_wait=max_wait, fault_exit=fault_exit, log=log or None, report=report or None,
            rt_priority=rt_priority,
        )  # fmt: skip
        loop = DeployLoop(cfg)
    except BusError as e:  # the arguments are good, the bus is not there (as taps-deploy: exit 1)
        _print_error(e)
        raise typer.Exit(1) from None
    except TapsError as e:
        _print_error(e)
        raise typer.Exit(2) from None
    console.print(
        f"deploy {agent} on {interface}:{channel} at {rate:g} Hz; Ctrl-C sends SAFE and stops",
        highlight=False,
    )
    car_thread = None
    if sim_car:
        import threading

        from taps_gym.deploy.simcar import SimCar, SimCarConfig

        car = SimCar(
            SimCarConfig(
                interface=interface, channel=channel, bitrate=bitrate, bus_kwargs=_bus_args(bus_arg), road=sim_car,
                preset=preset, idle_exit=0.5, max_time=duration + max_wait + 30, precise_timing=False,
            )
        )  # fmt: skip
        car_thread = threading.Thread(target=car.run, name="sim-car", daemon=True)
        car_thread.start()
    try:
        rep = loop.run()
    except Exception:
        # A fatal error, most often the bus failing: the loop has sent its SAFE frames and written
        # its report before re-raising. The operator gets that report, not a traceback (and not
        # click's silent exit 1 on EPIPE, which it takes for a closed stdout).
        rep = loop.report
        _print_error(_first_line(rep.reason))
    if car_thread is not None:
        car_thread.join(timeout=5.0)
    for line in rep.events:
        console.print(line, markup=False, highlight=False)
    table = Table(
        title=f"deploy: {_first_line(rep.reason)} (final {rep.final_state}, fault {rep.fault})",
        title_justify="left",
    )
    for col in ("", "n", "p50 [ms]", "p99 [ms]", "max [ms]"):
        table.add_column(col, justify="right")
    table.add_row(*_stats_row("period jitter", rep.jitter_s))
    table.add_row(*_stats_row("sensor→command latency", rep.latency_s))
    table.add_row(*_stats_row("execution", rep.exec_s))
    table.add_row(*_stats_row("wake-up lateness", rep.wake_s))
    console.print(table)
    console.print(
        f"ticks {rep.ticks}, ACTIVE {rep.active_ticks}, incomplete {rep.incomplete_ticks}, late {rep.late_ticks}, "
        f"limited {rep.limited}" + (f"; log {rep.log} ({rep.log_messages} messages)" if rep.log else ""),
        highlight=False,
    )
    raise typer.Exit(rep.exit_code)


@app.command()
def replay(
    log: str = typer.Argument(..., help="MCAP log of a deploy session or a `taps record`"),
    agent: str = typer.Option("lqr", help="the agent to replay"),
    sim_input: str = typer.Option("state", help="sim recordings: state (the env's observation) or estimator"),
    json_out: str = typer.Option("", "--json", help="write the report as JSON"),
) -> None:
    """Re-run an agent and the supervisor on a logged sensor stream; report differences and violations."""
    _need("deploy", "`taps replay`")
    import json as _json

    from taps_gym.deploy.replay import replay as run_replay

    try:
        rep = run_replay(log, agent, sim_input=sim_input)
    except (TapsError, OSError) as e:
        _print_error(e)
        raise typer.Exit(2) from None
    table = Table(
        title=f"replay of {log} ({rep.kind}, logged agent {rep.logged_agent}) with {agent}",
        title_justify="left",
    )
    table.add_column("")
    table.add_column("value", justify="right")
    rows = [
        ("episodes / ticks", f"{rep.episodes} / {rep.ticks}"),
        ("ACTIVE ticks logged / replay", f"{rep.active_logged} / {rep.active_replay}"),
        ("demand u difference RMS / max [m]", f"{rep.u_diff_rms:.3g} / {rep.u_diff_max:.3g}"),
        ("speed command difference RMS / max [m/s]", f"{rep.v_diff_rms:.3g} / {rep.v_diff_max:.3g}"),
        ("limited commands logged / replay", f"{rep.limited_logged} / {rep.limited_replay}"),
        ("state mismatches", str(rep.state_mismatches)),
        ("violations", str(rep.violations)),
    ]
    for r in rows:
        table.add_row(*r)
    console.print(table)
    for v in rep.violations_logged + rep.violations_replay + rep.replay_faults:
        console.print(f"  violation: {v}", markup=False, highlight=False)
    if rep.truncated:
        console.print("[yellow]the log was cut off (a crash); replayed up to the cut[/yellow]")
    if json_out:
        from pathlib import Path

        Path(json_out).write_text(_json.dumps(rep.to_dict(), indent=2))
    raise typer.Exit(1 if rep.violations else 0)


@app.command()
def record(
    agent: str = typer.Argument(..., help="passive, lqr, mpc or an SB3 .zip"),
    suite: str = typer.Option("smoke", help="suite name or TOML path"),
    out: str = typer.Option("episodes.mcap", "--out", "--record", help="MCAP file to write"),
    seeds: int = typer.Option(0, help="seeds per scenario (0: the suite's own)"),
) -> None:
    """Run an agent on a suite's sim episodes and write them as MCAP, in the deploy session's schema."""
    _record(agent, suite, out, seeds)


@app.command("can-hub")
def can_hub(
    port: int = typer.Option(29536, help="TCP port on 127.0.0.1 (0: a free one, printed)"),
    max_lifetime: float = typer.Option(3600.0, help="stop after this many seconds"),
    idle_exit: float = typer.Option(60.0, help="stop this long after the last client left"),
) -> None:
    """A socketcand-protocol CAN hub on 127.0.0.1: a shared bus for separate processes, no vcan needed."""
    from taps_gym.deploy.hub import SocketcandHub
    from taps_gym.errors import checked_number

    try:
        checked_number("can-hub", "--port", port, int, 0, 65535)
        checked_number("can-hub", "--max-lifetime", max_lifetime, float, 0.0, 1e9)
        checked_number("can-hub", "--idle-exit", idle_exit, float, 0.0, 1e9)
    except TapsError as e:
        _print_error(e)
        raise typer.Exit(2) from None
    try:
        hub = SocketcandHub(port=port, max_lifetime=max_lifetime, idle_exit=idle_exit)
    except OSError as e:  # the port is taken or needs a privilege
        _print_error(f"can-hub: cannot listen on 127.0.0.1:{port}: {e}")
        raise typer.Exit(1) from None
    console.print(
        f"socketcand hub on 127.0.0.1:{hub.port}: use --interface socketcand --bus-arg host=127.0.0.1 "
        f"--bus-arg port={hub.port}",
        highlight=False,
    )
    try:
        hub.serve()
    except KeyboardInterrupt:
        pass
    console.print(
        f"hub stopped ({hub.stopped_reason}); {hub.frames} frames, {hub.clients_seen} clients",
        highlight=False,
    )


@app.command("export")
def export(
    policy: str = typer.Argument(
        ..., help="a shipped policy name (ppo, sac, ...), a run directory or an SB3 .zip"
    ),
    onnx: str = typer.Option(..., "--onnx", help="the ONNX file to write"),
    suites: str = typer.Option("", help="comma-separated suites the policy is for (default: config.json's)"),
    opset: int = typer.Option(17, help="ONNX opset"),
) -> None:
    """Export a policy to ONNX: raw observation in, env action out (normalization and squashing inside)."""
    _need("rl", "`taps export`")
    try:
        from taps_gym.export import export_onnx

        res = export_onnx(
            policy, onnx, suites=[x.strip() for x in suites.split(",") if x.strip()] or None, opset=opset
        )
    except TapsError as e:
        _print_error(e)
        raise typer.Exit(2) from None
    meta = res["metadata"]
    console.print(
        f"wrote {res['path']}: {meta['taps.algo'].upper()} obs ({meta['taps.obs_dim']}) -> action "
        f"({meta['taps.action_dim']}), normalization {meta['taps.obs_normalization']}, suites "
        f"{meta['taps.suites'] or '-'}; max |ONNX - SB3| = {res['max_abs_error']:.2g} on random observations",
        highlight=False,
    )


class _LossyStream:
    """stdout or stderr that drops what it cannot write (a reader gone, ``| head``; a full
    disk, ``/dev/full``) instead of raising: a command, a car session above all, ends with its
    own exit code and never with a traceback about its output. The first failure points the
    file descriptor at /dev/null, so the interpreter's last flush has nothing to complain of."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self._lost = False

    def write(self, text: str) -> int:
        if not self._lost:
            try:
                self._stream.write(text)
                self._stream.flush()
            except OSError:
                self._lose()
        return len(text)

    def flush(self) -> None:
        if not self._lost:
            try:
                self._stream.flush()
            except OSError:
                self._lose()

    def _lose(self) -> None:
        self._lost = True
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self._stream.fileno())
            os.close(devnull)
        except (OSError, ValueError):
            pass

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def main() -> None:
    """The ``taps`` script: the app, with a missing extra reported in one line (exit 2), never a traceback."""
    # Output that cannot be written is dropped, not raised (a closed pipe, a full device).
    sys.stdout = _LossyStream(sys.stdout)  # type: ignore[assignment]
    sys.stderr = _LossyStream(sys.stderr)  # type: ignore[assignment]
    can_log = logging.getLogger("can")
    can_log.addHandler(_OneLineLog(logging.WARNING))
    can_log.propagate = False
    try:
        app()
    except MissingExtraError as e:
        _print_error(e)
        raise SystemExit(2) from None


if __name__ == "__main__":  # pragma: no cover
    main()
