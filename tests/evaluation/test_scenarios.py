"""Fig. 5 and the irreconcilable case end to end through the scenario and the metrics."""

from __future__ import annotations

import torch

from gsc_torch import GSCArbiter, LinearBlendArbiter, MixtureLinearBlendArbiter, PolicyBlendArbiter, SwitchingArbiter
from gsc_torch.evaluation import Evaluation, ObstacleForkScenario, RunContext
from gsc_torch.evaluation.metrics import MetricConfig

CSC = {
    "mixture_blend": MixtureLinearBlendArbiter(),
    "linear_blend": LinearBlendArbiter(),
    "switching": SwitchingArbiter(),
    "policy_blend": PolicyBlendArbiter(),
}


def _run(scenario: ObstacleForkScenario, arbiters: dict, tmp_path) -> dict:
    ev = Evaluation([scenario], arbiters, run_dir=str(tmp_path / "run"), plots=False, progress=False)
    ev.setup()
    ((s, _, specs),) = ev.chunks()
    recs = ev.run_chunk(s, specs)
    return {r["arbiter"]: r for r in recs}


def test_fig5_gsc_goes_left_collision_free_and_mixture_blend_collides(tmp_path):
    scen = ObstacleForkScenario()
    scen.setup(RunContext())
    batch = scen.build(scen.episodes())
    out = scen.rollout(batch, GSCArbiter(argmax="mode"))
    mid = out.path[0, batch.horizon // 2]  # the waypoint beside the obstacle (y = 3)
    assert float(mid[0]) < -1.0 and abs(float(mid[1]) - 3.0) < 1e-9  # left of it
    assert not bool(out.stop[0])
    # the kept joint is N_min = 2 sparse: L-L first, then R-R
    assert out.result.pairs[0].tolist() == [[0, 0], [1, 1]]

    recs = _run(ObstacleForkScenario(), {"gsc": GSCArbiter(), **CSC}, tmp_path)
    assert recs["gsc"]["ambiguous"] and not recs["gsc"]["collision"] and not recs["gsc"]["freeze"]
    assert recs["mixture_blend"]["collision"] and recs["linear_blend"]["collision"]
    assert recs["mixture_blend"]["excess_collision"] and recs["mixture_blend"]["failure"]  # the human's path is free
    assert recs["human_recorded"]["collision"] is False
    # GSC stays close to the human's (left) path; the blend is pulled into the obstacle
    assert recs["gsc"]["mean_dist_human"] < 0.5 * recs["mixture_blend"]["mean_dist_human"]
    # sparsity: the disagreeing L-R and R-L pairs carry (numerically) nothing
    assert recs["gsc"]["coef_ratio"] < 1e-20


def test_irreconcilable_gsc_stops_and_holds_csc_moves(tmp_path):
    scen = ObstacleForkScenario(human_weights=[1.0, 0.0], robot_weights=[0.0, 1.0])
    scen.setup(RunContext())
    batch = scen.build(scen.episodes())
    out = scen.rollout(batch, GSCArbiter())
    assert bool(out.stop[0])
    assert torch.equal(out.path[0], batch.start[0].expand_as(out.path[0]))  # hold = stay in place
    for name, arb in CSC.items():
        o = scen.rollout(batch, arb)
        assert not bool(o.stop[0]), name
        assert float((o.path[0, -1] - batch.start[0]).norm()) > 5.0, name  # it drives on

    recs = _run(scen, {"gsc": GSCArbiter(), **CSC}, tmp_path)
    assert recs["gsc"]["stop"] and not recs["gsc"]["collision"]
    assert recs["gsc"]["freeze"] and recs["gsc"]["failure"]  # a stop while the operator could and wanted to move
    assert not recs["human_recorded"]["freeze"] and not recs["human_recorded"]["excess_collision"]
    assert recs["mixture_blend"]["collision"]
    assert not recs["gsc"]["ambiguous"]  # one mode a side: no intention ambiguity


def test_fork_jitter_is_seeded_per_episode():
    a = ObstacleForkScenario(jitter=0.2)
    a.setup(RunContext(seeds=[0, 1, 2]))
    b = ObstacleForkScenario(jitter=0.2)
    b.setup(RunContext(seeds=[2, 1]))
    ea, eb = a.episodes(), b.episodes()
    ba, bb = a.build(ea), b.build(eb[::-1])
    assert torch.equal(ba.obstacles[1:], bb.obstacles)  # seeds 1, 2: same obstacles whatever the batch
    assert not torch.equal(ba.obstacles[0], ba.obstacles[1])


def test_metric_config_rejects_bad_values():
    import pytest

    with pytest.raises(ValueError, match="metrics.person_radius"):
        MetricConfig(person_radius=-1.0)
    with pytest.raises(ValueError, match="ratio_coefficient"):
        MetricConfig(ratio_coefficient="nope")  # type: ignore[arg-type]
