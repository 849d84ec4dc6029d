"""Shared timing helper of the speed benchmarks (measured rates, never asserted)."""

from __future__ import annotations

import time
from collections.abc import Callable


def rate(step: Callable[[], object], batch: int, seconds: float) -> float:
    """Env-steps per second of ``step()`` advancing ``batch`` envs: the best of 3 windows after a warm-up."""
    for _ in range(3):
        step()
    best = 0.0
    for _ in range(3):
        n, t0 = 0, time.perf_counter()
        while (dt := time.perf_counter() - t0) < seconds / 3:
            step()
            n += 1
        best = max(best, n * batch / dt)
    return best
