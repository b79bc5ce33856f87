"""gsc_torch: generalized shared control in PyTorch.

The core (this package minus :mod:`gsc_torch.models`, :mod:`gsc_torch.training` and
:mod:`gsc_torch.evaluation`) imports torch and numpy only. See :mod:`gsc_torch.mixture` for the
shape conventions (``...``, ``K``, ``T``, ``C``, ``D``) used in every docstring.
"""

from .arbitration import Arbiter, ArbitrationResult, GSCArbiter, chi2_survival
from .baselines import LinearBlendArbiter, MixtureLinearBlendArbiter, PolicyBlendArbiter, SwitchingArbiter
from .deploy import PackagedArbiter, load_package
from .errors import IncompatibleMixturesError, InvalidMixtureError, NotPSDError, NumericalWarning
from .linalg import psd_safe_cholesky
from .mixture import GaussianMixture, block_diag_blocks, flatten_trajectory, unflatten_trajectory
from .modes import ModeSearchResult, find_modes
from .product import DeltaProductTerms, delta_product, delta_product_terms

__version__ = "0.3.0"

__all__ = [
    "Arbiter",
    "ArbitrationResult",
    "DeltaProductTerms",
    "GSCArbiter",
    "GaussianMixture",
    "IncompatibleMixturesError",
    "InvalidMixtureError",
    "LinearBlendArbiter",
    "MixtureLinearBlendArbiter",
    "ModeSearchResult",
    "NotPSDError",
    "NumericalWarning",
    "PackagedArbiter",
    "PolicyBlendArbiter",
    "SwitchingArbiter",
    "block_diag_blocks",
    "chi2_survival",
    "delta_product",
    "delta_product_terms",
    "find_modes",
    "flatten_trajectory",
    "load_package",
    "psd_safe_cholesky",
    "unflatten_trajectory",
]
