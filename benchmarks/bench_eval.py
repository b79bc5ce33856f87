"""Benchmark: the full five-scene crowd replay (every arbiter), timed end to end.

    GSC_DATA_ROOT=<folder holding eth_ucy/> python benchmarks/bench_eval.py
    python benchmarks/bench_eval.py --config configs/crowd_all.yaml --run_dir runs/bench_crowd_all

Runs ``gsc-eval`` on the config in a fresh run folder (removed first, so nothing is resumed),
then prints the wall time (process start to summary, data loading and models included), the
episode count per scene, the iterations of every mode search the arbiters ran (per searched start:
median, mean, max and the share at the cap; :func:`gsc_torch.modes.record_iterations`) and the
paired CSC-vs-GSC headline table of the summary.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(REPO / "configs" / "crowd_all.yaml"))
    ap.add_argument("--run_dir", default=str(REPO / "runs" / "bench_crowd_all"))
    ap.add_argument("--processes", type=int, default=1, help="num_processes of the run")
    ap.add_argument("--plots", action="store_true", help="also draw the plots (not timed separately)")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    from gsc_torch.evaluation.cli import build_evaluation

    run_dir = Path(args.run_dir)
    shutil.rmtree(run_dir, ignore_errors=True)
    ev = build_evaluation(
        [
            "--config",
            args.config,
            "--run_dir",
            str(run_dir),
            "--num_processes",
            str(args.processes),
            "--plots",
            str(args.plots).lower(),
            "--progress",
            "true",
        ]
    )
    from gsc_torch.modes import record_iterations

    with record_iterations() as searches:
        out = ev.run()
    wall = time.perf_counter() - t0
    iterations = mode_search_iterations(searches) if args.processes == 1 else None

    per_scene = Counter(r["scene"] for r in out["records"] if r["arbiter"] == "human_recorded")
    print(f"config: {Path(args.config).name}   processes: {args.processes}   arbiters: {', '.join(ev.arbiters)}")
    print(f"episodes per scene: {dict(per_scene)}   total: {sum(per_scene.values())}")
    print(f"wall time: {wall:.1f} s (imports, data, models, arbitration, records, summary)")
    if iterations is not None:
        print(
            "mode search (every GSC call, per searched start): {starts:,} starts, iterations median {median:.0f}, "
            "mean {mean:.2f}, max {max:.0f}, at the cap {at_cap_percent:.2f} %".format(**iterations)
        )
    print()
    print(out["headline"])
    bench = {"wall_seconds": wall, "episodes": dict(per_scene), "mode_search_iterations": iterations}
    (run_dir / "bench.json").write_text(json.dumps(bench, indent=1))
    return 0


def mode_search_iterations(searches: list[tuple[torch.Tensor, int]]) -> dict[str, float] | None:
    """Median, mean and max iterations per searched start, and the share that reached the cap."""
    import torch

    if not searches:
        return None
    counts = torch.cat([c for c, _ in searches]).double()
    caps = torch.cat([torch.full((c.numel(),), float(m), dtype=torch.float64) for c, m in searches])
    if counts.numel() == 0:
        return None
    return {
        "starts": int(counts.numel()),
        "median": float(counts.median()),
        "mean": float(counts.mean()),
        "max": float(counts.max()),
        "at_cap_percent": 100.0 * float((counts >= caps).double().mean()),
    }


if __name__ == "__main__":
    sys.exit(main())
