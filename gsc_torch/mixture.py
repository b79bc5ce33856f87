"""Gaussian mixtures over whole future trajectories: the type every layer of gsc_torch exchanges.

Shapes (used in every docstring of the package):

* ``...``  batch (any number of dimensions, broadcast between arguments);
* ``K``    mixture components (modes, "intentions" in the paper);
* ``T``    future horizon, in waypoints;
* ``C``    independent channels of a trajectory (``C = 2`` for x and y);
* ``D``    event size, ``D = C * T`` for a trajectory, any ``D >= 1`` otherwise.

A trajectory ``(... x T x C)`` is flattened *channel-major* into ``(... x D)``: first the T
x-coordinates, then the T y-coordinates (:func:`flatten_trajectory`). With independent channels the
covariance is then block diagonal, stored as ``(... x K x C x T x T)`` blocks
(``block_covariance``); the arithmetic of the whole package works block by block, so a
trajectory mixture never pays for the dense ``2T x 2T`` matrix.

Mixtures with different numbers of components in one batch are padded with ``-inf`` logits: a
padded component's mean and covariance are ignored (replaced by zeros and the identity), and every
operation downstream gives it zero weight.
"""

from __future__ import annotations

from typing import Any, Iterable, Sequence

import torch
import torch.utils._pytree as pytree
from torch.distributions import Categorical, MixtureSameFamily, MultivariateNormal

from ._validation import check_finite, check_float, check_same_dtype_device, describe, first_index
from .errors import InvalidMixtureError, NotPSDError
from .linalg import LOG_2PI, block_half_log_det, block_mahalanobis, log_softmax, psd_safe_cholesky

__all__ = ["GaussianMixture", "flatten_trajectory", "unflatten_trajectory", "block_diag_blocks"]


def flatten_trajectory(trajectory: torch.Tensor) -> torch.Tensor:
    """``(... x T x C) -> (... x C*T)``, channel-major (all x first, then all y)."""
    return trajectory.transpose(-1, -2).reshape(*trajectory.shape[:-2], -1)


def unflatten_trajectory(flat: torch.Tensor, num_channels: int = 2) -> torch.Tensor:
    """``(... x C*T) -> (... x T x C)``, the inverse of :func:`flatten_trajectory`."""
    D = flat.shape[-1]
    if D % num_channels:
        raise InvalidMixtureError(f"event size {D} is not divisible by num_channels={num_channels}")
    return flat.reshape(*flat.shape[:-1], num_channels, D // num_channels).transpose(-1, -2)


def block_diag_blocks(blocks: torch.Tensor) -> torch.Tensor:
    """``(... x C x n x n) -> (... x C*n x C*n)``: the dense block-diagonal matrix."""
    C, n = blocks.shape[-3], blocks.shape[-1]
    if C == 1:
        return blocks[..., 0, :, :]
    zeros = blocks.new_zeros(blocks.shape[:-3] + (n, n))
    rows = [torch.cat([blocks[..., c, :, :] if c == r else zeros for c in range(C)], dim=-1) for r in range(C)]
    return torch.cat(rows, dim=-2)


class GaussianMixture:
    r"""A batch of Gaussian mixtures :math:`\sum_k w_k \mathcal{N}(x \mid \mu_k, \Sigma_k)`.

    Args:
        logits: ``(... x K)`` unnormalised log weights; ``-inf`` marks a padded / impossible
            component. Kept as given (:attr:`logits`); :attr:`log_weights` is normalised.
        loc: ``(... x K x D)`` component means.
        covariance_matrix: ``(... x K x D x D)`` dense covariances, or
        scale_tril: ``(... x K x D x D)`` lower Cholesky factors, or
        block_covariance: ``(... x K x C x n x n)`` covariances of ``C`` independent blocks of
            size ``n`` (``D = C n``, channel-major), or
        block_scale_tril: ``(... x K x C x n x n)`` their lower Cholesky factors.
        validate_args: check shapes, dtypes, finiteness, weights and positive definiteness, and
            raise a named error (argument and batch element) on failure. Disable only for inputs
            that are already known to be valid (the package does so internally).

    Example:
        >>> import torch
        >>> from gsc_torch import GaussianMixture
        >>> gm = GaussianMixture(torch.tensor([0.8, 0.2]).log(),
        ...                      torch.tensor([[-1.0, 1.0], [1.0, 1.0]]),
        ...                      covariance_matrix=0.1 * torch.eye(2).expand(2, 2, 2))
        >>> gm.batch_shape, gm.num_components, gm.event_size
        (torch.Size([]), 2, 2)
        >>> gm.log_prob(torch.zeros(2)).shape
        torch.Size([])
    """

    def __init__(
        self,
        logits: torch.Tensor,
        loc: torch.Tensor,
        covariance_matrix: torch.Tensor | None = None,
        scale_tril: torch.Tensor | None = None,
        *,
        block_covariance: torch.Tensor | None = None,
        block_scale_tril: torch.Tensor | None = None,
        validate_args: bool = True,
    ) -> None:
        given = [
            (n, v)
            for n, v in (
                ("covariance_matrix", covariance_matrix),
                ("scale_tril", scale_tril),
                ("block_covariance", block_covariance),
                ("block_scale_tril", block_scale_tril),
            )
            if v is not None
        ]
        if len(given) != 1:
            raise InvalidMixtureError(
                "give exactly one of covariance_matrix, scale_tril, block_covariance, block_scale_tril "
                f"(got {[n for n, _ in given] or 'none'})"
            )
        cov_name, cov = given[0]
        is_tril = cov_name.endswith("scale_tril")
        if validate_args:
            for n, v in (("logits", logits), ("loc", loc), (cov_name, cov)):
                check_float(n, v)
            check_same_dtype_device(["loc", "logits", cov_name], [loc, logits, cov])
        if cov_name in ("covariance_matrix", "scale_tril"):
            if validate_args and (cov.dim() < 3 or cov.shape[-1] != cov.shape[-2]):
                raise InvalidMixtureError(f"{cov_name} must have shape (... x K x D x D), got {tuple(cov.shape)}")
            cov = cov.unsqueeze(-3)
        elif validate_args and (cov.dim() < 4 or cov.shape[-1] != cov.shape[-2]):
            raise InvalidMixtureError(f"{cov_name} must have shape (... x K x C x n x n), got {tuple(cov.shape)}")
        if validate_args:
            self._check_shapes(logits, loc, cov, cov_name)
        batch_shape = logits.shape[:-1]
        if not batch_shape == loc.shape[:-2] == cov.shape[:-4]:  # else nothing to broadcast
            batch_shape = torch.broadcast_shapes(logits.shape[:-1], loc.shape[:-2], cov.shape[:-4])
            logits = logits.expand(batch_shape + logits.shape[-1:])
            loc = loc.expand(batch_shape + loc.shape[-2:])
            cov = cov.expand(batch_shape + cov.shape[-4:])
        nb = len(batch_shape)
        if validate_args:
            if bool(torch.isnan(logits).any()) or bool(torch.isposinf(logits).any()):
                bad = torch.isnan(logits) | torch.isposinf(logits)
                raise InvalidMixtureError(f"logits contain NaN or +inf at {describe(first_index(bad, nb))}")
            padded = torch.isneginf(logits)
            if bool(padded.all(-1).any()):
                raise InvalidMixtureError(
                    f"all mixture weights are zero (every logit is -inf) at {describe(first_index(padded.all(-1), nb))}"
                )
            if bool(padded.any()):
                loc, cov = self._fill_padding(padded, loc, cov)
            check_finite("loc", loc, nb)
            check_finite(cov_name, cov, nb)
            if is_tril:
                diag = cov.diagonal(dim1=-2, dim2=-1)
                if bool((diag <= 0).any()):
                    raise NotPSDError(
                        f"{cov_name} must have a positive diagonal; not so at {describe(first_index((diag <= 0).any(-1).any(-1), nb))}"
                    )
                cov = cov.tril()
            else:
                asym = (cov - cov.transpose(-1, -2)).abs().amax((-1, -2, -3))
                scale = cov.abs().amax((-1, -2, -3)).clamp_min(torch.finfo(cov.dtype).tiny)
                tol = 1e-5 if cov.dtype == torch.float64 else 1e-4
                bad = asym > tol * scale
                if bool(bad.any()):
                    raise NotPSDError(f"{cov_name} is not symmetric at {describe(first_index(bad, nb))}")
        else:  # the same placeholders, without a data-dependent branch: results never depend on the flag
            loc, cov = self._fill_padding(torch.isneginf(logits), loc, cov)
        self._logits = logits
        self._loc = loc
        self._batch_ndim = nb
        if is_tril:
            self._tril: torch.Tensor | None = cov
            self._cov: torch.Tensor | None = None
        else:
            self._cov = cov
            self._tril = psd_safe_cholesky(cov, name=cov_name, batch_ndim=nb) if validate_args else None

    @staticmethod
    def _fill_padding(padded: torch.Tensor, loc: torch.Tensor, cov: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Padded components (``-inf`` logits) get mean 0 and identity blocks, whatever they held."""
        eye = torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
        return loc.masked_fill(padded[..., None], 0.0), torch.where(padded[..., None, None, None], eye, cov)

    @staticmethod
    def _check_shapes(logits: torch.Tensor, loc: torch.Tensor, cov: torch.Tensor, cov_name: str) -> None:
        if logits.dim() < 1 or logits.shape[-1] == 0:
            raise InvalidMixtureError(f"logits must have shape (... x K) with K >= 1, got {tuple(logits.shape)}")
        if loc.dim() < 2 or loc.shape[-1] == 0:
            raise InvalidMixtureError(f"loc must have shape (... x K x D) with D >= 1, got {tuple(loc.shape)}")
        K, D = logits.shape[-1], loc.shape[-1]
        if loc.shape[-2] != K:
            raise InvalidMixtureError(f"loc has {loc.shape[-2]} components but logits has K={K}")
        if cov.shape[-4] != K:
            raise InvalidMixtureError(f"{cov_name} has {cov.shape[-4]} components but logits has K={K}")
        if cov.shape[-3] * cov.shape[-1] != D:
            raise InvalidMixtureError(f"{cov_name} blocks {tuple(cov.shape[-3:])} do not cover event size D={D} of loc")
        try:
            torch.broadcast_shapes(logits.shape[:-1], loc.shape[:-2], cov.shape[:-4])
        except RuntimeError:
            raise InvalidMixtureError(
                f"batch shapes do not broadcast: logits {tuple(logits.shape[:-1])}, loc {tuple(loc.shape[:-2])}, "
                f"{cov_name} {tuple(cov.shape[:-4])}"
            ) from None

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_weights(cls, weights: torch.Tensor, loc: torch.Tensor, **covariance: Any) -> "GaussianMixture":
        """Build from non-negative weights ``(... x K)`` (need not sum to one; zero = padding)."""
        check_float("weights", weights)
        if bool((weights < 0).any()) or bool(torch.isnan(weights).any()):
            bad = (weights < 0) | torch.isnan(weights)
            raise InvalidMixtureError(
                f"weights must be non-negative; found negative or NaN at {describe(first_index(bad, weights.dim() - 1))}"
            )
        return cls(weights.log(), loc, **covariance)

    @classmethod
    def from_trajectories(
        cls,
        logits: torch.Tensor,
        mean: torch.Tensor,
        time_covariance: torch.Tensor,
        **kwargs: Any,
    ) -> "GaussianMixture":
        """Mixture over trajectories with independent channels.

        Args:
            logits: ``(... x K)``.
            mean: ``(... x K x T x C)`` mean trajectories.
            time_covariance: ``(... x K x C x T x T)`` per-channel covariance over time, or
                ``(... x K x T x T)`` shared by all channels.
        """
        C = mean.shape[-1]
        if time_covariance.dim() == mean.dim():  # (... x K x T x T): shared by the channels
            time_covariance = time_covariance.unsqueeze(-3).expand(*time_covariance.shape[:-2], C, *time_covariance.shape[-2:])
        return cls(logits, flatten_trajectory(mean), block_covariance=time_covariance, **kwargs)

    @classmethod
    def _raw(cls, logits: torch.Tensor, loc: torch.Tensor, cov: torch.Tensor | None, tril: torch.Tensor | None) -> "GaussianMixture":
        self = cls.__new__(cls)
        self._logits, self._loc, self._cov, self._tril = logits, loc, cov, tril
        self._batch_ndim = logits.dim() - 1
        return self

    # ------------------------------------------------------------------ properties
    @property
    def logits(self) -> torch.Tensor:
        """``(... x K)`` log weights as given (for a δ-product joint: the log coefficients)."""
        return self._logits

    @property
    def log_weights(self) -> torch.Tensor:
        """``(... x K)`` normalised log weights (``log_softmax`` of :attr:`logits`)."""
        return log_softmax(self._logits)

    @property
    def weights(self) -> torch.Tensor:
        """``(... x K)`` normalised weights."""
        return torch.softmax(self._logits, dim=-1)

    @property
    def loc(self) -> torch.Tensor:
        """``(... x K x D)`` component means."""
        return self._loc

    @property
    def block_covariance(self) -> torch.Tensor:
        """``(... x K x C x n x n)`` covariance blocks (``C = 1``, ``n = D`` for a dense mixture)."""
        if self._cov is None:
            assert self._tril is not None
            self._cov = self._tril @ self._tril.transpose(-1, -2)
        return self._cov

    @property
    def block_scale_tril(self) -> torch.Tensor:
        """``(... x K x C x n x n)`` lower Cholesky factors of the blocks (computed once)."""
        if self._tril is None:
            self._tril = psd_safe_cholesky(self.block_covariance, name="covariance", batch_ndim=self._batch_ndim)
        return self._tril

    @property
    def covariance_matrix(self) -> torch.Tensor:
        """``(... x K x D x D)`` dense covariances (materialised from the blocks)."""
        return block_diag_blocks(self.block_covariance)

    @property
    def scale_tril(self) -> torch.Tensor:
        """``(... x K x D x D)`` dense lower Cholesky factors."""
        return block_diag_blocks(self.block_scale_tril)

    @property
    def batch_shape(self) -> torch.Size:
        return self._logits.shape[:-1]

    @property
    def num_components(self) -> int:
        """``K`` (padded components included)."""
        return self._logits.shape[-1]

    @property
    def num_active(self) -> torch.Tensor:
        """``(...)`` number of components with a finite logit (non-padded), as int64."""
        return torch.isfinite(self._logits).sum(-1)

    @property
    def event_size(self) -> int:
        """``D``."""
        return self._loc.shape[-1]

    @property
    def num_blocks(self) -> int:
        """``C``, the number of independent covariance blocks (1 for a dense mixture)."""
        t = self._cov if self._cov is not None else self._tril
        assert t is not None
        return t.shape[-3]

    @property
    def dtype(self) -> torch.dtype:
        return self._loc.dtype

    @property
    def device(self) -> torch.device:
        return self._loc.device

    @property
    def loc_blocks(self) -> torch.Tensor:
        """``(... x K x C x n)`` the means split into blocks."""
        C = self.num_blocks
        return self._loc.reshape(*self._loc.shape[:-1], C, self.event_size // C)

    # ------------------------------------------------------------------ densities
    def component_log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """``x (... x D) -> (... x K)``: log density of each component (weights excluded)."""
        C = self.num_blocks
        xb = x.reshape(*x.shape[:-1], 1, C, self.event_size // C)
        diff = xb - self.loc_blocks
        tril = self.block_scale_tril
        maha = block_mahalanobis(diff, tril)
        return -0.5 * (maha + self.event_size * LOG_2PI) - block_half_log_det(tril)

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """``x (sample... x ... x D) -> (sample... x ...)``: log density of the (normalised) mixture."""
        if x.shape[-1] != self.event_size:
            raise InvalidMixtureError(f"x has event size {x.shape[-1]}, mixture has D={self.event_size}")
        return torch.logsumexp(self.component_log_prob(x) + self.log_weights, dim=-1)

    def unnormalized_log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """Like :meth:`log_prob` but with the raw :attr:`logits` (mass = ``logsumexp(logits)``)."""
        return torch.logsumexp(self.component_log_prob(x) + self._logits, dim=-1)

    def log_mass(self) -> torch.Tensor:
        """``(...)``: ``logsumexp(logits)``, the log total mass of the unnormalised mixture."""
        return torch.logsumexp(self._logits, dim=-1)

    # ------------------------------------------------------------------ conversions
    def to_distribution(self) -> MixtureSameFamily:
        """The equivalent ``MixtureSameFamily(Categorical, MultivariateNormal)`` (dense)."""
        return MixtureSameFamily(
            Categorical(logits=self.log_weights, validate_args=False),
            MultivariateNormal(self._loc, scale_tril=self.scale_tril, validate_args=False),
            validate_args=False,
        )

    def sample(self, sample_shape: Sequence[int] = torch.Size()) -> torch.Tensor:
        """``(sample_shape x ... x D)`` samples (not reparameterised: component choice is discrete)."""
        sample_shape = torch.Size(sample_shape)
        with torch.no_grad():
            comp = Categorical(logits=self.log_weights, validate_args=False).sample(sample_shape)
            C, n = self.num_blocks, self.event_size // self.num_blocks
            idx = comp[..., None, None]
            loc = self.loc_blocks.expand(sample_shape + self.loc_blocks.shape)
            mu = loc.gather(-3, idx[..., None].expand(*comp.shape, 1, C, n)).squeeze(-3)
            tril = self.block_scale_tril.expand(sample_shape + self.block_scale_tril.shape)
            L = tril.gather(-4, idx[..., None, None].expand(*comp.shape, 1, C, n, n)).squeeze(-4)
            eps = torch.randn(mu.shape, dtype=self.dtype, device=self.device)
            x = mu + (L @ eps.unsqueeze(-1)).squeeze(-1)
        return x.reshape(*x.shape[:-2], self.event_size)

    def mean(self) -> torch.Tensor:
        """``(... x D)`` mixture mean."""
        return (self.weights.unsqueeze(-1) * self._loc).sum(-2)

    def select(self, index: torch.Tensor, logits: torch.Tensor | None = None) -> "GaussianMixture":
        """Keep components ``index (... x k)`` (gathered per batch element), optionally new logits."""
        C, n = self.num_blocks, self.event_size // self.num_blocks
        new_logits = self._logits.gather(-1, index) if logits is None else logits
        loc = self._loc.gather(-2, index[..., None].expand(*index.shape, self.event_size))
        gi = index[..., None, None, None].expand(*index.shape, C, n, n)
        cov = None if self._cov is None else self._cov.gather(-4, gi)
        tril = None if self._tril is None else self._tril.gather(-4, gi)
        return GaussianMixture._raw(new_logits, loc, cov, tril)

    def __getitem__(self, index: Any) -> "GaussianMixture":
        """Index the batch dimensions (``gm[2]``, ``gm[:, 1]``); components are never indexed."""
        if not isinstance(index, tuple):
            index = (index,)
        if any(i is Ellipsis for i in index):
            raise IndexError("GaussianMixture batch indexing does not support Ellipsis")
        if len(index) > self._batch_ndim:
            raise IndexError(f"too many indices for batch shape {tuple(self.batch_shape)}")
        pick = lambda t: None if t is None else t[index]  # noqa: E731
        return GaussianMixture._raw(self._logits[index], self._loc[index], pick(self._cov), pick(self._tril))

    def expand(self, batch_shape: Sequence[int]) -> "GaussianMixture":
        """Broadcast to ``batch_shape`` (views, no copies)."""
        bs = torch.Size(batch_shape)
        ex = lambda t, e: None if t is None else t.expand(bs + t.shape[-e:])  # noqa: E731
        logits, loc = self._logits.expand(bs + self._logits.shape[-1:]), self._loc.expand(bs + self._loc.shape[-2:])
        return GaussianMixture._raw(logits, loc, ex(self._cov, 4), ex(self._tril, 4))

    def to(self, *args: Any, **kwargs: Any) -> "GaussianMixture":
        """``torch.Tensor.to`` applied to every tensor."""
        cv = lambda t: None if t is None else t.to(*args, **kwargs)  # noqa: E731
        return GaussianMixture._raw(self._logits.to(*args, **kwargs), self._loc.to(*args, **kwargs), cv(self._cov), cv(self._tril))

    def to_dense(self) -> "GaussianMixture":
        """The same mixture with one dense ``D x D`` block per component."""
        return GaussianMixture._raw(self._logits, self._loc, self.covariance_matrix.unsqueeze(-3), self.scale_tril.unsqueeze(-3))

    def __repr__(self) -> str:
        return (
            f"GaussianMixture(batch_shape={tuple(self.batch_shape)}, K={self.num_components}, "
            f"D={self.event_size}, blocks={self.num_blocks}, dtype={self.dtype})"
        )


def _flatten(gm: GaussianMixture) -> tuple[list[torch.Tensor], None]:
    return [gm.logits, gm.loc, gm.block_covariance, gm.block_scale_tril], None


def _unflatten(children: Iterable[torch.Tensor], context: Any) -> GaussianMixture:
    logits, loc, cov, tril = children
    return GaussianMixture._raw(logits, loc, cov, tril)


_FIELDS = ("logits", "loc", "block_covariance", "block_scale_tril")


def _flatten_with_keys(gm: GaussianMixture) -> tuple[list[tuple[Any, torch.Tensor]], None]:
    children, ctx = _flatten(gm)
    return [(pytree.GetAttrKey(n), c) for n, c in zip(_FIELDS, children)], ctx


# A registered pytree node: mixtures pass through torch.compile / torch.export as arguments and results.
# Allow-listed for weights-only loading: torch.export.load reads a program's example inputs that way.
torch.serialization.add_safe_globals([GaussianMixture])
pytree.register_pytree_node(
    GaussianMixture,
    _flatten,
    _unflatten,
    flatten_with_keys_fn=_flatten_with_keys,
    serialized_type_name="gsc_torch.GaussianMixture",
)
