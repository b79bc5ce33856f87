r"""The δ-product joint of a human and a robot mixture (Eq. IV.4-IV.6 of the paper).

With :math:`p(h) = \sum_i w^h_i \mathcal{N}(\mu^h_i, \Sigma^h_i)` and
:math:`p(f^R) = \sum_j w^R_j \mathcal{N}(\mu^R_j, \Sigma^R_j)`, the δ interaction function gives

.. math::
    \delta(h - f^R)\, p(h)\, p(f^R) = \sum_{i,j} c_{ij}\, \mathcal{N}(x \mid \mu_{ij}, \Sigma_{ij}),\quad
    \Sigma_{ij}^{-1} = (\Sigma^h_i)^{-1} + (\Sigma^R_j)^{-1},\quad
    \mu_{ij} = \Sigma_{ij}\big((\Sigma^h_i)^{-1}\mu^h_i + (\Sigma^R_j)^{-1}\mu^R_j\big).

Two coefficient rules are offered:

``"normalized"`` (default): the exact product constant
    :math:`c_{ij} = w^h_i w^R_j\, \mathcal{N}(\mu^h_i \mid \mu^R_j, \Sigma^h_i + \Sigma^R_j)`, so that the
    mixture *is* the pointwise product of the two densities and :math:`\sum_{ij} c_{ij}` is the
    evidence :math:`\int p(h = x)\, p(f^R = x)\, dx`.
``"paper"``: the paper's :math:`c_{ij} = Z_{ij}^{-1} w^h_i w^R_j` with
    :math:`Z_{ij}^{-1} = \exp(-\tfrac12 \Delta^\top (\Sigma^h_i + \Sigma^R_j)^{-1} \Delta)`. It drops the
    factor :math:`(2\pi)^{-D/2} |\Sigma^h_i + \Sigma^R_j|^{-1/2}`. When all pairs have similar
    covariances the two rules rank the pairs identically; when they differ, the paper's rule
    favours broad (flexible) pairs by a factor that grows like :math:`|\Sigma|^{1/2}`, i.e.
    exponentially in ``D`` for trajectory mixtures (``D = 2T``). Use ``"normalized"`` unless you
    want to reproduce the paper's numbers.

All arithmetic is in log space, block by block (independent x/y channels are never densified),
through Cholesky factors of :math:`S_{ij} = \Sigma^h_i + \Sigma^R_j`: with :math:`\Delta = \mu^h_i - \mu^R_j`,
:math:`\mu_{ij} = \mu^R_j + \Sigma^R_j S^{-1}\Delta` and :math:`\Sigma_{ij} = \Sigma^h_i S^{-1} \Sigma^R_j`
(no matrix is inverted). Means enter only through :math:`\Delta` and the final
:math:`\mu^R_j + \dots`, so the joint is exact in float32 however far the problem lies from the
origin (the blended means carry the input's own rounding, nothing more).
"""

from __future__ import annotations

from typing import Literal, NamedTuple, Sequence

import torch

from .errors import IncompatibleMixturesError
from .linalg import LOG_2PI, _is_tracing, block_half_log_det, cholesky_solve, psd_safe_cholesky, solve_lower, solve_lower_t
from .mixture import GaussianMixture

__all__ = ["delta_product", "DeltaProductTerms", "delta_product_terms", "PairCoefficients", "pair_coefficients", "Coefficient"]

Coefficient = Literal["normalized", "paper"]


class DeltaProductTerms(NamedTuple):
    """The pieces of the δ-product, each ``(... x K_h x K_r)`` unless stated.

    Attributes:
        log_coefficient: log of the joint weights under the chosen rule.
        log_normalized: log of the exact product constants (the "normalized" rule).
        mahalanobis: :math:`\\Delta^\\top S^{-1} \\Delta` (so ``log Z^{-1} = -mahalanobis / 2``).
        loc: ``(... x K_h x K_r x D)`` blended means.
        block_covariance: ``(... x K_h x K_r x C x n x n)`` blended covariances.
    """

    log_coefficient: torch.Tensor
    log_normalized: torch.Tensor
    mahalanobis: torch.Tensor
    loc: torch.Tensor
    block_covariance: torch.Tensor


def _align(human: GaussianMixture, robot: GaussianMixture) -> tuple[GaussianMixture, GaussianMixture]:
    if human.event_size != robot.event_size:
        raise IncompatibleMixturesError(f"human has event size D={human.event_size} but robot has D={robot.event_size}")
    if human.dtype != robot.dtype:
        raise IncompatibleMixturesError(f"human is {human.dtype} but robot is {robot.dtype}; cast one explicitly with .to(dtype)")
    if human.device != robot.device:
        raise IncompatibleMixturesError(f"human is on {human.device} but robot is on {robot.device}")
    if human.batch_shape == robot.batch_shape and human.num_blocks == robot.num_blocks:
        return human, robot
    try:
        batch = torch.broadcast_shapes(human.batch_shape, robot.batch_shape)
    except RuntimeError:
        raise IncompatibleMixturesError(
            f"batch shapes {tuple(human.batch_shape)} (human) and {tuple(robot.batch_shape)} (robot) do not broadcast"
        ) from None
    if human.num_blocks != robot.num_blocks:  # one side dense: densify the other
        human, robot = human.to_dense(), robot.to_dense()
    if human.batch_shape != batch:
        human = human.expand(batch)
    if robot.batch_shape != batch:
        robot = robot.expand(batch)
    return human, robot


class _Pairwise(NamedTuple):
    human: GaussianMixture
    robot: GaussianMixture
    log_coefficient: torch.Tensor  # ... Kh Kr
    log_normalized: torch.Tensor  # ... Kh Kr
    mahalanobis: torch.Tensor  # ... Kh Kr
    factor: torch.Tensor | None  # ... Kh Kr C n n, Cholesky of S = Σ_h + Σ_r (None: n = 2, see below)
    whitened: torch.Tensor | None  # ... Kh Kr C n, L^{-1} (μ_h - μ_r)
    # n = 2: each side's entries (a, b, c, x, y) of covariance and mean as ``5 ... K C`` (structure
    # of arrays); the kept pairs recompute their factor from them (no pair is assembled as 2 x 2)
    parts: tuple[torch.Tensor, torch.Tensor] | None = None


def _soa(m: GaussianMixture) -> torch.Tensor:
    """``5 x ... x K x C``: the entries ``a, b, c`` of each 2 x 2 covariance block (the
    off-diagonal as the mean of both triangles: gradients come out symmetric, as LAPACK's do) and
    the block's mean ``x, y``."""
    a, b1, b2, c = m.block_covariance.flatten(-2).unbind(-1)
    x, y = m.loc_blocks.unbind(-1)
    return torch.stack([a, 0.5 * (b1 + b2), c, x, y])  # fields first: each one contiguous


def _sum_blocks(t: torch.Tensor) -> torch.Tensor:
    """Sum over the trailing block dimension (a view for one block: a sum of one term is exact)."""
    return t.squeeze(-1) if t.shape[-1] == 1 else t.sum(-1)


def _factor_soa(h: tuple[torch.Tensor, ...], r: tuple[torch.Tensor, ...], check: bool) -> tuple[torch.Tensor, ...] | None:
    """``S = Σ_h + Σ_r`` factorised and ``Δ = μ_h - μ_r`` whitened entrywise for 2 x 2 blocks:
    ``l11, l21, l22, z1, z2`` (broadcast of ``h`` and ``r``); ``None`` where ``check`` and some
    ``S`` is not numerically PD, so the caller takes the jittered, diagnosed path."""
    ha, hb, hc, hx, hy = h
    ra, rb, rc, rx, ry = r
    l11 = (ha + ra).sqrt()
    l21 = (hb + rb) / l11
    rest = (hc + rc) - l21 * l21
    if check and not bool((rest > 0).all()):
        return None
    l22 = rest.sqrt()
    z1 = (hx - rx) / l11
    z2 = ((hy - ry) - l21 * z1) / l22
    return l11, l21, l22, z1, z2


def _pairwise(human: GaussianMixture, robot: GaussianMixture, coefficient: Coefficient, skip_padded: bool = False) -> _Pairwise:
    """Coefficients of every pair (the cheap, O(K_h K_r) part every arbiter needs).

    Only differences of means enter (``Δ = μ_h - μ_r``), so the coefficients are translation
    invariant by construction, in float32 as in float64.

    ``skip_padded`` (eagerly, blocks larger than 2 x 2): only the pairs of two non-padded modes
    are factorised; the others get ``-inf`` coefficients as always but a Mahalanobis distance of
    0 (callers that pass it mask those pairs), and no factor is kept: :func:`_blend` factorises
    the selected pairs again (the same values as one factorisation of all pairs).
    """
    if coefficient not in ("normalized", "paper"):
        raise ValueError(f"coefficient must be 'normalized' or 'paper', got {coefficient!r}")
    human, robot = _align(human, robot)
    D = human.event_size
    log_w = human.log_weights.unsqueeze(-1) + robot.log_weights.unsqueeze(-2)
    if D // human.num_blocks == 2:
        hs, rs = _soa(human), _soa(robot)
        parts = _factor_soa(hs.unsqueeze(-2).unbind(0), rs.unsqueeze(-3).unbind(0), not _is_tracing())
        if parts is not None:
            l11, _, l22, z1, z2 = parts
            maha = _sum_blocks(z1 * z1 + z2 * z2)
            log_pz = -0.5 * maha
            log_norm = log_w + (log_pz - (_sum_blocks((l11 * l22).log()) + 0.5 * D * LOG_2PI))
            log_coef = log_norm if coefficient == "normalized" else log_w + log_pz
            return _Pairwise(human, robot, log_coef, log_norm, maha, None, None, (hs, rs))
    if skip_padded and not _is_tracing():
        pw = _pairwise_valid(human, robot, coefficient, log_w)
        if pw is not None:
            return pw
    S = human.block_covariance.unsqueeze(-4) + robot.block_covariance.unsqueeze(-5)  # ... Kh Kr C n n
    L = psd_safe_cholesky(S, name="human + robot covariance", batch_ndim=len(human.batch_shape))
    diff = human.loc_blocks.unsqueeze(-3) - robot.loc_blocks.unsqueeze(-4)  # ... Kh Kr C n
    z = solve_lower(L, diff)
    maha = z.pow(2).sum((-1, -2))
    log_pz = -0.5 * maha  # log Z^{-1}
    log_norm = log_w + (log_pz - (block_half_log_det(L) + 0.5 * D * LOG_2PI))
    log_coef = log_norm if coefficient == "normalized" else log_w + log_pz
    return _Pairwise(human, robot, log_coef, log_norm, maha, L, z)


def _pairwise_valid(human: GaussianMixture, robot: GaussianMixture, coefficient: Coefficient, log_w: torch.Tensor) -> _Pairwise | None:
    """:func:`_pairwise` factorising only the pairs of two non-padded modes (``skip_padded``);
    ``None`` where every pair is valid or some valid pair's ``S`` is not numerically PD (the
    caller's path then jitters and names the batch element)."""
    valid = log_w > float("-inf")  # ... Kh Kr (padded: -inf logits, so -inf log weights)
    if bool(valid.all()):
        return None
    Kh, Kr, C, D = human.num_components, robot.num_components, human.num_blocks, human.event_size
    n = D // C
    P = valid.shape[:-2].numel()
    flat = valid.flatten().nonzero().squeeze(-1)  # flat (problem, i, j) of the valid pairs
    ih, ir = flat // Kr, flat // (Kh * Kr) * Kr + flat % Kr  # rows of the (P Kh) and (P Kr) modes
    cov_h, cov_r = human.block_covariance.reshape(P * Kh, C, n, n), robot.block_covariance.reshape(P * Kr, C, n, n)
    L, info = torch.linalg.cholesky_ex(cov_h[ih] + cov_r[ir])
    if bool((info > 0).any()):
        return None
    diff = human.loc_blocks.reshape(P * Kh, C, n)[ih] - robot.loc_blocks.reshape(P * Kr, C, n)[ir]
    z = solve_lower(L, diff)
    zeros = log_w.new_zeros(P * Kh * Kr)
    maha = zeros.index_copy(0, flat, z.pow(2).sum((-1, -2))).reshape(log_w.shape)
    half_log_det = zeros.index_copy(0, flat, block_half_log_det(L)).reshape(log_w.shape)
    log_pz = -0.5 * maha
    log_norm = log_w + (log_pz - (half_log_det + 0.5 * D * LOG_2PI))
    log_coef = log_norm if coefficient == "normalized" else log_w + log_pz
    return _Pairwise(human, robot, log_coef, log_norm, maha, None, None)


def _take(t: torch.Tensor, index: torch.Tensor, event_dims: int) -> torch.Tensor:
    """``t (... x K x E)`` with ``event_dims`` trailing dims ``E``, ``index (... x k)`` -> ``(... x k x E)``.

    Whole ``E`` sub-tensors are copied: for large ones from a contiguous ``t`` as rows of one
    ``index_select`` (a memcpy per row) rather than an elementwise ``gather`` over an expanded index.
    """
    batch, event = index.shape[:-1], t.shape[t.dim() - event_dims :]
    if event.numel() < 16 or not t.is_contiguous() or t.shape[: -1 - event_dims] != batch or _is_tracing():
        shape = (*index.shape, *event)
        return t.gather(-1 - event_dims, index.reshape(*index.shape, *([1] * event_dims)).expand(shape))
    K, k, P = t.shape[-1 - event_dims], index.shape[-1], batch.numel()
    rows = (index.reshape(P, k) + torch.arange(0, P * K, K, device=index.device).unsqueeze(-1)).flatten()
    return t.reshape(P * K, *event).index_select(0, rows).reshape(*index.shape, *event)


def _blend_soa(hs: torch.Tensor, rs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`_blend` for 2 x 2 blocks, entrywise from the pairs' entries ``hs, rs (5 x ... x C)``."""
    (s1, s2), (c11, c12, c22), (rx, ry) = _blend_entries(hs, rs)
    cov = torch.stack([c11, c12, c12, c22], -1).unflatten(-1, (2, 2))
    return torch.stack([s1, s2], -1), cov, torch.stack([rx, ry], -1)


def _blend_entries(
    hs: torch.Tensor | Sequence[torch.Tensor], rs: torch.Tensor | Sequence[torch.Tensor]
) -> tuple[tuple[torch.Tensor, ...], ...]:
    """The blend of 2 x 2 blocks from the pairs' entries ``hs, rs (5 x ...)`` (``a, b, c, x, y``):
    the shift ``Σ_r S^{-1} Δ`` as ``(s1, s2)``, the covariance ``Σ_h S^{-1} Σ_r`` (symmetrised) as
    ``(c11, c12, c22)`` and the robot mean ``(x, y)``.

    The factor and whitened residual are recomputed exactly as in :func:`_pairwise` (the same
    operations on the same entries); then ``S^{-1} Δ = L^{-T} z`` and the products in closed form.
    """
    h, r = tuple(hs), tuple(rs)  # a tensor unbinds into its fields
    parts = _factor_soa(h, r, False)
    assert parts is not None
    l11, l21, l22, z1, z2 = parts
    ha, hb, hc = h[:3]
    ra, rb, rc, rx, ry = r
    v2 = z2 / l22  # L^{-T} z
    v1 = (z1 - l21 * v2) / l11
    d22 = l22 * l22

    def solve(c1: torch.Tensor, c2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # S^{-1} [c1, c2]^T
        y1 = c1 / l11
        t2 = (c2 - l21 * y1) / d22
        return (y1 - l21 * t2) / l11, t2

    m11, m21 = solve(ra, rb)
    m12, m22 = solve(rb, rc)
    c11 = ha * m11 + hb * m21
    c22 = hb * m12 + hc * m22
    c12 = 0.5 * ((ha * m12 + hb * m22) + (hb * m11 + hc * m21))
    return (ra * v1 + rb * v2, rb * v1 + rc * v2), (c11, c12, c22), (rx, ry)


def _blend(
    pw: _Pairwise, index: torch.Tensor | None = None, ih: torch.Tensor | None = None, ir: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Blended means ``(... x k x D)``, covariance blocks ``(... x k x C x n x n)`` and, for the
    caller that wants to work in a local frame, the robot means ``(... x k x C x n)`` they start from.

    ``index (... x k)`` selects flat (human-major) pairs (``ih, ir``: its human and robot modes,
    if the caller has them); ``None`` computes all ``K_h K_r``.
    Only the selected pairs are gathered and pay for their solves and O(n^3) covariance products.
    """
    h, r = pw.human, pw.robot
    Kh, Kr = h.num_components, r.num_components
    C, D = h.num_blocks, h.event_size
    n = D // C
    batch = pw.log_coefficient.shape[:-2]
    if index is not None and (ih is None or ir is None):
        ih, ir = index // Kr, index % Kr
    if pw.parts is not None:  # n = 2: gather the kept pairs' entries, recompute only their factors
        hs, rs = pw.parts  # 5 ... K C
        if ih is None or ir is None:
            hs = hs.unsqueeze(-2).expand(5, *batch, Kh, Kr, C).flatten(-3, -2)
            rs = rs.unsqueeze(-3).expand(5, *batch, Kh, Kr, C).flatten(-3, -2)
        else:
            hs = hs.gather(-2, ih.unsqueeze(-1).expand(5, *ih.shape, C))
            rs = rs.gather(-2, ir.unsqueeze(-1).expand(5, *ir.shape, C))
        return _blend_soa(hs, rs)
    cov_h, cov_r, mu_r = h.block_covariance, r.block_covariance, r.loc_blocks
    if pw.factor is None:  # only valid pairs were factorised (skip_padded): factorise the selected ones
        assert ih is not None and ir is not None
        cov_h, cov_r, mu_r = _take(cov_h, ih, 3), _take(cov_r, ir, 3), _take(mu_r, ir, 2)
        L = psd_safe_cholesky(cov_h + cov_r, name="human + robot covariance", batch_ndim=len(batch))
        z = solve_lower(L, _take(h.loc_blocks, ih, 2) - mu_r)
        L = L.contiguous()  # row-major, as a gathered factor is (the solves below then round alike)
    else:
        assert pw.whitened is not None
        L = pw.factor.flatten(-5, -4)  # ... Kh*Kr C n n (a view: factor is contiguous)
        z = pw.whitened.flatten(-4, -3)
        if index is not None:
            L, z = _take(L, index, 3), _take(z, index, 2)
        if ih is None or ir is None:
            cov_h = cov_h.unsqueeze(-4).expand(*batch, Kh, Kr, C, n, n).flatten(-5, -4)
            cov_r = cov_r.unsqueeze(-5).expand(*batch, Kh, Kr, C, n, n).flatten(-5, -4)
            mu_r = mu_r.unsqueeze(-4).expand(*batch, Kh, Kr, C, n).flatten(-4, -3)
        else:
            cov_h, cov_r, mu_r = _take(cov_h, ih, 3), _take(cov_r, ir, 3), _take(mu_r, ir, 2)
    shift = (cov_r @ solve_lower_t(L, z).unsqueeze(-1)).squeeze(-1)  # Σ_r S^{-1} Δ
    cov = cov_h @ cholesky_solve(cov_r, L)
    return shift, 0.5 * (cov + cov.transpose(-1, -2)), mu_r


class PairCoefficients(NamedTuple):
    """The coefficient fields of :class:`DeltaProductTerms` (``... x K_h x K_r``), without the
    blended means and covariances."""

    log_coefficient: torch.Tensor
    log_normalized: torch.Tensor
    mahalanobis: torch.Tensor


def pair_coefficients(
    human: GaussianMixture, robot: GaussianMixture, coefficient: Coefficient = "normalized", *, skip_padded: bool = False
) -> PairCoefficients:
    """The coefficients of every pair, as :func:`delta_product_terms` gives them (the same values),
    without blending. ``skip_padded``: pairs with a padded mode are not factorised; their
    ``mahalanobis`` reads 0 instead (their coefficients are ``-inf`` either way)."""
    pw = _pairwise(human, robot, coefficient, skip_padded=skip_padded)
    return PairCoefficients(pw.log_coefficient, pw.log_normalized, pw.mahalanobis)


def delta_product_terms(human: GaussianMixture, robot: GaussianMixture, coefficient: Coefficient = "normalized") -> DeltaProductTerms:
    """All pairwise terms of the δ-product (see :class:`DeltaProductTerms`)."""
    pw = _pairwise(human, robot, coefficient)
    shift, cov, mu_r = _blend(pw)
    loc = (mu_r + shift).flatten(-2)
    Kh, Kr = pw.log_coefficient.shape[-2:]
    loc = loc.reshape(*loc.shape[:-2], Kh, Kr, loc.shape[-1])
    cov = cov.reshape(*cov.shape[:-4], Kh, Kr, *cov.shape[-3:])
    return DeltaProductTerms(pw.log_coefficient, pw.log_normalized, pw.mahalanobis, loc, cov)


def delta_product(human: GaussianMixture, robot: GaussianMixture, coefficient: Coefficient = "normalized") -> GaussianMixture:
    """The full joint ``p(h, f^R | z) ∝ δ(h - f^R) p(h | z^h) p(f^R | z^R)`` as a mixture.

    Args:
        human: ``(... x K_h x D)`` human mixture.
        robot: ``(... x K_r x D)`` robot mixture (batch shapes broadcast).
        coefficient: ``"normalized"`` (exact product constant) or ``"paper"`` (``Z_ij^-1 w_i w_j``).

    Returns:
        A mixture with ``K_h * K_r`` components in human-major order (component ``i * K_r + j``
        pairs human mode ``i`` with robot mode ``j``) whose :attr:`~GaussianMixture.logits` are
        the log coefficients. Padded (``-inf``) components on either side give ``-inf``
        coefficients.

    Example:
        >>> import torch
        >>> from gsc_torch import GaussianMixture, delta_product
        >>> eye = torch.eye(2).expand(2, 2, 2)
        >>> h = GaussianMixture(torch.tensor([0.8, 0.2]).log(), torch.tensor([[-1., 1.], [1., 1.]]), 0.1 * eye)
        >>> r = GaussianMixture(torch.tensor([0.4, 0.6]).log(), torch.tensor([[-1., 1.], [1., 1.]]), 0.1 * eye)
        >>> delta_product(h, r).num_components
        4
    """
    t = delta_product_terms(human, robot, coefficient)
    K = t.log_coefficient.shape[-1] * t.log_coefficient.shape[-2]
    batch = t.log_coefficient.shape[:-2]
    cov = t.block_covariance
    return GaussianMixture._raw(
        t.log_coefficient.reshape(*batch, K),
        t.loc.reshape(*batch, K, t.loc.shape[-1]),
        cov.reshape(*batch, K, *cov.shape[-3:]),
        None,
    )


# ------------------------------------------------------------------------------------------------
# 2 x 2 blocks with the batch last: every field is a contiguous ``(... x P)`` row block, so the
# pairwise broadcasts run over whole rows (about 10x faster on CPU than broadcasting the few
# components of a batch-first layout).
def _cols(m: GaussianMixture, P: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(6 x K x C x P)`` the entries ``a, b1, b2, c`` of each 2 x 2 covariance block and its mean
    ``x, y``, and ``(K x P)`` the normalised log weights, for the flat batch ``P``."""
    K, C = m.num_components, m.num_blocks
    cov = m.block_covariance.reshape(P, K, C, 4).permute(3, 1, 2, 0)
    loc = m.loc.reshape(P, K, C, 2).permute(3, 1, 2, 0)
    return torch.cat([cov, loc]), m.log_weights.reshape(P, K).t()


def _pairwise_cols(
    hf: torch.Tensor, rf: torch.Tensor, lwh: torch.Tensor, lwr: torch.Tensor, coefficient: Coefficient
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """Every pair's ``log_coefficient, log_normalized, mahalanobis``, each ``(K_h K_r x P)``
    (human-major), from :func:`_cols` fields; ``None`` where (eagerly) some ``S`` is not PD."""
    Kh, C, P = hf.shape[1:]
    Kr = rf.shape[1]
    h = (hf[0], 0.5 * (hf[1] + hf[2]), hf[3], hf[4], hf[5])
    r = (rf[0], 0.5 * (rf[1] + rf[2]), rf[3], rf[4], rf[5])
    parts = _factor_soa(tuple(t.unsqueeze(1) for t in h), tuple(t.unsqueeze(0) for t in r), not _is_tracing())
    if parts is None:
        return None
    l11, _, l22, z1, z2 = parts  # Kh Kr C P
    sum_c = (lambda t: t.squeeze(2)) if C == 1 else (lambda t: t.sum(2))  # noqa: E731
    maha = sum_c(z1 * z1 + z2 * z2)
    log_w = lwh.unsqueeze(1) + lwr.unsqueeze(0)
    log_pz = -0.5 * maha
    log_norm = log_w + (log_pz - (sum_c((l11 * l22).log()) + C * LOG_2PI))
    log_coef = log_norm if coefficient == "normalized" else log_w + log_pz
    K = Kh * Kr
    return log_coef.reshape(K, P), log_norm.reshape(K, P), maha.reshape(K, P)


def _take_cols(fields: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``fields (F x K x C x P)``, ``index (k x P)`` -> ``(F x k x C x P)``: component ``index[t, p]``
    of column ``p``, as one ``index_select`` of flat positions (an expanded-index gather is ~3x slower)."""
    F, K, C, P = fields.shape
    base = torch.arange(C * P, device=index.device).reshape(C, P)
    flat = (index.unsqueeze(1) * (C * P) + base).flatten()
    return fields.reshape(F, K * C * P).index_select(1, flat).reshape(F, index.shape[0], C, P)
