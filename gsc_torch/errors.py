"""Errors and warnings raised by gsc_torch.

Every error names the offending argument and, where it is known, the first batch element at fault,
so a failure inside a large batched pipeline can be traced back to the problem that caused it.
"""

from __future__ import annotations

__all__ = ["InvalidMixtureError", "NotPSDError", "NumericalWarning", "IncompatibleMixturesError"]


class InvalidMixtureError(ValueError):
    """A mixture argument has the wrong shape, dtype or values (NaN, +inf, all-zero weights, K = 0)."""


class IncompatibleMixturesError(ValueError):
    """Two mixtures cannot be combined (different event size, dtype, device or batch shape)."""


class NotPSDError(ValueError):
    """A covariance matrix is not symmetric positive definite, even after adding jitter."""


class NumericalWarning(RuntimeWarning):
    """A numerical safeguard was applied (for example jitter added to a near-singular covariance)."""
