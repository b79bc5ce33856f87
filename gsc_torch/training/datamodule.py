"""Leave-one-scene-out ETH/UCY windows for Lightning, full-batch and sharded across processes.

:class:`TrajectoryDataModule` reads the scenes with :mod:`gsc_torch.data`, cuts
``obs_len + horizon`` windows, and serves

* ``train``: **one** batch per process holding that process's shard of all training windows
  (every ``world_size``-th window, starting at the rank), plus the global window count, so a
  loss ``shard sum / global count * world_size`` averaged by DDP equals the full-batch loss;
* ``val`` / ``test``: the held-out scene's windows in chunks of ``eval_batch_size`` (each
  process takes every ``world_size``-th window). Validation only reports metrics; nothing is
  selected on it. With ``test_scene=None`` every scene trains and ``val`` is every 20th training
  window.

The loaders are :class:`BatchList` sequences of dict batches (not ``DataLoader`` objects): the whole
training set is one tensor batch, so there is nothing for worker processes or samplers to do.
Every process also keeps the full training set (:attr:`TrajectoryDataModule.train_obs`, ...)
for the closed-form fits (k-means of the modes, goals), which are then identical on all ranks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import lightning.pytorch as pl
import torch

from ..data import (
    DATA_ROOT_ENV,
    SCENES,
    TEST_SCENES,
    concat_windows,
    data_root,
    extract_windows,
    leave_one_out,
    load_scene,
)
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
    """

    obs: torch.Tensor
    fut: torch.Tensor
    track_end: torch.Tensor
    scene: torch.Tensor
    scenes: list[str]

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    def subset(self, index: torch.Tensor | slice) -> "WindowSet":
        return WindowSet(self.obs[index], self.fut[index], self.track_end[index], self.scene[index], self.scenes)


class TrajectoryDataModule(pl.LightningDataModule):
    """ETH/UCY (or synthetic) windows with a leave-one-scene-out split.

    Args:
        test_scene: held-out scene (one of ``eth, hotel, univ, zara1, zara2``), or ``None`` to
            train on every scene (``train_scenes`` or all of :data:`gsc_torch.data.SCENES`).
        data_root: folder holding ``eth_ucy/``; default the ``GSC_DATA_ROOT`` environment variable.
        obs_len, horizon, dt: window layout (8 + 12 at 0.4 s in the usual protocol).
        include_extras: also train on ``zara3`` and ``uni_examples``.
        train_scenes: explicit training scenes (overrides the leave-one-out choice).
        max_train_windows: keep at most this many training windows (evenly strided; for quick runs).
        max_eval_windows: likewise for the validation / test windows.
        eval_batch_size: windows per validation / test batch.
        source: ``"eth_ucy"`` (real recordings) or ``"synthetic"`` (:func:`synthetic_walks`,
            for tests without data).
        synthetic_size: windows per synthetic split.
        seed: seed of the synthetic windows.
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
        source: str = "eth_ucy",
        synthetic_size: int = 2000,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if source not in ("eth_ucy", "synthetic"):
            raise ValueError(f"source must be 'eth_ucy' or 'synthetic', got {source!r}")
        if source == "eth_ucy" and test_scene is not None and test_scene not in TEST_SCENES:
            raise ValueError(f"test_scene must be one of {list(TEST_SCENES)} or None, got {test_scene!r}")
        self.save_hyperparameters()
        self.test_scene = test_scene
        self.data_root = data_root
        self.obs_len, self.horizon, self.dt = int(obs_len), int(horizon), float(dt)
        self.include_extras = include_extras
        self.train_scene_names = list(train_scenes) if train_scenes is not None else None
        self.max_train_windows, self.max_eval_windows = max_train_windows, max_eval_windows
        self.eval_batch_size = int(eval_batch_size)
        self.source, self.synthetic_size, self.seed = source, int(synthetic_size), int(seed)
        self.train: WindowSet | None = None
        self.test: WindowSet | None = None
        self.val: WindowSet | None = None
        #: scene -> (P x 2) where every track of the scene ends (training scenes only).
        self.scene_endpoints: dict[str, torch.Tensor] = {}

    # ------------------------------------------------------------------ loading
    def split_scenes(self) -> tuple[list[str], list[str]]:
        """``(train_scenes, test_scenes)`` of this module."""
        if self.train_scene_names is not None:
            test = [] if self.test_scene is None else [self.test_scene]
            return [s for s in self.train_scene_names if s not in test], test
        if self.test_scene is None:
            return list(SCENES), []
        return leave_one_out(self.test_scene, include_extras=self.include_extras)

    def _load(self, scene: str, root: Any) -> tuple[WindowSet, torch.Tensor]:
        recs = load_scene(scene, root)
        wins = concat_windows([extract_windows(r, self.obs_len, self.horizon, self.dt) for r in recs])
        by_name = {r.name: r for r in recs}
        ends = torch.tensor(
            [by_name[rec].tracks[a].xy[-1].tolist() for a, rec in zip(wins.agent_ids, wins.recordings)],
            dtype=torch.float64,
        ).reshape(-1, 2)
        endpoints = torch.tensor(
            [tr.xy[-1].tolist() for r in recs for tr in r.tracks.values()], dtype=torch.float64
        ).reshape(-1, 2)
        ws = WindowSet(
            wins.obs.to(torch.float64), wins.fut.to(torch.float64), ends, torch.zeros(len(wins), dtype=torch.long), [scene]
        )
        return ws, endpoints

    @staticmethod
    def _cat(parts: list[WindowSet]) -> WindowSet:
        names = [p.scenes[0] for p in parts]
        return WindowSet(
            torch.cat([p.obs for p in parts]),
            torch.cat([p.fut for p in parts]),
            torch.cat([p.track_end for p in parts]),
            torch.cat([torch.full((len(p),), i, dtype=torch.long) for i, p in enumerate(parts)]),
            names,
        )

    @staticmethod
    def _thin(ws: WindowSet, limit: int | None) -> WindowSet:
        if limit is None or len(ws) <= limit:
            return ws
        idx = torch.linspace(0, len(ws) - 1, int(limit)).round().long()
        return ws.subset(idx)

    def setup(self, stage: str | None = None) -> None:
        """Read the scenes (once) and build the splits."""
        if self.train is not None:
            return
        if self.source == "synthetic":
            g = torch.Generator().manual_seed(self.seed)
            obs, fut = synthetic_walks(self.synthetic_size, self.obs_len, self.horizon, self.dt, generator=g)
            ends = fut[:, -1].clone()
            self.train = WindowSet(obs, fut, ends, torch.zeros(len(obs), dtype=torch.long), ["synthetic"])
            self.scene_endpoints = {"synthetic": ends.clone()}
            o2, f2 = synthetic_walks(max(1, self.synthetic_size // 4), self.obs_len, self.horizon, self.dt, generator=g)
            self.test = WindowSet(o2, f2, f2[:, -1].clone(), torch.zeros(len(o2), dtype=torch.long), ["synthetic_test"])
            self.train = self._thin(self.train, self.max_train_windows)
            self.test = self._thin(self.test, self.max_eval_windows)
            self.val = self.test
            return
        try:
            root = data_root(self.data_root)
        except FileNotFoundError as e:
            raise FileNotFoundError(
                f"{e} (or pass data_root=...; the {DATA_ROOT_ENV} folder must hold eth_ucy/)"
            ) from None
        train_scenes, test_scenes = self.split_scenes()
        parts = []
        for s in train_scenes:
            ws, endpoints = self._load(s, root)
            parts.append(ws)
            self.scene_endpoints[s] = endpoints
        self.train = self._thin(self._cat(parts), self.max_train_windows)
        if test_scenes:
            self.test = self._thin(self._cat([self._load(s, root)[0] for s in test_scenes]), self.max_eval_windows)
            self.val = self.test
        else:
            self.test = None
            self.val = self._thin(self.train.subset(slice(None, None, 20)), self.max_eval_windows)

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
        """Plain-value summary (scenes, window counts) for checkpoint metadata."""
        tr, te = self.split_scenes() if self.source == "eth_ucy" else (["synthetic"], ["synthetic_test"])
        return {
            "source": self.source,
            "train_scenes": tr,
            "test_scenes": te,
            "train_windows": 0 if self.train is None else len(self.train),
            "test_windows": 0 if self.test is None else len(self.test),
            "obs_len": self.obs_len,
            "horizon": self.horizon,
            "dt": self.dt,
        }

