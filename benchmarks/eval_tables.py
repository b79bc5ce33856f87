"""Print the README's crowd-evaluation tables from finished ``gsc-eval`` run folders.

    python benchmarks/eval_tables.py runs/bench_crowd_all            # headline: per scene + pooled
    python benchmarks/eval_tables.py runs/crowd_ablations --pooled   # one pooled row per scenario

Reads ``<run>/summary.json`` (written by ``gsc-eval``; every number there is a function of the
records in ``episodes.jsonl``) and prints Markdown: C_CSC, C_GSC, the paired difference with its
pedestrian-clustered 95 % interval and the exact McNemar p-value, excess collisions, freezes,
GSC's stops, μ, and the share of episodes with both beliefs multimodal.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from gsc_torch.evaluation.summary import goal_label


def _p(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:.1f}"


def _d(d: dict) -> str:
    return f"{100 * d['diff']:+.1f} [{100 * d['low']:+.1f}, {100 * d['high']:+.1f}]"


def _pv(d: dict) -> str:
    p = d.get("p_value")
    return "–" if p is None else (f"{p:.2g}" if p >= 1e-4 else "<1e-4")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run folders")
    ap.add_argument("--pooled", action="store_true", help="only the pooled (or single-scene) row of each scenario")
    ap.add_argument("--subset", default=None, help="'all' or 'both multimodal' (default: both)")
    ap.add_argument(
        "--deviation",
        action="store_true",
        help="excess-collision rate by quartile of μ (distance to the human's path), per arbiter, from episodes.jsonl",
    )
    args = ap.parse_args(argv)
    if args.deviation:
        return _deviation(args.runs)
    print(
        "| scenario | scene | subset | robot goal | episodes (pedestrians) | C_CSC % | C_GSC % | Δ pts [95% CI] | p "
        "| excess coll. CSC / GSC % | freeze CSC / GSC % | GSC stops % | μ CSC / GSC (m) | both multimodal % |"
    )
    print("|" + "---|" * 14)
    for run in args.runs:
        tables = json.loads((Path(run) / "summary.json").read_text())
        rows = tables.get("headline") or []
        if args.subset:
            rows = [r for r in rows if r["subset"] == args.subset]
        if args.pooled:
            pooled = {(r["scenario"], r["subset"]) for r in rows if r["scene"] == "pooled"}
            rows = [r for r in rows if r["scene"] == "pooled" or (r["scenario"], r["subset"]) not in pooled]
        for r in rows:
            f, x, z, m = r["failure"], r["excess_collision"], r["freeze"], r["mean_dist_human"]
            goal = goal_label(r)
            print(
                f"| {r['scenario']} | {r['scene']} | {r['subset']} | {goal} | {r['n']} ({r['pedestrians']}) | {_p(f['mean_a'])} "
                f"| {_p(f['mean_b'])} | {_d(f)} | {_pv(f)} | {_p(x['mean_a'])} / {_p(x['mean_b'])} | {_p(z['mean_a'])} / {_p(z['mean_b'])} "
                f"| {_p(r['gsc_stop'])} | {m['mean_a']:.2f} / {m['mean_b']:.2f} | {_p(r['both_multimodal'])} |"
            )
    return 0


def _deviation(runs: list[str]) -> int:
    """Against a replayed crowd, how collisions grow with the distance to the recorded path."""
    print("| run | arbiter | excess collision % by quartile of μ (Q1 closest … Q4 farthest) | mean μ per quartile (m) |")
    print("|---|---|---|---|")
    for run in runs:
        by: dict[str, list[tuple[float, bool]]] = {}
        with open(Path(run) / "episodes.jsonl") as f:
            for line in f:
                r = json.loads(line)
                if r["arbiter"] != "human_recorded" and r.get("mean_dist_human") is not None:
                    by.setdefault(r["arbiter"], []).append((r["mean_dist_human"], bool(r["excess_collision"])))
        for arb, xs in by.items():
            xs.sort()
            n = len(xs)
            q = [xs[i * n // 4 : (i + 1) * n // 4] for i in range(4)]
            rates = " / ".join(f"{100 * sum(c for _, c in b) / len(b):.1f}" for b in q)
            mus = " / ".join(f"{sum(m for m, _ in b) / len(b):.2f}" for b in q)
            print(f"| {Path(run).name} | {arb} | {rates} | {mus} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
