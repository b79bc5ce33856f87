"""A synthetic plaza in the ETH/UCY file layout, for crowd tests that must run without the data.

Walkers enter through one of four doors at staggered times and cross to another door, with a
smooth lateral bend and some walking in pairs, written as ``frame id x y`` (0.4 s = 10 frames at
0.04 s per frame) into ``<root>/eth_ucy/processed/crowds_zara01.txt`` (read as scene ``zara1``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

DOORS = np.array([[0.0, 5.0], [14.0, 5.0], [7.0, 0.0], [7.0, 10.0]])


def write_plaza(root: Path, walkers: int = 80, duration: float = 240.0, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    rows = []
    pid = 0
    for w in range(walkers):
        t_start = duration * w / walkers
        a, b = rng.choice(4, size=2, replace=False)
        p0, p1 = DOORS[a] + rng.normal(0, 0.5, 2), DOORS[b] + rng.normal(0, 0.5, 2)
        speed = rng.uniform(0.9, 1.5)
        n = int(np.linalg.norm(p1 - p0) / (speed * 0.4)) + 1
        s = np.linspace(0.0, 1.0, n)
        normal = np.array([-(p1 - p0)[1], (p1 - p0)[0]]) / np.linalg.norm(p1 - p0)
        bend = rng.normal(0, 1.0) * np.sin(np.pi * s)
        xy = p0 + s[:, None] * (p1 - p0) + bend[:, None] * normal
        companions = [xy] + ([xy + 0.5 * normal] if rng.random() < 0.25 else [])
        for path in companions:
            pid += 1
            f0 = int(round(t_start / 0.4)) * 10
            for k, (x, y) in enumerate(path):
                rows.append((f0 + 10 * k, pid, x, y))
    rows.sort()
    out = root / "eth_ucy" / "processed"
    out.mkdir(parents=True, exist_ok=True)
    path = out / "crowds_zara01.txt"
    path.write_text("".join(f"{f}\t{i}\t{x:.4f}\t{y:.4f}\n" for f, i, x, y in rows))
    return root
