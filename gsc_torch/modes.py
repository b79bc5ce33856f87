"""Modes of a Gaussian mixture by batched fixed-point (mean-shift) iteration.

For :math:`p(x) = \\sum_k w_k \\mathcal{N}(x \\mid \\mu_k, \\Sigma_k)` a stationary point satisfies
:math:`x = \\big(\\sum_k r_k(x) \\Sigma_k^{-1}\\big)^{-1} \\sum_k r_k(x) \\Sigma_k^{-1} \\mu_k` with
responsibilities :math:`r_k(x) \\propto w_k \\mathcal{N}(x \\mid \\mu_k, \\Sigma_k)`; iterating this map
from each component mean is the Gaussian mean-shift of Carreira-Perpiñán (2000), which climbs the
density without step sizes. The paper (Sec. VI) notes the arg max of the joint needs "gradient or
EM" methods when modes are close; this module is that step, batched and block-structured.

Numerics. The map is evaluated in residual form, :math:`x \\leftarrow x + A^{-1} \\sum_k r_k
\\Sigma_k^{-1}(\\mu_k - x)` with :math:`A = \\sum_k r_k \\Sigma_k^{-1}`, and relative to a per-problem
origin (the mean of the mixture's heaviest component), so the fixed point is as exact as the
residuals are: float32 finds the same modes at 10 km or at a UTM northing as at the origin.

Slow points. Mean-shift converges linearly, and crawls where components merge or near a saddle.
The points still moving after a few iterations therefore take accelerated steps that must climb
(``log p`` may not decrease): the Newton step where the Hessian of ``log p`` is negative definite
(for one 2 x 2 block in closed form; for general blocks over all ``D`` coordinates, which the
components' rank-one terms couple), otherwise the mean-shift step stretched (several 2 x 2 blocks
take the stretched steps only). One factor per point controls both: doubled after a step that
climbs, halved after one that does not (:func:`_next_beta`), so a Newton step that overshoots is
damped next time and a stretch that overshoots is shortened, not dropped back to the plain step.
Every point still stops when its *mean-shift* step is below ``tol``, so the modes are the same
fixed points, reached in fewer iterations (no point of the benchmark problems reaches the cap).

Tracing. Eagerly, only points that still move are updated (an active set) and the loop ends when
none moves; without autograd the 2 x 2 search writes its intermediates into buffers reused across
iterations (:mod:`gsc_torch._inplace`: the same values, fewer page faults). Under
``torch.compile`` / ``torch.export`` the same iteration runs as a ``while_loop`` over all points
with a convergence mask (a converged point is frozen, exactly as the active set drops it; the early
and the late iterations are two loops; for one 2 x 2 block the iteration is written with its
components unrolled, :func:`_unrolled_advance`, one fused loop once compiled), so the default
arbiter compiles with ``fullgraph=True``, exports and packages with AOTInductor, giving the eager
result.
"""

from __future__ import annotations

import contextlib
import functools
import math
import operator
from typing import Callable, Iterator, NamedTuple, Sequence, TypeVar

import torch

from ._inplace import cols_active_set_
from .linalg import LOG_2PI, _is_tracing, block_half_log_det, cholesky_solve, exp_shifted, logsumexp
from .mixture import GaussianMixture

__all__ = ["ModeSearchResult", "find_modes", "record_iterations"]

_T = TypeVar("_T", float, torch.Tensor)  # a coordinate: a Python float or a tensor of points

# Mean-shift iterations before the points still moving (the slow ones) switch to accelerated steps:
# safeguarded Newton (one 2 x 2 block in closed form, general blocks over all D coordinates), else
# stretched mean-shift steps (several 2 x 2 blocks; points where Newton does not apply); all climb.
_NEWTON_AFTER = 5

# Eager 2 x 2 searches without autograd run on reused buffers (gsc_torch._inplace, the same values);
# False runs the functional iteration everywhere (tests compare the two).
_REUSE_BUFFERS = True


# the active record_iterations() lists (eager searches append to each)
_RECORDERS: list[list[tuple[torch.Tensor, int]]] = []


@contextlib.contextmanager
def record_iterations() -> Iterator[list[tuple[torch.Tensor, int]]]:
    """Collect the iterations of every mode search run eagerly inside the block.

    Every search (:func:`find_modes`, and the default ``argmax="mode"`` of
    :class:`~gsc_torch.GSCArbiter`) appends ``(counts, max_iter)``: an int64 tensor with the
    iterations of each start it searched, in the search's own order (starts the arbiter skips, of
    padded slots or stopped problems, are left out), and its cap. For reporting convergence on a workload, e.g.
    ``benchmarks/bench_eval.py``; traced programs and the Python-float path of one planar float64
    problem are not recorded.

    Example:
        >>> import torch
        >>> from gsc_torch import find_modes
        >>> from gsc_torch.modes import record_iterations
        >>> from gsc_torch.testing import random_mixture
        >>> with record_iterations() as rec:
        ...     res = find_modes(random_mixture((4,), K=3, D=2))
        >>> rec[0][0].numel(), rec[0][1]
        (12, 100)
    """
    rec: list[tuple[torch.Tensor, int]] = []
    _RECORDERS.append(rec)
    try:
        yield rec
    finally:
        _RECORDERS.remove(rec)


def _record(counts: torch.Tensor, run: torch.Tensor | None, max_iter: int) -> None:
    """Hand ``counts`` (of the points ``run``, default all) to the active :func:`record_iterations`."""
    if not _RECORDERS or _is_tracing():
        return
    c = counts.detach().flatten()
    if run is not None:
        c = c[run.flatten()]
    for rec in _RECORDERS:
        rec.append((c.cpu(), int(max_iter)))


class ModeSearchResult(NamedTuple):
    """Result of :func:`find_modes`.

    Attributes:
        modes: ``(... x S x D)`` the local maxima reached from each start.
        log_prob: ``(... x S)`` the mixture's log density there.
        iterations: the number of iterations run (the most any point needed; ``max_iter`` under
            tracing, where the count is data-dependent).
        point_iterations: ``(... x S)`` int64, iterations each point took until it stopped moving
            (``max_iter`` if it never did).
    """

    modes: torch.Tensor
    log_prob: torch.Tensor
    iterations: int
    point_iterations: torch.Tensor | None = None


def local_origin(logits: torch.Tensor, loc: torch.Tensor) -> torch.Tensor:
    """``(... x K), (... x K x D) -> (... x D)``: the mean of the heaviest component.

    A per-problem origin for translation-invariant arithmetic (never a padded component).
    """
    best = logits.argmax(-1)
    return loc.gather(-2, best[..., None, None].expand(*best.shape, 1, loc.shape[-1])).squeeze(-2)


def _softmax(lp: torch.Tensor) -> torch.Tensor:
    """``softmax`` over the last dimension, written out (5x faster than ``torch.softmax`` on CPU
    for the few components of a joint; at least one entry per row is finite)."""
    e = exp_shifted(lp - lp.amax(-1, keepdim=True))
    return e / e.sum(-1, keepdim=True)


class _Params(NamedTuple):
    """What one step reads. ``lw (... x K)``: log weights minus half log-determinants; ``n = 2``
    blocks as elementwise fields ``(... x K x C)`` (means ``m1, m2``, precisions ``p11, p12,
    p22``), otherwise ``mu (... x K x C x n)`` and ``prec (... x K x C x n x n)``."""

    lw: torch.Tensor
    mu: torch.Tensor | None = None
    prec: torch.Tensor | None = None
    m1: torch.Tensor | None = None
    m2: torch.Tensor | None = None
    p11: torch.Tensor | None = None
    p12: torch.Tensor | None = None
    p22: torch.Tensor | None = None
    # prec is exactly symmetric (eagerly checked): its transpose, LAPACK's column-major output
    # read row-major, is the same matrix as a contiguous view (no copy per step)
    sym: bool = False


def _params(mu: torch.Tensor, tril: torch.Tensor, lw: torch.Tensor) -> _Params:
    if tril.shape[-1] == 2:
        l11, _, l21, l22 = tril.flatten(-2).unbind(-1)
        i11, i22 = 1.0 / l11, 1.0 / l22
        i21 = -l21 * i11 * i22  # L^{-1} = [[i11, 0], [i21, i22]], P = L^{-T} L^{-1}
        m1, m2 = mu.unbind(-1)
        return _Params(lw, m1=m1, m2=m2, p11=i11 * i11 + i21 * i21, p12=i21 * i22, p22=i22 * i22)
    prec = torch.cholesky_inverse(tril)
    sym = not _is_tracing() and prec.mT.is_contiguous() and torch.equal(prec, prec.mT)
    return _Params(lw, mu=mu, prec=prec, sym=sym)


def _map(fn: Callable[[torch.Tensor], torch.Tensor], p: _Params) -> _Params:
    return _Params(*(fn(t) if isinstance(t, torch.Tensor) else t for t in p))  # type: ignore[arg-type]  # lw is never None


def _terms(x: torch.Tensor, p: _Params) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
    """Unnormalised log responsibilities ``(... x S x K)`` at ``x (... x S x C x n)`` and the
    precision-weighted residuals ``Σ_k^{-1}(μ_k - x)`` (``n = 2``: two ``(... x S x K x C)`` fields)."""
    if p.m1 is not None:
        assert p.m2 is not None and p.p11 is not None and p.p12 is not None and p.p22 is not None
        x1, x2 = x.unsqueeze(-3).unbind(-1)  # ... S 1 C
        d1, d2 = p.m1.unsqueeze(-3) - x1, p.m2.unsqueeze(-3) - x2  # ... S K C
        p11, p12, p22 = p.p11.unsqueeze(-3), p.p12.unsqueeze(-3), p.p22.unsqueeze(-3)
        q1, q2 = p11 * d1 + p12 * d2, p12 * d1 + p22 * d2
        return p.lw.unsqueeze(-2) - 0.5 * (d1 * q1 + d2 * q2).sum(-1), (q1, q2)
    assert p.mu is not None and p.prec is not None
    # starts as the columns of one right-hand side per component: no broadcast copy of prec
    diff = p.mu.unsqueeze(-1) - x.movedim(-3, -1).unsqueeze(-4)  # ... K C n S
    q = p.prec @ diff  # ... K C n S
    maha = (diff * q).sum((-2, -3)).transpose(-1, -2)  # ... S K
    return p.lw.unsqueeze(-2) - 0.5 * maha, (q.movedim(-1, -4),)  # q: ... S K C n


def _step(x: torch.Tensor, p: _Params) -> torch.Tensor:
    """One mean-shift increment for ``x (... x S x C x n)``: ``A^{-1} Σ_k r_k Σ_k^{-1}(μ_k - x)``."""
    return _step_terms(x, p, *_terms(x, p))


def _step_terms(x: torch.Tensor, p: _Params, lp: torch.Tensor, q: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """:func:`_step` from the terms :func:`_terms` gave at ``x``."""
    r = _softmax(lp).unsqueeze(-1)  # ... S K 1
    if p.m1 is not None:
        assert p.p11 is not None and p.p12 is not None and p.p22 is not None
        q1, q2 = q
        a11, a12, a22 = ((r * t.unsqueeze(-3)).sum(-2) for t in (p.p11, p.p12, p.p22))  # ... S C
        g1, g2 = (r * q1).sum(-2), (r * q2).sum(-2)
        det = a11 * a22 - a12 * a12
        return torch.stack([a22 * g1 - a12 * g2, a11 * g2 - a12 * g1], -1) / det.unsqueeze(-1)
    _, A, g = _block_moments(p, lp, q[0])
    return _block_step(A, g)


def _block_moments(p: _Params, lp: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """General blocks: the normalised responsibilities ``w (... x S x K)``, ``A = Σ w_k Σ_k^{-1}``
    ``(... x S x C x n x n)`` and ``g = Σ w_k q_k (... x S x C x n)`` from the terms of :func:`_terms`
    (``q (... x S x K x C x n)``): what the mean-shift step and the Newton step share."""
    assert p.prec is not None
    C, n = q.shape[-2], q.shape[-1]
    w = _softmax(lp)  # ... S K: the responsibility sums as (batched) matrix products
    prec = p.prec.mT if p.sym else p.prec  # the same values; row-major (a view) where symmetric
    A = (w @ prec.flatten(-3)).unflatten(-1, (C, n, n))  # ... S C n n
    g = (w[..., None, None] * q).sum(-3)  # ... S C n
    return w, A, g


def _block_step(A: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """The mean-shift increment ``A^{-1} g`` (block by block)."""
    LA, _ = torch.linalg.cholesky_ex(A)
    return cholesky_solve(g.unsqueeze(-1), LA).squeeze(-1)


def _log_prob(x: torch.Tensor, p: _Params) -> torch.Tensor:
    """``(... x S)`` the mixture's log density at ``x (... x S x C x n)``."""
    lp, _ = _terms(x, p)
    return logsumexp(lp) - 0.5 * (x.shape[-1] * x.shape[-2]) * LOG_2PI


def _moving(new: torch.Tensor, step: torch.Tensor, tol: float) -> torch.Tensor:
    """``(... x S)`` bool: the point moved by more than ``tol * (1 + |x|)`` (max norms, local frame)."""
    return step.abs().amax((-1, -2)) > tol * (1.0 + new.abs().amax((-1, -2)))


def _step_scales(beta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The late iterations' step control ``beta`` as the Newton increment's damping
    ``min(beta, 1)`` and the mean-shift increment's stretch ``max(beta, 1)``."""
    return beta.clamp_max(1.0), beta.clamp_min(1.0)


def _next_beta(beta: torch.Tensor, newton: torch.Tensor | bool, climbs: torch.Tensor) -> torch.Tensor:
    """The next step control after a late iteration whose candidate was the damped Newton
    increment (``newton``) or the stretched mean-shift increment (elsewhere): doubled after a
    candidate that climbs (the damping up to 1, the stretch up to 1024), halved after one that
    does not (the damping down to 2^-10, the stretch down to 1), so a point keeps the pace it has
    learned instead of starting again from the plain step. Every taken step still climbs (the
    plain mean-shift increment replaces a candidate that does not)."""
    damp, stretch = _step_scales(beta)
    up, down = (2.0 * stretch).clamp_max(1024.0), (0.5 * stretch).clamp_min(1.0)
    if isinstance(newton, torch.Tensor):
        up = torch.where(newton, (2.0 * damp).clamp_max(1.0), up)
        down = torch.where(newton, (0.5 * damp).clamp_min(2.0**-10), down)
    elif newton:
        up, down = (2.0 * damp).clamp_max(1.0), (0.5 * damp).clamp_min(2.0**-10)
    return torch.where(climbs, up, down)


def find_modes(
    mixture: GaussianMixture,
    starts: torch.Tensor | None = None,
    *,
    max_iter: int = 100,
    tol: float | None = None,
) -> ModeSearchResult:
    """Climb to local maxima of ``mixture`` from ``starts``.

    Args:
        mixture: ``(... x K x D)`` mixture.
        starts: ``(... x S x D)`` initial points; defaults to the component means (``S = K``).
        max_iter: iteration cap.
        tol: stop a point when it moves less than ``tol * (1 + |x - origin|)`` (max norms, relative
            to the per-problem origin of :func:`local_origin`); default 1e-5 (float32) or 1e-9
            (float64).

    Returns:
        :class:`ModeSearchResult`. Differentiable eagerly (the iterations are unrolled); under
        tracing the loop is a ``while_loop`` (inference only).
    """
    origin = local_origin(mixture.logits, mixture.loc)
    x0 = None if starts is None else starts - origin.unsqueeze(-2)
    if mixture.event_size == 2 * mixture.num_blocks:
        modes, log_prob, it, counts = _mode_search_2x2(mixture, origin, x0, max_iter=max_iter, tol=tol)
    else:
        local = GaussianMixture._raw(mixture.logits, mixture.loc - origin.unsqueeze(-2), mixture._cov, mixture._tril)
        modes, log_prob, it, counts = _mode_search(local, x0, max_iter=max_iter, tol=tol)
    return ModeSearchResult(modes + origin.unsqueeze(-2), log_prob, it, counts)


def _mode_search_2x2(
    mixture: GaussianMixture, origin: torch.Tensor, starts: torch.Tensor | None, *, max_iter: int, tol: float | None
) -> tuple[torch.Tensor, torch.Tensor, int, torch.Tensor]:
    """:func:`find_modes` for 2 x 2 blocks, the points as columns (:func:`_cols_search`); ``starts``
    relative to ``origin``. The same iteration as the arbiter's mode search."""
    batch, C, D = mixture.batch_shape, mixture.num_blocks, mixture.event_size
    P = batch.numel()
    cols = lambda t: t.reshape(P, *t.shape[len(batch) :]).movedim(0, -1)  # noqa: E731  (... x P)
    cov = cols(mixture.block_covariance.flatten(-2))  # K C 4 P
    loc = cols(mixture.loc_blocks - origin.reshape(*batch, 1, C, 2))  # K C 2 P
    x = loc if starts is None else cols(starts.reshape(*starts.shape[:-1], C, 2).expand(*batch, -1, C, 2))
    S = x.shape[0]
    lw = cols(mixture.log_weights)
    b = 0.5 * (cov[:, :, 1] + cov[:, :, 2])
    p = _cols_params(lw, loc[:, :, 0], loc[:, :, 1], cov[:, :, 0], b, cov[:, :, 3])  # shared by the S starts
    x1, x2 = (x[:, :, i].transpose(0, 1).reshape(C, S * P) for i in (0, 1))  # column s P + p: start s of p
    tol = (1e-9 if mixture.dtype == torch.float64 else 1e-5) if tol is None else tol
    x1, x2, log_prob, counts = _cols_search(x1, x2, p, max_iter=max_iter, tol=tol, repeat=S)
    modes = torch.stack([x1, x2], -1).reshape(C, S, P, 2).permute(2, 1, 0, 3).reshape(*batch, S, D)
    it = max_iter if _is_tracing() else int(counts.max()) if counts.numel() else 0
    return modes, log_prob.reshape(S, P).t().reshape(*batch, S), it, counts.reshape(S, P).t().reshape(*batch, S)


def _mode_search(
    mixture: GaussianMixture,
    starts: torch.Tensor | None,
    *,
    max_iter: int,
    tol: float | None,
    masked: bool | None = None,
    run: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, int, torch.Tensor]:
    """:func:`find_modes` in the mixture's own frame (the caller has translated it).

    ``masked``: run every point for every iteration with a convergence mask (the traced path;
    default under tracing, or eagerly for small problems) instead of the active set.
    ``run (... x S)`` bool: only these starts are searched (eagerly; the others stay where they
    start, with zero iterations): the caller discards their results. Every searched point's
    iterates are the same as without ``run``.
    """
    if tol is None:
        tol = 1e-9 if mixture.dtype == torch.float64 else 1e-5
    C, D = mixture.num_blocks, mixture.event_size
    n = D // C
    mu = mixture.loc_blocks
    if n == 2 and mixture._tril is None:  # closed-form 2x2 inverse and determinant, no factor
        a, b1, b2, c = mixture.block_covariance.flatten(-2).unbind(-1)
        b = 0.5 * (b1 + b2)
        det = a * c - b * b  # ... K C
        m1, m2 = mu.unbind(-1)
        lw = mixture.log_weights - 0.5 * det.log().sum(-1)
        p = _Params(lw, m1=m1, m2=m2, p11=c / det, p12=-b / det, p22=a / det)
    else:
        tril = mixture.block_scale_tril
        p = _params(mu, tril, mixture.log_weights - block_half_log_det(tril))
    batch = mu.shape[:-3]
    x = mu if starts is None else starts.reshape(*starts.shape[:-1], C, n).expand(*batch, -1, C, n)
    S = x.shape[-3]
    traced = _is_tracing()
    if masked is None:
        masked = traced or batch.numel() * S <= 8  # a few points: masks beat gathers, stragglers cost little
    if traced:
        x, counts = _masked_while(x, p, max_iter, tol)
        it = max_iter
    elif masked:
        x, counts, it = _masked_loop(x, p, max_iter, tol, run)
    else:
        x, counts, it = _active_set(x, p, max_iter, tol, run)
    _record(counts, None if traced else run, max_iter)
    return x.reshape(*batch, S, D), _log_prob(x, p), it, counts


def _advance(x: torch.Tensor, p: _Params, beta: torch.Tensor, late: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One iteration's increment (taken), the mean-shift increment (the stopping rule reads it)
    and the next ``beta``; ``late`` (past ``_NEWTON_AFTER`` iterations): :func:`_newton` for
    general blocks, :func:`_stretch` for the elementwise 2 x 2 form."""
    if not late:
        plain = _step(x, p)
        return plain, plain, beta
    lp, q = _terms(x, p)
    if p.mu is None:
        plain = _step_terms(x, p, lp, q)
        step, beta = _stretch(x, plain, p, beta, logsumexp(lp))
        return step, plain, beta
    moments = _block_moments(p, lp, q[0])  # shared by both increments
    plain = _block_step(*moments[1:])
    step, beta = _newton(x, plain, p, beta, lp, q[0], moments)
    return step, plain, beta


def _newton(
    x: torch.Tensor,
    plain: torch.Tensor,
    p: _Params,
    beta: torch.Tensor,
    lp: torch.Tensor,
    q: torch.Tensor,
    moments: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
) -> tuple[torch.Tensor, torch.Tensor]:
    """The increment of points ``x (... x S x C x n)`` that mean-shift approaches slowly: the Newton
    increment on ``log p`` where its Hessian is negative definite, damped by ``min(beta, 1)``,
    else the mean-shift increment ``plain`` stretched by ``max(beta, 1)`` (``beta (... x S x 1 x
    1)``); each taken only if it climbs (``log p`` does not decrease), otherwise ``plain`` (which
    always does). Returns it and the next ``beta`` (:func:`_next_beta`).

    With normalised responsibilities ``r``, ``q_k = Σ_k^{-1}(μ_k - x)`` (``(... x S x K x C x n)``),
    ``g = Σ r_k q_k`` and ``A = Σ r_k Σ_k^{-1}`` (block diagonal):
    ``-∇² log p = A + g g^T - Σ r_k q_k q_k^T``, dense over the ``D = C n`` coordinates (the
    rank-``K`` terms couple the blocks). The mean-shift fixed points are its stationary points, so
    the modes are the same; near one the Newton steps converge quadratically where mean-shift
    crawls (components that overlap). ``moments``: :func:`_block_moments` at ``x``."""
    neg_h, g = _hessian_from_moments(*moments, q)
    L, info = torch.linalg.cholesky_ex(neg_h)
    ok = info == 0
    # where the factorisation failed, solve with the identity instead (finite values and gradients;
    # that branch is not taken)
    L = torch.where(ok[..., None, None], L, torch.eye(L.shape[-1], dtype=L.dtype, device=L.device))
    nd = ok.reshape(beta.shape)
    newton = torch.cholesky_solve(g.unsqueeze(-1), L).reshape(x.shape)
    damp, stretch = _step_scales(beta)
    cand = torch.where(nd, damp * newton, stretch * plain)
    climbs = (logsumexp(_terms(x + cand, p)[0]) >= logsumexp(lp)).reshape(beta.shape)
    return torch.where(climbs, cand, plain), _next_beta(beta, nd, climbs)


def _masked_iteration(
    x: torch.Tensor, p: _Params, active: torch.Tensor, counts: torch.Tensor, beta: torch.Tensor, tol: float, late: bool
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    step, plain, beta = _advance(x, p, beta, late)
    moved = _moving(x + plain, plain, tol)
    return torch.where(active[..., None, None], x + step, x), active & moved, counts + active, beta


def _masked_loop(
    x: torch.Tensor, p: _Params, max_iter: int, tol: float, run: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, int]:
    active = torch.ones(x.shape[:-2], dtype=torch.bool, device=x.device) if run is None else run.clone()
    counts = torch.zeros(x.shape[:-2], dtype=torch.int64, device=x.device)
    beta = torch.ones((*x.shape[:-2], 1, 1), dtype=x.dtype, device=x.device)
    it = 0
    if run is not None and not bool(active.any()):
        return x, counts, it
    for it in range(1, max_iter + 1):
        x, active, counts, beta = _masked_iteration(x, p, active, counts, beta, tol, it > _NEWTON_AFTER)
        if not bool(active.any()):
            break
    return x, counts, it


def _masked_while(x: torch.Tensor, p: _Params, max_iter: int, tol: float) -> tuple[torch.Tensor, torch.Tensor]:
    from torch._higher_order_ops import while_loop

    # fresh buffers: AOTInductor mishandles views of intermediates captured by the loop body
    p = _map(torch.clone, p)
    active = torch.ones(x.shape[:-2], dtype=torch.bool, device=x.device)
    counts = torch.zeros(x.shape[:-2], dtype=torch.int64, device=x.device)
    beta = torch.ones((*x.shape[:-2], 1, 1), dtype=x.dtype, device=x.device)
    fresh = lambda t: t.clone(memory_format=torch.contiguous_format)  # noqa: E731  (strides as the body's)
    state: tuple[torch.Tensor, ...] = (torch.zeros((), dtype=torch.int64, device=x.device), fresh(x), active, counts, beta)
    # two while_loops: the early iterations, then the late ones (the slow points' stretched steps)
    for stop, late in ((min(_NEWTON_AFTER, max_iter), False), (max_iter, True)):

        def cond(i, x, active, counts, beta, stop=stop):  # type: ignore[no-untyped-def]
            return (i < stop) & active.any()

        def body(i, x, active, counts, beta, late=late):  # type: ignore[no-untyped-def]
            *out, beta = _masked_iteration(x, p, active, counts, beta, tol, late)
            return (i + 1, *out, beta if late else beta.clone())  # no input aliased as output

        state = tuple(while_loop(cond, body, state))
    _, x, _, counts, _ = state
    return x, counts


def _hessian_from_moments(w: torch.Tensor, A: torch.Tensor, g: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``-∇² log p (... x S x D x D)`` and ``∇ log p (... x S x D)`` (general blocks) from
    :func:`_block_moments` and the terms ``q (... x S x K x C x n)`` of :func:`_terms`:
    ``-∇² log p = A + g g^T - Σ w_k q_k q_k^T``."""
    C, n = q.shape[-2], q.shape[-1]
    D = C * n
    qf, gf = q.flatten(-2), g.flatten(-2)  # ... S K D, ... S D
    eye_c = torch.eye(C, dtype=q.dtype, device=q.device).reshape(C, 1, C, 1)
    blocks = (A.unsqueeze(-2) * eye_c).reshape(*A.shape[:-3], D, D)  # A as a dense block diagonal
    return blocks + gf.unsqueeze(-1) * gf.unsqueeze(-2) - (w.unsqueeze(-1) * qf).mT @ qf, gf


def _stretch(x: torch.Tensor, step: torch.Tensor, p: _Params, beta: torch.Tensor, lse: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The mean-shift ``step`` of points ``x (N x 1 x C x n)`` that it approaches slowly, stretched
    by ``beta (N x 1 x 1 x 1)`` where that climbs (``log p(x + beta step) >= log p(x)``), else the
    plain step (mean-shift always climbs), and the next ``beta`` (:func:`_next_beta`: doubled up to
    1024 while the stretched steps climb, halved down to 1 when one does not). Linear convergence
    with rate ``ρ`` speeds up to ``|1 - beta (1 - ρ)|``; a point crawling away from a saddle doubles
    its pace. ``lse``: the logsumexp of the terms at ``x`` (``log p(x)`` up to a constant)."""
    cand = _step_scales(beta)[1] * step
    climbs = (logsumexp(_terms(x + cand, p)[0]) >= lse).reshape(beta.shape)
    return torch.where(climbs, cand, step), _next_beta(beta, False, climbs)


def _take0(t: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``t[idx]`` (``idx`` along the first dimension) with ``t``'s memory layout, by ``index_select``
    (about 3x faster than advanced indexing for the parameters' blocks); the precisions are
    column-major where the search reads their transpose (``_Params.sym``)."""
    if t.is_contiguous():
        return t.index_select(0, idx)
    if t.dim() > 2 and t.mT.is_contiguous():
        return t.mT.index_select(0, idx).mT
    return t[idx]


def _active_set(
    x: torch.Tensor, p: _Params, max_iter: int, tol: float, run: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, int]:
    # While more than half of the points move, every point steps with its problem's parameters
    # shared by the problem's starts (the starts are the columns of one product per component: no
    # copies). Then a shrinking working set: each moving point with its own copy of its problem's
    # parameters, points that stopped moving frozen by a mask, the working set compacted (gathered)
    # only when at most half of it still moves, so the gathers cost O(log) of the iterations. Each
    # point's iterates are independent of what else is batched (up to the rounding of the products).
    batch, S, C, n = x.shape[:-3], x.shape[-3], x.shape[-2], x.shape[-1]
    P = batch.numel()
    x = x.reshape(P, S, C, n)
    p = _map(lambda t: t.reshape(P, *t.shape[len(batch) :]), p)
    active = torch.ones(P, S, dtype=torch.bool, device=x.device) if run is None else run.reshape(P, S).clone()
    counts = torch.zeros(P, S, dtype=torch.int64, device=x.device)
    beta = torch.ones(P, S, 1, 1, dtype=x.dtype, device=x.device)
    it = 0
    while it < max_iter and 2 * int(active.sum()) > P * S:
        it += 1
        x, active, counts, beta = _masked_iteration(x, p, active, counts, beta, tol, it > _NEWTON_AFTER)
    flat, counts = x.reshape(P * S, 1, C, n), counts.reshape(P * S)
    work = active.reshape(P * S).nonzero().squeeze(-1)  # flat indices of the working set
    if work.numel():
        pw = _map(lambda t: _take0(t, work // S), p)
        xw, beta = flat.index_select(0, work), beta.reshape(P * S, 1, 1, 1).index_select(0, work)
        active = torch.ones(work.numel(), dtype=torch.bool, device=x.device)
        shared = it  # the iterations on shared parameters
        for it in range(shared + 1, max_iter + 1):
            # the slow points (past _NEWTON_AFTER iterations): Newton or stretched steps that climb (_advance)
            step, plain, beta = _advance(xw, pw, beta, it > _NEWTON_AFTER)
            new = xw + step
            counts = counts.index_add(0, work, active.long())
            moved = _moving(xw + plain, plain, tol).squeeze(-1)  # the stopping rule of mean-shift
            xw = torch.where(active[:, None, None, None], new, xw)
            active = active & moved
            n_active = int(active.sum())
            if n_active == 0:
                break
            if 2 * n_active <= active.numel():  # compact: write back, keep only the moving points
                flat = flat.index_copy(0, work, xw)
                keep = active.nonzero().squeeze(-1)
                work, xw, beta = (t.index_select(0, keep) for t in (work, xw, beta))
                pw = _map(lambda t: _take0(t, keep), pw)
                active = torch.ones(keep.numel(), dtype=torch.bool, device=x.device)
        flat = flat.index_copy(0, work, xw)
    return flat.reshape(*batch, S, C, n), counts.reshape(*batch, S), it


# ------------------------------------------------------------------------------------------------
# 2 x 2 blocks, structure of arrays with the points as columns (the batch last, contiguous): every
# elementwise operation runs over whole rows of points, every reduction over components or blocks
# is a sum of rows. Used by the arbiter for D = 2 problems (and any 2 x 2 block structure).
class _Cols(NamedTuple):
    """A mixture's step parameters for points as columns: ``lw (k x N)`` log weights minus half
    log-determinants, means ``m1, m2`` and precisions ``p11, p12, p22``, each ``(k x C x N)``."""

    lw: torch.Tensor
    m1: torch.Tensor
    m2: torch.Tensor
    p11: torch.Tensor
    p12: torch.Tensor
    p22: torch.Tensor


def _sum_c(t: torch.Tensor) -> torch.Tensor:
    """Sum over the block dimension ``C`` of ``(k x C x N)`` (a view for one block)."""
    return t.squeeze(1) if t.shape[1] == 1 else t.sum(1)


def _cols_params(lw: torch.Tensor, m1: torch.Tensor, m2: torch.Tensor, c11: torch.Tensor, c12: torch.Tensor, c22: torch.Tensor) -> _Cols:
    """``lw (k x N)`` normalised log weights, means and covariance entries ``(k x C x N)``:
    closed-form 2 x 2 inverses and determinants (no factor)."""
    det = c11 * c22 - c12 * c12
    return _Cols(lw - 0.5 * _sum_c(det.log()), m1, m2, c22 / det, -c12 / det, c11 / det)


def _cols_terms(x1: torch.Tensor, x2: torch.Tensor, p: _Cols) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    d1, d2 = p.m1 - x1, p.m2 - x2  # k C N
    q1 = p.p11 * d1 + p.p12 * d2
    q2 = p.p12 * d1 + p.p22 * d2
    return p.lw - 0.5 * _sum_c(d1 * q1 + d2 * q2), q1, q2


def _cols_step(x1: torch.Tensor, x2: torch.Tensor, p: _Cols) -> tuple[torch.Tensor, torch.Tensor]:
    """One mean-shift increment ``A^{-1} Σ_k r_k Σ_k^{-1}(μ_k - x)`` for points ``x1, x2 (C x N)``
    (the responsibilities unnormalised: the increment does not depend on their scale)."""
    lp, q1, q2 = _cols_terms(x1, x2, p)
    return _cols_weighted_step(exp_shifted(lp - lp.amax(0)).unsqueeze(1), q1, q2, p)


def _cols_weighted_step(e: torch.Tensor, q1: torch.Tensor, q2: torch.Tensor, p: _Cols) -> tuple[torch.Tensor, torch.Tensor]:
    """The mean-shift increment from (unnormalised) responsibilities ``e (k x 1 x N)`` and the
    precision-weighted residuals ``q1, q2 (k x C x N)`` of :func:`_cols_terms`."""
    a11, a12, a22 = (e * p.p11).sum(0), (e * p.p12).sum(0), (e * p.p22).sum(0)  # C N
    g1, g2 = (e * q1).sum(0), (e * q2).sum(0)
    det = a11 * a22 - a12 * a12
    return (a22 * g1 - a12 * g2) / det, (a11 * g2 - a12 * g1) / det


def _cols_newton_step(
    x1: torch.Tensor, x2: torch.Tensor, p: _Cols, beta: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """For one 2 x 2 block (``C = 1``), the increments of the points that mean-shift approaches
    slowly: the Newton increment on ``log p`` where the Hessian is negative definite (damped by
    ``min(beta, 1)``), else the mean-shift increment stretched by ``max(beta, 1)`` (``beta (N)``;
    :func:`_next_beta`), each taken only if it climbs, otherwise the plain mean-shift increment
    (which always does). Returns the increments, the next ``beta`` and the
    plain mean-shift increments (the stopping rule reads those, as without this step).

    With normalised responsibilities ``r``, ``g = Σ r_k q_k`` (``q_k = Σ_k^{-1}(μ_k - x)``) and
    ``A = Σ r_k Σ_k^{-1}``: ``-∇² log p = A + g g^T - Σ r_k q_k q_k^T``.
    """
    lp, q1, q2 = _cols_terms(x1, x2, p)
    m = lp.amax(0)
    e = exp_shifted(lp - m)
    tot = e.sum(0)
    r = (e / tot).unsqueeze(1)  # k 1 N
    a11, a12, a22 = (r * p.p11).sum(0), (r * p.p12).sum(0), (r * p.p22).sum(0)
    rq1, rq2 = r * q1, r * q2
    g1, g2 = rq1.sum(0), rq2.sum(0)
    det = a11 * a22 - a12 * a12
    s1, s2 = (a22 * g1 - a12 * g2) / det, (a11 * g2 - a12 * g1) / det
    h11 = a11 + g1 * g1 - (rq1 * q1).sum(0)
    h12 = a12 + g1 * g2 - (rq1 * q2).sum(0)
    h22 = a22 + g2 * g2 - (rq2 * q2).sum(0)
    hdet = h11 * h22 - h12 * h12
    nd = ((h11 > 0) & (hdet > 0)).squeeze(0)
    damp, stretch = _step_scales(beta)
    c1 = torch.where(nd, (h22 * g1 - h12 * g2) / hdet * damp, stretch * s1)
    c2 = torch.where(nd, (h11 * g2 - h12 * g1) / hdet * damp, stretch * s2)
    lp_new, _, _ = _cols_terms(x1 + c1, x2 + c2, p)
    climbs = exp_shifted(lp_new - m).sum(0) >= tot  # log p(x + c) >= log p(x)
    return torch.where(climbs, c1, s1), torch.where(climbs, c2, s2), _next_beta(beta, nd, climbs), s1, s2


def _cols_log_prob(x1: torch.Tensor, x2: torch.Tensor, p: _Cols) -> torch.Tensor:
    lp, _, _ = _cols_terms(x1, x2, p)
    m = lp.amax(0)
    return exp_shifted(lp - m).sum(0).log() + m - x1.shape[0] * LOG_2PI


def _cols_moving(n1: torch.Tensor, n2: torch.Tensor, s1: torch.Tensor, s2: torch.Tensor, tol: float) -> torch.Tensor:
    """``(N)`` bool: moved by more than ``tol * (1 + |x|)`` (max norms), as :func:`_moving`."""
    step = torch.maximum(s1.abs(), s2.abs()).amax(0)
    return step > tol * (1.0 + torch.maximum(n1.abs(), n2.abs()).amax(0))


def _cols_stretch_step(
    x1: torch.Tensor, x2: torch.Tensor, p: _Cols, beta: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """For several 2 x 2 blocks (``C > 1``, where the Hessian couples the blocks), the increments
    of the points that mean-shift approaches slowly: the mean-shift increment stretched by
    ``max(beta, 1)`` where that climbs, otherwise the plain one (:func:`_stretch`); returns as
    :func:`_cols_newton_step`. Without it, such points crawl to the iteration cap."""
    lp, q1, q2 = _cols_terms(x1, x2, p)
    m = lp.amax(0)
    e = exp_shifted(lp - m)
    tot = e.sum(0)
    s1, s2 = _cols_weighted_step(e.unsqueeze(1), q1, q2, p)  # the plain increment, as _cols_step
    stretch = _step_scales(beta)[1]
    c1, c2 = stretch * s1, stretch * s2
    lp_new, _, _ = _cols_terms(x1 + c1, x2 + c2, p)
    climbs = exp_shifted(lp_new - m).sum(0) >= tot  # log p(x + c) >= log p(x)
    return torch.where(climbs, c1, s1), torch.where(climbs, c2, s2), _next_beta(beta, False, climbs), s1, s2


def _cols_advance(x1: torch.Tensor, x2: torch.Tensor, p: _Cols, beta: torch.Tensor, late: bool) -> tuple[torch.Tensor, ...]:
    """One iteration's increments ``s1, s2`` (taken), ``m1, m2`` (mean-shift: the stopping rule
    reads these) and the next ``beta``; ``late`` (past ``_NEWTON_AFTER`` iterations):
    :func:`_cols_newton_step` for one block, :func:`_cols_stretch_step` for several."""
    if x1.shape[0] == 1 and _is_tracing():
        return _unrolled_advance(x1, x2, p, beta, late)
    if late:
        return (_cols_newton_step if x1.shape[0] == 1 else _cols_stretch_step)(x1, x2, p, beta)
    s1, s2 = _cols_step(x1, x2, p)
    return s1, s2, beta, s1, s2


def _component_terms(x1: _T, x2: _T, comps: Sequence[Sequence[_T]]) -> tuple[list[_T], list[_T], list[_T]]:
    """Per component ``(lw, m1, m2, p11, p12, p22)`` of a 2-D mixture (log weight minus half
    log-determinant, mean, precision): the term ``lw - d^T P d / 2`` at ``x`` (``d = μ - x``) and
    the precision-weighted residuals ``P d``; Python floats (:func:`_scalar_search`) or tensors of
    points, each component's own (:func:`_unrolled_advance`): elementwise arithmetic only."""
    lps, q1s, q2s = [], [], []
    for lw, m1, m2, p11, p12, p22 in comps:
        d1, d2 = m1 - x1, m2 - x2
        q1, q2 = p11 * d1 + p12 * d2, p12 * d1 + p22 * d2
        lps.append(lw - 0.5 * (d1 * q1 + d2 * q2))
        q1s.append(q1)
        q2s.append(q2)
    return lps, q1s, q2s


def _unrolled_advance(x1: torch.Tensor, x2: torch.Tensor, p: _Cols, beta: torch.Tensor, late: bool) -> tuple[torch.Tensor, ...]:
    """:func:`_cols_advance` for one 2 x 2 block, traced: the same increments with the
    components unrolled, so that every operation is elementwise over the points and the compiler
    makes the iteration one loop (the ``(k x N)`` form stores its terms between loops)."""
    y1, y2 = x1[0], x2[0]
    K = p.lw.shape[0]
    rows = [(p.lw[k], p.m1[k, 0], p.m2[k, 0], p.p11[k, 0], p.p12[k, 0], p.p22[k, 0]) for k in range(K)]
    terms = functools.partial(_component_terms, comps=rows)

    def total(ts: list[torch.Tensor]) -> torch.Tensor:
        return functools.reduce(operator.add, ts)

    lps, q1s, q2s = terms(y1, y2)
    m = functools.reduce(torch.maximum, lps)
    es = [torch.exp(lp - m) for lp in lps]
    if late:
        tot = total(es)
        es = [e / tot for e in es]  # normalised, as _cols_newton_step
    a11, a12, a22 = (total([e * r[j] for e, r in zip(es, rows)]) for j in (3, 4, 5))
    rq1, rq2 = [e * q for e, q in zip(es, q1s)], [e * q for e, q in zip(es, q2s)]
    g1, g2 = total(rq1), total(rq2)
    det = a11 * a22 - a12 * a12
    s1, s2 = (a22 * g1 - a12 * g2) / det, (a11 * g2 - a12 * g1) / det
    if not late:
        return s1[None], s2[None], beta, s1[None], s2[None]
    h11 = a11 + g1 * g1 - total([r * q for r, q in zip(rq1, q1s)])
    h12 = a12 + g1 * g2 - total([r * q for r, q in zip(rq1, q2s)])
    h22 = a22 + g2 * g2 - total([r * q for r, q in zip(rq2, q2s)])
    hdet = h11 * h22 - h12 * h12
    nd = (h11 > 0) & (hdet > 0)
    damp, stretch = _step_scales(beta)
    c1 = torch.where(nd, (h22 * g1 - h12 * g2) / hdet * damp, stretch * s1)
    c2 = torch.where(nd, (h11 * g2 - h12 * g1) / hdet * damp, stretch * s2)
    climbs = total([torch.exp(lp - m) for lp in terms(y1 + c1, y2 + c2)[0]]) >= tot
    c1, c2 = torch.where(climbs, c1, s1), torch.where(climbs, c2, s2)
    return c1[None], c2[None], _next_beta(beta, nd, climbs), s1[None], s2[None]


def _cols_search(
    x1: torch.Tensor,
    x2: torch.Tensor,
    p: _Cols,
    *,
    max_iter: int,
    tol: float,
    masked: bool | None = None,
    run: torch.Tensor | None = None,
    repeat: int = 1,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mean-shift of the points ``x1, x2 (C x N)`` (each column its own mixture, ``p``): the
    modes reached, the log density there ``(N)`` and the iterations of each point ``(N)``.

    The stopping rule of :func:`_mode_search`; the points still moving after ``_NEWTON_AFTER``
    iterations take the safeguarded Newton steps of :func:`_cols_newton_step` (one block) or the
    stretched steps of :func:`_cols_stretch_step` (several blocks). Every
    point's iterates are the same whether it runs alone, masked or in an active set, eagerly or
    traced (there the first iterations are unrolled, the rest is a ``while_loop``).
    ``run (N)`` bool (eagerly): search only these points (see :func:`_mode_search`).
    ``repeat``: ``p`` holds ``N / repeat`` columns, shared by the points ``s (N / repeat) + c``
    (several starts of one mixture): read through broadcast views (eagerly) or gathered, never
    copied ``repeat`` times on the eager active-set path (the same values as repeated ``p``).
    """
    N = x1.shape[-1]
    traced = _is_tracing()
    if masked is None:
        masked = traced or N <= 8
    if traced:
        run = None
    if repeat > 1 and masked:  # a few points, or traced: the parameters repeated, as one column each
        p = _Cols(*(t.repeat(*([1] * (t.dim() - 1)), repeat) for t in p))
        repeat = 1
    active = torch.ones(N, dtype=torch.bool, device=x1.device) if run is None or not masked else run.clone()
    counts = torch.zeros(N, dtype=torch.int64, device=x1.device)
    beta = torch.ones(N, dtype=x1.dtype, device=x1.device)

    def masked_iteration(x1, x2, active, counts, beta, late):  # type: ignore[no-untyped-def]
        s1, s2, beta, m1, m2 = _cols_advance(x1, x2, p, beta, late)
        moved = _cols_moving(x1 + m1, x2 + m2, m1, m2, tol)
        x1, x2 = torch.where(active, x1 + s1, x1), torch.where(active, x2 + s2, x2)
        return x1, x2, active & moved, counts + active, beta

    if masked:
        early = min(_NEWTON_AFTER, max_iter)
        if traced:  # two while_loops: the early iterations, then the late ones
            from torch._higher_order_ops import while_loop

            p = _Cols(*(t.clone() for t in p))  # fresh buffers (see _masked_while)
            fresh = lambda t: t.clone(memory_format=torch.contiguous_format)  # noqa: E731  (strides as the body's)
            state = (torch.zeros((), dtype=torch.int64, device=x1.device), fresh(x1), fresh(x2), active, counts, beta)
            for stop, late in ((early, False), (max_iter, True)):

                def cond(i, x1, x2, active, counts, beta, stop=stop):  # type: ignore[no-untyped-def]
                    return (i < stop) & active.any()

                def body(i, x1, x2, active, counts, beta, late=late):  # type: ignore[no-untyped-def]
                    *out, beta = masked_iteration(x1, x2, active, counts, beta, late)
                    return (i + 1, *out, beta if late else beta.clone())  # no input aliased as output

                state = tuple(while_loop(cond, body, state))
            _, x1, x2, _, counts, _ = state
        elif run is None or bool(active.any()):
            for it in range(1, max_iter + 1):
                x1, x2, active, counts, beta = masked_iteration(x1, x2, active, counts, beta, it > early)
                if not bool(active.any()):
                    break
        _record(counts, run, max_iter)
        return x1, x2, _cols_log_prob(x1, x2, p), counts
    # active set (see _active_set): frozen by a mask, compacted when at most half still moves
    # (contiguous operands: both iterations below then lay out every intermediate alike)
    p, x1, x2 = _Cols(*(t.contiguous() for t in p)), x1.contiguous(), x2.contiguous()
    Q = N // repeat  # the columns of p
    # the whole set with shared columns: points as (C x repeat x Q), p broadcast as (k x C x 1 x Q)
    shared = _Cols(p.lw.unsqueeze(1), *(t.unsqueeze(2) for t in p[1:])) if repeat > 1 else p
    grid = lambda t: t.reshape(*t.shape[:-1], repeat, Q) if repeat > 1 else t  # noqa: E731
    flat = lambda t: t.reshape(*t.shape[:-2], N) if repeat > 1 else t  # noqa: E731

    def gather(idx: torch.Tensor) -> _Cols:  # the parameters of the points idx
        col = idx % Q if repeat > 1 else idx
        return _Cols(*(t.gather(-1, col.expand(*t.shape[:-1], -1)) for t in p))  # gather: the fast kernel here

    if _REUSE_BUFFERS and not (torch.is_grad_enabled() and any(t.requires_grad for t in (x1, x2, *p))):
        # no autograd: the same iteration on buffers reused across iterations (the same values)
        out1, out2, log_prob, counts = cols_active_set_(
            x1, x2, p, gather, max_iter=max_iter, tol=tol, newton_after=_NEWTON_AFTER, run=run, repeat=repeat
        )
        _record(counts, run, max_iter)
        return out1, out2, log_prob, counts
    out1, out2 = x1, x2
    work = torch.arange(N, device=x1.device)
    whole = True  # the working set is every point, in order (work = arange(N))
    pw, w1, w2 = p, x1, x2
    if run is not None and not bool(run.all()):  # only the points the caller reads
        work = run.nonzero().squeeze(-1)
        w1, w2, beta = x1.index_select(-1, work), x2.index_select(-1, work), beta.index_select(0, work)
        pw, whole = gather(work), False
        active = active[work]
    all_active = True  # every point of the working set active (no sync needed to know it)
    for it in range(1, max_iter + 1 if work.numel() else 1):
        late = it > _NEWTON_AFTER
        if whole and repeat > 1:
            step = _cols_advance(grid(w1), grid(w2), shared, grid(beta), late)
        else:
            step = _cols_advance(w1, w2, pw, beta, late)
        plain = not late  # the mean-shift increment taken
        s1, s2, beta, m1, m2 = (flat(t) for t in step) if whole and repeat > 1 else step
        counts = counts + active if whole else counts.index_add(0, work, active.long())
        n1, n2 = w1 + m1, w2 + m2
        moved = _cols_moving(n1, n2, m1, m2, tol)  # the stopping rule of mean-shift
        if not plain:  # a Newton or stretched increment taken (late iterations)
            n1, n2 = w1 + s1, w2 + s2
        w1, w2 = (n1, n2) if all_active else (torch.where(active, n1, w1), torch.where(active, n2, w2))
        active = active & moved
        all_active = False
        n_active = int(active.sum())
        if n_active == 0:
            break
        if 2 * n_active <= active.numel():
            out1, out2 = (w1, w2) if whole else (out1.index_copy(-1, work, w1), out2.index_copy(-1, work, w2))
            keep = active.nonzero().squeeze(-1)
            work, w1, w2, beta = (t.index_select(-1, keep) for t in (work, w1, w2, beta))
            pw, whole, all_active = gather(work), False, True
            active = torch.ones(keep.numel(), dtype=torch.bool, device=x1.device)
    if whole:
        out1, out2 = w1, w2
    else:
        out1, out2 = out1.index_copy(-1, work, w1), out2.index_copy(-1, work, w2)
    log_prob = flat(_cols_log_prob(grid(out1), grid(out2), shared)) if repeat > 1 else _cols_log_prob(out1, out2, p)
    _record(counts, run, max_iter)
    return out1, out2, log_prob, counts


# ------------------------------------------------------------------------------------------------
# One small D = 2 problem in Python floats (the arbiter's eager path for a single float64 problem
# without gradients): a handful of components costs a few microseconds of scalar arithmetic, where
# each tiny ATen call costs about one. The iteration is :func:`_cols_search`'s for one block,
# operation for operation (mean-shift for ``_NEWTON_AFTER`` iterations, then the safeguarded
# Newton / stretched steps of :func:`_cols_newton_step`; the same stopping rule).
def _scalar_search(
    comps: list[tuple[float, float, float, float, float, float]], starts: list[int], *, max_iter: int, tol: float
) -> list[tuple[float, float, float]]:
    """Climb from the means of the components ``starts`` of the 2-D mixture ``comps`` (each
    ``(lw, m1, m2, p11, p12, p22)``: log weight minus half log-determinant, mean, precision; only
    components with a finite ``lw``); returns ``(x1, x2, log p)`` per start (``log p`` up to the
    constant ``-log 2π``)."""
    lo = -700.0  # exp_shifted's float64 floor: terms below it are exactly zero
    exp, log = math.exp, math.log

    def terms(x1: float, x2: float) -> tuple[list[float], list[float], list[float], float]:
        lps, q1s, q2s = _component_terms(x1, x2, comps)
        return lps, q1s, q2s, max(lps)

    def total(lps: list[float], m: float) -> float:
        return sum(exp(v - m) if v - m > lo else 0.0 for v in lps)

    out = []
    for s in starts:
        x1, x2 = comps[s][1], comps[s][2]
        beta = 1.0
        for it in range(1, max_iter + 1):
            lps, q1s, q2s, m = terms(x1, x2)
            es = [exp(v - m) if v - m > lo else 0.0 for v in lps]
            if it <= _NEWTON_AFTER:  # mean-shift (_cols_step: unnormalised responsibilities)
                rs = es
            else:
                tot = sum(es)
                rs = [e / tot for e in es]
            a11 = a12 = a22 = g1 = g2 = n11 = n12 = n22 = 0.0
            for (_, _, _, p11, p12, p22), r, q1, q2 in zip(comps, rs, q1s, q2s):
                a11 += r * p11
                a12 += r * p12
                a22 += r * p22
                rq1, rq2 = r * q1, r * q2
                g1 += rq1
                g2 += rq2
                n11 += rq1 * q1
                n12 += rq1 * q2
                n22 += rq2 * q2
            det = a11 * a22 - a12 * a12
            s1, s2 = (a22 * g1 - a12 * g2) / det, (a11 * g2 - a12 * g1) / det
            c1, c2 = s1, s2
            if it > _NEWTON_AFTER:  # _cols_newton_step
                h11 = a11 + g1 * g1 - n11
                h12 = a12 + g1 * g2 - n12
                h22 = a22 + g2 * g2 - n22
                hdet = h11 * h22 - h12 * h12
                nd = h11 > 0 and hdet > 0
                damp, stretch = min(beta, 1.0), max(beta, 1.0)  # _step_scales
                if nd:
                    t1, t2 = (h22 * g1 - h12 * g2) / hdet * damp, (h11 * g2 - h12 * g1) / hdet * damp
                else:
                    t1, t2 = stretch * s1, stretch * s2
                n_lps, _, _, _ = terms(x1 + t1, x2 + t2)
                climbs = total(n_lps, m) >= tot
                if nd:  # _next_beta
                    beta = min(2.0 * damp, 1.0) if climbs else max(0.5 * damp, 2.0**-10)
                else:
                    beta = min(2.0 * stretch, 1024.0) if climbs else max(0.5 * stretch, 1.0)
                if climbs:
                    c1, c2 = t1, t2
            n1, n2 = x1 + s1, x2 + s2
            moved = max(abs(s1), abs(s2)) > tol * (1.0 + max(abs(n1), abs(n2)))
            x1, x2 = x1 + c1, x2 + c2
            if not moved:
                break
        lps, _, _, m = terms(x1, x2)
        out.append((x1, x2, log(total(lps, m)) + m))
    return out
