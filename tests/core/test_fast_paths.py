"""The 2 x 2 batch-last fast paths against the general paths they replace (issue 8)."""

from __future__ import annotations

import pytest
import torch

from gsc_torch import GaussianMixture, GSCArbiter, arbitration, find_modes
from gsc_torch.arbitration import _argmax0
from gsc_torch.linalg import exp_shifted
from gsc_torch.modes import _mode_search, local_origin
from gsc_torch.testing import assert_close, random_mixture


def _general(arb: GSCArbiter, human: GaussianMixture, robot: GaussianMixture, monkeypatch: pytest.MonkeyPatch):
    with monkeypatch.context() as m:
        m.setattr(GSCArbiter, "_forward_2x2", lambda self, h, r, hold: None)
        return arb(human, robot)


@pytest.mark.parametrize("argmax", ["coefficient", "mode"])
@pytest.mark.parametrize("coefficient", ["normalized", "paper"])
@pytest.mark.parametrize("blocks", [1, 2])
def test_2x2_arbiter_equals_general_path(batch_shape, dtype, argmax, coefficient, blocks, monkeypatch):
    human = random_mixture(batch_shape, K=3, D=2 * blocks, dtype=dtype, blocks=blocks, spread=0.6)
    robot = random_mixture(batch_shape, K=4, D=2 * blocks, dtype=dtype, blocks=blocks, spread=0.6)
    logits = robot.logits.clone()
    logits[..., -1] = float("-inf")  # one padded robot mode
    robot = GaussianMixture(logits, robot.loc, block_covariance=robot.block_covariance)
    monkeypatch.setattr(arbitration, "_COLS_MIN_BATCH", 0)  # the fast path for every batch size
    for k in (None, 5):
        arb = GSCArbiter(k=k, argmax=argmax, coefficient=coefficient)
        fast, slow = arb(human, robot), _general(arb, human, robot, monkeypatch)
        assert torch.equal(fast.pairs, slow.pairs) and torch.equal(fast.stop, slow.stop)
        used = fast.pairs[..., 0] >= 0
        assert torch.equal(fast.joint.logits[used], slow.joint.logits[used]) or torch.allclose(
            fast.joint.logits[used], slow.joint.logits[used], rtol=1e-5 if dtype == torch.float32 else 1e-12
        )
        assert_close(fast.joint.loc[used], slow.joint.loc[used], "kept means", scale=10)
        assert_close(fast.joint.block_covariance[used], slow.joint.block_covariance[used], "kept covariances", scale=10)
        for name in ("pruned_mass", "log_evidence", "agreement"):
            assert_close(getattr(fast, name), getattr(slow, name), name, scale=20)
        if argmax == "coefficient":
            assert_close(fast.command, slow.command, "command", scale=10)
        else:  # both searches stop when the mean-shift step is below tol (1e-5 / 1e-9), accelerated differently
            err = float((fast.command - slow.command).abs().max())
            assert err < (2e-3 if dtype == torch.float32 else 1e-6), f"mode command differs by {err:.3g}"


def test_2x2_find_modes_matches_the_general_search_and_converges_faster(dtype):
    gm = random_mixture((64,), K=4, D=2, dtype=dtype, spread=0.7)
    fast = find_modes(gm)
    origin = local_origin(gm.logits, gm.loc)
    local = GaussianMixture._raw(gm.logits, gm.loc - origin.unsqueeze(-2), gm._cov, gm._tril)
    modes, log_prob, _, counts = _mode_search(local, None, max_iter=1000, tol=None)
    tol = 1e-3 if dtype == torch.float32 else 1e-6
    assert (fast.modes - (modes + origin.unsqueeze(-2))).abs().max() < tol
    # the fast search ends at a point at least as high (Newton finishes what mean-shift approaches slowly)
    assert bool((fast.log_prob >= log_prob - (1e-5 if dtype == torch.float32 else 1e-12)).all())
    assert fast.point_iterations.double().mean() <= counts.double().mean()
    assert fast.modes.shape == (64, 4, 2) and fast.log_prob.shape == (64, 4)


def test_exp_shifted_flushes_only_negligible_terms(dtype):
    d = torch.tensor([0.0, -1.0, -30.0, -79.0, -90.0, -650.0, -800.0, float("-inf")], dtype=dtype)
    got, want = exp_shifted(d), d.exp()
    floor = 1e-34 if dtype == torch.float32 else 1e-303
    assert bool((got[d == float("-inf")] == 0).all()) and bool((got >= 0).all())
    assert bool(((got - want).abs() <= floor).all())
    assert got[0] == 1.0


def test_argmax0_is_the_first_maximum():
    x = torch.tensor([[1.0, 5.0, 2.0, float("-inf")], [3.0, 5.0, 2.0, float("-inf")], [0.0, 1.0, 2.0, float("-inf")]])
    assert torch.equal(_argmax0(x).squeeze(0), torch.tensor([1, 0, 0, 0]))
    y = torch.randn(4, 1000)
    assert torch.equal(_argmax0(y).squeeze(0), y.argmax(0))


def test_2x2_batch_last_path_exports_and_matches_eager():
    """Batches of 64+ take the batch-last path; its traced mode search (two while_loops) gives the eager result."""
    h = random_mixture((arbitration._COLS_MIN_BATCH,), K=3, D=2, dtype=torch.float64, spread=0.6)
    r = random_mixture((arbitration._COLS_MIN_BATCH,), K=3, D=2, dtype=torch.float64, spread=0.6)
    hold = torch.zeros(2, dtype=torch.float64)
    arb = GSCArbiter()
    want = arb(h, r, hold)
    with torch.no_grad():
        got = torch.export.export(arb, (h, r, hold)).module()(h, r, hold)
    assert torch.equal(got.pairs, want.pairs) and torch.equal(got.stop, want.stop)
    assert_close(got.command, want.command, "exported command", scale=10)
    assert_close(got.joint.loc, want.joint.loc, "exported joint means", scale=10)


def _tensor_path(arb: GSCArbiter, human: GaussianMixture, robot: GaussianMixture, hold, monkeypatch: pytest.MonkeyPatch):
    with monkeypatch.context() as m:
        m.setattr(GSCArbiter, "_forward_scalar", lambda self, h, r, hold, nb: None)
        return arb(human, robot, hold)


@pytest.mark.parametrize("shapes", [((), ()), ((1,), (1,)), ((), (1,)), ((1, 1), ())])
@pytest.mark.parametrize("options", [{}, {"argmax": "coefficient"}, {"coefficient": "paper"}, {"k": 3}, {"agreement_level": 0.3}])
def test_one_problem_in_python_floats_equals_the_tensor_path(shapes, options, monkeypatch):
    """A single float64 D = 2 problem runs in Python floats: the tensor path's result, shapes and dtypes."""
    torch.manual_seed(7)
    arb = GSCArbiter(**options)
    hold = torch.full((2,), 3.0, dtype=torch.float64)
    for trial in range(40):
        Kh, Kr = [(1, 1), (2, 2), (2, 3), (4, 4)][trial % 4]
        h = random_mixture(shapes[0], K=Kh, D=2, dtype=torch.float64, spread=[0.3, 1.0, 2.0][trial % 3])
        r = random_mixture(shapes[1], K=Kr, D=2, dtype=torch.float64, spread=[0.3, 1.0, 2.0][trial % 3])
        if trial % 5 == 0 and Kr > 1:  # a padded robot mode
            logits = r.logits.clone()
            logits[..., -1] = float("-inf")
            r = GaussianMixture(logits, r.loc, covariance_matrix=r.covariance_matrix)
        with torch.no_grad():
            got = arb(h, r, hold if trial % 3 == 0 else None)
            want = _tensor_path(arb, h, r, hold if trial % 3 == 0 else None, monkeypatch)
        assert torch.equal(got.pairs, want.pairs) and torch.equal(got.stop, want.stop)
        for name in ("command", "pruned_mass", "log_evidence", "agreement"):
            a, b = getattr(got, name), getattr(want, name)
            assert a.shape == b.shape and a.dtype == b.dtype, name
            assert float((a - b).abs().max()) <= (1e-7 if name == "command" else 1e-13), name
        used = want.pairs[..., 0] >= 0
        assert got.joint.loc.shape == want.joint.loc.shape and got.joint.block_covariance.shape == want.joint.block_covariance.shape
        assert torch.equal(got.joint.logits == float("-inf"), want.joint.logits == float("-inf"))
        assert_close(got.joint.logits[used], want.joint.logits[used], "kept log coefficients", scale=20)
        assert_close(got.joint.loc[used], want.joint.loc[used], "kept means", scale=20)
        assert_close(got.joint.block_covariance[used], want.joint.block_covariance[used], "kept covariances", scale=20)


def test_one_problem_with_gradients_takes_the_tensor_path():
    h = random_mixture((), K=2, D=2, dtype=torch.float64)
    loc = h.loc.clone().requires_grad_()
    h = GaussianMixture(h.logits, loc, covariance_matrix=h.covariance_matrix)
    out = GSCArbiter()(h, random_mixture((), K=2, D=2, dtype=torch.float64))
    assert out.command.requires_grad
