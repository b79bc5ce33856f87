"""Lightning training of :class:`~gsc_torch.models.human.HumanIntentModel`.

Fitting happens in two parts:

1. **Closed-form statistics** (:meth:`HumanIntentLightningModule.setup`, every rank on the full
   training set, deterministic): the egocentric modes (k-means), their frequencies, the per-scene
   goals (k-means of where the tracks end), the goal rate and the von Mises concentration.
2. **Kernel hyper-parameters** (``training_step``): full-batch L-BFGS on the exact GP marginal
   likelihood of the training residuals. Each process holds a shard of the windows; its loss is
   ``-(shard MLL) * world_size / (global series x points)``, so the gradient that DDP averages
   is exactly the full-batch gradient, and the value every rank hands to L-BFGS is the global
   loss (all-reduced), so the line searches of all ranks agree.
"""

from __future__ import annotations

import math
import time
from typing import Any, Sequence

import lightning.pytorch as pl
import torch

from ..mixture import GaussianMixture
from ..models.human import HumanIntentModel

__all__ = ["HumanIntentLightningModule", "mixture_metrics", "constant_velocity", "fit_human_model"]


def constant_velocity(obs: torch.Tensor, horizon: int) -> torch.Tensor:
    """``(B x T_obs x 2) -> (B x T x 2)``: the constant-velocity baseline (last two points)."""
    v = obs[:, -1] - obs[:, -2]
    return obs[:, -1:] + v[:, None] * torch.arange(1, horizon + 1, dtype=obs.dtype, device=obs.device)[None, :, None]


def mixture_metrics(mixture: GaussianMixture, fut: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-window metrics of a trajectory mixture against the true future ``fut (B x T x 2)``.

    Returns ``(B,)`` tensors: ``ade``/``fde`` of the most likely component, ``min_ade``/``min_fde``
    over the active components (best-of-K), ``nll`` = ``-log p(future) / T`` (mixture density of
    the flattened future), and ``num_modes`` (active components).
    """
    B, T, _ = fut.shape
    K = mixture.num_components
    mean = mixture.loc.reshape(B, K, 2, T).transpose(-1, -2)
    err = (mean - fut[:, None].to(mean.dtype)).norm(dim=-1)  # B K T
    active = torch.isfinite(mixture.logits)
    ade_k = err.mean(-1).masked_fill(~active, math.inf)
    fde_k = err[..., -1].masked_fill(~active, math.inf)
    top = mixture.logits.argmax(-1)
    bi = torch.arange(B, device=fut.device)
    flat = torch.cat([fut[..., 0], fut[..., 1]], -1).to(mixture.dtype)
    return {
        "ade": ade_k[bi, top],
        "fde": fde_k[bi, top],
        "min_ade": ade_k.min(-1).values,
        "min_fde": fde_k.min(-1).values,
        "nll": -mixture.log_prob(flat) / T,
        "num_modes": active.sum(-1).to(mixture.dtype),
    }


class HumanIntentLightningModule(pl.LightningModule):
    """Fits a :class:`HumanIntentModel` on a :class:`~gsc_torch.training.TrajectoryDataModule`.

    Args:
        obs_len, pred_len, dt, speed_edges, modes_per_bin, kernel, max_modes, prune_threshold,
        min_speed, goal_blend_time, noise_floor: passed to :class:`HumanIntentModel`.
        num_goals: goals learned per training scene (k-means of track endpoints).
        goal_radius: a track "ends at" a goal if its last position is within this distance (m).
        lbfgs_max_iter: L-BFGS iterations per optimizer step (one step per epoch).
        kmeans_restarts: k-means restarts per speed bin.
        seed: seed of the k-means generators.
    """

    def __init__(
        self,
        obs_len: int = 8,
        pred_len: int = 12,
        dt: float = 0.4,
        speed_edges: Sequence[float] = (0.3, 0.9),
        modes_per_bin: int = 5,
        kernel: str = "matern12",
        max_modes: int = 5,
        prune_threshold: float = 1e-3,
        min_speed: float = 0.2,
        goal_blend_time: float = 1.5,
        noise_floor: float = 1e-4,
        num_goals: int = 6,
        goal_radius: float = 2.0,
        lbfgs_max_iter: int = 25,
        kmeans_restarts: int = 3,
        seed: int = 0,
    ) -> None:
        super().__init__()
        speed_edges = [float(e) for e in speed_edges]
        self.save_hyperparameters()
        self.model = HumanIntentModel(
            obs_len=obs_len,
            pred_len=pred_len,
            dt=dt,
            speed_edges=speed_edges,
            modes_per_bin=modes_per_bin,
            kernel=kernel,
            max_modes=max_modes,
            prune_threshold=prune_threshold,
            min_speed=min_speed,
            goal_blend_time=goal_blend_time,
            noise_floor=noise_floor,
        )
        self._stats: tuple[int, tuple[int, ...], torch.Tensor, torch.Tensor] | None = None
        self.fit_seconds: float = 0.0
        self._fit_start = 0.0

    # ------------------------------------------------------------------ closed-form part
    def fit_statistics(self, datamodule: Any) -> None:
        """Modes, frequencies, scene goals, goal rate and kappa from ``datamodule.train``."""
        hp = self.hparams
        train = datamodule.train
        g = torch.Generator().manual_seed(int(hp.seed))
        self.model.fit_modes(train.obs, train.fut, generator=g, restarts=int(hp.kmeans_restarts))
        goal_xy = torch.full_like(train.track_end, float("nan"))
        for si, scene in enumerate(train.scenes):
            ends = datamodule.scene_endpoints.get(scene)
            if ends is None or ends.shape[0] == 0:
                continue
            goals = self.model.fit_scene_goals(
                scene, ends, int(hp.num_goals), generator=torch.Generator().manual_seed(int(hp.seed) + 1 + si)
            )
            sel = train.scene == si
            te = train.track_end[sel]
            d = torch.cdist(te, goals)
            near = d.min(-1)
            hit = torch.isfinite(te).all(-1) & (near.values <= float(hp.goal_radius))
            gx = goals[near.indices]
            goal_xy[sel] = torch.where(hit[:, None], gx, torch.full_like(gx, float("nan")))
        self.model.fit_goal_statistics(train.obs, goal_xy)

    def setup(self, stage: str) -> None:
        if stage == "fit":
            dm = self.trainer.datamodule
            if dm is None or getattr(dm, "train", None) is None:
                raise RuntimeError("HumanIntentLightningModule needs a TrajectoryDataModule (set up) to fit")
            self.fit_statistics(dm)

    def on_fit_start(self) -> None:
        self._fit_start = time.perf_counter()

    def on_fit_end(self) -> None:
        self.fit_seconds = time.perf_counter() - self._fit_start

    # ------------------------------------------------------------------ GP hyper-parameters
    def _batch_stats(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        obs = batch["obs"]
        key = (obs.data_ptr(), tuple(obs.shape))
        if self._stats is None or (self._stats[0], self._stats[1]) != key:
            S, c = self.model.residual_statistics(obs, batch["fut"])
            self._stats = (key[0], key[1], S, c)
        return self._stats[2], self._stats[3]

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        S, c = self._batch_stats(batch)
        world = max(1, int(self.trainer.world_size))
        denom = 2.0 * float(batch["num_windows"]) * S.shape[-1]
        local = -self.model.marginal_log_likelihood(S, c).sum() * (world / denom)
        if world > 1:
            total = self.trainer.strategy.reduce(local.detach().clone(), reduce_op="mean")
            loss = local + (total - local).detach()
        else:
            loss = local
        self.log("train_nll", loss.detach(), prog_bar=True, on_step=True, on_epoch=False, batch_size=1)
        return loss

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.LBFGS(
            self.model.parameters(), lr=1.0, max_iter=int(self.hparams.lbfgs_max_iter), line_search_fn="strong_wolfe"
        )

    # ------------------------------------------------------------------ evaluation
    def _evaluate(self, batch: dict[str, torch.Tensor], prefix: str) -> None:
        with torch.no_grad():
            gm = self.model.predict(batch["obs"], batch["fut"].shape[1])
            m = mixture_metrics(gm, batch["fut"])
            cv = constant_velocity(batch["obs"], batch["fut"].shape[1])
            e = (cv - batch["fut"]).norm(dim=-1)
        n = batch["obs"].shape[0]
        for k, v in m.items():
            self.log(f"{prefix}_{k}", v.mean(), on_epoch=True, batch_size=n, sync_dist=True, prog_bar=k in ("ade", "min_ade"))
        self.log(f"{prefix}_cv_ade", e.mean(), on_epoch=True, batch_size=n, sync_dist=True)
        self.log(f"{prefix}_cv_fde", e[:, -1].mean(), on_epoch=True, batch_size=n, sync_dist=True)

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        self._evaluate(batch, "val")

    def test_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        self._evaluate(batch, "test")

    def predict_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> GaussianMixture:
        with torch.no_grad():
            return self.model.predict(batch["obs"], self.model.pred_len)

    # ------------------------------------------------------------------ checkpoints / callbacks
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        from ..models.human_checkpoint import checkpoint_dict

        checkpoint["human_model"] = checkpoint_dict(self.model)

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        data = checkpoint.get("human_model")
        if isinstance(data, dict):
            for scene, entry in data.get("scene_goals", {}).items():
                self.model.scene_goals[scene] = (entry["goals"].to(torch.float64), entry["log_prior"].to(torch.float64))

    def configure_callbacks(self) -> list[pl.Callback]:
        from .checkpoint import ExportHumanModel

        if any(isinstance(cb, ExportHumanModel) for cb in self.trainer.callbacks):
            return []
        return [ExportHumanModel()]


def fit_human_model(
    datamodule: Any,
    max_epochs: int = 4,
    trainer_kwargs: dict[str, Any] | None = None,
    **module_kwargs: Any,
) -> tuple[HumanIntentModel, float]:
    """Train with Lightning in-process and return ``(model, seconds)`` (no logger, no files).

    ``seconds`` covers the data-independent fit (statistics + L-BFGS), not reading the scenes.
    """
    from .checkpoint import ExportHumanModel

    datamodule.setup("fit")
    module_kwargs.setdefault("obs_len", datamodule.obs_len)
    module_kwargs.setdefault("pred_len", datamodule.pred_len)
    module_kwargs.setdefault("dt", datamodule.dt)
    module = HumanIntentLightningModule(**module_kwargs)
    kw: dict[str, Any] = dict(
        max_epochs=max_epochs,
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_model_summary=False,
        enable_progress_bar=False,
        num_sanity_val_steps=0,
        limit_val_batches=0,
        callbacks=[ExportHumanModel(enabled=False)],
    )
    kw.update(trainer_kwargs or {})
    trainer = pl.Trainer(**kw)
    t0 = time.perf_counter()
    trainer.fit(module, datamodule=datamodule)
    return module.model, time.perf_counter() - t0
