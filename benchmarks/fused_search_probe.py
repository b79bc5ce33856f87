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

It swaps in a second stand-in written in plain torch for a compiler: the same iteration with the
components unrolled and every operation elementwise over the points (:func:`fused_iterations`),
compiled by ``torch.compile(dynamic=True)`` (Inductor: one vectorised loop per call), the early
iterations in one call over every start, then 4 late iterations per call over the points still
moving, compacted between calls. It needs a compiler at run time, not in the package; its first
call compiles (~1-2 min, ~10 s from Inductor's cache).

The package ships no compiled code (its install is pure Python: torch, gpytorch, numpy,
lightning); the C++ build takes ~40 s on first use and is cached by torch (without a compiler
both stand-ins are skipped with the reason). Nothing in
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


def fused_iterations(x1, x2, beta, active, col, p, steps: int, late: bool, tol: float):  # type: ignore[no-untyped-def]
    """``steps`` masked iterations of ``gsc_torch.modes._cols_search`` for one 2 x 2 block: the
    points ``x1, x2 (N)``, each reading the columns ``col (N)`` of the parameters ``p`` (a
    ``modes._Cols``), through the package's traced iteration (``modes._unrolled_advance``: the
    components unrolled, every operation elementwise over the points), so that ``torch.compile``
    makes each iteration one loop. Returns the points, ``beta``, which still move and the
    iterations each took."""
    from gsc_torch import modes

    q = type(p)(*(t[..., col] for t in p))
    y1, y2 = x1[None], x2[None]
    cnt = torch.zeros_like(x1, dtype=torch.int64)
    for _ in range(steps):
        s1, s2, beta, m1, m2 = modes._unrolled_advance(y1, y2, q, beta, late)
        moved = modes._cols_moving(y1 + m1, y2 + m2, m1, m2, tol)
        y1, y2 = torch.where(active, y1 + s1, y1), torch.where(active, y2 + s2, y2)
        cnt = cnt + active
        active = active & moved
    return y1[0], y2[0], beta, active, cnt


def fused_log_prob(x1, x2, col, p):  # type: ignore[no-untyped-def]
    """``gsc_torch.modes._cols_log_prob`` of the points ``x1, x2 (N)`` at the columns ``col`` of ``p``."""
    from gsc_torch import modes

    return modes._cols_log_prob(x1[None], x2[None], type(p)(*(t[..., col] for t in p)))


def inductor_active_set(late_steps: int = 4):  # type: ignore[no-untyped-def]
    """A stand-in for ``gsc_torch._inplace.cols_active_set_`` in plain torch, compiled: the early
    iterations in one call of :func:`fused_iterations` over every point, then ``late_steps`` at a
    time over the points still moving (compacted between calls); ``torch.compile(dynamic=True)``
    (Inductor), so one program serves every working-set size."""
    step = torch.compile(fused_iterations, fullgraph=True, dynamic=True)
    log_prob = torch.compile(fused_log_prob, fullgraph=True, dynamic=True)

    def search(x1, x2, p, gather, *, max_iter, tol, newton_after, run, repeat):  # type: ignore[no-untyped-def]
        if x1.shape[0] != 1:
            raise NotImplementedError("the probe covers one 2 x 2 block (D = 2)")
        N = x1.shape[-1]
        Q = N // repeat
        out1, out2 = x1[0].clone(), x2[0].clone()
        counts = torch.zeros(N, dtype=torch.int64)
        work = torch.arange(N) if run is None else run.nonzero().squeeze(-1)
        w1, w2 = out1[work], out2[work]
        beta, active = torch.ones_like(w1), torch.ones_like(w1, dtype=torch.bool)
        it = 0
        while it < max_iter and work.numel():
            late = it >= newton_after
            steps = min(late_steps if late else newton_after - it, max_iter - it)
            w1, w2, beta, active, cnt = step(w1, w2, beta, active, work % Q, p, steps, late, tol)
            it += steps
            out1[work], out2[work] = w1, w2
            counts.index_add_(0, work, cnt)
            keep = active.nonzero().squeeze(-1)
            work, w1, w2, beta = work[keep], w1[keep], w2[keep], beta[keep]
            active = torch.ones_like(w1, dtype=torch.bool)
        lp = log_prob(out1, out2, torch.arange(N) % Q, p)
        return out1[None], out2[None], lp, counts

    return search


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
    import gsc_torch.modes as modes
    from gsc_torch import GaussianMixture, GSCArbiter

    tensor_search = modes.cols_active_set_
    searches = {"C++": fused_active_set(ext)} if ext is not None else {}
    searches["Inductor"] = inductor_active_set()
    coef, default = GSCArbiter(argmax="coefficient"), GSCArbiter()
    print(f"# torch {torch.__version__}, 1 thread; B = {args.batch}, 4x4 mixtures, D = 2 (bench_core's problems)")
    print("# time per call (median); ÷ coef: that time / the coefficient rule's; Δ: max |command - the tensor search's|")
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
            want = with_search(tensor_search)()
            got, first = {}, {}
            for name, fn in list(searches.items()):
                t0 = time.perf_counter()
                try:
                    got[name] = with_search(fn)()
                except Exception as exc:  # noqa: BLE001 - Inductor without a compiler: skip its column
                    print(f"# {name} search skipped ({type(exc).__name__}: {str(exc).splitlines()[0][:160]})")
                    del searches[name]
                    continue
                first[name] = time.perf_counter() - t0
            fns = {"coef": lambda: coef(h, r), "tensor": with_search(tensor_search)}
            fns.update({name: with_search(fn) for name, fn in searches.items()})
            fns["no search"] = with_search(no_search)
            secs = time_group(fns, args.budget)
        c = secs["coef"]
        parts = [f"coefficient rule {c * 1e3:.1f} ms", f"default: tensor search {secs['tensor'] * 1e3:.1f} ms ({secs['tensor'] / c:.2f})"]
        for name in searches:
            d = float((got[name].command - want.command).abs().max())
            same = "same stops" if torch.equal(got[name].stop, want.stop) else "STOPS DIFFER"
            parts.append(f"{name} {secs[name] * 1e3:.1f} ms ({secs[name] / c:.2f}; Δ {d:.1e}, {same}; first call {first[name]:.0f} s)")
        parts.append(f"no search {secs['no search'] * 1e3:.1f} ms ({secs['no search'] / c:.2f})")
        print(f"{dtype}: " + "; ".join(parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
