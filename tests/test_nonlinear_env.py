"""The nonlinear plant behind the same env interface."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import taps_gym
from gymnasium.utils.env_checker import check_env
from taps_gym.config import STATE, STATE_NAMES
from taps_gym.errors import ConfigError, UnknownNameError


def test_nonlinear_env_passes_the_checker_and_reports_its_signals():
    env = gym.make("taps_gym/FullCar-v0", scenario="single-side/zero", plant="nonlinear", duration=0.5)
    check_env(env.unwrapped, skip_render_check=True)
    car = env.unwrapped
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        obs, r, _, _, info = env.step(np.zeros(4, dtype=np.float32))
        # The reward is the stage cost recomputed from the reported signals (no control cost
        # for a zero action), and the observation starts with the plant's state.
        e = info["reference"] - info["y"]
        assert r == pytest.approx(-(e @ car.Q @ e), rel=1e-12)
        assert info["cost_control"] == 0.0
        np.testing.assert_array_equal(obs[: taps_gym.config.NX], car.state.astype(np.float32))
        np.testing.assert_array_equal(info["y"][[0, 2, 4]], car.state[[0, 2, 4]])  # z, θ, φ
    assert {"lateral_acc", "lift_off", "end_stop"} <= set(info)
    # A zero demand leaves the actuators at rest, exactly.
    np.testing.assert_array_equal(car.state[taps_gym.config.ACTUATOR], 0.0)
    np.testing.assert_array_equal(car.state[taps_gym.config.ACTUATOR_SPEED], 0.0)
    # The single-side road lifts the left wheels only (corners 1 and 3; after 0.3 s at 1 m/s
    # only the front has reached it) ...
    assert info["road"][0] > 0
    np.testing.assert_array_equal(info["road"][[1, 3]], 0.0)
    # ... so the left side goes up: φ > 0 and a_y > 0.
    assert car.state[4] > 0
    assert info["lateral_acc"] > 0


def test_the_nonlinear_plant_tends_to_the_linear_one_for_small_motions():
    # 5 mm bumps: small angles, the tyres stay loaded, no end stop, no actuator motion,
    # so the large-angle model must reproduce the linear one (measured: 3e-5 relative).
    # A sign or lever-arm error in either model shows up here at the percent level.
    opts = {"preset": "vehicle", "duration": 1.0, "road_options": {"amplitude": 0.005}}
    lin = taps_gym.FullCarEnv("single-side/zero", **opts)
    nl = taps_gym.FullCarEnv("single-side/zero", plant="nonlinear", **opts)
    lin.reset(seed=0)
    nl.reset(seed=0)
    zero = np.zeros(4, dtype=np.float32)
    y_lin, y_nl = [], []
    for _ in range(100):
        y_lin.append(lin.step(zero)[4]["y"])
        info = nl.step(zero)[4]
        y_nl.append(info["y"])
        assert info["lift_off"] == 0 and info["end_stop"] == 0
    y_lin, y_nl = np.array(y_lin), np.array(y_nl)
    scale = np.abs(y_lin).max(axis=0)
    assert (scale > 0).all()
    np.testing.assert_array_less(np.abs(y_nl - y_lin).max(axis=0), 1e-3 * scale)


def test_symmetric_road_has_no_lateral_acceleration():
    env = taps_gym.FullCarEnv("sine/zero", plant="nonlinear", duration=2.0)
    env.reset(seed=0)
    acc = [env.step(np.zeros(4, dtype=np.float32))[4]["lateral_acc"] for _ in range(150)]
    assert np.max(np.abs(acc)) == 0.0


def test_small_amplitude_matches_the_linear_plant():
    opts = {"scenario": "single-side/zero", "road_options": {"amplitude": 0.001}, "duration": 3.0}
    lin = taps_gym.FullCarEnv(**opts)
    nl = taps_gym.FullCarEnv(plant="nonlinear", **opts)
    lin.reset(seed=0)
    nl.reset(seed=0)
    peak = worst = 0.0
    for _ in range(300):
        lin.step(np.zeros(4, dtype=np.float32))
        nl.step(np.zeros(4, dtype=np.float32))
        peak = max(peak, np.abs(lin.state[[0, 2, 4]]).max())
        worst = max(worst, np.abs(lin.state[[0, 2, 4]] - nl.state[[0, 2, 4]]).max())
    assert peak > 1e-4 and worst <= 0.02 * peak


def test_big_bump_lifts_a_wheel_and_imu_noise_is_seeded():
    env = taps_gym.FullCarEnv(
        "bump/zero",
        plant="nonlinear",
        params={"speed": 3.0},
        road_options={"height": 0.15, "length": 0.3},
        duration=2.0,
    )
    env.reset(seed=0)
    lifted = sum(env.step(np.zeros(4, dtype=np.float32))[4]["lift_off"] for _ in range(150))
    assert lifted > 0
    noisy = {"imu_noise": [0.001, 0.01, 0.1]}
    a = taps_gym.FullCarEnv("flat/zero", plant="nonlinear", plant_options=noisy, obs_mode="sensor")
    b = taps_gym.FullCarEnv("flat/zero", plant="nonlinear", plant_options=noisy, obs_mode="sensor")
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    np.testing.assert_array_equal(oa, ob)
    assert np.abs(oa[:9]).max() > 0  # the IMU reads noise on flat ground


def test_bad_plant_options_are_named():
    with pytest.raises(UnknownNameError, match="linear, nonlinear"):
        taps_gym.FullCarEnv("flat/zero", plant="rigid")
    with pytest.raises(UnknownNameError, match="actuator_delay"):
        taps_gym.FullCarEnv("flat/zero", plant="nonlinear", plant_options={"delay": 0.1})
    with pytest.raises(ConfigError, match=r"0\.2"):
        taps_gym.FullCarEnv("flat/zero", plant="nonlinear", plant_options={"actuator_delay": 0.5})


# A narrow car (0.3 m track) commanded left up, right down: it rolls past the nonlinear
# plant's 45° validity envelope, which terminates the episode (docs/model.md).
_ROLL_OVER = {"plant": "nonlinear", "params": {"b_f": 0.3, "b_r": 0.3}, "duration": 4.0}
_ROLL = np.array([1.0, -1.0, 1.0, -1.0], dtype=np.float32)
_LIMIT = np.pi / 4
_PHI = STATE["phi"]


def test_rolling_past_the_envelope_terminates_the_single_env():
    env = taps_gym.FullCarEnv("flat/zero", **_ROLL_OVER)
    env.reset(seed=0)
    for k in range(400):
        obs, _, terminated, truncated, _ = env.step(_ROLL)
        assert np.isfinite(obs).all()
        assert terminated == (abs(env.state[_PHI]) > _LIMIT), k
        if terminated:
            break
    assert terminated and not truncated and k > 5
    assert env.state[_PHI] > _LIMIT  # left side up
    # The linear plant with the same command never terminates (it rolls as far as it likes).
    lin = taps_gym.FullCarEnv("flat/zero", params={"b_f": 0.3, "b_r": 0.3}, duration=4.0)
    lin.reset(seed=0)
    assert not any(lin.step(_ROLL)[2] for _ in range(400))
    assert abs(lin.state[_PHI]) > _LIMIT


def test_the_vector_env_and_the_sb3_adapter_see_the_termination():
    from taps_gym.vector import FullCarVectorEnv

    venv = FullCarVectorEnv(num_envs=2, scenario="flat/zero", **_ROLL_OVER)
    venv.reset(seed=0)
    acts = np.stack([_ROLL, np.zeros(4, dtype=np.float32)])
    for _ in range(400):
        _, _, terminated, truncated, _ = venv.step(acts)
        if terminated.any():
            break
    assert terminated.tolist() == [True, False] and not truncated.any()
    # NEXT_STEP: the following step resets car 0 (reward 0, state at rest).
    obs, rewards, terminated, truncated, _ = venv.step(acts)
    assert not terminated.any() and rewards[0] == 0.0
    assert np.all(venv.state(0) == 0.0)

    pytest.importorskip("stable_baselines3")
    from taps_gym.sb3 import TapsVecEnv

    sb3 = TapsVecEnv(num_envs=2, scenario="flat/zero", **_ROLL_OVER)
    sb3.reset()
    for _ in range(400):
        sb3.step_async(acts)
        obs, _, dones, infos = sb3.step_wait()
        if dones.any():
            break
    assert dones.tolist() == [True, False]
    assert infos[0]["TimeLimit.truncated"] is False
    assert infos[0]["terminal_observation"][_PHI] > _LIMIT  # the rolled-over state
    assert np.all(obs[0, : len(STATE_NAMES)] == 0.0)  # the same-step reset


def test_the_nonlinear_plant_reports_speed_saturation():
    # Full-travel reversals every 0.2 s need 2.5 m/s; the vehicle preset's servo does 0.3 m/s.
    # Before the plant trait the nonlinear batch never reported it (always 0).
    env = taps_gym.FullCarEnv("flat/zero", plant="nonlinear", preset="vehicle", duration=2.0)
    env.reset(seed=0)
    counts = []
    for k in range(200):
        a = np.full(4, 1.0 if (k // 20) % 2 == 0 else -1.0, dtype=np.float32)
        info = env.step(a)[4]
        counts.append(info["saturated_speed"])
        assert info["saturated_travel"] == 0  # the speed limit keeps it off its end stops
        assert abs(env.state[STATE["actuator_speed"]]).max() <= 0.3 + 1e-12
    assert 0 <= min(counts) and max(counts) == 4 and sum(counts) > 100


def test_a_rollout_and_the_leaderboard_record_the_termination():
    """rollout() marks the step at which each car left its envelope, stops once every car is done,
    and the leaderboard row counts the terminated seeds (their J runs on into the next episode)."""
    from taps_gym.leaderboard import evaluate
    from taps_gym.registry import resolve_agent
    from taps_gym.rollout import rollout
    from taps_gym.scenarios import ScenarioSpec

    class _Roll:
        def predict(self, obs, deterministic=True):
            return np.tile(_ROLL, (len(obs), 1)), None

    spec = ScenarioSpec(
        "flat/zero", duration=4.0, fit_window=(0.0, 4.0), plant="nonlinear", params={"b_f": 0.3, "b_r": 0.3}
    )
    traj = rollout(spec, _Roll(), [0, 1])
    k = int(traj.terminated_step[0])
    assert 5 < k < 399 and (traj.terminated_step == k).all()  # a deterministic road: both at once
    assert traj.y.shape[0] == k + 1  # it stopped at the termination
    assert abs(traj.y[k, 0, 4]) > _LIMIT >= np.abs(traj.y[:k, 0, 4]).max()
    passive = rollout(spec, None, [0])
    assert (passive.terminated_step == -1).all() and passive.y.shape[0] == 400
    row, _ = evaluate(spec, resolve_agent("passive"), [0, 1])
    assert row.metrics["terminated"] == 0
