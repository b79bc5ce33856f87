"""The human beliefs under measurement noise and speeds that the training recordings do not have.

A user's people tracker (lidar clusters, camera boxes) reports positions with errors of
centimetres to decimetres; the ETH/UCY annotations carry about 1 mm (the interpolated UCY tracks)
to a few cm (ETH). For each held-out ETH/UCY scene (eth = ``eth/obsmat.txt``) this loads the
shipped leave-one-scene-out checkpoint (no training), fits the Kalman filter's 2 noise parameters
on the training windows (as ``bench_intent.py`` does), adds independent ``N(0, sigma²)`` noise to
every coordinate of every held-out window, prefix and future alike (the future a tracker would
report; ``--clean-future`` scores against the recorded future instead), and prints, per scene and
noise level, the scores of ``bench_intent.py``: ADE / FDE of the most likely mode, best of K <= 5,
NLL of the future per step, and the coverage of the 39.3 / 86.5 % regions per step (most likely
component and mixture), for the model, the Kalman filter and constant velocity. The noise is
seeded (``--seed``), the same draw for every belief. ``--corr RHO`` makes it correlated in time, as
a tracker's smoothed output is: per coordinate an AR(1) sequence over the window's 20 steps with
step correlation ``RHO`` and the same stationary sd ``sigma``. A tracker also loses people and
confuses them: ``--drop P`` removes each prefix measurement but the last two with probability ``P``
(NaN rows, which every belief here accepts), ``--outliers P`` displaces each prefix measurement
with probability ``P`` by ``N(0, s²)`` per coordinate (``--outlier-sd s``, default 1 m).

``--max-level R`` adds the ablation of the model's noise grid: the same checkpoint with its noise
levels above ``R`` m² removed (everything else as fitted with the full grid), e.g. ``0.016`` for the
grid before 0.3.0 (annotation-noise sd up to 12.6 cm).

Faster (or slower) movers: ``--speeds S ...`` scales every held-out window about its last observed
position by ``S`` before any noise is added (the same path shapes at ``S`` times the speed, as a
cyclist's or a running pedestrian's; ``S = 1`` is the recording). ``--q-levels F ...`` adds the same
checkpoint with its moving GP over the intensities ``q x F`` (``HumanIntentModel.with_intensity_levels``,
uniform prior, nothing refitted).

A track that has just appeared: ``--prefix N`` keeps only the last ``N`` observed points of each
prefix (the earlier ones missing, NaN rows), after the noise and the corruptions.
``--pooled-prior`` adds the same checkpoint with a prior over its noise levels pooled from the
sensor's other tracks (``HumanIntentModel.noise_posterior`` averaged over full prefixes, then
``with_noise_prior``), cross-fitted by track: the windows of every other track (in the order of
first appearance) give the prior of the rest, and the reverse, so no window's prior reads a
position of its own track. Some of those tracks were recorded after the predicted window; a
running tracker has only the ones before it: ``--causal-prior`` adds the same checkpoint with the
prior each window would have had online. Each recording's windows are cut by time into
``--chunks`` equal-count chunks; a chunk's prior pools the full prefixes of the recording's
windows whose last point came before the chunk's first (the first chunk, which has none, keeps
the uniform prior: the cold start). Earlier windows of a window's own track are among them (a
tracker has seen those points too; a window is a new track only in the ``--prefix`` setting).

Usage::

    GSC_DATA_ROOT=/path/to/data python benchmarks/noise_robustness.py
    python benchmarks/noise_robustness.py --scenes zara1 eth --sigmas 0 0.2 --max-level 0.016
    python benchmarks/noise_robustness.py --sigmas 0 --speeds 1 2 3 --q-levels 0.25 1 4 16
"""

from __future__ import annotations

import sys
import time

import torch
from _diagnosis import prepare, scene_parser


def truncated_levels(model, max_level: float):
    """``model`` without its noise levels above ``max_level`` (m²); every fitted value kept."""
    keep = model.level_r <= max_level
    if not bool(keep.any()):
        raise SystemExit(f"--max-level {max_level} removes every noise level of the model ({model.r_levels})")
    return model.with_noise_levels(model.level_r[keep]).eval()


def ar1_noise(obs_shape: torch.Size, fut_shape: torch.Size, dtype: torch.dtype, corr: float, seed: int) -> torch.Tensor:
    """``(n x (T_obs + T) x 2)`` unit-variance noise for the prefix and the future: white (``corr = 0``;
    the prefix's draw first, then the future's) or AR(1) in time with step correlation ``corr``."""
    if not -1.0 < corr < 1.0:
        raise SystemExit(f"--corr must be in (-1, 1), got {corr}")
    g = torch.Generator().manual_seed(seed)
    e = torch.cat([torch.randn(obs_shape, generator=g, dtype=dtype), torch.randn(fut_shape, generator=g, dtype=dtype)], 1)
    if corr == 0.0:
        return e
    out = torch.empty_like(e)
    out[:, 0] = e[:, 0]
    for t in range(1, e.shape[1]):
        out[:, t] = corr * out[:, t - 1] + (1.0 - corr * corr) ** 0.5 * e[:, t]
    return out


def corrupt_prefix(obs: torch.Tensor, drop: float, outliers: float, outlier_sd: float, seed: int) -> torch.Tensor:
    """``obs`` with outliers (probability ``outliers``, displacement ``N(0, outlier_sd²)`` per coordinate)
    and missing rows (probability ``drop``, never the last two); seeded apart from the noise."""
    if not drop and not outliers:
        return obs
    g = torch.Generator().manual_seed(seed + 1)
    u_out = torch.rand(obs.shape[:2], generator=g, dtype=torch.float64)
    jump = outlier_sd * torch.randn(obs.shape, generator=g, dtype=obs.dtype)
    u_drop = torch.rand(obs.shape[:2], generator=g, dtype=torch.float64)
    out = torch.where((u_out < outliers)[..., None], obs + jump, obs)
    missing = u_drop < drop
    missing[:, -2:] = False
    return out.masked_fill(missing[..., None], float("nan"))


def scaled(obs: torch.Tensor, fut: torch.Tensor, speed: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The windows scaled about their last observed position by ``speed`` (the same path shapes,
    ``speed`` times as fast); ``speed = 1`` returns them unchanged."""
    if speed == 1.0:
        return obs, fut
    ref = obs[:, -1:]
    return ref + speed * (obs - ref), ref + speed * (fut - ref)


def person_halves(track_end: torch.Tensor) -> torch.Tensor:
    """``(N,)`` bool: the windows of every other track, in the order of first appearance (a
    window's track is known by where it ends, ``WindowSet.track_end``; unknown ends count alone)."""
    order: dict[object, int] = {}
    keys = [tuple(row) if all(v == v for v in row) else ("window", i) for i, row in enumerate(track_end.tolist())]
    for k in keys:
        order.setdefault(k, len(order))
    return torch.tensor([order[k] % 2 == 0 for k in keys])


def scores_by_part(parts, obs: torch.Tensor, fut: torch.Tensor) -> dict:
    """Per-window scores of the windows ``index`` with ``model`` for each ``(model, index)`` of ``parts``,
    concatenated (in the parts' order)."""
    from bench_intent import evaluate

    out: dict[str, list[torch.Tensor]] = {}
    for model, index in parts:
        for k, v in evaluate(model, obs[index], fut[index]).items():
            out.setdefault(k, []).append(v)
    return {k: torch.cat(v) for k, v in out.items()}


def pooled_prior_scores(model, calib: torch.Tensor, obs: torch.Tensor, fut: torch.Tensor, halves: torch.Tensor) -> dict:
    """Per-window scores of ``model`` with a noise prior pooled from the other half's full prefixes
    ``calib`` (cross-fitted: each half's prior from the other half's tracks)."""
    parts = [(model.with_noise_prior(model.noise_posterior(calib[~h]).mean(0)), h) for h in (halves, ~halves)]
    return scores_by_part(parts, obs, fut)


def causal_prior_scores(
    model, calib: torch.Tensor, obs: torch.Tensor, fut: torch.Tensor, t0: torch.Tensor, recording: torch.Tensor, chunks: int
) -> dict:
    """Per-window scores of ``model`` with the noise prior a running tracker would have had: per
    recording, ``chunks`` chunks by time, each with the prior pooled from the full prefixes
    ``calib`` of the windows whose last point ``t0`` came before the chunk's first (none: uniform)."""
    post = model.noise_posterior(calib)  # N x J_r, every window once
    parts = []
    for r in recording.unique():
        idx = (recording == r).nonzero().squeeze(-1)
        idx = idx[torch.argsort(t0[idx], stable=True)]
        for part in torch.tensor_split(idx, min(chunks, idx.numel())):
            seen = (recording == r) & (t0 < t0[part[0]])
            parts.append((model.with_noise_prior(post[seen].mean(0)) if bool(seen.any()) else model, part))
    return scores_by_part(parts, obs, fut)


def main(argv: list[str] | None = None) -> int:
    p = scene_parser(__doc__)
    p.add_argument("--sigmas", nargs="+", type=float, default=[0.0, 0.05, 0.1, 0.2, 0.3], help="noise sd per coordinate (m)")
    p.add_argument("--max-level", type=float, default=None, help="also the model without its noise levels above this (m²)")
    p.add_argument("--clean-future", action="store_true", help="score against the recorded future (noise on the prefix only)")
    p.add_argument("--corr", type=float, default=0.0, help="step-to-step correlation of the noise (AR(1), 0 = white)")
    p.add_argument("--drop", type=float, default=0.0, help="probability that a prefix measurement (not the last two) is missing")
    p.add_argument("--outliers", type=float, default=0.0, help="probability that a prefix measurement is displaced (a jump)")
    p.add_argument("--outlier-sd", type=float, default=1.0, help="sd of an outlier's displacement per coordinate (m)")
    p.add_argument("--speeds", nargs="+", type=float, default=[1.0], help="scale each window about its last observed position")
    p.add_argument("--q-levels", nargs="+", type=float, default=None, help="also the model over the intensities q x these")
    p.add_argument(
        "--future-intensity",
        choices=("levels", "fitted"),
        default="levels",
        help="the --q-levels model's intensity after the last slot (HumanIntentModel(future_intensity=...))",
    )
    p.add_argument("--prefix", type=int, default=None, help="keep only the last N observed points of each prefix")
    p.add_argument("--pooled-prior", action="store_true", help="also the model with a noise prior pooled from other tracks")
    p.add_argument("--causal-prior", action="store_true", help="also the model with the noise prior pooled from earlier windows")
    p.add_argument("--chunks", type=int, default=10, help="--causal-prior: time chunks per recording (each with its own prior)")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    if args.prefix is not None and args.prefix < 2:
        p.error("--prefix must be >= 2 (a velocity needs two points)")
    if args.chunks < 1:
        p.error("--chunks must be >= 1")
    if any(not s > 0 for s in args.speeds):
        p.error("--speeds must be positive")
    if not (0.0 <= args.drop < 1.0 and 0.0 <= args.outliers <= 1.0 and args.outlier_sd >= 0.0):
        p.error("--drop must be in [0, 1), --outliers in [0, 1], --outlier-sd >= 0")
    root = prepare(args)
    if root is None:
        return 2
    from bench_intent import _quiet, constant_velocity_scores, evaluate

    from gsc_torch.evaluation.calibration import summarise_scores
    from gsc_torch.models import HumanIntentModel, KalmanFilterCV
    from gsc_torch.training import TrajectoryDataModule

    _quiet()
    t_start = time.perf_counter()
    rows: dict[tuple[float, float, str], list[dict[str, float]]] = {}
    names = ["model"] + (["model, levels <= max"] if args.max_level is not None else [])
    names += (["model, q grid"] if args.q_levels is not None else []) + (["model, pooled prior"] if args.pooled_prior else [])
    names += ["model, causal prior"] if args.causal_prior else []
    names += ["Kalman filter", "const. velocity"]
    cols = (("ade", "ADE", 7), ("fde", "FDE", 7), ("min_ade", "minADE", 8), ("min_fde", "minFDE", 8), ("nll", "NLL/st", 8))
    cov = (("ml_cov39", "ML39", 6), ("ml_cov86", "ML86", 6), ("mix_cov39", "mix39", 7), ("mix_cov86", "mix86", 7))
    speed_col = args.speeds != [1.0]
    head = f"{'scene':<7}{'sigma':>6}" + (f"{'speed':>6}" if speed_col else "") + f"  {'belief':<22}"
    head += "".join(f"{h:>{w}}" for _, h, w in cols + cov)

    def line(scene: str, sigma: float, speed: float, name: str, s: dict[str, float]) -> str:
        nums = "".join(f"{s[k]:>{w}.3f}" if k in s else f"{'–':>{w}}" for k, _, w in cols)
        lead = f"{scene:<7}{sigma:>6.2f}" + (f"{speed:>6.2f}" if speed_col else "") + f"  {name:<22}"
        return lead + nums + "".join(f"{100 * s[k]:>{w}.1f}" if k in s else f"{'–':>{w}}" for k, _, w in cov)

    out: list[str] = []
    for scene in args.scenes:
        dm = TrajectoryDataModule(test_scene=scene, data_root=str(root))
        dm.setup("fit")
        model = HumanIntentModel.from_checkpoint(args.checkpoint.format(scene=scene)).eval()
        beliefs = {"model": model}
        if args.max_level is not None:
            beliefs["model, levels <= max"] = truncated_levels(model, args.max_level)
        if args.q_levels is not None:
            beliefs["model, q grid"] = model.with_intensity_levels(args.q_levels, args.future_intensity).eval()
        halves = person_halves(dm.test.track_end)
        kf = KalmanFilterCV(dt=dm.dt)
        kf.fit(dm.train.obs, dm.train.fut)
        beliefs["Kalman filter"] = kf
        for speed in args.speeds:
            obs0, fut0 = scaled(dm.test.obs, dm.test.fut, speed)
            for sigma in args.sigmas:
                noise = sigma * ar1_noise(obs0.shape, fut0.shape, obs0.dtype, args.corr, args.seed)
                obs = corrupt_prefix(obs0 + noise[:, : obs0.shape[1]], args.drop, args.outliers, args.outlier_sd, args.seed)
                calib = obs  # the sensor's full prefixes (the pooled prior's data)
                if args.prefix is not None and args.prefix < obs.shape[1]:
                    obs = obs.clone()
                    obs[:, : obs.shape[1] - args.prefix] = float("nan")
                fut = fut0 if args.clean_future else fut0 + noise[:, obs0.shape[1] :]
                for name in names:
                    if name == "const. velocity":
                        scores = constant_velocity_scores(obs, fut)
                    elif name == "model, pooled prior":
                        scores = pooled_prior_scores(model, calib, obs, fut, halves)
                    elif name == "model, causal prior":
                        assert dm.test.t0 is not None and dm.test.recording is not None
                        scores = causal_prior_scores(model, calib, obs, fut, dm.test.t0, dm.test.recording, args.chunks)
                    else:
                        scores = evaluate(beliefs[name], obs, fut)
                    s = summarise_scores(scores)
                    rows.setdefault((sigma, speed, name), []).append(s)
                    out.append(line(scene, sigma, speed, name, s))
        print(f"... {scene}: {len(dm.test)} held-out windows", file=sys.stderr, flush=True)

    future = "the recorded future" if args.clean_future else "the noisy future (what the tracker reports)"
    kind = "white" if args.corr == 0.0 else f"AR(1) in time, step correlation {args.corr:g}"
    if args.drop:
        kind += f"; {100 * args.drop:g} % of prefix measurements missing"
    if args.outliers:
        kind += f"; {100 * args.outliers:g} % of prefix measurements displaced by N(0, {args.outlier_sd:g}²)"
    if args.prefix is not None:
        kind += f"; only the last {args.prefix} prefix points observed"
    print(
        f"\nHuman beliefs under added measurement noise N(0, sigma²) per coordinate (m; {kind}), prefix and future; scored against {future}"
    )
    print("leave one scene out (eth = eth/obsmat.txt), obs 8 -> 12 at 0.4 s; shipped checkpoints; coverage in % (nominal 39.3 / 86.5)")
    if speed_col:
        print("speed: each window scaled about its last observed position by this factor (before the noise)")
    if args.q_levels is not None:
        after = "each level's own" if args.future_intensity == "levels" else "the fitted q"
        print(
            f"model, q grid: the same checkpoint over the intensities q x {args.q_levels} (uniform prior, nothing refitted; "
            f"after the last slot {after})"
        )
    if args.pooled_prior:
        print("model, pooled prior: the same checkpoint with its noise levels' prior pooled from the other tracks' full prefixes")
    if args.causal_prior:
        print(
            f"model, causal prior: the prior pooled from the windows seen before ({args.chunks} time chunks per recording; "
            "the first chunk uniform)"
        )
    print(head)
    print("-" * len(head))
    print("\n".join(out))
    if len(args.scenes) > 1:
        print("-" * len(head))
        for (sigma, speed, name), ss in sorted(rows.items(), key=lambda kv: (kv[0][1], kv[0][0], names.index(kv[0][2]))):
            keys = set.intersection(*(set(s) for s in ss))
            print(line("avg", sigma, speed, name, {k: sum(s[k] for s in ss) / len(ss) for k in keys}))
    print(f"\n{time.perf_counter() - t_start:.0f} s, torch {torch.__version__}, {torch.get_num_threads()} thread(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
