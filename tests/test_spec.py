"""The one option schema (the Rust ``SimSpec``) and configurations that used to crash.

The crash cases run in a subprocess under an address-space limit, so a regression
fails this test instead of taking the interpreter (and pytest) down.
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import conftest
import gymnasium as gym
import numpy as np
import pytest
import taps_gym
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from taps_gym import FullCarEnv, _core
from taps_gym.config import NU, NX, OPTION_NAMES, SIM_OPTIONS, STATE, STATE_NAMES, build_sim
from taps_gym.errors import ConfigError, TapsError, UnknownNameError
from taps_gym.scenarios import SCENARIO_KEYS, SUITE_KEYS
from taps_gym.vector import FullCarVectorEnv

ENV_ID = "taps_gym/FullCar-v0"


def _run_limited(code: str, limit_gib: int = 4) -> subprocess.CompletedProcess[str]:
    """Runs ``code`` in a fresh interpreter that may map at most ``limit_gib`` GiB."""
    prelude = textwrap.dedent(
        f"""
        import resource
        resource.setrlimit(resource.RLIMIT_AS, ({limit_gib} << 30, {limit_gib} << 30))
        """
    )
    return subprocess.run(
        [sys.executable, "-c", prelude + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_a_billion_second_episode_runs_in_constant_memory():
    # Used to abort with "memory allocation of 4800000001056 bytes failed".
    r = _run_limited(
        """
        import gymnasium as gym, numpy as np, taps_gym
        env = gym.make("taps_gym/FullCar-v0", scenario="iso-c/zero", duration=1e9)
        obs, _ = env.reset(seed=0)
        for _ in range(50):
            obs, reward, term, trunc, info = env.step(np.full(4, 0.3, dtype=np.float32))
        assert np.isfinite(obs).all() and np.isfinite(reward) and not trunc
        print("steps", env.unwrapped.max_episode_steps)
        """
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "steps 100000000000" in r.stdout


def test_ten_million_cars_is_a_config_error_with_the_estimate_and_the_limit():
    # Used to grow to about 15 GB, then abort.
    r = _run_limited(
        """
        import gymnasium as gym, taps_gym
        from taps_gym.errors import ConfigError
        try:
            gym.make_vec("taps_gym/FullCar-v0", num_envs=10_000_000, vectorization_mode="vector_entry_point")
        except ConfigError as e:
            print("ConfigError:", e)
        """
    )
    assert r.returncode == 0, r.stderr[-2000:]
    out = r.stdout
    assert "ConfigError:" in out and "num_envs = 10000000" in out, out
    assert "limit of 16.000 GiB" in out and "memory_limit" in out, out
    # The estimate: at least the three observation rows (232 float32) of each of 1e7 cars.
    est = float(out.split("about ")[1].split(" GiB")[0])
    assert est * 2**30 > 10_000_000 * 3 * 232 * 4


def test_memory_limit_is_an_option():
    with pytest.raises(ConfigError, match="memory_limit"):
        FullCarVectorEnv(num_envs=512, scenario="flat/step", memory_limit=1e-3)
    assert FullCarVectorEnv(num_envs=512, scenario="flat/step", memory_limit=1.0).num_envs == 512


def test_a_misspelt_option_names_the_closest_one():
    with pytest.raises(UnknownNameError) as info:
        gym.make(ENV_ID, prevew_steps=3)
    msg = str(info.value)
    assert "`prevew_steps`" in msg and "did you mean `preview_steps`?" in msg, msg
    for name in OPTION_NAMES:
        assert name in msg
    assert isinstance(info.value, ConfigError) and isinstance(info.value, ValueError)
    with pytest.raises(UnknownNameError, match="did you mean `amplitude`"):
        FullCarEnv("sine/zero", road_options={"amplitud": 0.01})
    with pytest.raises(UnknownNameError, match="did you mean `k_s`"):
        FullCarEnv("sine/zero", params={"k_ss": 1.0})
    with pytest.raises(ConfigError, match="set by the env"):
        FullCarEnv("sine/zero", num_envs=3)


def test_the_schema_drives_every_option_list():
    names = [o["name"] for o in SIM_OPTIONS]
    assert len(names) == len(set(names))
    # The env keywords are the schema's, less what the env class sets itself.
    assert set(OPTION_NAMES) == set(names) - {"scenario", "num_envs", "autoreset"}
    # Every keyword is documented in the env docstring, with its default and allowed values.
    doc = FullCarEnv.__doc__ or ""
    for o in SIM_OPTIONS:
        if not o["fixed_by_env"]:
            assert f"``{o['name']}`` ({o['type']}, default ``{o['default']}``" in doc
    # The suite keys are the schema's flags (and the suite's own keys).
    assert SUITE_KEYS - {"name", "description", "seeds"} == {o["name"] for o in SIM_OPTIONS if o["suite"]}
    assert {"duration", "road_options", "plant"} <= SCENARIO_KEYS
    # The stubs and docs/model.md hold the generated tables.
    root = str(Path(__file__).resolve().parents[1])
    r = subprocess.run(
        [sys.executable, "-m", "taps_gym.schema", "--check", "--root", root], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr


def test_every_default_in_the_schema_is_what_the_env_uses():
    spec = _core.Sim({}).spec()
    for o in SIM_OPTIONS:
        default = eval(o["default"])  # the schema writes Python literals
        got = spec[o["name"]]
        if default is None and isinstance(got, dict):
            got = got or None
        assert got == default, o["name"]


def test_the_spec_round_trips_through_a_dict():
    options = {
        "scenario": "iso-c/step",
        "num_envs": 3,
        "dt": 0.005,
        "preview_steps": 7,
        "params": {"m_b": 160.0, "speed_limit": None},
        "randomize": {"k_s": ("scale", 0.8, 1.2)},
        "reference_options": {"t_step": 0.5},
    }
    sim = _core.Sim(options)
    spec = sim.spec()
    again = _core.Sim(spec)
    assert again.spec() == spec
    assert spec["params"] == {"m_b": 160.0, "speed_limit": None}
    assert spec["randomize"] == {"k_s": ["scale", 0.8, 1.2]}
    assert (sim.obs_dim, sim.episode_steps) == (NX + 8 * 6 + 8 * 4, 3000)


def test_the_layout_comes_from_rust_and_matches_the_independent_one():
    # conftest rebuilds the layout from DESIGN §2 on purpose; it must agree with Rust.
    assert (NX, NU, _core.NW, _core.NY) == (conftest.NX, conftest.NU, conftest.NW, conftest.NY)
    idx = _core.STATE_INDEX
    assert (idx["Z"], idx["ZD"], idx["TH"], idx["THD"], idx["PH"], idx["PHD"]) == (
        conftest.Z,
        conftest.ZD,
        conftest.TH,
        conftest.THD,
        conftest.PH,
        conftest.PHD,
    )
    assert (idx["ZW"], idx["ZWD"], idx["UP"], idx["UPD"]) == (
        conftest.ZW,
        conftest.ZWD,
        conftest.UP,
        conftest.UPD,
    )
    assert STATE_NAMES[STATE["actuator"]] == ("u_act1", "u_act2", "u_act3", "u_act4")
    layout = {b["name"]: b for b in _core.obs_layout("full", 20)}
    assert layout["state"]["stop"] == NX
    assert layout["reference"]["shape"] == (21, 6)
    assert max(b["stop"] for b in layout.values()) == FullCarEnv("flat/step").observation_space.shape[0]
    assert taps_gym.config.DEFAULT_DURATION == 15.0


def test_a_randomized_car_shows_what_it_drew():
    env = FullCarEnv("iso-c/zero", randomize={"m_b": ("uniform", 130.0, 190.0)})
    _, info = env.reset(seed=3)
    drawn = info["car_params"]["m_b"]
    assert drawn == env.car_params()["m_b"] != env.params["m_b"] == 150.0
    assert 130.0 <= drawn <= 190.0
    # The draw is what the plant runs: a single env built with it gives the same step.
    fixed = FullCarEnv("iso-c/zero", params={"m_b": drawn})
    fixed.reset(seed=3)
    a = np.full(4, 0.2, dtype=np.float32)
    np.testing.assert_array_equal(env.step(a)[0], fixed.step(a)[0])
    vec = FullCarVectorEnv(num_envs=4, scenario="iso-c/zero", randomize={"m_b": ("uniform", 130.0, 190.0)})
    _, vinfo = vec.reset(seed=[3, 4, 5, 6])
    assert vinfo["car_params"]["m_b"][0] == drawn
    assert len(set(vinfo["car_params"]["m_b"].tolist())) == 4
    assert vec.car_params(2)["m_b"] == vinfo["car_params"]["m_b"][2]
    assert "car_params" not in FullCarEnv("iso-c/zero").reset(seed=0)[1]


def test_errors_keep_their_classes_and_value_error():
    cases = [
        (lambda: FullCarEnv("moon/zero"), UnknownNameError),
        (lambda: FullCarEnv("sine/zero", dt=-1.0), ConfigError),
        (lambda: FullCarEnv("sine/zero", duration=float("nan")), ConfigError),
        (lambda: FullCarEnv("sine/zero", preview_steps=2.5), ConfigError),
        (lambda: FullCarEnv("sine/zero", threads=True), ConfigError),
    ]
    for make, cls in cases:
        with pytest.raises(cls) as info:
            make()
        assert isinstance(info.value, ValueError)
    env = FullCarEnv("sine/zero")
    with pytest.raises(taps_gym.errors.ResetNeeded):
        env.step(np.zeros(4, dtype=np.float32))
    env.reset(seed=0)
    with pytest.raises(taps_gym.errors.ActionError):
        env.step(np.array([np.nan, 0, 0, 0], dtype=np.float32))


# ----------------------------------------------------------------- random option dicts

_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**20), 10**20),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["foh", "zoh", "full", "sensor", "linear", "nonlinear", "default", "vehicle", "x"]),
    st.lists(st.floats(-1e3, 1e3), max_size=7),
    st.dictionaries(
        st.sampled_from(["m_b", "k_s", "speed", "amplitude", "z", "bogus"]), st.floats(), max_size=3
    ),
)
_keys = st.sampled_from([*OPTION_NAMES, "prevew_steps", "bogus"])
_scenarios = st.sampled_from(
    ["flat/step", "sine/sine", "iso-c/zero", "bump/zero", "single-side/step", "nope"]
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario=_scenarios, options=st.dictionaries(_keys, _values, max_size=4))
def test_every_option_dict_gives_an_env_or_a_named_error(scenario, options):
    options.pop("memory_limit", None)  # a huge limit with a huge batch would allocate for real
    if isinstance(options.get("num_envs"), int):
        options["num_envs"] = min(options["num_envs"], 64)
    try:
        sim = build_sim(scenario, 2, autoreset="next_step", **options)
    except TapsError:
        return
    obs = np.zeros((2, sim.obs_dim), dtype=np.float32)
    sim.reset([0, 1], obs)
    stats = np.zeros((2, _core.STAT["N"]))
    done = np.zeros(2, dtype=np.uint8)
    for _ in range(3):
        try:
            sim.step(np.full((2, 4), 0.5, dtype=np.float32), obs, stats, done)
        except TapsError:
            return
        assert np.isfinite(obs).all() and np.isfinite(stats[:, _core.STAT["REWARD"]]).all()
    assert math.isfinite(sim.dt)
