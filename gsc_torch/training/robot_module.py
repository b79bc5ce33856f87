"""Lightning training of :class:`~gsc_torch.models.RobotIntentModel` from recorded walkers.

The robot belief (paper Eq. III.1, robot part) has four numbers that say how the platform's
future relates to its plan: the kernel's ``lengthscale`` and ``outputscale`` and the white
``noise`` (how far a real path strays from the planned path of its homotopy class), and the class
temperature ``τ`` (how often the cheaper class is taken). They are fitted here from the walkers of
the training scenes, each walker standing in for the platform:

1. **Problems** (:func:`recorded_problems`, in ``setup``): windows of the training recordings (your
   logs or the ETH/UCY preset; the data module's split, its ``obs_len``, ``horizon``, ``dt``); the start is the walker's last
   observed position, the goal where the walker is ``horizon`` steps later, the crowd the other
   people's recorded positions over the horizon (the ``max_people`` that come closest to the
   walker). A seeded subsample of at most ``max_problems`` per scene.
2. **Plan** with the model's planner; the walker's own homotopy class is the planned class with
   the signature of the recorded path (:meth:`RobotIntentModel.observed_class`).
3. **Kernel** (:meth:`RobotIntentModel.fit_kernel`, anchored at the start): the residual of the
   recorded future against its class's planned path, re-timed to the walker's recent speed as
   the crowd evaluation does (``robot_speed: operator``).
4. **Temperature** (:meth:`RobotIntentModel.fit_temperature`): maximum likelihood of the classes
   taken, over the problems with two or more classes.

Everything is deterministic (seeded subsample, seeded planner), so ``gsc-train`` reproduces a
checkpoint bit-identically. :class:`ExportRobotModel` writes the plain robot checkpoint
(:mod:`gsc_torch.models.robot_checkpoint`) when the fit ends.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, NamedTuple

import lightning.pytorch as pl
import torch
from lightning.fabric.utilities.data import AttributeDict
from lightning.pytorch.utilities.rank_zero import rank_zero_info

from ..data import crowd_window, extract_windows, scene_grid
from ..geometry import point_at_arc_length
from ..models import RobotIntentModel
from ..models.robot_checkpoint import save_robot_checkpoint

__all__ = ["RobotProblems", "recorded_problems", "RobotIntentLightningModule", "ExportRobotModel"]


class RobotProblems(NamedTuple):
    """``B`` planning problems from recorded walkers (float64).

    Attributes:
        start: ``(B x 2)`` last observed position; goal: ``(B x 2)`` position ``horizon`` steps later;
        future: ``(B x T x 2)`` the recorded future; crowd: ``(B x T x M x 2)`` the other people over
        the horizon (NaN = absent); speed: ``(B,)`` recent speed (m/s) over the prefix's last
        ``speed_window`` steps; scene: ``(B,)`` int64 index into the scene list.
    """

    start: torch.Tensor
    goal: torch.Tensor
    future: torch.Tensor
    crowd: torch.Tensor
    speed: torch.Tensor
    scene: torch.Tensor


def recorded_problems(
    recordings: dict[str, list[Any]],
    obs_len: int,
    horizon: int,
    dt: float,
    *,
    max_problems: int = 500,
    max_people: int = 3,
    min_speed: float = 0.2,
    speed_window: int = 3,
    seed: int = 0,
) -> RobotProblems:
    """:class:`RobotProblems` of the ``recordings`` of each scene or log group (at most
    ``max_problems`` per group, seeded); :meth:`TrajectoryDataModule.training_recordings`."""
    parts: list[tuple[torch.Tensor, ...]] = []
    for si, recs in enumerate(recordings.values()):
        rows: list[tuple[int, int]] = []
        wins = [extract_windows(r, obs_len, horizon, dt) for r in recs]
        grids: dict[int, Any] = {}  # each recording gridded once, when a problem first needs it
        speeds: list[torch.Tensor] = []  # each window's recent speed (m/s)
        for ri, w in enumerate(wins):
            last = w.obs[:, -1].to(torch.float64)
            prev = w.obs[:, -1 - speed_window].to(torch.float64)
            speeds.append((last - prev).norm(dim=-1) / (speed_window * dt))
            moving = (speeds[-1] > min_speed) & torch.isfinite(w.fut).all((-1, -2))
            rows += [(ri, int(i)) for i in torch.nonzero(moving).flatten()]
        g = torch.Generator().manual_seed(seed + si)
        pick = torch.randperm(len(rows), generator=g)[:max_problems].sort().values
        for j in pick.tolist():
            ri, i = rows[j]
            w, rec = wins[ri], recs[ri]
            obs, fut = w.obs[i].to(torch.float64), w.fut[i].to(torch.float64)
            if ri not in grids:
                grids[ri] = scene_grid(rec, dt)
            crowd = crowd_window(grids[ri], w.agent_ids[i], float(w.t0[i]), horizon, dt)
            assert isinstance(crowd, torch.Tensor)
            crowd = crowd.to(torch.float64)  # T M 2
            d = (crowd - fut[:, None]).norm(dim=-1).nan_to_num(float("inf")).amin(0)  # M
            keep = torch.argsort(d, stable=True)[:max_people]
            keep = keep[torch.isfinite(d[keep])]
            c = torch.full((horizon, max_people, 2), float("nan"), dtype=torch.float64)
            c[:, : len(keep)] = crowd[:, keep]
            parts.append((obs[-1], fut[-1], fut, c, speeds[ri][i], torch.tensor(si)))
    if not parts:
        raise ValueError(f"no moving walker with a full future in {list(recordings)}")
    return RobotProblems(*(torch.stack([p[j] for p in parts]) for j in range(6)))


def _retime(paths: torch.Tensor, start: torch.Tensor, speed: torch.Tensor, dt: float) -> torch.Tensor:
    """Paths ``(B x T x 2)`` from ``start (B x 2)`` re-sampled by arc length at ``speed (B) * k dt``
    (stopping at their end): the route kept, the timing the walker's."""
    T = paths.shape[1]
    pts = torch.cat([start[:, None], paths], 1)  # B T+1 2
    return point_at_arc_length(pts, speed[:, None] * dt * torch.arange(1, T + 1, dtype=paths.dtype), eps=1e-12)


class RobotIntentLightningModule(pl.LightningModule):
    """Fits a :class:`RobotIntentModel`'s kernel, noise and class temperature from recorded walkers.

    Args:
        model: the :class:`RobotIntentModel` (its planner plans the problems; default settings
            if None). Its planner's ``horizon`` and ``dt`` must be the data module's.
        max_problems: problems per training scene (seeded subsample).
        max_people: the people nearest to the walker that the planner sees.
        min_speed: walkers slower than this (m/s) over the prefix's end are left out.
        speed_window: steps of the prefix the walker's recent speed is measured over.
        retime: compare the recorded future with the planned path re-timed to the walker's
            recent speed (what the crowd evaluation's ``robot_speed: operator`` predicts), not
            with the planner's own timing.
        kernel_max_iter, temperature_max_iter: L-BFGS iterations of the two fits.
        batch_size: problems per planner call.
        seed: seed of the subsample and of the planner's generator.

    The fit runs once, in the first training step (manual optimisation; more epochs change
    nothing). Logged: the fitted values and the fit's diagnostics (``robot_*``).
    """

    hparams: AttributeDict  # what save_hyperparameters() stores (Lightning declares AttributeDict | MutableMapping)

    def __init__(
        self,
        model: RobotIntentModel | None = None,
        max_problems: int = 500,
        max_people: int = 3,
        min_speed: float = 0.2,
        speed_window: int = 3,
        retime: bool = True,
        kernel_max_iter: int = 100,
        temperature_max_iter: int = 50,
        batch_size: int = 512,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(ignore=["model"])
        self.model = model if model is not None else RobotIntentModel()
        self.automatic_optimization = False
        self.problems: RobotProblems | None = None
        self.scenes: list[str] = []
        self.fit_result: dict[str, float] = {}
        self.fit_seconds = 0.0

    # ------------------------------------------------------------------ data
    def setup(self, stage: str) -> None:
        if stage != "fit" or self.problems is not None:
            return
        dm = self.trainer.datamodule  # type: ignore[attr-defined]  # Lightning sets it; Trainer does not declare it
        if dm is None or not hasattr(dm, "training_recordings"):
            raise RuntimeError("RobotIntentLightningModule needs a TrajectoryDataModule (its recordings, split, obs_len, horizon, dt)")
        if getattr(dm, "source", "eth_ucy") == "synthetic":
            raise RuntimeError(
                "the robot model is fitted from recordings (data.logs or the ETH/UCY preset): it needs the crowd around each walker"
            )
        planner = self.model.planner
        if int(planner.horizon) != int(dm.horizon) or abs(float(planner.dt) - float(dm.dt)) > 1e-12:
            raise ValueError(
                f"the planner plans horizon={planner.horizon} at dt={planner.dt}, the data module has horizon={dm.horizon}, dt={dm.dt}"
            )
        hp = self.hparams
        dm.setup("fit")
        recordings = dm.training_recordings()
        self.scenes = list(recordings)
        self.problems = recorded_problems(
            recordings,
            int(dm.obs_len),
            int(dm.horizon),
            float(dm.dt),
            max_problems=int(hp.max_problems),
            max_people=int(hp.max_people),
            min_speed=float(hp.min_speed),
            speed_window=int(hp.speed_window),
            seed=int(hp.seed),
        )

    def train_dataloader(self) -> list[dict[str, torch.Tensor]]:
        return [{"index": torch.zeros(1)}]  # one step: the fit is full-batch on self.problems

    # ------------------------------------------------------------------ fit
    @torch.no_grad()
    def _plan(self, pb: RobotProblems) -> tuple[Any, torch.Tensor]:
        from ..models.planner import PlannerOutput

        outs, chosen = [], []
        g = torch.Generator().manual_seed(int(self.hparams.seed))
        n = pb.start.shape[0]
        for i in range(0, n, int(self.hparams.batch_size)):
            sl = slice(i, i + int(self.hparams.batch_size))
            start, goal, crowd = pb.start[sl], pb.goal[sl], pb.crowd[sl]
            out = self.model.plan(start, goal, None, None, crowd=crowd, generator=g)
            outs.append(out)
            chosen.append(self.model.observed_class(out, pb.future[sl], start, goal, crowd=crowd))
        plan = PlannerOutput(*(torch.cat([o[j] for o in outs]) for j in range(len(outs[0]))))
        return plan, torch.cat(chosen)

    def fit_robot(self) -> dict[str, float]:
        """Plan every problem, then fit the kernel and the temperature (see the module docstring)."""
        assert self.problems is not None
        t0 = time.perf_counter()
        pb = self.problems
        plan, chosen = self._plan(pb)
        hit = chosen >= 0
        if int(hit.sum()) < 2:
            raise ValueError(f"only {int(hit.sum())} of {len(chosen)} recorded paths fall into a planned class")
        idx = chosen.clamp_min(0)[:, None, None, None].expand(-1, 1, *plan.paths.shape[2:])
        path = plan.paths.gather(1, idx).squeeze(1)  # B T 2
        if bool(self.hparams.retime):
            path = _retime(path, pb.start, pb.speed, float(self.model.planner.dt))
        kernel = self.model.fit_kernel(pb.future[hit], path[hit], anchored=True, iterations=int(self.hparams.kernel_max_iter))
        temp = self.model.fit_temperature(plan, chosen, max_iter=int(self.hparams.temperature_max_iter))
        classes = plan.valid.sum(-1).double()
        self.fit_seconds = time.perf_counter() - t0
        return {
            **kernel,
            "temperature": temp["temperature"],
            "temperature_log_lik": temp["log_lik"],
            "problems": float(len(chosen)),
            "matched_rate": float(hit.double().mean()),
            "multi_class_problems": temp["problems"],
            "cheapest_rate": temp["cheapest_rate"],
            "mean_classes": float(classes.mean()),
            "rms_deviation": float((pb.future[hit] - path[hit]).norm(dim=-1).pow(2).mean().sqrt()),
            "fit_seconds": self.fit_seconds,
        }

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        if self.fit_result:
            return
        self.fit_result = self.fit_robot()
        for k, v in self.fit_result.items():
            self.log(f"robot_{k}", float(v), on_step=True, on_epoch=False, batch_size=1)

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        """Nothing to validate per batch (the recipes set ``limit_val_batches: 0``)."""

    def configure_optimizers(self) -> None:
        return None  # the fits run their own L-BFGS (gsc_torch.models.fitting.minimize)

    def configure_callbacks(self) -> list[pl.Callback]:
        # Trainer.callbacks: set by Lightning's callback connector, not declared on the class
        if any(isinstance(cb, ExportRobotModel) for cb in self.trainer.callbacks):  # type: ignore[attr-defined]
            return []
        return [ExportRobotModel()]


class ExportRobotModel(pl.Callback):
    """Write the fitted robot checkpoint when ``fit`` ends (rank 0, atomically).

    Args:
        path: file to write; default ``<run dir>/<filename>``.
        filename: file name inside the run dir when ``path`` is not given.
        enabled: set ``False`` to write nothing.
    """

    def __init__(self, path: str | None = None, filename: str = "robot_model.pt", enabled: bool = True) -> None:
        self.path, self.filename, self.enabled = path, filename, enabled
        self.last_path: Path | None = None

    def on_fit_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not self.enabled or not isinstance(pl_module, RobotIntentLightningModule) or not pl_module.fit_result:
            return
        path = Path(self.path) if self.path is not None else Path(trainer.log_dir or trainer.default_root_dir) / self.filename
        if not trainer.is_global_zero:
            return
        meta: dict[str, Any] = {"train_scenes": list(pl_module.scenes), "fit": dict(pl_module.fit_result)}
        dm = getattr(trainer, "datamodule", None)
        if dm is not None:
            meta["test_scenes"] = list(dm.describe()["test_scenes"])
            meta["obs_len"], meta["horizon"], meta["dt"] = int(dm.obs_len), int(dm.horizon), float(dm.dt)
        meta["hparams"] = dict(pl_module.hparams)
        meta["fit"].pop("fit_seconds", None)  # not reproducible: kept out of the file
        save_robot_checkpoint(pl_module.model, path, meta=meta)
        self.last_path = path
        rank_zero_info(f"exported robot model to {path}")
