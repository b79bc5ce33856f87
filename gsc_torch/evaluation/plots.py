"""PNG plots of a run (matplotlib, ``Agg`` backend: no display needed).

* ``scene_<scenario>_<i>.png`` — as Fig. 5 / Fig. 7: obstacles and people, both agents' modes
  (line opacity = weight), GSC's kept joint modes, every arbiter's shared path, the human's
  path, start and goal. The examples are re-built from their episode ids (preferring ambiguous
  episodes where the baseline failed and GSC did not), so plots work on a resumed run too.
* ``metrics_<scenario>.png`` — failure, excess collision and freeze rates (pedestrian-clustered
  bootstrap intervals) and μ distance to the human per arbiter, pooled over the scenario's scenes.
* ``sweep_radius_<scenario>.png`` — ``C_CSC − C_GSC`` (collisions, raw and excess) against the
  collision radius, recomputed from the records.
* ``sweep_agreement.png`` / ``sweep_goal_noise.png`` — ``C_CSC − C_GSC`` against GSC's agreement
  level (one GSC arbiter per level) and against the robot's goal noise (one scenario per level),
  where a run has several of them (``configs/sweep.yaml``).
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

if TYPE_CHECKING:
    from .runner import Evaluation

__all__ = ["save_figure", "draw_all", "plot_scene", "plot_metrics", "plot_radius_sweep", "plot_parameter_sweep", "pick_examples"]

_COLOURS = ["tab:green", "tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan"]


def save_figure(fig: Any, path: Path, dpi: int = 110) -> None:
    """Lay out, write and close a figure (no figure stays open)."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def pick_examples(records: Sequence[dict[str, Any]], scenario: str, gsc: str | None, baseline: str | None, n: int) -> list[str]:
    """Episode keys worth drawing: ambiguous with a baseline failure GSC avoided, then ambiguous, then any."""
    by_ep: dict[str, dict[str, dict]] = {}
    for r in records:
        if r["scenario"] == scenario:
            by_ep.setdefault(r["episode"], {})[r["arbiter"]] = r

    def fail(r: dict | None) -> bool:
        return bool(r and r["failure"])

    def rank(item: tuple[str, dict]) -> tuple:
        _, arbs = item
        any_r = next(iter(arbs.values()))
        return (
            not (fail(arbs.get(baseline)) and not fail(arbs.get(gsc))),
            not any_r.get("both_multimodal"),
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
            ax.plot(p[:, 0], p[:, 1], ls, color=colour, lw=1.5, alpha=0.25 + 0.75 * w, zorder=3, label=f"{who} mode {k} (w={w:.2f})")
    if gsc_name in rollouts and rollouts[gsc_name].result is not None:
        joint = rollouts[gsc_name].result.joint
        jp = unflatten_trajectory(joint.loc[0])
        finite = torch.isfinite(joint.logits[0])
        wj = torch.softmax(joint.logits[0].masked_fill(~finite, float("-inf")), -1) if finite.any() else None
        for k in range(jp.shape[0]):
            if finite[k] and wj is not None:
                p = torch.cat([batch.start[0][None], jp[k]])
                ax.plot(
                    p[:, 0],
                    p[:, 1],
                    "-",
                    color="tab:green",
                    lw=6,
                    alpha=0.12 + 0.3 * float(wj[k]),
                    zorder=3,
                    label=f"GSC kept joint mode {k} (w={float(wj[k]):.2f})",
                )
    ref = batch.reference[0]
    ax.plot(ref[:, 0], ref[:, 1], "-", color="black", lw=1.0, alpha=0.7, zorder=4, label="human path")
    for i, (name, ro) in enumerate(rollouts.items()):
        p = ro.path[0]
        stop = bool(ro.stop[0])
        ax.plot(
            p[:, 0],
            p[:, 1],
            "-o",
            ms=2.5,
            color=_COLOURS[i % len(_COLOURS)],
            lw=2.2,
            zorder=5,
            label=f"{name}" + (" (stop)" if stop else ""),
        )
    goals = batch.extra.get("robot_goals") if isinstance(getattr(batch, "extra", None), dict) else None
    if isinstance(goals, torch.Tensor) and goals.dim() == 3:
        g = goals[0][torch.isfinite(goals[0]).all(-1)]
        if len(g):
            ax.plot(g[:, 0], g[:, 1], "^", color="tab:red", ms=7, zorder=6, alpha=0.8, label="robot's (sub-)goals")
    ax.plot(*start, "ks", ms=7, zorder=6, label="start")
    ax.plot(*goal, "k*", ms=11, zorder=6, label="destination")
    # frame the episode: its paths and modes, plus a margin (the rest of the crowd is clipped)
    pts = [batch.reference[0], batch.start[0][None]] + [ro.path[0] for ro in rollouts.values()]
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
    save_figure(fig, path, dpi=130)


def plot_metrics(tables: dict[str, Any], scenario: str, path: Path) -> bool:
    """Bar charts of the scenario's pooled metrics per arbiter (``tables["arbiters"]``)."""
    rows = [r for r in tables.get("arbiters", []) if r["scenario"] == scenario]
    if not rows:
        return False
    panels = [
        ("failure", "failure (excess collision or freeze)"),
        ("excess_collision", "excess collision"),
        ("freeze", "freeze"),
        ("mean_dist_human", "μ distance to human (m)"),
    ]
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.8))
    names = [r["arbiter"] for r in rows]
    for ax, (field, label) in zip(axes, panels):
        ys, lo, hi = [], [], []
        for r in rows:
            v = r[field]
            if isinstance(v, (tuple, list)):
                m, a, b = v
                ys.append(m if math.isfinite(m) else 0.0)
                lo.append(max(m - a, 0.0) if math.isfinite(a) else 0.0)
                hi.append(max(b - m, 0.0) if math.isfinite(b) else 0.0)
            else:
                ys.append(v if math.isfinite(v) else 0.0)
                lo.append(0.0)
                hi.append(0.0)
        ax.bar(range(len(rows)), ys, yerr=[lo, hi], capsize=2, alpha=0.85, color=[_COLOURS[i % len(_COLOURS)] for i in range(len(rows))])
        ax.set_xticks(range(len(rows)))
        ax.set_xticklabels(names, rotation=35, ha="right", fontsize=7)
        ax.set_title(label, fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"{scenario} ({rows[0]['scene']}, 95% pedestrian-clustered intervals)", fontsize=10)
    save_figure(fig, path)
    return True


def _errbar(ax: Any, xs: Sequence[float], ds: Sequence[dict], label: str, colour: str) -> None:
    y = [100 * d["diff"] for d in ds]
    lo = [100 * (d["diff"] - d["low"]) for d in ds]
    hi = [100 * (d["high"] - d["diff"]) for d in ds]
    ax.errorbar(xs, y, yerr=[lo, hi], fmt="-o", capsize=3, color=colour, label=label, ms=4)


def plot_radius_sweep(tables: dict[str, Any], scenario: str, path: Path) -> bool:
    """``C_CSC − C_GSC`` (percentage points) against the collision radius."""
    rows = [r for r in tables.get("radius_sweep", []) if r["scenario"] == scenario]
    if len(rows) < 2:
        return False
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    xs = [r["radius"] for r in rows]
    _errbar(ax, xs, [r["collision"] for r in rows], "collisions", "tab:blue")
    _errbar(ax, xs, [r["excess_collision"] for r in rows], "excess collisions", "tab:orange")
    ax.axhline(0.0, color="0.3", lw=0.8)
    ax.set_xlabel("collision radius (m)")
    ax.set_ylabel("C_CSC − C_GSC (points; > 0: GSC fewer)")
    ax.set_title(f"{scenario}: collision radius sweep (95% clustered CI)", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, path)
    return True


def plot_parameter_sweep(xs: Sequence[float], diffs: Sequence[dict], xlabel: str, title: str, path: Path, log: bool = False) -> None:
    """``C_CSC − C_GSC`` (failure, percentage points) against one parameter."""
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    order = sorted(range(len(xs)), key=lambda i: xs[i])
    _errbar(ax, [xs[i] for i in order], [diffs[i] for i in order], "failure", "tab:green")
    ax.axhline(0.0, color="0.3", lw=0.8)
    if log:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("C_CSC − C_GSC (points; > 0: GSC fails less)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def _sweeps(ev: "Evaluation", tables: dict[str, Any], out: Path) -> list[str]:
    """Agreement-level and goal-noise sweeps, where the run holds several values.

    Reads the paired differences the summary already computed: each GSC arbiter against the
    baseline (``tables["arbiters"]``, first scenario) and GSC against the baseline per
    scenario (``tables["headline"]``, all episodes pooled).
    """
    files: list[str] = []
    if ev.baseline is None:
        return files
    gscs = {n: float(a.agreement_level) for n, a in ev.arbiters.items() if isinstance(a, GSCArbiter) and float(a.agreement_level) > 0}
    first_scen = ev.scenarios[0].name
    if len(set(gscs.values())) >= 2:
        by_arb = {r["arbiter"]: r for r in tables.get("arbiters", []) if r["scenario"] == first_scen and r.get("vs_baseline")}
        xs = [level for n, level in gscs.items() if n in by_arb]
        ds = [by_arb[n]["vs_baseline"] for n in gscs if n in by_arb]
        if len(xs) >= 2:
            plot_parameter_sweep(
                xs, ds, "GSC agreement level", f"{first_scen}: agreement level sweep", out / "sweep_agreement.png", log=True
            )
            files.append("sweep_agreement.png")
    noisy = {s.name: float(getattr(s, "goal_noise", 0.0)) for s in ev.scenarios if getattr(s, "robot_goal", None) == "destination_known"}
    if len(set(noisy.values())) >= 2:
        pooled = {}
        for r in tables.get("headline", []):  # the last all-episodes row of a scenario is its pooled one
            if r["subset"] == "all" and r["scenario"] in noisy:
                pooled[r["scenario"]] = r["failure"]
        xs = [noisy[n] for n in pooled]
        ds = list(pooled.values())
        if len(xs) >= 2:
            plot_parameter_sweep(xs, ds, "error of the known destination (m, per axis)", "goal noise sweep", out / "sweep_goal_noise.png")
            files.append("sweep_goal_noise.png")
    return files


def draw_all(ev: "Evaluation", records: Sequence[dict[str, Any]], tables: dict[str, Any], out: Path) -> list[str]:
    """Every plot of a run into ``out``; returns the file names."""
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for scenario in ev.scenarios:
        if plot_metrics(tables, scenario.name, out / f"metrics_{scenario.name}.png"):
            files.append(f"metrics_{scenario.name}.png")
        if plot_radius_sweep(tables, scenario.name, out / f"sweep_radius_{scenario.name}.png"):
            files.append(f"sweep_radius_{scenario.name}.png")
        keys = pick_examples(records, scenario.name, ev.gsc, ev.baseline, ev.plot_examples)
        specs = {s.key: s for s in ev.episodes(scenario.name)}
        for i, key in enumerate(keys):
            batch = scenario.build([specs[key]])
            rollouts = {name: scenario.rollout(batch, arb) for name, arb in ev.arbiters.items()}
            recs = {r["arbiter"]: r for r in records if r["episode"] == key}
            status = [
                f"{n}: {'excess collision' if r['excess_collision'] else ('collision' if r['collision'] else ('freeze' if r['freeze'] else 'ok'))}"
                for n, r in recs.items()
                if n in ev.arbiters
            ]
            title = "\n".join([key] + [", ".join(status[j : j + 3]) for j in range(0, len(status), 3)])
            name = f"scene_{scenario.name}_{i}.png"
            plot_scene(
                batch, rollouts, title, out / name, gsc_name=ev.gsc if isinstance(ev.arbiters.get(ev.gsc or ""), GSCArbiter) else None
            )
            files.append(name)
    files += _sweeps(ev, tables, out)
    return files
