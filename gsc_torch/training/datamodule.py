"""Training windows from recordings for Lightning: your logs or the ETH/UCY preset, split, sharded.

:class:`TrajectoryDataModule` reads a list of logs (:class:`~gsc_torch.data.logs.LogSpec`: any
format the readers know, units, frame rate, resampled onto ``dt``) or the ETH/UCY preset
(:func:`~gsc_torch.data.eth_ucy_logs`, the same path with scene names), splits them (leave
recordings out, given lists, or by time within each recording), cuts ``obs_len + horizon``
windows, and serves

* ``train``: **one** batch per process holding that process's shard of all training windows
  (every ``world_size``-th window, starting at the rank), plus the global window count, so a
  loss ``shard sum / global count * world_size`` averaged by DDP equals the full-batch loss;
* ``val`` / ``test``: the held-out scene's windows in chunks of ``eval_batch_size`` (each
  process takes every ``world_size``-th window). Validation only reports metrics; nothing is
  selected on it. Without a test split every recording trains and ``val`` is every 20th
  training window.

Recordings are grouped by the part of their name before ``/`` (the scene of the preset; the
``name`` of a glob spec; otherwise the file's stem): a group is what "a scene" means to the model
(goal statistics are learned per group) and what split patterns match besides full names.

The loaders are :class:`BatchList` sequences of dict batches (not ``DataLoader`` objects): the whole
training set is one tensor batch, so there is nothing for worker processes or samplers to do.
Every process also keeps the full training set (:attr:`TrajectoryDataModule.train_obs`, ...)
for the closed-form fits (k-means of the modes, goals), which are then identical on all ranks.
"""

from __future__ import annotations

import fnmatch
import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import lightning.pytorch as pl
import torch

from ..data import (
    DATA_ROOT_ENV,
    SCENES,
    TEST_SCENES,
    Recording,
    TrajectoryWindows,
    concat_windows,
    data_root,
    eth_ucy_logs,
    extract_windows,
    leave_one_out,
)
from ..data.logs import LogSpec, as_log_spec, load_logs, recording_group
from ..data.resample import RecordingWarning, warn_short
from ..data.synthetic import synthetic_walks

__all__ = ["TrajectoryDataModule", "WindowSet", "BatchList"]


class BatchList:
    """A fixed, re-iterable sequence of batches (a loader that is not a ``DataLoader``).

    Lightning treats a plain ``list`` of dicts as a collection of loaders; this wrapper is one
    loader, and nothing injects samplers or worker processes into it.
    """

    def __init__(self, batches: list[dict[str, torch.Tensor]]) -> None:
        self.batches = list(batches)

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self.batches)

    def __len__(self) -> int:
        return len(self.batches)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.batches[i]


@dataclass
class WindowSet:
    """Windows of one split.

    Attributes:
        obs: ``(N x obs_len x 2)`` float64 observed positions (metres).
        fut: ``(N x horizon x 2)`` float64 futures.
        track_end: ``(N x 2)`` where each window's track ends (NaN if unknown).
        scene: ``(N,)`` int64 index into :attr:`scenes`.
        scenes: scene names.
        t0: ``(N,)`` float64 time of each window's last observed point (s, the recording's clock;
            ``None`` for synthetic windows).
        recording: ``(N,)`` int64 index of each window's recording into :attr:`recordings`
            (times compare only within one recording).
        recordings: recording names.
    """

    obs: torch.Tensor
    fut: torch.Tensor
    track_end: torch.Tensor
    scene: torch.Tensor
    scenes: list[str]
    t0: torch.Tensor | None = None
    recording: torch.Tensor | None = None
    recordings: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    def subset(self, index: torch.Tensor | slice) -> "WindowSet":
        t0 = None if self.t0 is None else self.t0[index]
        rec = None if self.recording is None else self.recording[index]
        return WindowSet(self.obs[index], self.fut[index], self.track_end[index], self.scene[index], self.scenes, t0, rec, self.recordings)


SPLITS = ("leave_one_out", "lists", "time")


def _until(rec: Recording, cut: float) -> Recording:
    """``rec`` with every sample after ``cut`` (s) left out (tracks with none left dropped)."""
    from ..data import Track

    tracks = {}
    for a, tr in rec.tracks.items():
        keep = tr.t <= cut + 1e-9
        if keep.any():
            tracks[a] = Track(a, tr.t[keep], tr.xy[keep])
    return Recording(rec.name, rec.source, tracks, meta=dict(rec.meta, cut_at=cut))


class TrajectoryDataModule(pl.LightningDataModule):
    """Windows of recordings (your logs, or the ETH/UCY preset) with a train / test split.

    Two ways to name the data:

    * ``logs``: a list of :class:`~gsc_torch.data.logs.LogSpec` (or bare paths / globs), read
      with their formats, units and frame rates and resampled onto ``dt`` (gaps up to
      ``max_gap`` seconds interpolated, longer ones split a track). ``split`` chooses the test
      part: ``"leave_one_out"`` (the recordings or groups matching ``test_logs``; none: train
      on everything), ``"lists"`` (``train_logs`` and ``test_logs``, both given, disjoint) or
      ``"time"`` (the last ``test_fraction`` of each recording's time span; windows that
      straddle the cut are dropped and counted). Patterns are shell globs matched against a
      recording's name or its group.
    * the ETH/UCY preset (``logs`` not given): leave-one-scene-out with ``test_scene`` (one of
      ``eth, hotel, univ, zara1, zara2``, or ``None`` to train on every scene), the data under
      ``data_root`` / ``GSC_DATA_ROOT``; the same loading path as ``logs`` with
      :func:`~gsc_torch.data.eth_ucy_logs`.

    A mismatch is an error or a :class:`~gsc_torch.data.RecordingWarning` naming the file, never
    a silent empty dataset: a file that gives no windows warns (tracks shorter than one window,
    or a rate that is not ``dt`` with ``resample: false``, which is an error); an empty training
    or test split is an error that lists what each file gave.

    Args:
        test_scene: ETH/UCY preset: the held-out scene, or ``None``.
        data_root: ETH/UCY preset: folder holding ``eth_ucy/``; default ``GSC_DATA_ROOT``.
        obs_len, horizon, dt: window layout (8 + 12 at 0.4 s in the usual protocol).
        include_extras: ETH/UCY preset: also train on ``zara3`` and ``uni_examples``.
        train_scenes: ETH/UCY preset: explicit training scenes (overrides leave-one-out).
        max_train_windows: keep at most this many training windows (evenly strided; quick runs).
        max_eval_windows: likewise for the validation / test windows.
        eval_batch_size: windows per validation / test batch.
        source: ``"logs"`` (default when ``logs`` is given), ``"eth_ucy"`` (default otherwise)
            or ``"synthetic"`` (:func:`~gsc_torch.data.synthetic_walks`, tests without data).
        synthetic_size: windows per synthetic split.
        seed: seed of the synthetic windows.
        logs: the recordings (see above).
        split: ``"leave_one_out"``, ``"lists"`` or ``"time"``.
        test_logs: held-out recordings / groups (patterns).
        train_logs: training recordings / groups (patterns; ``split="lists"`` only).
        test_fraction: ``split="time"``: the share of each recording's time span held out.
        max_gap: longest gap (s) bridged by interpolation when resampling (default ``2 dt``).
    """

    def __init__(
        self,
        test_scene: str | None = "eth",
        data_root: str | None = None,
        obs_len: int = 8,
        horizon: int = 12,
        dt: float = 0.4,
        include_extras: bool = True,
        train_scenes: list[str] | None = None,
        max_train_windows: int | None = None,
        max_eval_windows: int | None = None,
        eval_batch_size: int = 4096,
        source: str | None = None,
        synthetic_size: int = 2000,
        seed: int = 0,
        logs: list[dict[str, Any] | str | LogSpec] | None = None,  # dict first: a CLI override replaces, never merges
        split: str = "leave_one_out",
        test_logs: list[str] | None = None,
        train_logs: list[str] | None = None,
        test_fraction: float = 0.2,
        max_gap: float | None = None,
    ) -> None:
        super().__init__()
        if source is None:
            source = "logs" if logs else "eth_ucy"
        if source not in ("eth_ucy", "logs", "synthetic"):
            raise ValueError(f"data.source must be 'logs', 'eth_ucy' or 'synthetic', got {source!r}")
        if source == "logs" and not logs:
            raise ValueError("data.logs: source 'logs' needs at least one log (a path, a glob or {path: ...})")
        if source != "logs" and logs:
            raise ValueError(f"data.logs is given but data.source is {source!r}; drop one of them")
        if source == "eth_ucy" and test_scene is not None and test_scene not in TEST_SCENES:
            raise ValueError(f"data.test_scene must be one of {list(TEST_SCENES)} or None, got {test_scene!r}")
        if split not in SPLITS:
            raise ValueError(f"data.split must be one of {list(SPLITS)}, got {split!r}")
        if source == "logs":
            if split == "lists" and (not train_logs or not test_logs):
                raise ValueError("data.split 'lists' needs both data.train_logs and data.test_logs")
            if split != "lists" and train_logs:
                raise ValueError(f"data.train_logs is only read with split 'lists' (split is {split!r})")
            if split == "time" and test_logs:
                raise ValueError("data.test_logs is not read with split 'time' (the last test_fraction of every recording is held out)")
            if split == "time" and not (0.0 < float(test_fraction) < 1.0):
                raise ValueError(f"data.test_fraction must be in (0, 1), got {test_fraction!r}")
        if max_gap is not None and not (math.isfinite(float(max_gap)) and float(max_gap) > 0):
            raise ValueError(f"data.max_gap must be a positive number of seconds or null, got {max_gap!r}")
        self.save_hyperparameters()
        self.test_scene = test_scene
        self.data_root = data_root
        self.obs_len, self.horizon, self.dt = int(obs_len), int(horizon), float(dt)
        self.include_extras = include_extras
        self.train_scene_names = list(train_scenes) if train_scenes is not None else None
        self.max_train_windows, self.max_eval_windows = max_train_windows, max_eval_windows
        self.eval_batch_size = int(eval_batch_size)
        self.source, self.synthetic_size, self.seed = source, int(synthetic_size), int(seed)
        self.logs = [as_log_spec(s, where=f"data.logs[{i}]") for i, s in enumerate(logs or [])]
        self.split = split
        self.test_logs = list(test_logs) if test_logs else None
        self.train_logs = list(train_logs) if train_logs else None
        self.test_fraction = float(test_fraction)
        self.max_gap = None if max_gap is None else float(max_gap)
        self.train: WindowSet | None = None
        self.test: WindowSet | None = None
        self.val: WindowSet | None = None
        #: group -> (P x 2) where every track of the group ends (training groups only).
        self.scene_endpoints: dict[str, torch.Tensor] = {}
        #: per recording read: name, source file, group, split, tracks, windows (filled by setup).
        self.recordings: list[dict[str, Any]] = []
        #: windows dropped because they straddle the time cut (``split="time"``).
        self.dropped_at_cut = 0
        self._recs: dict[str, Recording] = {}
        self._role: dict[str, str] = {}
        self._cut: dict[str, float] = {}
        self._train_groups: list[str] = []

    # ------------------------------------------------------------------ splits
    def split_scenes(self) -> tuple[list[str], list[str]]:
        """ETH/UCY preset: ``(train_scenes, test_scenes)`` of this module."""
        if self.train_scene_names is not None:
            test = [] if self.test_scene is None else [self.test_scene]
            return [s for s in self.train_scene_names if s not in test], test
        if self.test_scene is None:
            return list(SCENES), []
        return leave_one_out(self.test_scene, include_extras=self.include_extras)

    def _specs(self) -> tuple[list[LogSpec], list[str] | None, list[str] | None]:
        """The log specs and the (train, test) patterns; ``None`` train = every other recording."""
        if self.source == "logs":
            return self.logs, self.train_logs, self.test_logs
        try:
            root = data_root(self.data_root)
        except FileNotFoundError as e:
            raise FileNotFoundError(f"{e} (or pass data_root=...; the {DATA_ROOT_ENV} folder must hold eth_ucy/)") from None
        train, test = self.split_scenes()
        return eth_ucy_logs(train + [s for s in test if s not in train], root), train, test or None

    @staticmethod
    def _matches(name: str, patterns: list[str]) -> bool:
        group = recording_group(name)
        return any(fnmatch.fnmatchcase(name, p) or fnmatch.fnmatchcase(group, p) for p in patterns)

    def _assign(self, names: list[str], train_pat: list[str] | None, test_pat: list[str] | None) -> dict[str, str]:
        """recording name -> ``"train" | "test" | "unused"``; a pattern matching nothing is an error."""
        for what, pats in (("test_logs", test_pat), ("train_logs", train_pat)):
            for p in pats or []:
                if not any(self._matches(n, [p]) for n in names):
                    groups = sorted({recording_group(n) for n in names})
                    raise ValueError(f"data.{what}: {p!r} matches no recording; recordings: {names}, groups: {groups}")
        out = {}
        for n in names:
            is_test = bool(test_pat) and self._matches(n, test_pat or [])
            is_train = self._matches(n, train_pat) if train_pat is not None else not is_test
            if is_test and is_train:
                raise ValueError(f"data: recording {n!r} is in both the training and the test patterns")
            out[n] = "test" if is_test else "train" if is_train else "unused"
        return out

    # ------------------------------------------------------------------ loading
    def _windows(self, rec: Recording, spec_resampled: bool) -> TrajectoryWindows:
        L = self.obs_len + self.horizon
        where = rec.source or rec.name
        wins = extract_windows(rec, self.obs_len, self.horizon, self.dt)
        if len(wins) == 0:
            st = wins.stats
            if not spec_resampled and st.irregular_steps > 0:
                steps = [float(d) for tr in rec.tracks.values() for d in (tr.t[1:] - tr.t[:-1])]
                step = sorted(steps)[len(steps) // 2] if steps else float("nan")
                raise ValueError(
                    f"{where}: samples are {step:.3g} s apart but dt is {self.dt:g} s and resample is off, so no "
                    "window fits; set resample: true on this log (or dt to its step)"
                )
            if st.tracks_too_short == st.tracks:
                warn_short(rec, (L - 1) * self.dt, where=where)
                return wins
            warnings.warn(
                f"{where}: no {L}-point windows at dt={self.dt:g} s ({st.tracks} tracks, {st.tracks_too_short} shorter "
                f"than one window, {st.gaps} gaps)",
                RecordingWarning,
                stacklevel=3,
            )
        return wins

    @staticmethod
    def _window_set(wins: TrajectoryWindows, recs: dict[str, Recording], group: int, groups: list[str]) -> WindowSet:
        ends = torch.tensor(
            [recs[r].tracks[a].xy[-1].tolist() for a, r in zip(wins.agent_ids, wins.recordings)], dtype=torch.float64
        ).reshape(-1, 2)
        index = {name: i for i, name in enumerate(dict.fromkeys(wins.recordings))}
        rec = torch.tensor([index[r] for r in wins.recordings], dtype=torch.long)
        names = list(index)
        return WindowSet(
            wins.obs.to(torch.float64),
            wins.fut.to(torch.float64),
            ends,
            torch.full((len(wins),), group, dtype=torch.long),
            groups,
            wins.t0.to(torch.float64),
            rec,
            names,
        )

    @staticmethod
    def _cat(parts: list[WindowSet]) -> WindowSet:
        names = [p.scenes[0] for p in parts]
        timed = all(p.t0 is not None and p.recording is not None for p in parts)
        recordings: list[str] = [r for p in parts for r in p.recordings] if timed else []
        offsets = [sum(len(q.recordings) for q in parts[:i]) for i in range(len(parts))]
        return WindowSet(
            torch.cat([p.obs for p in parts]),
            torch.cat([p.fut for p in parts]),
            torch.cat([p.track_end for p in parts]),
            torch.cat([torch.full((len(p),), i, dtype=torch.long) for i, p in enumerate(parts)]),
            names,
            torch.cat([p.t0 for p in parts if p.t0 is not None]) if timed else None,
            torch.cat([p.recording + o for p, o in zip(parts, offsets) if p.recording is not None]) if timed else None,
            recordings,
        )

    @staticmethod
    def _thin(ws: WindowSet, limit: int | None) -> WindowSet:
        if limit is None or len(ws) <= limit:
            return ws
        idx = torch.linspace(0, len(ws) - 1, int(limit)).round().long()
        return ws.subset(idx)

    def setup(self, stage: str | None = None) -> None:
        """Read the recordings (once) and build the splits."""
        if self.train is not None:
            return
        if self.source == "synthetic":
            gen = torch.Generator().manual_seed(self.seed)
            obs, fut = synthetic_walks(self.synthetic_size, self.obs_len, self.horizon, self.dt, generator=gen)
            ends = fut[:, -1].clone()
            self.train = WindowSet(obs, fut, ends, torch.zeros(len(obs), dtype=torch.long), ["synthetic"])
            self.scene_endpoints = {"synthetic": ends.clone()}
            o2, f2 = synthetic_walks(max(1, self.synthetic_size // 4), self.obs_len, self.horizon, self.dt, generator=gen)
            self.test = WindowSet(o2, f2, f2[:, -1].clone(), torch.zeros(len(o2), dtype=torch.long), ["synthetic_test"])
            self.train = self._thin(self.train, self.max_train_windows)
            self.test = self._thin(self.test, self.max_eval_windows)
            self.val = self.test
            return
        specs, train_pat, test_pat = self._specs()
        loaded = load_logs(specs, self.dt, max_gap=self.max_gap)
        recs = {rec.name: rec for rec, _ in loaded}
        time_split = self.source == "logs" and self.split == "time"
        role = {n: "train" for n in recs} if time_split else self._assign(list(recs), train_pat, test_pat)
        # groups in order: training groups in pattern order for the preset, else first appearance
        groups: list[str] = []
        for n in recs:
            g = recording_group(n)
            if g not in groups:
                groups.append(g)
        if self.source == "eth_ucy" and train_pat is not None:
            groups = [g for g in train_pat if g in groups] + [g for g in groups if g not in train_pat]
        train_parts: dict[str, list[TrajectoryWindows]] = {}
        test_parts: dict[str, list[TrajectoryWindows]] = {}
        self.recordings, self.dropped_at_cut = [], 0
        for rec, summary in loaded:
            resample = "resampled_dt" in rec.meta  # put on the grid by load_logs (resample: true)
            wins = self._windows(rec, resample)
            g = recording_group(rec.name)
            entry = {
                "name": rec.name,
                "file": rec.source,
                "group": g,
                "tracks": len(rec.tracks),
                "windows": len(wins),
                "resampled": resample,
                "gaps_split": summary.gaps_split,
            }
            if time_split:
                tr_w, te_w, dropped = self._time_cut(rec, wins)
                self.dropped_at_cut += dropped
                train_parts.setdefault(g, []).append(tr_w)
                test_parts.setdefault(g, []).append(te_w)
                entry.update(split="time", train_windows=len(tr_w), test_windows=len(te_w), dropped_at_cut=dropped)
            else:
                entry["split"] = role[rec.name]
                if role[rec.name] == "train":
                    train_parts.setdefault(g, []).append(wins)
                elif role[rec.name] == "test":
                    test_parts.setdefault(g, []).append(wins)
            self.recordings.append(entry)
        self._recs, self._role = recs, role
        self._train_groups = [g for g in groups if g in train_parts]
        train_sets = []
        for g in groups:
            if g in train_parts:
                ws = concat_windows(train_parts[g])
                train_sets.append(self._window_set(ws, recs, 0, [g]))
                self.scene_endpoints[g] = torch.tensor(
                    [
                        tr.xy[-1].tolist()
                        for r in recs.values()
                        if recording_group(r.name) == g and (time_split or role[r.name] == "train")
                        for tr in r.tracks.values()
                    ],
                    dtype=torch.float64,
                ).reshape(-1, 2)
        test_sets = [self._window_set(concat_windows(test_parts[g]), recs, 0, [g]) for g in groups if g in test_parts]
        if not train_sets or sum(len(w) for w in train_sets) == 0:
            raise ValueError(f"data: no training windows of {self.obs_len + self.horizon} points at dt={self.dt:g} s; {self._report()}")
        self.train = self._thin(self._cat(train_sets), self.max_train_windows)
        if test_sets:
            test = self._cat(test_sets)
            if len(test) == 0:
                raise ValueError(f"data: the test split has no windows; {self._report()}")
            self.test = self._thin(test, self.max_eval_windows)
            self.val = self.test
        else:
            self.test = None
            self.val = self._thin(self.train.subset(slice(None, None, 20)), self.max_eval_windows)

    def _time_cut(self, rec: Recording, wins: TrajectoryWindows) -> tuple[TrajectoryWindows, TrajectoryWindows, int]:
        """Windows that end before the cut (train), start after it (test), and how many straddle it."""
        t_min = min(float(tr.t[0]) for tr in rec.tracks.values())
        t_max = max(float(tr.t[-1]) for tr in rec.tracks.values())
        cut = t_min + (1.0 - self.test_fraction) * (t_max - t_min)
        self._cut[rec.name] = cut
        start = wins.t0 - (self.obs_len - 1) * self.dt
        end = wins.t0 + self.horizon * self.dt
        eps = 1e-9
        tr_idx = torch.nonzero(end <= cut + eps).flatten()
        te_idx = torch.nonzero(start >= cut - eps).flatten()
        return wins[tr_idx], wins[te_idx], len(wins) - len(tr_idx) - len(te_idx)

    def training_recordings(self) -> dict[str, list[Recording]]:
        """The training recordings by group, in training order (call :meth:`setup` first).

        With ``split="time"`` each recording is cut at its split time (samples after it left
        out), so nothing of the test part reaches a model fitted on these (the robot belief's
        :class:`~gsc_torch.training.robot_module.RobotIntentLightningModule`).
        """
        if self.train is None:
            raise RuntimeError("call setup() first")
        if self.source == "synthetic":
            raise RuntimeError("synthetic windows have no recordings (use logs or the ETH/UCY preset)")
        out: dict[str, list[Recording]] = {g: [] for g in self._train_groups}
        for name, rec in self._recs.items():
            g = recording_group(name)
            if g not in out:
                continue
            if name in self._cut:
                rec = _until(rec, self._cut[name])
            elif self._role.get(name) != "train":
                continue
            out[g].append(rec)
        return out

    def _report(self) -> str:
        return (
            "; ".join(f"{r['file'] or r['name']}: {r['tracks']} tracks, {r['windows']} windows ({r['split']})" for r in self.recordings)
            or "no recording read"
        )

    # ------------------------------------------------------------------ convenience views
    @property
    def train_obs(self) -> torch.Tensor:
        assert self.train is not None, "call setup() first"
        return self.train.obs

    @property
    def train_fut(self) -> torch.Tensor:
        assert self.train is not None, "call setup() first"
        return self.train.fut

    def _rank_world(self) -> tuple[int, int]:
        t = getattr(self, "trainer", None)
        if t is None:
            return 0, 1
        return int(t.global_rank), int(t.world_size)

    # ------------------------------------------------------------------ loaders
    def train_dataloader(self) -> BatchList:
        """One batch: this rank's shard ``{"obs", "fut", "index", "num_windows"}``."""
        assert self.train is not None, "call setup() first"
        rank, world = self._rank_world()
        idx = torch.arange(rank, len(self.train), world)
        return BatchList(
            [
                {
                    "obs": self.train.obs[idx],
                    "fut": self.train.fut[idx],
                    "index": idx,
                    "num_windows": torch.tensor(len(self.train)),
                }
            ]
        )

    def _eval_batches(self, ws: WindowSet | None) -> BatchList:
        if ws is None or len(ws) == 0:
            return BatchList([])
        rank, world = self._rank_world()
        mine = ws.subset(torch.arange(rank, len(ws), world)) if world > 1 else ws
        chunks = [slice(i, i + self.eval_batch_size) for i in range(0, len(mine), self.eval_batch_size)]
        return BatchList([{"obs": mine.obs[c], "fut": mine.fut[c]} for c in chunks])

    def val_dataloader(self) -> BatchList:
        return self._eval_batches(self.val)

    def test_dataloader(self) -> BatchList:
        return self._eval_batches(self.test if self.test is not None else self.val)

    def predict_dataloader(self) -> BatchList:
        return self.test_dataloader()

    def describe(self) -> dict[str, Any]:
        """Plain-value summary (what was read, the split, window counts) for checkpoint metadata."""
        if self.source == "logs":
            tr = sorted({r["group"] for r in self.recordings if r["split"] in ("train", "time")})
            te = sorted({r["group"] for r in self.recordings if r["split"] in ("test", "time")})
        elif self.source == "eth_ucy":
            tr, te = self.split_scenes()
        else:
            tr, te = ["synthetic"], ["synthetic_test"]
        out: dict[str, Any] = {
            "source": self.source,
            "train_scenes": tr,
            "test_scenes": te,
            "train_windows": 0 if self.train is None else len(self.train),
            "test_windows": 0 if self.test is None else len(self.test),
            "obs_len": self.obs_len,
            "horizon": self.horizon,
            "dt": self.dt,
        }
        if self.source == "logs":
            out.update(
                split=self.split,
                test_logs=self.test_logs,
                train_logs=self.train_logs,
                test_fraction=self.test_fraction if self.split == "time" else None,
                max_gap=self.max_gap,
                dropped_at_cut=self.dropped_at_cut,
                recordings=[dict(r) for r in self.recordings],
            )
        return out
