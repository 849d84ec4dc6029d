"""Response metrics of the paper (§4) and the leaderboard, in one place.

Every function takes plain numpy arrays of a signal sampled at ``dt`` and is
used by ``taps demo``, ``taps paper`` and the leaderboard alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
