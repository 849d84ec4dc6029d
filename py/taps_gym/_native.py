"""Pick the extension build for this CPU before anything imports ``taps_gym._core``.

A wheel built by ``scripts/wheel.py`` carries two builds of the same extension: the baseline
x86-64 one (``taps_gym/_core.abi3.so``, runs anywhere) and one for x86-64-v3 (AVX2, FMA, ...)
in ``taps_gym/_v3/``. The simulator's kernels use ``mul_add``, which the baseline build turns
into a call to libm's ``fma`` and the v3 build into one vectorized instruction: the v3 build
steps batches 5-20x faster, depending on the host. Both round ``a*b + c`` once, so they give
bit-identical results.

Importing this module calls :func:`load` (``taps_gym/__init__`` imports it before ``_core``).
:func:`load` imports the v3 build as ``taps_gym._core`` when the CPU has every x86-64-v3 feature
(read from ``/proc/cpuinfo``) and ``TAPS_CORE`` is not ``baseline``; otherwise the normal import
finds the baseline build. An editable install has no ``_v3/`` and is built for the local CPU
(``make setup``). :data:`BUILD` says which one was taken.
"""

from __future__ import annotations

import importlib.util
import os
import platform
import sys
from pathlib import Path

V3_FLAGS = frozenset({"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"})
"""The /proc/cpuinfo flags of x86-64-v3 (``abm`` is LZCNT; ``xsave`` with ``avx`` means the OS saves YMM)."""

BUILD = "baseline"
"""Which extension build this process runs: ``"baseline"``, ``"x86-64-v3"`` or ``"local"`` (editable)."""


def cpu_has_v3() -> bool:
    """Whether this CPU runs x86-64-v3 code (Linux x86-64 only; elsewhere False)."""
    if sys.platform != "linux" or platform.machine() not in ("x86_64", "AMD64"):
        return False
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return False
    for line in text.splitlines():
        if line.startswith("flags"):
            return V3_FLAGS <= set(line.partition(":")[2].split())
    return False


def load() -> str:
    """Import the fastest build this CPU runs as ``taps_gym._core``; returns :data:`BUILD`."""
    global BUILD
    here = Path(__file__).parent
    fast = sorted((here / "_v3").glob("_core*.so")) if (here / "_v3").is_dir() else []
    if "taps_gym._core" in sys.modules:
        return BUILD
    if not fast:
        BUILD = "local"
        return BUILD
    if os.environ.get("TAPS_CORE", "").lower() != "baseline" and cpu_has_v3():
        spec = importlib.util.spec_from_file_location("taps_gym._core", fast[0])
        if spec is not None and spec.loader is not None:
            module = importlib.util.module_from_spec(spec)
            sys.modules["taps_gym._core"] = module
            try:
                spec.loader.exec_module(module)
            except Exception:
                del sys.modules["taps_gym._core"]
                raise
            BUILD = "x86-64-v3"
            return BUILD
    BUILD = "baseline"
    return BUILD


load()
