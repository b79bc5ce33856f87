"""The reactive crowd (socialforce): deterministic, and people visibly avoid the platform."""

from __future__ import annotations

import pytest
import torch

from gsc_torch import GSCArbiter, MixtureLinearBlendArbiter
from gsc_torch.evaluation import ClosedLoopScenario, ConstantTurnHumanModel, Evaluation, RunContext, SocialForceCrowd
from gsc_torch.models import HomotopyPlanner, RobotIntentModel

from .plaza import write_plaza

D64 = torch.float64


@pytest.fixture(autouse=True)
def _one_thread():
    """The simulator runs many tiny ops: one thread avoids OpenMP contention on a shared machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _walk(platform_at: list[float], steps: int = 12) -> torch.Tensor:
    """One pedestrian walking +x at 1.2 m/s from (0, 0) to (10, 0); the platform parked at ``platform_at``."""
    people = torch.tensor([[[[-0.48, 0.0]], [[0.0, 0.0]]]], dtype=D64)  # (B=1, 2 times, M=1, 2)
    dest = torch.tensor([[[10.0, 0.0]]], dtype=D64)
    p = torch.tensor([platform_at], dtype=D64)
    crowd = SocialForceCrowd(people, dest, p, torch.zeros(1, 2, dtype=D64), dt=0.4)
    track = [crowd.positions()[0, 0]]
    for _ in range(steps):
        crowd.step(p, torch.zeros(1, dtype=D64))  # the operator wants to stay
        crowd.place_platform(p, torch.zeros(1, 2, dtype=D64))
        track.append(crowd.positions()[0, 0])
    return torch.stack(track)


def test_people_deviate_around_a_platform_in_their_way():
    free = _walk([500.0, 500.0])
    blocked = _walk([4.0, 0.05])
    assert float(free[:, 1].abs().max()) < 1e-6  # alone, straight to the destination
    assert float(free[-1, 0]) > 5.0
    # with the platform on the line they swerve around it (to the side it leaves free) and pass
    assert float(blocked[:, 1].min()) < -0.5
    assert float(blocked[-1, 0]) > 4.5
    # without reacting they would have walked through its centre (0.05 m off their line)
    assert float((blocked - torch.tensor([4.0, 0.05], dtype=D64)).norm(dim=-1).min()) > 0.15


def test_social_force_closed_loop_is_deterministic_and_scored(tmp_path):
    root = write_plaza(tmp_path / "plaza", walkers=60)
    robot = RobotIntentModel(HomotopyPlanner(horizon=12, dt=0.4, max_speed=1.8, num_candidates=8, iterations=10), noise=0.0025)

    def make() -> ClosedLoopScenario:
        return ClosedLoopScenario(
            ["zara1"], ConstantTurnHumanModel(), robot, steps=6, stride=8, max_episodes_per_scene=4, crowd="social_force"
        )

    a, b = make(), make()
    a.setup(RunContext(data_root=str(root)))
    b.setup(RunContext(data_root=str(root)))
    ba, bb = a.build(a.episodes()), b.build(b.episodes())
    ra, rb = a.rollout(ba, GSCArbiter()), b.rollout(bb, GSCArbiter())
    assert torch.equal(ra.path, rb.path) and torch.equal(torch.nan_to_num(ra.people), torch.nan_to_num(rb.people))
    assert ra.people.shape[:2] == (4, 7) and ra.path.shape == (4, 7, 2)
    # the reference rollout is the operator driving alone in the same simulated crowd
    ref = a.reference_rollout(ba)
    assert ref.people is not None and not torch.equal(ref.path, ra.path)

    ev = Evaluation(
        [make()],
        {"gsc": GSCArbiter(), "csc": MixtureLinearBlendArbiter()},
        run_dir=str(tmp_path / "run"),
        data_root=str(root),
        plots=False,
        progress=False,
    )
    out = ev.run()
    recs = out["records"]
    assert {r["crowd"] for r in recs} == {"social_force"}
    human = [r for r in recs if r["arbiter"] == "human_recorded"]
    assert all(not r["excess_collision"] for r in human)
    assert "social_force crowd" in out["summary"]


def test_closed_loop_rejects_bad_crowd_settings():
    with pytest.raises(ValueError, match="crowd"):
        ClosedLoopScenario(["zara1"], ConstantTurnHumanModel(), RobotIntentModel(), crowd="magic")
    with pytest.raises(ValueError, match="social_force"):
        ClosedLoopScenario(["zara1"], ConstantTurnHumanModel(), RobotIntentModel(), crowd="social_force", social_force={"bogus": 1.0})
