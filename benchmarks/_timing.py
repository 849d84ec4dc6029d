"""Shared timing helper of the speed benchmarks (measured rates, never asserted)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass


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


@dataclass
class Spread:
    """Rates of one configuration over interleaved rounds."""

    rates: list[float]

    @property
    def median(self) -> float:
        return statistics.median(self.rates)

    @property
    def low(self) -> float:
        return min(self.rates)

    @property
    def high(self) -> float:
        return max(self.rates)


def interleaved(
    runners: dict[str, tuple[Callable[[], object], int]],
    rounds: int,
    seconds: float,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, Spread]:
    """Rates (units/s) of every ``name: (step, batch)``, measured in ``rounds`` round-robin
    windows of ``seconds / rounds`` each, so that the machine's drift hits every configuration
    alike; the order rotates each round. Each runner is warmed up first. ``clock`` may be
    ``time.thread_time`` (rates per second of this thread's CPU time, for one-thread runs on a
    busy machine)."""
    for step, _ in runners.values():
        for _ in range(3):
            step()
    names = list(runners)
    out = {name: Spread([]) for name in names}
    window = seconds / rounds
    for r in range(rounds):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            step, batch = runners[name]
            n, t0 = 0, clock()
            while (dt := clock() - t0) < window:
                step()
                n += 1
            out[name].rates.append(n * batch / dt)
    return out
