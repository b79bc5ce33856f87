"""PNG plots of a run (matplotlib, ``Agg`` backend: no display needed).

* ``scene_<scenario>_<i>.png`` — as Fig. 5 / Fig. 7: obstacles and people, both agents' modes
  (line opacity = weight), GSC's kept joint modes, every arbiter's shared path, the human's
  path, start and goal. The examples are re-built from their episode ids (preferring ambiguous
  episodes where the baseline failed and GSC did not), so plots work on a resumed run too.
* ``metrics_<scenario>.png`` — collision, deadlock and failure rates (95% Wilson intervals) and
  μ distance to the human (95% intervals) per arbiter, ambiguous vs unambiguous episodes.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import matplotlib

matplotlib.use("Agg")  # set explicitly: never a GUI backend
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from .. import GSCArbiter, unflatten_trajectory  # noqa: E402
from .summary import GroupStats  # noqa: E402

if TYPE_CHECKING:
    from .runner import Evaluation

__all__ = ["draw_all", "plot_scene", "plot_metrics", "pick_examples"]

_COLOURS = ["tab:green", "tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan"]


def pick_examples(records: Sequence[dict[str, Any]], scenario: str, gsc: str | None, baseline: str | None, n: int) -> list[str]:
    """Episode keys worth drawing: ambiguous with a baseline failure GSC avoided, then ambiguous, then any."""
    by_ep: dict[str, dict[str, dict]] = {}
    for r in records:
        if r["scenario"] == scenario:
            by_ep.setdefault(r["episode"], {})[r["arbiter"]] = r

    def fail(r: dict | None) -> bool:
        return bool(r and (r["collision"] or r["deadlock"]))

    def rank(item: tuple[str, dict]) -> tuple:
        _, arbs = item
        any_r = next(iter(arbs.values()))
        return (
            not (fail(arbs.get(baseline)) and not fail(arbs.get(gsc))),
            not any_r["ambiguous"],
            not fail(arbs.get(baseline)),
        )

    items = sorted(by_ep.items(), key=rank)
    return [k for k, _ in items[:n]]


def plot_scene(batch: Any, rollouts: dict[str, Any], title: str, path: Path, gsc_name: str | None = None) -> None:
    """Draw episode 0 of ``batch`` with the arbiters' ``rollouts`` (name -> Rollout)."""
    fig, ax = plt.subplots(figsize=(9.0, 6.4))
    start, goal = batch.start[0].tolist(), batch.goal[0].tolist()
    if batch.obstacles is not None:
        for (x, y), r in zip(batch.obstacles[0].tolist(), batch.obstacle_radii[0].tolist()):
            if math.isfinite(x):
                ax.add_patch(plt.Circle((x, y), r, color="0.35", alpha=0.8, zorder=2))
    if batch.people is not None and batch.people.shape[2]:
        ppl = batch.people[0]  # T+1 M 2
        for m in range(ppl.shape[1]):
            tr = ppl[:, m]
            ok = torch.isfinite(tr).all(-1)
            if ok.any():
                ax.plot(tr[ok, 0], tr[ok, 1], color="0.6", lw=0.8, zorder=1)
                first = tr[ok][0]
                ax.add_patch(plt.Circle(first.tolist(), 0.2, color="0.5", alpha=0.6, zorder=2))
    for who, mix, colour, ls in (("human", batch.human, "black", "--"), ("robot", batch.robot, "tab:red", ":")):
        paths = unflatten_trajectory(mix.loc[0])
        for k, (w, ok) in enumerate(zip(mix.weights[0].tolist(), torch.isfinite(mix.logits[0]).tolist())):
            if not ok:
                continue
            p = torch.cat([batch.start[0][None], paths[k]])
            ax.plot(p[:, 0], p[:, 1], ls, color=colour, lw=1.5, alpha=0.25 + 0.75 * w, zorder=3,
                    label=f"{who} mode {k} (w={w:.2f})")
    if gsc_name in rollouts and rollouts[gsc_name].result is not None:
        joint = rollouts[gsc_name].result.joint
        jp = unflatten_trajectory(joint.loc[0])
        finite = torch.isfinite(joint.logits[0])
        wj = torch.softmax(joint.logits[0].masked_fill(~finite, float("-inf")), -1) if finite.any() else None
        for k in range(jp.shape[0]):
            if finite[k] and wj is not None:
                p = torch.cat([batch.start[0][None], jp[k]])
                ax.plot(p[:, 0], p[:, 1], "-", color="tab:green", lw=6, alpha=0.12 + 0.3 * float(wj[k]), zorder=3,
                        label=f"GSC kept joint mode {k} (w={float(wj[k]):.2f})")
    ref = batch.reference[0]
    ax.plot(ref[:, 0], ref[:, 1], "-", color="black", lw=1.0, alpha=0.7, zorder=4, label="human path")
    for i, (name, ro) in enumerate(rollouts.items()):
        p = ro.path[0]
        stop = bool(ro.stop[0])
        ax.plot(p[:, 0], p[:, 1], "-o", ms=2.5, color=_COLOURS[i % len(_COLOURS)], lw=2.2, zorder=5,
                label=f"{name}" + (" (stop)" if stop else ""))
    ax.plot(*start, "ks", ms=7, zorder=6, label="start")
    ax.plot(*goal, "k*", ms=11, zorder=6, label="goal")
    # frame the episode: its paths and modes, plus a margin (the rest of the crowd is clipped)
    pts = [batch.reference[0], batch.start[0][None], batch.goal[0][None]] + [ro.path[0] for ro in rollouts.values()]
    pts += [unflatten_trajectory(m.loc[0])[torch.isfinite(m.logits[0])].reshape(-1, 2) for m in (batch.human, batch.robot)]
    allp = torch.cat([p.reshape(-1, 2) for p in pts])
    allp = allp[torch.isfinite(allp).all(-1)]
    lo, hi = allp.amin(0) - 2.0, allp.amax(0) + 2.0
    centre, half = (lo + hi) / 2, float((hi - lo).max()) / 2
    ax.set_xlim(float(centre[0]) - half, float(centre[0]) + half)
    ax.set_ylim(float(centre[1]) - half, float(centre[1]) + half)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, framealpha=0.9)
    ax.grid(alpha=0.2)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_metrics(stats: Sequence[GroupStats], scenario: str, path: Path) -> bool:
    """Bar charts of the scenario's overall (scene ``all`` if several) metrics per arbiter."""
    rows = [g for g in stats if g.scenario == scenario]
    scenes = {g.scene for g in rows}
    scene = "all" if "all" in scenes else next(iter(scenes), None)
    rows = [g for g in rows if g.scene == scene and g.ambiguity != "all"]
    if not rows:
        return False
    arbs = list(dict.fromkeys(g.arbiter for g in rows))
    ambs = [a for a in ("ambiguous", "unambiguous") if any(g.ambiguity == a for g in rows)]
    by = {(g.arbiter, g.ambiguity): g for g in rows}
    panels = [("collision", "collision rate"), ("deadlock", "deadlock rate"), ("failure", "collision or deadlock"), ("mean_dist", "μ distance to human (m)")]
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.8))
    width = 0.8 / max(len(ambs), 1)
    for ax, (field, label) in zip(axes, panels):
        for j, amb in enumerate(ambs):
            xs, ys, lo, hi = [], [], [], []
            for i, a in enumerate(arbs):
                g = by.get((a, amb))
                if g is None or g.n == 0:
                    continue
                if field == "mean_dist":
                    m, h = g.mean_dist
                    if not math.isfinite(m):
                        continue
                    h = h if math.isfinite(h) else 0.0
                    y, l, u = m, h, h
                else:
                    k, cl, ch = getattr(g, field)
                    y = k / g.n
                    l, u = y - cl, ch - y
                xs.append(i + (j - (len(ambs) - 1) / 2) * width)
                ys.append(y)
                lo.append(max(l, 0.0))
                hi.append(max(u, 0.0))
            ax.bar(xs, ys, width=width, yerr=[lo, hi], capsize=2, label=amb, alpha=0.85)
        ax.set_xticks(range(len(arbs)))
        ax.set_xticklabels(arbs, rotation=35, ha="right", fontsize=7)
        ax.set_title(label, fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{scenario} ({scene})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def draw_all(ev: "Evaluation", records: Sequence[dict[str, Any]], stats: Sequence[GroupStats], out: Path) -> list[str]:
    """Every plot of a run into ``out``; returns the file names."""
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for scenario in ev.scenarios:
        if plot_metrics(stats, scenario.name, out / f"metrics_{scenario.name}.png"):
            files.append(f"metrics_{scenario.name}.png")
        keys = pick_examples(records, scenario.name, ev.gsc, ev.baseline, ev.plot_examples)
        ev.setup()
        specs = {s.key: s for s in ev._episodes[scenario.name]}
        for i, key in enumerate(keys):
            batch = scenario.build([specs[key]])
            rollouts = {name: scenario.rollout(batch, arb) for name, arb in ev.arbiters.items()}
            recs = {r["arbiter"]: r for r in records if r["episode"] == key}
            status = [
                f"{n}: {'collision' if r['collision'] else ('deadlock' if r['deadlock'] else 'ok')}"
                for n, r in recs.items() if n in ev.arbiters
            ]
            title = "\n".join([key] + [", ".join(status[j : j + 3]) for j in range(0, len(status), 3)])
            name = f"scene_{scenario.name}_{i}.png"
            plot_scene(batch, rollouts, title, out / name, gsc_name=ev.gsc if isinstance(ev.arbiters.get(ev.gsc or ""), GSCArbiter) else None)
            files.append(name)
    return files
