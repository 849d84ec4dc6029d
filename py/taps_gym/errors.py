"""The exception tree of taps-gym.

Every error raised by the Rust core arrives as one of these classes (the mapping
lives in ``py/src/errors.rs``). Bad input is a :class:`ValueError` subclass, so
``except ValueError`` keeps working for callers that do not know this package.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "ActionError",
    "AgentError",
    "BusError",
    "ConfigError",
    "MissingExtraError",
    "NumericalError",
    "ObservationError",
    "ProfileError",
    "ResetNeeded",
    "ShapeError",
    "TapsError",
    "UnknownNameError",
    "checked_number",
]


class TapsError(Exception):
    """Base class of every taps-gym error."""


class ConfigError(TapsError, ValueError):
    """A configuration value is outside its allowed range (the message names the field and the range)."""


class UnknownNameError(ConfigError):
    """An unknown scenario, road, reference, agent or option name (the message lists the valid ones)."""


class ProfileError(ConfigError):
    """A road profile CSV could not be read (the message gives the line number)."""


class ShapeError(TapsError, ValueError):
    """An array has the wrong shape or dtype."""


class ActionError(TapsError, ValueError):
    """An action is non-finite or has the wrong shape."""


class ObservationError(TapsError, ValueError):
    """An observation given to an agent is malformed or lacks what the agent needs."""


class AgentError(TapsError):
    """A controller failed to build or to act."""


class BusError(TapsError, OSError):
    """The CAN bus could not be opened or failed (the message names the interface and channel)."""


class ResetNeeded(TapsError, RuntimeError):
    """``step()`` was called before ``reset()``."""


class NumericalError(TapsError, ArithmeticError):
    """A numerical failure (a non-finite discretization, a Riccati equation without a solution)."""


class MissingExtraError(TapsError, ImportError):
    """A feature needs an optional extra that is not installed (the message names the extra and the pip line)."""

    def __init__(self, what: str, extra: str):
        super().__init__(f"{what} needs the {extra} extra: pip install 'taps-gym[{extra}]'")
        self.what = what
        self.extra = extra


def checked_number(where: str, field: str, value: Any, kind: type, low: float, high: float) -> Any:
    """``value`` as ``kind`` when it is a number in ``[low, high]`` (a whole one for ``int``);
    otherwise a :class:`ConfigError` from ``where`` naming ``field`` and the allowed range."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    ok = ok and (kind is float or float(value).is_integer()) and low <= value <= high
    if not ok:
        raise ConfigError(
            f"{where}: invalid value for `{field}`: {value!r} "
            f"(allowed: {'an integer' if kind is int else 'a number'} in [{low}, {high}])"
        )
    return kind(value)
