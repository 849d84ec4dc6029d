"""The single-car env: API checkers, registration, episode, info and observation layout (docs/design.md §6)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import stable_baselines3.common.env_checker as sb3_checker
import taps_gym
from conftest import ENV_ID, only_acceptable_warnings, random_actions
from gymnasium.utils.env_checker import check_env as gym_check_env
from scipy.linalg import expm
from taps_gym import FullCarEnv

SCENARIOS = list(taps_gym.PAPER_SCENARIOS)


# --------------------------------------------------------------------------- an independent model


def numpy_model(p: dict, dt: float) -> dict[str, np.ndarray]:
    """The linear full car of docs/model.md §2 built from the parameters in plain NumPy.

    Written apart from env-core: the forces row by row from the geometry, and the
    discretization by Van Loan's block exponential (SciPy), not env-core's augmented one:
    ``expm([[A, I, 0], [0, 0, I], [0, 0, 0]]·T)`` holds ``e^{AT}``, ``∫₀ᵀ e^{Aτ} dτ`` and
    ``∫₀ᵀ e^{Aτ}(T − τ) dτ``.
    """
    nx, nu, nw = 22, 4, 4
    z, zd, th, thd, ph, phd, zw, zwd, up, upd = 0, 1, 2, 3, 4, 5, 6, 10, 14, 18
    lever = np.array([-p["a"], -p["a"], p["b"], p["b"]])
    side = np.array([p["b_f"], -p["b_f"], p["b_r"], -p["b_r"]]) / 2
    e = np.eye(nx)
    a, b, d = np.zeros((nx, nx)), np.zeros((nx, nu)), np.zeros((nx, nw))
    force = np.array(
        [
            p["k_s"] * (e[zw + i] - (e[z] + lever[i] * e[th] + side[i] * e[ph]) + e[up + i])
            + p["c_s"] * (e[zwd + i] - (e[zd] + lever[i] * e[thd] + side[i] * e[phd]) + e[upd + i])
            for i in range(4)
        ]
    )
    a[z], a[th], a[ph] = e[zd], e[thd], e[phd]
    a[zd] = force.sum(axis=0) / p["m_b"]
    a[thd] = lever @ force / p["i_p"]
    a[phd] = side @ force / p["i_r"]
    wc2, damp = p["omega_c"] ** 2, 2 * p["zeta"] * p["omega_c"]
    for i in range(4):
        a[zw + i] = e[zwd + i]
        a[zwd + i] = (-force[i] - p["k_t"] * e[zw + i]) / p["m_w"]
        d[zwd + i, i] = p["k_t"] / p["m_w"]
        a[up + i] = e[upd + i]
        a[upd + i] = -wc2 * e[up + i] - damp * e[upd + i]
        b[upd + i, i] = wc2
    c = np.array([e[z], a[zd], e[th], a[thd], e[ph], a[phd]])
    m = np.zeros((3 * nx, 3 * nx))
    m[:nx, :nx] = a
    m[:nx, nx : 2 * nx] = np.eye(nx)
    m[nx : 2 * nx, 2 * nx :] = np.eye(nx)
    f = expm(m * dt)
    ad, int0, int1 = f[:nx, :nx], f[:nx, nx : 2 * nx], f[:nx, 2 * nx :]
    return {"A": a, "B": b, "D": d, "C": c, "Ad": ad, "Bd": int0 @ b, "Dd": int0 @ d, "Gamma1": int1 @ d / dt}


def numpy_step(m: dict, x: np.ndarray, u: np.ndarray, w0: np.ndarray, w1: np.ndarray, travel: float):
    """One plant step: first-order hold on the road, then the actuator end stops.

    Returns the next state and the number of actuators at their end stop, as a range
    (fewest, most): an actuator resting on its stop under a full demand lands within
    rounding of ±travel, where the two implementations may round either way. An actuator
    beyond ±travel is put on the stop, and its speed is zeroed when it points further out.
    """
    g1 = m["Gamma1"]
    nxt = m["Ad"] @ x + m["Bd"] @ u + (m["Dd"] - g1) @ w0 + g1 @ w1
    pos, vel = nxt[14:18], nxt[18:22]
    excess = np.abs(pos) - travel
    out = excess > 0
    pos = np.clip(pos, -travel, travel)
    nxt[14:18] = pos
    nxt[18:22] = np.where(out & (vel * pos > 0), 0.0, vel)
    return nxt, (int(np.sum(excess > 1e-12)), int(np.sum(excess > -1e-12)))


def test_paper_suite_is_the_eleven_cases():
    # docs/design.md §5: flat/{step,sine} and {sine, single-side, iso-c} × {zero, step, sine}.
    expected = {"flat/step", "flat/sine"} | {
        f"{road}/{ref}" for road in ("sine", "single-side", "iso-c") for ref in ("zero", "step", "sine")
    }
    assert set(SCENARIOS) == expected
    assert len(SCENARIOS) == 11


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_gymnasium_env_checker(scenario):
    env = gym.make(ENV_ID, scenario=scenario, duration=0.5)
    with only_acceptable_warnings():
        gym_check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_sb3_env_checker(scenario):
    env = FullCarEnv(scenario=scenario, duration=0.5)
    with only_acceptable_warnings():
        sb3_checker.check_env(env, warn=True)


def test_make_reset_step_smoke():
    env = gym.make(ENV_ID, scenario="single-side/zero", duration=0.5)
    assert env.spec is not None
    assert env.spec.id == ENV_ID
    assert env.unwrapped.spec.id == ENV_ID
    assert isinstance(env.unwrapped, FullCarEnv)
    obs, info = env.reset(seed=0)
    assert isinstance(info, dict)
    assert obs.shape == env.observation_space.shape == (232,)
    assert obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert env.action_space.shape == (4,)
    assert env.action_space.dtype == np.float32
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    action = np.array([0.5, -0.25, 1.5, 0.0], dtype=np.float32)
    obs, reward, terminated, truncated, info = env.step(action)
    assert obs.shape == (232,) and obs.dtype == np.float32
    assert isinstance(reward, float)
    # The reward is the paper's stage cost, recomputed here from the signals in info.
    e = info["reference"] - info["y"]
    u = np.clip(action.astype(np.float64), -1.0, 1.0) * 0.25
    np.testing.assert_array_equal(info["u"], u)
    q = np.array([4e4, 0.04, 4e4, 0.04, 4e4, 0.04])
    np.testing.assert_allclose(info["cost_tracking"], e @ (q * e), rtol=1e-12)
    np.testing.assert_allclose(info["cost_control"], 100.0 * u @ u, rtol=1e-12)
    np.testing.assert_allclose(reward, -(info["cost_tracking"] + info["cost_control"]), rtol=1e-12)
    assert info["clipped"] == 1
    # The observation starts with the state and holds the reference and road previews.
    np.testing.assert_array_equal(obs[: taps_gym.config.NX], env.unwrapped.state.astype(np.float32))
    layout = env.unwrapped.obs_layout
    np.testing.assert_array_equal(layout["reference"].take(obs)[0], info["reference"].astype(np.float32))
    np.testing.assert_array_equal(layout["road"].take(obs)[0], info["road"].astype(np.float32))
    # y is the output map of the independently built model applied to the new state.
    model = numpy_model(env.unwrapped.params, env.unwrapped.dt)
    np.testing.assert_allclose(info["y"], model["C"] @ env.unwrapped.state, rtol=1e-9, atol=1e-12)
    assert terminated is False and truncated is False
    for key in (
        "y",
        "reference",
        "road",
        "u",
        "cost_tracking",
        "cost_control",
        "clipped",
        "saturated_travel",
    ):
        assert key in info
    assert info["y"].shape == (6,) and info["road"].shape == (4,) and info["u"].shape == (4,)
    env.close()


def test_model_matrices_equal_an_independent_numpy_build():
    env = FullCarEnv(scenario="single-side/sine", duration=0.5)
    ours = numpy_model(env.params, env.dt)
    theirs = env.linear_system()
    for key, value in ours.items():
        scale = np.abs(value).max()
        np.testing.assert_allclose(getattr(theirs, key), value, rtol=0, atol=1e-12 * scale, err_msg=key)


@pytest.mark.parametrize("scenario", ["single-side/sine", "iso-c/step"])
def test_each_step_equals_the_numpy_discretized_model(scenario, rng):
    # The env's step, state by state, against x⁺ = Ad x + Bd u + (Dd − Γ₁) w_k + Γ₁ w_{k+1}
    # with the end stops, from the NumPy model above. Full-scale random actions drive the
    # actuators into their stops, so the saturation rule and its count are checked too.
    env = FullCarEnv(scenario=scenario, duration=1.0)
    obs, _ = env.reset(seed=4)
    model = numpy_model(env.params, env.dt)
    travel = env.params["travel_limit"]
    road = env.obs_layout["road"].take(obs)[0].astype(np.float64)
    np.testing.assert_array_equal(road, 0.0)  # static equilibrium on a flat start
    x = env.state.copy()
    np.testing.assert_array_equal(x, 0.0)
    saturated = 0
    for k in range(100):
        if k % 25 == 0:  # a full-travel demand held long enough to reach the stops, with noise
            hold = rng.choice([-1.5, 1.5], size=4)
        a = (hold + random_actions(rng, (4,), scale=0.3)).astype(np.float32)
        obs, _, _, _, info = env.step(a)
        u = np.clip(a.astype(np.float64), -1.0, 1.0) * travel
        want, (fewest, most) = numpy_step(model, x, u, road, info["road"], travel)
        np.testing.assert_allclose(env.state, want, rtol=1e-9, atol=1e-12, err_msg=f"step {k}")
        assert fewest <= info["saturated_travel"] <= most, k
        np.testing.assert_allclose(
            info["y"], model["C"] @ env.state, rtol=1e-9, atol=1e-9, err_msg=f"step {k}"
        )
        np.testing.assert_array_equal(obs[: taps_gym.config.NX], env.state.astype(np.float32))
        saturated += fewest
        x, road = env.state.copy(), info["road"]
    assert saturated > 0  # the end-stop branch was exercised
    assert np.abs(x[[0, 2, 4]]).max() > 1e-4  # and the body moved


def test_default_scenario_and_kwargs_pass_through():
    env = gym.make(ENV_ID)
    assert env.unwrapped.scenario == "single-side/zero"
    assert env.unwrapped.max_episode_steps == 1500  # 15 s at 100 Hz
    env = gym.make(ENV_ID, scenario="iso-c/step", duration=2.0, preview_steps=5)
    assert env.unwrapped.scenario == "iso-c/step"
    assert env.unwrapped.max_episode_steps == 200
    assert env.observation_space.shape == (22 + 6 * 6 + 4 * 6,)


def test_episode_truncates_at_duration_never_terminates(rng):
    env = FullCarEnv(scenario="iso-c/sine", duration=0.5)
    env.reset(seed=3)
    for k in range(1, 51):
        _, _, terminated, truncated, info = env.step(random_actions(rng, (4,)))
        assert terminated is False
        assert truncated == (k == 50), k
        assert info["step"] == k


def test_same_seed_same_episode_different_seed_different_road(rng):
    actions = random_actions(rng, (40, 4))

    def run(seed):
        env = FullCarEnv(scenario="iso-c/zero", duration=1.0)
        obs = [env.reset(seed=seed)[0]]
        rewards = []
        for a in actions:
            o, r, *_ = env.step(a)
            obs.append(o)
            rewards.append(r)
        return np.stack(obs), np.array(rewards)

    o1, r1 = run(7)
    o2, r2 = run(7)
    o3, _ = run(8)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    assert not np.array_equal(o1, o3)


def test_reset_without_seed_continues_the_seed_stream():
    env_a = FullCarEnv(scenario="iso-c/zero", duration=0.2)
    env_b = FullCarEnv(scenario="iso-c/zero", duration=0.2)
    env_a.reset(seed=5)
    env_b.reset(seed=5)
    second_a, second_b = env_a.reset()[0], env_b.reset()[0]
    np.testing.assert_array_equal(second_a, second_b)
    # ... and the next episode is a new road.
    first = FullCarEnv(scenario="iso-c/zero", duration=0.2).reset(seed=5)[0]
    assert not np.array_equal(first, second_a)


def test_out_of_range_actions_are_clipped_and_counted():
    env = FullCarEnv(scenario="flat/step", duration=0.5)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([2.0, -3.0, 0.5, 1.0], dtype=np.float32))
    assert info["clipped"] == 2
    np.testing.assert_allclose(info["u"], [0.25, -0.25, 0.125, 0.25], rtol=0, atol=1e-7)
    _, _, _, _, info = env.step(np.array([0.1, -0.1, 0.0, 0.0], dtype=np.float32))
    assert info["clipped"] == 0


def test_travel_limit_saturates_the_actuator_state():
    env = FullCarEnv(scenario="flat/zero", duration=1.0)
    env.reset(seed=0)
    saturated = 0
    for _ in range(60):
        _, _, _, _, info = env.step(np.ones(4, dtype=np.float32))
        saturated += int(info["saturated_travel"])
        assert np.all(np.abs(env.state[taps_gym.config.ACTUATOR]) <= 0.25 + 1e-15)
    # The LPF (ζ = 0.7) overshoots a full-travel demand, so the end stop is reached.
    assert saturated > 0


def test_reward_is_minus_the_sum_of_the_cost_terms(rng):
    env = FullCarEnv(scenario="single-side/sine", duration=0.5)
    env.reset(seed=1)
    for _ in range(20):
        _, reward, _, _, info = env.step(random_actions(rng, (4,)))
        assert reward == pytest.approx(-(info["cost_tracking"] + info["cost_control"]), rel=1e-12)
        e = info["reference"] - info["y"]
        assert info["cost_tracking"] == pytest.approx(e @ env.Q @ e, rel=1e-10)
        assert info["cost_control"] == pytest.approx(info["u"] @ env.R @ info["u"], rel=1e-10)


def test_default_weights():
    env = FullCarEnv(scenario="flat/zero", duration=0.1)
    np.testing.assert_array_equal(np.diag(env.Q), [4e4, 0.04, 4e4, 0.04, 4e4, 0.04])
    np.testing.assert_array_equal(np.diag(env.R), [100.0] * 4)
    env = FullCarEnv(scenario="flat/zero", duration=0.1, q=[1, 2, 3, 4, 5, 6], r=[7, 8, 9, 10])
    np.testing.assert_array_equal(np.diag(env.Q), [1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(np.diag(env.R), [7, 8, 9, 10])


# --------------------------------------------------------------------------- layout


def test_full_layout_blocks():
    env = FullCarEnv(scenario="sine/zero", duration=0.5)
    layout = env.obs_layout
    assert layout.mode == "full"
    assert layout.preview_steps == 20
    assert list(layout.blocks) == ["state", "reference", "road"]
    assert layout["state"].slice == slice(0, 22) and layout["state"].shape == (1, 22)
    assert layout["reference"].slice == slice(22, 148) and layout["reference"].shape == (21, 6)
    assert layout["road"].slice == slice(148, 232) and layout["road"].shape == (21, 4)
    assert layout.dim == 232 == env.observation_space.shape[0]
    assert layout["reference"].columns == ("z", "z_ddot", "theta", "theta_ddot", "phi", "phi_ddot")
    assert layout["state"].units[:2] == ("m", "m/s")
    assert layout.scales().shape == (232,)
    assert "sensors" not in layout
    with pytest.raises(KeyError, match="state"):
        layout["nonsense"]


def test_scaled_observation_divides_by_nominal_scales(rng):
    plain = FullCarEnv(scenario="single-side/sine", duration=0.5)
    scaled = FullCarEnv(scenario="single-side/sine", duration=0.5, scaled=True)
    o1, o2 = plain.reset(seed=2)[0], scaled.reset(seed=2)[0]
    for _ in range(15):
        a = random_actions(rng, (4,))
        o1, r1, *_ = plain.step(a)
        o2, r2, *_ = scaled.step(a)
        assert r1 == r2
    assert scaled.obs_layout.scaled and not plain.obs_layout.scaled
    np.testing.assert_allclose(scaled.obs_layout.unscale(o2), o1, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(o2, o1 / plain.obs_layout.scales(), rtol=1e-6, atol=1e-12)


def test_sensor_mode_holds_what_the_car_measures(rng):
    full = FullCarEnv(scenario="iso-c/sine", duration=0.5)
    sensor = FullCarEnv(scenario="iso-c/sine", duration=0.5, obs_mode="sensor")
    assert list(sensor.obs_layout.blocks) == ["sensors", "reference"]
    assert sensor.obs_layout.mode == "sensor"
    assert sensor.observation_space.shape == (17 + 6 * 21,)
    full.reset(seed=4)
    sensor.reset(seed=4)
    for _ in range(10):
        a = random_actions(rng, (4,))
        of, *_ = full.step(a)
        os_, _, _, _, info = sensor.step(a)
    x = sensor.state
    np.testing.assert_array_equal(x, full.state)
    sensors = sensor.obs_layout["sensors"].take(os_).ravel()
    cols = sensor.obs_layout["sensors"].columns
    by_name = dict(zip(cols, sensors, strict=True))
    expected = {
        "z": x[0],
        "theta": x[2],
        "phi": x[4],
        "z_dot": x[1],
        "theta_dot": x[3],
        "phi_dot": x[5],
        "z_ddot": info["y"][1],
        "theta_ddot": info["y"][3],
        "phi_ddot": info["y"][5],
    }
    expected.update({f"u_act{i + 1}": x[14 + i] for i in range(4)})
    expected.update({f"u_act{i + 1}_dot": x[18 + i] for i in range(4)})
    assert set(by_name) == set(expected)
    for name, value in expected.items():
        assert by_name[name] == np.float32(value), name
    np.testing.assert_array_equal(
        sensor.obs_layout["reference"].take(os_), full.obs_layout["reference"].take(of)
    )


def test_preview_steps_option():
    env = FullCarEnv(scenario="iso-c/zero", duration=0.5, preview_steps=0)
    assert env.obs_layout["reference"].shape == (1, 6)
    assert env.obs_layout["road"].shape == (1, 4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (22 + 6 + 4,)
    # Without preview the observation is the first row of each block of the full one.
    full = FullCarEnv(scenario="iso-c/zero", duration=0.5)
    full_obs, _ = full.reset(seed=0)
    action = np.array([0.3, -0.2, 0.1, 0.0], np.float32)
    for _ in range(3):
        lay = full.obs_layout
        first_rows = [
            full_obs[lay["state"].slice],
            lay["reference"].take(full_obs)[0],
            lay["road"].take(full_obs)[0],
        ]
        np.testing.assert_array_equal(obs, np.concatenate(first_rows))
        obs, *_ = env.step(action)
        full_obs, *_ = full.step(action)


def test_warning_filter_rejects_unexpected_warnings():
    # The checker tests rely on this helper failing on anything but the unbounded-Box notes.
    import warnings

    with pytest.raises(AssertionError, match="unexpected warnings"):
        with only_acceptable_warnings():
            warnings.warn("something else is wrong", UserWarning, stacklevel=1)
    with only_acceptable_warnings():
        warnings.warn("A Box observation space maximum value is infinity.", UserWarning, stacklevel=1)


def test_rgb_array_render_shows_the_attitude():
    env = taps_gym.FullCarEnv("single-side/zero", render_mode="rgb_array")
    env.reset(seed=0)
    flat = env.render()
    assert flat.shape == (160, 320, 3) and flat.dtype == np.uint8
    for _ in range(40):
        env.step(np.zeros(4, dtype=np.float32))
    tilted = env.render()
    assert not np.array_equal(flat, tilted)
    assert taps_gym.FullCarEnv("flat/zero").render() is None
    with pytest.raises(taps_gym.ConfigError, match="rgb_array"):
        taps_gym.FullCarEnv("flat/zero", render_mode="human")
