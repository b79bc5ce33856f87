"""Lightning training of :class:`~gsc_torch.models.human.HumanIntentModel`.

Fitting happens in three parts:

1. **Initialisation** (:meth:`HumanIntentLightningModule.setup`, every rank on the full training
   set, deterministic): the intention offsets by k-means of the heading-frame residuals per unit
   speed, each window weighted by its squared speed (``kmeans_weighting``), and their frequencies; scene goals and goal statistics only with ``num_goals > 0``.
2. **Learned parameters** (``training_step``): full-batch L-BFGS on the exact mixture NLL of the
   true futures given the prefixes (:func:`gsc_torch.models.human.mixture_nll`). Each process
   holds a shard of the windows; its loss is ``(shard NLL) * world_size / (global windows x
   steps)``, so the gradient that DDP averages is exactly the full-batch gradient, and the value
   every rank hands to L-BFGS is the global loss (all-reduced), so the line searches agree.
3. **The standing regime** (``stationary=True``; :meth:`HumanIntentLightningModule.on_train_epoch_end`,
   every rank on the full training set, deterministic): its 3 scalars by the NLL of the whole
   mixture with the modes fixed (:func:`gsc_torch.models.human.fit_standing_regime`).
"""

from __future__ import annotations

import inspect
import math
import time
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.fabric.utilities.data import AttributeDict

from ..mixture import GaussianMixture
from ..models.human import (
    KMEANS_WEIGHTINGS,
    HumanIntentModel,
    TrainingStatistics,
    fit_base_noise,
    fit_standing_regime,
    init_modes,
    mixture_nll,
    precompute,
)

__all__ = ["HumanIntentLightningModule", "mixture_metrics", "constant_velocity", "train_human_model"]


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

    The module is the training system around the model: the model's own hyper-parameters are
    its constructor's (given once, as ``model``); the arguments here are about training only.

    Args:
        model: the :class:`HumanIntentModel` to fit (default: ``HumanIntentModel()``). In a
            recipe, ``model: {class_path: gsc_torch.models.HumanIntentModel, init_args: ...}``;
            ``gsc-train`` links ``obs_len``, ``horizon`` and ``dt`` from the data module into it.
        num_goals: goals learned per training scene (k-means of track endpoints); 0 = none (default:
            goal modes did not help on leave-one-scene-out ETH/UCY).
        goal_radius: a track "ends at" a goal if its last position is within this distance (m).
        lbfgs_max_iter: L-BFGS iterations per optimizer step (one step per epoch).
        kmeans_restarts: k-means restarts of the mode initialisation.
        kmeans_weighting: how the mode initialisation weighs the windows (``"metres"``: by squared
            speed, the error in metres; ``"unit_speed"``: all alike; see
            :func:`gsc_torch.models.human.init_modes`).
        seed: seed of the k-means generators.
    """

    hparams: AttributeDict  # what save_hyperparameters() stores (Lightning declares AttributeDict | MutableMapping)

    def __init__(
        self,
        model: HumanIntentModel | None = None,
        num_goals: int = 0,
        goal_radius: float = 2.0,
        lbfgs_max_iter: int = 100,
        kmeans_restarts: int = 3,
        kmeans_weighting: str = "metres",
        seed: int = 0,
    ) -> None:
        super().__init__()
        if kmeans_weighting not in KMEANS_WEIGHTINGS:
            raise ValueError(f"kmeans_weighting must be one of {KMEANS_WEIGHTINGS}, got {kmeans_weighting!r}")
        self.save_hyperparameters(ignore=["model"])  # the model's own settings live in its config
        self.model = model if model is not None else HumanIntentModel()
        self._stats: tuple[int, tuple[int, ...], TrainingStatistics] | None = None
        self._split_stats: TrainingStatistics | None = None  # set by fit_statistics
        self.fit_seconds: float = 0.0
        self._fit_start = 0.0

    # ------------------------------------------------------------------ closed-form part
    def fit_statistics(self, datamodule: Any) -> None:
        """``q`` of the base GP, mode initialisation (k-means) and, with ``num_goals > 0``, scene goals, goal rate and kappa."""
        hp = self.hparams
        train = datamodule.train
        fit_base_noise(self.model, train.obs, train.fut)
        for p in self.model.standing_parameters():  # fitted after the modes (on_train_epoch_end), not by the modes' loss
            p.requires_grad_(False)
        stats = precompute(self.model, train.obs, train.fut)
        self._split_stats = stats  # the whole split's constants, for the standing regime's fit after the modes
        init_modes(
            self.model,
            stats,
            torch.Generator().manual_seed(int(hp.seed)),
            restarts=int(hp.kmeans_restarts),
            weighting=str(hp.get("kmeans_weighting", "metres")),
        )
        self.model.fitted.fill_(True)  # learned from data from here on (the export callback may run before on_fit_end)
        if int(hp.num_goals) <= 0:
            return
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
            near = torch.cdist(te, goals).min(-1)
            hit = torch.isfinite(te).all(-1) & (near.values <= float(hp.goal_radius))
            gx = goals[near.indices]
            goal_xy[sel] = torch.where(hit[:, None], gx, torch.full_like(gx, float("nan")))
        self.model.fit_goal_statistics(train.obs, goal_xy)

    def setup(self, stage: str) -> None:
        if stage == "fit":
            dm = self.trainer.datamodule  # type: ignore[attr-defined]  # Lightning sets it; Trainer does not declare it
            if dm is None or getattr(dm, "train", None) is None:
                raise RuntimeError("HumanIntentLightningModule needs a TrajectoryDataModule (set up) to fit")
            self.fit_statistics(dm)

    def on_fit_start(self) -> None:
        self._fit_start = time.perf_counter()

    def on_fit_end(self) -> None:
        self.fit_seconds = time.perf_counter() - self._fit_start
        self.model.fitted.fill_(True)

    # ------------------------------------------------------------------ learned parameters
    def _batch_stats(self, batch: dict[str, torch.Tensor]) -> TrainingStatistics:
        obs = batch["obs"]
        key = (obs.data_ptr(), tuple(obs.shape))
        if self._stats is None or (self._stats[0], self._stats[1]) != key:
            self._stats = (key[0], key[1], precompute(self.model, obs, batch["fut"]))
        return self._stats[2]

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        stats = self._batch_stats(batch)
        world = max(1, int(self.trainer.world_size))
        denom = float(batch["num_windows"]) * batch["fut"].shape[1]
        local = mixture_nll(self.model, stats, standing=False).sum() * (world / denom)
        if world > 1:
            total = self.trainer.strategy.reduce(local.detach().clone(), reduce_op="mean")
            loss = local + (total - local).detach()
        else:
            loss = local
        self.log("train_nll", loss.detach(), prog_bar=True, on_step=True, on_epoch=False, batch_size=1)
        return loss

    def on_train_epoch_end(self) -> None:
        """With ``stationary=True``: fit the standing regime on the whole training split, the modes
        fixed (every rank does the same deterministic fit, as for ``q`` in :meth:`setup`; this
        hook runs before a monitoring checkpoint callback and before the export)."""
        if not self.model.stationary:
            return
        if self._split_stats is None:
            raise RuntimeError("the standing regime's fit needs fit_statistics (setup) to have run")
        with torch.enable_grad():
            fit_standing_regime(self.model, self._split_stats)

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.LBFGS(
            self.model.mode_parameters(), lr=1.0, max_iter=int(self.hparams.lbfgs_max_iter), line_search_fn="strong_wolfe"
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
            return self.model.predict(batch["obs"], self.model.horizon)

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

        # Trainer.callbacks: set by Lightning's callback connector, not declared on the class
        if any(isinstance(cb, ExportHumanModel) for cb in self.trainer.callbacks):  # type: ignore[attr-defined]
            return []
        return [ExportHumanModel()]


def train_human_model(
    datamodule: Any,
    max_epochs: int = 4,
    trainer_kwargs: dict[str, Any] | None = None,
    **module_kwargs: Any,
) -> tuple[HumanIntentModel, float]:
    """Train with Lightning in-process and return ``(model, seconds)`` (no logger, no files).

    ``module_kwargs`` holds :class:`HumanIntentModel` arguments (``obs_len``, ``horizon`` and
    ``dt`` default to the data module's) and :class:`HumanIntentLightningModule` ones, by name.

    ``seconds`` covers the data-independent fit (statistics + L-BFGS), not reading the scenes.
    """
    from .checkpoint import ExportHumanModel

    datamodule.setup("fit")
    model_args = set(inspect.signature(HumanIntentModel).parameters)
    model_kwargs = {k: module_kwargs.pop(k) for k in list(module_kwargs) if k in model_args}
    for k in ("obs_len", "horizon", "dt"):
        model_kwargs.setdefault(k, getattr(datamodule, k))
    module = HumanIntentLightningModule(HumanIntentModel(**model_kwargs), **module_kwargs)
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
