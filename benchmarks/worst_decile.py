"""Worst-decile J/J_passive from a leaderboard's per-seed results (the robustness track's tail).

The leaderboard's ``J_worst_decile`` is the mean J of the worst 10 % of seeds (at least one).
This script normalizes first: for every agent, scenario and seed it takes J / J_passive of the
same seed (the same road and the same randomized car), then the mean of the worst
``ceil(10 %)`` of those ratios per scenario. "overall" is the mean of the per-scenario values
(as the leaderboard's mean J/J_passive is the mean of the per-scenario means), and "pooled" is
the mean of the worst 10 % of all (scenario, seed) ratios together. The table's first number
is the leaderboard's own J_norm (mean J / mean J_passive). It also lists the scenarios where
an agent's J_norm is not below 1, and per scenario how many seeds are not below 1.

    python benchmarks/worst_decile.py runs/lb-rob1/leaderboard.json
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np


def worst_mean(values: np.ndarray) -> float:
    """Mean of the largest ``ceil(10 %)`` of ``values`` (at least one)."""
    k = max(1, math.ceil(0.1 * values.size))
    return float(np.sort(values)[::-1][:k].mean())


def _seeds(row: dict) -> list[int]:
    """The row's seeds (the JSON stores them as a list or as a space-separated string)."""
    seeds = row["seeds"]
    return [int(v) for v in (seeds.split() if isinstance(seeds, str) else seeds)]


def tails(rows: list[dict]) -> dict[str, dict[str, dict[str, Any]]]:
    """Per agent and scenario: mean and worst-decile J/J_passive over seeds (the passive row's seeds)."""
    passive = {
        r["scenario"]: dict(zip(_seeds(r), r["J_per_seed"], strict=True))
        for r in rows
        if r["agent"] == "passive"
    }
    if not passive:
        raise SystemExit("the leaderboard has no `passive` rows to normalize by")
    out: dict[str, dict[str, dict[str, Any]]] = defaultdict(dict)
    for r in rows:
        ref = passive[r["scenario"]]
        ratio = np.array([j / ref[s] for s, j in zip(_seeds(r), r["J_per_seed"], strict=True)])
        out[r["agent"]][r["scenario"]] = {
            "J_norm": float(r["J_norm"]),  # the leaderboard's: mean J / mean J_passive
            "mean": float(ratio.mean()),
            "worst": worst_mean(ratio),
            "ratios": ratio,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("leaderboard", type=Path, help="leaderboard.json written by `taps leaderboard`")
    args = ap.parse_args()
    rows = json.loads(args.leaderboard.read_text())["rows"]
    t = tails(rows)
    agents = list(t)
    scenarios = list(t[agents[0]])
    agents = [a for a in agents if a != "passive"]
    print(
        "J/J_passive: the leaderboard's mean J / mean J_passive, then the worst decile of the per-seed"
        " J/J_passive (mean of the worst ceil(10 %) of seeds)\n"
    )
    print("| scenario | " + " | ".join(agents) + " |")
    print("|---|" + "---:|" * len(agents))
    for s in scenarios:
        cells = [f"{t[a][s]['J_norm']:.3g} / {t[a][s]['worst']:.3g}" for a in agents]
        print(f"| {s} | " + " | ".join(cells) + " |")
    overall = [np.mean([t[a][s]["J_norm"] for s in scenarios]) for a in agents]
    worst = [np.mean([t[a][s]["worst"] for s in scenarios]) for a in agents]
    per_seed = [np.mean([t[a][s]["mean"] for s in scenarios]) for a in agents]
    pooled = [worst_mean(np.concatenate([t[a][s]["ratios"] for s in scenarios])) for a in agents]
    print(
        "| **mean over scenarios** | "
        + " | ".join(f"**{m:.3g} / {w:.3g}**" for m, w in zip(overall, worst, strict=True))
        + " |"
    )
    print("| mean of the per-seed J/J_passive | " + " | ".join(f"{p:.3g}" for p in per_seed) + " |")
    print("| pooled worst 10 % of all (scenario, seed) | " + " | ".join(f"{p:.3g}" for p in pooled) + " |")
    print()
    for a in agents:
        bad = [f"{s} ({t[a][s]['J_norm']:.3g})" for s in scenarios if t[a][s]["J_norm"] >= 1.0]
        print(f"{a}: mean J/J_passive >= 1 in " + (", ".join(bad) if bad else "no scenario"))
        seeds = [f"{s} {int((t[a][s]['ratios'] >= 1.0).sum())}/{t[a][s]['ratios'].size}" for s in scenarios]
        seeds = [c for c in seeds if not c.split()[-1].startswith("0/")]
        print(f"{a}: seeds with J/J_passive >= 1: " + (", ".join(seeds) if seeds else "none"))


if __name__ == "__main__":
    main()
