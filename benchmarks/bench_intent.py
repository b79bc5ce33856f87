"""Benchmark of the human intent model on ETH/UCY, leave one scene out (obs 8 = 3.2 s, predict 12 = 4.8 s).

For each test scene (eth, hotel, univ, zara1, zara2) the model is trained with Lightning on the
other scenes (plus zara3 and uni_examples) and evaluated on every window of the held-out scene:

* ADE / FDE of the most likely mode, best-of-K ADE / FDE (K <= 5, the active modes), mean K,
  NLL of the true future per step (``-log p(flattened future) / 12``, metres), and the
  constant-velocity baseline (last two points) in the same run;
* goal inference on eth and hotel against ``destinations.txt``: each window's true destination
  is the listed destination nearest to where the pedestrian's track ends; the prediction is the
  top goal of the 8-step prefix, (a) with the destinations themselves as the goal set and (b) with
  goals learned by k-means from where that scene's tracks end (transductive), mapped to the
  nearest destination; "prior" is the share of the most common true destination;
* the per-step update time of :class:`~gsc_torch.models.HumanIntentTracker` (B = 1, 4 goals,
  8 observations, 12 ahead; median), and the training time per split.

Usage::

    GSC_DATA_ROOT=/path/to/data python benchmarks/bench_intent.py
    python benchmarks/bench_intent.py --data-root /path/to/data --scenes eth hotel
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings

import torch


def _quiet() -> None:
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\)")
    warnings.filterwarnings("ignore", message=r".*does not have many workers")
    import logging

    for name in ("lightning", "lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.ERROR)


def evaluate(model, obs: torch.Tensor, fut: torch.Tensor, chunk: int = 4096) -> dict[str, float]:
    from gsc_torch.training import constant_velocity, mixture_metrics

    acc: dict[str, list[torch.Tensor]] = {}
    with torch.no_grad():
        for i in range(0, obs.shape[0], chunk):
            o, f = obs[i : i + chunk], fut[i : i + chunk]
            for k, v in mixture_metrics(model.predict(o, f.shape[1]), f).items():
                acc.setdefault(k, []).append(v)
            e = (constant_velocity(o, f.shape[1]) - f).norm(dim=-1)
            acc.setdefault("cv_ade", []).append(e.mean(-1))
            acc.setdefault("cv_fde", []).append(e[:, -1])
    return {k: float(torch.cat(v).mean()) for k, v in acc.items()}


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


def time_update(model, repeats: int = 2000) -> dict[str, float]:
    from gsc_torch.models import HumanIntentTracker

    goals = torch.tensor([[10.0, 0.0], [0.0, 10.0], [-10.0, 0.0], [0.0, -10.0]])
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data-root", default=None, help="folder holding eth_ucy/ (default: $GSC_DATA_ROOT)")
    p.add_argument("--scenes", nargs="+", default=["eth", "hotel", "univ", "zara1", "zara2"])
    p.add_argument("--max-epochs", type=int, default=4, help="L-BFGS steps (epochs) per split")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: leave the default)")
    args = p.parse_args(argv)
    _quiet()
    if args.threads:
        torch.set_num_threads(args.threads)
    from gsc_torch.data import DATA_ROOT_ENV, find_data_root

    root = find_data_root(args.data_root)
    if root is None:
        print(
            f"ETH/UCY data not found: pass --data-root or set {DATA_ROOT_ENV} to the folder that holds eth_ucy/",
            file=sys.stderr,
        )
        return 2
    from gsc_torch.training import TrajectoryDataModule, fit_human_model

    rows, goal_rows, model = [], {}, None
    for scene in args.scenes:
        dm = TrajectoryDataModule(test_scene=scene, data_root=str(root))
        dm.setup("fit")
        model, secs = fit_human_model(dm, max_epochs=args.max_epochs, trainer_kwargs=dict(enable_progress_bar=False))
        r = evaluate(model, dm.test.obs, dm.test.fut)
        r.update(scene=scene, n=len(dm.test), train_s=secs, train_n=len(dm.train))
        rows.append(r)
        if scene in ("eth", "hotel"):
            goal_rows[scene] = goal_inference(model, dm, scene, root)
        print(f"... {scene}: trained on {len(dm.train)} windows in {secs:.1f} s", file=sys.stderr, flush=True)

    cols = ["ade", "fde", "min_ade", "min_fde", "num_modes", "nll", "cv_ade", "cv_fde", "train_s"]
    head = f"{'scene':<7}{'windows':>8}{'ADE':>7}{'FDE':>7}{'minADE':>8}{'minFDE':>8}{'K':>5}{'NLL/step':>9}{'CV ADE':>8}{'CV FDE':>8}{'train s':>8}"
    print("\nHuman intent model, ETH/UCY leave-one-scene-out, obs 8 (3.2 s) -> 12 (4.8 s); metres")
    print("ADE/FDE: most likely mode; minADE/minFDE: best of the K <= 5 active modes; CV: constant velocity")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['scene']:<7}{r['n']:>8}" + "".join(f"{r[c]:>{w}.{2 if c == 'num_modes' else (1 if c == 'train_s' else 3)}f}" for c, w in zip(cols, (7, 7, 8, 8, 5, 9, 8, 8, 8))))
    if len(rows) > 1:
        avg = {c: sum(r[c] for r in rows) / len(rows) for c in cols}
        print("-" * len(head))
        print(f"{'avg':<7}{sum(r['n'] for r in rows):>8}" + "".join(f"{avg[c]:>{w}.{2 if c == 'num_modes' else (1 if c == 'train_s' else 3)}f}" for c, w in zip(cols, (7, 7, 8, 8, 5, 9, 8, 8, 8))))
    if goal_rows:
        print("\nGoal inference from the 8-step prefix against destinations.txt (accuracy of the top goal)")
        print("(given: goal set = destinations.txt; learned: k-means of the scene's track ends, mapped to the nearest")
        print(" destination; prior: share of the most common destination; last columns: prediction with the")
        print(" destinations as goal modes added to the egocentric modes)")
        print(f"{'scene':<7}{'G':>4}{'given':>8}{'learned':>9}{'prior':>8}{'p(fallback)':>13}{'ADE':>7}{'minADE':>8}{'NLL/step':>9}")
        for s, g in goal_rows.items():
            print(
                f"{s:<7}{g['G']:>4}{g['given']:>8.3f}{g['learned']:>9.3f}{g['prior']:>8.3f}{g['fallback']:>13.3f}"
                f"{g['ade_goals']:>7.3f}{g['min_ade_goals']:>8.3f}{g['nll_goals']:>9.3f}"
            )
    if model is not None:
        t = time_update(model)
        print(
            f"\nPer-step update (HumanIntentTracker, B=1, 4 goals, 8 obs, 12 ahead): median {t['update_us']:.0f} us; "
            f"full predict() for comparison: {t['predict_us']:.0f} us"
        )
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    return 0


if __name__ == "__main__":
    sys.exit(main())
