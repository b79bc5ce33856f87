"""Rewrite the README's crowd-evaluation section from finished run folders (maintainers' tool).

    python benchmarks/readme_crowd.py all=runs/bench_crowd_all abl=runs/crowd_ablations \
        rea=runs/reactive_crowd sw=runs/sweep [text=benchmarks/readme_crowd.md]

Every number comes from the runs' ``summary.json`` / ``bench.json`` (``benchmarks/bench_eval.py``
writes both); the prose around the tables lives in ``benchmarks/readme_crowd.md``.
"""

import json
import subprocess
import sys
from pathlib import Path

runs = dict(a.split("=") for a in sys.argv[1:])


def tables(run, *args):
    return subprocess.run(
        [sys.executable, "benchmarks/eval_tables.py", run, *args], capture_output=True, text=True, check=True
    ).stdout.strip()


def wall(run):
    return json.loads((Path(run) / "bench.json").read_text())["wall_seconds"]


def summ(run):
    return json.loads((Path(run) / "summary.json").read_text())


head = tables(runs["all"], "--subset", "all")
s_all = summ(runs["all"])
pooled_all = [r for r in s_all["headline"] if r["scene"] == "pooled" and r["subset"] == "all"][0]
multi_rows = [r for r in s_all["headline"] if r["scene"] == "pooled" and r["subset"] == "both multimodal"]
if multi_rows:
    pooled_multi = multi_rows[0]
    f = pooled_multi["failure"]
    multi = (
        f"Both beliefs multimodal (the paper's case): {pooled_multi['n']:,} of the {pooled_all['n']:,} episodes "
        f"({100 * pooled_multi['n'] / pooled_all['n']:.1f} %); on that subset C_CSC {100 * f['mean_a']:.1f} %, "
        f"C_GSC {100 * f['mean_b']:.1f} %, Δ {100 * f['diff']:+.1f} [{100 * f['low']:+.1f}, {100 * f['high']:+.1f}] points, "
        f"p = {f['p_value']:.2g}."
    )
else:
    multi = (
        f"Both beliefs multimodal (the paper's case): none of the {pooled_all['n']:,} episodes — the human "
        "belief has one intention in every one of them (see below)."
    )
abl = tables(runs["abl"], "--pooled", "--subset", "all")
rea = summ(runs["rea"])
lines = [
    "| arbiter | failure % [95% CI] | excess coll. % | freeze % | stops (any step) % | μ (m) | progress (m) | Δ C_CSC−C_arbiter pts [95% CI] | p |",
    "|---|---|---|---|---|---|---|---|---|",
]
for r in rea["arbiters"]:
    m, lo, hi = r["failure"]
    vb = r.get("vs_baseline")
    d = "–" if not vb else f"{100 * vb['diff']:+.1f} [{100 * vb['low']:+.1f}, {100 * vb['high']:+.1f}]"
    p = "–" if not vb else (f"{vb['p_value']:.2g}" if vb["p_value"] >= 1e-4 else "<1e-4")
    lines.append(
        f"| {r['arbiter']} | {100 * m:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] | {100 * r['excess_collision'][0]:.1f} | {100 * r['freeze'][0]:.1f} "
        f"| {100 * r['stop'][0]:.1f} | {r['mean_dist_human']:.2f} | {r['progress']:.2f} | {d} | {p} |"
    )
reactive = "\n".join(lines)
sw = summ(runs["sw"])
parts = []
ag = [r for r in sw["arbiters"] if r["scenario"] == "default" and r["arbiter"].startswith("gsc")]
levels = {"gsc": 1e-4, "gsc_a1e-8": 1e-8, "gsc_a1e-6": 1e-6, "gsc_a1e-2": 1e-2, "gsc_a1e-1": 1e-1}
ag = sorted([r for r in ag if r["arbiter"] in levels], key=lambda r: levels[r["arbiter"]])
parts.append(
    "Agreement level (default protocol): Δ = "
    + ", ".join(
        f"{100 * r['vs_baseline']['diff']:+.1f} [{100 * r['vs_baseline']['low']:+.1f}, {100 * r['vs_baseline']['high']:+.1f}] at {levels[r['arbiter']]:g}"
        for r in ag
    )
    + " points."
)
gn = [r for r in sw["headline"] if r["scenario"].startswith("goal_noise") and r["scene"] == "pooled" and r["subset"] == "all"]
parts.append(
    "Known destination with N(0, s²) error: Δ = "
    + ", ".join(
        f"{100 * r['failure']['diff']:+.1f} [{100 * r['failure']['low']:+.1f}, {100 * r['failure']['high']:+.1f}] at s = {r['scenario'].split('_')[-1]} m"
        for r in gn
    )
    + " points."
)
rs = [r for r in s_all["radius_sweep"]]
parts.append(
    "Collision radius (headline run, excess collisions): Δ = "
    + ", ".join(
        f"{100 * r['excess_collision']['diff']:+.1f} [{100 * r['excess_collision']['low']:+.1f}, {100 * r['excess_collision']['high']:+.1f}] at {r['radius']:.2f} m"
        for r in rs
    )
    + " points."
)
text = Path(runs.get("text", "benchmarks/readme_crowd.md")).read_text()
dev = subprocess.run(
    [sys.executable, "benchmarks/eval_tables.py", "--deviation", runs["all"]], capture_output=True, text=True, check=True
).stdout
rates = {}
for line in dev.splitlines()[2:]:
    cells = [c.strip() for c in line.strip("|").split("|")]
    rates[cells[1]] = cells[2]
deviation = (
    f"excess collisions by quartile of μ, closest to farthest, {rates.get('csc_mixture_blend', '?')} % for CSC and "
    f"{rates.get('gsc', '?')} % for GSC"
)
for k, v in dict(
    DEVIATION=deviation,
    WALL=f"{wall(runs['all']):.0f}",
    HEADLINE=head,
    MULTI=multi,
    ABL_WALL=f"{wall(runs['abl']):.0f}",
    ABLATIONS=abl,
    REA_WALL=f"{wall(runs['rea']):.0f}",
    REACTIVE=reactive,
    SW_WALL=f"{wall(runs['sw']):.0f}",
    SWEEP=" ".join(parts),
).items():
    text = text.replace("{" + k + "}", v)
readme = Path("README.md").read_text()
a = (
    readme.index("**Crowd replay, all five scenes**")
    if "**Crowd replay, all five scenes**" in readme
    else readme.index("### Crowd evaluation")
)
b = readme.index("## Known limits")
readme = readme[:a] + text.strip() + "\n\n" + readme[b:]
Path("README.md").write_text(readme)
print("ok")
