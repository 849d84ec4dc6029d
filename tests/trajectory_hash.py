"""A SHA-256 of trajectories, to show two builds of the extension compute bit-identical results.

``python tests/trajectory_hash.py`` prints one hex digest of the outputs, demands, road,
actuator states and rewards of passive, LQR and MPC on the smoke suite (13 cars per batch,
so the SIMD body and the scalar tail of every batched loop both run) and of LQR on the
robustness suite's nonlinear, per-car randomized plant (2 s). ``tests/wheel_smoke.sh`` runs it
with the x86-64-v3 editable build and the baseline wheel and compares the digests. It imports
only the installed ``taps_gym``, so it runs from any folder against any install.
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np


def trajectory_hash() -> str:
    """The digest (see the module doc)."""
    from taps_gym.leaderboard import evaluate
    from taps_gym.registry import resolve_agent
    from taps_gym.scenarios import load_suite

    h = hashlib.sha256()
    seeds = list(range(13))
    cases = [(spec, name) for spec in load_suite("smoke") for name in ("passive", "lqr", "mpc")]
    for spec in list(load_suite("robustness"))[:2]:
        cases.append((dataclasses.replace(spec, duration=2.0, fit_window=(0.0, 2.0)), "lqr"))
    for spec, name in cases:
        _, traj = evaluate(spec, resolve_agent(name), seeds)
        for a in (traj.y, traj.u, traj.road, traj.actuator, traj.reward):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


if __name__ == "__main__":
    print(trajectory_hash())
