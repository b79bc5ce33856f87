"""Evaluation scenarios: where the episodes, the beliefs and the shared paths come from.

A scenario enumerates its episodes (:meth:`Scenario.episodes`, deterministic order, one
:class:`EpisodeSpec` each), builds a batch of them at once (:meth:`Scenario.build` ->
:class:`EpisodeBatch`: the human and robot beliefs, the human's path, the people and obstacles)
and turns an arbiter into a shared path for the whole batch (:meth:`Scenario.rollout`).

* :class:`ObstacleForkScenario` (:mod:`.fork`) — the paper's Fig. 5 (bimodal human and robot
  around a static obstacle) and, with one mode a side, the irreconcilable case of Sec. V.
* :class:`CrowdReplayScenario` (:mod:`.crowd`) — Sec. VI on real recordings: a recorded
  pedestrian is the operator, the others are the crowd; beliefs see no position recorded after
  ``t0`` (the information rule, see :mod:`.crowd`).
* :class:`DegradedTeleopScenario` (:mod:`.crowd`) — crowd replay with operator measurements
  dropped or delayed.
* :class:`ClosedLoopScenario` (:mod:`.closed_loop`) — the platform executes the shared command
  and replans each step; a simulated operator steers towards their own route; the crowd replays
  or reacts (social force).

Shapes: ``B`` episodes, ``T`` waypoints (``horizon``), ``M`` people, ``N`` obstacles,
``D = 2T`` channel-major (see :mod:`gsc_torch.mixture`). Paths include the start:
``(B x (T+1) x 2)`` at times ``t0 + k dt``.
"""

from .base import EpisodeBatch, EpisodeSpec, Rollout, RunContext, Scenario, cat_mixtures, episode_seed, retime
from .closed_loop import ClosedLoopScenario, SocialForceCrowd
from .crowd import ORACLE_GOALS, ROBOT_GOALS, CrowdReplayScenario, DegradedTeleopScenario
from .fork import ObstacleForkScenario

__all__ = [
    "EpisodeSpec",
    "EpisodeBatch",
    "Rollout",
    "RunContext",
    "Scenario",
    "ObstacleForkScenario",
    "CrowdReplayScenario",
    "DegradedTeleopScenario",
    "ClosedLoopScenario",
    "SocialForceCrowd",
    "ROBOT_GOALS",
    "ORACLE_GOALS",
    "episode_seed",
    "retime",
    "cat_mixtures",
]
