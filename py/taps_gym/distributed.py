"""Fan work out over a Ray cluster: leaderboard scenarios and training sweeps.

Ray is optional (``pip install 'taps-gym[ray]'``); nothing here runs unless a
``--ray ADDRESS`` is given. ``ADDRESS`` is anything ``ray.init`` accepts:
``auto`` for a running cluster, ``ray://host:10001`` for a client, or
``local`` to start a throw-away local instance.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from taps_gym.errors import ConfigError


def _ray():
    try:
        import ray
    except ImportError:
        raise ConfigError("`--ray` needs Ray: pip install 'taps-gym[ray]'") from None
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


def _evaluate_scenario(suite_path: str, key: str, agent: str, seeds: list[int]):
    from taps_gym.leaderboard import evaluate, resolve_agent
    from taps_gym.scenarios import load_suite

    spec = load_suite(suite_path)[key]
    return evaluate(spec, resolve_agent(agent), seeds)


def evaluate_on_ray(address: str, suite: Any, agents: Sequence[str], seeds: Sequence[int]) -> dict:
    """One Ray task per (scenario, agent); returns ``{(scenario key, agent): (Row, Trajectory)}``."""
    ray = connect(address)
    if suite.path is None:
        raise ConfigError("a suite run on Ray must come from a TOML file")
    task = ray.remote(num_cpus=1)(_evaluate_scenario)
    futures = {
        (spec.key, name): task.remote(str(suite.path), spec.key, name, list(seeds))
        for spec in suite
        for name in agents
    }
    return dict(zip(futures, ray.get(list(futures.values())), strict=True))


def _train_one(kwargs: dict[str, Any]) -> dict[str, Any]:
    from taps_gym.train import train

    result = train(**kwargs)
    return {"out": str(kwargs.get("out")), "seed": kwargs.get("seed"), "result": result}


def sweep_on_ray(address: str, runs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Train each keyword set of ``runs`` (seeds or hyperparameters) as a Ray task; results in order."""
    ray = connect(address)
    task = ray.remote(num_cpus=1)(_train_one)
    return ray.get([task.remote(dict(r)) for r in runs])
