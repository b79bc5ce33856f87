"""Aggregate per-episode records into paired, pedestrian-clustered tables (Markdown and JSON).

Every comparison is *paired* (the arbiters drive the same episodes) and *clustered* (episodes of
one pedestrian share data): differences carry pedestrian-clustered bootstrap intervals and binary
outcomes the exact McNemar p-value (:mod:`gsc_torch.evaluation.stats`). Rows are per scene and
pooled over a scenario's scenes, for all episodes and for the paper's case (both beliefs
multimodal). Tables:

* **headline** — CSC baseline vs GSC: failure (excess collision or freeze), ``Δ = C_CSC − C_GSC``
  (positive: GSC fails less) with its interval and p-value, excess collisions, freezes, GSC's
  stops, μ distance to the human, progress to the destination;
* **collision radius sweep** — collisions (raw and excess) at each radius of
  ``metrics.collision_radii``, recomputed from the records' ``min_person_distance``;
* **all arbiters** — every arbiter against the baseline, pooled.

The numbers are functions of the records alone.
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from typing import Any, Iterable, Sequence

from .metrics import MetricConfig
from .stats import PairedDifference, cluster_bootstrap, paired_difference

__all__ = ["goal_label", "Row", "paired_rows", "radius_sweep", "arbiter_rows", "markdown_summary", "headline_table", "summary_json"]

Row = dict[str, Any]


def _by_episode(records: Iterable[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    out: dict[str, dict[str, dict[str, Any]]] = defaultdict(dict)
    for r in records:
        out[r["episode"]][r["arbiter"]] = r
    return out


def _groups(records: Sequence[dict[str, Any]]) -> list[tuple[str, str, str, list[str]]]:
    """``(scenario, scene, subset, episode keys)`` in a stable order: scenes, then pooled."""
    scen_order = list(dict.fromkeys(r["scenario"] for r in records))
    eps: dict[tuple[str, str], list[str]] = defaultdict(list)
    multi: dict[str, bool] = {}
    seen: set[str] = set()
    for r in records:
        if r["episode"] in seen:
            continue
        seen.add(r["episode"])
        eps[(r["scenario"], r["scene"])].append(r["episode"])
        multi[r["episode"]] = bool(r.get("both_multimodal"))
    out = []
    for subset in ("all", "both multimodal"):
        for sc in scen_order:
            scenes = [k[1] for k in eps if k[0] == sc]
            rows = [(s, eps[(sc, s)]) for s in scenes]
            if len(scenes) > 1:
                rows.append(("pooled", [e for s in scenes for e in eps[(sc, s)]]))
            for scene, keys in rows:
                if subset != "all":
                    keys = [k for k in keys if multi[k]]
                out.append((sc, scene, subset, keys))
    return out


def _vals(eps: dict[str, dict[str, dict]], keys: Sequence[str], arbiter: str, field: str) -> list[float]:
    out = []
    for k in keys:
        v = eps[k].get(arbiter, {}).get(field)
        out.append(float("nan") if v is None else float(v))
    return out


def _episode(eps: dict[str, dict[str, dict]], key: str) -> dict[str, Any]:
    """Any one record of an episode: its arbiter-independent fields (beliefs, cluster, goal)."""
    return next(iter(eps[key].values()))


def _clusters(eps: dict[str, dict[str, dict]], keys: Sequence[str]) -> list[str]:
    return [str(_episode(eps, k).get("cluster", k)) for k in keys]


def _mean(xs: Sequence[float]) -> float:
    v = [x for x in xs if math.isfinite(x)]
    return statistics.fmean(v) if v else float("nan")


def _pd(eps: dict, keys: Sequence[str], a: str, b: str, field: str, cfg: MetricConfig) -> PairedDifference:
    return paired_difference(
        _vals(eps, keys, a, field),
        _vals(eps, keys, b, field),
        _clusters(eps, keys),
        num_samples=cfg.bootstrap_samples,
        confidence=cfg.confidence,
        seed=cfg.bootstrap_seed,
    )


def paired_rows(records: Sequence[dict[str, Any]], *, gsc: str, csc: str, config: MetricConfig) -> list[Row]:
    """The headline rows: one per (scenario, scene or pooled, subset)."""
    eps = _by_episode(records)
    rows = []
    for sc, scene, subset, keys in _groups(records):
        keys = [k for k in keys if gsc in eps[k] and csc in eps[k]]
        if not keys:
            continue
        fail = _pd(eps, keys, csc, gsc, "failure", config)
        first = _episode(eps, keys[0])
        rows.append(
            {
                "scenario": sc,
                "scene": scene,
                "subset": subset,
                "n": fail.n,
                "pedestrians": fail.clusters,
                "robot_goal": first.get("robot_goal"),
                "oracle": bool(first.get("oracle")),
                "crowd": first.get("crowd", "replay"),
                "crowd_forecast": first.get("crowd_forecast"),
                "failure": fail.as_dict(),
                "excess_collision": _pd(eps, keys, csc, gsc, "excess_collision", config).as_dict(),
                "collision": _pd(eps, keys, csc, gsc, "collision", config).as_dict(),
                "freeze": _pd(eps, keys, csc, gsc, "freeze", config).as_dict(),
                "mean_dist_human": _pd(eps, keys, csc, gsc, "mean_dist_human", config).as_dict(),
                "progress": _pd(eps, keys, csc, gsc, "progress", config).as_dict(),
                "gsc_stop": _mean(_vals(eps, keys, gsc, "stop")),
                "human_collision": _mean([float(bool(_episode(eps, k).get("human_collision"))) for k in keys]),
                "both_multimodal": _mean([float(bool(_episode(eps, k).get("both_multimodal"))) for k in keys]),
                "modes_robot_gt1": _mean([float((_episode(eps, k).get("modes_robot") or 0) > 1) for k in keys]),
                "modes_human_gt1": _mean([float((_episode(eps, k).get("modes_human") or 0) > 1) for k in keys]),
                "overhead_s": _mean(_vals(eps, keys, gsc, "time_per_problem_s")) - _mean(_vals(eps, keys, csc, "time_per_problem_s")),
            }
        )
    return rows


def _scenario_level(records: Sequence[dict[str, Any]]) -> list[tuple[str, str, list[str]]]:
    """Per scenario, all its episodes: ``(scenario, "pooled" or its one scene, keys)``."""
    out, done = [], set()
    groups = [g for g in _groups(records) if g[2] == "all"]
    for sc, scene, _, keys in groups:
        if sc in done:
            continue
        pooled = next((g for g in groups if g[0] == sc and g[1] == "pooled"), None)
        if pooled is not None:
            scene, keys = pooled[1], pooled[3]
        done.add(sc)
        out.append((sc, scene, keys))
    return out


def radius_sweep(records: Sequence[dict[str, Any]], *, gsc: str, csc: str, config: MetricConfig) -> list[Row]:
    """Collisions at every radius of ``config.collision_radii``, per scenario, pooled over scenes.

    Raw: ``min_person_distance < r``; excess: that, on an episode where the human's reference
    path stays at least ``r`` from everyone.
    """
    eps = _by_episode(records)
    kw: dict[str, Any] = dict(num_samples=config.bootstrap_samples, confidence=config.confidence, seed=config.bootstrap_seed)
    rows = []
    for sc, scene, keys in _scenario_level(records):
        keys = [k for k in keys if gsc in eps[k] and csc in eps[k]]
        if not keys:
            continue
        cl = _clusters(eps, keys)
        raw = [_episode(eps, k).get("human_min_person_distance") for k in keys]
        hd = [math.inf if v is None else float(v) for v in raw]
        d_csc = [math.inf if math.isnan(v) else v for v in _vals(eps, keys, csc, "min_person_distance")]
        d_gsc = [math.inf if math.isnan(v) else v for v in _vals(eps, keys, gsc, "min_person_distance")]
        for r in config.collision_radii:
            hum = [float(d < r) for d in hd]
            c_csc, c_gsc = [float(d < r) for d in d_csc], [float(d < r) for d in d_gsc]
            x_csc = [a * (1 - h) for a, h in zip(c_csc, hum)]
            x_gsc = [a * (1 - h) for a, h in zip(c_gsc, hum)]
            rows.append(
                {
                    "scenario": sc,
                    "scene": scene,
                    "radius": r,
                    "n": len(keys),
                    "human": _mean(hum),
                    "collision": paired_difference(c_csc, c_gsc, cl, binary=True, **kw).as_dict(),
                    "excess_collision": paired_difference(x_csc, x_gsc, cl, binary=True, **kw).as_dict(),
                }
            )
    return rows


def arbiter_rows(records: Sequence[dict[str, Any]], *, csc: str | None, config: MetricConfig) -> list[Row]:
    """Every arbiter, per scenario pooled over its scenes (all episodes), against the baseline."""
    eps = _by_episode(records)
    arbs = list(dict.fromkeys(r["arbiter"] for r in records))
    kw: dict[str, Any] = dict(num_samples=config.bootstrap_samples, confidence=config.confidence, seed=config.bootstrap_seed)
    rows = []
    for sc, scene, keys in _scenario_level(records):
        for a in arbs:
            ks = [k for k in keys if a in eps[k]]
            if not ks:
                continue
            cl = _clusters(eps, ks)
            row: Row = {"scenario": sc, "scene": scene, "arbiter": a, "n": len(ks)}
            for f in ("collision", "excess_collision", "freeze", "failure", "stop", "reached_destination"):
                v = _vals(eps, ks, a, f)
                ok = [math.isfinite(x) for x in v]
                row[f] = cluster_bootstrap([x for x, o in zip(v, ok) if o], [c for c, o in zip(cl, ok) if o], **kw)
            for f in ("mean_dist_human", "progress", "time_per_problem_s"):
                row[f] = _mean(_vals(eps, ks, a, f))
            if csc is not None and a != csc:
                both = [k for k in ks if csc in eps[k]]
                row["vs_baseline"] = _pd(eps, both, csc, a, "failure", config).as_dict() if both else None
            rows.append(row)
    return rows


# ------------------------------------------------------------------------------------ markdown
def _p(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{100 * x:.1f}"


def _pts(d: dict) -> str:
    if not math.isfinite(d["diff"]):
        return "–"
    return f"{100 * d['diff']:+.1f} [{100 * d['low']:+.1f}, {100 * d['high']:+.1f}]"


def _pval(d: dict) -> str:
    p = d.get("p_value")
    if p is None:
        return "–"
    s = f"{p:.2g}" if p >= 1e-4 else "<1e-4"
    return f"{s} ({d['b']}/{d['c']})"


def _m(x: float, digits: int = 2) -> str:
    return "–" if not math.isfinite(x) else f"{x:.{digits}f}"


def goal_label(r: Row) -> str:
    """What the robot was told, in words (``ORACLE`` where it saw anything recorded after t0)."""
    if r.get("robot_goal") is None:
        return "–"
    out = str(r["robot_goal"])
    if r.get("crowd_forecast") == "recorded":
        out += ", recorded crowd future"
    if r.get("oracle"):
        out += " (ORACLE)"
    if r.get("crowd") not in (None, "replay"):
        out += f", {r['crowd']} crowd"
    return out


def headline_table(rows: Sequence[Row], *, gsc: str, csc: str) -> str:
    head = (
        "| scenario | scene | subset | robot goal | episodes (pedestrians) | C_CSC % | C_GSC % | Δ C_CSC−C_GSC pts [95% CI] "
        "| McNemar p (b/c) | excess coll. CSC / GSC % | freeze CSC / GSC % | GSC stops % | μ CSC / GSC (m) "
        "| progress CSC / GSC (m) | both multimodal % |"
    )
    out = [head, "|" + "---|" * 15]
    for r in rows:
        f, x, z = r["failure"], r["excess_collision"], r["freeze"]
        goal = goal_label(r)
        out.append(
            f"| {r['scenario']} | {r['scene']} | {r['subset']} | {goal} | {r['n']} ({r['pedestrians']}) | {_p(f['mean_a'])} | {_p(f['mean_b'])} "
            f"| {_pts(f)} | {_pval(f)} | {_p(x['mean_a'])} / {_p(x['mean_b'])} | {_p(z['mean_a'])} / {_p(z['mean_b'])} "
            f"| {_p(r['gsc_stop'])} | {_m(r['mean_dist_human']['mean_a'])} / {_m(r['mean_dist_human']['mean_b'])} "
            f"| {_m(r['progress']['mean_a'])} / {_m(r['progress']['mean_b'])} | {_p(r['both_multimodal'])} |"
        )
    return "\n".join(out)


def _sweep_table(rows: Sequence[Row]) -> str:
    out = [
        "| scenario | radius (m) | n | recorded human % | collision CSC / GSC % | Δ CSC−GSC pts [95% CI] | p "
        "| excess CSC / GSC % | Δ excess pts [95% CI] | p |",
        "|" + "---|" * 10,
    ]
    for r in rows:
        c, x = r["collision"], r["excess_collision"]
        out.append(
            f"| {r['scenario']} | {r['radius']:.2f} | {r['n']} | {_p(r['human'])} | {_p(c['mean_a'])} / {_p(c['mean_b'])} | {_pts(c)} "
            f"| {_pval(c)} | {_p(x['mean_a'])} / {_p(x['mean_b'])} | {_pts(x)} | {_pval(x)} |"
        )
    return "\n".join(out)


def _ci(t: tuple[float, float, float]) -> str:
    m, lo, hi = t
    if not math.isfinite(m):
        return "–"
    return f"{100 * m:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def _arbiter_table(rows: Sequence[Row]) -> str:
    out = [
        "| scenario | arbiter | n | failure % [95% CI] | excess coll. % | collision % | freeze % | stop % | μ (m) "
        "| progress (m) | reached % | t/problem (µs) | Δ C_CSC−C_arbiter pts [95% CI] | p |",
        "|" + "---|" * 14,
    ]
    for r in rows:
        vb = r.get("vs_baseline")
        t = r["time_per_problem_s"]
        out.append(
            f"| {r['scenario']} | {r['arbiter']} | {r['n']} | {_ci(r['failure'])} | {_p(r['excess_collision'][0])} | {_p(r['collision'][0])} "
            f"| {_p(r['freeze'][0])} | {_p(r['stop'][0])} | {_m(r['mean_dist_human'], 3)} | {_m(r['progress'])} "
            f"| {_p(r['reached_destination'][0])} | {'–' if not math.isfinite(t) else f'{1e6 * t:.1f}'} "
            f"| {_pts(vb) if vb else '–'} | {_pval(vb) if vb else '–'} |"
        )
    return "\n".join(out)


def summary_json(records: Sequence[dict[str, Any]], *, gsc: str | None, csc: str | None, config: MetricConfig) -> dict[str, Any]:
    """Every table's rows as plain values (``summary.json``)."""
    out: dict[str, Any] = {"arbiters": arbiter_rows(records, csc=csc, config=config)}
    if gsc and csc:
        out["headline"] = paired_rows(records, gsc=gsc, csc=csc, config=config)
        out["radius_sweep"] = radius_sweep(records, gsc=gsc, csc=csc, config=config)
    return out


def markdown_summary(
    tables: dict[str, Any], *, gsc: str | None, csc: str | None, title: str = "Evaluation summary", notes: Sequence[str] = ()
) -> str:
    """The whole ``summary.md`` from :func:`summary_json`'s tables."""
    parts = [f"# {title}", ""]
    if gsc and csc and tables.get("headline"):
        parts += [
            f"## CSC (`{csc}`) vs GSC (`{gsc}`), paired on the same episodes",
            "",
            "C = failure = excess collision or freeze. Δ > 0: GSC fails less. Intervals: pedestrian-clustered "
            "bootstrap; p: exact McNemar (b = only CSC fails, c = only GSC fails).",
            "",
            headline_table(tables["headline"], gsc=gsc, csc=csc),
            "",
            "## Collision radius sweep (all episodes)",
            "",
            _sweep_table(tables["radius_sweep"]),
            "",
        ]
    parts += ["## All arbiters (all episodes, pooled)", "", _arbiter_table(tables["arbiters"]), ""]
    if notes:
        parts += ["## Notes", ""] + [f"- {n}" for n in notes]
    return "\n".join(parts) + "\n"
