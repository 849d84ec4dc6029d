"""The deploy estimator, the actuator LPF model, the observation builder, and what the estimator costs."""

from __future__ import annotations

import numpy as np
import pytest
from taps_gym import FullCarEnv
from taps_gym.deploy.estimator import (
    ActuatorLpf,
    ObservationBuilder,
    SteadyStateKalman,
    evaluate_estimator,
    sensor_matrix,
)
from taps_gym.deploy.host import CarConfig, HostConfig, run_lockstep
from taps_gym.model import linear_system


def test_sensor_matrix_matches_the_env_sensor_mode():
    rng = np.random.default_rng(0)
    full = FullCarEnv("iso-c/zero", duration=1.0)
    sens = FullCarEnv("iso-c/zero", duration=1.0, obs_mode="sensor")
    cs = sensor_matrix(linear_system(full.params, full.dt))
    full.reset(seed=3)
    obs, _ = sens.reset(seed=3)
    block = sens.obs_layout["sensors"].slice
    for _ in range(50):
        a = rng.uniform(-1, 1, 4).astype(np.float32)
        full.step(a)
        obs, *_ = sens.step(a)
        np.testing.assert_allclose(obs[block], cs @ full.state, rtol=2e-6, atol=1e-6)


def test_lpf_speed_and_demand_are_inverse_and_match_the_plant():
    system = linear_system(dt=0.01, preset="vehicle")
    lpf = ActuatorLpf.from_system(system)
    rng = np.random.default_rng(1)
    pos, vel, u = rng.uniform(-0.1, 0.1, (3, 4))
    v = lpf.speed_for_demand(pos, vel, u)
    np.testing.assert_allclose(lpf.demand_for_speed(pos, vel, v), u, atol=1e-14)
    x = np.zeros(22)
    x[14:18], x[18:22] = pos, vel
    nxt = system.Ad @ x + system.Bd @ u
    p2, v2 = lpf.step(pos, vel, u)
    np.testing.assert_allclose(nxt[14:18], p2, atol=1e-14)
    np.testing.assert_allclose(nxt[18:22], v2, atol=1e-14)
    np.testing.assert_allclose(v2, v)


def test_kalman_is_stable_and_tracks_the_plant():
    env = FullCarEnv("single-side/zero", duration=3.0)
    system = linear_system(env.params, env.dt)
    kf = SteadyStateKalman(system)
    assert kf.spectral_radius < 1.0 and kf.L.shape == (26, 17)
    env.reset(seed=0)
    rng = np.random.default_rng(2)
    errs = []
    for k in range(300):
        y = kf.Cx @ env.state + rng.normal(0, 1, 17) * 1e-4
        x_hat = kf.update(y)
        if k > 100:
            errs.append(np.abs(x_hat[[0, 2, 4]] - env.state[[0, 2, 4]]).max())
        a = np.full(4, 0.2 * np.sin(0.05 * k))
        kf.predict(a * env.params["travel_limit"])
        env.step(a.astype(np.float32))
    assert max(errs) < 2e-3
    kf.update(None)
    assert kf.skipped == 1


def test_observation_builder_reproduces_the_env_reference_and_layout():
    env = FullCarEnv("flat/sine", duration=2.0, scaled=True)
    obs, _ = env.reset(seed=0)
    builder = ObservationBuilder(env.obs_layout, "sine", dt=env.dt, duration=2.0)
    lay = env.obs_layout
    for _ in range(150):
        mine = builder.build(env.state)
        ref = lay["reference"].slice
        np.testing.assert_allclose(mine[ref], obs[ref], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(mine[lay["state"].slice], obs[lay["state"].slice], rtol=1e-5, atol=1e-6)
        assert not mine[lay["road"].slice].any()
        obs, *_ = env.step(np.zeros(4, dtype=np.float32))
        builder.advance()
    held = builder.build(np.zeros(22), np.array([0.01, 0.02, 0.03, 0.04]))
    assert lay.unscale(held)[lay["road"].slice][:8] == pytest.approx([0.01, 0.02, 0.03, 0.04] * 2, rel=1e-6)


def test_estimator_loss_table():
    """How much LQR and MPC lose with the estimator against the full state (printed)."""
    rows = []
    for scenario in ("single-side/zero", "sine/zero", "iso-c/zero", "flat/step"):
        passive = evaluate_estimator("passive", scenario, duration=5.0, ways=("full",))["full"]["J"]
        for agent in ("lqr", "mpc"):
            r = evaluate_estimator(agent, scenario, duration=5.0)
            rows.append((scenario, agent, passive, r))
            full, est = r["full"]["J"], r["estimated"]["J"]
            assert np.isfinite(est) and est < passive, (scenario, agent)
            # Without the road under the wheels the agents are far worse than passive.
            if scenario != "flat/step":
                assert r["zero_road"]["J"] > passive
            else:
                assert est == pytest.approx(full, rel=0.05)
    head = f"{'scenario':18} {'agent':5} {'J passive':>11} {'J full':>10} {'J no-look':>10} {'J est':>10} {'est/full':>8} {'θ RMS full':>10} {'θ RMS est':>10} {'J zero-road':>12}"
    print("\n" + head)
    for scenario, agent, passive, r in rows:
        print(
            f"{scenario:18} {agent:5} {passive:11.4g} {r['full']['J']:10.4g} {r['no_lookahead']['J']:10.4g} "
            f"{r['estimated']['J']:10.4g} {r['estimated']['J'] / r['full']['J']:8.2f} "
            f"{r['full']['rms_theta']:10.3g} {r['estimated']['rms_theta']:10.3g} {r['zero_road']['J']:12.4g}"
        )


def test_lockstep_closed_loop_matches_the_env_with_the_estimator():
    """Host and car through encoded frames (no bus): the env's closed loop with the estimator."""
    res = run_lockstep(HostConfig(agent="lqr", reference="zero", duration=3.0), CarConfig(road="single-side"))
    assert len(res.y) == 300 and not [e for e in res.events if e.new.name in ("FAULT", "ESTOP")]
    env = evaluate_estimator("lqr", "single-side/zero", duration=3.0, env_options={"preset": "vehicle"})
    rms = res.rms_error()
    for col, key in ((2, "rms_theta"), (4, "rms_phi")):
        assert rms[col] == pytest.approx(env["estimated"][key], rel=0.1), (key, rms[col], env)
