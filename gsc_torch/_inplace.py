"""The eager 2 x 2 mode search without autograd, on reused buffers (private).

:func:`gsc_torch.modes._cols_search`'s active set, operation for operation, but every
intermediate is written into a buffer that lives for the whole search (``out=`` and in-place
ATen calls) instead of a fresh tensor per operation. The values are the same bit for bit (the same
kernels on the same operands in the same order; ``tests/core/test_inplace.py`` checks it against the
functional iteration). Why: at large batches each intermediate of the functional step is a few
hundred KiB to a few MiB, above glibc's mmap threshold, so every one is a fresh mapping whose
pages fault on first touch. Measured on the ``D = 2``, ``4 x 4``, ``B = 16384`` benchmark
problems (``benchmarks/bench_core.py``), one full-set step takes about a fifth of the time.

Used where nothing needs gradients (the usual inference call); autograd and traced programs run
the functional iteration.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import torch

from .buffers import Workspace
from .linalg import LOG_2PI, exp_shifted_


class _Step(NamedTuple):
    s1: torch.Tensor  # the increments taken
    s2: torch.Tensor
    beta: torch.Tensor
    m1: torch.Tensor  # the mean-shift increments (the stopping rule reads them)
    m2: torch.Tensor


def _terms_(x1: torch.Tensor, x2: torch.Tensor, p, b: Workspace) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:  # type: ignore[no-untyped-def]
    """:func:`gsc_torch.modes._cols_terms` into the buffers ``lp, q1, q2`` (``d1, d2, t`` scratch)."""
    ks = (p.m1.shape[0], *x1.shape)  # k C ...
    d1 = torch.sub(p.m1, x1, out=b("d1", ks))
    d2 = torch.sub(p.m2, x2, out=b("d2", ks))
    t = b("t", ks)
    q1 = torch.mul(p.p11, d1, out=b("q1", ks)).add_(torch.mul(p.p12, d2, out=t))
    q2 = torch.mul(p.p12, d1, out=b("q2", ks)).add_(torch.mul(p.p22, d2, out=t))
    maha = d1.mul_(q1).add_(d2.mul_(q2))  # d1 q1 + d2 q2
    s = maha.squeeze(1) if ks[1] == 1 else torch.sum(maha, 1, out=b("s", (ks[0], *ks[2:])))
    lp = torch.sub(p.lw, s.mul_(0.5), out=b("lp", s.shape))
    return lp, q1, q2


def _weighted_sum(w: torch.Tensor, v: torch.Tensor, out: torch.Tensor, b: Workspace, ks: tuple[int, ...]) -> torch.Tensor:
    """``(w * v).sum(0)`` into ``out``; ``w * v`` has the shape ``ks`` (scratch ``t``)."""
    return torch.sum(torch.mul(w, v, out=b("t", ks)), 0, out=out)


def _step_(x1: torch.Tensor, x2: torch.Tensor, p, beta: torch.Tensor, b: Workspace) -> _Step:  # type: ignore[no-untyped-def]
    """:func:`gsc_torch.modes._cols_step` (the mean-shift increment, taken as it is)."""
    lp, q1, q2 = _terms_(x1, x2, p, b)
    xs = tuple(x1.shape)
    ks = (p.m1.shape[0], *xs)
    e = exp_shifted_(lp.sub_(torch.amax(lp, 0, out=b("m", lp.shape[1:])))).unsqueeze(1)  # k 1 ...
    s1, s2 = _weighted_step_(e, q1, q2, p, b, xs, ks)
    return _Step(s1, s2, beta, s1, s2)


def _weighted_step_(e, q1, q2, p, b: Workspace, xs: tuple[int, ...], ks: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:  # type: ignore[no-untyped-def]
    """:func:`gsc_torch.modes._cols_weighted_step` into the buffers ``s1, s2``."""
    a11, a12, a22 = (_weighted_sum(e, v, b(n, xs), b, ks) for n, v in (("a11", p.p11), ("a12", p.p12), ("a22", p.p22)))
    g1, g2 = _weighted_sum(e, q1, b("g1", xs), b, ks), _weighted_sum(e, q2, b("g2", xs), b, ks)
    tmp = b("tmp", xs)
    det = torch.mul(a11, a22, out=b("det", xs)).sub_(torch.mul(a12, a12, out=tmp))
    s1 = torch.mul(a22, g1, out=b("s1", xs)).sub_(torch.mul(a12, g2, out=tmp)).div_(det)
    s2 = torch.mul(a11, g2, out=b("s2", xs)).sub_(torch.mul(a12, g1, out=tmp)).div_(det)
    return s1, s2


def _stretch_step_(x1: torch.Tensor, x2: torch.Tensor, p, beta: torch.Tensor, b: Workspace) -> _Step:  # type: ignore[no-untyped-def]
    """:func:`gsc_torch.modes._cols_stretch_step` (several blocks); ``beta`` is updated in place."""
    lp, q1, q2 = _terms_(x1, x2, p, b)
    xs, ns = tuple(x1.shape), tuple(lp.shape[1:])
    ks = (p.m1.shape[0], *xs)
    m = torch.amax(lp, 0, out=b("m", ns))
    e = exp_shifted_(lp.sub_(m))
    tot = torch.sum(e, 0, out=b("tot", ns))
    s1, s2 = _weighted_step_(e.unsqueeze(1), q1, q2, p, b, xs, ks)  # the plain increment, as _step_
    fs = torch.clamp_min(beta, 1.0, out=b("fs", ns))  # the stretch
    c1, c2 = torch.mul(fs, s1, out=b("c1", xs)), torch.mul(fs, s2, out=b("c2", xs))
    y1, y2 = torch.add(x1, c1, out=b("y1", xs)), torch.add(x2, c2, out=b("y2", xs))
    lp_new, _, _ = _terms_(y1, y2, p, b)  # overwrites lp (e), q1, q2: no longer read
    climbs = torch.ge(torch.sum(exp_shifted_(lp_new.sub_(m)), 0, out=b("tot2", ns)), tot, out=b("climbs", ns, torch.bool))
    torch.where(climbs, fs.mul(2.0).clamp_max_(1024.0), fs.mul(0.5).clamp_min_(1.0), out=beta)  # _next_beta
    return _Step(torch.where(climbs, c1, s1, out=c1), torch.where(climbs, c2, s2, out=c2), beta, s1, s2)


def _newton_step_(x1: torch.Tensor, x2: torch.Tensor, p, beta: torch.Tensor, b: Workspace) -> _Step:  # type: ignore[no-untyped-def]
    """:func:`gsc_torch.modes._cols_newton_step` (one block); ``beta`` is updated in place."""
    lp, q1, q2 = _terms_(x1, x2, p, b)
    xs, ns = tuple(x1.shape), tuple(lp.shape[1:])
    m = torch.amax(lp, 0, out=b("m", ns))
    e = exp_shifted_(lp.sub_(m))
    tot = torch.sum(e, 0, out=b("tot", ns))
    r = e.div_(tot).unsqueeze(1)  # k 1 ...
    ks = (p.m1.shape[0], *xs)
    a11, a12, a22 = (_weighted_sum(r, v, b(n, xs), b, ks) for n, v in (("a11", p.p11), ("a12", p.p12), ("a22", p.p22)))
    rq1, rq2 = torch.mul(r, q1, out=b("rq1", ks)), torch.mul(r, q2, out=b("rq2", ks))
    g1, g2 = torch.sum(rq1, 0, out=b("g1", xs)), torch.sum(rq2, 0, out=b("g2", xs))
    tmp, tmp2 = b("tmp", xs), b("tmp2", xs)
    det = torch.mul(a11, a22, out=b("det", xs)).sub_(torch.mul(a12, a12, out=tmp))
    s1 = torch.mul(a22, g1, out=b("s1", xs)).sub_(torch.mul(a12, g2, out=tmp)).div_(det)
    s2 = torch.mul(a11, g2, out=b("s2", xs)).sub_(torch.mul(a12, g1, out=tmp)).div_(det)

    def h(a: torch.Tensor, ga: torch.Tensor, gb: torch.Tensor, rq: torch.Tensor, q: torch.Tensor, name: str) -> torch.Tensor:
        # a + ga gb - (rq q).sum(0)
        out = torch.add(a, torch.mul(ga, gb, out=tmp), out=b(name, xs))
        return out.sub_(_weighted_sum(rq, q, tmp2, b, ks))

    h11, h12, h22 = h(a11, g1, g1, rq1, q1, "h11"), h(a12, g1, g2, rq1, q2, "h12"), h(a22, g2, g2, rq2, q2, "h22")
    hdet = torch.mul(h11, h22, out=b("hdet", xs)).sub_(torch.mul(h12, h12, out=tmp))
    nd = torch.gt(h11, 0, out=b("nd", xs, torch.bool)).bitwise_and_(torch.gt(hdet, 0, out=b("nd2", xs, torch.bool))).squeeze(0)
    fn = torch.clamp_max(beta, 1.0, out=b("fn", ns))  # the Newton increment's damping
    fs = torch.clamp_min(beta, 1.0, out=b("fs", ns))  # the mean-shift increment's stretch
    c1 = torch.mul(h22, g1, out=b("c1", xs)).sub_(torch.mul(h12, g2, out=tmp)).div_(hdet).mul_(fn)
    c1 = torch.where(nd, c1, torch.mul(fs, s1, out=tmp), out=c1)
    c2 = torch.mul(h11, g2, out=b("c2", xs)).sub_(torch.mul(h12, g1, out=tmp)).div_(hdet).mul_(fn)
    c2 = torch.where(nd, c2, torch.mul(fs, s2, out=tmp), out=c2)
    y1, y2 = torch.add(x1, c1, out=b("y1", xs)), torch.add(x2, c2, out=b("y2", xs))
    lp_new, _, _ = _terms_(y1, y2, p, b)  # overwrites lp (r), q1, q2, rq scratch: no longer read
    climbs = torch.ge(torch.sum(exp_shifted_(lp_new.sub_(m)), 0, out=b("tot2", ns)), tot, out=b("climbs", ns, torch.bool))
    # the next beta: doubled after a step that climbs (damped Newton up to 1, stretch up to 1024),
    # halved after one that does not (damping down to 2^-10, stretch down to 1)
    up = torch.where(nd, fn.mul(2.0).clamp_max_(1.0), fs.mul(2.0).clamp_max_(1024.0))
    down = torch.where(nd, fn.mul(0.5).clamp_min_(2.0**-10), fs.mul(0.5).clamp_min_(1.0))
    torch.where(climbs, up, down, out=beta)
    return _Step(torch.where(climbs, c1, s1, out=c1), torch.where(climbs, c2, s2, out=c2), beta, s1, s2)


def _log_prob_(x1: torch.Tensor, x2: torch.Tensor, p, b: Workspace) -> torch.Tensor:  # type: ignore[no-untyped-def]
    """:func:`gsc_torch.modes._cols_log_prob`."""
    lp, _, _ = _terms_(x1, x2, p, b)
    m = torch.amax(lp, 0, out=b("m", tuple(lp.shape[1:])))
    e = exp_shifted_(lp.sub_(m))
    return torch.sum(e, 0, out=torch.empty_like(m)).log_().add_(m).sub_(x1.shape[0] * LOG_2PI)


def _moving_(n1: torch.Tensor, n2: torch.Tensor, m1: torch.Tensor, m2: torch.Tensor, tol: float, b: Workspace) -> torch.Tensor:
    """:func:`gsc_torch.modes._cols_moving`."""
    cs, ns = tuple(n1.shape), tuple(n1.shape[1:])
    u, v = b("abs1", cs), b("abs2", cs)
    step = torch.amax(torch.maximum(torch.abs(m1, out=u), torch.abs(m2, out=v), out=u), 0, out=b("step", ns))
    size = torch.amax(torch.maximum(torch.abs(n1, out=u), torch.abs(n2, out=v), out=u), 0, out=b("size", ns))
    return torch.gt(step, size.add_(1.0).mul_(tol), out=b("moved", ns, torch.bool))


def cols_active_set_(
    x1: torch.Tensor,
    x2: torch.Tensor,
    p,  # type: ignore[no-untyped-def]  # a gsc_torch.modes._Cols
    gather: Callable[[torch.Tensor], object],
    *,
    max_iter: int,
    tol: float,
    newton_after: int,
    run: torch.Tensor | None,
    repeat: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The active-set branch of :func:`gsc_torch.modes._cols_search` on reused buffers: the
    points reached ``(C x N)``, the log density there and the iterations of each ``(N)``.
    ``gather(idx)`` gives the parameters of the points ``idx`` (as the caller's); ``x1, x2`` are
    not modified."""
    C, N = x1.shape
    dev = x1.device
    b = Workspace(x1.dtype, dev)
    Q = N // repeat
    grid = lambda t: t.view(*t.shape[:-1], repeat, Q)  # noqa: E731  (C x N -> C x repeat x Q)
    shared = type(p)(p.lw.unsqueeze(1), *(t.unsqueeze(2) for t in p[1:])) if repeat > 1 else p

    counts = torch.zeros(N, dtype=torch.int64, device=dev)
    beta = torch.ones(N, dtype=x1.dtype, device=dev)
    active = torch.ones(N, dtype=torch.bool, device=dev)
    work = torch.arange(N, device=dev)
    whole = True
    pw = p
    if run is not None and not bool(run.all()):
        work = run.nonzero().squeeze(-1)
        w1, w2, beta, active = (t.index_select(-1, work) for t in (x1, x2, beta, active))
        pw, whole = gather(work), False
        out1, out2 = x1.clone(), x2.clone()
    else:
        w1, w2 = x1.clone(), x2.clone()
        out1, out2 = w1, w2
    all_active = True
    for it in range(1, max_iter + 1 if work.numel() else 1):
        late = it > newton_after
        n = w1.shape[1]
        if whole and repeat > 1:  # points (C x repeat x Q), the parameters broadcast over the repeats
            args = (grid(w1), grid(w2), shared, grid(beta))
        else:
            args = (w1, w2, pw, beta)
        st = ((_newton_step_ if C == 1 else _stretch_step_) if late else _step_)(*args, b)
        s1, s2, m1, m2 = (t.reshape(C, n) for t in (st.s1, st.s2, st.m1, st.m2))
        if whole:
            counts.add_(active)
        else:
            counts.index_add_(0, work, active.long())
        n1, n2 = torch.add(w1, m1, out=b("n1", (C, n))), torch.add(w2, m2, out=b("n2", (C, n)))
        moved = _moving_(n1, n2, m1, m2, tol, b)
        if late:  # the Newton or stretched increment taken
            n1, n2 = torch.add(w1, s1, out=n1), torch.add(w2, s2, out=n2)
        if all_active:
            w1.copy_(n1)
            w2.copy_(n2)
        else:
            torch.where(active, n1, w1, out=w1)
            torch.where(active, n2, w2, out=w2)
        active.bitwise_and_(moved)
        all_active = False
        n_active = int(active.sum())
        if n_active == 0:
            break
        if 2 * n_active <= active.numel():
            if not whole:
                out1.index_copy_(-1, work, w1)
                out2.index_copy_(-1, work, w2)
            keep = active.nonzero().squeeze(-1)
            work, w1, w2, beta = (t.index_select(-1, keep) for t in (work, w1, w2, beta))
            pw, whole, all_active = gather(work), False, True
            active = torch.ones(keep.numel(), dtype=torch.bool, device=dev)
    if not whole:
        out1.index_copy_(-1, work, w1)
        out2.index_copy_(-1, work, w2)
    if repeat > 1:
        log_prob = _log_prob_(grid(out1), grid(out2), shared, b).reshape(N)
    else:
        log_prob = _log_prob_(out1, out2, p, b)
    return out1, out2, log_prob, counts
