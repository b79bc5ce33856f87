"""Classical shared control (CSC) baselines behind the :class:`~gsc_torch.Arbiter` interface.

CSC arbitrates *samples* of the beliefs (Def. 4): each model contributes one prediction, here its
most likely mode (the highest-weight component, or optionally the true mixture mode), and a
function ``g`` blends them. None of them ever stops: that is the paper's point.

* :class:`LinearBlendArbiter` — Eq. II.1, fixed gains ``u = K_h u^h + K_R u^R``.
* :class:`SwitchingArbiter` — ``K_h, K_R ∈ {0, 1}``: the human drives unless their most likely
  path is rejected by the robot's most likely path (a safeguard override, as in ABS/autopilot).
* :class:`MixtureLinearBlendArbiter` — Def. 6: the precision-weighted blend of the two arg max
  modes, ``Σ_{h*R*}((Σ^{h*})^{-1} μ^{h*} + (Σ^{R*})^{-1} μ^{R*})`` (the paper prints the formula
  without the normalising ``Σ_{h*R*}``; Lemma IV.2 shows it is needed).
* :class:`PolicyBlendArbiter` — confidence-driven blending after Dragan & Srinivasa (2013): the
  robot's assistance ``α`` grows with its confidence in the human's intent (the top human
  weight), and it assists towards its own mode closest to that intent.
"""

from __future__ import annotations

from typing import Literal

import torch

from .arbitration import Arbiter, ArbitrationResult, chi2_survival
from .linalg import block_mahalanobis, cholesky_solve, psd_safe_cholesky
from .mixture import GaussianMixture
from .modes import find_modes
from .product import _align

__all__ = ["LinearBlendArbiter", "SwitchingArbiter", "MixtureLinearBlendArbiter", "PolicyBlendArbiter"]


def _pick(m: GaussianMixture, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean ``(... x D)`` and covariance blocks ``(... x C x n x n)`` of component ``index (...)``."""
    D = m.event_size
    loc = m.loc.gather(-2, index[..., None, None].expand(*index.shape, 1, D)).squeeze(-2)
    cov = m.block_covariance
    c = cov.gather(-4, index[..., None, None, None, None].expand(*index.shape, 1, *cov.shape[-3:])).squeeze(-4)
    return loc, c


def _top(m: GaussianMixture, rule: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """CSC's "sample" of a mixture: (component index, mean, covariance blocks)."""
    if rule == "coefficient":
        idx = m.logits.argmax(-1)
        loc, cov = _pick(m, idx)
        return idx, loc, cov
    res = find_modes(m)
    best = res.log_prob.masked_fill(~torch.isfinite(m.logits), float("-inf")).argmax(-1)
    mode = res.modes.gather(-2, best[..., None, None].expand(*best.shape, 1, m.event_size)).squeeze(-2)
    idx = (m.component_log_prob(mode) + m.logits).argmax(-1)  # the component that owns the mode
    _, cov = _pick(m, idx)
    return idx, mode, cov


def _block_matvec(cov: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    C = cov.shape[-3]
    xb = x.reshape(*x.shape[:-1], C, -1).unsqueeze(-1)
    return (cov @ xb).squeeze(-1).reshape(x.shape)


def _result(
    human: GaussianMixture,
    robot: GaussianMixture,
    ih: torch.Tensor,
    ir: torch.Tensor,
    command: torch.Tensor,
    cov: torch.Tensor,
) -> ArbitrationResult:
    joint = GaussianMixture._raw(torch.zeros_like(command[..., :1]), command.unsqueeze(-2), cov.unsqueeze(-4), None)
    w = human.log_weights.gather(-1, ih[..., None]).squeeze(-1) + robot.log_weights.gather(-1, ir[..., None]).squeeze(-1)
    pruned = (-torch.expm1(w)).clamp_min(0.0)
    pairs = torch.stack([ih, ir], dim=-1).unsqueeze(-2)
    stop = torch.zeros(command.shape[:-1], dtype=torch.bool, device=command.device)
    return ArbitrationResult(command, joint, stop, pruned, pairs)


class LinearBlendArbiter(Arbiter):
    """Eq. II.1: ``u = K_h μ^{h*} + K_R μ^{R*}`` with fixed gains (``K_R = 1 - K_h`` by default).

    The returned ``joint`` is the single Gaussian of the blend of the two chosen components,
    ``N(u, K_h² Σ^{h*} + K_R² Σ^{R*})``.
    """

    def __init__(
        self, human_gain: float = 0.5, robot_gain: float | None = None, mode: Literal["coefficient", "mode"] = "coefficient"
    ) -> None:
        super().__init__()
        if not 0.0 <= human_gain <= 1.0:
            raise ValueError(f"human_gain must lie in [0, 1], got {human_gain}")
        self.human_gain = human_gain
        self.robot_gain = 1.0 - human_gain if robot_gain is None else robot_gain
        self.mode = mode

    def forward(self, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor | None = None) -> ArbitrationResult:
        human, robot = _align(human, robot)
        ih, mh, ch = _top(human, self.mode)
        ir, mr, cr = _top(robot, self.mode)
        kh, kr = self.human_gain, self.robot_gain
        return _result(human, robot, ih, ir, kh * mh + kr * mr, kh**2 * ch + kr**2 * cr)


class SwitchingArbiter(Arbiter):
    """Switching control: the human drives unless the robot overrides.

    The robot overrides (``K_R = 1``) when the human's most likely path and the robot's most likely
    path disagree at ``agreement_level`` (the same χ² test :class:`~gsc_torch.GSCArbiter` uses for
    its stop decision); otherwise the human keeps full control (``K_h = 1``).
    """

    def __init__(self, agreement_level: float = 1e-4, mode: Literal["coefficient", "mode"] = "coefficient") -> None:
        super().__init__()
        self.agreement_level, self.mode = agreement_level, mode

    def forward(self, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor | None = None) -> ArbitrationResult:
        human, robot = _align(human, robot)
        ih, mh, ch = _top(human, self.mode)
        ir, mr, cr = _top(robot, self.mode)
        S = ch + cr
        C = S.shape[-3]
        diff = (mh - mr).reshape(*mh.shape[:-1], C, -1)
        maha = block_mahalanobis(diff, psd_safe_cholesky(S, name="human + robot covariance"))
        override = chi2_survival(maha, human.event_size) < self.agreement_level
        command = torch.where(override.unsqueeze(-1), mr, mh)
        cov = torch.where(override[..., None, None, None], cr, ch)
        return _result(human, robot, ih, ir, command, cov)


class MixtureLinearBlendArbiter(Arbiter):
    """Def. 6, mixture-based linear blending: fuse the two agents' arg max modes.

    Args:
        mode: how each agent's arg max is found: ``"coefficient"`` (mean of the highest-weight
            component, the paper's procedure) or ``"mode"`` (true mixture mode by mean-shift).
    """

    def __init__(self, mode: Literal["coefficient", "mode"] = "coefficient") -> None:
        super().__init__()
        self.mode = mode

    def forward(self, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor | None = None) -> ArbitrationResult:
        human, robot = _align(human, robot)
        ih, mh, ch = _top(human, self.mode)
        ir, mr, cr = _top(robot, self.mode)
        S = ch + cr
        L = psd_safe_cholesky(S, name="human + robot covariance")
        C = S.shape[-3]
        diff = (mh - mr).reshape(*mh.shape[:-1], C, -1).unsqueeze(-1)
        command = mr + _block_matvec(cr, cholesky_solve(diff, L).squeeze(-1).reshape(mh.shape))
        cov = ch @ cholesky_solve(cr, L)
        return _result(human, robot, ih, ir, command, 0.5 * (cov + cov.transpose(-1, -2)))


class PolicyBlendArbiter(Arbiter):
    """Confidence-driven policy blending (Dragan & Srinivasa 2013, "aggressive" arbitration).

    The robot predicts the human's intent as their top mode ``i*`` with confidence
    ``c = w^h_{i*}``. Its assistance is ``α = α_max · clip((c - c_0) / (1 - c_0), 0, 1)`` and it
    assists along its own mode ``j*`` closest to ``μ^h_{i*}`` (smallest Mahalanobis distance in
    ``Σ^h_{i*} + Σ^R_j``): ``u = α μ^R_{j*} + (1 - α) μ^h_{i*}``.

    Args:
        threshold: ``c_0``, the confidence below which the robot does not assist.
        max_assist: ``α_max``.
    """

    def __init__(self, threshold: float = 0.5, max_assist: float = 1.0) -> None:
        super().__init__()
        if not 0.0 <= threshold < 1.0:
            raise ValueError(f"threshold must lie in [0, 1), got {threshold}")
        self.threshold, self.max_assist = threshold, max_assist

    def forward(self, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor | None = None) -> ArbitrationResult:
        human, robot = _align(human, robot)
        ih, mh, ch = _top(human, "coefficient")
        conf = human.weights.gather(-1, ih[..., None]).squeeze(-1)
        alpha = self.max_assist * ((conf - self.threshold) / (1.0 - self.threshold)).clamp(0.0, 1.0)
        C = ch.shape[-3]
        S = ch.unsqueeze(-4) + robot.block_covariance  # ... Kr C n n
        diff = (mh.unsqueeze(-2) - robot.loc).reshape(*robot.loc.shape[:-1], C, -1)
        maha = block_mahalanobis(diff, psd_safe_cholesky(S, name="human + robot covariance"))
        maha = maha.masked_fill(~torch.isfinite(robot.logits), float("inf"))
        ir = maha.argmin(-1)
        mr, cr = _pick(robot, ir)
        a = alpha.unsqueeze(-1)
        command = a * mr + (1 - a) * mh
        a2 = alpha[..., None, None, None]
        return _result(human, robot, ih, ir, command, (1 - a2) ** 2 * ch + a2**2 * cr)
