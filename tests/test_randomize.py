"""Per-car randomization from Python: seeded, and each car equals a single env with its drawn parameters."""

from __future__ import annotations

import numpy as np
import pytest
import taps_gym
from taps_gym.errors import ConfigError, UnknownNameError
from taps_gym.vector import FullCarVectorEnv

RANDOMIZE = {"m_b": ("uniform", 130.0, 190.0), "k_s": ("scale", 0.8, 1.2), "c_s": ("scale", 0.7, 1.3)}


def test_vector_cars_equal_single_envs_with_their_parameters():
    venv = FullCarVectorEnv(num_envs=4, scenario="single-side/zero", duration=0.5, randomize=RANDOMIZE)
    obs, _ = venv.reset(seed=21)
    params = [venv._sim.car_params(i) for i in range(4)]
    assert len({p["m_b"] for p in params}) == 4
    singles = []
    for i, p in enumerate(params):
        env = taps_gym.FullCarEnv(
            "single-side/zero", duration=0.5, params={k: p[k] for k in ("m_b", "k_s", "c_s")}
        )
        o, _ = env.reset(seed=21 + i)
        np.testing.assert_array_equal(o, obs[i])
        singles.append(env)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-1, 1, (4, 4)).astype(np.float32)
        obs, rew, *_ = venv.step(a)
        for i, env in enumerate(singles):
            o, r, *_ = env.step(a[i])
            np.testing.assert_array_equal(o, obs[i])
            assert r == rew[i]


def test_randomization_is_seeded():
    a = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.2, randomize=RANDOMIZE)
    b = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.2, randomize=RANDOMIZE)
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    np.testing.assert_array_equal(oa, ob)
    assert [a._sim.car_params(i) for i in range(3)] == [b._sim.car_params(i) for i in range(3)]
    b.reset(seed=6)
    assert a._sim.car_params(0) != b._sim.car_params(0)


def test_bad_randomization_is_named():
    with pytest.raises(UnknownNameError, match="m_b"):
        FullCarVectorEnv(num_envs=1, randomize={"mass": ("uniform", 1.0, 2.0)})
    with pytest.raises(ConfigError, match=r"randomize\.m_b"):
        FullCarVectorEnv(num_envs=1, randomize={"m_b": ("uniform", 200.0, 100.0)})
    with pytest.raises(ConfigError, match=r"randomize\.m_b"):
        FullCarVectorEnv(num_envs=1, randomize={"m_b": ("uniform", -1.0, 100.0)})
    with pytest.raises(UnknownNameError, match="uniform, scale"):
        FullCarVectorEnv(num_envs=1, randomize={"m_b": ("gauss", 1.0, 2.0)})
    with pytest.raises(ConfigError):
        FullCarVectorEnv(num_envs=1, randomize={"m_b": 3.0})
