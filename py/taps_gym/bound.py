"""The clairvoyant bound J*: how far an agent is from the best possible on the same episode.

For one scenario and seed, J* is the least episode cost (the env's reward summed over the
episode, eq. 12) that any sequence of commands can reach with the whole road and reference
known in advance, on the same car (a randomized car's own drawn parameters), from the same
initial state, within the limits the plant enforces: the action box, and the actuator's
travel and (where the preset declares one) speed. The Rust core computes it
(``taps_agents::bound``): one backward Riccati sweep over the episode when no limit is active
at its optimum, otherwise one QP over the whole episode, solved by an interior point whose
Newton steps are Riccati recursions over the episode (clarabel on the sparse QP is the
reference and the fallback), to a relative gap of 1e-10, with the dual function at its
multipliers as a certified lower bound.

What it bounds (docs/design.md, "The clairvoyant bound"):

* On the **linear plant**, every agent whose run never makes the plant's actuator limits act
  has J ≥ J*; the leaderboard checks that and fails naming the scenario, seed and agent
  (:class:`BoundViolation`). A run that saturated the actuator is outside what J* bounds
  (the plant's projection is not a command), so it is reported, not checked.
* On the **nonlinear plant** J* is that of the linearization about the level car, without
  the dead time: a reference point labelled ``linearized``, not a bound.

Bounds are cached per scenario hash (:func:`taps_gym.provenance.scenario_hash`: the resolved
scenario and the package version) and build of the compiled core, in ``$TAPS_CACHE_DIR``
(default ``~/.cache/taps-gym``), so a second leaderboard run on the same suite does not pay for
them again.
"""

from __future__ import annotations

import functools
import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from taps_gym import _core
from taps_gym.errors import TapsError
from taps_gym.provenance import file_digest
from taps_gym.scenarios import ScenarioSpec

__all__ = [
    "BOUND_FORMAT",
    "BOUND_RTOL",
    "BoundResult",
    "BoundViolation",
    "bound_kind",
    "cache_dir",
    "cached_bounds",
    "check_against_bound",
    "clairvoyant_bound",
]

#: How far below J* a cost may fall before it is a bug: the QP's tolerance (1e-10 relative)
#: plus the f32 actions and observations an agent runs on, with room to spare.
BOUND_RTOL = 1e-6


class BoundViolation(TapsError):
    """An agent's episode cost fell below the clairvoyant bound J*: a bug in the bound or the env."""


def bound_kind(spec: ScenarioSpec) -> str:
    """``"exact"`` on the linear plant, ``"linearized"`` on the nonlinear one (not a bound there)."""
    return "exact" if spec.plant == "linear" else "linearized"


@dataclass(frozen=True)
class BoundResult:
    """J* of one scenario over a list of seeds (arrays are per seed)."""

    scenario: str
    seeds: list[int]
    #: J*, the cost of the optimal plan.
    j_star: np.ndarray
    #: A certified lower bound of the optimum (J* itself where the sweep found it).
    lower: np.ndarray
    tracking: np.ndarray
    control: np.ndarray
    #: Per seed: ``"riccati"`` (no limit active), ``"structured"`` (the Riccati interior point),
    #: ``"qp-fallback"`` (clarabel, after the interior point did not converge) or ``"qp"``.
    method: list[str]
    iterations: np.ndarray
    max_violation: np.ndarray
    seconds: np.ndarray
    #: ``"exact"`` or ``"linearized"`` (:func:`bound_kind`).
    kind: str
    #: With ``plans=True``: the optimal commands of each seed, T × 4, in metres.
    plans: list[np.ndarray] | None = None
    #: With ``signals=True``: each seed's episode as the bound read it (``x0``, ``road`` w(0..T),
    #: ``reference`` y_d(1..T), ``params``), for independent checks.
    signals: list[dict[str, Any]] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (no plans)."""
        return {
            "scenario": self.scenario,
            "seeds": list(self.seeds),
            "j_star": [float(v) for v in self.j_star],
            "lower": [float(v) for v in self.lower],
            "tracking": [float(v) for v in self.tracking],
            "control": [float(v) for v in self.control],
            "method": list(self.method),
            "iterations": [int(v) for v in self.iterations],
            "max_violation": [float(v) for v in self.max_violation],
            "seconds": [float(v) for v in self.seconds],
            "kind": self.kind,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BoundResult:
        arr = {k: np.asarray(d[k], dtype=float) for k in ("j_star", "lower", "tracking", "control")}
        return cls(
            scenario=d["scenario"],
            seeds=[int(s) for s in d["seeds"]],
            method=list(d["method"]),
            iterations=np.asarray(d["iterations"], dtype=np.int64),
            max_violation=np.asarray(d["max_violation"], dtype=float),
            seconds=np.asarray(d["seconds"], dtype=float),
            kind=d["kind"],
            **arr,
        )


def clairvoyant_bound(
    spec: ScenarioSpec,
    seeds: Sequence[int],
    *,
    limits: bool = True,
    plans: bool = False,
    signals: bool = False,
    threads: int | None = None,
    **overrides: Any,
) -> BoundResult:
    """J* of ``spec`` for each of ``seeds`` (as a batch reset with that seed list would draw them).

    ``limits=False`` gives the optimum without the plant's limits (a looser bound); ``plans``
    returns the optimal commands and ``signals`` the episodes; ``overrides`` are env options
    (``duration``, ``params``, ...).
    """
    from taps_gym.vector import checked_seeds

    seed_list = checked_seeds(list(seeds), len(seeds)) if len(seeds) else []
    if not seed_list:
        raise TapsError("`seeds` is empty (allowed: one seed or more)")
    env = spec.make_vec(num_envs=1, **overrides)
    try:
        out = _core.clairvoyant_bound(
            env._sim,
            [int(s) for s in seed_list],
            limits=limits,
            threads=threads,
            plans=plans,
            signals=signals,
        )
    finally:
        env.close()
    return BoundResult(
        scenario=spec.key,
        seeds=[int(s) for s in seed_list],
        j_star=np.asarray(out["j_star"]),
        lower=np.asarray(out["lower"]),
        tracking=np.asarray(out["tracking"]),
        control=np.asarray(out["control"]),
        method=list(out["method"]),
        iterations=np.asarray(out["iterations"], dtype=np.int64),
        max_violation=np.asarray(out["max_violation"]),
        seconds=np.asarray(out["seconds"]),
        kind=bound_kind(spec),
        plans=list(out["plans"]) if plans else None,
        signals=list(out["signals"]) if signals else None,
    )


def cache_dir() -> Path:
    """Where bounds are cached: ``$TAPS_CACHE_DIR/bounds`` (default ``~/.cache/taps-gym/bounds``)."""
    root = os.environ.get("TAPS_CACHE_DIR") or Path.home() / ".cache" / "taps-gym"
    return Path(root) / "bounds"


def cached_bounds(
    spec: ScenarioSpec, seeds: Sequence[int], scenario_hash: str, *, use_cache: bool = True
) -> BoundResult:
    """:func:`clairvoyant_bound` of ``spec`` for ``seeds``, through the cache file of
    ``scenario_hash`` (the hash of the resolved scenario and the package version): seeds
    found there are read, the others computed and added."""
    path = cache_dir() / f"{scenario_hash}-{_core_digest()}-v{BOUND_FORMAT}.json"
    seeds = [int(s) for s in seeds]
    per_seed: dict[int, dict[str, Any]] = {}
    if use_cache and path.is_file():
        try:
            per_seed = {int(k): v for k, v in json.loads(path.read_text())["seeds"].items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            per_seed = {}  # an unreadable cache is recomputed, never trusted
    missing = [s for s in seeds if s not in per_seed]
    if missing:
        fresh = clairvoyant_bound(spec, missing).to_dict()
        for i, s in enumerate(missing):
            per_seed[s] = {k: fresh[k][i] for k in _PER_SEED}
        if use_cache:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".{os.getpid()}.{time.monotonic_ns()}.tmp")
                tmp.write_text(
                    json.dumps({"scenario": spec.key, "seeds": {str(k): v for k, v in per_seed.items()}})
                )
                tmp.replace(path)
            except OSError:  # a read-only home: the bound is still returned, just not kept
                pass
    cols = {k: [per_seed[s][k] for s in seeds] for k in _PER_SEED}
    return BoundResult.from_dict({**cols, "seeds": seeds, "scenario": spec.key, "kind": bound_kind(spec)})


@functools.cache
def _core_digest() -> str:
    """The first 12 hex digits of the compiled core's SHA-256: a cache entry is only read by the
    build that wrote it (a rebuild that changes the model or the bound changes the key)."""
    try:
        return file_digest(_core.__file__)[:12]
    except (OSError, TypeError):  # no file behind the module: no cache shared across processes
        return f"pid{os.getpid()}"


#: The per-seed entries of a bound, as a cache file keeps them.
_PER_SEED = ("j_star", "lower", "tracking", "control", "method", "iterations", "max_violation", "seconds")
#: The cache's format; a change of how J* is computed bumps it, so no old value is read.
BOUND_FORMAT = 1


def check_against_bound(
    agent: str,
    scenario: str,
    seeds: Sequence[int],
    costs: np.ndarray,
    bound: BoundResult,
    checked: np.ndarray,
) -> None:
    """Raise :class:`BoundViolation` when a checked run's J is below J* by more than :data:`BOUND_RTOL`.

    ``checked`` marks the runs that J* bounds (the linear plant, no actuator limit acted).
    """
    for seed, j, js, ok in zip(seeds, costs, bound.j_star, checked, strict=True):
        if ok and j < js * (1.0 - BOUND_RTOL):
            raise BoundViolation(
                f"agent {agent!r} on scenario {scenario!r}, seed {seed}: J = {j:.10g} is below the "
                f"clairvoyant bound J* = {js:.10g} (by {(js - j) / js:.3g} relative; allowed: "
                f">= J*·(1 − {BOUND_RTOL:g})): a bug in the bound or in the env"
            )
