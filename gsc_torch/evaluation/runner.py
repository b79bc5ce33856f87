"""The evaluation run: scenarios x arbiters, batched, resumable, optionally over several processes.

:class:`Evaluation` holds what a config describes (scenarios, arbiters, metrics, seeds, run
folder) and :meth:`Evaluation.run` executes it:

1. every scenario is set up and enumerates its episodes (deterministic order);
2. the episodes are cut into chunks of ``chunk_size``; each chunk is built once (both beliefs for
   the whole chunk, one model call each) and every arbiter arbitrates the whole chunk in one
   call (a closed loop: one call per step);
3. per-episode metrics are computed batched and the chunk's records are written atomically
   (:mod:`gsc_torch.evaluation.records`); finished chunks are skipped on a rerun;
4. the records are merged into ``episodes.jsonl``, aggregated into ``summary.md`` /
   ``summary.json`` and drawn into ``plots/``.

``num_processes > 1`` spawns that many workers (``torch.multiprocessing``, CPU); worker ``r``
takes the chunks ``i % num_processes == r``. Compute times are measured around the arbiter calls
only (``time_per_problem_s`` = seconds per episode and call).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Literal, Sequence

import torch

from .. import Arbiter, GSCArbiter, MixtureLinearBlendArbiter, unflatten_trajectory
from ..io import atomic_write
from .metrics import (
    MetricConfig,
    best_agreement,
    clearance,
    coefficient_ratio,
    intention_ambiguity,
    min_person_distance,
    obstacle_clearance,
    pair_terms,
    path_metrics,
)
from .records import RecordStore, RunFolderError, RunLock, jsonable
from .scenarios import EpisodeBatch, EpisodeSpec, Rollout, RunContext, Scenario
from .summary import headline_table, markdown_summary, summary_json

__all__ = ["Evaluation", "HUMAN_REFERENCE"]

#: Arbiter name of the reference records: the human's own (recorded) path.
HUMAN_REFERENCE = "human_recorded"


class Evaluation:
    """An evaluation run, as configured.

    Args:
        scenarios: what to evaluate (:mod:`gsc_torch.evaluation.scenarios`).
        arbiters: name -> arbiter (``gsc_torch.GSCArbiter``, the CSC baselines, ...).
        metrics: metric thresholds (:class:`~gsc_torch.evaluation.metrics.MetricConfig`).
        seeds: run seeds, for scenarios with random parts (jitter, dropout, operator noise).
        run_dir: the run folder (resolved config, records, summary, plots).
        data_root: folder holding ``eth_ucy/``; None = environment variable ``GSC_DATA_ROOT``.
        chunk_size: episodes per batch and per record file: the unit of work that processes
            share round-robin and that a killed run loses at most (one per process).
        num_processes: worker processes (1 = this process).
        baseline: the CSC arbiter of the Table I view and of Δt (default: the first
            ``MixtureLinearBlendArbiter``, the paper's baseline).
        gsc: the GSC arbiter of the Table I view (default: the first ``GSCArbiter``).
        human_reference: also score the human's recorded path (arbiter ``human_recorded``).
        dtype: floating point type of all computations.
        threads: torch intra-op threads per process (None = torch's default; 1 avoids OpenMP
            contention on a shared machine and is often faster for these small batched ops).
        timing_repeats: time each arbiter call this many times and keep the median (every
            arbiter is also called once on one episode before its first timed call: warm-up).
        plots: draw ``plots/*.png``.
        plot_examples: scene plots per scenario.
        progress: show a progress bar.
    """

    def __init__(
        self,
        scenarios: Sequence[Scenario],
        arbiters: dict[str, Arbiter],
        metrics: MetricConfig | None = None,
        seeds: Sequence[int] = (0,),
        run_dir: str = "runs/eval",
        data_root: str | None = None,
        chunk_size: int = 256,
        num_processes: int = 1,
        baseline: str | None = None,
        gsc: str | None = None,
        human_reference: bool = True,
        dtype: Literal["float64", "float32"] = "float64",
        threads: int | None = 1,
        timing_repeats: int = 1,
        plots: bool = True,
        plot_examples: int = 2,
        progress: bool = True,
    ) -> None:
        if not scenarios:
            raise ValueError("scenarios: give at least one scenario")
        if not arbiters:
            raise ValueError("arbiters: give at least one arbiter")
        names = [s.name for s in scenarios]
        if len(set(names)) != len(names):
            raise ValueError(f"scenarios: names must be unique, got {names}")
        for n, a in arbiters.items():
            if not isinstance(a, Arbiter):
                raise TypeError(f"arbiters.{n}: expected a gsc_torch.Arbiter, got {type(a).__name__}")
            if n == HUMAN_REFERENCE or "|" in n:
                raise ValueError(f"arbiters: {n!r} is not a valid arbiter name")
        if chunk_size < 1 or num_processes < 1:
            raise ValueError(f"chunk_size and num_processes must be >= 1, got {chunk_size}, {num_processes}")
        if not seeds:
            raise ValueError("seeds: give at least one seed")
        self.scenarios, self.arbiters = list(scenarios), dict(arbiters)
        self.metrics = metrics if metrics is not None else MetricConfig()
        self.seeds, self.run_dir, self.data_root = [int(s) for s in seeds], str(run_dir), data_root
        self.chunk_size, self.num_processes = chunk_size, num_processes
        self.baseline: str | None = baseline if baseline is not None else _first(arbiters, MixtureLinearBlendArbiter)
        self.gsc: str | None = gsc if gsc is not None else _first(arbiters, GSCArbiter)
        named: list[tuple[str, str | None]] = [("baseline", self.baseline), ("gsc", self.gsc)]
        for what, choice in named:
            if choice is not None and choice not in arbiters:
                raise ValueError(f"{what}: {choice!r} is not one of the arbiters {list(arbiters)}")
        self.human_reference = human_reference
        self.dtype = {"float64": torch.float64, "float32": torch.float32}[dtype]
        if timing_repeats < 1:
            raise ValueError(f"timing_repeats must be >= 1, got {timing_repeats}")
        self.threads, self.timing_repeats = threads, timing_repeats
        self.plots, self.plot_examples = plots, plot_examples
        self.progress = progress
        self._episodes: dict[str, list[EpisodeSpec]] | None = None
        self._warm: set[str] = set()  # arbiters already called in this process
        self.config: dict[str, Any] = {}  # the resolved config (set by the CLI), saved in the run folder

    # ------------------------------------------------------------------ public
    def run(self) -> dict[str, Any]:
        """Run (or resume) everything; returns ``{"summary": markdown, "tables": {...}, ...}``.

        Under ``torchrun`` (``WORLD_SIZE > 1`` in the environment) every process runs this:
        the episodes are sharded by global rank into the one shared run folder, and rank 0
        locks the folder, checks the fingerprint, merges and summarises after a barrier (the
        other ranks return an empty summary).

        Raises:
            RunFolderError: the folder is in use, or holds another run's records.
        """
        rank, world, dist = _distributed()
        if dist is not None and not dist.is_initialized():
            dist.init_process_group("gloo")
        run_dir = Path(self.run_dir)
        if rank != 0:  # torchrun: rank 0 owns the folder; the others wait for its checks
            assert dist is not None
            ok = [None]
            dist.broadcast_object_list(ok, src=0)
            if ok[0] != "ok":
                raise RunFolderError(str(ok[0]))
            _work(self, rank, world)
            dist.barrier()
            dist.barrier()  # rank 0 has merged and summarised
            return {"summary": "", "tables": {}, "records": [], "plots": [], "wall_seconds": float("nan"), "headline": ""}
        with RunLock(run_dir):
            return self._run_locked(run_dir, rank, world, dist)

    def _run_locked(self, run_dir: Path, rank: int, world: int, dist: Any) -> dict[str, Any]:
        t_start = time.perf_counter()
        store = RecordStore(run_dir)
        try:
            resumed = store.prepare(self.fingerprint())
        except RunFolderError as e:
            if dist is not None:
                dist.broadcast_object_list([str(e)], src=0)
            raise
        if self.config:
            import yaml

            atomic_write(run_dir / "config.yaml", yaml.safe_dump(jsonable(self.config), sort_keys=False))
        if dist is not None:
            dist.broadcast_object_list(["ok"], src=0)
            _work(self, rank, world)
            dist.barrier()
        elif self.num_processes == 1:
            _work(self, 0, 1)
        else:
            import torch.multiprocessing as mp

            mp.start_processes(_spawned, args=(self, self.num_processes), nprocs=self.num_processes, start_method="spawn")
        try:
            path, records = store.merge()
            tables = summary_json(records, gsc=self.gsc, csc=self.baseline, config=self.metrics)
            wall = time.perf_counter() - t_start
            notes = self._notes(records, wall, resumed)
            md = markdown_summary(tables, gsc=self.gsc, csc=self.baseline, title=f"Evaluation summary ({run_dir.name})", notes=notes)
            atomic_write(run_dir / "summary.md", md)
            atomic_write(
                run_dir / "summary.json",
                json.dumps(jsonable({**tables, "wall_seconds": wall, "episodes_file": path.name, "notes": notes}), indent=1),
            )
            plots: list[str] = []
            if self.plots:
                from .plots import draw_all

                plots = draw_all(self, records, tables, run_dir / "plots")
        finally:
            if dist is not None:
                dist.barrier()
        headline = headline_table(tables["headline"], gsc=self.gsc or "", csc=self.baseline or "") if tables.get("headline") else ""
        return {"summary": md, "tables": tables, "records": records, "plots": plots, "wall_seconds": wall, "headline": headline}

    def fingerprint(self) -> dict[str, Any]:
        """What determines the records (not progress, processes, plots, threads), by part:

        ``config`` (SHA-256 of the resolved config, or of the objects when built in Python),
        ``files`` (SHA-256 of every file the config names: checkpoints), ``data`` (size and
        mtime of every data file the scenarios read) and ``version`` (of gsc_torch).
        """
        from .. import __version__
        from .records import config_fingerprint, file_digest

        cfg = {k: v for k, v in self.config.items() if k not in _NOT_SEMANTIC}
        if not cfg:  # built in Python, not from a config: describe the objects
            cfg = {
                "scenarios": [_describe(s) for s in self.scenarios],
                "arbiters": {k: repr(a) for k, a in self.arbiters.items()},
                "metrics": asdict(self.metrics),
                "seeds": self.seeds,
                "chunk_size": self.chunk_size,
                "dtype": str(self.dtype),
            }
        files = {}
        for value in _strings(cfg):
            p = _existing_file(value)
            if p is not None:
                files[value] = file_digest(p)
        self.setup()
        data = {}
        for s in self.scenarios:
            for p in getattr(s, "data_files", lambda: [])():
                st = Path(p).stat()
                data[str(p)] = [st.st_size, int(st.st_mtime_ns)]
        return {"config": config_fingerprint(cfg), "files": files, "data": data, "version": __version__}

    # ------------------------------------------------------------------ internals
    def setup(self) -> None:
        """Set the scenarios up (load data, check models) and enumerate the episodes, once."""
        if self._episodes is not None:
            return
        if self.threads:
            torch.set_num_threads(self.threads)
        ctx = RunContext(data_root=self.data_root, dtype=self.dtype, seeds=self.seeds, timing_repeats=self.timing_repeats)
        for s in self.scenarios:
            s.setup(ctx)
        self._episodes = {s.name: s.episodes() for s in self.scenarios}

    def episodes(self, scenario: str) -> list[EpisodeSpec]:
        """The episodes of one scenario (sets the run up first)."""
        self.setup()
        assert self._episodes is not None
        return self._episodes[scenario]

    def chunks(self) -> list[tuple[Scenario, int, list[EpisodeSpec]]]:
        C = self.chunk_size
        out = []
        for s in self.scenarios:
            eps = self.episodes(s.name)
            out += [(s, i, eps[i * C : (i + 1) * C]) for i in range(math.ceil(len(eps) / C))]
        return out

    def intent_fields(self, batch: EpisodeBatch, reference: Rollout) -> dict[str, torch.Tensor]:
        """Arbiter-independent fields: intentions, coefficient ratio, agreement, the human's
        own collisions (for excess collisions) and whether a free path exists."""
        c = self.metrics
        nh = intention_ambiguity(batch.human, weight=c.ambiguity_weight, separation=c.ambiguity_separation)
        nr = intention_ambiguity(batch.robot, weight=c.ambiguity_weight, separation=c.ambiguity_separation)
        ref_people = reference.people if reference.people is not None else batch.people
        human_dist = min_person_distance(reference.path, ref_people)
        human_obst = obstacle_clearance(reference.path, batch.obstacles, batch.obstacle_radii, platform_radius=c.platform_radius)
        human_collision = (human_dist < c.person_radius) | (human_obst < 0)
        free = ~human_collision
        pairs = pair_terms(batch.human, batch.robot)  # once for both pair metrics (no blended means / covariances)
        kw = dict(person_radius=c.person_radius, platform_radius=c.platform_radius)
        T = batch.horizon
        robot_paths = unflatten_trajectory(batch.robot.loc)  # B K T 2
        if robot_paths.shape[2] == T:
            people = batch.people[:, : T + 1] if batch.people is not None else None
            for j in range(robot_paths.shape[1]):
                active = torch.isfinite(batch.robot.logits[:, j])
                p = torch.cat([batch.start[:, None], robot_paths[:, j]], 1)
                free |= active & (clearance(p, people, batch.obstacles, batch.obstacle_radii, **kw) >= 0)
        return {
            "ambiguous": (nh > 1) | (nr > 1),
            "both_multimodal": (nh > 1) & (nr > 1),
            "modes_human": nh,
            "modes_robot": nr,
            "coef_ratio": coefficient_ratio(batch.human, batch.robot, c.ratio_coefficient, terms=pairs),
            "agreement": best_agreement(batch.human, batch.robot, terms=pairs),
            "free_path": free,
            "human_collision": human_collision,
            "human_min_person_distance": human_dist,
        }

    def score(self, batch: EpisodeBatch, rollout: Rollout, free_path: torch.Tensor, human_collision: torch.Tensor) -> dict[str, list]:
        m = path_metrics(
            rollout.path,
            reference=batch.reference,
            destination=batch.goal,
            dt=batch.dt,
            people=rollout.people if rollout.people is not None else batch.people,
            obstacles=batch.obstacles,
            obstacle_radii=batch.obstacle_radii,
            free_path=free_path,
            human_collision=human_collision,
            config=self.metrics,
        )
        return m.as_lists()

    def run_chunk(self, scenario: Scenario, specs: Sequence[EpisodeSpec]) -> list[dict[str, Any]]:
        """Build one chunk and score every arbiter on it; returns its records."""
        batch = scenario.build(specs)
        B = len(batch)
        ref = scenario.reference_rollout(batch)
        fields = self.intent_fields(batch, ref)
        free, human_collision = fields["free_path"], fields["human_collision"]
        intent = {k: v.tolist() for k, v in fields.items()}
        runs: list[tuple[str, str, Rollout]] = []
        if self.human_reference:
            runs.append((HUMAN_REFERENCE, "recorded", ref))
        for name, arb in self.arbiters.items():
            if name not in self._warm:  # first call in this process: warm-up, not timed
                scenario.rollout(batch.select([0]), arb)
                self._warm.add(name)
            runs.append((name, type(arb).__name__, scenario.rollout(batch, arb)))
        base = next((ro.path for name, _, ro in runs if name == self.baseline), None)
        destination = batch.goal.tolist()
        records = []
        for name, cls, ro in runs:
            m = self.score(batch, ro, free, human_collision)
            if base is not None:  # how far from the CSC baseline's path ("GSC recovers CSC")
                m["mean_dist_baseline"] = (ro.path[:, 1:] - base[:, 1:]).norm(dim=-1).mean(-1).tolist()
            stop = ro.stop.tolist()
            pruned = ro.pruned_mass.tolist() if ro.pruned_mass is not None else [None] * B
            tpp = ro.seconds / (B * max(ro.calls, 1)) if ro.calls else None
            paths = ro.path.to(torch.float64).mul(1e4).round().div(1e4).tolist()
            for i, sp in enumerate(batch.specs):
                rec = {"id": f"{sp.key}|{name}", "episode": sp.key, **sp.info, "arbiter": name, "arbiter_class": cls}
                rec.update({k: v[i] for k, v in intent.items()})
                rec.update({k: v[i] for k, v in m.items()})
                rec.update(stop=stop[i], pruned_mass=pruned[i], time_per_problem_s=tpp, calls=ro.calls)
                rec.update(dt=batch.dt, destination=destination[i], path=paths[i])
                records.append(rec)
        return records

    def _notes(self, records: list[dict], wall: float, resumed: bool) -> list[str]:
        eps = {r["episode"]: r for r in records}
        n_multi = sum(bool(r.get("both_multimodal")) for r in eps.values())
        c = self.metrics
        notes = [
            f"{len(eps)} episodes ({n_multi} with both beliefs multimodal), {len(records)} records; wall time {wall:.1f} s"
            + (" (resumed run: the wall time covers this invocation only)" if resumed else ""),
            f"collision: centre distance < {c.person_radius} m to a person, or < {c.platform_radius} m + radius to an obstacle; "
            "excess collision: a collision on an episode where the human's reference path has none",
            f"freeze: < {c.freeze_speed} m/s along the path over {c.freeze_time} s while the human's path moved that much, "
            f"the destination (within {c.goal_radius} m) not yet reached, and a collision-free path existed; failure = excess collision or freeze",
            f"intentions: modes with weight >= {c.ambiguity_weight} whose means are >= {c.ambiguity_separation} m apart; "
            "both multimodal = both beliefs have more than one (the paper's case)",
            f"intervals: {int(100 * c.confidence)} % pedestrian-clustered bootstrap ({c.bootstrap_samples} replicates, seed {c.bootstrap_seed}); "
            "p-values: exact McNemar",
            f"μ(Z≠/Z=) uses the '{c.ratio_coefficient}' coefficients; Δt: GSC's ({self.gsc}) arbitration time per problem minus the "
            f"baseline's ({self.baseline}), measured in this run",
        ]
        for s in self.scenarios:
            goal = getattr(s, "robot_goal", None)
            if goal is not None:
                oracle = getattr(s, "oracle", False)
                noise, forecast = getattr(s, "goal_noise", 0.0), getattr(s, "crowd_forecast", None)
                notes.append(
                    f"scenario `{s.name}`: robot goal `{goal}`"
                    + (f" (goal noise {noise} m)" if noise else "")
                    + f", crowd forecast `{forecast}`"
                    + (f", crowd `{s.crowd}`" if hasattr(s, "crowd") else "")
                    + (
                        " — ORACLE: the robot is told something recorded after t0 (ablation only)"
                        if oracle
                        else " — no belief sees any position recorded after t0"
                    )
                )
        if self.human_reference:
            notes.append(f"`{HUMAN_REFERENCE}`: the human's own reference path scored like an arbiter's")
        return notes


def _distributed() -> tuple[int, int, Any]:
    """``(rank, world size, torch.distributed or None)`` from a torchrun environment."""
    import os

    world = int(os.environ.get("WORLD_SIZE", "1") or 1)
    if world <= 1:
        return 0, 1, None
    import torch.distributed as dist

    return int(os.environ.get("RANK", "0")), world, dist


def _strings(v: Any) -> list[str]:
    if isinstance(v, str):
        return [v]
    if isinstance(v, dict):
        return [s for x in v.values() for s in _strings(x)]
    if isinstance(v, (list, tuple)):
        return [s for x in v for s in _strings(x)]
    return []


def _existing_file(value: str) -> Path | None:
    """The file a config string names (as the checkpoint loaders resolve it), else None."""
    if "/" not in value and "." not in value:
        return None
    from .intent import resolve_path

    try:
        p = resolve_path(value)
    except (OSError, ValueError):
        return None
    return p if p.is_file() else None


_NOT_SEMANTIC = {"progress", "num_processes", "plots", "plot_examples", "threads", "timing_repeats", "run_dir", "config", "print_config"}


def _describe(scenario: Scenario) -> dict[str, Any]:
    """A scenario's settings (not its loaded data): for the fingerprint of a run built in Python."""
    out: dict[str, Any] = {"class": type(scenario).__qualname__}
    for k, v in vars(scenario).items():
        if k.startswith("_") or k in ("context", "tables"):
            continue
        out[k] = repr(v) if isinstance(v, torch.nn.Module) else jsonable(v)
    return out


def _first(arbiters: dict[str, Arbiter], cls: type) -> str | None:
    return next((n for n, a in arbiters.items() if isinstance(a, cls)), None)


def _spawned(rank: int, ev: Evaluation, world: int) -> None:
    torch.set_num_threads(ev.threads or 1)
    _work(ev, rank, world)


def _work(ev: Evaluation, rank: int, world: int) -> None:
    """Process the chunks ``i % world == rank`` that are not on disk yet."""
    ev.setup()
    ev._warm = set()
    store = RecordStore(ev.run_dir)
    todo = [c for k, c in enumerate(ev.chunks()) if k % world == rank and not store.done(c[0].name, c[1])]
    bar = None
    if ev.progress and sum(len(c[2]) for c in todo) >= 100:  # long runs only; one bar per process
        from tqdm.auto import tqdm

        bar = tqdm(
            total=sum(len(c[2]) for c in todo), unit="ep", position=rank, desc=f"gsc-eval{'' if world == 1 else f' [rank {rank}/{world}]'}"
        )
    for scenario, index, specs in todo:
        records = ev.run_chunk(scenario, specs)
        store.write_chunk(scenario.name, index, records)
        if bar is not None:
            bar.set_postfix_str(scenario.name, refresh=False)
            bar.update(len(specs))
    if bar is not None:
        bar.close()
