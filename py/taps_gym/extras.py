"""The optional extras of the package and the one-line error when one is missing.

``pip install taps-gym`` gives the env, the vector env, the LQR/MPC (and ONNX) agents,
the leaderboard and ``taps paper``. The rest is optional:

- ``rl``: Stable-Baselines3, torch and TensorBoard (``taps train``, SB3 zips, :mod:`taps_gym.sb3`);
- ``deploy``: python-can and cantools (``taps deploy``, ``taps sim-car``, ``taps replay``, ``taps can-hub``);
- ``ray``: Ray (``--ray``).

Modules that need an extra import it lazily, inside :func:`requires`, so a missing
extra is a :class:`~taps_gym.errors.MissingExtraError` that names it, never a bare
``ImportError`` traceback.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from taps_gym.errors import MissingExtraError

__all__ = ["EXTRAS", "available", "requires"]

EXTRAS: dict[str, tuple[str, ...]] = {
    "rl": ("stable_baselines3", "torch", "tensorboard"),
    "deploy": ("can", "cantools"),
    "ray": ("ray",),
}
"""The top-level modules each extra installs."""


def _importable(module: str) -> bool:
    if module in sys.modules:
        return sys.modules[module] is not None
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def available(extra: str) -> bool:
    """Whether every module of ``extra`` can be imported (without importing it)."""
    return all(_importable(m) for m in EXTRAS[extra])


@contextmanager
def requires(extra: str, what: str) -> Iterator[None]:
    """Turn an ``ImportError`` of one of ``extra``'s modules inside the block into :class:`MissingExtraError`.

    ``what`` names the feature for the message, e.g. ``"`taps train`"``: the error then reads
    "`taps train` needs the rl extra: pip install 'taps-gym[rl]'".
    """
    try:
        yield
    except MissingExtraError:
        raise
    except ImportError as e:
        root = (e.name or "").partition(".")[0]
        if root in EXTRAS[extra] or not all(_importable(m) for m in EXTRAS[extra]):
            raise MissingExtraError(what, extra) from e
        raise
