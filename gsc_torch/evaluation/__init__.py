"""Evaluation harness: GSC vs classical shared control on the paper's scenarios and real crowds.

Run it from a config with ``gsc-eval --config configs/<name>.yaml`` (:mod:`.cli`), or in Python::

    from gsc_torch.evaluation import Evaluation, ObstacleForkScenario
    from gsc_torch import GSCArbiter, MixtureLinearBlendArbiter
    ev = Evaluation([ObstacleForkScenario()], {"gsc": GSCArbiter(), "csc": MixtureLinearBlendArbiter()},
                    run_dir="runs/fig5")
    print(ev.run()["summary"])

Modules: :mod:`.scenarios` (episodes and rollouts), :mod:`.intent` (closed-form intent models and
checkpoint loading), :mod:`.beliefs` (what the robot may know: learned destinations), :mod:`.metrics` (per-episode
metrics, intervals), :mod:`.stats` (paired, clustered statistics), :mod:`.records`
(crash-safe resumable records), :mod:`.summary` (Table-I-style Markdown), :mod:`.plots` (PNG),
:mod:`.runner` (:class:`Evaluation`), :mod:`.cli` (``gsc-eval``).
"""

from .beliefs import LeaveOneSceneOutHumanModel, LeaveOneSceneOutRobotModel
from .intent import ConstantTurnHumanModel, DetourRobotModel, HumanCheckpoint, trajectory_covariance
from .metrics import MetricConfig, coefficient_ratio, intention_ambiguity, mean_interval, path_metrics, wilson_interval
from .records import RecordStore
from .runner import HUMAN_REFERENCE, Evaluation
from .scenarios import (
    ClosedLoopScenario,
    CrowdReplayScenario,
    DegradedTeleopScenario,
    EpisodeBatch,
    EpisodeSpec,
    ObstacleForkScenario,
    Rollout,
    RunContext,
    Scenario,
    SocialForceCrowd,
)
from .stats import cluster_bootstrap, mcnemar_exact, paired_difference
from .summary import markdown_summary, summary_json

__all__ = [
    "Evaluation",
    "HUMAN_REFERENCE",
    "Scenario",
    "ObstacleForkScenario",
    "CrowdReplayScenario",
    "DegradedTeleopScenario",
    "ClosedLoopScenario",
    "EpisodeBatch",
    "EpisodeSpec",
    "Rollout",
    "RunContext",
    "ConstantTurnHumanModel",
    "DetourRobotModel",
    "HumanCheckpoint",
    "trajectory_covariance",
    "MetricConfig",
    "path_metrics",
    "coefficient_ratio",
    "intention_ambiguity",
    "wilson_interval",
    "mean_interval",
    "RecordStore",
    "summary_json",
    "markdown_summary",
    "mcnemar_exact",
    "cluster_bootstrap",
    "paired_difference",
    "SocialForceCrowd",
    "LeaveOneSceneOutHumanModel",
    "LeaveOneSceneOutRobotModel",
]
