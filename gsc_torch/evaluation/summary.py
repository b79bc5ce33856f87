"""Aggregate per-episode records into Table-I-style Markdown.

Groups are (scenario, scene, ambiguity) x arbiter; a scenario over several scenes also gets an
``all`` scene. Rates carry Wilson intervals, means normal intervals, at the configured level.
Two tables:

* **Table I view** — one row per (scenario, scene, ambiguity): the CSC baseline's and GSC's
  failure rate (collision or deadlock, the paper's C column) and μ distance to the human, how
  often GSC stops, the mean distance between GSC's and the baseline's paths (near 0 = "GSC
  recovers CSC"), the coefficient ratio μ(Z≠/Z=) and GSC's overhead Δt per problem;
* **all arbiters** — one row per arbiter with every metric.
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from .metrics import mean_interval, wilson_interval

__all__ = ["GroupStats", "aggregate", "markdown_summary", "table_one"]

AMBIGUITY = {True: "ambiguous", False: "unambiguous", None: "all"}


@dataclass
class GroupStats:
    """Aggregates of one (scenario, scene, ambiguity, arbiter) group."""

    scenario: str
    scene: str
    ambiguity: str
    arbiter: str
    n: int
    collision: tuple[int, float, float]  # count, CI low, CI high
    deadlock: tuple[int, float, float]
    failure: tuple[int, float, float]
    stop: int
    mean_dist: tuple[float, float]  # mean, half width
    mean_dist_baseline: tuple[float, float]  # distance to the baseline arbiter's path
    coef_ratio_mean: float
    coef_ratio_median: float
    time_per_problem: float  # s
    overhead: float  # s per problem vs the baseline (NaN for the baseline itself / no timing)
    reached: int
    time_to_goal: tuple[float, float]
    path_length_ratio: tuple[float, float]

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _rate(recs: Sequence[dict], key: str, z: float) -> tuple[int, float, float]:
    k = sum(bool(r[key]) for r in recs)
    lo, hi = wilson_interval(k, len(recs), z)
    return (k, lo, hi)


def _finite(xs: Iterable[Any]) -> list[float]:
    return [float(x) for x in xs if x is not None and math.isfinite(float(x))]


def aggregate(records: Sequence[dict[str, Any]], *, baseline: str | None, z: float = 1.959963984540054) -> list[GroupStats]:
    """Group the records (see the module docstring); rows in a stable, readable order."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    scenes: dict[str, set] = defaultdict(set)
    for r in records:
        scenes[r["scenario"]].add(r["scene"])
    for r in records:
        sc = r["scenario"]
        scene_keys = [r["scene"]] + (["all"] if len(scenes[sc]) > 1 else [])
        for scene in scene_keys:
            for amb in (bool(r["ambiguous"]), None):
                groups[(sc, scene, AMBIGUITY[amb], r["arbiter"])].append(r)
    arb_order: list[str] = []
    for r in records:
        if r["arbiter"] not in arb_order:
            arb_order.append(r["arbiter"])
    sc_order = list(dict.fromkeys(r["scenario"] for r in records))
    amb_order = ["ambiguous", "unambiguous", "all"]

    def sort_key(k: tuple) -> tuple:
        sc, scene, amb, arb = k
        return (sc_order.index(sc), scene == "all", scene, amb_order.index(amb), arb_order.index(arb))

    out = []
    base_time: dict[tuple, float] = {}
    for key in sorted(groups, key=sort_key):
        recs = groups[key]
        times = _finite(r.get("time_per_problem_s") for r in recs)
        tpp = statistics.fmean(times) if times else float("nan")
        if key[3] == baseline:
            base_time[key[:3]] = tpp
        ratios = _finite(r.get("coef_ratio") for r in recs)
        ttg = mean_interval([r["time_to_goal"] for r in recs if r.get("time_to_goal") is not None], z)
        md = mean_interval([r.get("mean_dist_human") for r in recs], z)
        mdb = mean_interval([r.get("mean_dist_baseline") for r in recs], z)
        plr = mean_interval([r.get("path_length_ratio") for r in recs], z)
        out.append(
            GroupStats(
                scenario=key[0], scene=key[1], ambiguity=key[2], arbiter=key[3], n=len(recs),
                collision=_rate(recs, "collision", z), deadlock=_rate(recs, "deadlock", z),
                failure=_rate([dict(f=r["collision"] or r["deadlock"]) for r in recs], "f", z),
                stop=sum(bool(r.get("stop")) for r in recs),
                mean_dist=(md[0], md[1]), mean_dist_baseline=(mdb[0], mdb[1]),
                coef_ratio_mean=statistics.fmean(ratios) if ratios else float("nan"),
                coef_ratio_median=statistics.median(ratios) if ratios else float("nan"),
                time_per_problem=tpp, overhead=float("nan"),
                reached=sum(bool(r.get("reached_goal")) for r in recs),
                time_to_goal=(ttg[0], ttg[1]), path_length_ratio=(plr[0], plr[1]),
            )
        )
    for g in out:
        b = base_time.get((g.scenario, g.scene, g.ambiguity))
        if b is not None and g.arbiter != baseline and math.isfinite(g.time_per_problem):
            g.overhead = g.time_per_problem - b
    return out


def _pct(c: tuple[int, float, float], n: int) -> str:
    if n == 0:
        return "–"
    return f"{100 * c[0] / n:.1f} [{100 * c[1]:.1f}, {100 * c[2]:.1f}]"


def _pm(m: tuple[float, float], digits: int = 3) -> str:
    if not math.isfinite(m[0]):
        return "–"
    if not math.isfinite(m[1]):
        return f"{m[0]:.{digits}f}"
    return f"{m[0]:.{digits}f} ± {m[1]:.{digits}f}"


def _sci(x: float) -> str:
    return "–" if not math.isfinite(x) else ("0" if x == 0 else f"{x:.1e}")


def _us(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{1e6 * x:.1f}"


def table_one(stats: Sequence[GroupStats], *, gsc: str, csc: str) -> str:
    """The Table I view: CSC vs GSC per (scenario, scene, ambiguity)."""
    by = {(g.scenario, g.scene, g.ambiguity, g.arbiter): g for g in stats}
    rows = []
    seen = []
    for g in stats:
        k = (g.scenario, g.scene, g.ambiguity)
        if k not in seen:
            seen.append(k)
    head = (
        f"| scenario | scene | episodes | C_CSC ({csc}) % [95% CI] | μ_CSC (m) | C_GSC ({gsc}) % [95% CI] | μ_GSC (m) "
        "| GSC stops % | GSC to CSC path (m) | μ(Z≠/Z=) mean | median | Δt (µs/problem) |"
    )
    rows.append(head)
    rows.append("|" + "---|" * 12)
    for k in seen:
        c, s = by.get(k + (csc,)), by.get(k + (gsc,))
        if c is None or s is None:
            continue
        rows.append(
            f"| {k[0]} | {k[1]} ({k[2]}) | {s.n} | {_pct(c.failure, c.n)} | {_pm(c.mean_dist)} | {_pct(s.failure, s.n)} "
            f"| {_pm(s.mean_dist)} | {100 * s.stop / max(s.n, 1):.1f} | {_pm(s.mean_dist_baseline)} | {_sci(s.coef_ratio_mean)} "
            f"| {_sci(s.coef_ratio_median)} "
            f"| {_us(s.overhead)} |"
        )
    return "\n".join(rows)


def markdown_summary(
    stats: Sequence[GroupStats], *, gsc: str | None, csc: str | None, title: str = "Evaluation summary", notes: Sequence[str] = ()
) -> str:
    """The whole ``summary.md``: the Table I view, then every arbiter, then notes."""
    parts = [f"# {title}", ""]
    if gsc and csc:
        parts += [
            "## Table I view (C = collision or deadlock rate)",
            "",
            table_one(stats, gsc=gsc, csc=csc),
            "",
        ]
    parts += [
        "## All arbiters",
        "",
        "| scenario | scene | ambiguity | arbiter | n | collision % [CI] | deadlock % [CI] | stop % | μ dist to human (m) "
        "| μ(Z≠/Z=) | t/problem (µs) | Δt vs baseline (µs) | reached % | time to goal (s) | path length ratio |",
        "|" + "---|" * 15,
    ]
    for g in stats:
        parts.append(
            f"| {g.scenario} | {g.scene} | {g.ambiguity} | {g.arbiter} | {g.n} | {_pct(g.collision, g.n)} | {_pct(g.deadlock, g.n)} "
            f"| {100 * g.stop / max(g.n, 1):.1f} | {_pm(g.mean_dist)} | {_sci(g.coef_ratio_mean)} | {_us(g.time_per_problem)} "
            f"| {_us(g.overhead)} | {100 * g.reached / max(g.n, 1):.1f} | {_pm(g.time_to_goal, 2)} | {_pm(g.path_length_ratio, 2)} |"
        )
    if notes:
        parts += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    return "\n".join(parts) + "\n"
