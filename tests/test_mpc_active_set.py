"""The MPC's active-set QP solver against clarabel (1e-12 tolerances) and OSQP (polished).

Hypothesis draws the preset, the horizon, the amplitude of the states and previews
(from "no constraint binds" to "most of them bind") and a seed; each example is a
batch of observations built from that seed. 10 000 observations in all.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import NU, UP, UPD
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from taps_gym import FullCarEnv
from taps_gym.agents import MPC
from test_agents import osqp_solve

TRAVEL = 0.25
BATCH = 50
# (horizon, examples): 10 000 observations in total.
PLAN = {10: 110, 20: 80, 50: 10}
Y_SCALE = np.array([0.05, 1.0, 0.1, 1.0, 0.2, 1.0])  # z, z̈, θ, θ̈, φ, φ̈

_AGENTS: dict[tuple[str, int], tuple[MPC, MPC, FullCarEnv]] = {}


def agents(preset: str, horizon: int) -> tuple[MPC, MPC, FullCarEnv]:
    """The active-set and clarabel MPCs of one design (built once per test session)."""
    key = (preset, horizon)
    if key not in _AGENTS:
        env = FullCarEnv("flat/zero", preset=preset, preview_steps=horizon)
        opts = {"horizon": horizon, "travel_state_constraints": True}
        _AGENTS[key] = (
            MPC.from_env(env, solver="active-set", **opts),
            MPC.from_env(env, solver="clarabel", **opts),
            env,
        )
    return _AGENTS[key]


def observations(env: FullCarEnv, rng: np.random.Generator, scale: float, rows: int) -> np.ndarray:
    """Random full observations: state, reference preview and road preview."""
    layout = env.obs_layout
    obs = np.zeros((rows, layout.dim), np.float32)
    h1 = layout["reference"].shape[0]
    x = 0.02 * scale * rng.uniform(-1, 1, (rows, 22))
    x[:, UP : UP + NU] = np.clip(scale, 0, 1) * 0.2 * rng.uniform(-1, 1, (rows, NU))
    x[:, UPD : UPD + NU] = np.clip(scale, 0, 1) * 0.25 * rng.uniform(-1, 1, (rows, NU))
    ref = scale * Y_SCALE * rng.uniform(-1, 1, (rows, h1, 6))
    road = 0.05 * scale * rng.uniform(-1, 1, (rows, h1, 4))
    obs[:, layout["state"].slice] = x
    obs[:, layout["reference"].slice] = ref.reshape(rows, -1)
    obs[:, layout["road"].slice] = road.reshape(rows, -1)
    return obs


def first_moves(mpc: MPC, rows: int) -> np.ndarray:
    return np.stack([mpc.last_plan(i)[0] for i in range(rows)])


@pytest.mark.parametrize("horizon", sorted(PLAN))
def test_active_set_equals_clarabel(horizon):
    seen = {"unconstrained": 0, "solved": 0, "clarabel_off": 0}

    @settings(
        max_examples=PLAN[horizon],
        deadline=None,
        derandomize=True,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(
        preset=st.sampled_from(["default", "vehicle"]),
        log_scale=st.floats(-1.5, 0.7),
        seed=st.integers(0, 2**32 - 1),
    )
    def check(preset, log_scale, seed):
        fast, ref, env = agents(preset, horizon)
        obs = observations(env, np.random.default_rng(seed), 10.0**log_scale, BATCH)
        fast.predict(obs)
        ref.predict(obs)
        status = fast.last_status()[:BATCH]
        assert "fallback" not in status and "clarabel-fallback" not in status, status
        for s in status:
            seen[s] = seen.get(s, 0) + 1
        a, b = first_moves(fast, BATCH), first_moves(ref, BATCH)
        for i in np.flatnonzero(np.abs(a - b).max(axis=1) > 1e-7):
            # clarabel's interior point stops ~1e-7 short on some QPs: OSQP polished
            # (the exact active-set solution) arbitrates, and must side with us.
            exact = osqp_solve(fast._inner.qp(obs[i]))[:4]
            assert np.abs(a[i] - exact).max() <= 1e-9, (preset, log_scale, seed, i, a[i] - exact)
            assert np.abs(b[i] - exact).max() <= 1e-5, (preset, log_scale, seed, i, b[i] - exact)
            seen["clarabel_off"] += 1

    check()
    # Both regimes occurred: no constraint binding, and constrained solves; clarabel's
    # own misses stay rare.
    assert seen["solved"] > 0 and (horizon == 50 or seen["unconstrained"] > 0), seen
    assert seen["clarabel_off"] <= 0.01 * seen["solved"], seen


@pytest.mark.parametrize("horizon", [10, 20])
def test_active_set_matches_osqp_polished(horizon):
    rng = np.random.default_rng(horizon)
    worst, checked = 0.0, 0
    for preset in ("default", "vehicle"):
        fast, _, env = agents(preset, horizon)
        obs = observations(env, rng, 3.0, 12)
        fast.predict(obs)
        for i in np.flatnonzero(np.array(fast.last_status()[: len(obs)]) == "solved"):
            exact = osqp_solve(fast._inner.qp(obs[i]))
            worst = max(worst, float(np.abs(fast.last_plan(i)[0] - exact[:4]).max()))
            checked += 1
    assert checked >= 12, checked
    assert worst <= 1e-7, worst


def test_warm_start_changes_iterations_not_actions():
    """Along a closed loop on the vehicle preset, warm and cold starts give the same actions."""
    runs = {}
    for warm in (True, False):
        env = FullCarEnv("sine/sine", preset="vehicle")
        mpc = MPC.from_env(env, warm_start=warm)
        obs, _ = env.reset(seed=0)
        actions = []
        for _ in range(300):
            action, _ = mpc.predict(obs)
            actions.append(action)
            obs, *_ = env.step(action)
        runs[warm] = (np.array(actions), mpc.stats())
    (a_warm, s_warm), (a_cold, s_cold) = runs[True], runs[False]
    assert s_warm["solved"] > 100, s_warm
    np.testing.assert_allclose(a_warm, a_cold, rtol=0, atol=1e-9)
    assert s_warm["iterations"] < 0.5 * s_cold["iterations"], (s_warm, s_cold)


def test_vehicle_closed_loop_holds_every_actuator_limit():
    """The default MPC on the vehicle preset enforces the declared speed and travel limits:
    the plant never has to saturate the actuator state."""
    env = FullCarEnv("single-side/sine", preset="vehicle")
    mpc = MPC.from_env(env)
    assert (mpc.speed_constraints, mpc.travel_state_constraints) == (True, True)
    obs, _ = env.reset(seed=0)
    vmax = env.unwrapped.params["speed_limit"]
    worst_speed = 0.0
    for _ in range(env.max_episode_steps):
        action, _ = mpc.predict(obs)
        obs, _, _, _, info = env.step(action)
        assert info["saturated_speed"] == 0 and info["saturated_travel"] == 0, info
        worst_speed = max(worst_speed, float(np.abs(env.state[UPD : UPD + NU]).max()))
    s = mpc.stats()
    assert s["solved"] > 0 and s["fallbacks"] == s["relaxed"] == s["clarabel_fallbacks"] == 0, s
    assert worst_speed > 0.9 * vmax, "the test needs the speed limit to bind"
