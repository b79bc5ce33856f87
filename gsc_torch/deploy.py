"""The deployed arbiter: an AOTInductor package of :meth:`GSCArbiter.export_package`, run on flat tensors.

``torch._inductor.aoti_load_package(path)`` returns a callable that, on every call, parses the
package's call spec, flattens ``(human, robot, hold)`` with torch's pytree utilities and rebuilds
the :class:`ArbitrationResult` from the flat outputs; for one small problem that wrapper takes
about as long as the compiled program itself. :func:`load_package` returns a
:class:`PackagedArbiter` whose :meth:`~PackagedArbiter.run` hands a list of tensors straight to
the package's loader (the call a C++ program makes) and whose ``__call__`` builds the inputs and
the result directly, with the same tensors as the pytree route.

Example:
    >>> import torch
    >>> from gsc_torch import GaussianMixture, GSCArbiter
    >>> from gsc_torch.deploy import load_package
    >>> eye = 0.05 * torch.eye(2, dtype=torch.float64).expand(2, 2, 2)
    >>> means = torch.tensor([[-1.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    >>> human = GaussianMixture(torch.tensor([0.8, 0.2], dtype=torch.float64).log(), means, eye)
    >>> robot = GaussianMixture(torch.tensor([0.4, 0.6], dtype=torch.float64).log(), means, eye)
    >>> hold = torch.zeros(2, dtype=torch.float64)
    >>> arbiter = load_package(GSCArbiter().export_package("gsc.pt2", human, robot, hold))  # doctest: +SKIP
    >>> arbiter(human, robot, hold).command  # an ArbitrationResult, as eagerly  # doctest: +SKIP
    >>> flat = arbiter.flat_inputs(human, robot, hold)  # once; refill these tensors in place  # doctest: +SKIP
    >>> command, *_ = arbiter.run(flat)  # the flat outputs, in PACKAGE_OUTPUTS order  # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import torch
import torch.utils._pytree as pytree

from .arbitration import ArbitrationResult
from .mixture import GaussianMixture

__all__ = ["PACKAGE_INPUTS", "PACKAGE_OUTPUTS", "PackagedArbiter", "input_signature", "load_package"]

PACKAGE_INPUTS = (
    "human.logits",
    "human.loc",
    "human.block_covariance",
    "human.block_scale_tril",
    "robot.logits",
    "robot.loc",
    "robot.block_covariance",
    "robot.block_scale_tril",
    "hold",
)
"""The flat inputs of a package of :meth:`GSCArbiter.export_package`, in order."""

PACKAGE_OUTPUTS = (
    "command",
    "joint.logits",
    "joint.loc",
    "joint.block_covariance",
    "joint.block_scale_tril",
    "stop",
    "pruned_mass",
    "pairs",
    "log_evidence",
    "agreement",
)
"""The flat outputs of such a package, in order (the :class:`ArbitrationResult` fields, the joint
mixture's four tensors in place of ``joint``)."""


def _expected_specs() -> tuple[pytree.TreeSpec, pytree.TreeSpec]:
    """The call spec that :data:`PACKAGE_INPUTS` / :data:`PACKAGE_OUTPUTS` describe."""
    t = torch.zeros(())
    gm = GaussianMixture._raw(t, t, t, t)
    in_spec = pytree.tree_structure(((gm, gm, t), {}))
    out_spec = pytree.tree_structure(ArbitrationResult(t, gm, t, t, t, t, t))
    return in_spec, out_spec


def input_signature(human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor) -> str:
    """The shapes, dtypes and strides of the flat inputs (:data:`PACKAGE_INPUTS`) as JSON, stored in a package's metadata."""
    flat = PackagedArbiter.flat_inputs(human, robot, hold)
    return json.dumps([[list(t.shape), str(t.dtype).removeprefix("torch."), list(t.stride())] for t in flat])


class PackagedArbiter:
    """A loaded AOTInductor package of an arbiter, callable without torch's pytree wrapper.

    Build it with :func:`load_package` (or wrap the result of
    ``torch._inductor.aoti_load_package``). The package runs for inputs of the shapes, dtypes,
    strides and device of the example inputs it was exported with (:meth:`flat_inputs` of the
    example: contiguous tensors here). Torch's own wrapper does not check them, and other
    shapes, dtypes or strides give wrong numbers rather than errors (torch 2.13), so this class
    checks every input against the signature :meth:`GSCArbiter.export_package` stores in the
    package (shape, dtype, strides; ``ValueError`` naming the input) before each call
    (``run(inputs, check=False)`` skips it on inputs known to be right; a package without the
    signature is run unchecked, with a warning at load). Validate values (finite, positive
    definite) first, as for any traced program.

    * :meth:`run` takes the flat input tensors in :data:`PACKAGE_INPUTS` order and returns the
      flat outputs in :data:`PACKAGE_OUTPUTS` order: the fastest route from Python, and the same
      call, with the same order, as ``torch::inductor::AOTIModelPackageLoader::run`` in C++.
    * ``__call__(human, robot, hold)`` returns the :class:`ArbitrationResult`, with the same
      tensors as ``aoti_load_package(path)(human, robot, hold)``.

    :meth:`run` uses the ``loader`` attribute of torch's loaded package (the
    ``torch._C._aoti.AOTIModelPackageLoader`` binding of the C++ loader; torch 2.13). Where a torch
    version lacks it, a :class:`UserWarning` says so and every call goes through the package's own
    pytree wrapper instead: the same results, at its speed. A package whose call spec is not that
    of :meth:`GSCArbiter.export_package` (a package of another module) raises ``ValueError``.
    """

    def __init__(self, model: Callable[..., Any]) -> None:
        self.model = model
        self.fast = False
        #: ``(shape, dtype, stride)`` of every flat input, from the package (``None``: not stored, not checked)
        self.signature: list[tuple[tuple[int, ...], torch.dtype, tuple[int, ...]]] | None = None
        loader = getattr(model, "loader", None)
        if loader is None or not hasattr(loader, "run") or not hasattr(loader, "get_call_spec"):
            warnings.warn(
                "PackagedArbiter: this torch's loaded package has no loader.run; calls go through the package's pytree wrapper (slower)",
                UserWarning,
                stacklevel=2,
            )
            return
        spec = loader.get_call_spec()
        if (pytree.treespec_loads(spec[0]), pytree.treespec_loads(spec[1])) != _expected_specs():
            raise ValueError(
                "not a package of GSCArbiter.export_package: its call spec is not (human, robot, hold) -> ArbitrationResult "
                "with every field a tensor; call it through torch._inductor.aoti_load_package"
            )
        self._run: Callable[[Sequence[torch.Tensor]], list[torch.Tensor]] = loader.run
        self.fast = True
        meta = loader.get_metadata() if hasattr(loader, "get_metadata") else {}
        if "gsc_torch.inputs" in meta:
            self.signature = [(tuple(sh), getattr(torch, dt), tuple(st)) for sh, dt, st in json.loads(meta["gsc_torch.inputs"])]
        else:
            warnings.warn("PackagedArbiter: the package stores no input signature; its inputs are not checked", UserWarning, stacklevel=2)

    @staticmethod
    def flat_inputs(human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor) -> list[torch.Tensor]:
        """``(human, robot, hold)`` as the flat list :meth:`run` takes (:data:`PACKAGE_INPUTS`)."""
        return [
            human.logits,
            human.loc,
            human.block_covariance,
            human.block_scale_tril,
            robot.logits,
            robot.loc,
            robot.block_covariance,
            robot.block_scale_tril,
            hold,
        ]

    @staticmethod
    def result(outputs: Sequence[torch.Tensor]) -> ArbitrationResult:
        """The :class:`ArbitrationResult` of :meth:`run`'s flat outputs (:data:`PACKAGE_OUTPUTS`)."""
        command, logits, loc, cov, tril, stop, pruned, pairs, log_evidence, agreement = outputs
        return ArbitrationResult(command, GaussianMixture._raw(logits, loc, cov, tril), stop, pruned, pairs, log_evidence, agreement)

    def check(self, inputs: Sequence[torch.Tensor]) -> None:
        """Raise ``ValueError`` naming the first flat input whose shape, dtype or strides differ from
        the package's example (a no-op for a package without a stored signature)."""
        sig = self.signature
        if sig is None:
            return
        if len(inputs) != len(sig):
            raise ValueError(f"the package takes {len(sig)} flat inputs {PACKAGE_INPUTS}, got {len(inputs)}")
        for name, t, (shape, dtype, stride) in zip(PACKAGE_INPUTS, inputs, sig):
            if not isinstance(t, torch.Tensor):
                raise ValueError(f"package input {name!r}: expected a tensor, got {type(t).__name__}")
            if t.shape != shape or t.dtype != dtype or t.stride() != stride:
                raise ValueError(
                    f"package input {name!r}: expected a {shape} {dtype} tensor with strides {stride} (the exported example), "
                    f"got {tuple(t.shape)} {t.dtype} with strides {t.stride()}; export a package for these inputs, "
                    "or build them the way the example was built"
                )

    def run(self, inputs: Sequence[torch.Tensor], check: bool = True) -> list[torch.Tensor]:
        """The package on flat tensors: :data:`PACKAGE_INPUTS` in, :data:`PACKAGE_OUTPUTS` out
        (``check``: the inputs against the package's signature, :meth:`check`)."""
        if check:
            self.check(inputs)
        if self.fast:
            return self._run(inputs)
        h, r = GaussianMixture._raw(*inputs[0:4]), GaussianMixture._raw(*inputs[4:8])
        return list(pytree.tree_leaves(self.model(h, r, inputs[8])))

    def __call__(self, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor) -> ArbitrationResult:
        flat = self.flat_inputs(human, robot, hold)
        self.check(flat)
        if not self.fast:
            return self.model(human, robot, hold)  # type: ignore[no-any-return]
        return self.result(self._run(flat))

    def __repr__(self) -> str:
        return f"PackagedArbiter(fast={self.fast})"


def load_package(path: str | os.PathLike[str]) -> PackagedArbiter:
    """Load a package of :meth:`GSCArbiter.export_package` for calls without the pytree wrapper."""
    return PackagedArbiter(torch._inductor.aoti_load_package(os.fspath(path)))
