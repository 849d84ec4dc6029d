"""The agents' road model follows the plant's (``road_model=None``).

The env's plant integrates the road piecewise-linearly (``road_hold="foh"``, the
default). The controllers' internal model follows the plant unless asked for the
paper's eq. 9 (``road_model="zoh"``). Matching the plant, the closed-loop cost
drops on the periodic roads.
"""

from __future__ import annotations

import pytest
from taps_gym.agents import LQR, MPC
from taps_gym.errors import UnknownNameError
from taps_gym.registry import resolve_agent
from taps_gym.rollout import rollout
from taps_gym.scenarios import load_suite

# Episode cost J, seed 0, measured when the option was added:
#   single-side/zero  LQR preview 3103.8 -> 965.1   MPC 3073.3 -> 964.8
#   sine/zero         LQR preview 4984.8 -> 734.0   MPC 4914.8 -> 732.7


@pytest.mark.parametrize("name", ["single-side/zero", "sine/zero"])
@pytest.mark.parametrize(
    ("cls", "options"), [(LQR, {"mode": "preview"}), (MPC, {})], ids=["lqr-preview", "mpc"]
)
def test_foh_road_model_lowers_the_cost_on_the_foh_plant(name, cls, options):
    spec = load_suite("paper")[name]
    env = spec.make_vec(1)
    cost = {}
    for road_model in ("zoh", "foh"):
        agent = cls.from_env(env, road_model=road_model, **options)
        assert agent.road_model == road_model
        cost[road_model] = float(rollout(spec, agent, seeds=[0]).cost.mean())
    default = float(rollout(spec, cls.from_env(env, **options), seeds=[0]).cost.mean())
    assert default == cost["foh"], "the default road model is the plant's (FOH)"
    assert cost["foh"] < 0.5 * cost["zoh"], cost


def test_default_road_model_follows_the_plant():
    env = load_suite("paper")["sine/zero"].make_vec(1)
    assert LQR.from_env(env).road_model == "foh"
    assert MPC.from_env(env).road_model == "foh"
    assert LQR.from_env(env, road_model="zoh").road_model == "zoh"
    held = load_suite("paper")["sine/zero"].make_vec(1, road_hold="zoh")
    assert LQR.from_env(held).road_model == "zoh"
    assert MPC.from_env(held).road_model == "zoh"


@pytest.mark.parametrize("cls", [LQR, MPC])
def test_unknown_road_model_is_an_unknown_name_error(cls):
    env = load_suite("paper")["sine/zero"].make_vec(1)
    with pytest.raises(UnknownNameError, match=r"road_model `linear`; valid: foh, zoh"):
        cls.from_env(env, road_model="linear")


def test_leaderboard_name_passes_the_road_model():
    env = load_suite("paper")["sine/zero"].make_vec(1)
    agent = resolve_agent("mpc:road_model=foh").build(env)
    assert isinstance(agent, MPC) and agent.road_model == "foh"
    assert resolve_agent("lqr:mode=preview,road_model=foh").build(env).road_model == "foh"
