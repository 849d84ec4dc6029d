"""The linear TAPS full-car model as numpy arrays, for control engineers and tests.

The matrices come from the same Rust code the simulator steps, so what you
analyse here is exactly what the environment integrates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from taps_gym import _core

STATE_NAMES: tuple[str, ...] = (
    "z", "z_dot", "theta", "theta_dot", "phi", "phi_dot",
    "z_w1", "z_w2", "z_w3", "z_w4", "z_w1_dot", "z_w2_dot", "z_w3_dot", "z_w4_dot",
    "u_act1", "u_act2", "u_act3", "u_act4", "u_act1_dot", "u_act2_dot", "u_act3_dot", "u_act4_dot",
)  # fmt: skip
OUTPUT_NAMES: tuple[str, ...] = ("z", "z_ddot", "theta", "theta_ddot", "phi", "phi_ddot")


@dataclass(frozen=True)
class LinearSystem:
    """Continuous ``ẋ = Ax + Bu + Dw, y = Cx`` and its discretization at ``dt``.

    ``Ad, Bd, Dd`` are the zero-order-hold matrices of the paper's eq. 10;
    ``Gamma1`` is the extra road term of the first-order hold the plant uses by
    default: ``x⁺ = Ad x + Bd u + (Dd − Gamma1) w_k + Gamma1 w_{k+1}``.
    """

    A: np.ndarray
    B: np.ndarray
    D: np.ndarray
    C: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    Dd: np.ndarray
    Gamma1: np.ndarray
    Cd: np.ndarray
    dt: float
    params: dict[str, Any]


def linear_system(
    params: dict[str, float | None] | None = None, dt: float = 0.01, *, preset: str = "default"
) -> LinearSystem:
    """Return the model matrices for ``params`` (overrides of the preset) at sample time ``dt``.

    Args:
        params: parameter overrides by name (``m_b``, ``k_s``, ...); see ``docs/model.md``.
        dt: sample time in s; must satisfy ``0 < dt <= 1/omega_c``.
        preset: ``"default"`` (the paper's simulation) or ``"vehicle"`` (with the actuator speed limit).

    Raises:
        ConfigError: a parameter or ``dt`` outside its allowed range.
    """
    if isinstance(params, (int, float)) and not isinstance(params, bool):
        # linear_system(0.01) reads naturally as the sample time.
        params, dt = None, float(params)
    m = _core.linear_system(dt=float(dt), preset=preset, params=params)
    return LinearSystem(
        **{k: m[k] for k in ("A", "B", "D", "C", "Ad", "Bd", "Dd", "Gamma1", "Cd", "dt", "params")}
    )


__all__ = ["OUTPUT_NAMES", "STATE_NAMES", "LinearSystem", "linear_system"]
