#!/usr/bin/env python
"""What a fused kernel would buy the default arbiter's mode search (issue 8): a probe, not a feature.

Usage (from the repository root, in the project's virtualenv; needs a C++ compiler)::

    python benchmarks/fused_search_probe.py               # B = 16384, 4x4, D = 2, float32 and float64
    python benchmarks/fused_search_probe.py --budget 1    # longer measurements

The eager 2x2 mode search (``gsc_torch.modes``) runs ~30 elementwise tensor passes per iteration
over its points, so at large batches it is memory traffic and, for the small working sets of the
slow points, per-operation overhead. This script builds the same search as one C++ loop over the
points (``torch.utils.cpp_extension.load_inline``, ``-O3``, one thread, nothing vectorised by
hand): the iteration of ``gsc_torch.modes._scalar_search`` (mean-shift for 5 iterations, then the
safeguarded Newton / stretched steps with the same step control and stopping rule) for one 2 x 2
block, in the input's dtype. It swaps it in for the buffered tensor search of
``GSCArbiter()`` and prints, side by side (round-robin, medians, one thread), the coefficient
rule, the default with the tensor search, with the C++ search and with no search at all (the
starts taken as they are: the floor of everything around the search), and how far the
commands of the two defaults are apart (different rounding: the modes agree to the search's
tolerance) and whether they stop alike.

It then times one early (mean-shift) iteration over every start of the default's own search
(the starts and parameters captured from a call): the eager ``gsc_torch.modes._cols_step``
against the same increment written for a compiler (:func:`fused_step`: components unrolled, every
operation elementwise over the points) and compiled by ``torch.compile`` (Inductor, one
vectorised loop), and how far the two increments are apart.

The package ships no compiled code (its install is pure Python: torch, gpytorch, numpy,
lightning); the build here takes ~40 s on first use and is cached by torch. Nothing in
``gsc_torch`` imports this file.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_core import make_problems, time_group, to_torch  # noqa: E402

CPP = r"""
#include <torch/extension.h>
#include <cmath>
#include <vector>
#include <algorithm>

template <typename T>
static void search(const T* X1, const T* X2, const T* LW, const T* M1, const T* M2, const T* P11, const T* P12, const T* P22,
                   const bool* run, int64_t N, int64_t Q, int64_t K, int64_t max_iter, double tol, int64_t newton_after,
                   double lo, double floor_, T* O1, T* O2, T* LP, int64_t* CNT) {
  std::vector<T> lp(K), q1(K), q2(K), e(K);
  const T half = T(0.5);
  for (int64_t i = 0; i < N; ++i) {
    T x1 = X1[i], x2 = X2[i];
    int64_t q = i % Q, count = 0;
    if (run == nullptr || run[i]) {
      T beta = 1;
      for (int64_t it = 1; it <= max_iter; ++it) {
        T m = -INFINITY;
        for (int64_t k = 0; k < K; ++k) {
          int64_t j = k * Q + q;
          T d1 = M1[j] - x1, d2 = M2[j] - x2;
          T a = P11[j] * d1 + P12[j] * d2, b = P12[j] * d1 + P22[j] * d2;
          q1[k] = a; q2[k] = b;
          lp[k] = LW[j] - half * (d1 * a + d2 * b);
          m = std::max(m, lp[k]);
        }
        T tot = 0;
        for (int64_t k = 0; k < K; ++k) { T v = lp[k] - m; e[k] = std::exp(std::max(v, T(lo))) - T(floor_); tot += e[k]; }
        bool late = it > newton_after;
        T a11 = 0, a12 = 0, a22 = 0, g1 = 0, g2 = 0, n11 = 0, n12 = 0, n22 = 0;
        for (int64_t k = 0; k < K; ++k) {
          int64_t j = k * Q + q;
          T r = late ? e[k] / tot : e[k];
          a11 += r * P11[j]; a12 += r * P12[j]; a22 += r * P22[j];
          T r1 = r * q1[k], r2 = r * q2[k];
          g1 += r1; g2 += r2;
          if (late) { n11 += r1 * q1[k]; n12 += r1 * q2[k]; n22 += r2 * q2[k]; }
        }
        T det = a11 * a22 - a12 * a12;
        T s1 = (a22 * g1 - a12 * g2) / det, s2 = (a11 * g2 - a12 * g1) / det;
        T c1 = s1, c2 = s2;
        if (late) {
          T h11 = a11 + g1 * g1 - n11, h12 = a12 + g1 * g2 - n12, h22 = a22 + g2 * g2 - n22;
          T hdet = h11 * h22 - h12 * h12;
          bool nd = h11 > 0 && hdet > 0;
          T damp = std::min(beta, T(1)), stretch = std::max(beta, T(1));
          T t1, t2;
          if (nd) { t1 = (h22 * g1 - h12 * g2) / hdet * damp; t2 = (h11 * g2 - h12 * g1) / hdet * damp; }
          else { t1 = stretch * s1; t2 = stretch * s2; }
          T y1 = x1 + t1, y2 = x2 + t2, tot2 = 0;
          for (int64_t k = 0; k < K; ++k) {
            int64_t j = k * Q + q;
            T d1 = M1[j] - y1, d2 = M2[j] - y2;
            T a = P11[j] * d1 + P12[j] * d2, b = P12[j] * d1 + P22[j] * d2;
            T v = LW[j] - half * (d1 * a + d2 * b) - m;
            tot2 += std::exp(std::max(v, T(lo))) - T(floor_);
          }
          bool climbs = tot2 >= tot;
          if (nd) beta = climbs ? std::min(T(2) * damp, T(1)) : std::max(half * damp, T(1.0 / 1024));
          else beta = climbs ? std::min(T(2) * stretch, T(1024)) : std::max(half * stretch, T(1));
          if (climbs) { c1 = t1; c2 = t2; }
        }
        T n1 = x1 + s1, n2 = x2 + s2;
        bool moved = std::max(std::abs(s1), std::abs(s2)) > T(tol) * (T(1) + std::max(std::abs(n1), std::abs(n2)));
        x1 += c1; x2 += c2; ++count;
        if (!moved) break;
      }
    }
    // log density at the point
    T m = -INFINITY;
    for (int64_t k = 0; k < K; ++k) {
      int64_t j = k * Q + q;
      T d1 = M1[j] - x1, d2 = M2[j] - x2;
      T a = P11[j] * d1 + P12[j] * d2, b = P12[j] * d1 + P22[j] * d2;
      lp[k] = LW[j] - half * (d1 * a + d2 * b); m = std::max(m, lp[k]);
    }
    T tot = 0;
    for (int64_t k = 0; k < K; ++k) { T v = lp[k] - m; tot += std::exp(std::max(v, T(lo))) - T(floor_); }
    O1[i] = x1; O2[i] = x2; LP[i] = std::log(tot) + m - T(1.8378770664093453); CNT[i] = count;
  }
}

std::vector<torch::Tensor> mode_search_2x2(torch::Tensor x1, torch::Tensor x2, torch::Tensor lw, torch::Tensor m1, torch::Tensor m2,
    torch::Tensor p11, torch::Tensor p12, torch::Tensor p22, c10::optional<torch::Tensor> run, int64_t max_iter, double tol,
    int64_t newton_after, double lo, double floor_) {
  auto N = x1.numel(); auto K = lw.size(0); auto Q = lw.size(1);
  auto o1 = torch::empty_like(x1), o2 = torch::empty_like(x2), lp = torch::empty({N}, x1.options());
  auto cnt = torch::empty({N}, x1.options().dtype(torch::kInt64));
  const bool* rp = run.has_value() ? run->data_ptr<bool>() : nullptr;
  AT_DISPATCH_FLOATING_TYPES(x1.scalar_type(), "mode_search_2x2", [&] {
    search<scalar_t>(x1.data_ptr<scalar_t>(), x2.data_ptr<scalar_t>(), lw.data_ptr<scalar_t>(), m1.data_ptr<scalar_t>(), m2.data_ptr<scalar_t>(),
      p11.data_ptr<scalar_t>(), p12.data_ptr<scalar_t>(), p22.data_ptr<scalar_t>(), rp, N, Q, K, max_iter, tol, newton_after, lo, floor_,
      o1.data_ptr<scalar_t>(), o2.data_ptr<scalar_t>(), lp.data_ptr<scalar_t>(), cnt.data_ptr<int64_t>());
  });
  return {o1, o2, lp, cnt};
}
"""


def build():  # type: ignore[no-untyped-def]
    """The compiled extension, or ``None`` with the reason printed (no compiler, no headers)."""
    from torch.utils.cpp_extension import load_inline

    t0 = time.perf_counter()
    try:
        ext = load_inline("gsc_fused_search_probe", cpp_sources=[CPP], functions=["mode_search_2x2"], extra_cflags=["-O3"])
    except Exception as exc:  # noqa: BLE001 - any build failure is a reason to skip
        print(f"skipped: the C++ probe did not build ({type(exc).__name__}: {str(exc).splitlines()[0][:200]})")
        return None
    print(f"# built (or loaded from torch's cache) in {time.perf_counter() - t0:.1f} s")
    return ext


def fused_active_set(ext):  # type: ignore[no-untyped-def]
    """A stand-in for ``gsc_torch._inplace.cols_active_set_`` (same arguments and results)."""
    from gsc_torch.linalg import _EXP_FLOOR_ARG, _exp_floor

    def search(x1, x2, p, gather, *, max_iter, tol, newton_after, run, repeat):  # type: ignore[no-untyped-def]
        if x1.shape[0] != 1:
            raise NotImplementedError("the probe covers one 2 x 2 block (D = 2)")
        lo = _EXP_FLOOR_ARG[x1.dtype]
        cols = lambda t: t.reshape(t.shape[0], -1).contiguous()  # noqa: E731  (k x Q)
        o1, o2, lp, cnt = ext.mode_search_2x2(
            x1.contiguous(),
            x2.contiguous(),
            *(cols(t) for t in p),
            None if run is None else run.contiguous(),
            max_iter,
            tol,
            newton_after,
            lo,
            _exp_floor(x1.dtype, lo),
        )
        return o1, o2, lp, cnt

    return search


def fused_step(x1, x2, lw, m1, m2, p11, p12, p22):  # type: ignore[no-untyped-def]
    """One mean-shift increment of ``gsc_torch.modes._cols_step`` for one 2 x 2 block, written for a
    compiler: the components unrolled (each argument but ``x1, x2 (N)`` a tuple of ``k`` tensors
    ``(N)``), every operation elementwise over the points, so that ``torch.compile`` makes the
    whole iteration one vectorised loop (no ``(k x N)`` intermediates; plain ``exp``)."""
    lps, qs = [], []
    for k in range(len(lw)):
        d1, d2 = m1[k] - x1, m2[k] - x2
        q1, q2 = p11[k] * d1 + p12[k] * d2, p12[k] * d1 + p22[k] * d2
        lps.append(lw[k] - 0.5 * (d1 * q1 + d2 * q2))
        qs.append((q1, q2))
    m = lps[0]
    for lp in lps[1:]:
        m = torch.maximum(m, lp)
    a11 = a12 = a22 = g1 = g2 = torch.zeros_like(x1)
    for k, lp in enumerate(lps):
        e = torch.exp(lp - m)
        a11, a12, a22 = a11 + e * p11[k], a12 + e * p12[k], a22 + e * p22[k]
        g1, g2 = g1 + e * qs[k][0], g2 + e * qs[k][1]
    det = a11 * a22 - a12 * a12
    return (a22 * g1 - a12 * g2) / det, (a11 * g2 - a12 * g1) / det


def iteration_costs(default, h, r, tensor_search, budget: float) -> None:  # type: ignore[no-untyped-def]
    """Time one early (mean-shift) iteration over every start of the default's own search: the
    eager ``_cols_step`` against :func:`fused_step` compiled by ``torch.compile`` (Inductor)."""
    import gsc_torch.modes as modes

    box = {}

    def grab(x1, x2, p, gather, **kw):  # type: ignore[no-untyped-def]
        box.update(x1=x1.clone(), x2=x2.clone(), p=p, repeat=kw["repeat"])
        return tensor_search(x1, x2, p, gather, **kw)

    modes.cols_active_set_ = grab
    try:
        default(h, r)
    finally:
        modes.cols_active_set_ = tensor_search
    x1, x2, R = box["x1"], box["x2"], box["repeat"]
    p = modes._Cols(*(t.repeat(*([1] * (t.dim() - 1)), R).contiguous() for t in box["p"]))  # one column per start
    if x1.shape[0] != 1:
        print("skipped: the fused step covers one 2 x 2 block (D = 2)")
        return
    flat = [x1[0], x2[0], p.lw.unbind(0), *(tuple(t[:, 0].unbind(0)) for t in p[1:])]
    t0 = time.perf_counter()
    try:
        compiled = torch.compile(fused_step, fullgraph=True)
        f1, f2 = compiled(*flat)
    except Exception as exc:  # noqa: BLE001 - no compiler: nothing to compare
        print(f"skipped: torch.compile failed ({type(exc).__name__})")
        return
    built = time.perf_counter() - t0
    e1, e2 = modes._cols_step(x1, x2, p)
    scale = float(torch.maximum(e1.abs(), e2.abs()).max())
    diff = float(torch.maximum((f1 - e1[0]).abs(), (f2 - e2[0]).abs()).max())
    secs = time_group({"eager": lambda: modes._cols_step(x1, x2, p), "fused": lambda: compiled(*flat)}, budget)
    N = x1.shape[-1]
    print(
        f"{str(x1.dtype).split('.')[-1]:8s} {N:>8,d} points x {p.lw.shape[0]} components: eager _cols_step {secs['eager'] * 1e3:.2f} ms,"
        f" torch.compile(fused_step) {secs['fused'] * 1e3:.2f} ms ({secs['eager'] / secs['fused']:.1f}x; {secs['fused'] / N * 1e9:.1f} ns per point;"
        f" built in {built:.0f} s); max |Δ increment| {diff:.1e} of max {scale:.1e}"
    )


def no_search(x1, x2, p, gather, *, max_iter, tol, newton_after, run, repeat):  # type: ignore[no-untyped-def]
    """The starts returned as they are: what the default costs around its search (its floor)."""
    N = x1.shape[-1]
    return x1, x2, x1.new_zeros(N), torch.zeros(N, dtype=torch.int64)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=16384)
    ap.add_argument("--budget", type=float, default=0.5, help="seconds of repeated calls per measurement")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    ext = build()
    if ext is None:
        return 0
    import gsc_torch.modes as modes
    from gsc_torch import GaussianMixture, GSCArbiter

    tensor_search, fused = modes.cols_active_set_, fused_active_set(ext)
    coef, default = GSCArbiter(argmax="coefficient"), GSCArbiter()
    print(f"# torch {torch.__version__}, 1 thread; B = {args.batch}, 4x4 mixtures, D = 2 (bench_core's problems)")
    print(
        f"{'dtype':8s} {'coefficient rule':>17s} {'default, tensor':>16s} {'default, C++':>13s} {'no search':>10s}"
        f" {'÷ coef (tensor / C++ / none)':>29s} {'max |Δ command|':>16s} {'same stops':>10s}"
    )
    hs, rs = make_problems(args.seed, args.batch, 4, 4, 2)
    for dtype in ("float32", "float64"):
        h, r = (GaussianMixture(**to_torch(s, dtype, "dense", False)) for s in (hs, rs))

        def with_search(fn):  # type: ignore[no-untyped-def]
            def call():  # type: ignore[no-untyped-def]
                modes.cols_active_set_ = fn
                try:
                    return default(h, r)
                finally:
                    modes.cols_active_set_ = tensor_search

            return call

        with torch.inference_mode():
            a, b = with_search(tensor_search)(), with_search(fused)()
            fns = {
                "coef": lambda: coef(h, r),
                "tensor": with_search(tensor_search),
                "fused": with_search(fused),
                "none": with_search(no_search),
            }
            secs = time_group(fns, args.budget)
        d = float((a.command - b.command).abs().max())
        same = bool(torch.equal(a.stop, b.stop))
        c = secs["coef"]
        print(
            f"{dtype:8s} {c * 1e3:14.1f} ms {secs['tensor'] * 1e3:13.1f} ms {secs['fused'] * 1e3:10.1f} ms {secs['none'] * 1e3:7.1f} ms"
            f" {secs['tensor'] / c:16.2f} / {secs['fused'] / c:.2f} / {secs['none'] / c:.2f} {d:16.1e} {str(same):>10s}"
        )
    print("\n# one early (mean-shift) iteration over every start of the default's search, eager against compiled")
    for dtype in ("float32", "float64"):
        h, r = (GaussianMixture(**to_torch(s, dtype, "dense", False)) for s in (hs, rs))
        with torch.inference_mode():
            iteration_costs(default, h, r, tensor_search, args.budget)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
