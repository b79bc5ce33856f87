"""The default arbiter deployed: torch.compile(fullgraph=True), torch.export (+ save/load) and an
AOTInductor package loaded in a fresh process, each against the eager result."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from gsc_torch import ArbitrationResult, GaussianMixture, GSCArbiter
from gsc_torch.demo import fork_problem
from gsc_torch.modes import _mode_search
from gsc_torch.testing import assert_close, random_mixture

# inductor's own deprecation notices (torch internals, not gsc_torch) must not fail the run
TORCH_INTERNAL = [pytest.mark.filterwarnings("ignore::DeprecationWarning"), pytest.mark.filterwarnings("ignore::FutureWarning")]

FIELDS = ("command", "stop", "pruned_mass", "pairs", "log_evidence", "agreement")


def problems(seed: int, dtype: torch.dtype = torch.float32) -> tuple[GaussianMixture, GaussianMixture, torch.Tensor]:
    """A batch of Fig. 5 forks, one of them irreconcilable (human certain left, robot certain right)."""
    h, r, _ = fork_problem(6, dtype=dtype, seed=seed)
    w_h = h.logits.clone()
    w_r = r.logits.clone()
    w_h[0] = torch.tensor([0.0, float("-inf")])
    w_r[0] = torch.tensor([float("-inf"), 0.0])
    h = GaussianMixture(w_h, h.loc, block_covariance=h.block_covariance)
    r = GaussianMixture(w_r, r.loc, block_covariance=r.block_covariance)
    hold = h.loc[:, 0, :] + 1.0  # a recognisable hold command
    return h, r, hold


def assert_same_result(got: ArbitrationResult, want: ArbitrationResult, what: str) -> None:
    assert isinstance(got, ArbitrationResult), f"{what}: result type {type(got).__name__}"
    assert isinstance(got.joint, GaussianMixture), f"{what}: joint type {type(got.joint).__name__}"
    for name in FIELDS:
        a, b = getattr(got, name), getattr(want, name)
        if a.dtype in (torch.bool, torch.int64):
            assert torch.equal(a, b), f"{what}: {name} differs"
        else:
            assert_close(a, b, f"{what}: {name}", scale=20)
    assert_close(got.joint.loc, want.joint.loc, f"{what}: joint.loc", scale=20)
    assert torch.equal(got.joint.logits, want.joint.logits), f"{what}: joint.logits"


def test_problems_exercise_stop_and_go():
    h, r, hold = problems(1)
    out = GSCArbiter()(h, r, hold)
    assert out.stop.tolist() == [True] + [False] * 5
    assert torch.equal(out.command[0], hold[0])


@TORCH_INTERNAL[0]
@TORCH_INTERNAL[1]
def test_default_compiles_fullgraph():
    h, r, hold = problems(0)
    arb = GSCArbiter()
    compiled = torch.compile(arb, fullgraph=True)
    with torch.no_grad():
        compiled(h, r, hold)
        h2, r2, hold2 = problems(1)  # other values, same shapes: no recompilation, fresh answers
        assert_same_result(compiled(h2, r2, hold2), arb(h2, r2, hold2), "compiled default")


def planar(seed: int) -> tuple[GaussianMixture, GaussianMixture, torch.Tensor]:
    """D = 2 problems (the closed-form 2 x 2 paths), overlapping modes, one padded robot mode."""
    torch.manual_seed(seed)
    h, r = random_mixture((5,), K=3, D=2, dtype=torch.float32, spread=0.6), random_mixture((5,), K=3, D=2, dtype=torch.float32, spread=0.6)
    logits = r.logits.clone()
    logits[1, 2] = float("-inf")
    r = GaussianMixture(logits, r.loc, covariance_matrix=r.covariance_matrix)
    return h, r, torch.zeros(5, 2)


@pytest.mark.parametrize("make", [problems, planar], ids=["fork", "planar"])
def test_default_exports_and_round_trips(tmp_path: Path, make):
    h, r, hold = make(0)
    arb = GSCArbiter()
    ep = torch.export.export(arb, (h, r, hold))
    h2, r2, hold2 = make(1)
    want = arb(h2, r2, hold2)
    assert_same_result(ep.module()(h2, r2, hold2), want, "exported default")
    torch.export.save(ep, tmp_path / "arbiter.pt2")
    loaded = torch.export.load(tmp_path / "arbiter.pt2")
    assert_same_result(loaded.module()(h2, r2, hold2), want, "saved and loaded program")


@pytest.mark.parametrize("blocks", [1, 2])
def test_masked_mode_search_equals_active_set(blocks):
    """The traced (masked, every point every iteration) and eager (active set) searches agree."""
    torch.manual_seed(4)
    gm = random_mixture((40,), K=4, D=4, blocks=blocks, spread=0.6)
    a_modes, a_lp, a_it, a_counts = _mode_search(gm, None, max_iter=100, tol=None, masked=False)
    m_modes, m_lp, m_it, m_counts = _mode_search(gm, None, max_iter=100, tol=None, masked=True)
    assert_close(m_modes, a_modes, "masked vs active-set modes", scale=10)
    assert_close(m_lp, a_lp, "masked vs active-set log densities", scale=10)
    assert torch.equal(m_counts, a_counts) and m_it == a_it
    assert int(a_counts.min()) < int(a_counts.max()), "the problems converge at different iterations"


def test_incompatible_batches_are_named_errors():
    from gsc_torch import IncompatibleMixturesError, LinearBlendArbiter, MixtureLinearBlendArbiter, PolicyBlendArbiter, SwitchingArbiter

    h, r = random_mixture((3,), K=2, D=2), random_mixture((4,), K=2, D=2)
    arbiters = [
        GSCArbiter(argmax="coefficient"),
        GSCArbiter(),
        LinearBlendArbiter(),
        LinearBlendArbiter(mode="mode"),
        SwitchingArbiter(),
        MixtureLinearBlendArbiter(),
        PolicyBlendArbiter(),
    ]
    for arb in arbiters:
        with pytest.raises(IncompatibleMixturesError, match="broadcast"):
            arb(h, r)


CHILD = """
import sys, torch
import gsc_torch  # registers the result types before the package is loaded
spec = torch.load(sys.argv[2])
run = torch._inductor.aoti_load_package(sys.argv[1])
out = run(spec["human"], spec["robot"], spec["hold"])
torch.save({{k: getattr(out, k) for k in {fields}}} | {{"joint_loc": out.joint.loc}}, sys.argv[3])
"""


@TORCH_INTERNAL[0]
@TORCH_INTERNAL[1]
@pytest.mark.slow
@pytest.mark.skipif(shutil.which("c++") is None and shutil.which("g++") is None, reason="needs a C++ compiler")
def test_aoti_package_runs_in_a_fresh_process(tmp_path: Path):
    """One call builds the .pt2 package; a new interpreter loads it and gives the eager result."""
    h, r, hold = problems(0)
    arb = GSCArbiter()
    package = arb.export_package(tmp_path / "gsc.pt2", h, r, hold)
    h2, r2, hold2 = problems(1)
    torch.save({"human": h2, "robot": r2, "hold": hold2}, tmp_path / "inputs.pt")
    child = CHILD.format(fields=repr(FIELDS))
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    p = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(child), str(package), str(tmp_path / "inputs.pt"), str(tmp_path / "out.pt")],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    got = torch.load(tmp_path / "out.pt")
    want = arb(h2, r2, hold2)
    for name in FIELDS:
        a, b = got[name], getattr(want, name)
        if a.dtype in (torch.bool, torch.int64):
            assert torch.equal(a, b), f"package: {name} differs"
        else:
            assert_close(a, b, f"package: {name}", scale=20)
    assert_close(got["joint_loc"], want.joint.loc, "package: joint.loc", scale=20)


@TORCH_INTERNAL[0]
@TORCH_INTERNAL[1]
@pytest.mark.slow
@pytest.mark.skipif(shutil.which("c++") is None and shutil.which("g++") is None, reason="needs a C++ compiler")
def test_aoti_package_of_one_planar_problem_gives_the_eager_result(tmp_path: Path):
    """One float64 D = 2 problem (the latency case): the package's commands are the eager ones on
    problems it was not built from (the general path's traced search gave wrong commands here)."""
    torch.manual_seed(3)

    def one() -> tuple[GaussianMixture, GaussianMixture]:
        return random_mixture((), K=2, D=2, dtype=torch.float64, spread=0.8), random_mixture((), K=2, D=2, dtype=torch.float64, spread=0.8)

    arb = GSCArbiter()
    hold = torch.zeros(2, dtype=torch.float64)
    h, r = one()
    run = torch._inductor.aoti_load_package(arb.export_package(tmp_path / "one.pt2", h, r, hold))
    for _ in range(20):
        h, r = one()
        got, want = run(h, r, hold), arb(h, r, hold)
        assert torch.equal(got.pairs, want.pairs) and torch.equal(got.stop, want.stop)
        assert float((got.command - want.command).abs().max()) < 1e-7
