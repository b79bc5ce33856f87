"""``gsc-predict``: a trained human model on a log — what it predicts, written down and drawn.

Usage::

    gsc-predict --model checkpoints/human_loo_zara1.pt --log lab.csv --unit_scale 0.001 \\
        --columns '{t: stamp, agent: id, x: px, y: py}' --out runs/pred/lab.ndjson --plot_agents '[3, 7]'

The log is read like ``gsc-eval``'s ``logs:`` (:class:`~gsc_torch.data.logs.LogSpec`: any
format, units, resampled onto the model's ``dt``); every window of ``obs_len`` observed points
(every ``stride`` points of each track) gets the model's prediction of the next ``horizon``
points, one JSON object per line (ndjson):

``recording, agent, t0``
    where and when (``t0``: time of the last observation, s).
``dt, horizon``
    the waypoints' spacing (s) and count ``T``.
``observed``
    ``[[x, y] x obs_len]`` what the model saw (m).
``future``
    ``[[x, y] x T]`` what the agent then did, where the log has it, else null.
``weights``
    ``[K]`` the modes' weights (pruned modes have weight 0 and are left out).
``means``
    ``[K][T][2]`` each mode's mean path (m).
``cov``
    ``[K][2][T][T]`` each mode's covariance over time, per channel (x, then y; the channels are
    independent).

``--plot_agents`` draws, for each chosen agent, its middle window: the observed path, each
mode's mean (opacity = weight) with 1σ and 2σ ellipses at every waypoint, and the recorded future.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import torch

__all__ = ["predict_log", "read_predictions", "main"]


def predict_log(
    model: str,
    log: str,
    out: str = "predictions.ndjson",
    format: str = "auto",
    unit_scale: float = 1.0,
    time_scale: float = 1.0,
    columns: dict[str, str] | None = None,
    reader: dict[str, Any] | None = None,
    obs_len: int = 8,
    horizon: int = 12,
    dt: float = 0.4,
    stride: int = 1,
    max_gap: float | None = None,
    plot_agents: Sequence[str | int] | None = None,
    plot_dir: str | None = None,
    q_levels: list[float] | None = None,
    future_intensity: str | None = None,
    noise_prior: list[float] | str | None = None,
) -> dict[str, Any]:
    """Predict every window of ``log`` with the human model checkpoint ``model``; write ``out``.

    Args:
        model: a human intent model checkpoint (``gsc-train``'s output).
        log: the log (any format ``read_log`` reads; a glob is not accepted here).
        out: the ndjson file to write (atomically; its folder is created).
        format, unit_scale, time_scale, reader: as :class:`~gsc_torch.data.logs.LogSpec`;
            ``columns`` is the CSV reader's column mapping (a shortcut for ``reader.columns``).
        obs_len, horizon, dt: the window layout the model predicts with.
        stride: points between window starts of one track.
        max_gap: the longest gap bridged when resampling (s; default ``2 dt``).
        plot_agents: agent ids to draw (numbers or strings; PNG, into ``plot_dir``, default ``out``'s folder).
        q_levels: run the model over the intensity grid ``q x q_levels`` (``HumanCheckpoint``).
        future_intensity: with ``q_levels``, ``"levels"`` or ``"fitted"`` (``HumanCheckpoint``).
        noise_prior: prior weights over the model's noise levels (``HumanCheckpoint``), or
            ``"pooled"``: the sensor's prior estimated from this log, the average posterior over
            the levels of its windows' prefixes (every window, its own included, informs every
            prediction: an offline estimate; the result's ``noise_prior`` holds it).

    Returns:
        ``{"out": path, "windows": n, "agents": m, "plots": [...], "noise_prior": weights}``
        (``noise_prior``: the prior over the noise levels the model predicted with, ``None`` if
        uniform).
    """
    from ..data import extract_windows
    from ..data.logs import LogSpec, load_logs
    from ..io import atomic_write
    from .intent import HumanCheckpoint

    for k, v, lo in (("obs_len", obs_len, 2), ("horizon", horizon, 1), ("stride", stride, 1)):
        if not isinstance(v, int) or v < lo:
            raise ValueError(f"{k} must be an int >= {lo}, got {v!r}")
    if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    rd = dict(reader or {})
    if columns:
        rd["columns"] = dict(columns)
    spec = LogSpec(path=str(log), format=format, unit_scale=unit_scale, time_scale=time_scale, reader=rd)
    ((rec, summary),) = load_logs([spec], dt, max_gap=max_gap)
    pooled = isinstance(noise_prior, str)
    if pooled and noise_prior != "pooled":
        raise ValueError(f"noise_prior must be a list of weights (one per noise level) or 'pooled', got {noise_prior!r}")
    given = None if pooled or noise_prior is None else [float(x) for x in noise_prior]
    human = HumanCheckpoint(model, q_levels=q_levels, future_intensity=future_intensity, noise_prior=given)
    w = extract_windows(rec, obs_len, horizon, dt, stride=stride, dtype=torch.float64)
    if len(w) == 0:
        raise ValueError(
            f"{log}: no window of {obs_len} + {horizon} points at dt = {dt} s ({summary.tracks_out} tracks after resampling, "
            f"{summary.gaps_split} gaps split): the tracks are too short or too gappy"
        )
    if pooled:
        with torch.no_grad():
            post = torch.cat([human.model.noise_posterior(w.obs[i : i + 8192]) for i in range(0, len(w), 8192)])
        human.model = human.model.with_noise_prior(post.mean(0).clamp_min(torch.finfo(torch.float64).tiny))
    lines = []
    with torch.no_grad():
        for i0 in range(0, len(w), 2048):
            sl = slice(i0, i0 + 2048)
            gm = human.predict(w.obs[sl], horizon=horizon)
            weights = gm.weights
            T = horizon
            means = gm.loc.reshape(*gm.loc.shape[:-1], 2, T).transpose(-1, -2)  # B K T 2
            cov = gm.block_covariance  # B K 2 T T
            for j in range(weights.shape[0]):
                keep = (weights[j] > 0) & torch.isfinite(gm.logits[j])
                i = i0 + j
                lines.append(
                    json.dumps(
                        {
                            "recording": rec.name,
                            "agent": w.agent_ids[i],
                            "t0": round(float(w.t0[i]), 6),
                            "dt": dt,
                            "horizon": T,
                            "observed": w.obs[i].tolist(),
                            "future": w.fut[i].tolist(),
                            "weights": weights[j][keep].tolist(),
                            "means": means[j][keep].tolist(),
                            "cov": cov[j][keep].tolist(),
                        }
                    )
                )
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, "\n".join(lines) + "\n")
    plots = []
    if plot_agents:
        folder = Path(plot_dir) if plot_dir else path.parent
        folder.mkdir(parents=True, exist_ok=True)
        recs = read_predictions(path)
        for agent in map(str, plot_agents):
            mine = [r for r in recs if r["agent"] == agent]
            if not mine:
                raise ValueError(
                    f"--plot_agents: agent {agent!r} has no window in {log} (agents: {sorted({r['agent'] for r in recs})[:10]} ...)"
                )
            plots.append(str(_plot(mine[len(mine) // 2], folder / f"agent_{agent}.png")))
    prior = human.model.noise_prior
    return {"out": str(path), "windows": len(lines), "agents": len(set(w.agent_ids)), "plots": plots, "noise_prior": prior}


def read_predictions(path: str | Path) -> list[dict[str, Any]]:
    """The records of a ``gsc-predict`` file (a bad line is a named error)."""
    out = []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}:{n}: not a prediction record ({e.msg})") from None
    return out


def _plot(r: dict[str, Any], path: Path) -> Path:
    from matplotlib.patches import Ellipse

    from .plots import plt, save_figure  # pyplot with the Agg backend set

    fig, ax = plt.subplots(figsize=(7.0, 6.0))
    obs = torch.tensor(r["observed"])
    ax.plot(obs[:, 0], obs[:, 1], "ko-", ms=3, label="observed")
    if r.get("future"):
        fut = torch.tensor(r["future"])
        ax.plot(fut[:, 0], fut[:, 1], "k--", lw=1, label="what happened")
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]
    for k, (wk, mean, cov) in enumerate(zip(r["weights"], r["means"], r["cov"])):
        m = torch.tensor(mean)
        c = colours[k % len(colours)]
        ax.plot(m[:, 0], m[:, 1], "-", color=c, lw=2, alpha=0.3 + 0.7 * wk, label=f"mode {k} (w={wk:.2f})")
        sx = torch.tensor(cov[0]).diagonal().clamp_min(0).sqrt()
        sy = torch.tensor(cov[1]).diagonal().clamp_min(0).sqrt()
        for t in range(m.shape[0]):
            for n_sigma, a in ((1, 0.25), (2, 0.1)):
                ax.add_patch(
                    Ellipse(
                        (float(m[t, 0]), float(m[t, 1])),
                        2 * n_sigma * float(sx[t]),
                        2 * n_sigma * float(sy[t]),
                        color=c,
                        alpha=a * wk,
                        lw=0,
                    )
                )
    ax.set_aspect("equal")
    ax.set_title(f"{r['recording']} agent {r['agent']} at t0 = {r['t0']:.1f} s (ellipses: 1σ, 2σ)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    save_figure(fig, path)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """The ``gsc-predict`` console script (jsonargparse: every argument of :func:`predict_log`)."""
    from jsonargparse import CLI

    from .cli import _user_error

    try:
        res = CLI(predict_log, args=list(sys.argv[1:] if argv is None else argv), as_positional=False)
    except SystemExit:
        raise
    except Exception as e:  # noqa: BLE001 - one line for user errors, bugs re-raise
        msg = _user_error(e)
        if msg is None:
            raise
        print(f"gsc-predict: error: {msg}", file=sys.stderr)
        return 2
    print(
        f"gsc-predict: {res['windows']} windows of {res['agents']} agents -> {res['out']}"
        + (f"; plots: {', '.join(res['plots'])}" if res["plots"] else "")
        + (f"; noise prior {[round(x, 4) for x in res['noise_prior']]}" if res["noise_prior"] is not None else "")
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
