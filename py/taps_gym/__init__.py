"""taps-gym: vectorized Gymnasium environments, reference controllers and tools for
body-attitude control of an all-terrain vehicle with tandem active–passive
suspension (TAPS).

Importing the package registers ``taps_gym/FullCar-v0``::

    import gymnasium as gym, taps_gym
    env = gym.make("taps_gym/FullCar-v0", scenario="single-side/zero")
"""

from __future__ import annotations

from gymnasium.envs import registration as _registration

# isort: off
from taps_gym import _native  # first: imports the extension build this CPU runs (see _native)
from taps_gym import _core

# isort: on
from taps_gym.envs import FullCarEnv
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
from taps_gym.model import LinearSystem, linear_system
from taps_gym.vector import FullCarVectorEnv

__version__: str = _core.__version__
CORE_BUILD: str = _native.BUILD
"""Which build of the extension runs: ``"baseline"``, ``"x86-64-v3"`` (a wheel's two builds) or ``"local"``."""
PAPER_SCENARIOS: tuple[str, ...] = tuple(_core.PAPER_SCENARIOS)
ROAD_NAMES: tuple[str, ...] = tuple(_core.ROAD_NAMES)
REFERENCE_NAMES: tuple[str, ...] = tuple(_core.REFERENCE_NAMES)

ENV_ID = "taps_gym/FullCar-v0"
if ENV_ID not in _registration.registry:
    _registration.register(
        id=ENV_ID,
        entry_point="taps_gym.envs:FullCarEnv",
        vector_entry_point="taps_gym.vector:FullCarVectorEnv",
    )

__all__ = [
    "CORE_BUILD",
    "ENV_ID",
    "PAPER_SCENARIOS",
    "REFERENCE_NAMES",
    "ROAD_NAMES",
    "ActionError",
    "AgentError",
    "BusError",
    "ConfigError",
    "FullCarEnv",
    "FullCarVectorEnv",
    "LinearSystem",
    "NumericalError",
    "ObservationError",
    "ProfileError",
    "ResetNeeded",
    "ShapeError",
    "TapsError",
    "UnknownNameError",
    "__version__",
    "linear_system",
]
