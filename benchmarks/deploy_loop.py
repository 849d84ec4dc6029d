"""Deploy-loop timing: ``taps deploy`` with MPC at 100 Hz against ``taps sim-car``.

Two transports: python-can's in-process virtual bus (deploy loop and car in two
threads of one process) and a socketcand hub on 127.0.0.1 (deploy and car in two
processes). Prints period jitter, sensor→command latency, the host's execution
time and the MPC's own compute time, p50/p99. Goals: p99 jitter < 1 ms, p99
latency < 2 ms.

    .venv/bin/python benchmarks/deploy_loop.py [--duration 10] [--agent mpc] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
from pathlib import Path

import numpy as np
from taps_gym.deploy.harness import run_closed_loop
from taps_gym.deploy.mcaplog import read_log


def _p(values: list[float] | np.ndarray) -> tuple[float, float]:
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    return (
        (float(np.percentile(a, 50)), float(np.percentile(a, 99))) if a.size else (float("nan"), float("nan"))
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="ACTIVE seconds per transport")
    ap.add_argument("--agent", default="mpc")
    ap.add_argument("--reference", default="step")
    ap.add_argument("--road", default="single-side")
    ap.add_argument("--transports", default="virtual,socketcand")
    ap.add_argument("--json", default="", help="write the results as JSON")
    ap.add_argument(
        "--rt-priority", type=int, default=0, help="SCHED_FIFO priority of deploy and car (0: normal)"
    )
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for transport in args.transports.split(","):
            run = run_closed_loop(
                transport, Path(tmp), agent=args.agent, reference=args.reference, road=args.road,
                duration=args.duration, car_log=False, timeout=args.duration + 60, rt_priority=args.rt_priority,
            )  # fmt: skip
            d = run.deploy
            data = read_log(run.deploy_log) if run.deploy_log else None
            timing = [m for _, m in data["/timing"]] if data else []
            active_ticks = (
                {m["tick"] for _, m in data["/command/supervised"] if m["state"] == "ACTIVE"}
                if data
                else set()
            )
            periods = [
                abs(m["period_s"] - 0.01)
                for m in timing
                if m["period_s"] is not None and m["tick"] in active_ticks
            ]
            lat = [m["latency_s"] for m in timing if m["latency_s"] is not None and m["tick"] in active_ticks]
            exe = [m["exec_s"] for m in timing if m["tick"] in active_ticks]
            comp = [m["compute_s"] for _, m in data["/command/agent"]] if data else []
            wake = d.get("wake_s", {})
            rows.append(
                {
                    "transport": transport,
                    "ticks": d.get("ticks"),
                    "active": d.get("active_ticks"),
                    "incomplete": d.get("incomplete_ticks"),
                    "exit": d.get("exit_code"),
                    "fault": d.get("fault"),
                    "jitter": _p(periods),
                    "latency": _p(lat),
                    "exec": _p(exe),
                    "agent": _p(comp),
                    "wake_p99": wake.get("p99", float("nan")),
                    "stale": run.car.get("stale_ticks"),
                }
            )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"\ndeploy loop, {args.agent} at 100 Hz, {args.duration:g} s ACTIVE per transport "
        f"({platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load {load:.2f}, "
        f"SCHED_FIFO {args.rt_priority or 'off'}); times in ms over ACTIVE ticks"
    )
    head = (
        f"{'transport':11} {'jitter p50':>10} {'p99':>7} {'latency p50':>11} {'p99':>7} {'exec p50':>8} {'p99':>7} "
        f"{'agent p50':>9} {'p99':>7} {'wake p99':>8} {'ticks':>6} {'incompl.':>8} {'car stale':>9} {'fault':>8}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        f = lambda v: f"{v * 1e3:.3f}"  # noqa: E731
        print(
            f"{r['transport']:11} {f(r['jitter'][0]):>10} {f(r['jitter'][1]):>7} {f(r['latency'][0]):>11} "
            f"{f(r['latency'][1]):>7} {f(r['exec'][0]):>8} {f(r['exec'][1]):>7} {f(r['agent'][0]):>9} {f(r['agent'][1]):>7} "
            f"{f(r['wake_p99']):>8} {r['ticks']!s:>6} {r['incomplete']!s:>8} {r['stale']!s:>9} {r['fault']!s:>8}"
        )
    print("goals: p99 jitter < 1 ms, p99 latency < 2 ms")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
