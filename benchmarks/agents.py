"""Speed of the reference agents (docs/design.md §7), as one Markdown table from one run.

Rows:
- MPC solve time (p50, p99 of one ``predict`` call, µs) at N = 10, 20, 50, on the same
  observations of one closed-loop single-side/zero episode, for the active-set solver (warm
  started, the default, and cold), clarabel (the reference) and OSQP from Python on the same QP
  (``MPC.qp(obs)``: set up once per N with the constant H and A, then per step
  ``update(q, l, u)`` + ``solve``, eps 1e-6):
  - "unconstrained": the default car, box constraints only (the unconstrained shortcut);
  - "constrained": the vehicle preset (actuator speed limit 0.3 m/s), whose default MPC
    enforces the speed and travel of the predicted actuator states; the table gives the
    fraction of steps that went to the QP solver, the active-set iterations per solved step
    and the fallback counts.
  - "step reference" (N = 20 only): the vehicle preset on flat/step, the deploy tick's hard
    case (issue 10): the QPs where the paper's reference step enters the horizon and the speed
    rows bind.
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
    scenario: str = SCENARIO
    horizons: tuple[int, ...] = HORIZONS


CASES = (
    Case("unconstrained", "default", {}),
    Case("constrained", "vehicle", {}),
    Case("step reference", "vehicle", {}, scenario="flat/step", horizons=(20,)),
)
SOLVERS = {
    "active-set": {"solver": "active-set"},
    "cold": {"solver": "active-set", "warm_start": False},
    "clarabel": {"solver": "clarabel"},
}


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
    env = FullCarEnv(case.scenario, preset=case.preset, preview_steps=max(HORIZONS))
    agent = MPC.from_env(env, horizon=20, **case.options)
    obs, _ = env.reset(seed=0)
    out = []
    for k in range(min(steps, env.max_episode_steps)):
        if k % every == 0:
            out.append(obs.copy())
        action, _ = agent.predict(obs)
        obs, *_ = env.step(action)
    return env, out


def time_mpc(env: FullCarEnv, case: Case, horizon: int, observations: list[np.ndarray], solver: dict):
    """Per-call predict times (µs), first moves (action units), counters of the timed calls."""
    agent = MPC.from_env(env, horizon=horizon, **case.options, **solver)
    agent.predict(observations[0])  # warm the code paths
    before = agent.stats()
    times = np.empty(len(observations))
    moves = np.empty((len(observations), 4))
    iters = np.empty(len(observations))
    for i, obs in enumerate(observations):
        it0 = agent.stats()["iterations"]
        t0 = time.perf_counter_ns()
        agent.predict(obs)
        times[i] = (time.perf_counter_ns() - t0) / 1e3
        iters[i] = agent.stats()["iterations"] - it0
        moves[i] = agent.last_plan()[0] / TRAVEL
    s = {k: v - before[k] for k, v in agent.stats().items()}
    s["iterations_p99"] = float(np.percentile(iters, 99))
    return times, moves, s, agent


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
        for n in case.horizons:
            runs = {
                name: time_mpc(env, case, n, observations, opts)
                for name, opts in SOLVERS.items()
                if case.label != "unconstrained" or name == "active-set"
            }
            t_mpc, u_mpc, st, agent = runs["active-set"]
            t_osqp, u_osqp, unsolved = time_osqp(agent, observations)
            p50, p99 = percentiles(t_mpc)
            o50, o99 = percentiles(t_osqp)
            ratio = o50 / p50
            diff = np.abs(u_mpc - u_osqp).max()
            hit = (st["steps"] - st["unconstrained"]) / st["steps"]
            solved = max(1, st["solved"])
            result = (
                f"active set p50 {p50:,.1f} µs, p99 {p99:,.1f} µs; OSQP p50 {o50:,.0f} µs, "
                f"p99 {o99:,.0f} µs → **{ratio:,.1f}x**"
            )
            met = None
            goal = ""
            if "clarabel" in runs:
                c50, c99 = percentiles(runs["clarabel"][0])
                k50, k99 = percentiles(runs["cold"][0])
                cdiff = np.abs(u_mpc - runs["clarabel"][1]).max()
                result += (
                    f"; clarabel p50 {c50:,.0f} µs, p99 {c99:,.0f} µs → **{c50 / p50:,.1f}x**; "
                    f"cold start p50 {k50:,.1f} µs, p99 {k99:,.1f} µs; "
                    f"iterations/solve {st['iterations'] / solved:.1f} warm (p99 per step "
                    f"{st['iterations_p99']:.0f}), "
                    f"{runs['cold'][2]['iterations'] / max(1, runs['cold'][2]['solved']):.1f} cold; "
                    f"clarabel fallbacks {st['clarabel_fallbacks']}, relaxed {st['relaxed']}, "
                    f"LQR fallbacks {st['fallbacks']}; max abs(Δu₀) vs clarabel {cdiff:.1e}"
                )
                if case.label == "step reference":
                    goal, met = "p99 ≤ 300 µs (issue 10)", p99 <= 300
                elif n == 20:
                    goal = "p50 ≤ 150 µs, p99 ≤ 500 µs, ≥ 10x OSQP, ≥ 20x clarabel"
                    met = p50 <= 150 and p99 <= 500 and ratio >= 10 and c50 / p50 >= 20
                elif n == 50:
                    goal, met = "p50 ≤ 1 ms", p50 <= 1000
            elif n == 20:
                goal, met = "p50 ≤ 5 µs (unconstrained shortcut)", p50 <= 5
            result += (
                f"; QP hit {hit:.0%} of {len(observations)} steps"
                + (f", OSQP unsolved {unsolved}" if unsolved else "")
                + f"; max abs(Δu₀) vs OSQP {diff:.1e}"
            )
            what = f"MPC N={n}, {case.label} ({case.scenario}, {case.preset} car)"
            rows.append(Row(what, result, goal, met))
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
    for case in (c for c in CASES if c.scenario == SCENARIO):
        env = FullCarVectorEnv(n, SCENARIO, preset=case.preset)
        rates = {}
        for threads in (1, 2):
            mpc = MPC.from_env(env, threads=threads, **case.options)
            rates[threads] = loop_rate(env, lambda obs, m=mpc: m.predict(obs)[0], seconds)
        s = mpc.stats()
        hit = (s["steps"] - s["unconstrained"]) / max(1, s["steps"])
        constrained = case.label == "constrained"
        rows.append(
            Row(
                f"MPC N=20 in the loop, {n} cars, {case.label} ({case.preset} car)",
                f"1 thread {rates[1]:,.0f} car-steps/s; 2 threads {rates[2]:,.0f} car-steps/s "
                f"→ **{rates[2] / rates[1]:.2f}x**; QP hit {hit:.0%}",
                "≥ 5 000 car-steps/s on 1 thread" if constrained else "",
                rates[1] >= 5000 if constrained else None,
            )
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer observations and shorter windows (~20 s)")
    args = ap.parse_args()
    if args.quick:
        every, steps, reps, seconds = 1, 300, 30, 0.3
    else:
        every, steps, reps, seconds = 1, 1500, 200, 1.5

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
