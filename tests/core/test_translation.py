"""float32 far from the origin: every result is translation invariant (equivariant for points).

Inputs in float32 at a coordinate ``c`` carry an absolute rounding of ``ulp(c) / 2``, nothing
finer; results must be as good as that, whichever frame the caller works in.
"""

from __future__ import annotations

import pytest
import torch

from gsc_torch import GaussianMixture, GSCArbiter, find_modes
from gsc_torch.demo import fork_problem
from gsc_torch.testing import random_mixture

SHIFTS = [1e4, 1e5, 5.3e6]  # 10 km, 100 km, a UTM northing


def shifted(m: GaussianMixture, shift: float, dtype: torch.dtype) -> GaussianMixture:
    """``m`` translated by ``shift`` (in float64), then rounded to ``dtype``."""
    return GaussianMixture(m.logits.to(dtype), (m.loc.double() + shift).to(dtype), block_covariance=m.block_covariance.to(dtype))


def ulp(x: float) -> float:
    return float(torch.finfo(torch.float32).eps) * 2.0 ** torch.tensor(abs(x)).log2().floor().item()


@pytest.mark.parametrize("argmax", ["coefficient", "mode"])
@pytest.mark.parametrize("shift", SHIFTS)
def test_float32_far_from_origin_matches_float64_of_same_inputs(argmax, shift):
    """The issue's comparison: float32 result vs float64 result computed from the same float32 inputs."""
    h, r, _ = fork_problem(128, dtype=torch.float64)
    h32, r32 = shifted(h, shift, torch.float32), shifted(r, shift, torch.float32)
    arb = GSCArbiter(argmax=argmax)
    got = arb(h32, r32)
    want = arb(h32.to(torch.float64), r32.to(torch.float64))
    assert torch.equal(got.stop, want.stop), "same stops"
    assert torch.equal(got.pairs, want.pairs), "same pairs kept"
    tol = max(0.01, 4 * ulp(shift + 10.0))
    err = (got.command.double() - want.command).abs().max()
    assert float(err) <= tol, f"shift {shift:g}: command off by {float(err):.3g} m (tolerance {tol:.3g})"


@pytest.mark.parametrize("argmax", ["coefficient", "mode"])
def test_fig5_fork_shifted_10km_gives_the_same_command_and_stop(argmax):
    """float32, 10 km from the origin: the command relative to the shift and the stop are unchanged."""
    h, r, obstacle = fork_problem(128, dtype=torch.float32)
    hf, rf, obstacle_far = fork_problem(128, dtype=torch.float32, origin=(1e4, 1e4))
    assert torch.equal(obstacle_far, obstacle + 1e4)
    arb = GSCArbiter(argmax=argmax)
    near, far = arb(h, r), arb(hf, rf)
    assert torch.equal(far.stop, near.stop) and torch.equal(far.pairs, near.pairs)
    err = (far.command.double() - 1e4 - near.command.double()).abs().max()
    # the shifted inputs are rounded to ulp(1e4) / 2 = 0.5 mm; the command may carry no more error than that
    assert float(err) < 2e-3, f"command moved by {float(err):.3g} m"
    lp_far, lp_near = far.log_evidence, near.log_evidence
    assert torch.allclose(lp_far, lp_near, rtol=1e-3, atol=1e-2), "log evidence is translation invariant"


@pytest.mark.parametrize("shift", SHIFTS)
def test_find_modes_is_translation_equivariant_in_float32(shift):
    torch.manual_seed(1)
    gm = random_mixture((16,), K=3, D=2, spread=0.5)
    far32 = shifted(gm, shift, torch.float32)
    ref = find_modes(far32.to(torch.float64))  # the same (rounded) inputs, in float64
    far = find_modes(far32)
    err = (far.modes.double() - ref.modes).abs().max()
    assert float(err) <= max(1e-3, 4 * ulp(shift)), f"modes off by {float(err):.3g}"
    assert torch.allclose(far.log_prob.double(), ref.log_prob, atol=1e-3), "log densities at the modes"
