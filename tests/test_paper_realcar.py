"""§4.2's real-car tests through the deploy path (taps_gym.paper.realcar).

The analysis is checked on synthetic records with closed-form answers; the compact reference
spec on both runtimes; two hardware-in-the-loop sessions run the binary against the nonlinear
car and check the physics of Table 13: the 0.1 rad, 2 s sine is out of reach at 0.3 m/s and
within reach when the actuators may move at 0.5 m/s.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from taps_gym import FullCarEnv, metrics
from taps_gym.deploy.estimator import ObservationBuilder
from taps_gym.deploy.host import HostConfig, HostPipeline
from taps_gym.errors import ConfigError
from taps_gym.paper import realcar
from taps_gym.paper.data import PAPER_REALCAR_SINE, PAPER_TABLE15

DT = 0.01


def _run(
    case: realcar.RealCarCase, agent: str, y_cols: dict[str, np.ndarray], code: int = 0
) -> realcar.RealCarRun:
    n = round(case.duration / DT)
    t = np.arange(1, n + 1) * DT
    y = np.zeros((n, 3))
    for sig, f in y_cols.items():
        y[:, realcar.COLUMN[sig]] = f(t)
    fault = "NONE" if code == 0 else "CRC"
    return realcar.RealCarRun(
        case, agent, t, y, {"fault": fault, "active_ticks": n}, {"saturated_speed": 7}, (code, 0)
    )


def _case(key: str) -> realcar.RealCarCase:
    return next(c for c in realcar.REALCAR_CASES if c.key == key)


def test_the_cases_are_the_papers_tests():
    cases = {c.key: c for c in realcar.REALCAR_CASES}
    assert {c.table for c in cases.values()} == {12, 13, 14, 15}
    assert cases["sine-0.1"].reference == "sine:z=0,theta=0.1,phi=0.1,period=2"
    assert cases["sine-0.05"].table == 14
    assert cases["step-pitch-0.1"].reference == "step:z=0,theta=0.1,phi=0,t_step=1"
    assert (
        cases["single-side"].agents == ("passive", "lqr", "mpc")
        and cases["single-side"].road == "single-side"
    )
    # Every case's reference is one the deploy controller accepts, with the amplitude it names.
    for c in cases.values():
        builder = ObservationBuilder("passive", c.reference, duration=c.duration)
        y_d = np.array([builder.controller.reference(k) for k in range(round(c.duration / DT))])
        opts = dict(kv.split("=") for kv in c.reference.partition(":")[2].split(",") if kv)
        for key, col in (("theta", 2), ("phi", 4)):
            if key in opts:
                assert np.abs(y_d[:, col]).max() == pytest.approx(float(opts[key]), abs=1e-6), (c.key, key)


def test_step_metrics_of_a_first_order_response():
    """y = h(1 − e^{−(t−1)/τ}): no overshoot, stable value h, 5% time τ·ln 20."""
    case, tau = _case("step-roll-0.1"), 0.4
    first = lambda t: np.where(t >= 1.0, 0.1 * (1 - np.exp(-(t - 1.0) / tau)), 0.0)  # noqa: E731
    # LQR: the first-order response; MPC: a damped oscillation about 0.1 with 20% overshoot.
    wd, zeta = 2 * np.pi, 0.456  # exp(−ζπ/√(1−ζ²)) = 0.2
    osc = lambda t: np.where(  # noqa: E731
        t >= 1.0,
        0.1 * (1 - np.exp(-zeta * wd / np.sqrt(1 - zeta**2) * (t - 1)) * np.cos(wd * (t - 1))),
        0.0,
    )
    res = realcar.analyse([_run(case, "lqr", {"roll": first}), _run(case, "mpc", {"roll": osc})])
    s = res.steps[(case.key, "lqr")]
    assert s.overshoot_pct == 0.0
    assert s.final_value == pytest.approx(0.1, abs=1e-6)
    assert s.settling_time == pytest.approx(tau * math.log(20), abs=DT)
    m = res.steps[(case.key, "mpc")]
    assert m.overshoot_pct > 10.0
    st = {x.paper: x for x in realcar.statements(res)}
    assert st["MPC has the smaller overshoot than LQR"].agrees is False
    assert "0 of 1" in st["MPC has the smaller overshoot than LQR"].ours
    rows = realcar.step_rows(res)
    assert rows[0][:2] == ["roll 0.1 rad", "LQR"] and rows[0][3] == "0.0"


def test_sine_fits_give_the_amplitude_and_the_lag():
    """A sin(πt − ωL) is A behind the reference by L seconds."""
    c13, c14 = _case("sine-0.1"), _case("sine-0.05")
    w = math.pi

    def sine(a: float, delay: float):
        return lambda t: a * np.sin(w * (t - delay))

    runs = [
        _run(c13, "lqr", {"roll": sine(0.077, 0.6), "pitch": sine(0.066, 0.65)}),
        _run(c13, "mpc", {"roll": sine(0.076, 0.5), "pitch": sine(0.065, 0.55)}),
        _run(c14, "lqr", {"roll": sine(0.05, 0.1), "pitch": sine(0.049, 0.12)}),
        _run(c14, "mpc", {"roll": sine(0.043, 0.25), "pitch": sine(0.039, 0.27)}),
    ]
    res = realcar.analyse(runs)
    f = res.sines[(13, "lqr", "roll")]
    assert f.amplitude == pytest.approx(0.077, rel=1e-6)
    assert f.omega == pytest.approx(w, rel=1e-6)
    assert realcar.lag(f) == pytest.approx(0.6, abs=1e-6)
    assert realcar.lag(res.sines[(14, "mpc", "pitch")]) == pytest.approx(0.27, abs=1e-6)
    # A small positive phase is a lead (negative lag), not a lag of almost a period.
    assert realcar.lag(metrics.SineFit(1.0, 0.05, w, 0.0, 0.0)) == pytest.approx(-0.05 / w)
    assert realcar.lag(metrics.SineFit(1.0, 0.05 - 2 * w, w, 0.0, 0.0)) == pytest.approx(-0.05 / w)
    st = {(x.table, x.paper): x.agrees for x in realcar.statements(res)}
    assert st[(13, "the 0.1 rad, T = 2 s sine cannot be reached")] is True
    assert st[(13, "the LQR lags more than the MPC")] is True
    assert st[(13, "roll is tracked slightly better than pitch")] is True
    assert st[(14, "at 0.05 rad both controllers track the sine")] is True
    assert st[(14, "the lag is smaller than at 0.1 rad")] is True
    assert st[(14, "the LQR's amplitude is the better one")] is True
    # The paper's columns come from the data table.
    row = realcar.sine_rows(res, 13)[0]
    assert row[0] == "LQR roll" and row[2] == f"{PAPER_REALCAR_SINE['table13']['lqr']['roll'][0]:.4f}"


def test_rms_reductions_and_failed_sessions():
    case = _case("single-side")
    runs = [
        _run(
            case, "passive", {"roll": lambda t: 0.05 * np.sin(8 * t), "pitch": lambda t: 0.03 * np.sin(8 * t)}
        ),
        _run(case, "lqr", {"roll": lambda t: 0.02 * np.sin(8 * t), "pitch": lambda t: 0.018 * np.sin(8 * t)}),
        _run(case, "mpc", {"roll": lambda t: 0.01 * np.sin(8 * t)}, code=3),
    ]
    res = realcar.analyse(runs)
    # RMS of a sine over whole-ish periods: A/√2.
    assert res.rms["passive"]["roll"] == pytest.approx(0.05 / math.sqrt(2), rel=2e-3)
    assert res.reduction("lqr", "roll") == pytest.approx(60.0, abs=0.2)
    assert res.reduction("lqr", "pitch") == pytest.approx(40.0, abs=0.2)
    assert "mpc" not in res.rms and res.failed == ["single-side/mpc (exit 3, fault CRC)"]
    rows = realcar.rms_rows(res)
    assert rows[0] == [
        "Passive roll",
        f"{res.rms['passive']['roll']:.4f}",
        f"{PAPER_TABLE15['passive']['roll']:.4f}",
        "",
        "",
    ]
    assert rows[2][3] == "60.0" and rows[2][4] == "58.2"
    md = realcar.realcar_markdown(res)
    assert "Sessions that did not run to their end" in md and "single-side/mpc" in md
    assert "Table 15" in md


@pytest.mark.parametrize(
    ("spec", "options"),
    [
        ("sine:theta=0.05,phi=0.05,z=0", {"theta": 0.05, "phi": 0.05, "z": 0.0}),
        ("step", {}),
        (" step : t_step = 2 ", {"t_step": 2.0}),
    ],
)
def test_compact_reference_specs_give_the_envs_reference(spec: str, options: dict[str, float]):
    """The deploy controller's reference preview equals the env's for the same options."""
    name = spec.partition(":")[0].strip()
    env = FullCarEnv(f"flat/{name}", duration=3.0, reference_options=options or None)
    env.reset(seed=0)
    builder = ObservationBuilder("passive", spec, duration=3.0)
    for k in range(300):
        _, _, _, _, info = env.step(np.zeros(4, dtype=np.float32))
        # info["reference"] is y_d(k+1), the reference the step was scored against.
        np.testing.assert_allclose(builder.controller.reference(k + 1), info["reference"], atol=1e-12)


@pytest.mark.parametrize("spec", ["sine:theta=nan", "sine:theta", "sine:theta=x", "sine:theta=inf"])
def test_bad_compact_reference_specs_name_the_field(spec: str):
    with pytest.raises(ConfigError, match=r"reference\.theta"):
        ObservationBuilder("passive", spec)


def test_the_python_host_tracks_the_compact_reference():
    """The Python loop's previews follow the spec's amplitudes: θ 0.05, φ 0.02 rad, no heave."""
    pipe = HostPipeline(
        HostConfig(agent="passive", reference="sine:z=0,theta=0.05,phi=0.02,period=2", duration=2.0)
    )
    ref = []
    for _ in range(200):
        ref.append(pipe.builder.reference_now())
        pipe.builder.advance()
    y_d = np.array(ref)  # z, z̈, θ, θ̈, φ, φ̈
    np.testing.assert_allclose(np.abs(y_d[:, [0, 2, 4]]).max(axis=0), [0.0, 0.05, 0.02], atol=2e-5)
    k = np.arange(200)
    np.testing.assert_allclose(y_d[:, 2], 0.05 * np.sin(np.pi * k * DT), atol=1e-6)


@pytest.mark.flaky(reruns=2, reruns_delay=1)
def test_the_speed_limit_keeps_the_01_rad_sine_out_of_reach(binary: Path, tmp_path: Path):
    """Table 13's physics through the deploy path: on the vehicle preset's 0.3 m/s car the LQR's
    roll amplitude stays below 0.1 rad (measured 0.093) and the actuators saturate; with 0.5 m/s
    actuators (the DBC's range) the same controller reaches it (measured 0.101)."""
    case = realcar.RealCarCase(
        "sine-0.1", 13, "sine:z=0,theta=0.1,phi=0.1,period=2", "flat", 6.0, ("lqr",), (3.0, 6.0)
    )
    limited = realcar.analyse(realcar.run_realcar(tmp_path / "a", [case]))
    fast = realcar.analyse(
        realcar.run_realcar(
            tmp_path / "b",
            [case],
            car_args=("--plant", "nonlinear", "--preset", "default"),
            deploy_args=("--v-max", "0.5"),
        )
    )
    assert not limited.failed and not fast.failed, (limited.failed, fast.failed)
    a_lim = limited.sines[(13, "lqr", "roll")].amplitude
    a_fast = fast.sines[(13, "lqr", "roll")].amplitude
    print(f"roll amplitude at 0.3 m/s {a_lim:.4f}, at 0.5 m/s {a_fast:.4f}")
    assert a_lim < 0.097 and limited.saturated_speed[(case.key, "lqr")] > 0
    assert a_fast > 0.097 and a_fast > a_lim + 0.004
