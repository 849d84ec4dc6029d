"""The SB3 VecEnv adapter: same-step reset, terminal observations, seeding and a short PPO run (docs/design.md §6)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import random_actions
from taps_gym import FullCarEnv, FullCarVectorEnv
from taps_gym.sb3 import TapsVecEnv

N = 4
SCENARIO = "sine/zero"
DURATION = 0.2  # 20 steps

pytestmark = pytest.mark.filterwarnings("ignore:The `render_mode` attribute is not defined:UserWarning")


@pytest.fixture
def venv() -> TapsVecEnv:
    return TapsVecEnv(num_envs=N, scenario=SCENARIO, duration=DURATION)


def test_spaces_and_attributes(venv):
    assert venv.num_envs == N
    assert venv.observation_space.shape == (232,)
    assert venv.action_space.shape == (4,)
    assert venv.max_episode_steps == 20
    assert venv.get_attr("scenario") == [SCENARIO] * N
    assert venv.env_is_wrapped(object) == [False] * N
    obs = venv.reset()
    assert obs.shape == (N, 232) and obs.dtype == np.float32


def test_same_step_reset_and_terminal_observation(venv, rng):
    venv.seed(0)
    obs = venv.reset()
    singles = [FullCarEnv(scenario=SCENARIO, duration=DURATION) for _ in range(N)]
    single_obs = np.stack([env.reset(seed=i)[0] for i, env in enumerate(singles)])
    np.testing.assert_array_equal(obs, single_obs)

    for k in range(1, 21):
        actions = random_actions(rng, (N, 4))
        obs, rewards, dones, infos = venv.step(actions)
        assert len(infos) == N and rewards.shape == (N,) and dones.shape == (N,)
        last = [env.step(actions[i]) for i, env in enumerate(singles)]
        np.testing.assert_allclose(rewards, [r[1] for r in last], rtol=1e-6)
        if k < 20:
            assert not dones.any(), k
            np.testing.assert_array_equal(obs, np.stack([r[0] for r in last]))
            for info in infos:
                assert "terminal_observation" not in info
                assert "TimeLimit.truncated" not in info
    # Step 20 ends the episode: dones, the last observation kept, the reset observation returned.
    assert dones.all()
    assert all(r[3] for r in last)  # the single envs truncated on the same step
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        np.testing.assert_array_equal(info["terminal_observation"], last[i][0])
    reset_obs = np.stack([env.reset()[0] for env in singles])  # the next seed of each car's stream
    np.testing.assert_array_equal(obs, reset_obs)
    assert not np.array_equal(obs, np.stack([r[0] for r in last]))

    # On the next step the episode-end keys are gone again.
    obs, _, dones, infos = venv.step(np.zeros((N, 4), np.float32))
    assert not dones.any()
    for info in infos:
        assert "terminal_observation" not in info
        assert "TimeLimit.truncated" not in info
    np.testing.assert_array_equal(obs, np.stack([env.step(np.zeros(4, np.float32))[0] for env in singles]))


def test_terminal_observation_is_not_overwritten_by_later_steps(venv):
    venv.reset()
    for _ in range(20):
        _, _, _, infos = venv.step(np.full((N, 4), 0.2, np.float32))
    kept = [info["terminal_observation"].copy() for info in infos]
    terminal = [info["terminal_observation"] for info in infos]
    for _ in range(3):
        venv.step(np.full((N, 4), -0.4, np.float32))
    for a, b in zip(kept, terminal, strict=True):
        np.testing.assert_array_equal(a, b)


def test_seed_then_reset_is_reproducible():
    venv = TapsVecEnv(num_envs=N, scenario="iso-c/zero", duration=DURATION)
    venv.seed(3)
    first = venv.reset()
    venv.seed(3)
    second = venv.reset()
    np.testing.assert_array_equal(first, second)
    # seed(3) seeds car i with 3 + i, as FullCarEnv.reset(seed=3 + i) does.
    singles = np.stack(
        [FullCarEnv(scenario="iso-c/zero", duration=DURATION).reset(seed=3 + i)[0] for i in range(N)]
    )
    np.testing.assert_array_equal(first, singles)
    venv.seed(4)
    other = venv.reset()
    assert not np.array_equal(first, other)
    # The seeds are used once: a plain reset afterwards draws new roads.
    assert not np.array_equal(venv.reset(), other)


def test_seeded_rollouts_are_reproducible(rng):
    actions = random_actions(rng, (25, N, 4))

    def rollout():
        venv = TapsVecEnv(num_envs=N, scenario="iso-c/sine", duration=DURATION)
        venv.seed(11)
        out = [venv.reset()]
        for a in actions:
            obs, rew, _, _ = venv.step(a)
            out.append(obs.copy())
            out.append(np.repeat(rew[:, None], 232, axis=1))
        return np.stack(out)

    np.testing.assert_array_equal(rollout(), rollout())


def test_construction_emits_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        TapsVecEnv(num_envs=2, scenario=SCENARIO, duration=DURATION)


def test_ppo_learns_through_the_adapter():
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a tiny MLP: threads only add overhead on a shared machine
    try:
        venv = VecMonitor(TapsVecEnv(num_envs=N, scenario=SCENARIO, duration=DURATION))
        model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, device="cpu", seed=0, verbose=0)
        model.learn(total_timesteps=2048)
    finally:
        torch.set_num_threads(threads)
    assert model.num_timesteps >= 2048
    # VecMonitor saw the 20-step episodes end through the adapter's dones.
    assert len(model.ep_info_buffer) > 0
    assert all(ep["l"] == 20 for ep in model.ep_info_buffer)
    # The trained policy driven through the adapter sees exactly what FullCarVectorEnv gives
    # for the same seeds and actions, step by step, across the episode end: the adapter's
    # same-step reset keeps the last observation in terminal_observation and returns the
    # observation that Gymnasium's NEXT_STEP autoreset gives one step later.
    adapter = TapsVecEnv(num_envs=N, scenario=SCENARIO, duration=DURATION)
    assert adapter.action_space == FullCarEnv(scenario=SCENARIO).action_space
    vec = FullCarVectorEnv(num_envs=N, scenario=SCENARIO, duration=DURATION)
    adapter.seed(5)
    obs = adapter.reset()
    vobs, _ = vec.reset(seed=5)  # car i gets 5 + i on both
    np.testing.assert_array_equal(obs, vobs)
    moved = 0.0
    for k in range(1, 26):
        actions, _ = model.predict(obs, deterministic=True)
        assert np.all(np.abs(actions) <= 1.0)  # clipped to the adapter's action space
        moved = max(moved, float(np.abs(actions).max()))
        obs, rewards, dones, infos = adapter.step(actions)
        vobs, vrewards, terminated, truncated, _ = vec.step(actions)
        np.testing.assert_allclose(rewards, vrewards, rtol=1e-6, err_msg=f"step {k}")
        assert not terminated.any()
        np.testing.assert_array_equal(dones, truncated)
        assert dones.all() == (k == 20) and dones.any() == (k == 20), k
        if k == 20:
            for i, info in enumerate(infos):
                np.testing.assert_array_equal(info["terminal_observation"], vobs[i])
            vobs, vrewards, *_ = vec.step(np.zeros((N, 4), np.float32))  # the reset step
            np.testing.assert_array_equal(vrewards, 0.0)
        np.testing.assert_array_equal(obs, vobs, err_msg=f"step {k}")
    assert moved > 0.0  # the policy acted
