"""A stand-in for a lab's own tracker export: ETH/UCY recordings rewritten as 10 Hz millimetre CSVs.

The README's "Your own data" walk-through starts from a CSV as a tracking system writes it. This
script makes one from the shared recordings, so the walk-through runs anywhere the data is: every
track linearly interpolated onto a 10 Hz grid (only between annotations 0.4 s apart, so gaps stay
gaps), positions in millimetres, columns in another order with other names::

    stamp,person,px_mm,py_mm
    0.400000,1,1250.300000,8831.000000

Usage::

    GSC_DATA_ROOT=... python benchmarks/lab_csv.py --out lab            # zara1, zara2, zara3
    GSC_DATA_ROOT=... python benchmarks/lab_csv.py --out lab --scenes zara1 hotel

Read back with ``unit_scale: 0.001`` and ``reader: {columns: {t: stamp, agent: person, x: px_mm,
y: py_mm}}``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gsc_torch.data import find_data_root, load_scene, resample_recording
from gsc_torch.io import atomic_write


def write_lab_csv(rec, path: Path, rate: float = 10.0) -> int:
    """Write ``rec`` at ``rate`` Hz in millimetres; returns the rows written."""
    fine, _ = resample_recording(rec, 1.0 / rate, max_gap=0.45)  # bridges one annotation step, never a gap
    order = {aid: i for i, aid in enumerate(rec.tracks)}
    rows = sorted(
        (
            (float(t), aid.split("#")[0], 1000.0 * float(x), 1000.0 * float(y))
            for aid, tr in fine.tracks.items()
            for t, (x, y) in zip(tr.t, tr.xy)
        ),
        key=lambda r: (round(r[0], 6), order[r[1]]),
    )
    text = "stamp,person,px_mm,py_mm\n" + "".join(f"{t:.6f},{a},{x:.6f},{y:.6f}\n" for t, a, x, y in rows)
    atomic_write(path, text)
    return len(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="lab", help="folder to write <recording>.csv into")
    ap.add_argument("--scenes", nargs="+", default=["zara1", "zara2", "zara3"])
    ap.add_argument("--rate", type=float, default=10.0, help="samples per second")
    args = ap.parse_args(argv)
    root = find_data_root()
    if root is None:
        print("ETH/UCY data not found: set GSC_DATA_ROOT to the folder holding eth_ucy/", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for scene in args.scenes:
        for rec in load_scene(scene, root):
            path = out / f"{rec.name.split('/')[-1]}.csv"
            n = write_lab_csv(rec, path, args.rate)
            print(f"{path}: {len(rec.tracks)} tracks, {n} rows at {args.rate:g} Hz, millimetres")
    return 0


if __name__ == "__main__":
    sys.exit(main())
