"""Fan work out over a Ray cluster: leaderboard scenarios and training sweeps.

:class:`RayExecutor` is the leaderboard's executor on Ray
(``run_leaderboard(..., executor=RayExecutor(address))``); this module imports the
leaderboard, never the other way round.

Ray is optional (``pip install 'taps-gym[ray]'``); nothing here runs unless a
``--ray ADDRESS`` is given. ``ADDRESS`` is anything ``ray.init`` accepts:
``auto`` for a running cluster, ``ray://host:10001`` for a client, or
``local`` to start a throw-away local instance.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from taps_gym.errors import ConfigError, MissingExtraError
from taps_gym.leaderboard import Row, evaluate
from taps_gym.registry import AgentFactory
from taps_gym.rollout import Trajectory
from taps_gym.scenarios import ScenarioSpec, Suite


def _ray():
    try:
        import ray
    except ImportError:
        raise MissingExtraError("`--ray`", "ray") from None
    return ray


def connect(address: str) -> Any:
    """Connect to (or, for ``local``, start) a Ray instance; idempotent."""
    ray = _ray()
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=None, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
    return ray


def _evaluate_scenario(suite_ref: str, key: str, agent: str, seeds: list[int]) -> tuple[Row, Trajectory]:
    from taps_gym.registry import resolve_agent
    from taps_gym.scenarios import load_suite

    spec = load_suite(suite_ref)[key]
    return evaluate(spec, resolve_agent(agent), seeds)


def _suite_ref(suite: Suite) -> str:
    """How a worker finds the suite: a built-in one by its registry name, anything else by its path."""
    from taps_gym import registry

    if suite.path is None:
        raise ConfigError("a suite run on Ray must come from a TOML file")
    builtin = registry.suite_file(suite.path.stem)
    if builtin is not None and builtin.resolve() == suite.path.resolve():
        return suite.path.stem
    return str(suite.path)


class RayExecutor:
    """The leaderboard's :class:`~taps_gym.leaderboard.Executor` on Ray: one task (1 CPU) per
    (scenario, agent), all started at :meth:`submit`.

    A worker rebuilds the scenario from the suite's TOML (by its registry name or path) and
    the agent from its name, so both must be reachable from the workers.
    """

    def __init__(self, address: str) -> None:
        self._ray = connect(address)
        self._task = self._ray.remote(num_cpus=1)(_evaluate_scenario)

    def submit(self, suite: Suite, spec: ScenarioSpec, agent: AgentFactory, seeds: list[int]) -> Any:
        return self._task.remote(_suite_ref(suite), spec.key, agent.name, list(seeds))

    def result(self, handle: Any) -> tuple[Row, Trajectory]:
        return self._ray.get(handle)


def _tune_trainable(config: dict[str, Any]) -> None:
    """One Ray Tune trial: a whole ``taps train`` run, reporting its final MPC-relative cost."""
    import json
    from pathlib import Path

    from ray import tune

    from taps_gym.train import train

    out = Path(train(**config["run"]))
    ratio = float("nan")
    metrics_file = out / "config.json"
    if metrics_file.is_file():
        history = json.loads(metrics_file.read_text()).get("eval", {}).get("history", [])
        ratios = [float(e["cost_ratio_vs_mpc"]) for e in history if "cost_ratio_vs_mpc" in e]
        ratio = min(ratios) if ratios else ratio
    tune.report({"cost_ratio_vs_mpc": ratio, "out": str(out)})


def sweep_on_ray(
    address: str, runs: Sequence[dict[str, Any]], storage: str | None = None
) -> list[dict[str, Any]]:
    """Train each keyword set of ``runs`` (seeds or hyperparameters) as a Ray Tune trial, 1 CPU each.

    Returns one dict per run, in order: its keyword set, output folder and final
    held-out cost relative to MPC (NaN when the run did not evaluate).
    """
    connect(address)
    from ray import tune

    tuner = tune.Tuner(
        tune.with_resources(_tune_trainable, {"cpu": 1}),
        param_space={"run": tune.grid_search([dict(r) for r in runs])},
        tune_config=tune.TuneConfig(metric="cost_ratio_vs_mpc", mode="min"),
        run_config=tune.RunConfig(storage_path=storage, verbose=0) if storage else tune.RunConfig(verbose=0),
    )
    grid = tuner.fit()
    by_run = {}
    for result in grid:
        key = repr(sorted(result.config["run"].items()))
        by_run[key] = {"run": result.config["run"], **(result.metrics or {}), "error": repr(result.error)}
    return [by_run.get(repr(sorted(dict(r).items())), {"run": dict(r), "error": "missing"}) for r in runs]
