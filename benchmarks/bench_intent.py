"""Benchmark of the human intent model on ETH/UCY, leave one scene out (obs 8 = 3.2 s, predict 12 = 4.8 s).

For each test scene (eth, hotel, univ, zara1, zara2) the model is trained with Lightning on the
other scenes (plus zara3 and uni_examples) and evaluated on every window of the held-out scene:

* for the model and two baselines on the same windows, a nearly-constant-velocity Kalman filter
  (:class:`~gsc_torch.models.KalmanFilterCV`, its two noise parameters fitted on the training
  scenes by maximum likelihood of the futures given the prefixes) and constant velocity (last
  two points): ADE / FDE of the most likely mode, best-of-K ADE / FDE (K <= 5), NLL of the true
  future per step (``-log p(flattened future) / 12``), and the per-step coverage of the 39 % and
  86 % regions (1-sigma / 2-sigma masses of a 2-D Gaussian) of the most likely component ("ML")
  and of the mixture's highest-density region ("mix", Monte Carlo), from
  :mod:`gsc_torch.evaluation.calibration`; a reliability diagram (PNG, ``--plot``);
* (``--goals``) goal inference on eth and hotel against ``destinations.txt``: each window's true destination
  is the listed destination nearest to where the pedestrian's track ends; the prediction is the
  top goal of the 8-step prefix, (a) with the destinations themselves as the goal set and (b) with
  goals learned by k-means from where that scene's tracks end (transductive), mapped to the
  nearest destination; "prior" is the share of the most common true destination;
* the per-step update time of :class:`~gsc_torch.models.HumanIntentTracker` (B = 1, 4 goals,
  8 observations, 12 ahead; median), and the training time per split.

Usage::

    GSC_DATA_ROOT=/path/to/data python benchmarks/bench_intent.py
    python benchmarks/bench_intent.py --data-root /path/to/data --scenes eth hotel

With eth among the scenes, the eth split's model and Kalman filter are also scored on every window
of ``processed/biwi_eth.txt`` (the file the published ETH/UCY tables use), printed below the table.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch


def _quiet() -> None:
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\)")
    warnings.filterwarnings("ignore", message=r".*does not have many workers")
    import logging

    for name in ("lightning", "lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.ERROR)


def evaluate(model, obs: torch.Tensor, fut: torch.Tensor, chunk: int = 2048, seed: int = 0) -> dict[str, torch.Tensor]:
    """Per-window scores (:func:`~gsc_torch.evaluation.calibration.trajectory_scores`), concatenated."""
    from gsc_torch.evaluation.calibration import trajectory_scores

    g = torch.Generator().manual_seed(seed)
    acc: dict[str, list[torch.Tensor]] = {}
    with torch.no_grad():
        for i in range(0, obs.shape[0], chunk):
            o, f = obs[i : i + chunk], fut[i : i + chunk]
            for k, v in trajectory_scores(model.predict(o, f.shape[1]), f, generator=g).items():
                acc.setdefault(k, []).append(v)
    return {k: torch.cat(v) for k, v in acc.items()}


def constant_velocity_scores(obs: torch.Tensor, fut: torch.Tensor) -> dict[str, torch.Tensor]:
    from gsc_torch.training import constant_velocity

    e = (constant_velocity(obs, fut.shape[1]) - fut).norm(dim=-1)
    return {"ade": e.mean(-1), "fde": e[:, -1], "min_ade": e.mean(-1), "min_fde": e[:, -1]}


def biwi_eth_windows(root, obs_len: int, horizon: int, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Every window of ``eth_ucy/processed/biwi_eth.txt`` read at 0.4 s per row (as published tables do)."""
    from gsc_torch.data import extract_windows, read_eth_ucy

    rec = read_eth_ucy(Path(root) / "eth_ucy" / "processed" / "biwi_eth.txt", seconds_per_frame=0.04, name="eth/biwi_eth")
    w = extract_windows(rec, obs_len, horizon, dt)
    return w.obs.to(torch.float64), w.fut.to(torch.float64)


def goal_inference(model, dm, scene: str, root) -> dict[str, float]:
    from gsc_torch.data import load_destinations

    dest = torch.as_tensor(load_destinations(scene, root), dtype=torch.float64)
    te = dm.test
    true = torch.cdist(te.track_end, dest).argmin(-1)
    with torch.no_grad():
        post = model.goal_log_posterior(te.obs, dest)
        pred_a = post[:, :-1].argmax(-1)
        goals = model.fit_scene_goals(scene, dm_endpoints(dm, scene, root), num_goals=6)
        post_b = model.goal_log_posterior(te.obs, goals, goal_prior=model.scene_goals[scene][1].exp())
        pred_b = torch.cdist(goals[post_b[:, :-1].argmax(-1)], dest).argmin(-1)
    prior = float(torch.bincount(true, minlength=dest.shape[0]).max()) / len(true)
    from gsc_torch.training import mixture_metrics

    with torch.no_grad():
        mg = mixture_metrics(model.predict(te.obs, te.fut.shape[1], dest), te.fut)
    return {
        "ade_goals": float(mg["ade"].mean()),
        "min_ade_goals": float(mg["min_ade"].mean()),
        "nll_goals": float(mg["nll"].mean()),
        "given": float((pred_a == true).double().mean()),
        "learned": float((pred_b == true).double().mean()),
        "prior": prior,
        "G": int(dest.shape[0]),
        "fallback": float(post[:, -1].exp().mean()),
    }


def dm_endpoints(dm, scene: str, root) -> torch.Tensor:
    from gsc_torch.data import load_scene

    return torch.tensor([tr.xy[-1].tolist() for r in load_scene(scene, root) for tr in r.tracks.values()], dtype=torch.float64)


def time_update(model, repeats: int = 2000, with_goals: bool = True) -> dict[str, float]:
    from gsc_torch.models import HumanIntentTracker

    goals = torch.tensor([[10.0, 0.0], [0.0, 10.0], [-10.0, 0.0], [0.0, -10.0]]) if with_goals else None
    tr = HumanIntentTracker(model, num_agents=1, goals=goals)
    pos = torch.zeros(1, 2)
    step = torch.tensor([[0.5, 0.1]])
    times = []
    with torch.no_grad():
        for i in range(repeats + 20):
            pos = pos + step
            t0 = time.perf_counter()
            tr.update(pos)
            if i >= 20:
                times.append(time.perf_counter() - t0)
        obs = torch.cumsum(step.expand(8, 2), 0)[None]
        full = []
        for i in range(200):
            t0 = time.perf_counter()
            model.predict(obs, 12, goals)
            full.append(time.perf_counter() - t0)
    return {"update_us": 1e6 * statistics.median(times), "predict_us": 1e6 * statistics.median(full)}


def time_batched(model, agents: int, repeats: int = 20) -> float:
    """Median seconds of one tracker update for ``agents`` walkers at once (no goals)."""
    from gsc_torch.models import HumanIntentTracker

    g = torch.Generator().manual_seed(0)
    velocity = torch.randn(agents, 2, generator=g)
    pos = torch.randn(agents, 2, generator=g) * 10
    tr = HumanIntentTracker(model, num_agents=agents)
    times = []
    with torch.no_grad():
        for i in range(repeats + 10):  # the first 8 fill the window
            pos = pos + 0.4 * velocity + 0.02 * torch.randn(agents, 2, generator=g)
            t0 = time.perf_counter()
            tr.update(pos)
            if i >= 10:
                times.append(time.perf_counter() - t0)
    return statistics.median(times)


def print_update_times(model) -> None:
    """The tracker's per-step update at B = 1, without goals (the shipped checkpoints) and with 4,
    and its throughput for many agents at once."""
    print()
    for with_goals in (False, True):
        t = time_update(model, with_goals=with_goals)
        print(
            f"Per-step update (HumanIntentTracker, B=1, {'4 goals' if with_goals else 'no goals'}, 8 obs, 12 ahead): "
            f"median {t['update_us']:.0f} us; full predict() for comparison: {t['predict_us']:.0f} us"
        )
    for agents in (256, 4096):
        sec = time_batched(model, agents)
        print(f"Batched update (HumanIntentTracker, B={agents}, no goals): median {1e3 * sec:.1f} ms, {agents / sec:,.0f} agents/s")


def per_step_rows(model, obs: torch.Tensor, levels: torch.Tensor, nominal=(0.3935, 0.8647)) -> dict[str, list[float]]:
    """Coverage of the ML component's regions per horizon step, for all windows and split by the base
    speed (slow: below the model's ``min_speed``, where the walker mostly stands): the diagnosis of
    where the regions are too wide (``--per-step``)."""
    with torch.no_grad():
        slow = model.frame(obs).speed < model.min_speed
    out: dict[str, list[float]] = {}
    for name, sel in (("all", torch.ones_like(slow)), ("slow", slow), ("moving", ~slow)):
        if bool(sel.any()):
            for p in nominal:
                out[f"{name} {round(100 * p)}"] = [float(x) for x in (levels[sel] <= p).to(torch.float64).mean(0)]
    out["share slow"] = [float(slow.to(torch.float64).mean())]
    return out


COLS = [
    ("ade", "ADE", 7),
    ("fde", "FDE", 7),
    ("min_ade", "minADE", 8),
    ("min_fde", "minFDE", 8),
    ("nll", "NLL/st", 8),
    ("ml_cov39", "ML39", 6),
    ("ml_cov86", "ML86", 6),
    ("mix_cov39", "mix39", 6),
    ("mix_cov86", "mix86", 6),
]


def _row(label: str, r: dict[str, float]) -> str:
    cells = []
    for key, _, w in COLS:
        v = r.get(key)
        if v is None:
            cells.append(f"{'-':>{w}}")
        elif key.startswith(("ml_", "mix_")):
            cells.append(f"{100 * v:>{w}.1f}")
        else:
            cells.append(f"{v:>{w}.3f}")
    return f"{label:<16}" + "".join(cells)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data-root", default=None, help="folder holding eth_ucy/ (default: $GSC_DATA_ROOT)")
    p.add_argument("--scenes", nargs="+", default=["eth", "hotel", "univ", "zara1", "zara2"])
    p.add_argument("--max-epochs", type=int, default=1, help="L-BFGS steps (epochs) per split")
    p.add_argument("--lbfgs-max-iter", type=int, default=100, help="L-BFGS iterations per step (mode stage)")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: leave the default)")
    p.add_argument("--plot", default="runs/bench_intent/reliability.png", help="reliability diagram PNG ('' = none)")
    p.add_argument("--goals", action="store_true", help="also run goal inference on eth and hotel")
    p.add_argument(
        "--model",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="HumanIntentModel or training (HumanIntentLightningModule) arguments (YAML values), e.g. num_modes=3 kmeans_weighting=unit_speed",
    )
    p.add_argument("--per-step", action="store_true", help="also print the ML component's coverage per horizon step (all / slow / moving)")
    p.add_argument("--no-biwi", action="store_true", help="skip eth on processed/biwi_eth.txt (reported beside eth = obsmat)")
    p.add_argument(
        "--tracker-only",
        metavar="CKPT",
        help="only time the online tracker's per-step update with this checkpoint (no data, no training)",
    )
    args = p.parse_args(argv)
    import yaml

    model_args = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.model)}
    _quiet()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.tracker_only:
        from gsc_torch.models import HumanIntentModel

        print_update_times(HumanIntentModel.from_checkpoint(args.tracker_only))
        print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
        return 0
    from gsc_torch.data import DATA_ROOT_ENV, find_data_root

    root = find_data_root(args.data_root)
    if root is None:
        print(
            f"ETH/UCY data not found: pass --data-root or set {DATA_ROOT_ENV} to the folder that holds eth_ucy/",
            file=sys.stderr,
        )
        return 2
    from gsc_torch.evaluation.calibration import reliability_curve, summarise_scores
    from gsc_torch.models import KalmanFilterCV
    from gsc_torch.training import TrajectoryDataModule, train_human_model

    t_start = time.perf_counter()
    table: dict[str, dict[str, dict[str, float]]] = {}
    pooled: dict[str, list[torch.Tensor]] = {}
    goal_rows, model, kf_params = {}, None, {}
    steps: dict[str, dict[str, list[float]]] = {}
    biwi: dict[str, dict[str, float]] | None = None
    for scene in args.scenes:
        dm = TrajectoryDataModule(test_scene=scene, data_root=str(root))
        dm.setup("fit")
        model, secs = train_human_model(
            dm,
            max_epochs=args.max_epochs,
            lbfgs_max_iter=args.lbfgs_max_iter,
            trainer_kwargs=dict(enable_progress_bar=False),
            **model_args,
        )
        sm = evaluate(model, dm.test.obs, dm.test.fut)
        kf = KalmanFilterCV(dt=dm.dt)
        t0 = time.perf_counter()
        kf.fit(dm.train.obs, dm.train.fut)
        kf_secs = time.perf_counter() - t0
        kf_params[scene] = (float(kf.q.detach()), float(kf.r.detach()))
        sk = evaluate(kf, dm.test.obs, dm.test.fut)
        sc = constant_velocity_scores(dm.test.obs, dm.test.fut)
        table[scene] = {
            "model": {**summarise_scores(sm), "train_s": secs, "n": len(dm.test)},
            "kalman": {**summarise_scores(sk), "train_s": kf_secs},
            "cv": summarise_scores(sc),
        }
        for name, s_ in (("model mixture", sm["mix_level"]), ("model ML comp.", sm["ml_level"]), ("Kalman filter", sk["ml_level"])):
            pooled.setdefault(name, []).append(s_.reshape(-1))
        if scene == "eth" and not args.no_biwi:  # the published tables' file, same model and filter
            obs_b, fut_b = biwi_eth_windows(root, dm.obs_len, dm.horizon, dm.dt)
            biwi = {
                "model": {**summarise_scores(evaluate(model, obs_b, fut_b)), "n": len(obs_b)},
                "kalman": summarise_scores(evaluate(kf, obs_b, fut_b)),
                "cv": summarise_scores(constant_velocity_scores(obs_b, fut_b)),
            }
        if args.per_step:
            steps[scene] = per_step_rows(model, dm.test.obs, sm["ml_level"])
        if args.goals and scene in ("eth", "hotel"):
            goal_rows[scene] = goal_inference(model, dm, scene, root)
        print(
            f"... {scene}: {len(dm.train)} training windows, model {secs:.1f} s, Kalman filter {kf_secs:.1f} s", file=sys.stderr, flush=True
        )

    print("\nHuman intent beliefs, ETH/UCY leave-one-scene-out (eth = eth/obsmat.txt), obs 8 (3.2 s) -> 12 (4.8 s); metres")
    print("ADE/FDE: most likely mode; minADE/minFDE: best of the K <= 5 active modes; NLL/st: -log p(future) / 12;")
    print("ML39/ML86: % of true positions (per step) inside the 39 % / 86 % ellipse of the most likely component;")
    print("mix39/mix86: inside the mixture's 39 % / 86 % highest-density region (nominal 39.3 / 86.5)")
    head = f"{'scene / belief':<16}" + "".join(f"{h:>{w}}" for _, h, w in COLS)
    print(head)
    print("-" * len(head))
    names = {"model": "gsc_torch", "kalman": "Kalman filter", "cv": "const. velocity"}
    for scene, rows in table.items():
        for key, label in names.items():
            print(_row(f"{scene} {label}" if key == "model" else f"  {label}", rows[key]))
    if len(table) > 1:
        print("-" * len(head))
        for key, label in names.items():
            keys = set.intersection(*(set(r[key]) for r in table.values()))
            avg = {k: sum(r[key][k] for r in table.values()) / len(table) for k in keys}
            print(_row(f"avg {label}", avg))
    if biwi is not None:
        print("-" * len(head))
        print("eth with processed/biwi_eth.txt (the file published ETH/UCY tables use; it runs ~1.67x too fast), eth split's model:")
        for key, label in names.items():
            print(_row(f"biwi {label}" if key == "model" else f"  {label}", biwi[key]))
    print(
        "\nKalman filter noise fitted per split (q m^2/s^3, r m^2): " + ", ".join(f"{s} {q:.4f}/{r:.2e}" for s, (q, r) in kf_params.items())
    )
    print("model training s per split: " + ", ".join(f"{s} {r['model']['train_s']:.1f}" for s, r in table.items()))
    if args.plot:
        from gsc_torch.evaluation.calibration import plot_reliability

        curves = {name: reliability_curve(torch.cat(v)) for name, v in pooled.items()}
        out = plot_reliability(curves, args.plot, title="ETH/UCY leave-one-scene-out, per-step HDR coverage")
        print(f"reliability diagram: {out}")
    if steps:
        print("\nML component coverage per horizon step (%, nominal 39.3 / 86.5); slow = base speed below min_speed")
        for scene, rows in steps.items():
            print(f"{scene}: {100 * rows['share slow'][0]:.0f} % of windows slow")
            for name, v in rows.items():
                if name != "share slow":
                    print(f"  {name:<10}" + "".join(f"{100 * x:6.1f}" for x in v))
    if goal_rows:
        print("\nGoal inference from the 8-step prefix against destinations.txt (accuracy of the top goal)")
        print(f"{'scene':<7}{'G':>4}{'given':>8}{'learned':>9}{'prior':>8}{'p(fallback)':>13}{'ADE':>7}{'minADE':>8}{'NLL/step':>9}")
        for s, g in goal_rows.items():
            print(
                f"{s:<7}{g['G']:>4}{g['given']:>8.3f}{g['learned']:>9.3f}{g['prior']:>8.3f}{g['fallback']:>13.3f}"
                f"{g['ade_goals']:>7.3f}{g['min_ade_goals']:>8.3f}{g['nll_goals']:>9.3f}"
            )
    if model is not None:
        print_update_times(model)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; wall {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
