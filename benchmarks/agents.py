"""Speed of the reference agents (docs/design.md §7), as one Markdown table from one run.

Rows:
- MPC solve time (p50, p99 of one ``predict`` call, µs) at N = 10, 20, 50, against OSQP from
  Python on the same QP (``MPC.qp(obs)``: set up once per N with the constant H and A, then per
  step ``update(q, l, u)`` + ``solve``, eps 1e-6), on the same observations of one closed-loop
  single-side/zero episode:
  - "unconstrained": the default car, box constraints only (the unconstrained shortcut);
  - "constrained": the vehicle preset (actuator speed limit 0.3 m/s) with ``speed_constraints``,
    where the speed limit binds on the bumps; the table gives the fraction of steps that went
    to the QP solver.
- DARE on the TAPS model: ``solve_dare`` (Rust, structured doubling) against SciPy's
  ``solve_discrete_are``, median of repeats.
- LQR in the loop (``FullCarVectorEnv`` at N = 1024, ``LQR.predict`` + ``step``) against the
  env alone (``step`` with zeros): env-steps/s and the slowdown.
- MPC in the loop, batched (64 cars), on 1 and 2 worker threads.

Every ratio is against a baseline measured in the same run. Usage:
``python benchmarks/agents.py [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp
import taps_gym
from _timing import rate
from taps_gym import FullCarEnv, FullCarVectorEnv
from taps_gym.agents import LQR, MPC, solve_dare

SCENARIO = "single-side/zero"
HORIZONS = (10, 20, 50)
TRAVEL = 0.25
Q_Y = np.diag([4e4, 0.04, 4e4, 0.04, 4e4, 0.04])
R_U = 100.0 * np.eye(4)


@dataclass(frozen=True)
class Case:
    """One MPC configuration to time."""

    label: str
    preset: str
    options: dict


CASES = (
    Case("unconstrained", "default", {}),
    Case("constrained", "vehicle", {"speed_constraints": True}),
)


@dataclass
class Row:
    what: str
    result: str
    goal: str = ""
    met: bool | None = None


def percentiles(us: np.ndarray) -> tuple[float, float]:
    return float(np.percentile(us, 50)), float(np.percentile(us, 99))


def episode_observations(case: Case, every: int, steps: int) -> tuple[FullCarEnv, list[np.ndarray]]:
    """Observations of one closed-loop episode (MPC, N = 20), preview long enough for N = 50."""
    env = FullCarEnv(SCENARIO, preset=case.preset, preview_steps=max(HORIZONS))
    agent = MPC.from_env(env, horizon=20, **case.options)
    obs, _ = env.reset(seed=0)
    out = []
    for k in range(min(steps, env.max_episode_steps)):
        if k % every == 0:
            out.append(obs.copy())
        action, _ = agent.predict(obs)
        obs, *_ = env.step(action)
    return env, out


def time_mpc(env: FullCarEnv, case: Case, horizon: int, observations: list[np.ndarray]):
    """Per-call predict times (µs), first moves (action units), QP-hit fraction."""
    agent = MPC.from_env(env, horizon=horizon, **case.options)
    agent.predict(observations[0])  # warm the code paths
    before = agent.stats()
    times = np.empty(len(observations))
    moves = np.empty((len(observations), 4))
    for i, obs in enumerate(observations):
        t0 = time.perf_counter_ns()
        agent.predict(obs)
        times[i] = (time.perf_counter_ns() - t0) / 1e3
        moves[i] = agent.last_plan()[0] / TRAVEL
    s = {k: v - before[k] for k, v in agent.stats().items()}
    hit = (s["solved"] + s["fallbacks"]) / s["steps"]
    return times, moves, hit, s["fallbacks"], agent


def time_osqp(agent: MPC, observations: list[np.ndarray]):
    """OSQP on the same QPs: setup once (constant H and A), then update(q, l, u) + solve per step."""
    qps = [agent.qp(obs) for obs in observations]
    h, a = qps[0]["H"], qps[0]["A"]
    lower = np.full(a.shape[0], -np.inf)
    solver = osqp.OSQP()
    solver.setup(
        sp.csc_matrix(np.triu(h)),
        qps[0]["q"],
        sp.csc_matrix(a),
        lower,
        qps[0]["b"],
        eps_abs=1e-6,
        eps_rel=1e-6,
        polishing=False,
        warm_starting=True,
        verbose=False,
    )
    solver.solve()
    times = np.empty(len(qps))
    moves = np.empty((len(qps), 4))
    unsolved = 0
    for i, qp in enumerate(qps):
        t0 = time.perf_counter_ns()
        solver.update(q=qp["q"], l=lower, u=qp["b"])
        res = solver.solve()
        times[i] = (time.perf_counter_ns() - t0) / 1e3
        unsolved += res.info.status != "solved"
        moves[i] = res.x[:4] / TRAVEL
    return times, moves, unsolved


def mpc_rows(every: int, steps: int) -> list[Row]:
    rows = []
    for case in CASES:
        env, observations = episode_observations(case, every, steps)
        for n in HORIZONS:
            t_mpc, u_mpc, hit, fallbacks, agent = time_mpc(env, case, n, observations)
            t_osqp, u_osqp, unsolved = time_osqp(agent, observations)
            p50, p99 = percentiles(t_mpc)
            o50, o99 = percentiles(t_osqp)
            ratio = o50 / p50
            diff = np.abs(u_mpc - u_osqp).max()
            result = (
                f"p50 {p50:,.0f} µs, p99 {p99:,.0f} µs; OSQP p50 {o50:,.0f} µs, p99 {o99:,.0f} µs "
                f"→ **{ratio:,.1f}x**; QP hit {hit:.0%} of {len(observations)} steps"
                + (f", {fallbacks} fallbacks" if fallbacks else "")
                + (f", OSQP unsolved {unsolved}" if unsolved else "")
                + f"; max abs(Δu₀) vs OSQP {diff:.1e}"
            )
            if n == 20:
                goal = "p50 < 1 ms, p99 < 3 ms, ≥ 3x OSQP"
                met = p50 < 1000 and p99 < 3000 and ratio >= 3
            else:
                goal, met = "", None
            rows.append(Row(f"MPC N={n}, {case.label} ({case.preset} car)", result, goal, met))
    return rows


def dare_rows(reps: int) -> list[Row]:
    system = taps_gym.model.linear_system(dt=0.01)
    q = system.Cd.T @ Q_Y @ system.Cd
    q = 0.5 * (q + q.T)

    def median_us(fn: Callable[[], object], n: int) -> float:
        fn()
        out = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            fn()
            out.append((time.perf_counter_ns() - t0) / 1e3)
        return statistics.median(out)

    ours = median_us(lambda: solve_dare(system.Ad, system.Bd, q, R_U), reps)
    theirs = median_us(
        lambda: scipy.linalg.solve_discrete_are(system.Ad, system.Bd, q, R_U), max(5, reps // 4)
    )
    p_ours = solve_dare(system.Ad, system.Bd, q, R_U)["P"]
    p_scipy = scipy.linalg.solve_discrete_are(system.Ad, system.Bd, q, R_U)
    rel = np.abs(p_ours - p_scipy).max() / np.abs(p_scipy).max()
    return [
        Row(
            "DARE, TAPS model (22 states, 4 inputs)",
            f"solve_dare {ours:,.0f} µs; scipy solve_discrete_are {theirs:,.0f} µs "
            f"→ **{theirs / ours:,.1f}x**; rel. diff of P {rel:.1e}",
            "< 1 ms",
            ours < 1000,
        )
    ]


def loop_rate(env: FullCarVectorEnv, policy: Callable[[np.ndarray], np.ndarray] | None, seconds: float):
    zeros = np.zeros((env.num_envs, 4), dtype=np.float32)
    state = {"obs": env.reset(seed=0)[0]}

    def step():
        action = zeros if policy is None else policy(state["obs"])
        state["obs"] = env.step(action)[0]

    return rate(step, env.num_envs, seconds)


def lqr_rows(seconds: float) -> list[Row]:
    n = 1024
    env = FullCarVectorEnv(n, SCENARIO)
    lqr = LQR.from_env(env)
    alone = loop_rate(env, None, seconds)
    with_lqr = loop_rate(env, lambda obs: lqr.predict(obs)[0], seconds)
    slowdown = alone / with_lqr
    return [
        Row(
            f"LQR in the loop, vector env N={n}",
            f"env alone {alone:,.0f} steps/s; env + LQR.predict {with_lqr:,.0f} steps/s "
            f"→ **{slowdown:.2f}x** slower",
            "≤ 1.3x slower",
            slowdown <= 1.3,
        )
    ]


def mpc_loop_rows(seconds: float) -> list[Row]:
    n = 64
    rows = []
    for case in CASES:
        env = FullCarVectorEnv(n, SCENARIO, preset=case.preset)
        rates = {}
        for threads in (1, 2):
            mpc = MPC.from_env(env, threads=threads, **case.options)
            rates[threads] = loop_rate(env, lambda obs, m=mpc: m.predict(obs)[0], seconds)
        s = mpc.stats()
        hit = (s["solved"] + s["fallbacks"]) / max(1, s["steps"])
        rows.append(
            Row(
                f"MPC N=20 in the loop, {n} cars, {case.label} ({case.preset} car)",
                f"1 thread {rates[1]:,.0f} steps/s; 2 threads {rates[2]:,.0f} steps/s "
                f"→ **{rates[2] / rates[1]:.2f}x**; QP hit {hit:.0%}",
            )
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer observations and shorter windows (~20 s)")
    args = ap.parse_args()
    if args.quick:
        every, steps, reps, seconds = 5, 500, 30, 0.3
    else:
        every, steps, reps, seconds = 3, 1500, 200, 1.5

    rows: list[Row] = []
    rows += mpc_rows(every, steps)
    rows += dare_rows(reps)
    rows += lqr_rows(seconds)
    rows += mpc_loop_rows(seconds)

    print(
        f"taps-gym {taps_gym.__version__} agents, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs, osqp {osqp.__version__}, scipy {scipy.__version__}"
        + (" (--quick)" if args.quick else "")
    )
    print()
    print("| benchmark | result | goal | met |")
    print("|---|---|---|---|")
    for r in rows:
        met = "" if r.met is None else ("yes" if r.met else "**no**")
        print(f"| {r.what} | {r.result} | {r.goal} | {met} |")


if __name__ == "__main__":
    main()
