"""Response metrics of the paper (§4) and the leaderboard, in one place.

The signal functions take plain numpy arrays of a signal sampled at ``dt``.
:func:`run_metrics` is the one place a run's report numbers come from: ``taps paper``
and the leaderboard both read it, with the sample time, the window and the road's
frequency taken from the :class:`~taps_gym.scenarios.ScenarioSpec`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from taps_gym import _core

if TYPE_CHECKING:
    from taps_gym.rollout import Trajectory
    from taps_gym.scenarios import ScenarioSpec


def rms(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Root mean square along ``axis``."""
    x = np.asarray(x, dtype=np.float64)
    return np.sqrt(np.mean(x * x, axis=axis))


def peak(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Largest absolute value along ``axis``."""
    return np.max(np.abs(np.asarray(x, dtype=np.float64)), axis=axis)


def reduction(active: float, passive: float) -> float:
    """The paper's reduction ratio ``1 − |active| / |passive|`` (NaN when passive is 0)."""
    return float(1.0 - abs(active) / abs(passive)) if passive != 0 else float("nan")


@dataclass(frozen=True)
class SineFit:
    """``y ≈ amplitude·sin(omega·t + phase) + offset`` and the fit's sum of squared errors."""

    amplitude: float
    phase: float
    omega: float
    offset: float
    sse: float


def _fit_fixed(t: np.ndarray, y: np.ndarray, omega: float) -> SineFit:
    basis = np.column_stack([np.sin(omega * t), np.cos(omega * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    a, b, d = coef
    resid = y - basis @ coef
    # a·sin + b·cos = A·sin(ωt + φ) with A = √(a²+b²), φ = atan2(b, a).
    return SineFit(
        float(np.hypot(a, b)), float(np.arctan2(b, a)), float(omega), float(d), float(resid @ resid)
    )


def sine_fit(t: np.ndarray, y: np.ndarray, omega: float | None = None) -> SineFit:
    """Least-squares fit of ``A sin(ωt + φ) + d``.

    With ``omega`` given the fit is linear and exact. Otherwise ω is searched:
    the FFT peak seeds a golden-section refinement of the SSE.
    """
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if t.shape != y.shape or t.ndim != 1 or t.size < 4:
        raise ValueError(f"sine_fit needs 1-D t and y of equal length >= 4, got {t.shape} and {y.shape}")
    if omega is not None:
        return _fit_fixed(t, y, float(omega))
    dt = float(np.mean(np.diff(t)))
    spec = np.abs(np.fft.rfft(y - y.mean()))
    freqs = np.fft.rfftfreq(y.size, dt) * 2 * np.pi
    k = int(np.argmax(spec[1:]) + 1) if spec.size > 1 else 0
    df = freqs[1] if freqs.size > 1 else 1.0
    lo, hi = max(freqs[k] - df, 1e-6), freqs[k] + df
    g = (np.sqrt(5) - 1) / 2
    for _ in range(60):
        m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
        if _fit_fixed(t, y, m1).sse < _fit_fixed(t, y, m2).sse:
            hi = m2
        else:
            lo = m1
    return _fit_fixed(t, y, 0.5 * (lo + hi))


@dataclass(frozen=True)
class StepResponse:
    """Overshoot (% of the step), 2% settling time (s, from the step) and final value."""

    final_value: float
    overshoot_pct: float
    settling_time: float


def step_response(
    t: np.ndarray, y: np.ndarray, target: float, t_step: float = 0.0, band: float = 0.02
) -> StepResponse:
    """Step metrics of ``y`` towards ``target`` applied at ``t_step``.

    The final value is the mean over the last 10% of the record; overshoot is the
    excursion beyond ``target`` in % of ``|target|``; settling is the last time
    ``y`` leaves ``target ± band·|target|``, measured from ``t_step``.
    """
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    after = t >= t_step
    ta, ya = t[after], y[after]
    if ta.size == 0 or target == 0:
        return StepResponse(float(ya[-10:].mean()) if ya.size else float("nan"), float("nan"), float("nan"))
    tail = max(1, ya.size // 10)
    final = float(ya[-tail:].mean())
    sign = np.sign(target)
    overshoot = max(0.0, float(np.max(sign * (ya - target))) / abs(target) * 100.0)
    outside = np.abs(ya - target) > band * abs(target)
    if not outside.any():
        settling = 0.0
    elif outside[-1]:
        settling = float("inf")
    else:
        last = int(np.flatnonzero(outside)[-1])
        settling = float(ta[last + 1] - t_step)
    return StepResponse(final, overshoot, settling)


def rmse(y: np.ndarray, ref: np.ndarray, axis: int = -1) -> np.ndarray:
    """RMS of ``y − ref``."""
    return rms(np.asarray(y) - np.asarray(ref), axis=axis)


def cosine_similarity(y: np.ndarray, ref: np.ndarray) -> float:
    """``⟨y, ref⟩ / (‖y‖‖ref‖)`` (NaN if either is zero)."""
    y = np.ravel(np.asarray(y, dtype=np.float64))
    ref = np.ravel(np.asarray(ref, dtype=np.float64))
    den = np.linalg.norm(y) * np.linalg.norm(ref)
    return float(y @ ref / den) if den > 0 else float("nan")


# --------------------------------------------------------------------------- one run's report

#: The attitude signals every report shows: name → (column of y = [z, z̈, θ, θ̈, φ, φ̈], unit),
#: in the paper's row order (heave D_V, roll A_R, pitch A_P).
SIGNALS: dict[str, tuple[int, str]] = {
    "heave": (_core.OUTPUT_NAMES.index("z"), "m"),
    "roll": (_core.OUTPUT_NAMES.index("phi"), "rad"),
    "pitch": (_core.OUTPUT_NAMES.index("theta"), "rad"),
}
#: The default wavelength (m) of the periodic roads, as env-core's road defaults set it
#: (``Road::paper_sine`` / ``paper_single_side``); a scenario's ``road_options`` override it.
#: ``tests/test_paper.py::test_road_omega_is_the_road_the_simulator_drives`` checks it against
#: the road the simulator generates (env-core does not export its road defaults).
ROAD_WAVELENGTH: dict[str, float] = {"sine": 0.75, "single-side": 0.75}
#: Slack (s) on the window's ends, so that a sample time that is not a binary fraction keeps them.
_WINDOW_EPS = 1e-9


def vehicle_speed(spec: ScenarioSpec) -> float:
    """The car's forward speed (m/s) in ``spec``: its ``params`` over its preset's."""
    m = _core.linear_system(dt=spec.dt, preset=spec.preset, params=dict(spec.params) or None)
    return float(m["params"]["speed"])


def road_wavelength(spec: ScenarioSpec) -> float | None:
    """The wavelength (m) of a periodic road: its ``road_options``' or the default; None for other roads."""
    default = ROAD_WAVELENGTH.get(spec.road)
    return None if default is None else float(spec.road_options.get("wavelength", default))


def road_omega(spec: ScenarioSpec) -> float | None:
    """The angular frequency (rad/s) a periodic road drives: 2π·speed/wavelength; None for other roads."""
    wavelength = road_wavelength(spec)
    return None if wavelength is None else 2.0 * math.pi * vehicle_speed(spec) / wavelength


def window(spec: ScenarioSpec, t: np.ndarray) -> np.ndarray:
    """The boolean mask of the samples of ``t`` inside the scenario's fit window."""
    lo, hi = spec.fit_window
    return (t >= lo - _WINDOW_EPS) & (t <= hi + _WINDOW_EPS)


def wrap_phase(phase: float) -> float:
    """A phase in [−π, π)."""
    return float((phase + math.pi) % (2 * math.pi) - math.pi)


def signal_metrics(
    spec: ScenarioSpec, t: np.ndarray, y: np.ndarray, ref: np.ndarray, omega: float | None = None
) -> dict[str, float]:
    """Every metric of one signal of one episode.

    Over the fit window: ``rms``, ``peak``, ``mean``, ``rmse`` and ``cos`` (cosine similarity
    to the reference). The sine fit ``A``, ``phase`` (wrapped), ``omega``, ``offset``, ``sse``
    over the window: with ω fixed at the road's (:func:`road_omega`, pass it as ``omega`` to
    skip the look-up) for a zero reference on a periodic road, ω fitted for a sine reference.
    For a step reference (the step time and target read from ``ref``): ``final`` (the mean of the
    window's last 10 %), ``overshoot`` (%) and ``settling`` (s from the step) over the whole record
    after the step (the transient comes before most windows start), and ``pre_step``, the
    fraction of the step covered before it.
    """
    win = window(spec, t)
    tw, yw = t[win], y[win]
    out: dict[str, float] = {
        "rms": float(rms(yw)),
        "peak": float(peak(yw)),
        "mean": float(yw.mean()),
        "rmse": float(rmse(yw, ref[win])),
        "cos": cosine_similarity(yw, ref[win]),
    }
    fit = None
    if tw.size >= 4 and spec.reference == "zero" and spec.road in ROAD_WAVELENGTH:
        fit = sine_fit(tw, yw, omega if omega is not None else road_omega(spec))
    elif tw.size >= 4 and spec.reference == "sine":
        fit = sine_fit(tw, yw)
    if fit is not None:
        out.update(
            A=fit.amplitude, phase=wrap_phase(fit.phase), omega=fit.omega, offset=fit.offset, sse=fit.sse
        )
    if spec.reference == "step":
        on = np.flatnonzero(ref != 0.0)
        if on.size:
            target, t_step = float(ref[-1]), float(t[on[0]])
            s = step_response(t, y, target, t_step)
            final = step_response(tw, yw, target, t_step).final_value
            out.update(final=final, overshoot=s.overshoot_pct, settling=s.settling_time)
            before = t < t_step
            out["pre_step"] = float(y[before][-1] / target) if before.any() else 0.0
    return out


@dataclass(frozen=True)
class RunMetrics:
    """The report of one batch of episodes (one agent on one scenario), per seed.

    ``signals[signal][metric]`` holds one value per seed (see :func:`signal_metrics`);
    ``cost`` the episode cost J, ``clipped``/``saturated_travel``/``saturated_speed`` the
    steps (× actuators) of each, ``act_energy`` the speed effort ∫ u̇'² dt summed over the
    four actuators (m²/s), all per seed. The maxima are over the whole batch; the compute
    percentiles are the policy's time per env and step (µs).
    """

    signals: dict[str, dict[str, np.ndarray]]
    cost: np.ndarray
    clipped: np.ndarray
    saturated_travel: np.ndarray
    saturated_speed: np.ndarray
    act_energy: np.ndarray
    act_travel_max: float
    act_speed_peak: float
    compute_us_p50: float
    compute_us_p99: float

    def mean(self, signal: str, metric: str) -> float:
        """The seed mean of a signal metric, NaN when it was not computed."""
        v = self.signals.get(signal, {}).get(metric)
        return float(np.mean(v)) if v is not None else float("nan")

    def means(self) -> dict[str, dict[str, float]]:
        """``{signal: {metric: seed mean}}``."""
        return {s: {k: float(np.mean(v)) for k, v in m.items()} for s, m in self.signals.items()}


def run_metrics(spec: ScenarioSpec, traj: Trajectory) -> RunMetrics:
    """The one function every report (``taps paper``, the leaderboard) takes its numbers from.

    The sample time is the scenario's ``dt``, the window its ``fit_window`` and the road's
    frequency 2π·speed/wavelength of the scenario's car and road.
    """
    n = traj.y.shape[1]
    omega = road_omega(spec) if spec.reference == "zero" else None
    signals: dict[str, dict[str, np.ndarray]] = {}
    for signal, (col, _) in SIGNALS.items():
        rows = [
            signal_metrics(spec, traj.t, traj.y[:, i, col], traj.reference[:, i, col], omega)
            for i in range(n)
        ]
        signals[signal] = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    ext = traj.actuator[:, :, :4]
    vel = traj.actuator[:, :, 4:]
    per_env_us = traj.step_seconds * 1e6 / max(1, n)
    return RunMetrics(
        signals=signals,
        cost=traj.cost,
        clipped=traj.clipped.sum(axis=0),
        saturated_travel=traj.saturated_travel.sum(axis=0),
        saturated_speed=traj.saturated_speed.sum(axis=0),
        act_energy=(vel**2).sum(axis=(0, 2)) * spec.dt,
        act_travel_max=float(np.abs(ext).max()),
        act_speed_peak=float(np.abs(vel).max()),
        compute_us_p50=float(np.percentile(per_env_us, 50)),
        compute_us_p99=float(np.percentile(per_env_us, 99)),
    )
