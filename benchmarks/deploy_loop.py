"""Deploy-loop timing: the Python loop of today and the Rust runtime (`taps-deploy`) in the same run.

Both hosts run at 100 Hz as their own process against ``taps sim-car`` over a socketcand
hub on 127.0.0.1 (the same car, road and reference), for each agent (LQR and MPC by
default). From each session's JSON report (the same definitions in both runtimes, over
the ticks that run the controller): period jitter |Δt − dt|, sensor→command latency,
execution per tick (inputs taken → command sent: decode, estimate, agent, supervise,
encode, send), the agent's own compute time, wake-up lateness; p50 and p99. Then the
release binary's size and the peak resident memory of each host process.
Goals (issue 10): execution p99 ≤ 0.1 ms with LQR, ≤ 0.3 ms with MPC; jitter p99 ≤ 1 ms
under SCHED_FIFO; latency p99 ≤ 1 ms.

    cargo build --release -p taps-deploy
    .venv/bin/python benchmarks/deploy_loop.py [--duration 10] [--agents lqr,mpc] [--runtimes python,rust]
        [--rt-priority 50] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import tempfile
from pathlib import Path

from taps_gym.deploy.harness import run_closed_loop
from taps_gym.deploy.rust import find_binary


def _ms(s: dict, key: str) -> float:
    v = s.get(key) if isinstance(s, dict) else None
    return float("nan") if v is None else float(v) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="ACTIVE seconds per session")
    ap.add_argument("--agents", default="lqr,mpc")
    ap.add_argument("--runtimes", default="python,rust")
    ap.add_argument("--reference", default="step")
    ap.add_argument("--road", default="single-side")
    ap.add_argument("--json", default="", help="write the results as JSON")
    ap.add_argument(
        "--rt-priority", type=int, default=0, help="SCHED_FIFO priority of deploy and car (0: normal)"
    )
    args = ap.parse_args()
    binary = find_binary() if "rust" in args.runtimes.split(",") else None
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for agent in args.agents.split(","):
            for runtime in args.runtimes.split(","):
                before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
                run = run_closed_loop(
                    "socketcand", Path(tmp), agent=agent, reference=args.reference, road=args.road,
                    duration=args.duration, log=False, car_log=False, timeout=args.duration + 60,
                    rt_priority=args.rt_priority, runtime=runtime,
                )  # fmt: skip
                after = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
                d = run.deploy
                rss = d.get("max_rss_kib")
                rows.append(
                    {
                        "agent": agent,
                        "runtime": runtime,
                        "exit": d.get("exit_code"),
                        "fault": d.get("fault"),
                        "active": d.get("active_ticks"),
                        "incomplete": d.get("incomplete_ticks"),
                        "jitter": [_ms(d.get("jitter_s", {}), "p50"), _ms(d.get("jitter_s", {}), "p99")],
                        "latency": [_ms(d.get("latency_s", {}), "p50"), _ms(d.get("latency_s", {}), "p99")],
                        "exec": [_ms(d.get("exec_s", {}), "p50"), _ms(d.get("exec_s", {}), "p99")],
                        "wake_p99": _ms(d.get("wake_s", {}), "p99"),
                        # Rust: its own VmHWM. Python: the largest child so far (car or host; both Python).
                        "rss_mib": (rss / 1024) if rss else (max(before, after) / 1024),
                        "rss_kind": "VmHWM" if rss else "max child",
                    }
                )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"\ndeploy loop at 100 Hz vs taps sim-car over the socketcand hub, {args.duration:g} s ACTIVE per session "
        f"({platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load {load:.2f}, "
        f"SCHED_FIFO {args.rt_priority or 'off'}); times in ms over the controller's ticks"
    )
    head = (
        f"{'agent':6} {'runtime':8} {'exec p50':>8} {'p99':>7} {'jitter p50':>10} {'p99':>7} {'latency p50':>11} "
        f"{'p99':>7} {'wake p99':>8} {'RSS MiB':>8} {'ACTIVE':>6} {'incompl.':>8} {'exit':>4} {'fault':>6}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        f = lambda v: f"{v:.3f}"  # noqa: E731
        print(
            f"{r['agent']:6} {r['runtime']:8} {f(r['exec'][0]):>8} {f(r['exec'][1]):>7} {f(r['jitter'][0]):>10} "
            f"{f(r['jitter'][1]):>7} {f(r['latency'][0]):>11} {f(r['latency'][1]):>7} {f(r['wake_p99']):>8} "
            f"{r['rss_mib']:>8.1f} {r['active']!s:>6} {r['incomplete']!s:>8} {r['exit']!s:>4} {r['fault']!s:>6}"
        )
    by = {(r["agent"], r["runtime"]): r for r in rows}
    for agent in args.agents.split(","):
        py, rs = by.get((agent, "python")), by.get((agent, "rust"))
        if py and rs and rs["exec"][1] > 0:
            print(
                f"{agent}: execution p99 Python/Rust = {py['exec'][1] / rs['exec'][1]:.1f}x, "
                f"jitter p99 {py['jitter'][1] / max(rs['jitter'][1], 1e-9):.1f}x, "
                f"latency p99 {py['latency'][1] / max(rs['latency'][1], 1e-9):.1f}x"
            )
    if binary is not None:
        print(f"binary {binary}: {binary.stat().st_size / 2**20:.2f} MiB")
    print(
        "goals: execution p99 ≤ 0.1 ms (LQR) / ≤ 0.3 ms (MPC), jitter p99 ≤ 1 ms (SCHED_FIFO), latency p99 ≤ 1 ms"
    )
    if args.json:
        out = {"rows": rows, "binary": str(binary) if binary else None}
        if binary is not None:
            out["binary_bytes"] = binary.stat().st_size
        Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
