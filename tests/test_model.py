"""Model numerics: the Rust matrices against SciPy's expm and an independent NumPy model (docs/design.md §2)."""

from __future__ import annotations

import numpy as np
import pytest
import taps_gym
from conftest import NX, PH, TH, Z, assert_rel_close, foh_gamma1, numpy_model, zoh
from taps_gym.model import OUTPUT_NAMES, STATE_NAMES, LinearSystem, linear_system

PARAM_CASES = [
    pytest.param(None, id="default"),
    pytest.param({"c_s": 0}, id="undamped"),
    pytest.param({"m_b": 210.0, "k_s": 31_000.0, "k_t": 150_000.0}, id="heavier"),
    pytest.param({"a": 0.5, "b": 0.8, "b_f": 1.0, "b_r": 1.4}, id="asymmetric"),
    pytest.param({"i_p": 30.0, "i_r": 12.0, "m_w": 14.0}, id="inertias"),
    pytest.param({"omega_c": 25.0, "zeta": 0.5}, id="slow-actuator"),
]


@pytest.fixture(params=PARAM_CASES)
def system(request) -> LinearSystem:
    return linear_system(request.param, dt=0.01)


def test_shapes_and_names(system: LinearSystem):
    assert system.A.shape == (22, 22)
    assert system.B.shape == (22, 4)
    assert system.D.shape == (22, 4)
    assert system.C.shape == (6, 22)
    for name in ("Ad", "Bd", "Dd", "Gamma1"):
        assert getattr(system, name).shape == getattr(system, name[0] if name != "Gamma1" else "D").shape
    assert system.Cd.shape == (6, 22)
    assert system.dt == 0.01
    assert len(STATE_NAMES) == NX
    assert OUTPUT_NAMES == ("z", "z_ddot", "theta", "theta_ddot", "phi", "phi_ddot")


def test_overrides_reach_the_params():
    m = linear_system({"c_s": 0, "m_b": 180.0}, dt=0.01)
    assert m.params["c_s"] == 0.0
    assert m.params["m_b"] == 180.0
    # The damping is gone from the body heave row.
    assert np.all(m.A[1, [1, 3, 5, 10, 11, 12, 13]] == 0.0)


def test_positional_float_is_the_sample_time():
    m = linear_system(0.005)
    assert m.dt == 0.005
    np.testing.assert_array_equal(m.A, linear_system(dt=0.005).A)


def test_ad_is_expm(system: LinearSystem):
    import scipy.linalg

    assert_rel_close(system.Ad, scipy.linalg.expm(system.A * system.dt), 1e-10, "Ad")


def test_bd_dd_from_augmented_expm(system: LinearSystem):
    Ad, Bd, Dd = zoh(system.A, system.B, system.D, system.dt)
    assert_rel_close(system.Ad, Ad, 1e-10, "Ad")
    assert_rel_close(system.Bd, Bd, 1e-10, "Bd")
    assert_rel_close(system.Dd, Dd, 1e-10, "Dd")


def test_gamma1_from_augmented_expm(system: LinearSystem):
    assert_rel_close(system.Gamma1, foh_gamma1(system.A, system.D, system.dt), 1e-10, "Gamma1")


@pytest.mark.parametrize("dt", [0.001, 0.005, 0.025])
def test_discretization_at_other_sample_times(dt):
    m = linear_system(dt=dt)
    Ad, Bd, Dd = zoh(m.A, m.B, m.D, dt)
    assert_rel_close(m.Ad, Ad, 1e-10, "Ad")
    assert_rel_close(m.Bd, Bd, 1e-10, "Bd")
    assert_rel_close(m.Dd, Dd, 1e-10, "Dd")
    assert_rel_close(m.Gamma1, foh_gamma1(m.A, m.D, dt), 1e-10, "Gamma1")


def test_gamma1_is_half_of_dd_to_first_order():
    # ∫₀ᵀ e^{Aτ}(T−τ)/T dτ·D → T/2·D as T → 0, while D_d → T·D.
    m = linear_system(dt=1e-4)
    assert_rel_close(m.Gamma1, 0.5 * m.Dd, 1e-2, "Gamma1 vs Dd/2")


def test_output_matrix_structure(system: LinearSystem):
    C, A = system.C, system.A
    for row, state in ((0, Z), (2, TH), (4, PH)):
        expected = np.zeros(NX)
        expected[state] = 1.0
        np.testing.assert_array_equal(C[row], expected)
    for row, state_row in ((1, 1), (3, 3), (5, 5)):
        np.testing.assert_array_equal(C[row], A[state_row])
    np.testing.assert_array_equal(system.Cd, system.C)


def test_no_feedthrough_to_accelerations(system: LinearSystem):
    # The body accelerations do not depend on u or w: rows 1, 3, 5 of B and D are zero.
    assert np.all(system.B[[1, 3, 5]] == 0.0)
    assert np.all(system.D[[1, 3, 5]] == 0.0)


@pytest.mark.parametrize(
    "overrides", [case.values[0] for case in PARAM_CASES], ids=[c.id for c in PARAM_CASES]
)
def test_matches_independent_numpy_model(overrides):
    m = linear_system(overrides, dt=0.01)
    A, B, D, C = numpy_model(m.params)
    for name, got, want in (("A", m.A, A), ("B", m.B, B), ("D", m.D, D), ("C", m.C, C)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, err_msg=name)


def test_numpy_model_sign_conventions(default_params):
    # θ > 0 lowers the front: a positive pitch compresses the front springs, which push the
    # body front up, i.e. produce a negative pitch acceleration; φ > 0 lifts the left side.
    A, _, _, _ = numpy_model(default_params)
    assert A[3, TH] < 0 and A[5, PH] < 0
    m = linear_system(dt=0.01)
    x = np.zeros(NX)
    x[TH] = 0.01
    xd = m.A @ x
    # Front wheels (1, 2) are pushed down, rear wheels (3, 4) pulled up.
    assert xd[10] < 0 and xd[11] < 0 and xd[12] > 0 and xd[13] > 0
    x = np.zeros(NX)
    x[PH] = 0.01
    xd = m.A @ x
    # Left side lifted: left wheels (1, 3) are pulled up, right wheels pushed down.
    assert xd[10] > 0 and xd[12] > 0 and xd[11] < 0 and xd[13] < 0


def test_discrete_plant_is_stable(system: LinearSystem):
    radius = np.abs(np.linalg.eigvals(system.Ad)).max()
    if system.params["c_s"] == 0.0:
        # Without suspension damping the body and wheel modes are lossless: marginally stable.
        assert radius <= 1.0 + 1e-9
    else:
        assert radius < 1.0


def test_unity_dc_gain_of_the_actuator():
    # A constant demand u settles the actuator at u' = u (docs/design.md §2: eq. 6 read with unity DC gain).
    m = linear_system(dt=0.01)
    u = np.array([0.1, -0.05, 0.02, 0.0])
    x_ss = np.linalg.solve(-m.A, m.B @ u)
    np.testing.assert_allclose(x_ss[14:18], u, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(x_ss[18:22], 0.0, atol=1e-15)


def test_passive_natural_frequencies_match_the_design():
    # docs/design.md §2: heave ≈ 3.9 Hz, pitch ≈ 6.7 Hz, roll ≈ 7.0 Hz, wheel hop ≈ 19 Hz,
    # undamped and with the actuator locked (u' = 0: drop the actuator states).
    m = linear_system({"c_s": 0}, dt=0.01)
    mech = m.A[:14, :14]
    freqs = np.sort(np.abs(np.linalg.eigvals(mech).imag))[::2] / (2 * np.pi)
    assert freqs.shape == (7,)
    body, wheels = freqs[:3], freqs[3:]
    np.testing.assert_allclose(body, [3.9, 6.7, 7.0], rtol=0.05)
    np.testing.assert_allclose(wheels, 19.0, rtol=0.05)


def test_env_linear_system_matches_module_function():
    env = taps_gym.FullCarEnv(scenario="flat/step", duration=0.1, params={"k_s": 25_000.0})
    m_env = env.linear_system()
    m = linear_system({"k_s": 25_000.0}, dt=0.01)
    for name in ("A", "B", "D", "C", "Ad", "Bd", "Dd", "Gamma1"):
        np.testing.assert_array_equal(getattr(m_env, name), getattr(m, name), err_msg=name)
