"""gsc-predict: a trained model on a log; the file re-read equals the model's own predict."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from gsc_torch.data import extract_windows, read_eth_ucy
from gsc_torch.data.logs import LogSpec, load_logs
from gsc_torch.evaluation import HumanCheckpoint
from gsc_torch.evaluation.predict import main, predict_log, read_predictions

from .plaza import write_plaza

REPO = Path(__file__).resolve().parents[2]
MODEL = str(REPO / "checkpoints" / "human_loo_zara1.pt")


@pytest.fixture(scope="module")
def lab_csv(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("lab")
    root = write_plaza(d, walkers=30)
    rec = read_eth_ucy(root / "eth_ucy" / "processed" / "crowds_zara01.txt", seconds_per_frame=0.04)
    rows = ["stamp,id,px,py"]
    for aid, tr in rec.tracks.items():
        for k in range(len(tr.t)):
            rows.append(f"{tr.t[k]:.3f},{aid},{1000 * tr.xy[k, 0]:.2f},{1000 * tr.xy[k, 1]:.2f}")
    path = d / "lab.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


def test_predictions_file_equals_the_models_predict(lab_csv, tmp_path):
    out = tmp_path / "pred" / "lab.ndjson"
    res = predict_log(
        MODEL,
        str(lab_csv),
        out=str(out),
        unit_scale=0.001,
        columns={"t": "stamp", "agent": "id", "x": "px", "y": "py"},
        stride=4,
        plot_agents=["10"],
    )
    recs = read_predictions(out)
    assert res["windows"] == len(recs) > 20 and Path(res["plots"][0]).read_bytes()[:4] == b"\x89PNG"
    ((rec, _),) = load_logs(
        [LogSpec(str(lab_csv), unit_scale=0.001, reader={"columns": {"t": "stamp", "agent": "id", "x": "px", "y": "py"}})], 0.4
    )
    w = extract_windows(rec, 8, 12, 0.4, stride=4, dtype=torch.float64)
    gm = HumanCheckpoint(MODEL).predict(w.obs, horizon=12)
    for i in (0, len(recs) // 2, len(recs) - 1):
        r = recs[i]
        assert (r["agent"], r["t0"]) == (w.agent_ids[i], round(float(w.t0[i]), 6))
        keep = (gm.weights[i] > 0) & torch.isfinite(gm.logits[i])
        assert np.allclose(r["weights"], gm.weights[i][keep].numpy(), atol=1e-12)
        means = gm.loc[i][keep].reshape(-1, 2, 12).transpose(-1, -2)
        assert np.allclose(r["means"], means.numpy(), atol=1e-12)
        assert np.allclose(r["cov"], gm.block_covariance[i][keep].numpy(), atol=1e-12)
        assert np.allclose(r["observed"], w.obs[i].numpy())


def test_cli_one_line_errors(lab_csv, tmp_path, capsys):
    assert (
        main(
            [
                "--model",
                MODEL,
                "--log",
                str(lab_csv),
                "--out",
                str(tmp_path / "p.ndjson"),
                "--columns",
                "{t: stamp, agent: id, x: px, y: py}",
            ]
        )
        == 2
    )  # millimetres read as metres
    assert "median walking speed" in capsys.readouterr().err
    assert main(["--model", MODEL, "--log", str(tmp_path / "none.csv")]) == 2
    assert "not found" in capsys.readouterr().err


def test_q_levels_run_the_checkpoint_over_an_intensity_grid(lab_csv, tmp_path):
    """``HumanCheckpoint(q_levels=...)`` (and ``gsc-predict --q_levels``) is the checkpoint's
    ``with_intensity_levels``; a bad grid is an error naming the argument."""
    from gsc_torch.models import HumanIntentModel

    cols = {"t": "stamp", "agent": "id", "x": "px", "y": "py"}
    out = tmp_path / "grid.ndjson"
    predict_log(MODEL, str(lab_csv), out=str(out), unit_scale=0.001, columns=cols, stride=8, q_levels=[1.0, 4.0, 16.0])
    recs = read_predictions(out)
    ((rec, _),) = load_logs([LogSpec(str(lab_csv), unit_scale=0.001, reader={"columns": cols})], 0.4)
    w = extract_windows(rec, 8, 12, 0.4, stride=8, dtype=torch.float64)
    ref = HumanIntentModel.from_checkpoint(MODEL).with_intensity_levels([1.0, 4.0, 16.0])
    with torch.no_grad():
        gm = ref.predict(w.obs, horizon=12)
        plain = HumanCheckpoint(MODEL).predict(w.obs, horizon=12)
    i = len(recs) // 2
    keep = (gm.weights[i] > 0) & torch.isfinite(gm.logits[i])
    assert np.allclose(recs[i]["means"], gm.loc[i][keep].reshape(-1, 2, 12).transpose(-1, -2).numpy(), atol=1e-12)
    assert not torch.allclose(gm.block_covariance, plain.block_covariance)  # the grid is used
    with pytest.raises(ValueError, match="q_levels must be"):
        HumanCheckpoint(MODEL, q_levels=[0.0, 1.0])


def test_future_intensity_of_a_checkpoint_s_grid(lab_csv, tmp_path):
    """``HumanCheckpoint(q_levels=..., future_intensity="fitted")`` (and ``gsc-predict``) is
    ``with_intensity_levels(..., "fitted")``; without a grid, or misspelt, it is an error naming it."""
    from gsc_torch.models import HumanIntentModel

    cols = {"t": "stamp", "agent": "id", "x": "px", "y": "py"}
    out = tmp_path / "fitted.ndjson"
    grid = [0.25, 1.0, 4.0, 16.0]
    predict_log(MODEL, str(lab_csv), out=str(out), unit_scale=0.001, columns=cols, stride=8, q_levels=grid, future_intensity="fitted")
    recs = read_predictions(out)
    ((rec, _),) = load_logs([LogSpec(str(lab_csv), unit_scale=0.001, reader={"columns": cols})], 0.4)
    w = extract_windows(rec, 8, 12, 0.4, stride=8, dtype=torch.float64)
    ref = HumanIntentModel.from_checkpoint(MODEL).with_intensity_levels(grid, "fitted")
    assert ref.future_intensity == "fitted"
    with torch.no_grad():
        gm = ref.predict(w.obs, horizon=12)
        own = HumanCheckpoint(MODEL, q_levels=grid).predict(w.obs, horizon=12)
    i = len(recs) // 2
    keep = (gm.weights[i] > 0) & torch.isfinite(gm.logits[i])
    assert np.allclose(recs[i]["means"], gm.loc[i][keep].reshape(-1, 2, 12).transpose(-1, -2).numpy(), atol=1e-12)
    assert np.allclose(recs[i]["cov"], gm.block_covariance[i][keep].numpy(), atol=1e-12)
    assert torch.equal(gm.loc, own.loc) and not torch.allclose(gm.block_covariance, own.block_covariance)  # the past alike, the future not
    with pytest.raises(ValueError, match="future_intensity needs q_levels"):
        HumanCheckpoint(MODEL, future_intensity="fitted")
    with pytest.raises(ValueError, match="future_intensity must be"):
        HumanCheckpoint(MODEL, q_levels=grid, future_intensity="past")


def test_noise_prior_given_or_pooled_from_the_log(lab_csv, tmp_path, capsys):
    """``noise_prior``: given weights are ``with_noise_prior``'s; ``"pooled"`` estimates the sensor's
    prior from the log's own windows (the average level posterior) and predicts with it; a bad value
    is an error naming it."""
    from gsc_torch.models import HumanIntentModel

    cols = {"t": "stamp", "agent": "id", "x": "px", "y": "py"}
    ((rec, _),) = load_logs([LogSpec(str(lab_csv), unit_scale=0.001, reader={"columns": cols})], 0.4)
    w = extract_windows(rec, 8, 12, 0.4, stride=8, dtype=torch.float64)
    base = HumanIntentModel.from_checkpoint(MODEL)
    out = tmp_path / "pooled.ndjson"
    res = predict_log(MODEL, str(lab_csv), out=str(out), unit_scale=0.001, columns=cols, stride=8, noise_prior="pooled")
    with torch.no_grad():
        expect = base.noise_posterior(w.obs).mean(0)
    got = torch.tensor(res["noise_prior"], dtype=torch.float64)
    torch.testing.assert_close(got, expect / expect.sum(), rtol=1e-12, atol=1e-15)
    recs = read_predictions(out)
    with torch.no_grad():
        gm = base.with_noise_prior(res["noise_prior"]).predict(w.obs, horizon=12)
        plain = base.predict(w.obs, horizon=12)
    i = len(recs) // 2
    keep = (gm.weights[i] > 0) & torch.isfinite(gm.logits[i])
    assert np.allclose(recs[i]["cov"], gm.block_covariance[i][keep].numpy(), atol=1e-12)
    assert not torch.allclose(gm.block_covariance, plain.block_covariance)  # the prior is used
    given = [1.0] + [0.1] * (len(base.r_levels) - 1)
    res2 = predict_log(MODEL, str(lab_csv), out=str(tmp_path / "given.ndjson"), unit_scale=0.001, columns=cols, stride=8, noise_prior=given)
    assert res2["noise_prior"] == base.with_noise_prior(given).noise_prior
    with pytest.raises(ValueError, match="or 'pooled'"):
        predict_log(MODEL, str(lab_csv), out=str(tmp_path / "x.ndjson"), unit_scale=0.001, columns=cols, noise_prior="pool")
    with pytest.raises(ValueError, match="noise_prior must hold one positive"):
        HumanCheckpoint(MODEL, noise_prior=[1.0, 2.0])
    args = ["--model", MODEL, "--log", str(lab_csv), "--out", str(tmp_path / "cli.ndjson"), "--unit_scale", "0.001"]
    args += ["--columns", json.dumps(cols), "--stride", "8", "--noise_prior", "pooled"]
    assert main(args) == 0
    assert "noise prior [" in capsys.readouterr().out
