"""The eager 2 x 2 mode search on reused buffers (``gsc_torch._inplace``) against the functional
iteration it mirrors: the same values bit for bit, and the caller's tensors left untouched."""

from __future__ import annotations

import pytest
import torch

from gsc_torch import GaussianMixture, GSCArbiter, find_modes, modes
from gsc_torch.linalg import exp_shifted, exp_shifted_
from gsc_torch.testing import random_mixture


def _both(fn, monkeypatch):  # type: ignore[no-untyped-def]
    """``fn()`` on the functional iteration, then on the buffers (each path checked to be taken)."""
    from gsc_torch import _inplace

    calls: list[int] = []
    real = _inplace.cols_active_set_
    monkeypatch.setattr(modes, "cols_active_set_", lambda *a, **k: calls.append(1) or real(*a, **k))
    out = {}
    for flag in (False, True):
        monkeypatch.setattr(modes, "_REUSE_BUFFERS", flag)
        calls.clear()
        out[flag] = fn()
        assert bool(calls) == flag, f"the buffered path {'was not' if flag else 'was'} taken"
    return out[False], out[True]


def _equal(a, b, what: str) -> None:  # type: ignore[no-untyped-def]
    for name in a._fields:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, torch.Tensor):
            assert torch.equal(x, y), f"{what}: {name} differs (max {float((x.double() - y.double()).abs().nan_to_num().max()):.3e})"
        elif isinstance(x, GaussianMixture):
            assert torch.equal(x.loc, y.loc) and torch.equal(x.logits, y.logits), f"{what}: {name} differs"
        else:
            assert x == y, f"{what}: {name} differs ({x} != {y})"


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("blocks", [1, 3])
@pytest.mark.parametrize("B", [40, 3000])  # below and above the compaction's first gather
def test_find_modes_equals_the_functional_iteration(dtype, blocks, B, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    torch.manual_seed(B + blocks)
    # close components: many points take the late (Newton or stretched) steps
    m = random_mixture((B,), K=5, D=2 * blocks, dtype=dtype, blocks=blocks, spread=1.2)
    starts = m.loc + 0.3 * torch.randn_like(m.loc)
    a, b = _both(lambda: find_modes(m, starts), monkeypatch)
    _equal(a, b, f"find_modes {dtype} blocks={blocks} B={B}")
    assert int(a.point_iterations.max()) > modes._NEWTON_AFTER  # the late steps were exercised


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("blocks", [1, 2])
def test_default_arbiter_equals_the_functional_iteration(dtype, blocks, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    torch.manual_seed(7 + blocks)
    B = 2500
    h = random_mixture((B,), K=4, D=2 * blocks, dtype=dtype, blocks=blocks, spread=1.5)
    r = random_mixture((B,), K=3, D=2 * blocks, dtype=dtype, blocks=blocks, spread=1.5, scale=0.5)
    # padded components (weight 0) on both sides, and some problems that stop (far apart)
    hl, rl = h.logits.clone(), r.logits.clone()
    hl[::3, -1] = float("-inf")
    rl[1::4, 0] = float("-inf")
    rloc = r.loc.clone()
    rloc[::7] += 40.0
    h = GaussianMixture(hl, h.loc, block_covariance=h.block_covariance)
    r = GaussianMixture(rl, rloc, block_covariance=r.block_covariance)
    a, b = _both(lambda: GSCArbiter()(h, r), monkeypatch)
    assert bool(a.stop.any()) and not bool(a.stop.all())
    _equal(a, b, f"GSCArbiter() {dtype} blocks={blocks}")


@pytest.mark.parametrize("searched", [None, 0.6])
def test_the_callers_points_are_not_modified(searched, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    # the search itself (find_modes would hand it a translated copy): the points it is given stay as
    # they are, whether every point is searched or only some (``run``)
    monkeypatch.setattr(modes, "_REUSE_BUFFERS", True)
    torch.manual_seed(11)
    m = random_mixture((500,), K=4, D=2, dtype=torch.float32, spread=1.2)
    c = m.block_covariance.flatten(-2)  # 500 4 1 4
    cols = lambda t: t.permute(1, 2, 0).contiguous()  # noqa: E731  (K C P)
    p = modes._cols_params(
        m.log_weights.t().contiguous(), cols(m.loc[..., 0:1]), cols(m.loc[..., 1:2]), cols(c[..., 0]), cols(c[..., 1]), cols(c[..., 3])
    )
    x1, x2 = (m.loc[..., i].t().reshape(1, -1).contiguous() + 0.2 for i in (0, 1))  # 4 starts per problem
    keep1, keep2 = x1.clone(), x2.clone()
    run = None if searched is None else torch.rand(x1.shape[1]) < searched
    out1, _, _, counts = modes._cols_search(x1, x2, p, max_iter=100, tol=1e-5, run=run, repeat=4)
    assert int(counts.max()) > 1 and not torch.equal(out1, keep1)  # the search moved its points
    assert torch.equal(x1, keep1) and torch.equal(x2, keep2)


def test_gradients_take_the_functional_iteration(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    calls = []
    from gsc_torch import _inplace

    real = _inplace.cols_active_set_
    monkeypatch.setattr(modes, "cols_active_set_", lambda *a, **k: calls.append(1) or real(*a, **k))
    m = random_mixture((300,), K=3, D=2, dtype=torch.float64)
    loc = m.loc.clone().requires_grad_(True)
    out = find_modes(GaussianMixture(m.logits, loc, covariance_matrix=m.covariance_matrix))
    out.modes.sum().backward()
    assert not calls and loc.grad is not None and torch.isfinite(loc.grad).all()
    with torch.no_grad():
        find_modes(GaussianMixture(m.logits, loc, covariance_matrix=m.covariance_matrix))
    assert calls  # without autograd the buffers are used


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_exp_shifted_in_place_equals_exp_shifted(dtype) -> None:  # type: ignore[no-untyped-def]
    d = -torch.rand(10_000, dtype=dtype) * 900.0
    d[::17] = float("-inf")
    assert torch.equal(exp_shifted_(d.clone()), exp_shifted(d))


def test_inference_mode_inside_and_outside(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    torch.manual_seed(3)
    h = random_mixture((600,), K=3, D=2, dtype=torch.float32, spread=1.5)
    r = random_mixture((600,), K=4, D=2, dtype=torch.float32, spread=1.5)
    monkeypatch.setattr(modes, "_REUSE_BUFFERS", False)
    ref = GSCArbiter()(h, r).command
    monkeypatch.setattr(modes, "_REUSE_BUFFERS", True)
    with torch.inference_mode():
        hi = GaussianMixture(h.logits.clone(), h.loc.clone(), covariance_matrix=h.covariance_matrix.clone())
        ri = GaussianMixture(r.logits.clone(), r.loc.clone(), covariance_matrix=r.covariance_matrix.clone())
        inside = GSCArbiter()(hi, ri).command
    outside = GSCArbiter()(hi, ri).command  # inference tensors used outside the mode
    assert torch.equal(inside, ref) and torch.equal(outside, ref)


def test_workspace_hands_out_the_same_memory() -> None:
    from gsc_torch.buffers import Workspace

    ws = Workspace(torch.float32)
    a = ws("a", (4, 5))
    assert a.shape == (4, 5) and a.dtype == torch.float32 and a.is_contiguous()
    assert ws("a", (4, 5)).data_ptr() == a.data_ptr()  # the same buffer on every call
    assert ws("a", (3, 2)).data_ptr() == a.data_ptr()  # a smaller shape reuses the storage
    assert ws("b", (4, 5)).data_ptr() != a.data_ptr()  # names are separate
    assert ws("a", (4, 5), torch.bool).dtype == torch.bool  # so are dtypes
    big = ws("a", (10, 10))
    assert big.numel() == 100 and ws("a", (10, 10)).data_ptr() == big.data_ptr()
