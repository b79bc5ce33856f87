#!/usr/bin/env python
"""Speed and memory of the gsc_torch core against a naive per-pair numpy loop (issue 2).

Usage (from the repository root, in the project's virtualenv)::

    python benchmarks/bench_core.py                  # full grid, float32 and float64 (~5-7 min)
    python benchmarks/bench_core.py --quick          # B in {1, 1024}, K in {2x2, 4x4} (< 1 min)
    python benchmarks/bench_core.py --dtype float32 --markdown   # Markdown tables (README)

What is compared, side by side in one process (every time is a median of repeated calls, and the
entries of one table row are sampled round-robin so that load from other processes hits them alike):

* ``naive``: what a researcher writes first -- Python loops over the problem, ``i`` and ``j`` with
  ``np.linalg.inv`` / ``np.linalg.det``: the paper's coefficients ``Z_ij^-1 w_i w_j``, the blended
  means and covariances (Eq. IV.5) and the arg max as the mean of the largest coefficient. It is
  slow, so it is timed on at most 64 problems (8 for the slowest configurations) and its
  per-problem cost is extrapolated to ``B`` (marked ``*``).
* ``construct``: building the human and the robot :class:`gsc_torch.GaussianMixture` with
  ``validate_args=True`` (shape/dtype/finiteness/symmetry checks and the Cholesky factors) -- part
  of what a user pays for every call.
* ``δ-product``: :func:`gsc_torch.delta_product` alone (all ``K_h K_r`` joint components).
* ``GSC coef``: ``GSCArbiter(argmax="coefficient")`` forward (the paper's arg max rule), on
  mixtures built beforehand; ``constr+coef`` adds the construction of both mixtures.
* ``GSC mode``: ``GSCArbiter(argmax="mode")`` forward (mean-shift to the true mode).

``D = 2`` problems have dense 2x2 covariances. ``D = 40`` problems are trajectories of ``T = 20``
waypoints with independent x/y GPs: the structured path (``block_covariance``, 2 blocks of 20x20)
and the dense path (``covariance_matrix`` 40x40 of the same matrices) are both timed; the
``dense÷block`` column is the ratio of their ``constr+coef`` times.

Calls whose single run would take longer than half the per-measurement time budget (``--budget``)
or whose working set would pass ``--max-mib`` are timed on a sub-batch (a power of two) and
extrapolated linearly to ``B`` (marked ``†``; the sub-batches are listed under the table);
``--budget inf`` lifts the time limit. Memory: peak RSS growth of one ``GSCArbiter`` call, measured from ``/proc/self/status``
``VmHWM`` in a fresh subprocess per configuration, for ``B = 16384`` against ``B = 1024``.

Threads: ``--threads`` (default 1) is passed to ``torch.set_num_threads`` and to the BLAS of numpy.
On a shared 2-core machine two OpenMP threads made the batched LAPACK calls 4-100x slower and
erratic whenever another process held a core (barrier spin-waits), so one thread is the
reproducible default; use ``--threads 2`` on an idle machine.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import statistics
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable


def _early_threads(argv: list[str]) -> str:
    """Thread count from argv, set in the environment before numpy/torch load their BLAS."""
    n = "1"
    for i, a in enumerate(argv):
        if a == "--threads" and i + 1 < len(argv):
            n = argv[i + 1]
        elif a.startswith("--threads="):
            n = a.split("=", 1)[1]
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, n)
    return n


_early_threads(sys.argv)

import numpy as np  # noqa: E402
import torch  # noqa: E402

import gsc_torch  # noqa: E402
from gsc_torch import GaussianMixture, GSCArbiter, NumericalWarning, delta_product, load_package  # noqa: E402

T_TRAJ = 20  # D = 2 * T_TRAJ = 40 for the trajectory problems
NP_DTYPES = {"float32": np.float32, "float64": np.float64}
METHODS = ("construct", "delta", "coef", "constr_coef", "mode")


# ---------------------------------------------------------------------------------------- problems
@dataclass
class Side:
    """One belief (human or robot) as numpy arrays, float64."""

    weights: np.ndarray  # B K
    loc: np.ndarray  # B K D (channel-major for trajectories)
    dense_: np.ndarray | None  # B K D D (D = 2; for trajectories built on demand)
    blocks: np.ndarray | None  # B K 2 T T (trajectories only)

    def dense(self, n: int | None = None) -> np.ndarray:
        """Dense ``(n x K x D x D)`` covariances of the first ``n`` problems (all if None)."""
        if self.dense_ is not None:
            return self.dense_[:n]
        assert self.blocks is not None
        blk = self.blocks[:n]
        T = blk.shape[-1]
        out = np.zeros(blk.shape[:2] + (2 * T, 2 * T))
        out[..., :T, :T] = blk[..., 0, :, :]
        out[..., T:, T:] = blk[..., 1, :, :]
        return out


def make_problems(seed: int, B: int, Kh: int, Kr: int, D: int) -> tuple[Side, Side]:
    """``B`` random human/robot problems whose modes roughly agree (as in real shared control).

    Both sides draw their modes from one set of candidate headings per problem (the robot's in a
    shuffled order, with noise), so most problems have agreeing pairs and do not stop.
    """
    rng = np.random.default_rng(seed)
    M = max(Kh, Kr)
    heading = rng.uniform(-math.pi, math.pi, size=(B, M))

    def side(K: int, shuffle: bool) -> Side:
        h = heading[:, rng.permutation(M)[:K]] if shuffle else heading[:, :K]
        h = h + rng.normal(0.0, 0.15, size=(B, K))
        speed = rng.uniform(0.5, 1.5, size=(B, K))
        w = rng.dirichlet(np.ones(K), size=B)
        if D == 2:
            loc = np.stack([speed * np.cos(h), speed * np.sin(h)], -1)
            A = rng.normal(0.0, 0.25, size=(B, K, 2, 2))
            dense = A @ A.swapaxes(-1, -2) + 0.02 * np.eye(2)
            return Side(w, loc, dense, None)
        if D != 2 * T_TRAJ:
            raise ValueError(f"D must be 2 or {2 * T_TRAJ}")
        t = np.linspace(0.0, 1.0, T_TRAJ)
        x = speed[..., None] * np.cos(h)[..., None] * t
        y = speed[..., None] * np.sin(h)[..., None] * t
        loc = np.concatenate([x, y], -1)  # B K 2T, channel-major
        ls = rng.uniform(0.3, 0.6, size=(B, K, 2, 1, 1))
        var = rng.uniform(0.02, 0.1, size=(B, K, 2, 1, 1))
        r2 = (t[:, None] - t[None, :]) ** 2
        blocks = var * np.exp(-0.5 * r2 / ls**2) + (0.05 * var + 1e-3) * np.eye(T_TRAJ)
        return Side(w, loc, None, blocks)

    return side(Kh, False), side(Kr, True)


def to_torch(s: Side, dtype: str, layout: str, unbatched: bool) -> dict[str, torch.Tensor]:
    """Keyword arguments of :class:`GaussianMixture` for one side."""
    npd = NP_DTYPES[dtype]
    pick = (lambda a: a[0]) if unbatched else (lambda a: a)
    cov = s.blocks if layout == "block" else s.dense()
    key = "block_covariance" if layout == "block" else "covariance_matrix"
    return {
        "logits": torch.from_numpy(np.ascontiguousarray(pick(np.log(s.weights)).astype(npd))),
        "loc": torch.from_numpy(np.ascontiguousarray(pick(s.loc).astype(npd))),
        key: torch.from_numpy(np.ascontiguousarray(pick(cov).astype(npd))),
    }


def slice_kwargs(kw: dict[str, torch.Tensor], n: int) -> dict[str, torch.Tensor]:
    return {k: v[:n] for k, v in kw.items()}


# ------------------------------------------------------------------------------- naive reference
def naive_inputs(h: Side, r: Side, n: int, npd: type) -> list[np.ndarray]:
    """What the naive loop takes: weights, means and dense covariances of the first ``n`` problems."""
    return [x.astype(npd) for x in (h.weights[:n], h.loc[:n], h.dense(n), r.weights[:n], r.loc[:n], r.dense(n))]


def naive_arbitrate(
    w_h: np.ndarray, mu_h: np.ndarray, cov_h: np.ndarray, w_r: np.ndarray, mu_r: np.ndarray, cov_r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pair loops with explicit inverses: commands ``(n x D)`` and log evidences ``(n,)``.

    ``det(2 pi S)`` under/overflows in float32 for ``D = 40``; like a first script, it just goes on.
    """
    n, Kh, D = mu_h.shape
    Kr = mu_r.shape[1]
    commands = np.empty((n, D), dtype=mu_h.dtype)
    evidence = np.empty(n, dtype=mu_h.dtype)
    with np.errstate(divide="ignore", over="ignore", under="ignore", invalid="ignore"):
        for b in range(n):
            coef = np.empty((Kh, Kr), dtype=mu_h.dtype)
            means = np.empty((Kh, Kr, D), dtype=mu_h.dtype)
            covs = np.empty((Kh, Kr, D, D), dtype=mu_h.dtype)
            total = 0.0
            for i in range(Kh):
                for j in range(Kr):
                    S = cov_h[b, i] + cov_r[b, j]
                    S_inv = np.linalg.inv(S)
                    diff = mu_h[b, i] - mu_r[b, j]
                    z_inv = np.exp(-0.5 * diff @ S_inv @ diff)  # Z_ij^-1
                    coef[i, j] = z_inv * w_h[b, i] * w_r[b, j]
                    total += coef[i, j] / np.sqrt(np.linalg.det(2.0 * np.pi * S))
                    P_h = np.linalg.inv(cov_h[b, i])
                    P_r = np.linalg.inv(cov_r[b, j])
                    covs[i, j] = np.linalg.inv(P_h + P_r)  # Eq. IV.5
                    means[i, j] = covs[i, j] @ (P_h @ mu_h[b, i] + P_r @ mu_r[b, j])
            i, j = np.unravel_index(np.argmax(coef), coef.shape)
            commands[b] = means[i, j]
            evidence[b] = np.log(total)
    return commands, evidence


# -------------------------------------------------------------------------------------- timing
def time_group(fns: dict[str, Callable[[], Any]], budget_s: float, min_samples: int = 3, max_samples: int = 500) -> dict[str, float]:
    """Median seconds per call of each function, sampled round-robin (side by side).

    Each function gets a warm-up call, then the functions take turns, one sample each (a sample
    is enough calls to last ~2 ms), until ``budget_s`` per function has passed, so a burst of load
    from other processes hits every function of the group alike and their ratios stay meaningful.
    """
    gc.collect()
    number: dict[str, int] = {}
    for k, fn in fns.items():
        t0 = time.perf_counter()
        fn()
        first = time.perf_counter() - t0
        number[k] = max(1, int(2e-3 / max(first, 1e-7)))
        for _ in range(min(number[k], 20)):  # a little more warm-up for the fast calls
            fn()
    samples: dict[str, list[float]] = {k: [] for k in fns}
    total = budget_s * len(fns)
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.perf_counter()
        for it in range(1, max_samples + 1):
            for k, fn in fns.items():
                t0 = time.perf_counter()
                for _ in range(number[k]):
                    fn()
                samples[k].append((time.perf_counter() - t0) / number[k])
            if it >= min_samples and (math.isinf(total) or time.perf_counter() - start >= total):
                break
    finally:
        if was_enabled:
            gc.enable()
    return {k: statistics.median(v) for k, v in samples.items()}


def plan_batch(B: int, per_problem_s: float | None, call_s: float, min_sub: int, cap: int) -> int:
    """Largest power-of-two sub-batch (or ``B``) whose single call fits ``call_s`` and ``cap``."""
    n = min(B, cap)
    if per_problem_s is not None and per_problem_s * n > call_s:
        n = min(n, 2 ** int(math.floor(math.log2(max(call_s / per_problem_s, 1.0)))))
    if n < B:
        n = 2 ** int(math.floor(math.log2(max(n, 1))))
    return max(min(min_sub, B), n)


def make_arbiter(argmax: str, chunk_size: int | None = None) -> GSCArbiter:
    """``GSCArbiter(argmax=...)``; ``chunk_size`` is passed only where the core supports it."""
    if chunk_size is None:
        return GSCArbiter(argmax=argmax)
    try:
        return GSCArbiter(argmax=argmax, chunk_size=chunk_size)  # type: ignore[call-arg]
    except TypeError:
        return GSCArbiter(argmax=argmax)


# ---------------------------------------------------------------------------------------- rows
@dataclass
class Row:
    dtype: str
    B: int
    Kh: int
    Kr: int
    D: int
    layout: str  # "dense" or "block"
    naive_us: float = math.nan  # latency for B problems (extrapolated when naive_n < B)
    naive_n: int = 0
    us: dict[str, float] = field(default_factory=dict)  # latency for B problems, µs
    sub: dict[str, int] = field(default_factory=dict)  # sub-batch used where < B
    check: float = math.nan  # max |command - naive command| over the checked problems
    warnings: int = 0

    @property
    def label(self) -> tuple[str, int, int, int, int, str]:
        return (self.dtype, self.B, self.Kh, self.Kr, self.D, self.layout)


class Bench:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.per_problem: dict[tuple[Any, ...], float] = {}  # (dtype,Kh,Kr,D,layout,method) -> s
        self.naive_pp: dict[tuple[Any, ...], tuple[float, int]] = {}  # (dtype,Kh,Kr,D) -> (s, n)
        self.coef = make_arbiter("coefficient")
        self.mode = make_arbiter("mode")
        self.paper = GSCArbiter(coefficient="paper", argmax="coefficient")

    # cost of one call of each method on kwargs (h, r); mixtures prebuilt where the method allows
    def _fns(self, kh: dict[str, torch.Tensor], kr: dict[str, torch.Tensor]) -> dict[str, Callable[[], Any]]:
        h, r = GaussianMixture(**kh), GaussianMixture(**kr)
        construct = lambda: (GaussianMixture(**kh), GaussianMixture(**kr))  # noqa: E731
        return {
            "construct": construct,
            "delta": lambda: delta_product(h, r),
            "coef": lambda: self.coef(h, r),
            "constr_coef": lambda: self.coef(GaussianMixture(**kh), GaussianMixture(**kr)),
            "mode": lambda: self.mode(h, r),
        }

    def _bytes_per_problem(self, row: Row, method: str) -> int:
        """Rough working-set bytes per problem (to keep a sub-batch inside --max-mib)."""
        elem = 4 if row.dtype == "float32" else 8
        cov = (2 * T_TRAJ * T_TRAJ if row.layout == "block" else row.D * row.D) if row.D > 2 else 4
        K = row.Kh + row.Kr
        inputs = K * (cov + row.D + 1) * elem + K * cov * 8 * (2 if row.layout == "dense" else 1)  # + numpy source
        if method in ("delta",):
            return inputs + 5 * row.Kh * row.Kr * (cov + row.D) * elem
        if method in ("construct", "constr_coef"):
            return inputs + 4 * max(row.Kh, row.Kr) * cov * elem
        return inputs + 2 * min(row.Kh, row.Kr) * (cov + row.D) * elem

    def run_row(self, row: Row) -> Row:
        a = self.args
        call_s = a.budget / 2.0
        cap_bytes = a.max_mib * 2**20
        key = (row.dtype, row.Kh, row.Kr, row.D, row.layout)
        unbatched = row.B == 1
        wcount = 0
        with torch.inference_mode(), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", NumericalWarning)
            # per-problem estimates: from an earlier (smaller) B of the same configuration, or a
            # growing probe (16, 64, 256, ... problems) that stops once a call takes call_s / 4
            missing = [m for m in METHODS if (*key, m) not in self.per_problem]
            if row.B > 1 and missing:
                n0 = min(row.B, a.probe)
                hs, rs = make_problems(a.seed + 1, n0, row.Kh, row.Kr, row.D)
                ph, pr = to_torch(hs, row.dtype, row.layout, False), to_torch(rs, row.dtype, row.layout, False)
                for m in missing:
                    n = min(16, n0)
                    while True:
                        fn = self._fns(slice_kwargs(ph, n), slice_kwargs(pr, n))[m]
                        if n == min(16, n0):
                            fn()  # warm-up
                        t0 = time.perf_counter()
                        fn()
                        sec = time.perf_counter() - t0
                        if sec >= call_s / 4 or n >= n0:
                            break
                        n = min(4 * n, n0)
                    self.per_problem[(*key, m)] = sec / n
            plan = {
                m: (
                    1
                    if unbatched
                    else plan_batch(
                        row.B,
                        self.per_problem.get((*key, m)),
                        call_s,
                        a.min_sub,
                        max(1, cap_bytes // self._bytes_per_problem(row, m)),
                    )
                )
                for m in METHODS
            }
            if not unbatched:  # coef and constr+coef on the same problems: their difference is construction
                plan["coef"] = plan["constr_coef"] = min(plan["coef"], plan["constr_coef"])
            n_data = max(plan.values())
            hs, rs = make_problems(a.seed, n_data, row.Kh, row.Kr, row.D)
            kh, kr = to_torch(hs, row.dtype, row.layout, unbatched), to_torch(rs, row.dtype, row.layout, unbatched)
            # naive loop: per-problem cost on min(B, naive_n) problems, timed in the group of the
            # first row that needs it and shared by block/dense rows and by the larger B
            nkey = (row.dtype, row.Kh, row.Kr, row.D, row.B == 1)
            group: dict[str, Callable[[], Any]] = {}
            if nkey not in self.naive_pp:
                nn = min(row.B, a.naive_n, n_data)
                est = self.naive_pp.get((row.dtype, row.Kh, row.Kr, row.D, True))  # from the B = 1 row
                if est is not None and nn > 8:  # its cost is linear in the problems: 8 are enough
                    nn = max(8, min(nn, 2 ** int(math.floor(math.log2(max(call_s / est[0], 1.0))))))
                nargs = naive_inputs(hs, rs, nn, NP_DTYPES[row.dtype])
                group["naive"] = lambda: naive_arbitrate(*nargs)
            for m in METHODS:  # every entry of a row is measured in the same round-robin group
                n = plan[m]
                fns = self._fns(kh, kr) if unbatched else self._fns(slice_kwargs(kh, n), slice_kwargs(kr, n))
                group[m] = fns[m]
            warnings.simplefilter("ignore", NumericalWarning)
            secs = time_group(group, a.budget)
            warnings.simplefilter("always", NumericalWarning)
            if "naive" in secs:
                self.naive_pp[nkey] = (secs.pop("naive") / nn, nn)
            for m in METHODS:
                n = plan[m]
                sec = secs[m]
                row.us[m] = sec * 1e6 * row.B / n
                if n < row.B:
                    row.sub[m] = n
                if n >= 32:
                    self.per_problem[(*key, m)] = sec / n
            # correctness: the paper's rule in gsc_torch against the naive loop (float64 only)
            nc = min(n_data, 8)
            npd = NP_DTYPES[row.dtype]
            naive_args = naive_inputs(hs, rs, nc, npd)
            if row.dtype == "float64":
                ch, cr = (slice_kwargs(k, nc) for k in (kh, kr)) if not unbatched else (kh, kr)
                out = self.paper(GaussianMixture(**ch), GaussianMixture(**cr))
                cmd = out.command.reshape(-1, row.D).numpy()
                go = ~out.stop.reshape(-1).numpy()
                ref, _ = naive_arbitrate(*naive_args)
                row.check = float(np.abs(cmd - ref)[go].max()) if go.any() else math.nan
            wcount = sum(issubclass(w.category, NumericalWarning) for w in caught)
        row.warnings = wcount
        pp, nn = self.naive_pp[nkey]
        row.naive_us, row.naive_n = pp * row.B * 1e6, nn
        del hs, rs, kh, kr
        gc.collect()
        return row


# ---------------------------------------------------------------------------------------- memory
def _status_kib() -> dict[str, int]:
    with open("/proc/self/status") as f:
        return {l.split(":")[0]: int(l.split()[1]) for l in f if l.startswith("Vm")}


def memory_child(spec: dict[str, Any]) -> dict[str, Any]:
    """Peak RSS growth of one GSCArbiter call (run in a fresh process per configuration)."""
    torch.set_num_threads(int(spec["threads"]))
    B, Kh, Kr, D, layout, dtype = (spec[k] for k in ("B", "Kh", "Kr", "D", "layout", "dtype"))
    hs, rs = make_problems(0, B, Kh, Kr, D)
    kh, kr = to_torch(hs, dtype, layout, False), to_torch(rs, dtype, layout, False)
    del hs, rs
    chunk = spec["chunk"]  # "auto" (core default), "off" (chunk_size=B) or a chunk size
    arb = make_arbiter("coefficient", None if chunk == "auto" else (B if chunk == "off" else int(chunk)))
    has_chunking = "chunk_size" in GSCArbiter.__init__.__code__.co_varnames
    with torch.inference_mode(), warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericalWarning)
        h, r = GaussianMixture(**kh), GaussianMixture(**kr)
        arb(h[:4], r[:4])  # warm-up: libraries, allocator
        gc.collect()
        inputs = sum(t.nbytes for t in (*kh.values(), *kr.values()))
        inputs += sum(t.nbytes for t in (h.block_scale_tril, r.block_scale_tril))
        before = _status_kib()
        try:
            with open("/proc/self/clear_refs", "w") as f:  # resets VmHWM to the current RSS
                f.write("5")
            reset = True
        except OSError:
            reset = False
        base = _status_kib()
        t0 = time.perf_counter()
        out = arb(h, r)
        sec = time.perf_counter() - t0
        after = _status_kib()
    result = sum(t.nbytes for t in (out.command, out.joint.logits, out.joint.loc, out.joint.block_covariance))
    ref = base["VmRSS"] if reset else max(before["VmHWM"], base["VmRSS"])
    return {
        "growth_mib": (after["VmHWM"] - ref) / 1024,
        "result_mib": result / 2**20,
        "inputs_mib": inputs / 2**20,
        "seconds": sec,
        "exact": reset,
        "chunking": has_chunking,
    }


def _memory_run(args: argparse.Namespace, B: int, cfg: tuple[int, int, int, str, str], chunk: str) -> dict[str, Any]:
    Kh, Kr, D, layout, dtype = cfg
    spec = dict(B=B, Kh=Kh, Kr=Kr, D=D, layout=layout, dtype=dtype, chunk=chunk, threads=args.threads)
    cmd = [sys.executable, os.path.abspath(__file__), "--threads", str(args.threads)]
    cmd += ["--_memory-child", json.dumps(spec)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def measure_memory(args: argparse.Namespace, configs: list[tuple[int, int, int, str, str]], modes: tuple[str, ...]) -> list[dict[str, Any]]:
    """``modes``: "auto" (the core's default chunking), "1024" (chunk_size=1024), "off" (chunk_size=B).

    At B = 1024, "1024" and "off" are the same single chunk, so that run is shared.
    """
    rows = []
    for cfg in configs:
        small: dict[str, dict[str, Any]] = {}
        for chunk in modes:
            c1024 = "off" if chunk in ("1024", "off") else chunk
            if c1024 not in small:
                small[c1024] = _memory_run(args, 1024, cfg, c1024)
            res = {1024: small[c1024], 16384: _memory_run(args, 16384, cfg, chunk)}
            Kh, Kr, D, layout, dtype = cfg
            rows.append({"Kh": Kh, "Kr": Kr, "D": D, "layout": layout, "dtype": dtype, "chunk": chunk, "res": res})
            if chunk == "auto" and not res[16384].get("chunking", True):
                break  # no chunk_size in this core: every mode is the same unchunked call
    return rows


# ---------------------------------------------------------------------------------------- output
def fmt(x: float, digits: int = 1) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if x < 100:
        return f"{x:.{digits}f}"
    return f"{x:,.0f}"


def fmt_rate(x: float) -> str:
    if math.isnan(x):
        return "–"
    if x >= 1e6:
        return f"{x / 1e6:.2f}M"
    if x >= 1e3:
        return f"{x / 1e3:.1f}k"
    return f"{x:.0f}"


HEADERS = [
    "dtype",
    "B",
    "K_h×K_r",
    "D",
    "cov",
    "naive µs",
    "construct µs",
    "δ-product µs",
    "GSC coef µs",
    "constr+coef µs",
    "coef prob/s",
    "×naive (c+c)",
    "×naive (coef)",
    "GSC mode µs",
    "mode prob/s",
    "dense÷block",
]
# c+c = constr+coef; ×naive = naive latency / gsc_torch latency


def table_rows(rows: list[Row]) -> list[list[str]]:
    by_label = {r.label: r for r in rows}
    out = []
    for r in rows:
        mark = lambda m: "†" if m in r.sub else ""  # noqa: E731
        cell = lambda m: fmt(r.us.get(m, math.nan)) + mark(m)  # noqa: E731
        rate = lambda m: fmt_rate(r.B / (r.us[m] * 1e-6)) + mark(m)  # noqa: E731
        ratio = "–"
        if r.layout == "dense" and r.D > 2:
            blk = by_label.get((r.dtype, r.B, r.Kh, r.Kr, r.D, "block"))
            if blk is not None:
                ratio = f"{r.us['constr_coef'] / blk.us['constr_coef']:.2f}"
        sp = lambda m: (lambda x: f"{x:,.1f}" if x < 100 else f"{x:,.0f}")(r.naive_us / r.us[m])  # noqa: E731
        out.append(
            [
                r.dtype,
                str(r.B),
                f"{r.Kh}×{r.Kr}",
                str(r.D),
                r.layout if r.D > 2 else "dense",
                fmt(r.naive_us) + ("*" if r.naive_n < r.B else ""),
                cell("construct"),
                cell("delta"),
                cell("coef"),
                cell("constr_coef"),
                rate("coef"),
                sp("constr_coef"),
                sp("coef"),
                cell("mode"),
                rate("mode"),
                ratio,
            ]
        )
    return out


def render(headers: list[str], body: list[list[str]], markdown: bool) -> str:
    if markdown:
        align = "|" + "|".join("---:" if i >= 5 else "---" for i in range(len(headers))) + "|"
        lines = ["| " + " | ".join(headers) + " |", align]
        lines += ["| " + " | ".join(b) + " |" for b in body]
        return "\n".join(lines)
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(headers)]
    line = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, widths))  # noqa: E731
    return "\n".join([line(headers), line(["-" * w for w in widths])] + [line(b) for b in body])


def memory_table(mem: list[dict[str, Any]], markdown: bool) -> str:
    headers = [
        "dtype",
        "K_h×K_r",
        "D",
        "cov",
        "chunking",
        "inputs MiB (16384)",
        "result MiB (16384)",
        "peak growth MiB B=1024",
        "peak growth MiB B=16384",
        "growth ratio",
        "s (16384)",
    ]
    body = []
    for m in mem:
        a, b = m["res"][1024], m["res"][16384]
        if "error" in a or "error" in b:
            body.append(
                [m["dtype"], f"{m['Kh']}×{m['Kr']}", str(m["D"]), m["layout"], m["chunk"]]
                + ["error: " + (a.get("error") or b.get("error"))]
                + ["–"] * 5
            )
            continue
        exact = "" if a["exact"] and b["exact"] else " (≥)"
        chunk = {"auto": "default" if b["chunking"] else "none in core", "off": "off (chunk_size=B)"}.get(
            m["chunk"], f"chunk_size={m['chunk']}"
        )
        body.append(
            [
                m["dtype"],
                f"{m['Kh']}×{m['Kr']}",
                str(m["D"]),
                m["layout"],
                chunk,
                f"{b['inputs_mib']:.0f}",
                f"{b['result_mib']:.0f}",
                f"{a['growth_mib']:.0f}{exact}",
                f"{b['growth_mib']:.0f}{exact}",
                f"{b['growth_mib'] / max(a['growth_mib'], 1.0):.1f}",
                f"{b['seconds']:.2f}",
            ]
        )
    return render(headers, body, markdown)


# ------------------------------------------------------------------------- anchors (issue 8)
def soa_closed_form(h: dict[str, torch.Tensor], r: dict[str, torch.Tensor]) -> torch.Tensor:
    """What a user writes for ``D = 2`` in plain torch: structure of arrays, closed-form 2x2.

    Exact ("normalized") coefficients of every pair, the arg max pair's blended mean; no stops,
    no validation, no mode search. ``h``/``r``: keyword arguments of :class:`GaussianMixture`.
    """
    ha, hb, _, hc = h["covariance_matrix"].flatten(-2).unbind(-1)
    ra, rb, _, rc = r["covariance_matrix"].flatten(-2).unbind(-1)
    a = ha.unsqueeze(-1) + ra.unsqueeze(-2)  # ... Kh Kr
    b = hb.unsqueeze(-1) + rb.unsqueeze(-2)
    c = hc.unsqueeze(-1) + rc.unsqueeze(-2)
    hx, hy = h["loc"].unbind(-1)
    rx, ry = r["loc"].unbind(-1)
    dx, dy = hx.unsqueeze(-1) - rx.unsqueeze(-2), hy.unsqueeze(-1) - ry.unsqueeze(-2)
    l11 = a.sqrt()
    l21 = b / l11
    l22 = (c - l21 * l21).sqrt()
    z1 = dx / l11
    z2 = (dy - l21 * z1) / l22
    logc = (
        torch.log_softmax(h["logits"], -1).unsqueeze(-1)
        + torch.log_softmax(r["logits"], -1).unsqueeze(-2)
        - 0.5 * (z1 * z1 + z2 * z2)
        - torch.log(l11 * l22)
    )
    best = logc.flatten(-2).argmax(-1, keepdim=True)
    pick = lambda t: t.flatten(-2).gather(-1, best).squeeze(-1)  # noqa: E731
    # blended mean of the best pair: μ_r + Σ_r S^{-1} Δ with S^{-1} Δ = L^{-T} z
    x2 = pick(z2) / pick(l22)
    x1 = (pick(z1) - pick(l21) * x2) / pick(l11)
    kr = best.squeeze(-1) % rx.shape[-1]
    g = lambda t: t.gather(-1, kr.unsqueeze(-1)).squeeze(-1)  # noqa: E731
    sx, sy = g(ra) * x1 + g(rb) * x2, g(rb) * x1 + g(rc) * x2
    return torch.stack([g(rx) + sx, g(ry) + sy], -1)


def _compiled_default() -> Callable[..., Any] | None:
    try:
        return torch.compile(GSCArbiter(), fullgraph=True)
    except Exception:  # pragma: no cover - torch without inductor
        return None


def _add_compiled(group: dict[str, Callable[[], Any]], h: GaussianMixture, r: GaussianMixture, where: str) -> None:
    """Time ``torch.compile(GSCArbiter(), fullgraph=True)`` on ``h, r`` in ``group`` as ``compiled``."""
    t0 = time.perf_counter()
    compiled = _compiled_default()
    if compiled is not None:
        compiled(h, r)
        group["compiled"] = lambda: compiled(h, r)
        print(f"#   torch.compile(GSCArbiter(), fullgraph=True){where}: {time.perf_counter() - t0:.1f} s to compile", flush=True)


def anchors(args: argparse.Namespace) -> None:
    """The issue-8 figures, each beside its anchor, measured side by side (round-robin) in one run."""
    from gsc_torch.modes import find_modes

    print("\n# anchors (issue 8): every figure beside the simple alternative it must beat, one run, medians", flush=True)
    lines: list[list[str]] = []

    def add(config: str, what: str, sec: float, B: int, anchor: str, ratio: float) -> None:
        lines.append([config, what, fmt(sec * 1e6), fmt_rate(B / sec), anchor, f"{ratio:.2f}"])

    with torch.inference_mode(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # jitter notices on random problems; inductor deprecations
        # B = 1 latency, 2x2, D = 2, float64, mixtures prebuilt
        hs, rs = make_problems(args.seed, 1, 2, 2, 2)
        kh, kr = to_torch(hs, "float64", "dense", True), to_torch(rs, "float64", "dense", True)
        h, r = GaussianMixture(**kh), GaussianMixture(**kr)
        nargs = naive_inputs(hs, rs, 1, np.float64)
        coef, default = GSCArbiter(argmax="coefficient"), GSCArbiter()
        group: dict[str, Callable[[], Any]] = {
            "naive": lambda: naive_arbitrate(*nargs),
            "soa": lambda: soa_closed_form(kh, kr),
            "construct": lambda: (GaussianMixture(**kh), GaussianMixture(**kr)),
            "coef": lambda: coef(h, r),
            "default": lambda: default(h, r),
        }
        if not args.no_compile:
            _add_compiled(group, h, r, "")
            program = torch.export.export(default, (h, r)).module()
            group["exported"] = lambda: program(h, r)
        if args.aoti:
            import tempfile

            t0 = time.perf_counter()
            hold = torch.zeros(2, dtype=torch.float64)
            with tempfile.TemporaryDirectory() as tmp:
                path = default.export_package(os.path.join(tmp, "gsc.pt2"), h, r, hold)
                package = torch._inductor.aoti_load_package(path)
                flat_package = load_package(path)  # the same package, without torch's pytree wrapper
            print(f"#   AOTInductor package built and loaded in {time.perf_counter() - t0:.1f} s", flush=True)
            flat = flat_package.flat_inputs(h, r, hold)
            same = all(torch.equal(a, b) for a, b in zip(flat_package.run(flat), torch.utils._pytree.tree_leaves(package(h, r, hold))))
            print(f"#   load_package (no pytree wrapper, fast={flat_package.fast}): the pytree route's tensors: {same}", flush=True)
            group["aoti"] = lambda: package(h, r, hold)
            group["aoti_result"] = lambda: flat_package(h, r, hold)
            group["aoti_flat"] = lambda: flat_package.run(flat)
        secs = time_group(group, args.budget)
        cfg = "float64 B=1 2×2 D=2"
        nv = secs["naive"]
        add(cfg, "naive numpy loop (paper rule)", nv, 1, "naive", 1.0)
        add(cfg, "SoA closed form, plain torch", secs["soa"], 1, "naive", secs["soa"] / nv)
        add(cfg, "validated construction (both)", secs["construct"], 1, "naive", secs["construct"] / nv)
        add(cfg, "GSCArbiter(argmax='coefficient')", secs["coef"], 1, "naive", secs["coef"] / nv)
        add(cfg, "GSCArbiter() default, eager", secs["default"], 1, "naive", secs["default"] / nv)
        for key, name in (
            ("compiled", "default, torch.compile fullgraph"),
            ("exported", "default, torch.export module"),
            ("aoti", "default, AOTInductor package"),
            ("aoti_result", "same package, gsc_torch.load_package"),
            ("aoti_flat", "same package, load_package(...).run(flat)"),
        ):
            if key in secs:
                add(cfg, name, secs[key], 1, "naive", secs[key] / nv)

        # throughput, D = 2, 4x4, B = 16384, float32
        B = 16384 if not args.quick else 4096
        hs, rs = make_problems(args.seed, B, 4, 4, 2)
        kh, kr = to_torch(hs, "float32", "dense", False), to_torch(rs, "float32", "dense", False)
        h, r = GaussianMixture(**kh), GaussianMixture(**kr)
        group = {"soa": lambda: soa_closed_form(kh, kr), "coef": lambda: coef(h, r), "default": lambda: default(h, r)}
        if not args.no_compile:  # traced, the search is a while_loop over every point until the slowest one stops
            _add_compiled(group, h, r, f" at B={B}")
        secs = time_group(group, args.budget)
        cfg = f"float32 B={B} 4×4 D=2"
        add(cfg, "SoA closed form, plain torch", secs["soa"], B, "SoA", 1.0)
        add(cfg, "GSCArbiter(argmax='coefficient')", secs["coef"], B, "SoA", secs["coef"] / secs["soa"])
        add(cfg, "GSCArbiter() default", secs["default"], B, "coef", secs["default"] / secs["coef"])
        if "compiled" in secs:
            add(cfg, "default, torch.compile fullgraph", secs["compiled"], B, "coef", secs["compiled"] / secs["coef"])
        res = find_modes(coef(h, r).joint)
        it2 = res.point_iterations.double()
        iters_d2 = _iterations_line(cfg, it2)

        # D = 40 (2 blocks of 20x20), 4x4, B = 1024, float32
        B = 1024 if not args.quick else 256
        hs, rs = make_problems(args.seed, B, 4, 4, 2 * T_TRAJ)
        kh, kr = to_torch(hs, "float32", "block", False), to_torch(rs, "float32", "block", False)
        h, r = GaussianMixture(**kh), GaussianMixture(**kr)
        hc, rc = kh["block_covariance"], kr["block_covariance"]
        secs = time_group(
            {
                "chol": lambda: torch.linalg.cholesky_ex(hc.unsqueeze(-4) + rc.unsqueeze(-5)),
                "coef": lambda: coef(h, r),
                "default": lambda: default(h, r),
                "construct": lambda: (GaussianMixture(**kh), GaussianMixture(**kr)),
            },
            args.budget,
        )
        cfg = f"float32 B={B} 4×4 D=40 block"
        add(cfg, "block Cholesky of the pair sums alone", secs["chol"], B, "chol", 1.0)
        add(cfg, "GSCArbiter(argmax='coefficient')", secs["coef"], B, "chol", secs["coef"] / secs["chol"])
        add(cfg, "GSCArbiter() default", secs["default"], B, "chol", secs["default"] / secs["chol"])
        add(cfg, "validated construction (both)", secs["construct"], B, "chol", secs["construct"] / secs["chol"])
        res = find_modes(coef(h, r).joint)
        it40 = res.point_iterations.double()
        iters_d40 = _iterations_line(cfg, it40)
    headers = ["problem", "what", "µs", "prob/s", "anchor", "÷ anchor"]
    print(render(headers, lines, args.markdown))
    print(iters_d2)
    print(iters_d40)
    print("÷ anchor = this time / the anchor's time in the same round-robin group (below 1 = faster).")


# ---------------------------------------------------------------------------------------- main
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="B in {1, 1024}, K in {2x2, 4x4}, short budgets (< 1 min)")
    p.add_argument("--dtype", choices=["float32", "float64", "both"], default="both")
    p.add_argument("--markdown", action="store_true", help="print Markdown tables (for benchmarks/README.md)")
    p.add_argument("--threads", type=int, default=1, help="torch / BLAS threads (default 1, see module doc)")
    p.add_argument(
        "--budget",
        type=float,
        default=None,
        help="seconds of repeated calls per measurement (default 0.5; 0.1 with --quick); "
        "inf = no time-based sub-batches (--max-mib still applies)",
    )
    p.add_argument("--naive-n", type=int, default=None, help="problems the naive loop is timed on (default 64; 8 with --quick)")
    p.add_argument("--max-mib", type=int, default=1024, help="working-set cap per measurement in MiB (larger batches are sub-batched)")
    p.add_argument("--no-memory", action="store_true", help="skip the peak-RSS measurements")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--anchors-only", action="store_true", help="only the issue-8 anchor table (~1-2 min)")
    p.add_argument("--no-anchors", action="store_true", help="skip the issue-8 anchor table")
    p.add_argument("--no-compile", action="store_true", help="anchors without torch.compile / torch.export")
    p.add_argument("--aoti", action="store_true", help="anchors: also build and time an AOTInductor package")
    p.add_argument("--_memory-child", dest="memory_child", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    a.budget = a.budget if a.budget is not None else (0.1 if a.quick else 0.5)
    a.naive_n = a.naive_n or (8 if a.quick else 64)
    a.probe = 1024
    a.min_sub = 16 if a.quick else 32
    return a


def _iterations_line(cfg: str, it: torch.Tensor, cap: int = 100) -> str:
    """The mode search's iterations per start, summarised (``it``: float64 counts)."""
    return (
        f"{cfg}: mean-shift iterations per start: median {it.median():.0f}, mean {it.mean():.1f}, "
        f"max {int(it.max())}, at the cap ({cap}) {(it >= cap).double().mean():.2%}"
    )


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.memory_child is not None:
        print(json.dumps(memory_child(json.loads(args.memory_child))))
        return
    torch.set_num_threads(args.threads)
    dtypes = ["float32", "float64"] if args.dtype == "both" else [args.dtype]
    Bs = [1, 1024] if args.quick else [1, 1024, 16384]
    Ks = [(2, 2), (4, 4)] if args.quick else [(2, 2), (4, 4), (8, 8)]
    grid = [(dt, K, D, lay) for dt in dtypes for K in Ks for D, lay in ((2, "dense"), (40, "block"), (40, "dense"))]
    cmd = "python benchmarks/bench_core.py " + " ".join(sys.argv[1:] if argv is None else argv)
    print(f"# {cmd.strip()}")
    print(
        f"# gsc_torch {gsc_torch.__version__}, torch {torch.__version__}, numpy {np.__version__}, "
        f"{torch.get_num_threads()} thread(s), {os.cpu_count()} CPU(s); budget {args.budget:g} s/measurement",
        flush=True,
    )
    t_start = time.perf_counter()
    if not args.no_anchors:
        anchors(args)
        if args.anchors_only:
            print(f"\n# total {time.perf_counter() - t_start:.0f} s")
            return
    bench = Bench(args)
    rows: list[Row] = []
    for dt, (Kh, Kr), D, lay in grid:
        for B in Bs:  # ascending: a larger B reuses the per-problem cost measured at a smaller one
            r = bench.run_row(Row(dt, B, Kh, Kr, D, lay))
            rows.append(r)
            print(
                f"#   {dt} B={B} K={Kh}x{Kr} D={D} {lay}: constr+coef {fmt(r.us['constr_coef'])} µs "
                f"({time.perf_counter() - t_start:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
    order = {d: i for i, d in enumerate(dtypes)}
    rows.sort(key=lambda r: (order[r.dtype], r.D, r.B, r.Kh, r.layout != "block"))
    print()
    print(render(HEADERS, table_rows(rows), args.markdown))
    print()
    sizes = {f"{r.dtype} {r.Kh}×{r.Kr} D={r.D}": r.naive_n for r in rows if r.B > 1}
    print("µs = median latency of one call for all B problems; prob/s = B / latency; c+c = constr+coef; ×naive = naive µs / gsc_torch µs.")
    print(
        "* naive loop timed on n problems and extrapolated per problem; n = 1 for B = 1, else "
        + ", ".join(f"{k}: {v}" for k, v in sizes.items())
    )
    short = {"construct": "construct", "delta": "δ", "coef": "coef", "constr_coef": "c+c", "mode": "mode"}
    subs = [
        f"{r.dtype} B={r.B} {r.Kh}×{r.Kr} D={r.D} {r.layout}: " + ", ".join(f"{short[m]} {n}" for m, n in r.sub.items())
        for r in rows
        if r.sub
    ]
    if subs:
        print("† timed on a sub-batch of that many problems and extrapolated linearly to B:")
        for line in subs:
            print(f"    {line}")
    checks = [r.check for r in rows if not math.isnan(r.check)]
    if checks:
        print(
            f"check: GSCArbiter(coefficient='paper', argmax='coefficient') vs the naive loop, float64, up to 8 "
            f"problems per row: max |Δ command| = {max(checks):.2e}"
        )
    nw = sum(r.warnings for r in rows)
    if nw:
        print(f"NumericalWarning (Cholesky jitter) raised {nw} time(s) in the first calls of the rows")
    if not args.no_memory:
        if args.quick:
            configs, modes = [(8, 8, 2, "dense", "float32")], ("auto",)
        else:
            configs, modes = [(8, 8, 2, "dense", "float32"), (2, 2, 40, "block", "float32")], ("auto", "1024", "off")
        elapsed = time.perf_counter() - t_start
        print(f"\n# peak RSS growth of one GSCArbiter(argmax='coefficient') call ({elapsed:.0f} s)", flush=True)
        print(memory_table(measure_memory(args, configs, modes), args.markdown))
        print()
        print(
            "growth = VmHWM during the call - VmRSS before it (VmHWM reset through /proc/self/clear_refs; "
            "(≥) = reset unavailable, a lower bound); inputs and their Cholesky factors are allocated before."
        )
    print(f"\n# total {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
