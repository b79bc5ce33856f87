"""Arbiters: modules that turn a human and a robot mixture into one shared command.

:class:`GSCArbiter` is the paper's N_min-sparse generalized shared control; the classical (CSC)
baselines in :mod:`gsc_torch.baselines` implement the same :class:`Arbiter` interface, so an
evaluation can swap them by configuration.
"""

from __future__ import annotations

from typing import Literal, NamedTuple, Optional

import torch
from torch import nn

from .mixture import GaussianMixture
from .modes import find_modes
from .product import Coefficient, delta_product_terms

__all__ = ["Arbiter", "ArbitrationResult", "GSCArbiter", "chi2_survival", "resolve_hold"]

ArgMax = Literal["coefficient", "mode"]


class ArbitrationResult(NamedTuple):
    """What every arbiter returns (``k`` = kept modes).

    Attributes:
        command: ``(... x D)`` the shared command (the hold value where ``stop``); never NaN.
        joint: ``(... x k x D)`` the kept joint modes (for GSC: the top-k δ-product components,
            logits = log coefficients, ``-inf`` in unused slots).
        stop: ``(...)`` bool, the beliefs are irreconcilable and the platform holds.
        pruned_mass: ``(...)`` fraction of the joint's mass outside the kept modes (for CSC
            baselines: the prior mass ``1 - w^h_i* w^R_j*`` of the mode pairs they ignore).
        pairs: ``(... x k x 2)`` int64 (human mode, robot mode) of each kept slot, ``-1`` if unused.
        log_evidence: ``(...)`` ``log ∫ p(h = x) p(f^R = x) dx`` (GSC only, else ``None``).
        agreement: ``(...)`` best pairwise agreement p-value (GSC only, else ``None``).
    """

    command: torch.Tensor
    joint: GaussianMixture
    stop: torch.Tensor
    pruned_mass: torch.Tensor
    pairs: torch.Tensor
    log_evidence: Optional[torch.Tensor] = None
    agreement: Optional[torch.Tensor] = None


def chi2_survival(x: torch.Tensor, dof: int) -> torch.Tensor:
    """``P(χ²_dof ≥ x)``; for ``dof = 2`` this is ``exp(-x/2)``, the paper's ``Z^{-1}``."""
    return torch.special.gammaincc(torch.full_like(x, 0.5 * dof), 0.5 * x)


def resolve_hold(hold: torch.Tensor | None, command: torch.Tensor) -> torch.Tensor:
    """The hold command broadcast like ``command (... x D)``; zeros when ``hold`` is None."""
    if hold is None:
        return torch.zeros_like(command)
    if hold.dtype != command.dtype:
        raise ValueError(f"hold has dtype {hold.dtype} but the mixtures are {command.dtype}")
    return hold.expand_as(command)


class Arbiter(nn.Module):
    """Base class: ``forward(human, robot, hold=None) -> ArbitrationResult``."""

    def forward(  # pragma: no cover - interface
        self, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor | None = None
    ) -> ArbitrationResult:
        raise NotImplementedError


class GSCArbiter(Arbiter):
    r"""N_min-sparse generalized shared control (Eq. IV.4-IV.7, Thm. V.2-V.3).

    Computes the δ-product joint of the two beliefs, keeps its top-``k`` components
    (``k = N_min = min(K_h, K_r)`` per batch element, counting only non-padded components) and
    returns the arg max of the kept mixture.

    Args:
        k: number of joint modes to keep; ``None`` = N_min per batch element.
        coefficient: ``"normalized"`` (exact, default) or ``"paper"`` (``Z_ij^-1 w_i w_j``);
            see :mod:`gsc_torch.product`.
        argmax: ``"coefficient"``: the mean of the largest kept coefficient (the paper's rule,
            exact for well-separated modes); ``"mode"``: the true mode of the kept joint density,
            by batched mean-shift started from every kept mean (:func:`gsc_torch.find_modes`).
        agreement_level: the beliefs are irreconcilable (``stop``) when no pair of non-padded
            modes agrees at this level: for every pair, :math:`P(\chi^2_D \ge \Delta^\top S^{-1}\Delta)`
            is below it. In ``D = 2`` the test statistic is exactly the paper's :math:`Z_{ij}^{-1}`.
        max_iter, tol: mean-shift settings (``argmax="mode"``).

    Example:
        >>> import torch
        >>> from gsc_torch import GaussianMixture, GSCArbiter
        >>> eye = 0.05 * torch.eye(2).expand(2, 2, 2)
        >>> means = torch.tensor([[-1.0, 1.0], [1.0, 1.0]])   # left, right
        >>> human = GaussianMixture(torch.tensor([0.8, 0.2]).log(), means, eye)
        >>> robot = GaussianMixture(torch.tensor([0.4, 0.6]).log(), means, eye)
        >>> out = GSCArbiter()(human, robot)
        >>> out.command.tolist(), bool(out.stop)
        ([-1.0, 1.0], False)
    """

    def __init__(
        self,
        k: int | None = None,
        coefficient: Coefficient = "normalized",
        argmax: ArgMax = "mode",
        agreement_level: float = 1e-4,
        max_iter: int = 100,
        tol: float | None = None,
    ) -> None:
        super().__init__()
        if coefficient not in ("normalized", "paper"):
            raise ValueError(f"coefficient must be 'normalized' or 'paper', got {coefficient!r}")
        if argmax not in ("coefficient", "mode"):
            raise ValueError(f"argmax must be 'coefficient' or 'mode', got {argmax!r}")
        if k is not None and k < 1:
            raise ValueError(f"k must be a positive int or None, got {k}")
        if not 0.0 <= agreement_level < 1.0:
            raise ValueError(f"agreement_level must lie in [0, 1), got {agreement_level}")
        self.k, self.coefficient, self.argmax = k, coefficient, argmax
        self.agreement_level, self.max_iter, self.tol = agreement_level, max_iter, tol

    def extra_repr(self) -> str:
        return f"k={self.k}, coefficient={self.coefficient!r}, argmax={self.argmax!r}, agreement_level={self.agreement_level}"

    def forward(
        self, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor | None = None
    ) -> ArbitrationResult:
        """Arbitrate ``human (... x K_h x D)`` and ``robot (... x K_r x D)``.

        Args:
            hold: ``(... x D)`` (broadcastable) command used where ``stop``; zeros if None.
        """
        t = delta_product_terms(human, robot, self.coefficient)
        Kh, Kr = t.log_coefficient.shape[-2:]
        batch = t.log_coefficient.shape[:-2]
        D = t.loc.shape[-1]
        K = Kh * Kr
        log_coef = t.log_coefficient.reshape(*batch, K)
        active_h = torch.isfinite(human.logits).sum(-1)
        active_r = torch.isfinite(robot.logits).sum(-1)
        if self.k is None:
            k = min(Kh, Kr)
            n_keep = torch.minimum(active_h, active_r)
        else:
            k = min(self.k, K)
            n_keep = torch.clamp(active_h * active_r, max=k)
        top, idx = torch.topk(log_coef, k, dim=-1)
        slot = torch.arange(k, device=idx.device)
        used = slot < n_keep.unsqueeze(-1)
        top = torch.where(used, top, torch.full_like(top, float("-inf")))
        loc = t.loc.reshape(*batch, K, D).gather(-2, idx.unsqueeze(-1).expand(*idx.shape, D))
        cov_all = t.block_covariance.reshape(*batch, K, *t.block_covariance.shape[-3:])
        cs = cov_all.shape[-3:]
        cov = cov_all.gather(-4, idx[..., None, None, None].expand(*idx.shape, *cs))
        joint = GaussianMixture._raw(top, loc, cov, None)
        pairs = torch.stack([idx // Kr, idx % Kr], dim=-1)
        pairs = torch.where(used.unsqueeze(-1), pairs, torch.full_like(pairs, -1))

        log_norm = t.log_normalized.reshape(*batch, K)
        log_evidence = torch.logsumexp(log_norm, dim=-1)
        kept_mass = torch.logsumexp(top, dim=-1) - torch.logsumexp(log_coef, dim=-1)
        pruned = (-torch.expm1(kept_mass)).clamp_min(0.0)

        with torch.no_grad():
            valid = torch.isfinite(human.logits).unsqueeze(-1) & torch.isfinite(robot.logits).unsqueeze(-2)
            p = chi2_survival(t.mahalanobis, D)
            p = torch.where(valid, p, torch.zeros_like(p))
            agreement = p.reshape(*batch, K).amax(-1)
            stop = agreement < self.agreement_level

        if self.argmax == "coefficient":
            command = loc[..., 0, :]
        else:
            res = find_modes(joint, max_iter=self.max_iter, tol=self.tol)
            score = torch.where(used, res.log_prob, torch.full_like(res.log_prob, float("-inf")))
            best = score.argmax(-1)
            command = res.modes.gather(-2, best[..., None, None].expand(*best.shape, 1, D)).squeeze(-2)
        command = torch.where(stop.unsqueeze(-1), resolve_hold(hold, command), command)
        return ArbitrationResult(command, joint, stop, pruned, pairs, log_evidence, agreement)
