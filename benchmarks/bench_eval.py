"""Benchmark: the full five-scene crowd replay (every arbiter), timed end to end.

    GSC_DATA_ROOT=<folder holding eth_ucy/> python benchmarks/bench_eval.py
    python benchmarks/bench_eval.py --config configs/crowd_all.yaml --run_dir runs/bench_crowd_all

Runs ``gsc-eval`` on the config in a fresh run folder (removed first, so nothing is resumed),
then prints the wall time (process start to summary, data loading and models included), the
episode count per scene and the paired CSC-vs-GSC headline table of the summary.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from collections import Counter
from pathlib import Path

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
    out = ev.run()
    wall = time.perf_counter() - t0

    per_scene = Counter(r["scene"] for r in out["records"] if r["arbiter"] == "human_recorded")
    print(f"config: {Path(args.config).name}   processes: {args.processes}   arbiters: {', '.join(ev.arbiters)}")
    print(f"episodes per scene: {dict(per_scene)}   total: {sum(per_scene.values())}")
    print(f"wall time: {wall:.1f} s (imports, data, models, arbitration, records, summary)")
    print()
    print(out["headline"])
    (run_dir / "bench.json").write_text(json.dumps({"wall_seconds": wall, "episodes": dict(per_scene)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
