"""Metric unit tests against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from taps_gym import metrics


def test_rms_and_peak_by_hand():
    x = np.array([3.0, -4.0, 0.0, 0.0])
    assert metrics.rms(x) == pytest.approx(math.sqrt((9 + 16) / 4))
    assert metrics.peak(x) == 4.0
    assert metrics.rms(np.ones((5, 3)), axis=0).tolist() == [1.0, 1.0, 1.0]


def test_reduction():
    assert metrics.reduction(0.25, 1.0) == pytest.approx(0.75)
    assert metrics.reduction(-0.5, 1.0) == pytest.approx(0.5)
    assert math.isnan(metrics.reduction(1.0, 0.0))


@settings(max_examples=40, deadline=None)
@given(
    amp=st.floats(0.01, 5.0),
    phase=st.floats(-3.0, 3.0),
    omega=st.floats(1.0, 20.0),
    offset=st.floats(-1.0, 1.0),
)
def test_sine_fit_recovers_known_parameters(amp, phase, omega, offset):
    t = np.arange(0, 10, 0.01)
    y = amp * np.sin(omega * t + phase) + offset
    fixed = metrics.sine_fit(t, y, omega)
    free = metrics.sine_fit(t, y)
    for fit in (fixed, free):
        assert fit.amplitude == pytest.approx(amp, rel=1e-4)
        assert fit.offset == pytest.approx(offset, abs=1e-4 * max(1, amp))
        dphi = (fit.phase - phase + math.pi) % (2 * math.pi) - math.pi
        assert abs(dphi) < 1e-3
        assert fit.sse < 1e-6 * amp**2 * t.size
    assert free.omega == pytest.approx(omega, rel=1e-4)


def test_sine_fit_sse_is_the_residual():
    t = np.arange(0, 4, 0.01)
    y = np.sin(np.pi * t) + 0.1 * np.cos(7 * t)
    fit = metrics.sine_fit(t, y, np.pi)
    model = fit.amplitude * np.sin(fit.omega * t + fit.phase) + fit.offset
    assert fit.sse == pytest.approx(float(((y - model) ** 2).sum()), rel=1e-9)
    with pytest.raises(ValueError):
        metrics.sine_fit(t[:3], y[:3])


def test_step_response_of_a_known_second_order_system():
    # Underdamped 2nd order: overshoot exp(-ζπ/√(1−ζ²)), 2 % settling ≈ 4/(ζω).
    zeta, wn, target = 0.3, 10.0, 2.0
    t = np.arange(0, 10, 1e-4)
    wd = wn * math.sqrt(1 - zeta**2)
    y = target * (
        1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    )
    r = metrics.step_response(t, y, target, 0.0)
    assert r.overshoot_pct == pytest.approx(
        100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-3
    )
    assert r.final_value == pytest.approx(target, rel=1e-6)
    assert 0.8 * 4 / (zeta * wn) < r.settling_time < 1.2 * 4 / (zeta * wn)


def test_step_response_hand_case_with_a_delay():
    t = np.arange(0, 5, 0.5)  # 0.0 .. 4.5
    y = np.array([0, 0, 0, 1.2, 0.9, 1.01, 1.0, 1.0, 1.0, 1.0])
    r = metrics.step_response(t, y, 1.0, t_step=1.0)
    assert r.overshoot_pct == pytest.approx(20.0)
    # Last outside the 2 % band at t = 2.0 (y = 0.9): settled from t = 2.5, i.e. 1.5 s after the step.
    assert r.settling_time == pytest.approx(1.5)
    assert r.final_value == pytest.approx(1.0)
    never = metrics.step_response(t, np.zeros_like(t), 1.0, 1.0)
    assert never.settling_time == math.inf


def test_rmse_and_cosine_similarity():
    y = np.array([1.0, 2.0, 3.0])
    assert metrics.rmse(y, y) == 0.0
    assert metrics.rmse(y, y + 2) == pytest.approx(2.0)
    assert metrics.cosine_similarity(y, 2 * y) == pytest.approx(1.0)
    assert metrics.cosine_similarity(y, -y) == pytest.approx(-1.0)
    assert math.isnan(metrics.cosine_similarity(y, np.zeros(3)))
