"""Interval estimates for the leaderboard, after the method of rliable.

A leaderboard row is a handful of seeds on a handful of scenarios, so a bare mean
ranks agents on noise. This module gives every aggregate an honest uncertainty,
implementing with numpy alone the published method of rliable (Agarwal et al.,
"Deep Reinforcement Learning at the Edge of the Statistical Precipice", NeurIPS
2021, https://github.com/google-research/rliable):

* **stratified bootstrap** confidence intervals (:func:`stratified_bootstrap`):
  the runs of each task are resampled with replacement, independently per task,
  while the set of tasks stays fixed; intervals are percentile intervals;
* the **interquartile mean** (:func:`iqm`, :func:`iqm_of_runs`): the mean of the
  middle 50 % of all runs pooled, robust to outlier runs yet less noisy than the
  median;
* **performance profiles** (:func:`performance_profile`): for each threshold τ the
  fraction of runs with a score ≤ τ, each task weighted equally;
* the **probability of improvement** (:func:`probability_of_improvement`): the
  chance that a run of one agent beats a run of another on the same task (the
  normalized Mann–Whitney U), averaged over tasks.

Data model: the scores of one agent are a sequence with one 1-D array per task
(scenario), holding that task's runs (seeds); tasks may have different numbers of
runs. **Lower is better everywhere** (costs J, regrets J/J* >= 1), unlike rliable
where higher scores are better: performance profiles count runs at or *below* τ,
and "better" means "lower" unless a function's ``lower_is_better`` says otherwise.

Two details go beyond rliable. Every interval contains its point estimate exactly
(``lo <= point <= hi``; the point is the statistic of the data, and a percentile
bound on the wrong side of it is moved onto it), and data with no spread at all
(every task a single run or identical runs) gives the zero-width interval
``[point, point]`` with no round-off. Bad input raises :class:`ValueError` naming
the argument and what it allows.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "Interval",
    "Scores",
    "Statistic",
    "format_rank_band",
    "geometric_mean_of_task_means",
    "improvement_matrix",
    "iqm",
    "iqm_of_runs",
    "mean_of_task_means",
    "performance_profile",
    "performance_profile_interval",
    "plot_improvement_matrix",
    "plot_performance_profile",
    "probability_of_improvement",
    "probability_of_improvement_interval",
    "rank_bands",
    "stratified_bootstrap",
]

Scores: TypeAlias = Sequence[ArrayLike]
"""One agent's scores: one 1-D array per task, of that task's runs (lower is better)."""

Statistic: TypeAlias = Callable[[Sequence[np.ndarray]], float]
"""A statistic of one agent's scores: per-task 1-D arrays in, one number out."""


# --------------------------------------------------------------------------- validation


def _check_tasks(tasks: Scores, name: str = "tasks") -> list[np.ndarray]:
    """Float64 copies of the tasks, after checking there is at least one and each is a non-empty finite 1-D array."""
    if isinstance(tasks, str | bytes) or not isinstance(tasks, Sequence | np.ndarray):
        raise ValueError(
            f"`{name}` must be a sequence of 1-D score arrays, one per task, got {type(tasks).__name__}"
        )
    if len(tasks) == 0:
        raise ValueError(f"`{name}` is empty: it needs at least one task (a 1-D array of its runs' scores)")
    out = []
    for i, task in enumerate(tasks):
        try:
            a = np.array(task, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"`{name}[{i}]` must be a 1-D array of numbers ({err})") from None
        if a.ndim != 1:
            raise ValueError(f"`{name}[{i}]` must be a 1-D array of run scores, got shape {a.shape}")
        if a.size == 0:
            raise ValueError(f"`{name}[{i}]` is empty: every task needs at least one run")
        finite = np.isfinite(a)
        if not finite.all():
            raise ValueError(
                f"`{name}[{i}]` holds a non-finite score ({a[~finite][0]}): scores must be finite numbers"
            )
        out.append(a)
    return out


def _check_options(reps: int, confidence: float, seed: int) -> None:
    if isinstance(reps, bool) or not isinstance(reps, int | np.integer) or reps < 1:
        raise ValueError(f"`reps` must be an integer >= 1, got {reps!r}")
    if (
        isinstance(confidence, bool)
        or not isinstance(confidence, int | float | np.floating)
        or not 0.0 < confidence < 1.0
    ):
        raise ValueError(f"`confidence` must be a number strictly between 0 and 1, got {confidence!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"`seed` must be an integer >= 0, got {seed!r}")


def _check_taus(taus: ArrayLike) -> np.ndarray:
    try:
        t = np.array(taus, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"`taus` must be a 1-D array of numbers ({err})") from None
    if t.ndim > 1:
        raise ValueError(f"`taus` must be a number or a 1-D array of thresholds, got shape {t.shape}")
    t = np.atleast_1d(t)
    if t.size == 0:
        raise ValueError("`taus` is empty: it needs at least one threshold")
    if not np.isfinite(t).all():
        raise ValueError(f"`taus` must be finite numbers, got {t[~np.isfinite(t)][0]}")
    return t


def _finite_scalar(value: object, what: str) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{what} must return a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{what} returned {v}: it must be finite")
    return v


def _no_spread(tasks: Sequence[np.ndarray]) -> bool:
    """True when resampling cannot change any task (single runs or identical runs)."""
    return all(t.min() == t.max() for t in tasks)


# --------------------------------------------------------------------------- point statistics


def iqm(x: ArrayLike) -> float:
    """Interquartile mean: the mean of the middle 50 % of the (flattened) scores.

    rliable's definition, equal to ``scipy.stats.trim_mean(x, 0.25)``: ``n // 4``
    values are cut at each end (none for fewer than 4 values).
    """
    try:
        a = np.array(x, dtype=np.float64).ravel()
    except (TypeError, ValueError) as err:
        raise ValueError(f"`x` must be an array of numbers ({err})") from None
    if a.size == 0:
        raise ValueError("`x` is empty: the interquartile mean needs at least one score")
    if not np.isfinite(a).all():
        raise ValueError(f"`x` holds a non-finite score ({a[~np.isfinite(a)][0]}): scores must be finite")
    k = a.size // 4
    return float(np.mean(np.sort(a)[k : a.size - k]))


def mean_of_task_means(tasks: Scores) -> float:
    """The mean over tasks of each task's mean over runs (every task weighs the same)."""
    data = _check_tasks(tasks)
    return float(np.mean([t.mean() for t in data]))


def iqm_of_runs(tasks: Scores) -> float:
    """The interquartile mean of all runs of all tasks pooled (rliable's IQM aggregate).

    Pooling weighs a task by its number of runs; with equal runs per task, as on
    the leaderboard, every task weighs the same.
    """
    return iqm(np.concatenate(_check_tasks(tasks)))


def geometric_mean_of_task_means(tasks: Scores) -> float:
    """``exp(mean over tasks of log(task mean))``: the leaderboard's headline for regrets J/J*.

    A ratio's natural average: halving the regret on one scenario offsets doubling it
    on another. Every score must be positive (regrets are >= 1), so that every
    bootstrap resample's task means are positive too.
    """
    data = _check_tasks(tasks)
    for i, t in enumerate(data):
        if t.min() <= 0.0:
            raise ValueError(
                f"`tasks[{i}]` holds the non-positive score {t.min()}: the geometric mean needs scores > 0 "
                "(e.g. regrets J/J* >= 1)"
            )
    return float(np.exp(np.mean(np.log([t.mean() for t in data]))))


# Vectorized twins of the built-in statistics: each maps the resampled tasks, (reps, n_i) arrays,
# to the (reps,) statistic, so the bootstrap needs no Python loop over resamples.
def _batched_mean_of_task_means(samples: Sequence[np.ndarray]) -> np.ndarray:
    return np.mean(np.stack([s.mean(axis=1) for s in samples], axis=1), axis=1)


def _batched_iqm_of_runs(samples: Sequence[np.ndarray]) -> np.ndarray:
    pooled = np.sort(np.concatenate(samples, axis=1), axis=1)
    k = pooled.shape[1] // 4
    return pooled[:, k : pooled.shape[1] - k].mean(axis=1)


def _batched_geometric_mean_of_task_means(samples: Sequence[np.ndarray]) -> np.ndarray:
    means = np.stack([s.mean(axis=1) for s in samples], axis=1)
    return np.exp(np.mean(np.log(means), axis=1))


_BATCHED: dict[Callable[..., float], Callable[[Sequence[np.ndarray]], np.ndarray]] = {
    mean_of_task_means: _batched_mean_of_task_means,
    iqm_of_runs: _batched_iqm_of_runs,
    geometric_mean_of_task_means: _batched_geometric_mean_of_task_means,
}


# --------------------------------------------------------------------------- bootstrap


@dataclass(frozen=True)
class Interval:
    """A point estimate and its confidence interval, ``lo <= point <= hi``.

    ``confidence`` is the nominal coverage (0.95 for a 95 % interval) and ``reps``
    the number of bootstrap resamples behind it.
    """

    point: float
    lo: float
    hi: float
    confidence: float
    reps: int

    def __post_init__(self) -> None:
        # Plain Python numbers, so an Interval compares, prints and serializes like one.
        for field in ("point", "lo", "hi", "confidence"):
            object.__setattr__(self, field, float(getattr(self, field)))
        object.__setattr__(self, "reps", int(self.reps))
        if not self.lo <= self.point <= self.hi:
            raise ValueError(
                f"an Interval needs lo <= point <= hi, got {self.lo} <= {self.point} <= {self.hi}"
            )
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(f"`confidence` must be strictly between 0 and 1, got {self.confidence}")
        if self.reps < 1:
            raise ValueError(f"`reps` must be >= 1, got {self.reps}")

    @property
    def width(self) -> float:
        """``hi - lo``."""
        return self.hi - self.lo

    def contains(self, value: float) -> bool:
        """Whether ``lo <= value <= hi``."""
        return self.lo <= value <= self.hi


def _draw_indices(sizes: Sequence[int], reps: int, rng: np.random.Generator) -> list[np.ndarray]:
    """The resampled run indices of each task, (reps, n_i), all drawn at once per task.

    The stream depends only on the seed and the run counts, so one seed resamples
    the same runs whatever the statistic. A single run needs no draw.
    """
    return [
        np.zeros((reps, 1), dtype=np.intp) if n == 1 else rng.integers(0, n, size=(reps, n)) for n in sizes
    ]


def _row_bincount(ids: np.ndarray, size: int) -> np.ndarray:
    """Counts of each value in ``range(size)`` per row of the (reps, n) integer array ``ids``."""
    reps = ids.shape[0]
    flat = (ids + size * np.arange(reps)[:, None]).ravel()
    return np.bincount(flat, minlength=reps * size).reshape(reps, size)


def _percentile_interval(point: float, dist: np.ndarray, confidence: float, reps: int) -> Interval:
    alpha = 1.0 - confidence
    lo, hi = np.quantile(dist, [alpha / 2, 1.0 - alpha / 2])
    # The percentile interval of a biased statistic can miss the point by a little; widen onto it.
    return Interval(point, min(float(lo), point), max(float(hi), point), confidence, reps)


def stratified_bootstrap(
    tasks: Scores,
    statistic: Statistic,
    *,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Interval:
    """``statistic(tasks)`` and its percentile confidence interval by stratified bootstrap.

    Each resample draws, for every task independently, as many runs as it has with
    replacement; the tasks themselves stay fixed (rliable's ``StratifiedBootstrap``).
    ``statistic`` maps a sequence of per-task 1-D arrays to a number. The built-in
    :func:`mean_of_task_means`, :func:`iqm_of_runs` and
    :func:`geometric_mean_of_task_means` are evaluated on all resamples at once;
    any other callable is called once per resample. The result is deterministic for
    a given ``seed``; a task with a single run or identical runs contributes no
    spread, and when every task is so the interval is exactly ``[point, point]``.
    """
    data = _check_tasks(tasks)
    _check_options(reps, confidence, seed)
    if not callable(statistic):
        raise TypeError(f"`statistic` must be callable, got {type(statistic).__name__}")
    point = _finite_scalar(statistic(data), "`statistic`")
    if _no_spread(data):
        return Interval(point, point, point, confidence, reps)
    idx = _draw_indices([t.size for t in data], reps, np.random.default_rng(seed))
    batched = _BATCHED.get(statistic)
    if batched is not None:
        dist = batched([t[i] for t, i in zip(data, idx, strict=True)])
    else:
        dist = np.array(
            [
                _finite_scalar(statistic([t[i[r]] for t, i in zip(data, idx, strict=True)]), "`statistic`")
                for r in range(reps)
            ]
        )
    return _percentile_interval(point, dist, confidence, reps)


# --------------------------------------------------------------------------- probability of improvement


def _check_pair(x_tasks: Scores, y_tasks: Scores) -> tuple[list[np.ndarray], list[np.ndarray]]:
    x, y = _check_tasks(x_tasks, "x_tasks"), _check_tasks(y_tasks, "y_tasks")
    if len(x) != len(y):
        raise ValueError(
            f"`x_tasks` has {len(x)} tasks but `y_tasks` has {len(y)}: "
            "the probability of improvement compares the same tasks, in the same order"
        )
    return x, y


def _improvement(
    x: Sequence[np.ndarray],
    y: Sequence[np.ndarray],
    x_idx: Sequence[np.ndarray],
    y_idx: Sequence[np.ndarray],
    lower_is_better: bool,
) -> np.ndarray:
    """P(X better than Y) averaged over tasks, for each of the (reps, n_i) index resamples.

    Per task the values of both samples are ranked together once; each resample is
    then a histogram over those ranks, and the pair counts (x below y, ties) are
    exact integers, so ties give exactly 0.5.
    """
    per_task = []
    for xt, yt, xi, yi in zip(x, y, x_idx, y_idx, strict=True):
        values, inverse = np.unique(np.concatenate([xt, yt]), return_inverse=True)
        k = values.size
        hx = _row_bincount(inverse[: xt.size][xi], k)
        hy = _row_bincount(inverse[xt.size :][yi], k)
        if lower_is_better:  # pairs with x < y: each y meets the x values ranked below it
            wins = np.sum(hy * (np.cumsum(hx, axis=1) - hx), axis=1)
        else:
            wins = np.sum(hx * (np.cumsum(hy, axis=1) - hy), axis=1)
        ties = np.sum(hx * hy, axis=1)
        per_task.append((2 * wins + ties) / (2 * xt.size * yt.size))
    # Summed in task order, so a resample equal to the data gives the point's very bits.
    return sum(per_task[1:], per_task[0]) / len(per_task)


def probability_of_improvement(x_tasks: Scores, y_tasks: Scores, *, lower_is_better: bool = True) -> float:
    """rliable's P(X better than Y): the mean over tasks of P(x_i better than y_j) + ½ P(x_i = y_j).

    Per task this is the Mann–Whitney U statistic divided by ``n·m``, over every
    pair of a run of X and a run of Y on that task. Better means lower unless
    ``lower_is_better=False``. Both agents need the same tasks in the same order;
    a task's run counts may differ. 0.5 means no difference, 1.0 that every run of X
    beats every run of Y.
    """
    x, y = _check_pair(x_tasks, y_tasks)
    identity = [np.arange(t.size)[None, :] for t in x], [np.arange(t.size)[None, :] for t in y]
    return float(_improvement(x, y, *identity, lower_is_better)[0])


def probability_of_improvement_interval(
    x_tasks: Scores,
    y_tasks: Scores,
    *,
    lower_is_better: bool = True,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Interval:
    """:func:`probability_of_improvement` with its stratified-bootstrap percentile interval.

    X and Y are resampled independently, each stratified by task (rliable's
    ``StratifiedIndependentBootstrap``). Deterministic for a given ``seed``; two
    deterministic agents (no spread in either) give exactly ``[point, point]``.
    """
    x, y = _check_pair(x_tasks, y_tasks)
    _check_options(reps, confidence, seed)
    point = probability_of_improvement(x, y, lower_is_better=lower_is_better)
    if _no_spread(x) and _no_spread(y):
        return Interval(point, point, point, confidence, reps)
    rng = np.random.default_rng(seed)
    x_idx = _draw_indices([t.size for t in x], reps, rng)
    y_idx = _draw_indices([t.size for t in y], reps, rng)
    dist = _improvement(x, y, x_idx, y_idx, lower_is_better)
    return _percentile_interval(point, dist, confidence, reps)


def improvement_matrix(scores: Mapping[str, Scores], *, lower_is_better: bool = True) -> np.ndarray:
    """``matrix[i, j]`` = P(agent i better than agent j), agents in ``scores``' order (the input of
    :func:`plot_improvement_matrix`); the diagonal is 0.5."""
    names = list(scores)
    if not names:
        raise ValueError("`scores` is empty: it needs at least one agent")
    matrix = np.full((len(names), len(names)), 0.5)
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            if i != j:
                matrix[i, j] = probability_of_improvement(
                    scores[a], scores[b], lower_is_better=lower_is_better
                )
    return matrix


# --------------------------------------------------------------------------- performance profiles


def _task_fractions(task: np.ndarray, taus: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Fraction of each resample's runs at or below each τ, (reps, n_taus), from exact counts."""
    order = np.argsort(task, kind="stable")
    rank = np.empty(task.size, dtype=np.intp)
    rank[order] = np.arange(task.size)
    # Runs at or below τ are the first `below` in sorted order; a resample's count of them is the
    # cumulative histogram of its runs' ranks there.
    below = np.searchsorted(task[order], taus, side="right")
    cum = np.zeros((idx.shape[0], task.size + 1), dtype=np.int64)
    np.cumsum(_row_bincount(rank[idx], task.size), axis=1, out=cum[:, 1:])
    return cum[:, below] / task.size


def _profile(data: Sequence[np.ndarray], taus: np.ndarray, idx: Sequence[np.ndarray]) -> np.ndarray:
    per_task = [_task_fractions(t, taus, i) for t, i in zip(data, idx, strict=True)]
    return sum(per_task[1:], per_task[0]) / len(per_task)


def performance_profile(tasks: Scores, taus: ArrayLike) -> np.ndarray:
    """For each threshold τ, the fraction of runs with a score <= τ, each task weighted equally.

    The mean over tasks of each task's fraction (rliable's score distribution, with
    "at or below" since lower is better here): non-decreasing in τ, 0 below the
    lowest score, 1 from the highest. Returns a 1-D array, one value per τ.
    """
    data, t = _check_tasks(tasks), _check_taus(taus)
    return _profile(data, t, [np.arange(d.size)[None, :] for d in data])[0]


def performance_profile_interval(
    tasks: Scores,
    taus: ArrayLike,
    *,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(point, lo, hi)``: :func:`performance_profile` and its pointwise stratified-bootstrap interval.

    Each is a 1-D array over ``taus``; ``lo <= point <= hi`` holds at every τ, and
    the bounds are non-decreasing in τ like the profile.
    """
    data, t = _check_tasks(tasks), _check_taus(taus)
    _check_options(reps, confidence, seed)
    point = performance_profile(data, t)
    if _no_spread(data):
        return point, point.copy(), point.copy()
    idx = _draw_indices([d.size for d in data], reps, np.random.default_rng(seed))
    dist = _profile(data, t, idx)
    alpha = 1.0 - confidence
    lo, hi = np.quantile(dist, [alpha / 2, 1.0 - alpha / 2], axis=0)
    return point, np.minimum(lo, point), np.maximum(hi, point)


# --------------------------------------------------------------------------- ranks


def rank_bands(
    intervals: Mapping[str, Interval], *, lower_is_better: bool = True
) -> dict[str, tuple[int, int]]:
    """The best and the worst rank each agent can hold given its interval and the others'.

    ``best = 1 +`` the number of agents whose interval lies entirely, strictly,
    better; ``worst = n -`` the number whose interval lies entirely worse. Agents
    with overlapping intervals share ranks; equal points tie. With disjoint
    intervals the bands are the exact ranks 1..n. Better means lower unless
    ``lower_is_better=False``.
    """
    for name, iv in intervals.items():
        if not isinstance(iv, Interval):
            raise TypeError(f"`intervals[{name!r}]` must be an Interval, got {type(iv).__name__}")
    n = len(intervals)
    bands = {}
    for name, a in intervals.items():
        if lower_is_better:
            better = sum(b.hi < a.lo for b in intervals.values())
            worse = sum(b.lo > a.hi for b in intervals.values())
        else:
            better = sum(b.lo > a.hi for b in intervals.values())
            worse = sum(b.hi < a.lo for b in intervals.values())
        bands[name] = (1 + better, n - worse)
    return bands


def format_rank_band(band: tuple[int, int]) -> str:
    """``"2"`` for a rank known exactly, ``"2–4"`` (en dash) for a band."""
    best, worst = band
    if not 1 <= best <= worst:
        raise ValueError(f"`band` must be (best, worst) with 1 <= best <= worst, got {band!r}")
    return str(best) if best == worst else f"{best}–{worst}"


# --------------------------------------------------------------------------- plots


def plot_performance_profile(
    profiles: Mapping[str, tuple[ArrayLike, ArrayLike, ArrayLike, ArrayLike]],
    path: str | Path,
    *,
    xlabel: str = "J / J*",
    title: str | None = None,
) -> Path:
    """Each agent's performance profile with its shaded interval, on a log τ axis from 1.

    ``profiles`` maps an agent to ``(taus, point, lo, hi)`` as
    :func:`performance_profile_interval` gives them (with its ``taus``). ``xlabel``
    names the score. Writes ``path`` (parent folders created) and returns it.
    """
    if not profiles:
        raise ValueError("`profiles` is empty: it needs at least one agent's (taus, point, lo, hi)")
    curves = {}
    for name, curve in profiles.items():
        if len(curve) != 4:
            raise ValueError(f"`profiles[{name!r}]` must be (taus, point, lo, hi), got {len(curve)} items")
        arrays = [np.asarray(c, dtype=np.float64) for c in curve]
        if any(a.ndim != 1 or a.shape != arrays[0].shape for a in arrays) or arrays[0].size == 0:
            raise ValueError(
                f"`profiles[{name!r}]`: taus, point, lo and hi must be non-empty 1-D arrays of one length"
            )
        curves[name] = arrays

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import LogFormatter

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=80)
    for name, (taus, point, lo, hi) in curves.items():
        order = np.argsort(taus)
        # Steps, not lines: a profile only changes at the τ it is evaluated at.
        (line,) = ax.plot(taus[order], point[order], lw=1.6, drawstyle="steps-post", label=name)
        ax.fill_between(
            taus[order], lo[order], hi[order], step="post", color=line.get_color(), alpha=0.25, lw=0
        )
    top = max(float(c[0].max()) for c in curves.values())
    ax.set_xscale("log")
    ax.set_xlim(1.0, top if top > 1.0 else 10.0)
    # Plain numbers (2, 3, 5) rather than 2×10⁰: regrets rarely span a decade.
    plain = LogFormatter(labelOnlyBase=False, minor_thresholds=(2.0, 0.5))
    ax.xaxis.set_major_formatter(plain)
    ax.xaxis.set_minor_formatter(plain)
    ax.set_ylim(0.0, 1.02)
    ax.set_xlabel(f"τ ({xlabel})")
    ax.set_ylabel(f"fraction of runs with {xlabel} ≤ τ")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title or "Performance profiles (shaded: confidence interval)")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out


def plot_improvement_matrix(
    agents: Sequence[str], matrix: ArrayLike, path: str | Path, *, title: str | None = None
) -> Path:
    """A heat map of ``matrix[i][j]`` = P(agent i better than agent j), every cell annotated.

    The diverging colour map is centred at 0.5 (no difference); NaN cells (e.g. an
    unfilled diagonal) are grey. Writes ``path`` (parent folders created) and returns it.
    """
    names = list(agents)
    m = np.asarray(matrix, dtype=np.float64)
    if not names:
        raise ValueError("`agents` is empty: it needs at least one agent")
    if m.shape != (len(names), len(names)):
        raise ValueError(
            f"`matrix` must be {len(names)} × {len(names)} (one row and column per agent), got {m.shape}"
        )
    known = m[~np.isnan(m)]
    if known.size and not ((known >= 0.0) & (known <= 1.0)).all():
        raise ValueError("`matrix` holds probabilities: its values must lie in [0, 1] (or be NaN)")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    size = 1.6 + 0.9 * len(names)
    fig, ax = plt.subplots(figsize=(size + 1.2, size), dpi=80)
    cmap = matplotlib.colormaps["RdBu"].with_extremes(bad="0.85")
    image = ax.imshow(np.ma.masked_invalid(m), cmap=cmap, vmin=0.0, vmax=1.0)
    for i in range(len(names)):
        for j in range(len(names)):
            v = m[i, j]
            text = "–" if np.isnan(v) else f"{v:.2f}"
            # White on the dark ends of the map, black near 0.5.
            colour = "white" if not np.isnan(v) and abs(v - 0.5) > 0.3 else "black"
            ax.text(j, i, text, ha="center", va="center", color=colour, fontsize=9)
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, rotation=35, ha="right", fontsize=8)
    ax.set_yticks(range(len(names)))
    ax.set_yticklabels(names, fontsize=8)
    ax.set_xlabel("agent j")
    ax.set_ylabel("agent i")
    fig.colorbar(image, ax=ax, label="P(i better than j)")
    ax.set_title(title or "Probability of improvement P(row better than column)", fontsize=10)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out
