"""A plain-NumPy simulation of the plant cross-checks the env step by step (docs/design.md §2, §3, §6)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import (
    Q_DEFAULT,
    R_DEFAULT,
    contact_road,
    random_actions,
    rear_delay_steps,
    sine_tracks,
)
from taps_gym import FullCarEnv

STEPS = 300
PREVIEW = 20


def numpy_rollout(env: FullCarEnv, road_hold: str, actions: np.ndarray):
    """Yields (x_{k+1}, u_k, w_{k+1}) of the NumPy recursion on the paper's sine road."""
    m = env.linear_system()
    dx = env.params["speed"] * env.dt
    delay = rear_delay_steps(env)
    assert delay == 130

    def w(k: int) -> np.ndarray:
        return contact_road(sine_tracks, k, dx, delay)

    if road_hold == "foh":
        d_now, d_next = m.Dd - m.Gamma1, m.Gamma1
    else:
        d_now, d_next = m.Dd, np.zeros_like(m.Gamma1)
    x = np.zeros(22)  # static equilibrium on the flat road at x = 0
    for k, a in enumerate(actions):
        u = 0.25 * np.clip(a.astype(np.float64), -1.0, 1.0)
        x = m.Ad @ x + m.Bd @ u + d_now @ w(k) + d_next @ w(k + 1)
        yield k, x, u, w


@pytest.mark.parametrize("road_hold", ["foh", "zoh"])
def test_numpy_plant_matches_the_env(road_hold, rng):
    env = FullCarEnv(scenario="sine/zero", duration=STEPS * 0.01 + 1.0, road_hold=road_hold)
    layout = env.obs_layout
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(env.state, np.zeros(22))
    actions = random_actions(rng, (STEPS, 4), scale=0.3)
    C = env.linear_system().C
    for k, x, u, w in numpy_rollout(env, road_hold, actions):
        obs, reward, terminated, truncated, info = env.step(actions[k])
        assert not (terminated or truncated)
        np.testing.assert_allclose(env.state, x, rtol=0, atol=1e-9, err_msg=f"state at step {k + 1}")
        y = C @ x
        e = np.zeros(6) - y  # zero reference
        want = -(e @ Q_DEFAULT @ e + u @ R_DEFAULT @ u)
        assert reward == pytest.approx(want, rel=1e-7), k
        assert info["saturated_travel"] == 0 and info["clipped"] == 0
        np.testing.assert_allclose(info["u"], u, rtol=0, atol=1e-15)
        np.testing.assert_allclose(info["y"], y, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(info["road"], w(k + 1), rtol=0, atol=1e-12)

        # Observation layout: the state, the road at steps k+1 .. k+1+H, the (zero) reference.
        np.testing.assert_array_equal(layout["state"].take(obs).ravel(), env.state.astype(np.float32))
        road = layout["road"].take(obs)
        want_road = np.stack([w(k + 1 + i) for i in range(PREVIEW + 1)])
        np.testing.assert_allclose(road, want_road.astype(np.float32), rtol=0, atol=1e-7)
        np.testing.assert_array_equal(layout["reference"].take(obs), np.zeros((PREVIEW + 1, 6), np.float32))
    # The run went past the rear delay, so the rear wheels were on the sine too.
    assert np.abs(env.state[8:10]).max() > 1e-3


def test_road_preview_at_reset_and_rear_delay():
    env = FullCarEnv(scenario="sine/zero", duration=3.0)
    obs, _ = env.reset(seed=0)
    road = env.obs_layout["road"].take(obs)
    x = np.arange(PREVIEW + 1) * 0.01
    np.testing.assert_allclose(road[:, 0], 0.05 * np.sin(2 * np.pi * x / 0.75), atol=1e-7)
    np.testing.assert_array_equal(road[:, 0], road[:, 1])
    np.testing.assert_array_equal(road[:, 2:], 0.0)  # rear wheels still on the flat before x = 0
    # 130 steps later the rear wheels see what the front saw at reset.
    for _ in range(130):
        obs, *_ = env.step(np.zeros(4, np.float32))
    rear = env.obs_layout["road"].take(obs)[:, 2:]
    np.testing.assert_array_equal(rear[:, 0], road[:, 0])
    np.testing.assert_array_equal(rear[:, 1], road[:, 1])


def test_foh_and_zoh_differ_on_a_moving_road():
    # The NumPy cross-check distinguishes the two holds only if they give different plants.
    envs = {h: FullCarEnv(scenario="sine/zero", duration=1.0, road_hold=h) for h in ("foh", "zoh")}
    for e in envs.values():
        e.reset(seed=0)
        for _ in range(20):
            e.step(np.zeros(4, np.float32))
    diff = np.abs(envs["foh"].state - envs["zoh"].state).max()
    assert diff > 1e-6


@pytest.mark.parametrize("scenario", ["flat/step", "flat/sine", "sine/sine"])
def test_reference_preview_is_the_analytic_reference(scenario):
    env = FullCarEnv(scenario=scenario, duration=2.0)
    obs, _ = env.reset(seed=0)
    block = env.obs_layout["reference"]
    amp = np.array([0.05, 0.1, 0.2])

    def y_d(k: np.ndarray) -> np.ndarray:
        t = k * 0.01
        out = np.zeros((len(k), 6))
        if scenario.endswith("/step"):
            out[:, [0, 2, 4]] = np.where(t[:, None] >= 1.0, amp, 0.0)
        else:
            s = np.sin(np.pi * t)[:, None]
            out[:, [0, 2, 4]] = amp * s
            out[:, [1, 3, 5]] = -(np.pi**2) * amp * s
        return out

    for k in range(0, 150):
        if k:
            obs, _, _, _, info = env.step(np.zeros(4, np.float32))
            np.testing.assert_allclose(info["reference"], y_d(np.array([k]))[0], rtol=1e-9, atol=1e-12)
        ks = np.arange(k, k + PREVIEW + 1)
        np.testing.assert_allclose(block.take(obs), y_d(ks).astype(np.float32), rtol=1e-6, atol=1e-7)
