"""taps_gym.stats: rliable's interval estimates, checked against SciPy and against their definitions.

SciPy is the reference for the point statistics (trim_mean for the IQM, mannwhitneyu for the
probability of improvement); the bootstrap is checked by its coverage on data with a known mean,
by exact results where resampling cannot change anything, and by the vectorized paths agreeing
with the generic per-resample loop on the same draws.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st
from taps_gym.stats import (
    Interval,
    format_rank_band,
    geometric_mean_of_task_means,
    improvement_matrix,
    iqm,
    iqm_of_runs,
    mean_of_task_means,
    performance_profile,
    performance_profile_interval,
    plot_improvement_matrix,
    plot_performance_profile,
    probability_of_improvement,
    probability_of_improvement_interval,
    rank_bands,
    stratified_bootstrap,
)

BUILTIN = (mean_of_task_means, iqm_of_runs, geometric_mean_of_task_means)

# Scores as hypothesis draws them: few distinct values too, so ties are common.
score = st.one_of(
    st.floats(min_value=1.0, max_value=1e3, allow_nan=False, allow_infinity=False),
    st.integers(min_value=1, max_value=4).map(float),
)
task = st.lists(score, min_size=1, max_size=12)


def noisy_tasks(seed: int = 7) -> list[np.ndarray]:
    """Three positive tasks of unequal sizes, one a single run."""
    rng = np.random.default_rng(seed)
    return [rng.lognormal(0.5, 0.4, 17), rng.lognormal(1.0, 0.2, 9) + 1.0, np.array([2.5])]


# --------------------------------------------------------------------------- point statistics


@pytest.mark.parametrize("n", [*range(1, 14), 40, 101])
def test_iqm_matches_scipy_trim_mean(n: int) -> None:
    x = np.random.default_rng(n).standard_cauchy(n)  # heavy tails: the trimmed ends matter
    assert iqm(x) == pytest.approx(scipy.stats.trim_mean(x, 0.25), rel=1e-12, abs=1e-12)


@given(st.lists(st.floats(min_value=-1e6, max_value=1e6), min_size=1, max_size=60))
def test_iqm_matches_scipy_trim_mean_property(xs: list[float]) -> None:
    assert iqm(xs) == pytest.approx(scipy.stats.trim_mean(xs, 0.25), rel=1e-9, abs=1e-9)


def test_iqm_of_runs_pools_every_run() -> None:
    tasks = noisy_tasks()
    pooled = np.concatenate(tasks)
    assert iqm_of_runs(tasks) == pytest.approx(scipy.stats.trim_mean(pooled, 0.25), rel=1e-12)
    grid = np.stack([pooled, pooled[::-1] + 1.0])
    assert iqm(grid) == pytest.approx(scipy.stats.trim_mean(grid, 0.25, axis=None), rel=1e-12)  # flattened


def test_aggregates_on_known_values() -> None:
    tasks = [[1.0, 3.0], [8.0]]
    assert mean_of_task_means(tasks) == pytest.approx(5.0)  # (2 + 8) / 2: every task weighs the same
    assert geometric_mean_of_task_means(tasks) == pytest.approx(4.0)  # sqrt(2 · 8)
    assert geometric_mean_of_task_means([[3.0, 3.0]]) == pytest.approx(3.0)


@pytest.mark.parametrize("bad", [0.0, -1.0])
def test_geometric_mean_rejects_non_positive_scores(bad: float) -> None:
    with pytest.raises(ValueError, match=r"tasks\[1\].*non-positive"):
        geometric_mean_of_task_means([[1.0, 2.0], [3.0, bad]])


# --------------------------------------------------------------------------- Interval


def test_interval_width_contains_and_invariant() -> None:
    iv = Interval(2.0, 1.5, 3.0, 0.95, 100)
    assert iv.width == 1.5
    assert iv.contains(1.5) and iv.contains(3.0) and iv.contains(2.2)
    assert not iv.contains(1.49) and not iv.contains(3.01)
    with pytest.raises(ValueError, match="lo <= point <= hi"):
        Interval(1.0, 1.5, 3.0, 0.95, 100)
    with pytest.raises(ValueError, match="confidence"):
        Interval(2.0, 1.5, 3.0, 1.0, 100)
    with pytest.raises(dataclasses.FrozenInstanceError):
        iv.lo = 0.0  # type: ignore[misc]


# --------------------------------------------------------------------------- bootstrap


def coverage(
    statistic: Callable[[Sequence[np.ndarray]], float],
    draw: Callable[[np.random.Generator], list[np.ndarray]],
    truth: float,
    confidence: float,
    trials: int = 300,
) -> float:
    hits = 0
    for trial in range(trials):
        tasks = draw(np.random.default_rng(1000 + trial))
        iv = stratified_bootstrap(tasks, statistic, reps=500, confidence=confidence, seed=trial)
        hits += iv.contains(truth)
    return hits / trials


MU, SIGMA = np.array([1.0, 4.0, 10.0]), np.array([0.5, 2.0, 3.0])


def draw_normal(rng: np.random.Generator) -> list[np.ndarray]:
    return [rng.normal(m, s, 40) for m, s in zip(MU, SIGMA, strict=True)]


def test_bootstrap_coverage_of_the_mean() -> None:
    # Percentile intervals from 40 runs per task cover a little under nominal; 300 trials have a
    # binomial sd of about 0.013 around 0.95, so 0.90..0.99 fails only on a real coverage error.
    truth = float(MU.mean())
    cov95 = coverage(mean_of_task_means, draw_normal, truth, 0.95)
    cov50 = coverage(mean_of_task_means, draw_normal, truth, 0.50)
    assert 0.90 <= cov95 <= 0.99, cov95
    assert 0.35 <= cov50 <= 0.65, cov50
    assert cov50 < cov95 - 0.25


def test_bootstrap_coverage_of_the_geometric_mean() -> None:
    m, s = np.array([0.2, 0.8, 1.5]), np.array([0.3, 0.5, 0.4])

    def draw(rng: np.random.Generator) -> list[np.ndarray]:
        return [rng.lognormal(mi, si, 40) for mi, si in zip(m, s, strict=True)]

    truth = float(np.exp(np.mean(m + s**2 / 2)))  # exp(mean of log E[X_i]), E[X_i] = exp(m + s²/2)
    cov95 = coverage(geometric_mean_of_task_means, draw, truth, 0.95)
    assert 0.90 <= cov95 <= 0.99, cov95


@pytest.mark.parametrize(
    "statistic",
    [*BUILTIN, lambda t: float(np.median(np.concatenate(t)))],
    ids=["mean", "iqm", "geomean", "generic-median"],
)
def test_constant_tasks_give_the_point_exactly(statistic: Callable[[Sequence[np.ndarray]], float]) -> None:
    # Values whose sums round: any resampling arithmetic would show up as float noise.
    tasks = [np.full(7, 0.1), np.full(5, 1 / 3), np.array([2.7])]
    iv = stratified_bootstrap(tasks, statistic, reps=300)
    assert iv.lo == iv.point == iv.hi == statistic(tasks)
    assert iv.width == 0.0


def test_a_constant_task_contributes_no_spread() -> None:
    noisy = np.random.default_rng(3).normal(5.0, 1.0, 30)
    alone = stratified_bootstrap([noisy], mean_of_task_means, reps=1000, seed=4)
    # The constant task comes second, so the noisy task's draws are the same in both runs.
    both = stratified_bootstrap([noisy, np.full(6, 2.0)], mean_of_task_means, reps=1000, seed=4)
    assert both.point == pytest.approx((alone.point + 2.0) / 2)
    assert both.lo == pytest.approx((alone.lo + 2.0) / 2, rel=1e-12)
    assert both.hi == pytest.approx((alone.hi + 2.0) / 2, rel=1e-12)


def test_bootstrap_is_deterministic_per_seed() -> None:
    tasks = noisy_tasks()
    for statistic in BUILTIN:
        a = stratified_bootstrap(tasks, statistic, reps=400, seed=11)
        assert stratified_bootstrap(tasks, statistic, reps=400, seed=11) == a
        b = stratified_bootstrap(tasks, statistic, reps=400, seed=12)
        assert b.point == a.point
        assert (b.lo, b.hi) != (a.lo, a.hi)


@pytest.mark.parametrize("statistic", BUILTIN, ids=["mean", "iqm", "geomean"])
def test_vectorized_statistics_match_the_generic_loop(
    statistic: Callable[[Sequence[np.ndarray]], float],
) -> None:
    # A lambda is not recognized as built-in, so it takes the per-resample loop on the same draws.
    tasks = noisy_tasks()
    fast = stratified_bootstrap(tasks, statistic, reps=300, confidence=0.9, seed=5)
    slow = stratified_bootstrap(tasks, lambda t: statistic(t), reps=300, confidence=0.9, seed=5)
    assert fast.point == slow.point
    assert fast.lo == pytest.approx(slow.lo, rel=1e-12)
    assert fast.hi == pytest.approx(slow.hi, rel=1e-12)
    assert fast.lo < fast.point < fast.hi


def test_resampling_is_stratified_by_task() -> None:
    tasks = [np.arange(10.0), 100.0 + np.arange(4.0), np.array([1000.0])]
    seen: list[list[np.ndarray]] = []

    def record(t: Sequence[np.ndarray]) -> float:
        seen.append([np.array(x) for x in t])
        return 0.0

    stratified_bootstrap(tasks, record, reps=50)
    assert len(seen) == 51  # the point, then one call per resample
    for resample in seen:
        assert len(resample) == len(tasks)  # tasks stay fixed
        for got, original in zip(resample, tasks, strict=True):
            assert got.shape == original.shape
            assert np.isin(got, original).all()  # runs drawn only from their own task
    # With replacement: some resample repeats a run of the first task.
    assert any(np.unique(r[0]).size < 10 for r in seen[1:])


def test_a_percentile_bound_beyond_the_point_moves_onto_it() -> None:
    # A narrow interval of a skewed sample's mean: the bootstrap median often misses the point.
    tasks = [[1.0, 1.0, 1.0, 2.0, 50.0]]
    intervals = [
        stratified_bootstrap(tasks, mean_of_task_means, reps=100, confidence=0.02, seed=s) for s in range(20)
    ]
    assert all(iv.lo <= iv.point == 11.0 <= iv.hi for iv in intervals)
    assert any(iv.width > 0 and iv.point in (iv.lo, iv.hi) for iv in intervals)


@settings(max_examples=60, deadline=None)
@given(st.lists(task, min_size=1, max_size=4), st.sampled_from(BUILTIN), st.integers(0, 2**16))
def test_interval_always_holds_its_point(
    tasks: list[list[float]], statistic: Callable[[Sequence[np.ndarray]], float], seed: int
) -> None:
    iv = stratified_bootstrap(tasks, statistic, reps=64, confidence=0.8, seed=seed)
    assert iv.point == statistic(tasks)
    assert iv.lo <= iv.point <= iv.hi
    lo, hi = min(map(min, tasks)), max(map(max, tasks))
    assert lo - 1e-9 <= iv.lo and iv.hi <= hi + 1e-9  # averages stay within the data's range


# --------------------------------------------------------------------------- probability of improvement


def test_improvement_matches_mann_whitney_on_one_task() -> None:
    rng = np.random.default_rng(8)
    x, y = rng.integers(0, 6, 23).astype(float), rng.integers(1, 7, 31).astype(float)  # many ties
    u_x_higher = scipy.stats.mannwhitneyu(x, y).statistic  # pairs x > y, plus half the ties
    assert probability_of_improvement([x], [y], lower_is_better=False) == pytest.approx(
        u_x_higher / (x.size * y.size), rel=1e-12
    )
    u_x_lower = scipy.stats.mannwhitneyu(y, x).statistic
    assert probability_of_improvement([x], [y]) == pytest.approx(u_x_lower / (x.size * y.size), rel=1e-12)


def test_improvement_averages_tasks() -> None:
    rng = np.random.default_rng(9)
    xs = [rng.normal(0.0, 1.0, n) for n in (5, 12, 30)]
    ys = [rng.normal(0.3, 1.0, n) for n in (8, 12, 3)]
    per_task = [
        scipy.stats.mannwhitneyu(y, x).statistic / (x.size * y.size) for x, y in zip(xs, ys, strict=True)
    ]
    assert probability_of_improvement(xs, ys) == pytest.approx(np.mean(per_task), rel=1e-12)


def test_identical_agents_tie_exactly() -> None:
    noisy = noisy_tasks()
    assert probability_of_improvement(noisy, noisy) == 0.5
    deterministic = [np.full(5, 1.7), np.full(3, 2.2)]
    assert probability_of_improvement(deterministic, deterministic) == 0.5
    iv = probability_of_improvement_interval(deterministic, deterministic, reps=200)
    assert (iv.point, iv.lo, iv.hi) == (0.5, 0.5, 0.5)


def test_an_agent_better_on_every_run_has_probability_one() -> None:
    rng = np.random.default_rng(10)
    x = [rng.uniform(1.0, 2.0, 10), rng.uniform(1.0, 2.0, 7)]
    y = [rng.uniform(3.0, 4.0, 10), rng.uniform(2.5, 4.0, 9)]
    assert probability_of_improvement(x, y) == 1.0
    assert probability_of_improvement(y, x) == 0.0
    assert probability_of_improvement(x, y, lower_is_better=False) == 0.0
    iv = probability_of_improvement_interval(x, y, reps=300)
    assert (iv.point, iv.lo, iv.hi) == (1.0, 1.0, 1.0)


@settings(max_examples=80, deadline=None)
@given(
    st.integers(1, 4).flatmap(
        lambda k: st.tuples(st.lists(task, min_size=k, max_size=k), st.lists(task, min_size=k, max_size=k))
    )
)
def test_improvement_is_antisymmetric(pair: tuple[list[list[float]], list[list[float]]]) -> None:
    x, y = pair
    p_xy, p_yx = probability_of_improvement(x, y), probability_of_improvement(y, x)
    assert 0.0 <= p_xy <= 1.0
    assert p_xy + p_yx == pytest.approx(1.0, abs=1e-12)
    assert probability_of_improvement(x, y, lower_is_better=False) == pytest.approx(p_yx, abs=1e-12)


def test_improvement_interval_is_deterministic_and_holds_the_point() -> None:
    rng = np.random.default_rng(12)
    x = [rng.normal(1.0, 1.0, 20), rng.normal(0.0, 1.0, 15)]
    y = [rng.normal(1.5, 1.0, 20), rng.normal(0.2, 1.0, 25)]
    iv = probability_of_improvement_interval(x, y, reps=500, seed=3)
    assert iv.point == probability_of_improvement(x, y)
    assert 0.0 <= iv.lo < iv.point < iv.hi <= 1.0
    assert probability_of_improvement_interval(x, y, reps=500, seed=3) == iv
    assert probability_of_improvement_interval(x, y, reps=500, seed=4) != iv
    # Swapping the agents mirrors the point; the interval stays a valid one around it.
    flipped = probability_of_improvement_interval(y, x, reps=500, seed=3)
    assert flipped.point == pytest.approx(1.0 - iv.point, abs=1e-12)


def test_improvement_matrix_diagonal_and_mirror() -> None:
    rng = np.random.default_rng(13)
    scores = {
        name: [rng.normal(mu, 1.0, 10), rng.normal(mu, 1.0, 10)]
        for name, mu in [("a", 0), ("b", 1), ("c", 3)]
    }
    m = improvement_matrix(scores)
    assert np.array_equal(np.diag(m), [0.5, 0.5, 0.5])
    np.testing.assert_allclose(m + m.T, 1.0, atol=1e-12)
    assert m[0, 2] > 0.9  # a has the lowest costs


def test_improvement_needs_the_same_tasks() -> None:
    with pytest.raises(ValueError, match=r"`x_tasks` has 2 tasks but `y_tasks` has 1"):
        probability_of_improvement([[1.0], [2.0]], [[1.0]])
    with pytest.raises(ValueError, match="x_tasks"):
        probability_of_improvement_interval([[1.0], [2.0]], [[1.0]])


# --------------------------------------------------------------------------- performance profiles


def test_performance_profile_shape_and_limits() -> None:
    tasks = noisy_tasks()
    lo, hi = min(t.min() for t in tasks), max(t.max() for t in tasks)
    taus = np.linspace(lo - 1.0, hi + 1.0, 200)
    prof = performance_profile(tasks, taus)
    assert prof.shape == taus.shape
    assert np.all(np.diff(prof) >= 0.0)
    assert np.all(prof[taus < lo] == 0.0)
    assert np.all(prof[taus >= hi] == 1.0)
    assert performance_profile(tasks, [hi])[0] == 1.0
    assert performance_profile(tasks, lo)[0] > 0.0  # at the minimum, that run counts


def test_performance_profile_weights_tasks_equally() -> None:
    tasks = [[1.0, 3.0], [1.0, 1.0, 1.0, 3.0]]
    # Per task 1/2 and 3/4 at τ = 2: the profile is their mean, not the pooled 4/6.
    assert performance_profile(tasks, [2.0])[0] == pytest.approx(0.625)


def test_performance_profile_interval() -> None:
    tasks = noisy_tasks()
    taus = np.geomspace(1.0, 8.0, 40)
    point, lo, hi = performance_profile_interval(tasks, taus, reps=500, seed=2)
    assert np.array_equal(point, performance_profile(tasks, taus))
    assert np.all(lo <= point) and np.all(point <= hi)
    assert np.all(np.diff(lo) >= 0.0) and np.all(np.diff(hi) >= 0.0)
    assert np.any(hi - lo > 0.05)
    # Below every score and above every score nothing can vary.
    edges = performance_profile_interval(tasks, [0.5, 100.0], reps=200)
    assert [a.tolist() for a in edges] == [[0.0, 1.0]] * 3
    # Deterministic no-spread data gives the point as both bounds.
    const = performance_profile_interval([np.full(4, 1.5), np.full(3, 2.5)], taus, reps=100)
    assert np.array_equal(const[0], const[1]) and np.array_equal(const[0], const[2])


@pytest.mark.parametrize("tau", [1.7, 2.9, 3.5])
def test_performance_profile_interval_matches_a_direct_bootstrap(tau: float) -> None:
    # The same seed draws the same runs, so the count-based profile must agree with recomputing
    # the profile on every resample through the generic bootstrap.
    tasks = noisy_tasks()
    point, lo, hi = performance_profile_interval(tasks, [tau], reps=300, seed=9)
    direct = stratified_bootstrap(tasks, lambda t: performance_profile(t, [tau])[0], reps=300, seed=9)
    assert (point[0], lo[0], hi[0]) == pytest.approx((direct.point, direct.lo, direct.hi), abs=1e-12)


# --------------------------------------------------------------------------- ranks


def iv(point: float, lo: float, hi: float) -> Interval:
    return Interval(point, lo, hi, 0.95, 100)


def test_rank_bands_of_disjoint_intervals_are_exact() -> None:
    intervals = {"c": iv(5.0, 4.5, 5.5), "a": iv(1.0, 0.5, 1.5), "b": iv(3.0, 2.0, 4.0)}
    assert rank_bands(intervals) == {"a": (1, 1), "b": (2, 2), "c": (3, 3)}
    assert rank_bands(intervals, lower_is_better=False) == {"a": (3, 3), "b": (2, 2), "c": (1, 1)}


def test_rank_bands_share_where_intervals_overlap() -> None:
    intervals = {
        "a": iv(1.0, 0.5, 2.0),
        "b": iv(1.8, 1.5, 3.0),
        "c": iv(2.8, 2.5, 3.5),
        "d": iv(9.0, 8.0, 10.0),
    }
    bands = rank_bands(intervals)
    assert bands == {"a": (1, 2), "b": (1, 3), "c": (2, 3), "d": (4, 4)}
    assert [format_rank_band(bands[k]) for k in "abcd"] == ["1–2", "1–3", "2–3", "4"]
    # Equal zero-width intervals tie.
    assert rank_bands({"x": iv(2.0, 2.0, 2.0), "y": iv(2.0, 2.0, 2.0)}) == {"x": (1, 2), "y": (1, 2)}


@given(st.lists(st.tuples(st.floats(-100, 100), st.floats(0, 20), st.floats(0, 20)), min_size=1, max_size=8))
def test_rank_bands_property(raw: list[tuple[float, float, float]]) -> None:
    intervals = {f"agent{k}": iv(p, p - down, p + up) for k, (p, down, up) in enumerate(raw)}
    bands = rank_bands(intervals)
    n = len(intervals)
    for best, worst in bands.values():
        assert 1 <= best <= worst <= n
    top = min(intervals.values(), key=lambda v: v.point)
    assert all(bands[k][0] == 1 for k, v in intervals.items() if v.point == top.point)
    # Higher-is-better on negated intervals ranks the same way.
    mirrored = {k: iv(-v.point, -v.hi, -v.lo) for k, v in intervals.items()}
    assert rank_bands(mirrored, lower_is_better=False) == bands


def test_format_rank_band() -> None:
    assert format_rank_band((2, 2)) == "2"
    assert format_rank_band((2, 4)) == "2–4"
    with pytest.raises(ValueError, match="band"):
        format_rank_band((3, 2))


# --------------------------------------------------------------------------- plots


def assert_png(path: Path) -> None:
    assert path.is_file()
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000


def test_plot_performance_profile(tmp_path: Path) -> None:
    taus = np.geomspace(1.0, 6.0, 50)
    profiles = {
        name: (taus, *performance_profile_interval(tasks, taus, reps=100))
        for name, tasks in [("lqr", noisy_tasks(1)), ("mpc", noisy_tasks(2))]
    }
    out = plot_performance_profile(profiles, tmp_path / "new" / "profile.png")
    assert out == tmp_path / "new" / "profile.png"
    assert_png(out)


def test_plot_improvement_matrix(tmp_path: Path) -> None:
    matrix = np.array([[np.nan, 0.8, 1.0], [0.2, np.nan, 0.55], [0.0, 0.45, np.nan]])
    out = plot_improvement_matrix(["a", "b", "c"], matrix, tmp_path / "deep" / "er" / "poi.png")
    assert_png(out)
    with pytest.raises(ValueError, match="matrix"):
        plot_improvement_matrix(["a", "b"], matrix, tmp_path / "x.png")
    with pytest.raises(ValueError, match="matrix"):
        plot_improvement_matrix(["a"], [[1.5]], tmp_path / "x.png")


# --------------------------------------------------------------------------- bad input

GOOD = [np.array([1.0, 2.0]), np.array([3.0])]


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: mean_of_task_means([]), "tasks"),
        (lambda: mean_of_task_means([np.array([1.0]), np.array([])]), r"tasks\[1\]"),
        (lambda: mean_of_task_means([[1.0, np.nan]]), r"tasks\[0\].*non-finite"),
        (lambda: iqm_of_runs([[1.0, np.inf]]), r"tasks\[0\].*non-finite"),
        (lambda: mean_of_task_means([[[1.0, 2.0]]]), r"tasks\[0\].*1-D"),
        (lambda: mean_of_task_means([["a"]]), r"tasks\[0\]"),
        (lambda: mean_of_task_means(3.0), "tasks"),  # type: ignore[arg-type]
        (lambda: iqm([]), "`x`"),
        (lambda: iqm([1.0, np.nan]), "`x`"),
        (lambda: stratified_bootstrap([], mean_of_task_means), "tasks"),
        (lambda: stratified_bootstrap(GOOD, mean_of_task_means, reps=0), "reps"),
        (lambda: stratified_bootstrap(GOOD, mean_of_task_means, reps=2.5), "reps"),  # type: ignore[arg-type]
        (lambda: stratified_bootstrap(GOOD, mean_of_task_means, confidence=0.0), "confidence"),
        (lambda: stratified_bootstrap(GOOD, mean_of_task_means, confidence=1.0), "confidence"),
        (lambda: stratified_bootstrap(GOOD, mean_of_task_means, confidence=95), "confidence"),
        (lambda: stratified_bootstrap(GOOD, mean_of_task_means, seed=-1), "seed"),
        (lambda: stratified_bootstrap(GOOD, lambda t: float("nan")), "statistic"),
        (lambda: probability_of_improvement([], GOOD), "x_tasks"),
        (lambda: probability_of_improvement(GOOD, [[1.0], [np.nan]]), r"y_tasks\[1\]"),
        (lambda: probability_of_improvement_interval(GOOD, GOOD, reps=0), "reps"),
        (lambda: performance_profile(GOOD, [1.0, np.inf]), "taus"),
        (lambda: performance_profile(GOOD, [np.nan]), "taus"),
        (lambda: performance_profile(GOOD, []), "taus"),
        (lambda: performance_profile(GOOD, [[1.0], [2.0]]), "taus"),
        (lambda: performance_profile_interval(GOOD, [1.0], confidence=-0.5), "confidence"),
        (lambda: performance_profile_interval([], [1.0]), "tasks"),
        (lambda: plot_performance_profile({}, "unused.png"), "profiles"),
        (lambda: improvement_matrix({}), "scores"),
    ],
)
def test_bad_input_names_the_argument(call: Callable[[], object], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        call()


def test_a_statistic_must_be_callable() -> None:
    with pytest.raises(TypeError, match="statistic"):
        stratified_bootstrap(GOOD, "mean")  # type: ignore[arg-type]
