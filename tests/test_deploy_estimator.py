"""The deploy estimator, the actuator LPF model, the observation builder, and what the estimator costs."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import write_profile
from taps_gym import FullCarEnv
from taps_gym.deploy.estimator import (
    ActuatorLpf,
    ObservationBuilder,
    SteadyStateKalman,
    evaluate_estimator,
    sensor_matrix,
)
from taps_gym.deploy.host import CarConfig, HostConfig, HostPipeline, run_lockstep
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


def _reference_filter(
    system, noise, road_step_sigma=0.005, road_rho=0.995, process_sigma=1e-5, resolution=None
):
    """The filter rebuilt in NumPy/SciPy from its definition (docs/deploy.md): the augmented
    model [x; w] with w⁺ = ρ w, the sensor rows, R and Q, the dual DARE, L = P Cᵀ (C P Cᵀ + R)⁻¹."""
    import scipy.linalg

    n = 26
    a = np.zeros((n, n))
    a[:22, :22], a[:22, 22:], a[22:, 22:] = system.Ad, system.Dd, road_rho * np.eye(4)
    b = np.zeros((n, 4))
    b[:22] = system.Bd
    c = np.hstack([sensor_matrix(system), np.zeros((17, 4))])
    var = np.asarray(noise, dtype=np.float64) ** 2
    if resolution is not None:
        var = var + np.asarray(resolution) ** 2 / 12.0
    r = np.diag(np.maximum(var, 1e-14))
    q = np.diag(np.r_[np.full(22, process_sigma**2), np.full(4, road_step_sigma**2)])
    p = scipy.linalg.solve_discrete_are(a.T, c.T, q, r)
    gain = np.linalg.solve(c @ p @ c.T + r, c @ p).T
    return a, b, c, gain


def test_the_rust_filter_equals_an_independent_numpy_scipy_filter():
    """The deploy runtime's filter (what both loops run) against the NumPy/SciPy rebuild:
    the gain, and 200 periods of updates, skipped updates and predictions."""
    from taps_gym.deploy.codec import Codec, sensor_resolution
    from taps_gym.deploy.estimator import DEFAULT_SENSOR_NOISE

    system = linear_system(dt=0.01, preset="vehicle")
    resolution = sensor_resolution(Codec())
    kf = SteadyStateKalman(system, DEFAULT_SENSOR_NOISE, resolution=resolution)
    a, b, c, gain = _reference_filter(system, DEFAULT_SENSOR_NOISE, resolution=resolution)
    # The two DARE solvers agree to ~1e-7 of the gain's scale (the filter DARE with sensor noise
    # of 1e-5 is ill-conditioned; scipy's and ours differ from each other by that much).
    np.testing.assert_allclose(kf.L, gain, rtol=0, atol=1e-6 * np.abs(gain).max())
    assert kf.spectral_radius == pytest.approx(np.abs(np.linalg.eigvals(a - a @ gain @ c)).max(), rel=1e-9)
    # The Rust default noise is the Python constant.
    np.testing.assert_array_equal(SteadyStateKalman(system, resolution=resolution).L, kf.L)
    # The recursion with the filter's own gain (the gain itself is checked above): x̂(k|k) and
    # the road from the update, skipped updates keep the prediction, predict applies A and B.
    gain = kf.L
    rng = np.random.default_rng(5)
    z_pred = np.zeros(26)
    for k in range(200):
        y = rng.normal(0, 1e-3, 17)
        skip = k % 17 == 5
        x_hat = kf.update(None if skip else y)
        z = z_pred if skip else z_pred + gain @ (y - c @ z_pred)
        np.testing.assert_allclose(x_hat, z[:22], rtol=1e-9, atol=1e-13)
        np.testing.assert_allclose(kf.road, z[22:], rtol=1e-9, atol=1e-13)
        u = rng.uniform(-0.05, 0.05, 4)
        kf.predict(u)
        z_pred = a @ z + b @ u
    assert (kf.updates, kf.skipped) == (188, 12)


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda kf: kf.update(np.zeros(16)), "y"),
        (lambda kf: kf.update(np.r_[np.zeros(16), np.nan]), "y"),
        (lambda kf: kf.predict(np.array([0.0, 0.0, np.inf, 0.0])), "u"),
        (lambda kf: kf.reset(np.zeros(3)), "x0"),
    ],
)
def test_bad_filter_inputs_are_config_errors_naming_them(call, field: str):
    from taps_gym.errors import ConfigError

    kf = SteadyStateKalman(linear_system(dt=0.01))
    with pytest.raises(ConfigError, match=f"`{field}`"):
        call(kf)
    with pytest.raises(ConfigError, match="road_rho"):
        SteadyStateKalman(linear_system(dt=0.01), road_rho=1.0)
    with pytest.raises(ConfigError, match="sensor_noise"):
        SteadyStateKalman(linear_system(dt=0.01), sensor_noise=np.ones(3))


def test_observation_builder_reproduces_the_env_reference_and_layout():
    env = FullCarEnv("flat/sine", duration=2.0, scaled=True)
    obs, _ = env.reset(seed=0)
    builder = ObservationBuilder("passive", "sine", dt=env.dt, duration=2.0, scaled=True)
    lay = env.obs_layout
    assert builder.layout.dim == lay.dim and builder.layout.scaled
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
    zero = ObservationBuilder("passive", "sine", road_preview="zero")
    assert not zero.build(np.zeros(22), np.array([0.01, 0.02, 0.03, 0.04]))[lay["road"].slice].any()


def test_observation_builder_previews_a_road_profile_as_the_env_does(tmp_path):
    """The controller's road preview (env-core's RoadStream, no simulator) is the env's profile road."""
    x = np.linspace(0.0, 30.0, 301)
    rows = np.column_stack([x, 0.03 * np.sin(x), 0.02 * np.cos(0.7 * x)])
    path = write_profile(tmp_path / "road.csv", rows)
    env = FullCarEnv("profile/zero", duration=3.0, road_options={"path": str(path)})
    obs, _ = env.reset(seed=0)
    builder = ObservationBuilder("passive", "zero", duration=3.0, road_profile=str(path))
    road = env.obs_layout["road"].slice
    for _ in range(250):
        mine = builder.build(env.state, np.full(4, 9.0))  # a profile's preview ignores the estimate
        np.testing.assert_array_equal(mine[road], obs[road])
        obs, *_ = env.step(np.zeros(4, dtype=np.float32))
        builder.advance()


def test_the_python_host_builds_no_env_and_no_simulator(monkeypatch):
    """The agent comes from the model and the previews from the spec, as in the binary."""
    import taps_gym.config
    import taps_gym.envs

    def refuse(*args, **kwargs):
        raise AssertionError("the deploy host built an env or a simulator")

    monkeypatch.setattr(taps_gym.envs.FullCarEnv, "__init__", refuse)
    monkeypatch.setattr(taps_gym.config, "build_sim", refuse)
    for agent, name in (
        ("mpc", "MPC"),
        ("lqr:mode=frozen", "LQR"),
        ("passive", "Passive"),
        ("ppo-mpc", "ONNX"),
    ):
        host = HostPipeline(HostConfig(agent=agent, reference="step", duration=1.0))
        assert host.builder.controller.agent_name == name
        res = host.tick(0.0)
        assert res.error == "" and res.action is not None and np.isfinite(res.action).all(), (
            agent,
            res.error,
        )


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


def test_an_sb3_policy_runs_in_python_on_the_controllers_observation():
    """An SB3 zip (torch) reads the Rust controller's observation; its export runs in Rust (ONNX)."""
    pytest.importorskip("stable_baselines3")
    from taps_gym.registry import shipped_policy_path

    zip_path = shipped_policy_path("ppo-mpc")
    assert zip_path is not None and zip_path.suffix == ".zip"
    torch_host = HostPipeline(HostConfig(agent=str(zip_path), reference="step", duration=2.0))
    onnx_host = HostPipeline(HostConfig(agent="ppo-mpc", reference="step", duration=2.0))
    assert torch_host.policy is not None and onnx_host.policy is None
    assert torch_host.builder.controller.agent_name == "Passive"  # it only builds the observation
    rng = np.random.default_rng(7)
    for _ in range(5):
        x = rng.normal(0.0, 0.01, 22)
        a = torch_host.tick(0.0, state=x).action
        b = onnx_host.tick(0.0, state=x).action
        assert a is not None and b is not None and np.abs(a).max() > 1e-3
        np.testing.assert_allclose(a, b, atol=1e-4)
