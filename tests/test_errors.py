"""Bad inputs raise their named error; finite actions never break the plant (docs/design.md §2, §6)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import taps_gym
from conftest import write_profile
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from taps_gym import FullCarEnv, FullCarVectorEnv
from taps_gym.errors import (
    ActionError,
    AgentError,
    BusError,
    ConfigError,
    NumericalError,
    ObservationError,
    ProfileError,
    ResetNeeded,
    ShapeError,
    TapsError,
    UnknownNameError,
)
from taps_gym.sb3 import TapsVecEnv
from test_env import numpy_model, numpy_step

ALL_ERRORS = [
    ActionError,
    AgentError,
    BusError,
    ConfigError,
    NumericalError,
    ObservationError,
    ProfileError,
    ResetNeeded,
    ShapeError,
    UnknownNameError,
]
VALUE_ERRORS = [ConfigError, UnknownNameError, ProfileError, ShapeError, ActionError, ObservationError]


@pytest.mark.parametrize("cls", ALL_ERRORS, ids=lambda c: c.__name__)
def test_every_error_is_a_taps_error(cls):
    assert issubclass(cls, TapsError)
    assert getattr(taps_gym, cls.__name__) is cls


@pytest.mark.parametrize("cls", VALUE_ERRORS, ids=lambda c: c.__name__)
def test_bad_input_errors_are_value_errors(cls):
    assert issubclass(cls, ValueError)


def test_error_hierarchy():
    assert issubclass(UnknownNameError, ConfigError)
    assert issubclass(ProfileError, ConfigError)
    assert issubclass(ResetNeeded, RuntimeError)
    assert issubclass(NumericalError, ArithmeticError)
    assert issubclass(BusError, OSError) and not issubclass(BusError, ValueError)


# --------------------------------------------------------------------------- actions


def _running_env() -> FullCarEnv:
    env = FullCarEnv(scenario="sine/zero", duration=1.0)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([0.2, -0.1, 0.05, 0.3], np.float32))
    return env


@pytest.fixture
def running_env() -> FullCarEnv:
    return _running_env()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_non_finite_action_raises_and_changes_nothing(running_env, bad, dtype):
    env = running_env
    before = env.state.copy()
    action = np.array([0.1, bad, 0.0, 0.0], dtype=dtype)
    with pytest.raises(ActionError, match=r"non-finite") as info:
        env.step(action)
    assert "actuator 1" in str(info.value)
    np.testing.assert_array_equal(env.state, before)
    # The next valid step works and continues from the same state: it equals the step of a
    # twin env that never saw the bad action.
    obs, reward, _, _, step_info = env.step(np.zeros(4, np.float32))
    twin_obs, twin_reward, _, _, twin_info = _running_env().step(np.zeros(4, np.float32))
    np.testing.assert_array_equal(obs, twin_obs)
    assert reward == twin_reward
    assert step_info["step"] == twin_info["step"] == 6


@pytest.mark.parametrize(
    "shape", [(), (3,), (5,), (1, 4), (4, 1), (2, 2)], ids=lambda s: "x".join(map(str, s)) or "scalar"
)
def test_wrong_action_shape_raises(running_env, shape):
    before = running_env.state.copy()
    with pytest.raises(ActionError, match="shape"):
        running_env.step(np.zeros(shape, np.float32))
    np.testing.assert_array_equal(running_env.state, before)


def test_action_as_list_is_accepted(running_env):
    obs, reward, *_ = running_env.step([0.0, 0.1, 0.2, 0.3])
    # The same step as the float32 array of the same numbers.
    twin_obs, twin_reward, *_ = _running_env().step(np.array([0.0, 0.1, 0.2, 0.3], np.float32))
    np.testing.assert_array_equal(obs, twin_obs)
    assert reward == twin_reward


@pytest.mark.parametrize("shape", [(4, 3), (3, 4), (12,), (4,), (3, 4, 1)])
def test_vector_env_wrong_float64_batch_shape_raises(shape):
    venv = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.5)
    venv.reset(seed=0)
    before = [venv.state(i).copy() for i in range(3)]
    if shape == (3, 4):
        # The correct shape works; a non-finite entry in any car is rejected for all.
        bad = np.zeros(shape)
        bad[2, 3] = np.nan
        with pytest.raises(ActionError, match="car 2, actuator 3"):
            venv.step(bad)
    else:
        with pytest.raises(ActionError, match="shape"):
            venv.step(np.zeros(shape, dtype=np.float64))
    for i in range(3):
        np.testing.assert_array_equal(venv.state(i), before[i])
    # The rejected step left no trace: the next one equals a twin's first step.
    obs, reward, *_ = venv.step(np.zeros((3, 4), dtype=np.float64))
    twin = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.5)
    twin.reset(seed=0)
    twin_obs, twin_reward, *_ = twin.step(np.zeros((3, 4), dtype=np.float64))
    np.testing.assert_array_equal(obs, twin_obs)
    np.testing.assert_array_equal(reward, twin_reward)


@pytest.mark.parametrize("field", ["obs", "stats"])
def test_step_fields_buffers_of_the_wrong_shape_are_shape_errors_that_change_nothing(field):
    """``Sim.step_fields`` checks the buffers it writes before any car moves, naming the one
    that is off: a short one, and a transposed one of the right length."""
    venv = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.5)
    venv.reset(seed=0)
    before = [venv.state(i).copy() for i in range(3)]
    good = dict(zip(("obs", "stats"), venv._buffers, strict=True))
    rows, width = good[field].shape
    for bad, match in (
        (good[field][:2], field),
        (np.empty((width, rows), good[field].dtype), rf"`{field}` has shape \[{width}, 3\]"),
    ):
        with pytest.raises(ShapeError, match=match):
            venv._sim.step_fields(np.zeros((3, 4), np.float32), **{**good, field: bad})
    for i in range(3):
        np.testing.assert_array_equal(venv.state(i), before[i])


def test_vector_env_action_shape_error_names_both_shapes():
    """The kernel checks the batch's shape itself (the env no longer does): the message gives
    the shape it wants and the one it got, as the single env's does."""
    venv = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.5)
    venv.reset(seed=0)
    with pytest.raises(ActionError, match=r"^`action` has the wrong shape: expected \(3, 4\), got \(12,\)$"):
        venv.step(np.zeros(12, np.float32))
    with pytest.raises(ActionError, match=r"expected \(3, 4\), got \(4, 3\)$"):
        venv.step(np.zeros((4, 3)))
    with pytest.raises(ActionError, match=r"expected \(3, 4\), got \(\)$"):
        venv.step(np.float32(0.0))


@pytest.mark.parametrize("field", ["obs", "stats"])
def test_step_buffers_of_the_transposed_shape_are_shape_errors(field):
    """``obs`` and ``stats`` are one row per car: a transposed array has the right length and
    would be filled in the wrong order, so it is refused by its shape, before any car moves."""
    venv = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.5)
    venv.reset(seed=0)
    before = [venv.state(i).copy() for i in range(3)]
    buffers = {"obs": venv._buffers[0], "stats": venv._buffers[1], "done": np.zeros(3, np.uint8)}
    rows, width = buffers[field].shape
    buffers[field] = np.empty((width, rows), buffers[field].dtype)
    want = rf"`{field}` has shape \[{width}, 3\] \(allowed: \[3, {width}\], one row per car\)"
    with pytest.raises(ShapeError, match=want):
        venv._sim.step(np.zeros((3, 4), np.float32), *buffers.values())
    for i in range(3):
        np.testing.assert_array_equal(venv.state(i), before[i])
    dim = venv._sim.obs_dim
    with pytest.raises(ShapeError, match=rf"`obs` has shape \[{dim}, 3\]"):
        venv._sim.reset([0, 1, 2], np.empty((dim, 3), np.float32))
    # A wrong length is still the kernel's error, with the length it expects.
    with pytest.raises(ShapeError, match="obs"):
        venv._sim.reset([0, 1, 2], np.empty((2, dim), np.float32))


def test_agent_batches_of_the_wrong_shape_are_named_errors():
    """A batch call's observations are N × obs_dim and its actions N × 4: a transposed
    observation array (the right length) and mismatched action rows are refused, each naming
    its array, and the MPC does not replicate a solver per row of a malformed batch."""
    sim = taps_gym._core.Sim({"scenario": "iso-c/zero", "num_envs": 1})
    dim = sim.obs_dim
    lqr = taps_gym._core.LqrAgent(sim)
    mpc = taps_gym._core.MpcAgent(sim, horizon=5)
    for agent in (lqr, mpc):
        with pytest.raises(ObservationError, match=rf"`obs` has shape \[{dim}, 2\] \(allowed: \[N, {dim}\]"):
            agent.act(np.zeros((dim, 2), np.float32), np.zeros((dim, 4), np.float32))
        with pytest.raises(ShapeError, match=r"`actions` has shape \[4, 2\] \(allowed: \[2, 4\]"):
            agent.act(np.zeros((2, dim), np.float32), np.zeros((4, 2), np.float32))
        actions = np.full((2, 4), np.nan, np.float32)
        agent.act(np.zeros((2, dim), np.float32), actions)
        assert np.isfinite(actions).all()


def test_fortran_order_batches_are_refused_not_read_as_rows():
    """A Fortran-order N × k array has the right shape and is contiguous, but its memory holds
    the columns one after another: the bindings refuse it by name (read as rows, it would be
    scrambled), before any car moves or any action is written."""
    venv = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero", duration=0.5)
    venv.reset(seed=0)
    before = [venv.state(i).copy() for i in range(3)]
    obs, stats = venv._buffers
    actions = np.zeros((3, 4), np.float32)
    done = np.zeros(3, np.uint8)
    for name, args in {
        "obs": (np.asfortranarray(obs), stats, done),
        "stats": (obs, np.asfortranarray(stats), done),
    }.items():
        with pytest.raises(ShapeError, match=rf"`{name}` must be a C-contiguous array"):
            venv._sim.step(actions, *args)
    with pytest.raises(ShapeError, match=r"`stats` must be a C-contiguous array"):
        venv._sim.step_fields(actions, obs, np.asfortranarray(stats))
    for i in range(3):
        np.testing.assert_array_equal(venv.state(i), before[i])
    sim = taps_gym._core.Sim({"scenario": "iso-c/zero", "num_envs": 1})
    dim = sim.obs_dim
    lqr = taps_gym._core.LqrAgent(sim)
    with pytest.raises(ObservationError, match="C-contiguous"):
        lqr.act(np.asfortranarray(np.zeros((2, dim), np.float32)), np.zeros((2, 4), np.float32))
    out = np.full((2, 4), 7.0, np.float32, order="F")
    with pytest.raises(ShapeError, match="C-contiguous"):
        lqr.act(np.zeros((2, dim), np.float32), out)
    assert (out == 7.0).all()


@pytest.mark.filterwarnings("ignore:The `render_mode` attribute is not defined:UserWarning")
def test_sb3_adapter_wrong_shape_raises():
    venv = TapsVecEnv(num_envs=2, scenario="sine/zero", duration=0.2)
    venv.reset()
    with pytest.raises(ActionError, match="shape"):
        venv.step(np.zeros((3, 4), np.float32))


@pytest.mark.filterwarnings("ignore:The `render_mode` attribute is not defined:UserWarning")
@pytest.mark.parametrize(
    ("seed", "field"),
    [
        (-1, "seed"),
        (2.0, "seed"),
        ("7", "seed"),
        (True, "seed"),
        ([1, -2, 3], "seed[1]"),
        ([0, 1.5, 2], "seed[1]"),
    ],
)
def test_bad_seeds_are_config_errors_that_change_nothing(seed, field):
    venv = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero")
    venv.reset(seed=4)
    state = [venv.state(i) for i in range(3)]
    with pytest.raises(ConfigError, match=re.escape(f"`{field}`") + r".*allowed: an integer >= 0"):
        venv.reset(seed=seed)
    np.testing.assert_array_equal([venv.state(i) for i in range(3)], state)
    # The seeds the env draws next are the ones it would have drawn without the bad call.
    fresh = FullCarVectorEnv(num_envs=3, scenario="iso-c/zero")
    fresh.reset(seed=4)
    np.testing.assert_array_equal(venv.reset()[0], fresh.reset()[0])
    if not isinstance(seed, list):
        env = FullCarEnv(scenario="iso-c/zero")
        first, _ = env.reset(seed=4)
        with pytest.raises(ConfigError, match=re.escape("`seed`")):
            env.reset(seed=seed)
        ref = FullCarEnv(scenario="iso-c/zero")
        np.testing.assert_array_equal(first, ref.reset(seed=4)[0])
        action = np.full(4, 0.3, np.float32)
        np.testing.assert_array_equal(env.step(action)[0], ref.step(action)[0])


def test_step_before_reset_raises():
    with pytest.raises(ResetNeeded, match="reset"):
        FullCarEnv(scenario="sine/zero", duration=0.5).step(np.zeros(4, np.float32))
    with pytest.raises(ResetNeeded):
        FullCarVectorEnv(num_envs=2, scenario="sine/zero", duration=0.5).step(np.zeros((2, 4)))
    with pytest.raises(ResetNeeded):
        TapsVecEnv(num_envs=2, scenario="sine/zero", duration=0.5).step(np.zeros((2, 4), np.float32))


# --------------------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    ("kwargs", "field", "allowed"),
    [
        ({"params": {"m_b": 0}}, "m_b", "> 0"),
        ({"params": {"m_w": -10.0}}, "m_w", "> 0"),
        ({"params": {"k_s": -1}}, "k_s", "> 0"),
        ({"params": {"k_t": 0}}, "k_t", "> 0"),
        ({"params": {"i_p": 0}}, "i_p", "> 0"),
        ({"params": {"i_r": -1.0}}, "i_r", "> 0"),
        ({"params": {"c_s": -1.0}}, "c_s", ">= 0"),
        ({"params": {"m_b": float("nan")}}, "m_b", "finite"),
        ({"dt": 0}, "dt", "> 0"),
        ({"dt": -0.01}, "dt", "> 0"),
        ({"duration": 0}, "duration", "> 0"),
        ({"q": [1.0, 2.0]}, "q", "6"),
        ({"r": [0.0, 1.0, 1.0, 1.0]}, "r[0]", "> 0"),
        ({"preview_steps": -1}, "preview_steps", ">= 0"),
        ({"threads": 0}, "threads", ">= 1"),
    ],
)
def test_out_of_range_config_names_the_field_and_range(kwargs, field, allowed):
    with pytest.raises(ConfigError) as info:
        FullCarEnv(scenario="sine/zero", **kwargs)
    message = str(info.value)
    assert f"`{field}`" in message, message
    assert "allowed" in message and allowed in message, message
    assert isinstance(info.value, ValueError)


def test_dt_too_large_mentions_the_bound():
    with pytest.raises(ConfigError, match=r"`dt`") as info:
        FullCarEnv(scenario="sine/zero", dt=0.05)
    assert "0.025" in str(info.value)
    # The bound is 1/omega_c: exactly at it is allowed.
    FullCarEnv(scenario="sine/zero", dt=0.025, duration=0.5)


@pytest.mark.parametrize("kwargs", [{"params": {"m_b": 0}}, {"dt": 0.05}, {"dt": 0.0}])
def test_linear_system_validates_too(kwargs):
    with pytest.raises(ConfigError):
        taps_gym.linear_system(**kwargs)


@pytest.mark.parametrize("factory", ["vector", "sb3"])
def test_all_front_ends_validate_the_same(factory):
    make = {"vector": FullCarVectorEnv, "sb3": TapsVecEnv}[factory]
    with pytest.raises(ConfigError, match="`k_s`"):
        make(num_envs=2, scenario="sine/zero", params={"k_s": -1})
    with pytest.raises(UnknownNameError):
        make(num_envs=2, scenario="moon/zero")
    with pytest.raises(ConfigError, match="num_envs"):
        make(num_envs=0, scenario="sine/zero")


@pytest.mark.parametrize(
    ("scenario", "kind", "some_valid"),
    [
        ("moon/zero", "road", ["flat", "sine", "single-side", "iso-c", "profile"]),
        ("iso-z/zero", "road", ["iso-a", "iso-h"]),
        ("flat/wiggle", "reference", ["zero", "step", "sine", "custom"]),
        ("nonsense", "scenario", ["flat", "iso-c", "zero", "sine/zero"]),
    ],
)
def test_unknown_names_list_the_valid_ones(scenario, kind, some_valid):
    with pytest.raises(UnknownNameError) as info:
        FullCarEnv(scenario=scenario)
    message = str(info.value)
    assert kind in message
    bad = scenario.split("/")[0] if kind != "reference" else scenario.split("/")[1]
    assert bad in message
    for name in some_valid:
        assert name in message, (name, message)
    assert isinstance(info.value, ConfigError)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"params": {"mass": 1.0}}, "mass"),
        ({"road_hold": "cubic"}, "cubic"),
        ({"obs_mode": "pixels"}, "pixels"),
        ({"preset": "racecar"}, "racecar"),
    ],
)
def test_unknown_option_values(kwargs, name):
    with pytest.raises(UnknownNameError, match=name):
        FullCarEnv(scenario="sine/zero", **kwargs)


def test_unknown_road_option():
    with pytest.raises(UnknownNameError, match="frequency"):
        FullCarEnv(scenario="sine/zero", road_options={"frequency": 2.0})


@pytest.mark.parametrize(
    ("text", "line"),
    [
        ("x,left,right\n0,0,0\n1,0.1,0.1\n2,abc,0\n3,0,0\n", 4),
        ("x,left,right\n0,0,0\n1,0.1\n", 3),
        ("0,0,0\n1,0,0\n1,0.1,0.1\n", 3),  # x must increase strictly
        ("x,left,right\n0,0,0\n1,nan,0\n", 3),
    ],
    ids=["bad-number", "two-columns", "non-increasing", "non-finite"],
)
def test_malformed_profile_gives_the_line_number(tmp_path, text, line):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ProfileError) as info:
        FullCarEnv(scenario="profile/zero", road_options={"path": str(path)})
    message = str(info.value)
    assert re.search(rf"\bline {line}\b", message), message
    assert "bad.csv" in message
    assert isinstance(info.value, ConfigError) and isinstance(info.value, ValueError)


def test_profile_needs_a_path_and_a_readable_file(tmp_path):
    with pytest.raises(ConfigError, match="path"):
        FullCarEnv(scenario="profile/zero")
    with pytest.raises(ProfileError):
        FullCarEnv(scenario="profile/zero", road_options={"path": str(tmp_path / "missing.csv")})
    write_profile(tmp_path / "one.csv", np.array([[0.0, 0.0, 0.0]]))
    with pytest.raises(ProfileError, match="two rows"):
        FullCarEnv(scenario="profile/zero", road_options={"path": str(tmp_path / "one.csv")})


def test_render_mode_is_rejected():
    with pytest.raises(ConfigError, match="render_mode"):
        FullCarEnv(scenario="sine/zero", render_mode="human")


# --------------------------------------------------------------------------- property


@settings(max_examples=50, deadline=None, derandomize=True)
@given(
    actions=arrays(
        np.float64,
        st.tuples(st.integers(1, 12), st.just(4)),
        elements=st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False),
    ),
    scenario=st.sampled_from(["single-side/step", "iso-c/sine", "sine/zero"]),
    as_float32=st.booleans(),
)
def test_finite_actions_keep_the_observation_finite(actions, scenario, as_float32):
    if as_float32:
        actions = actions.astype(np.float32)
    env = FullCarEnv(scenario=scenario, duration=0.08)
    obs, _ = env.reset(seed=0)
    assert np.isfinite(obs).all()
    model = numpy_model(env.params, env.dt)
    x, road = env.state.copy(), np.zeros(4)  # every built-in road starts flat at rest
    for k, a in enumerate(actions):
        obs, reward, _, truncated, info = env.step(a)
        assert np.isfinite(obs).all(), k
        assert np.isfinite(reward), k
        # The applied demand is the clipped action times the travel limit, exactly.
        u = np.clip(a.astype(np.float64), -1.0, 1.0) * 0.25
        np.testing.assert_array_equal(info["u"], u)
        assert info["clipped"] == int(np.sum(np.abs(a.astype(np.float64)) > 1.0))
        # The next state is the independent NumPy plant step (end stops included), whatever
        # the action's size: a huge action is a full-travel demand, nothing more.
        want, (fewest, most) = numpy_step(model, x, u, road, info["road"], 0.25)
        np.testing.assert_allclose(env.state, want, rtol=1e-9, atol=1e-12, err_msg=f"step {k}")
        assert fewest <= info["saturated_travel"] <= most, k
        x, road = env.state.copy(), info["road"]
        if truncated:
            obs, _ = env.reset()
            x, road = env.state.copy(), np.zeros(4)
            np.testing.assert_array_equal(x, 0.0)
