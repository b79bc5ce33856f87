"""Is there a neighbour signal the human belief misses? A check on the shipped leave-one-scene-out checkpoints.

For up to ``--windows`` windows of each held-out ETH/UCY scene (seeded sample; walkers faster than
0.5 m/s), the most likely mode's error at the horizon (true minus predicted end point) is split into
along-track and lateral parts in the walker's heading frame. Each window's nearest *threat* is the
neighbour (seen at ``t0 - dt`` and ``t0``, both at constant velocity) with the smallest distance of
closest approach within the horizon. If walkers steer away from threats, the lateral error times
the sign of the threat's current side is negative (away from it) and large against the error's
spread; the along-track error shows whether they slow down for it.

Usage::

    GSC_DATA_ROOT=/path/to/data python benchmarks/neighbour_signal.py [--scenes zara1 zara2]
"""

from __future__ import annotations

import math
import sys
import time

import torch
from _diagnosis import resolve_data_root, scene_parser


def nearest_threat(rec, agent: str, t0: float, dt: float, p: torch.Tensor, v: torch.Tensor, horizon_s: float) -> tuple[float, float, float]:
    """``(distance of closest approach, lateral offset of that neighbour now, time of closest approach)``."""
    from gsc_torch.data import neighbours_at

    p1, ids1 = neighbours_at(rec, t0, exclude_agent=agent, return_ids=True)
    p0, ids0 = neighbours_at(rec, t0 - dt, exclude_agent=agent, return_ids=True)
    prev = {j: p0[n] for n, j in enumerate(ids0)}
    h = v / v.norm().clamp_min(1e-9)
    left = torch.stack([-h[1], h[0]])
    best = (math.inf, 0.0, 0.0)
    for n, j in enumerate(ids1):
        if j not in prev:
            continue
        dp, dv = p1[n] - p, (p1[n] - prev[j]) / dt - v
        ts = min(max(float(-(dp @ dv) / (dv @ dv).clamp_min(1e-9)), 0.0), horizon_s)
        d = float((dp + ts * dv).norm())
        if d < best[0]:
            best = (d, float(dp @ left), ts)
    return best


def main(argv: list[str] | None = None) -> int:
    p = scene_parser(__doc__, threads=False)
    p.add_argument("--windows", type=int, default=3000, help="windows sampled per scene (seeded)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    from gsc_torch.data import extract_windows, load_scene
    from gsc_torch.models import HumanIntentModel

    root = resolve_data_root(args.data_root)
    if root is None:
        return 2
    t_start = time.perf_counter()
    print("Neighbour signal in the most likely mode's end-point error (metres; windows faster than 0.5 m/s)")
    print("threat: nearest constant-velocity closest approach within the horizon, at time 0.4-4.8 s")
    print(f"{'scene':<7}{'threat':>9}{'n':>6}{'lat x side':>12}{'± se':>7}{'lat sd':>8}{'along':>8}{'along, none':>13}")
    for scene in args.scenes:
        model = HumanIntentModel.from_checkpoint(args.checkpoint.format(scene=scene))
        dt, T = model.dt, model.horizon
        items = []
        for rec in load_scene(scene, root):
            w = extract_windows(rec, model.obs_len, T, dt)
            items += [(rec, w.agent_ids[i], float(w.t0[i]), w.obs[i], w.fut[i]) for i in range(len(w))]
        pick = torch.randperm(len(items), generator=torch.Generator().manual_seed(args.seed))[: args.windows].tolist()
        obs = torch.stack([items[i][3] for i in pick]).to(torch.float64)
        fut = torch.stack([items[i][4] for i in pick]).to(torch.float64)
        with torch.no_grad():
            mix = model.predict(obs, T)
            fr = model.frame(obs)
        B = obs.shape[0]
        end = mix.loc.reshape(B, -1, 2, T)[torch.arange(B), mix.logits.argmax(-1), :, -1]  # B 2
        h = fr.velocity / fr.speed.clamp_min(1e-9)[:, None]
        left = torch.stack([-h[:, 1], h[:, 0]], -1)
        err = fut[:, -1] - end
        lat, along = (err * left).sum(-1), (err * h).sum(-1)
        threats = [
            nearest_threat(items[i][0], items[i][1], items[i][2], dt, obs[k, -1], (obs[k, -1] - obs[k, -2]) / dt, T * dt)
            for k, i in enumerate(pick)
        ]
        d = torch.tensor([t[0] for t in threats], dtype=torch.float64)
        side = torch.tensor([t[1] for t in threats], dtype=torch.float64)
        ts = torch.tensor([t[2] for t in threats], dtype=torch.float64)
        moving = fr.speed > 0.5
        none = moving & (d >= 2.0)
        for thr in (0.5, 1.0):
            sel = moving & (d < thr) & (ts > dt) & (ts < T * dt)
            n = int(sel.sum())
            if n < 20:
                print(f"{scene:<7}{f'<{thr} m':>9}{n:>6}  (too few)")
                continue
            x = lat[sel] * torch.sign(side[sel])
            print(
                f"{scene:<7}{f'<{thr} m':>9}{n:>6}{float(x.mean()):>+12.3f}{float(x.std() / math.sqrt(n)):>7.3f}"
                f"{float(lat[sel].std()):>8.3f}{float(along[sel].mean()):>+8.3f}{float(along[none].mean()):>+13.3f}"
            )
    print("lat x side < 0: walkers end further from the threat's side than predicted; 'along, none': windows without a threat within 2 m")
    print(f"torch {torch.__version__}; wall {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
