"""Real recordings rewritten as a user's logs (other rate, units, column order, format), for
round-trip tests: what is read back must give the native windows."""

from __future__ import annotations

import json
from pathlib import Path

from gsc_torch.data import Recording


def zara_as_lab_csv(path: Path, rec: Recording) -> None:
    """``rec`` at 10 Hz (linear between annotations 0.4 s apart), millimetres, columns y, id, stamp, x."""
    rows = []
    order = {aid: i for i, aid in enumerate(rec.tracks)}  # ties in time keep the file's agent order
    for aid, tr in rec.tracks.items():
        t, xy = tr.t, tr.xy
        for k in range(len(t)):
            rows.append((t[k], aid, xy[k, 0], xy[k, 1]))
            if k + 1 < len(t) and abs(t[k + 1] - t[k] - 0.4) < 1e-6:
                for f in (0.25, 0.5, 0.75):
                    p = xy[k] + f * (xy[k + 1] - xy[k])
                    rows.append((t[k] + f * 0.4, aid, p[0], p[1]))
    rows.sort(key=lambda r: (r[0], order[r[1]]))
    with open(path, "w") as f:
        f.write("py_mm,person,stamp,px_mm\n")
        for t, aid, x, y in rows:
            f.write(f"{1000 * y:.6f},{aid},{t:.6f},{1000 * x:.6f}\n")


def as_trajnetpp(path: Path, rec: Recording) -> None:
    """``rec`` as TrajNet++ ndjson: frame ids step by 1 every 0.4 s, one scene line per track."""
    rows = []
    order = {aid: i for i, aid in enumerate(rec.tracks)}
    for aid, tr in rec.tracks.items():
        for t, (x, y) in zip(tr.t, tr.xy):
            rows.append((int(round(t / 0.4)), aid, float(x), float(y)))
    rows.sort(key=lambda r: (r[0], order[r[1]]))
    with open(path, "w") as f:
        for i, (aid, tr) in enumerate(rec.tracks.items()):
            s, e = int(round(tr.t[0] / 0.4)), int(round(tr.t[-1] / 0.4))
            f.write(json.dumps({"scene": {"id": i, "p": aid, "s": s, "e": e, "fps": 2.5}}) + "\n")
        for fr, aid, x, y in rows:
            f.write(json.dumps({"track": {"f": fr, "p": aid, "x": x, "y": y}}) + "\n")
