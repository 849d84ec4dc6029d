"""The native vector env: equality with single envs, NEXT_STEP autoreset, determinism (docs/design.md §6)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import ENV_ID, random_actions
from gymnasium.vector import AutoresetMode
from taps_gym import FullCarEnv, FullCarVectorEnv

N_CARS = 5
SCENARIO = "iso-c/sine"
DURATION = 0.3  # 30 steps
STEPS = 80


def make_vec(**kwargs):
    return gym.make_vec(
        ENV_ID,
        num_envs=kwargs.pop("num_envs", N_CARS),
        vectorization_mode="vector_entry_point",
        **kwargs,
    )


def test_make_vec_builds_the_native_vector_env():
    venv = make_vec(scenario=SCENARIO, duration=DURATION)
    assert isinstance(venv, FullCarVectorEnv)
    assert venv.num_envs == N_CARS
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.observation_space.shape == (N_CARS, 232)
    assert venv.action_space.shape == (N_CARS, 4)
    assert venv.single_observation_space.shape == (232,)
    assert venv.spec is not None and venv.spec.id == ENV_ID
    obs, info = venv.reset(seed=0)
    assert obs.shape == (N_CARS, 232) and obs.dtype == np.float32
    assert isinstance(info, dict)


def test_vector_env_equals_single_envs_step_for_step():
    venv = make_vec(scenario=SCENARIO, duration=DURATION)
    singles = [FullCarEnv(scenario=SCENARIO, duration=DURATION) for _ in range(N_CARS)]
    vobs, _ = venv.reset(seed=10)
    sobs = np.stack([env.reset(seed=10 + i)[0] for i, env in enumerate(singles)])
    assert np.array_equal(vobs, sobs)
    # Each car has its own road: the seeds differ, so must the observations.
    assert not np.array_equal(vobs[0], vobs[1])

    gen = np.random.default_rng(1234)
    needs_reset = np.zeros(N_CARS, dtype=bool)
    truncations = np.zeros(N_CARS, dtype=int)
    autoresets = np.zeros(N_CARS, dtype=int)
    for t in range(STEPS):
        actions = random_actions(gen, (N_CARS, 4))
        vobs, vrew, vterm, vtrunc, _ = venv.step(actions)
        assert not vterm.any()
        for i, env in enumerate(singles):
            if needs_reset[i]:
                # NEXT_STEP: this vector step is the reset step; its action is ignored.
                obs, _ = env.reset()  # the next seed of the car's own stream
                rew, trunc = 0.0, False
                needs_reset[i] = False
                autoresets[i] += 1
            else:
                obs, rew, _, trunc, _ = env.step(actions[i])
                needs_reset[i] = trunc
                truncations[i] += trunc
            assert np.array_equal(vobs[i], obs), f"obs of car {i} at step {t}"
            assert np.array_equal(np.float64(vrew[i]), np.float64(rew)), f"reward of car {i} at step {t}"
            assert vtrunc[i] == trunc, f"truncation of car {i} at step {t}"
    # 80 steps of 30-step episodes: two truncations and two autoresets per car.
    np.testing.assert_array_equal(truncations, 2)
    np.testing.assert_array_equal(autoresets, 2)


def test_next_step_reset_ignores_the_action_and_gives_reward_zero():
    venv = make_vec(num_envs=2, scenario="sine/zero", duration=0.05)
    first, _ = venv.reset(seed=0)
    for _ in range(5):
        _, _, _, trunc, _ = venv.step(np.zeros((2, 4), np.float32))
    assert trunc.all()
    obs, rew, term, trunc, info = venv.step(np.full((2, 4), 0.9, np.float32))
    np.testing.assert_array_equal(rew, 0.0)
    assert not trunc.any() and not term.any()
    np.testing.assert_array_equal(obs, first)  # the sine road is deterministic
    np.testing.assert_array_equal(info["step"], 0)
    np.testing.assert_array_equal(info["u"], 0.0)


def test_vector_info_counts_are_the_single_env_counts_per_car():
    """The batched counts (converted in one pass) are each car's own counts, as int64 arrays."""
    venv = make_vec(num_envs=4, scenario="iso-c/zero", duration=0.5)
    venv.reset(seed=3)
    # Car k clips k of its four actions; the step counter runs on.
    actions = np.array([[2.0 if j < k else 0.1 for j in range(4)] for k in range(4)], np.float32)
    for step in range(1, 4):
        _, _, _, _, info = venv.step(actions)
        np.testing.assert_array_equal(info["clipped"], [0, 1, 2, 3])
        np.testing.assert_array_equal(info["step"], step)
        for key in ("clipped", "saturated_travel", "saturated_speed", "step", "lift_off", "end_stop"):
            assert info[key].dtype == np.int64 and info[key].shape == (4,), key


def test_vector_rewards_masks_and_counts_are_each_cars_own_and_fresh_every_step(rng):
    """The reward, termination masks and counts the kernel writes beside the stats rows equal
    the single env's, car by car, through an episode end and the NEXT_STEP reset after it; with
    copy=False too, the rewards and masks of one step are not overwritten by the next (the
    info's counts are reused buffers there, as its floats are)."""
    n = 3
    venv = FullCarVectorEnv(num_envs=n, scenario="iso-c/zero", duration=0.05, copy=False)
    venv.reset(seed=[11, 12, 13])
    singles = [FullCarEnv(scenario="iso-c/zero", duration=0.05) for _ in range(n)]
    for i, env in enumerate(singles):
        env.reset(seed=11 + i)
    kept = []
    for k in range(6):
        actions = random_actions(rng, (n, 4)) * 1.5
        _, rew, term, trunc, info = venv.step(actions)
        kept.append((rew, trunc, rew.copy(), trunc.copy(), info["clipped"].copy()))
        assert rew.dtype == np.float64 and term.dtype == trunc.dtype == np.bool_
        if k == 5:
            # The step after the end: every car resets and reports zeros.
            np.testing.assert_array_equal(rew, 0.0)
            np.testing.assert_array_equal(info["step"], 0)
            np.testing.assert_array_equal(term | trunc, False)
            break
        for i, env in enumerate(singles):
            _, r, te, tr, inf = env.step(actions[i])
            assert rew[i] == r and term[i] == te and trunc[i] == tr, (k, i)
            for key in ("clipped", "saturated_travel", "saturated_speed", "step"):
                assert info[key][i] == inf[key], (k, i, key)
    assert any(t.any() for _, t, *_ in kept), "the episode ends at step 5"
    assert sum(int(c.sum()) for *_, c in kept) > 0, "demands beyond 1 are clipped"
    for rew, trunc, rew0, trunc0, _ in kept:
        np.testing.assert_array_equal(rew, rew0)
        np.testing.assert_array_equal(trunc, trunc0)


def test_vector_info_has_batched_arrays_and_masks(rng):
    venv = make_vec(num_envs=3, scenario="iso-c/zero", duration=0.5)
    venv.reset(seed=1)
    _, rew, _, _, info = venv.step(random_actions(rng, (3, 4)))
    assert info["y"].shape == (3, 6)
    assert info["road"].shape == (3, 4)
    assert info["cost_tracking"].shape == (3,)
    np.testing.assert_allclose(rew, -(info["cost_tracking"] + info["cost_control"]), rtol=1e-12)
    for key in ("y", "u", "road", "reference", "clipped"):
        np.testing.assert_array_equal(info[f"_{key}"], True)


def test_list_seeds_and_reset_mask():
    venv = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.5)
    obs, _ = venv.reset(seed=[7, 8, 9])
    obs_int, _ = venv.reset(seed=7)
    np.testing.assert_array_equal(obs, obs_int)  # an int seeds car i with seed + i
    single = FullCarEnv(scenario="iso-c/zero", duration=0.5)
    np.testing.assert_array_equal(obs[2], single.reset(seed=9)[0])
    for _ in range(3):
        moved, *_ = venv.step(np.full((3, 4), 0.5, np.float32))
    again, _ = venv.reset(seed=[None, 8, None], options={"reset_mask": [False, True, False]})
    np.testing.assert_array_equal(again[0], moved[0])
    np.testing.assert_array_equal(again[2], moved[2])
    np.testing.assert_array_equal(again[1], obs[1])


def test_observations_and_infos_are_fresh_arrays(rng):
    venv = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.5)
    obs0, _ = venv.reset(seed=0)
    kept0 = obs0.copy()
    obs1, rew1, _, _, info1 = venv.step(random_actions(rng, (3, 4)))
    kept1, rew_kept, y_kept = obs1.copy(), rew1.copy(), info1["y"].copy()
    for _ in range(3):
        venv.step(random_actions(rng, (3, 4)))
    np.testing.assert_array_equal(obs0, kept0)
    np.testing.assert_array_equal(obs1, kept1)
    np.testing.assert_array_equal(rew1, rew_kept)
    np.testing.assert_array_equal(info1["y"], y_kept)


def test_single_env_returns_copies(rng):
    env = FullCarEnv(scenario="iso-c/zero", duration=0.5)
    obs0, _ = env.reset(seed=0)
    kept = obs0.copy()
    obs1, _, _, _, info = env.step(random_actions(rng, (4,)))
    y = info["y"].copy()
    env.step(random_actions(rng, (4,)))
    np.testing.assert_array_equal(obs0, kept)
    np.testing.assert_array_equal(info["y"], y)
    assert not np.array_equal(obs0, obs1)


# --------------------------------------------------------------------------- determinism

DET_SCENARIO = "iso-c/zero"
DET_STEPS = 200
DET_SEED = 123


def det_actions(steps: int, n: int) -> np.ndarray:
    """The same actions for car i whatever the batch size: one (n_max, 4) draw per step."""
    gen = np.random.default_rng(99)
    return gen.uniform(-1, 1, size=(steps, n, 4)).astype(np.float32)


@pytest.fixture(scope="module")
def det_action_table() -> np.ndarray:
    return det_actions(DET_STEPS, 1024)


def trace(n: int, actions: np.ndarray, duration: float | None, threads: int | None = None, keep: int = 7):
    """Observations (steps + 1, keep, dim) and rewards (steps, keep) of cars 0..keep-1."""
    kwargs = {} if duration is None else {"duration": duration}
    env = FullCarVectorEnv(num_envs=n, scenario=DET_SCENARIO, threads=threads, **kwargs)
    obs, _ = env.reset(seed=DET_SEED)
    keep = min(keep, n)
    all_obs, all_rew = [obs[:keep].copy()], []
    for a in actions:
        obs, rew, _, _, _ = env.step(a[:n])
        all_obs.append(obs[:keep].copy())
        all_rew.append(rew[:keep].copy())
    return np.stack(all_obs), np.stack(all_rew)


# duration None: one 15 s episode; 1.0: the 200 steps cross an autoreset at step 100.
@pytest.mark.parametrize("duration", [None, 1.0], ids=["one-episode", "with-autoreset"])
def test_same_seed_same_results_for_any_batch_size(duration, det_action_table):
    o1, r1 = trace(1, det_action_table, duration)
    o7, r7 = trace(7, det_action_table, duration)
    o1024, r1024 = trace(1024, det_action_table, duration)
    o263, r263 = trace(263, det_action_table, duration)  # threaded, with a partly filled last block
    assert np.array_equal(o1[:, 0], o7[:, 0]) and np.array_equal(r1[:, 0], r7[:, 0])
    assert np.array_equal(o1[:, 0], o1024[:, 0]) and np.array_equal(r1[:, 0], r1024[:, 0])
    assert np.array_equal(o7, o1024), "cars 0..6 differ between N = 7 and N = 1024"
    assert np.array_equal(r7, r1024), "rewards of cars 0..6 differ between N = 7 and N = 1024"
    assert np.array_equal(o7, o263) and np.array_equal(r7, r263), "cars 0..6 differ between N = 7 and N = 263"
    assert np.isfinite(o1024).all()
    # Not vacuous: the cars have different roads and the state moves.
    assert not np.array_equal(o7[:, 0], o7[:, 1])
    assert np.abs(o1[-1, 0, :22] - o1[0, 0, :22]).max() > 1e-4


@pytest.mark.parametrize("duration", [None, 1.0], ids=["one-episode", "with-autoreset"])
def test_same_seed_same_results_for_any_thread_count(duration, det_action_table):
    n = 1024  # above PARALLEL_THRESHOLD = 256: the threaded path is used
    kwargs = {} if duration is None else {"duration": duration}
    envs = {t: FullCarVectorEnv(num_envs=n, scenario=DET_SCENARIO, threads=t, **kwargs) for t in (1, 2, None)}
    first = {t: e.reset(seed=DET_SEED)[0] for t, e in envs.items()}
    assert np.array_equal(first[1], first[2]) and np.array_equal(first[1], first[None])
    for k, a in enumerate(det_action_table):
        out = {t: e.step(a) for t, e in envs.items()}
        o1, r1 = out[1][0], out[1][1]
        for t in (2, None):
            assert np.array_equal(o1, out[t][0]), f"obs differ at step {k} with threads={t}"
            assert np.array_equal(r1, out[t][1]), f"rewards differ at step {k} with threads={t}"
            assert np.array_equal(out[1][3], out[t][3])


def test_copy_false_reuses_buffers_and_gives_the_same_results():
    fresh = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.3)
    reused = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.3, copy=False)
    fresh.reset(seed=1)
    reused.reset(seed=1)
    actions = np.full((3, 4), 0.2, dtype=np.float32)
    first = None
    for _ in range(40):
        a = fresh.step(actions)
        b = reused.step(actions)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
        # The info of the reused buffers (views made once) holds the same values, key by key.
        assert a[4].keys() == b[4].keys()
        for key in a[4]:
            np.testing.assert_array_equal(a[4][key], b[4][key], err_msg=key)
        first = b[0] if first is None else first
    assert first is b[0]  # the same buffer, overwritten in place
    after = reused.step(actions)
    assert b[4] is not after[4]  # a fresh dict every step, also with copy=False
    # The info's arrays are the reused buffers' (floats and counts alike), the masks read-only.
    for key in ("y", "cost_tracking", "step", "clipped"):
        assert b[4][key] is after[4][key], key
    # ... which now hold this step's values.
    np.testing.assert_array_equal(b[4]["step"], fresh.step(actions)[4]["step"])
    assert not after[4]["_step"].flags.writeable
    # Rewards and masks are fresh arrays (callers keep them), as in SyncVectorEnv.
    assert b[1] is not after[1] and b[2] is not after[2] and b[3] is not after[3]


@pytest.mark.parametrize("layout", ["transposed", "every_other_row", "fortran"])
def test_strided_actions_step_like_their_contiguous_copy(layout):
    """The kernel reads a non-contiguous batch in row-major order (the env passes it as it is):
    a transposed view, a row-strided view and a Fortran-order array step exactly like their
    contiguous copies, in float32 and float64."""
    gen = np.random.default_rng(3)
    for dtype in (np.float32, np.float64):
        a = gen.uniform(-1.5, 1.5, size=(3, 4)).astype(dtype)
        strided = {
            "transposed": np.ascontiguousarray(a.T).T,
            "every_other_row": np.repeat(a, 2, axis=0)[::2],
            "fortran": np.asfortranarray(a),
        }[layout]
        assert not strided.flags.c_contiguous and np.array_equal(strided, a)
        envs = [FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.3) for _ in range(2)]
        for env in envs:
            env.reset(seed=4)
        for _ in range(3):
            got, want = envs[0].step(strided), envs[1].step(a)
            for g, w in zip(got[:4], want[:4], strict=True):
                np.testing.assert_array_equal(g, w)
            np.testing.assert_array_equal(got[4]["clipped"], np.sum(np.abs(a) > 1.0, axis=1))
