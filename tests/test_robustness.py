"""Agents at the nominal ±20 % parameter corners: the nominal LQR gain on every corner plant.

Report-style: the closed-loop spectral radius of every corner is printed, and the test asserts
what holds (stability at every corner of the five main parameters).
"""

from __future__ import annotations

import itertools

import numpy as np
from taps_gym.agents import LQR
from taps_gym.envs import FullCarEnv
from taps_gym.model import linear_system

CORNER_PARAMS = ("m_b", "i_p", "i_r", "k_s", "c_s", "k_t", "omega_c")


def test_nominal_lqr_is_stable_at_every_20_percent_corner(capsys):
    env = FullCarEnv("single-side/zero")
    k = LQR.from_env(env).riccati()["K"]
    nominal = linear_system(dt=0.01).params
    radii = []
    for signs in itertools.product((0.8, 1.2), repeat=len(CORNER_PARAMS)):
        params = {name: nominal[name] * f for name, f in zip(CORNER_PARAMS, signs, strict=True)}
        sys = linear_system(params, dt=0.01)
        radii.append(np.abs(np.linalg.eigvals(sys.Ad - sys.Bd @ k)).max())
    radii = np.array(radii)
    with capsys.disabled():
        print(
            f"\nnominal LQR on {radii.size} corners (±20 % of {', '.join(CORNER_PARAMS)}): "
            f"closed-loop spectral radius min {radii.min():.4f}, max {radii.max():.4f}"
        )
    assert radii.max() < 1.0
