"""The human intent model: GP mixture (:mod:`.model`), its fitting (:mod:`.fitting`), the online tracker (:mod:`.tracker`)."""

from .fitting import (
    KMEANS_WEIGHTINGS,
    TrainingStatistics,
    base_nll,
    fit_base_noise,
    fit_human_model,
    fit_standing_regime,
    init_modes,
    mixture_nll,
    precompute,
)
from .model import NUM_FEATURES, BasePrediction, HumanFrame, HumanIntentModel
from .tracker import HumanIntentTracker

__all__ = [
    "KMEANS_WEIGHTINGS",
    "BasePrediction",
    "HumanFrame",
    "HumanIntentModel",
    "HumanIntentTracker",
    "NUM_FEATURES",
    "TrainingStatistics",
    "base_nll",
    "fit_base_noise",
    "fit_human_model",
    "fit_standing_regime",
    "init_modes",
    "mixture_nll",
    "precompute",
]
