"""Arbiters: modules that turn a human and a robot mixture into one shared command.

:class:`GSCArbiter` is the paper's N_min-sparse generalized shared control; the classical (CSC)
baselines in :mod:`gsc_torch.baselines` implement the same :class:`Arbiter` interface, so an
evaluation can swap them by configuration.
"""

from __future__ import annotations

import math
import os
from typing import Any, Literal, NamedTuple, Optional

import numpy as np
import torch
import torch.utils._pytree as pytree
from torch import nn

from .errors import IncompatibleMixturesError
from .linalg import _is_tracing, exp_shifted, logsumexp
from .mixture import GaussianMixture
from .modes import _cols_params, _cols_search, _mode_search, _scalar_search
from .product import Coefficient, _align, _blend, _blend_entries, _cols, _pairwise, _pairwise_cols, _take_cols

__all__ = ["Arbiter", "ArbitrationResult", "GSCArbiter", "chi2_survival", "resolve_hold"]

ArgMax = Literal["coefficient", "mode"]


class ArbitrationResult(NamedTuple):
    """What every arbiter returns (``k`` = kept modes).

    Attributes:
        command: ``(... x D)`` the shared command (the hold value where ``stop``); never NaN.
        joint: ``(... x k x D)`` the kept joint modes (for GSC: the top-k δ-product components,
            logits = log coefficients, ``-inf`` in unused slots).
        stop: ``(...)`` bool, the beliefs are irreconcilable and the platform holds.
        pruned_mass: ``(...)`` fraction of the joint's mass outside the kept modes (for CSC
            baselines: the prior mass ``1 - w^h_i* w^R_j*`` of the mode pairs they ignore).
        pairs: ``(... x k x 2)`` int64 (human mode, robot mode) of each kept slot, ``-1`` if unused.
        log_evidence: ``(...)`` ``log ∫ p(h = x) p(f^R = x) dx`` (GSC only, else ``None``).
        agreement: ``(...)`` best pairwise agreement p-value (GSC only, else ``None``).
    """

    command: torch.Tensor
    joint: GaussianMixture
    stop: torch.Tensor
    pruned_mass: torch.Tensor
    pairs: torch.Tensor
    log_evidence: Optional[torch.Tensor] = None
    agreement: Optional[torch.Tensor] = None


# A registered pytree node with a serialised name: results pass out of torch.export programs,
# torch.export.save and AOTInductor packages (load gsc_torch before loading a package).
pytree._register_namedtuple(ArbitrationResult, serialized_type_name="gsc_torch.ArbitrationResult")


def chi2_survival(x: torch.Tensor, dof: int) -> torch.Tensor:
    """``P(χ²_dof ≥ x)``; for ``dof = 2`` this is ``exp(-x/2)``, the paper's ``Z^{-1}``."""
    if dof == 2:
        return torch.exp(-0.5 * x)
    return torch.special.gammaincc(torch.full_like(x, 0.5 * dof), 0.5 * x)


def _first_waypoint(m: GaussianMixture) -> torch.Tensor:
    """``(... x 2)`` the mixture mean of the first waypoint (channel-major events)."""
    T = m.event_size // 2
    w = torch.softmax(m.logits, -1)
    first = torch.stack([m.loc[..., 0], m.loc[..., T]], -1)  # ... K 2
    first = torch.where((w > 0)[..., None], first, torch.zeros_like(first))  # padded components carry no mean
    return (w[..., None] * first).sum(-2)


def resolve_hold(
    hold: torch.Tensor | None, command: torch.Tensor, human: GaussianMixture | None = None, robot: GaussianMixture | None = None
) -> torch.Tensor:
    """The command of a stop, broadcast like ``command (... x D)`` (channel-major, ``D = 2T``).

    ``hold``:

    * ``(... x D)``: that trajectory;
    * ``(... x 2)``: a position (the platform's current one): stay there, every waypoint;
    * ``None``: stay where the two beliefs expect the platform after one step — the average of
      the human's and the robot's mixture means of the first waypoint, at every waypoint (within
      one step of the platform whatever the frame; pass the current position to stop exactly).
      Events that are not 2-D trajectories (odd ``D``) hold zeros.
    """
    D = command.shape[-1]
    T = D // 2
    if hold is None and D % 2:
        return torch.zeros_like(command)
    if hold is None:
        if human is None or robot is None:
            raise ValueError("resolve_hold: hold=None needs the two beliefs")
        p = 0.5 * (_first_waypoint(human) + _first_waypoint(robot)).to(command.dtype)
        hold = p
    if hold.dtype != command.dtype:
        raise ValueError(f"hold has dtype {hold.dtype} but the mixtures are {command.dtype}")
    if hold.shape[-1] == 2 and D != 2 and D % 2 == 0:
        hold = hold.repeat_interleave(T, dim=-1)  # (x, y) -> (x ... x, y ... y)
    if hold.shape[-1] != D:
        raise ValueError(f"hold must be (... x {D}) (a trajectory) or (... x 2) (a position), got shape {tuple(hold.shape)}")
    return hold.expand_as(command)


class Arbiter(nn.Module):
    """Base class: ``forward(human, robot, hold=None) -> ArbitrationResult``."""

    def forward(  # pragma: no cover - interface
        self, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor | None = None
    ) -> ArbitrationResult:
        raise NotImplementedError


class GSCArbiter(Arbiter):
    r"""N_min-sparse generalized shared control (Eq. IV.4-IV.7, Thm. V.2-V.3).

    Computes the δ-product joint of the two beliefs, keeps its top-``k`` components
    (``k = N_min = min(K_h, K_r)`` per batch element, counting only non-padded components) and
    returns the arg max of the kept mixture.

    Args:
        k: number of joint modes to keep; ``None`` = N_min per batch element.
        coefficient: ``"normalized"`` (exact, default) or ``"paper"`` (``Z_ij^-1 w_i w_j``);
            see :mod:`gsc_torch.product`.
        argmax: ``"coefficient"``: the mean of the largest kept coefficient (the paper's rule,
            exact for well-separated modes); ``"mode"``: the true mode of the kept joint density,
            by batched mean-shift started from every kept mean (:func:`gsc_torch.find_modes`).
        agreement_level: the beliefs are irreconcilable (``stop``) when no pair of non-padded
            modes agrees at this level: for every pair, :math:`P(\chi^2_D \ge \Delta^\top S^{-1}\Delta)`
            is below it. In ``D = 2`` the test statistic is exactly the paper's :math:`Z_{ij}^{-1}`.
        max_iter, tol: mean-shift settings (``argmax="mode"``).
        chunk_size: problems per chunk for large batches, so working memory stays flat in the
            batch size; ``None`` sizes chunks to keep the pairwise intermediates near
            ``chunk_bytes`` (64 MiB); results are identical to one unchunked call.

    Example:
        >>> import torch
        >>> from gsc_torch import GaussianMixture, GSCArbiter
        >>> eye = 0.05 * torch.eye(2).expand(2, 2, 2)
        >>> means = torch.tensor([[-1.0, 1.0], [1.0, 1.0]])   # left, right
        >>> human = GaussianMixture(torch.tensor([0.8, 0.2]).log(), means, eye)
        >>> robot = GaussianMixture(torch.tensor([0.4, 0.6]).log(), means, eye)
        >>> out = GSCArbiter()(human, robot)
        >>> out.command.tolist(), bool(out.stop)
        ([-1.0, 1.0], False)

    Deployment: the forward pass has no data-dependent Python control flow under tracing (the
    mode search becomes a fixed-structure ``while_loop`` with a convergence mask), so
    ``torch.compile(GSCArbiter(), fullgraph=True)`` and ``torch.export.export(GSCArbiter(),
    (human, robot, hold))`` work for every option and give the eager result; the
    :class:`ArbitrationResult` and its :class:`GaussianMixture` pass out of the program (both are
    registered pytrees with serialised names). :meth:`export_package` builds an AOTInductor
    ``.pt2`` package in one call; load it with :func:`gsc_torch.load_package` (Python: the
    :class:`ArbitrationResult`, or flat tensors through :meth:`PackagedArbiter.run` without torch's
    pytree wrapper, which takes about as long as the package itself for one problem), with
    ``torch._inductor.aoti_load_package(path)`` after ``import gsc_torch`` (the same results
    through that wrapper), or with ``torch::inductor::AOTIModelPackageLoader`` (C++ / libtorch:
    ``loader.run(inputs)`` on the flat tensors in the order of :meth:`export_package`'s docstring,
    the call :meth:`PackagedArbiter.run` makes). Traced programs are
    for inference and skip the eager diagnostics (jitter, named errors): validate inputs first.
    Chunking is off under tracing; export with the batch size you will run.

    Latency: one float64 ``D = 2`` problem on the CPU, eagerly and with no input requiring
    gradients, is arbitrated in Python floats (the same operations and mode search as the
    batched path, which is what a traced program runs; results agree to the search's tolerance).
    """

    def __init__(
        self,
        k: int | None = None,
        coefficient: Coefficient = "normalized",
        argmax: ArgMax = "mode",
        agreement_level: float = 1e-4,
        max_iter: int = 100,
        tol: float | None = None,
        chunk_size: int | None = None,
        chunk_bytes: int = 64 * 2**20,
    ) -> None:
        super().__init__()
        if chunk_size is not None and chunk_size < 1:
            raise ValueError(f"chunk_size must be a positive int or None, got {chunk_size}")
        self.chunk_size, self.chunk_bytes = chunk_size, chunk_bytes
        if coefficient not in ("normalized", "paper"):
            raise ValueError(f"coefficient must be 'normalized' or 'paper', got {coefficient!r}")
        if argmax not in ("coefficient", "mode"):
            raise ValueError(f"argmax must be 'coefficient' or 'mode', got {argmax!r}")
        if k is not None and k < 1:
            raise ValueError(f"k must be a positive int or None, got {k}")
        if not 0.0 <= agreement_level < 1.0:
            raise ValueError(f"agreement_level must lie in [0, 1), got {agreement_level}")
        self.k, self.coefficient, self.argmax = k, coefficient, argmax
        self.agreement_level, self.max_iter, self.tol = agreement_level, max_iter, tol

    def extra_repr(self) -> str:
        return f"k={self.k}, coefficient={self.coefficient!r}, argmax={self.argmax!r}, agreement_level={self.agreement_level}"

    def forward(self, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor | None = None) -> ArbitrationResult:
        """Arbitrate ``human (... x K_h x D)`` and ``robot (... x K_r x D)``.

        Args:
            hold: where ``stop``, the command: ``(... x D)`` a trajectory, ``(... x 2)`` a position
                to stay at (pass the platform's current one), or None: stay where the two beliefs
                expect the platform after one step (:func:`resolve_hold`).
                Zeros mean "stay" only for commands relative to the platform; in a world or map
                frame pass the current position (repeated over the horizon for a trajectory),
                or zeros are a path to the frame's origin.
        """
        batch = _broadcast_batch(human, robot)
        if torch.compiler.is_compiling():
            return self._forward(human, robot, hold)
        if batch.numel() == 1 and _scalar_ok(human, robot):  # one small problem: Python floats
            out = self._forward_scalar(human, robot, hold, len(batch))
            if out is not None:
                return out
        chunk = self.chunk_size or max(1, self.chunk_bytes // _pair_bytes(human, robot))
        if batch.numel() <= chunk:
            return self._forward(human, robot, hold)
        return _chunked(self._forward, human, robot, hold, batch, chunk)

    def export_package(self, path: str | os.PathLike[str], human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor) -> str:
        """Export this arbiter for the example inputs and build an AOTInductor package at ``path``.

        The package runs ``forward(human, robot, hold)`` for inputs of the same shapes and dtype
        (stored in the package's metadata, ``gsc_torch.inputs``, and checked by
        :class:`~gsc_torch.deploy.PackagedArbiter`).
        In Python: ``gsc_torch.load_package(path)`` returns a :class:`~gsc_torch.deploy.PackagedArbiter`:
        ``(human, robot, hold)`` gives the :class:`ArbitrationResult`, ``.run(flat)`` the flat
        outputs of the flat inputs, neither through torch's pytree wrapper that
        ``torch._inductor.aoti_load_package(path)(human, robot, hold)`` adds (the same results;
        ``import gsc_torch`` first). The flat inputs (``gsc_torch.deploy.PACKAGE_INPUTS``) are
        ``[h.logits, h.loc, h.block_covariance, h.block_scale_tril, r.logits, r.loc,
        r.block_covariance, r.block_scale_tril, hold]``, the flat outputs
        (``gsc_torch.deploy.PACKAGE_OUTPUTS``) ``[command, joint.logits, joint.loc,
        joint.block_covariance, joint.block_scale_tril, stop, pruned_mass, pairs, log_evidence,
        agreement]``; from C++, ``torch::inductor::AOTIModelPackageLoader(path).run(inputs)``
        takes and returns the same ``std::vector<at::Tensor>``.

        Returns:
            The package path.
        """
        from .deploy import input_signature  # deploy imports this module

        with torch.no_grad():
            program = torch.export.export(self, (human, robot, hold))
            # the example's shapes and dtypes travel in the package: PackagedArbiter checks its inputs against them
            configs = {"aot_inductor.metadata": {"gsc_torch.inputs": input_signature(human, robot, hold)}}
            return str(torch._inductor.aoti_compile_and_package(program, package_path=os.fspath(path), inductor_configs=configs))

    def _forward(self, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor | None) -> ArbitrationResult:
        human, robot = _align(human, robot)
        if human.event_size == 2 * human.num_blocks and human.batch_shape.numel() >= _COLS_MIN_BATCH:
            out = self._forward_2x2(human, robot, hold)
            if out is not None:
                return out
        pw = _pairwise(human, robot, self.coefficient, skip_padded=True)
        human, robot = pw.human, pw.robot
        Kh, Kr = pw.log_coefficient.shape[-2:]
        D = human.event_size
        log_coef = pw.log_coefficient.flatten(-2)
        active_h = torch.isfinite(human.logits).sum(-1)
        active_r = torch.isfinite(robot.logits).sum(-1)
        k, n_keep = self._kept(Kh, Kr, active_h, active_r)
        top, idx = torch.topk(log_coef, k, dim=-1)
        used = torch.arange(k, device=idx.device) < n_keep.unsqueeze(-1)
        top = top.masked_fill(~used, float("-inf"))
        ih = idx // Kr
        ir = idx - ih * Kr  # idx % Kr (non-negative): one integer division, not two
        shift, cov, mu_r = _blend(pw, idx, ih, ir)  # only the kept pairs pay for their solves and covariances
        pairs = torch.stack([ih, ir], dim=-1).masked_fill(~used.unsqueeze(-1), -1)

        lse = logsumexp(log_coef)
        if self.coefficient == "normalized":
            log_evidence = lse
        else:
            log_evidence = logsumexp(pw.log_normalized.flatten(-2))
        pruned = (-torch.expm1(logsumexp(top) - lse)).clamp_min(0.0) + 0.0

        # a decision, not differentiated (detach, not no_grad: no grad-mode region in exported graphs);
        # padded pairs never agree: their distance counts as infinite
        maha = pw.mahalanobis.detach().flatten(-2).masked_fill(log_coef == float("-inf"), float("inf"))
        agreement = chi2_survival(maha.amin(-1), D)
        stop = agreement < self.agreement_level

        loc = (mu_r + shift).flatten(-2)
        if self.argmax == "coefficient":
            joint = GaussianMixture._raw(top, loc, cov, None)
            command = loc[..., 0, :]
        else:
            # the mode search runs relative to the top pair's robot mean: exact in float32 anywhere
            origin = mu_r[..., :1, :, :]
            local = GaussianMixture._raw(top, ((mu_r - origin) + shift).flatten(-2), cov, None)
            # only the kept starts of problems that do not stop: the others' results are discarded
            run = used & ~stop.unsqueeze(-1)
            modes, log_prob, _, _ = _mode_search(local, None, max_iter=self.max_iter, tol=self.tol, run=run)
            best = log_prob.masked_fill(~used, float("-inf")).argmax(-1)
            command = modes.gather(-2, best[..., None, None].expand(*best.shape, 1, D)).squeeze(-2)
            command = command + origin.flatten(-3)
            joint = GaussianMixture._raw(top, loc, cov, local._tril)
        command = _hold_where(stop.unsqueeze(-1), hold, command, human, robot)
        return ArbitrationResult(command, joint, stop, pruned, pairs, log_evidence, agreement)

    def _forward_scalar(
        self, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor | None, nb: int
    ) -> ArbitrationResult | None:
        """:meth:`_forward` for one ``D = 2`` float64 problem, eagerly, without gradients: the same
        operations in Python floats (a few dozen microseconds instead of some 300 ATen calls);
        ``None`` where some ``S`` is not numerically PD or two kept coefficients tie (the tensor
        path then jitters, diagnoses or breaks the tie as always)."""
        nh, nr = human._logits.dim() - 1, robot._logits.dim() - 1  # the broadcast batch has nb dims of size 1
        hl, rl = _log_weights(_unnest(human.logits.tolist(), nh)), _log_weights(_unnest(robot.logits.tolist(), nr))
        if hl is None or rl is None:
            return None
        Kh, Kr = len(hl), len(rl)
        sqrt, log, exp, inf = math.sqrt, math.log, math.exp, math.inf
        hs, rs = _entries(human, nh), _entries(robot, nr)
        log_coef, log_norm, maha = [], [], []
        factors = []  # per pair: the factor of S and the whitened difference, for the kept pairs' blend
        for i in range(Kh):
            ha, hb, hcc, hx, hy = hs[i]
            for j in range(Kr):
                ra, rb, rcc, rx, ry = rs[j]
                if not ha + ra > 0:
                    return None
                l11 = sqrt(ha + ra)
                l21 = (hb + rb) / l11
                rest = (hcc + rcc) - l21 * l21
                if not rest > 0:
                    return None
                l22 = sqrt(rest)
                z1 = (hx - rx) / l11
                z2 = ((hy - ry) - l21 * z1) / l22
                m2 = z1 * z1 + z2 * z2
                lw = hl[i] + rl[j]
                ln = lw + (-0.5 * m2 - (log(l11 * l22) + _LOG_2PI))
                log_norm.append(ln)
                log_coef.append(ln if self.coefficient == "normalized" else lw + -0.5 * m2)
                maha.append(m2)
                factors.append((l11, l21, l22, z1, z2))
        active_h, active_r = sum(v > -inf for v in hl), sum(v > -inf for v in rl)
        if self.k is None:
            k, n_keep = min(Kh, Kr), min(active_h, active_r)
        else:
            k = min(self.k, Kh * Kr)
            n_keep = min(active_h * active_r, k)
        order = sorted(range(Kh * Kr), key=lambda t: -log_coef[t])[:k]
        ranked = sorted(log_coef, reverse=True)[: k + 1]
        if any(u == v > -inf for u, v in zip(ranked, ranked[1:])):
            return None  # ties: the order is torch.topk's business
        top = [log_coef[t] if s < n_keep else -inf for s, t in enumerate(order)]
        lse = _lse(log_coef)
        log_evidence = lse if self.coefficient == "normalized" else _lse(log_norm)
        pruned = max(-math.expm1(_lse(top) - lse), 0.0) + 0.0
        best_maha = min((m2 for m2, c in zip(maha, log_coef) if c > -inf), default=inf)
        agreement = exp(-0.5 * best_maha)
        stop = agreement < self.agreement_level
        pairs, shift, cov, mu_r = [], [], [], []
        for s, t in enumerate(order):
            i, j = divmod(t, Kr)
            pairs.append([i, j] if s < n_keep else [-1, -1])
            (ha, hb, hcc, _, _), (ra, rb, rcc, rx, ry) = hs[i], rs[j]
            l11, l21, l22, z1, z2 = factors[t]
            v2 = z2 / l22
            v1 = (z1 - l21 * v2) / l11
            d22 = l22 * l22
            y1 = ra / l11
            m21 = (rb - l21 * y1) / d22
            m11 = (y1 - l21 * m21) / l11
            y1 = rb / l11
            m22 = (rcc - l21 * y1) / d22
            m12 = (y1 - l21 * m22) / l11
            c12 = 0.5 * ((ha * m12 + hb * m22) + (hb * m11 + hcc * m21))
            cov.append((ha * m11 + hb * m21, c12, hb * m12 + hcc * m22))
            shift.append((ra * v1 + rb * v2, rb * v1 + rcc * v2))
            mu_r.append((rx, ry))
        loc = [(x + s1, y + s2) for (x, y), (s1, s2) in zip(mu_r, shift)]
        if self.argmax == "coefficient":
            command = loc[0]
        elif stop:
            command = (0.0, 0.0)  # replaced by the hold value below
        else:  # relative to the top pair's robot mean, as the tensor path
            ox, oy = mu_r[0]
            lwk = _log_weights(top)
            assert lwk is not None
            comps, starts = [], []
            for s in range(n_keep):
                a, b, c = cov[s]
                det = a * c - b * b
                (x, y), (s1, s2) = mu_r[s], shift[s]
                comps.append((lwk[s] - 0.5 * log(det), (x - ox) + s1, (y - oy) + s2, c / det, -b / det, a / det))
                starts.append(s)
            found = _scalar_search(comps, starts, max_iter=self.max_iter, tol=_tol(self.tol, torch.float64))
            bx, by, _ = max(found, key=lambda f: f[2])  # the first maximum, as argmax
            command = (bx + ox, by + oy)
        # results through numpy: from_numpy(np.array(list)) is ~3x cheaper than torch.tensor(list)
        nest = lambda v, dtype=np.float64: torch.from_numpy(np.array(_nest(v, nb), dtype=dtype))  # noqa: E731
        cmd = nest(list(command))
        stop_t = nest(stop, np.bool_)
        if stop or hold is not None:
            cmd = _hold_where(stop_t.unsqueeze(-1), hold, cmd, human, robot)
        joint = GaussianMixture._raw(nest(top), nest([list(v) for v in loc]), nest([[[[a, b], [b, c]]] for a, b, c in cov]), None)
        return ArbitrationResult(cmd, joint, stop_t, nest(pruned), nest(pairs, np.int64), nest(log_evidence), nest(agreement))

    def _kept(self, Kh: int, Kr: int, active_h: torch.Tensor, active_r: torch.Tensor) -> tuple[int, torch.Tensor]:
        """``(k, n_keep)``: pairs gathered (static) and kept per problem (Thm. V.2's N_min by default)."""
        if self.k is None:
            return min(Kh, Kr), torch.minimum(active_h, active_r)
        k = min(self.k, Kh * Kr)
        return k, torch.clamp(active_h * active_r, max=k)

    def _forward_2x2(self, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor | None) -> ArbitrationResult | None:
        """:meth:`_forward` for 2 x 2 blocks (``D = 2`` and the like), entrywise with the batch last
        (see :func:`gsc_torch.product._cols`); ``None`` where some pair's ``S`` is not numerically
        PD (eagerly), so the general path jitters and diagnoses it."""
        batch = human.batch_shape
        P = batch.numel()
        Kh, Kr, C = human.num_components, robot.num_components, human.num_blocks
        hf, lwh = _cols(human, P)  # 6 Kh C P, Kh P
        rf, lwr = _cols(robot, P)
        terms = _pairwise_cols(hf, rf, lwh, lwr, self.coefficient)
        if terms is None:
            return None
        log_coef, log_norm, maha = terms  # K P
        active_h = torch.isfinite(lwh).sum(0)
        active_r = torch.isfinite(lwr).sum(0)
        k, n_keep = self._kept(Kh, Kr, active_h, active_r)
        top, idx = torch.topk(log_coef, k, dim=0)  # k P
        used = torch.arange(k, device=idx.device).unsqueeze(-1) < n_keep
        top = top.masked_fill(~used, float("-inf"))
        ih = idx // Kr
        ir = idx - ih * Kr  # idx % Kr (non-negative)

        # the kept pairs only: their entries gathered, factor and blend recomputed entrywise
        hk, rk = _take_cols(hf, ih), _take_cols(rf, ir)
        hs = (hk[0], 0.5 * (hk[1] + hk[2]), hk[3], hk[4], hk[5])
        rs = (rk[0], 0.5 * (rk[1] + rk[2]), rk[3], rk[4], rk[5])
        shift, cov, mu_r = (torch.stack(t) for t in _blend_entries(hs, rs))  # 2 k C P, 3 k C P, 2 k C P

        lse = _lse0(log_coef)
        log_evidence = lse if self.coefficient == "normalized" else _lse0(log_norm)
        pruned = (-torch.expm1(_lse0(top) - lse)).clamp_min(0.0) + 0.0
        maha = maha.detach().masked_fill(log_coef == float("-inf"), float("inf"))
        agreement = chi2_survival(maha.amin(0), 2 * C)
        stop = agreement < self.agreement_level

        loc = mu_r + shift  # 2 k C P
        if self.argmax == "coefficient":
            command = loc[:, 0]  # 2 C P
        else:
            # the mode search runs relative to the top pair's robot mean: exact in float32 anywhere
            origin = mu_r[:, :1]  # 2 1 C P
            m = (mu_r - origin) + shift
            lw = _log_softmax0(top)
            S = k  # starts: every kept mean; points as columns (start-major), params shared by a problem's starts
            params = _cols_params(lw, m[0], m[1], cov[0], cov[1], cov[2])
            x1, x2 = (t.transpose(0, 1).reshape(C, S * P) for t in m.unbind(0))  # column s P + p: start s of p
            run = (used & ~stop).reshape(S * P)  # the kept starts of problems that do not stop
            tol = _tol(self.tol, top.dtype)
            x1, x2, log_prob, _ = _cols_search(x1, x2, params, max_iter=self.max_iter, tol=tol, run=run, repeat=S)
            log_prob = log_prob.reshape(S, P).masked_fill(~used, float("-inf"))
            best = _argmax0(log_prob)  # P
            pick = lambda t: t.reshape(C, S, P).gather(1, best.expand(C, 1, P)).squeeze(1)  # noqa: E731
            command = torch.stack([pick(x1), pick(x2)]) + origin[:, 0]  # 2 C P
        command = command.permute(2, 1, 0).reshape(*batch, 2 * C)
        command = _hold_where(stop.reshape(*batch, 1), hold, command, human, robot)
        joint = GaussianMixture._raw(
            top.t().reshape(*batch, k),
            loc.permute(3, 1, 2, 0).reshape(*batch, k, 2 * C),
            torch.stack([cov[0], cov[1], cov[1], cov[2]]).permute(3, 1, 2, 0).reshape(*batch, k, C, 2, 2),
            None,
        )
        pairs = torch.stack([ih, ir], -1).masked_fill(~used.unsqueeze(-1), -1).transpose(0, 1).reshape(*batch, k, 2)
        return ArbitrationResult(
            command,
            joint,
            stop.reshape(batch),
            pruned.reshape(batch),
            pairs,
            log_evidence.reshape(batch),
            agreement.reshape(batch),
        )


# Batches from this size take the batch-last 2 x 2 path (eagerly and traced): every 2 x 2 batch, so
# that a traced program runs the eager iteration (one float64 problem runs the same iteration in
# Python floats, :meth:`GSCArbiter._forward_scalar`). The general path's 2 x 2 closed forms remain
# the fallback where some pair's ``S`` is not numerically PD. (An AOTInductor package of the
# general path's mode search gave wrong commands for D = 2 at B = 1 with torch 2.13.)
_COLS_MIN_BATCH = 1


def _hold_where(
    stop: torch.Tensor, hold: torch.Tensor | None, command: torch.Tensor, human: GaussianMixture, robot: GaussianMixture
) -> torch.Tensor:
    """``command`` with the hold value (:func:`resolve_hold`) where ``stop``; eagerly, the default
    hold (the beliefs' first waypoints) is computed only when some problem stops."""
    if hold is None and not _is_tracing() and not bool(stop.any()):
        return command
    return torch.where(stop, resolve_hold(hold, command, human, robot), command)


def _scalar_ok(human: GaussianMixture, robot: GaussianMixture) -> bool:
    """Whether :meth:`GSCArbiter._forward_scalar` may run: ``D = 2`` (one block) float64 on the
    CPU on both sides, eagerly, and no gradient asked of any input."""
    if human.event_size != 2 or robot.event_size != 2:
        return False
    if human.dtype != torch.float64 or robot.dtype != torch.float64 or not (human._loc.is_cpu and robot._loc.is_cpu):
        return False
    if human.num_blocks != 1 or robot.num_blocks != 1 or _is_tracing():
        return False
    if torch.is_grad_enabled():
        tensors = (human._logits, human._loc, human._cov, human._tril, robot._logits, robot._loc, robot._cov, robot._tril)
        return not any(t is not None and t.requires_grad for t in tensors)
    return True


def _nest(value: Any, depth: int) -> Any:
    """``value`` wrapped in ``depth`` one-element lists (a batch of ones, as ``torch.tensor`` reads it)."""
    for _ in range(depth):
        value = [value]
    return value


def _unnest(value: Any, depth: int) -> Any:
    for _ in range(depth):
        value = value[0]
    return value


def _entries(m: GaussianMixture, nb: int) -> list[tuple[float, float, float, float, float]]:
    """Each component's covariance entries ``a, b, c`` (``b`` the mean of both triangles, as the
    tensor paths) and mean ``x, y``, of a one-problem 2-D mixture as Python floats."""
    return [
        (c[0][0], 0.5 * (c[0][1] + c[1][0]), c[1][1], x, y)
        for (x, y), (c,) in zip(_unnest(m.loc.tolist(), nb), _unnest(m.block_covariance.tolist(), nb))
    ]


def _log_weights(logits: list[float]) -> list[float] | None:
    """``log_softmax`` of a list (``None`` if no entry is finite)."""
    m = max(logits)
    if not m > -math.inf or m == math.inf:
        return None
    lse = m + math.log(sum(math.exp(v - m) for v in logits))
    return [v - lse for v in logits]


def _lse(values: list[float]) -> float:
    m = max(values)
    if not m > -math.inf:
        return m
    return m + math.log(sum(math.exp(v - m) for v in values))


_LOG_2PI = math.log(2.0 * math.pi)


def _tol(tol: float | None, dtype: torch.dtype) -> float:
    return (1e-9 if dtype == torch.float64 else 1e-5) if tol is None else tol


def _lse0(x: torch.Tensor) -> torch.Tensor:
    """``logsumexp`` over dim 0 (at least one finite entry per column)."""
    m = x.amax(0)
    return exp_shifted(x - m).sum(0).log() + m


def _log_softmax0(x: torch.Tensor) -> torch.Tensor:
    return x - _lse0(x)


def _argmax0(x: torch.Tensor) -> torch.Tensor:
    """``x.argmax(0, keepdim=True)`` for a few rows ``(S x P)`` (the first maximum), row by row
    (ATen's reduction over the leading dimension is slow on CPU)."""
    best, arg = x[0], torch.zeros_like(x[0], dtype=torch.int64)
    for s in range(1, x.shape[0]):
        better = x[s] > best
        best, arg = torch.where(better, x[s], best), arg.masked_fill(better, s)
    return arg.unsqueeze(0)


def _broadcast_batch(human: GaussianMixture, robot: GaussianMixture) -> torch.Size:
    hb, rb = human.batch_shape, robot.batch_shape
    if hb == rb:
        return hb
    try:
        return torch.broadcast_shapes(hb, rb)
    except RuntimeError:
        raise IncompatibleMixturesError(f"batch shapes {tuple(hb)} (human) and {tuple(rb)} (robot) do not broadcast") from None


def _pair_bytes(human: GaussianMixture, robot: GaussianMixture) -> int:
    """Approximate working memory of one problem's pairwise intermediates (S, its factor, Σ_ij)."""
    C = human.num_blocks
    n = human.event_size // C
    elem = torch.finfo(human.dtype).bits // 8
    return human.num_components * robot.num_components * (4 * C * n * n + 4 * C * n) * elem


def _chunked(fn, human, robot, hold, batch: torch.Size, chunk: int) -> ArbitrationResult:  # type: ignore[no-untyped-def]
    """Run ``fn`` over flat chunks of the broadcast batch, indexing views (no broadcast copies)."""
    human, robot = human.expand(batch), robot.expand(batch)
    # a hold keeps its own last dimension (a D-trajectory or a 2-D position; resolve_hold reads it per chunk)
    hold_full = None if hold is None else hold.expand(*batch, hold.shape[-1])
    n = batch.numel()
    out: dict[str, torch.Tensor] = {}
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        if len(batch) == 1:  # a slice: views of the inputs, no copies
            idx: tuple[Any, ...] = (slice(start, stop),)
        else:
            idx = torch.unravel_index(torch.arange(start, stop, device=human.device), batch)
        res = fn(human[idx], robot[idx], None if hold_full is None else hold_full[idx])
        fields = {k: v for k, v in res._asdict().items() if isinstance(v, torch.Tensor)}
        fields.update(logits=res.joint.logits, loc=res.joint.loc, cov=res.joint.block_covariance)
        if not out:  # allocate every output once, then fill it chunk by chunk (no concatenation copy)
            out = {k: v.new_empty((n, *v.shape[1:])) for k, v in fields.items()}
        for k, v in fields.items():
            out[k][start:stop] = v
    full = {k: v.reshape(*batch, *v.shape[1:]) for k, v in out.items()}
    joint = GaussianMixture._raw(full.pop("logits"), full.pop("loc"), full.pop("cov"), None)
    return ArbitrationResult(joint=joint, **full)  # type: ignore[arg-type]
