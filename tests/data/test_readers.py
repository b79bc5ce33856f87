"""Readers, in-memory tracks and the ETH/UCY scene helpers."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from gsc_torch.data import (
    DATA_ROOT_ENV,
    SCENES,
    LogFormatError,
    Recording,
    Track,
    data_root,
    find_data_root,
    leave_one_out,
    load_destinations,
    load_groups,
    load_homography,
    load_scene,
    obstacle_map,
    read_csv,
    read_eth_ucy,
    read_log,
    read_obsmat,
    read_rosbag,
    read_trajnetpp,
)

DATA_ROOT = find_data_root()


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@contextlib.contextmanager
def raises_at(path_name: str, line: int | None, *fragments: str):
    """Expect a LogFormatError whose message names the file, the line and every fragment."""
    with pytest.raises(LogFormatError) as info:
        yield info
    msg = str(info.value)
    where = f"{path_name}:{line}: " if line is not None else f"{path_name}: "
    assert msg.startswith(where), msg
    assert info.value.line == line
    for f in fragments:
        assert f in msg, (f, msg)


# ---------------------------------------------------------------------------------------------
# Track / Recording / LogFormatError
# ---------------------------------------------------------------------------------------------


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Work in the test's folder: error messages show paths relative to the working directory."""
    monkeypatch.chdir(tmp_path)


class TestTrack:
    def test_valid_track_is_readonly_float64(self):
        tr = Track("a", [0.0, 0.4, 1.2], [[0, 0], [1, 0], [2, 0]])
        assert tr.t.dtype == np.float64 and tr.xy.shape == (3, 2)
        assert len(tr) == 3 and tr.duration == pytest.approx(1.2)
        with pytest.raises(ValueError):
            tr.t[0] = 5.0

    @pytest.mark.parametrize(
        "t, xy, fragment",
        [
            ([0.0, 0.4], [[0, 0]], "xy must have shape"),
            ([[0.0, 0.4]], [[0, 0], [1, 1]], "t must have shape"),
            ([], np.zeros((0, 2)), "N >= 1"),
            ([0.0, np.nan], [[0, 0], [1, 1]], "t[1]"),
            ([0.0, 0.4], [[0, 0], [np.inf, 1]], "xy[1]"),
            ([0.0, 0.4, 0.4], [[0, 0], [1, 1], [2, 2]], "strictly increase"),
            ([0.8, 0.4], [[0, 0], [1, 1]], "strictly increase"),
        ],
    )
    def test_invalid_track(self, t, xy, fragment):
        with pytest.raises(ValueError, match="Track 'p'") as info:
            Track("p", np.asarray(t, dtype=float), np.asarray(xy, dtype=float))
        assert fragment in str(info.value)

    def test_log_format_error_message_and_pickle(self):
        e = LogFormatError("some/dir/biwi_eth.txt", 17, "non-numeric field 'abc' in column 'x'", "x")
        assert str(e) == "some/dir/biwi_eth.txt:17: non-numeric field 'abc' in column 'x'"  # relative to the cwd
        assert isinstance(e, ValueError)
        assert (e.line, e.column) == (17, "x")
        e2 = pickle.loads(pickle.dumps(e))
        assert str(e2) == str(e) and e2.path == e.path and e2.column == "x"
        assert str(LogFormatError("f.txt", None, "empty file")) == "f.txt: empty file"

    def test_log_format_error_names_the_path_under_the_data_root(self, tmp_path, monkeypatch):
        """Two files called obsmat.txt (eth and hotel) are told apart."""
        monkeypatch.setenv("GSC_DATA_ROOT", str(tmp_path))
        monkeypatch.chdir("/")
        e = LogFormatError(tmp_path / "eth_ucy" / "hotel" / "obsmat.txt", 50, "bad")
        assert str(e) == "eth_ucy/hotel/obsmat.txt:50: bad"

    def test_read_log_on_a_directory_and_a_missing_file(self, tmp_path):
        with pytest.raises(LogFormatError, match="is a directory"):
            read_log(tmp_path)
        with pytest.raises(FileNotFoundError, match="not found"):
            read_log(tmp_path / "nope.csv")

    def test_trajnetpp_absurd_fps_names_file_and_line(self, tmp_path):
        p = tmp_path / "t.ndjson"
        p.write_text('{"scene": {"id": 0, "fps": 1e-320}}\n{"track": {"f": 0, "p": 1, "x": 0.0, "y": 0.0}}\n')
        with pytest.raises(LogFormatError, match=r"t\.ndjson:1: scene 'fps'"):
            read_log(p)


# ---------------------------------------------------------------------------------------------
# read_eth_ucy
# ---------------------------------------------------------------------------------------------


class TestEthUcy:
    def test_reads_tabs_spaces_and_sorts_out_of_order_rows(self, tmp_path):
        p = write(
            tmp_path,
            "scene.txt",
            "10\t1.0\t0.5\t1.5\n0\t1.0\t0.0\t1.0\n0 2.0 5.0 5.0\n20\t1.0\t1.0\t2.0\n\n10   2.0   5.5   5.5\n",
        )
        rec = read_eth_ucy(p)
        assert isinstance(rec, Recording)
        assert rec.name == "scene" and rec.source == "scene.txt"
        assert list(rec.tracks) == ["1", "2"]
        tr = rec["1"]
        np.testing.assert_allclose(tr.t, [0.0, 0.4, 0.8])
        np.testing.assert_allclose(tr.xy, [[0.0, 1.0], [0.5, 1.5], [1.0, 2.0]])
        s = rec.summary()
        assert (s.rows, s.agents, s.gaps) == (5, 2, 0)
        assert s.median_dt == pytest.approx(0.4)
        assert s.extra["skipped_lines"] == 1
        assert "5 rows, 2 agents" in str(s)

    def test_seconds_per_frame_and_gaps(self, tmp_path):
        p = write(tmp_path, "g.txt", "".join(f"{f} 7 {f} 0\n" for f in [0, 10, 20, 30, 60, 70]))
        rec = read_eth_ucy(p, seconds_per_frame=0.1, name="custom")
        assert rec.name == "custom"
        np.testing.assert_allclose(rec["7"].t, [0, 1, 2, 3, 6, 7])
        s = rec.summary()
        assert s.gaps == 1 and s.median_dt == pytest.approx(1.0)
        assert (s.t_start, s.t_end) == (0.0, 7.0)

    def test_wrong_field_count(self, tmp_path):
        p = write(tmp_path, "bad.txt", "0 1 0 0\n10 1 0.1\n")
        with raises_at("bad.txt", 2, "expected 4 fields", "got 3"):
            read_eth_ucy(p)

    def test_non_numeric(self, tmp_path):
        p = write(tmp_path, "biwi_eth.txt", "0 1 0 0\n10 1 0 0\n20 1 abc 0\n")
        with pytest.raises(LogFormatError) as info:
            read_eth_ucy(p)
        assert str(info.value) == "biwi_eth.txt:3: non-numeric field 'abc' in column 'x'"
        assert info.value.column == "x"

    @pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "NaN"])
    def test_non_finite(self, tmp_path, bad):
        p = write(tmp_path, "nf.txt", f"0 1 0 0\n10 1 0 {bad}\n")
        with raises_at("nf.txt", 2, "non-finite", "column 'y'"):
            read_eth_ucy(p)

    def test_duplicate_timestamp_names_both_lines(self, tmp_path):
        p = write(tmp_path, "dup.txt", "0 1 0 0\n10 1 1 0\n0 2 3 3\n10 1 1.1 0\n")
        with raises_at("dup.txt", 4, "duplicate timestamp", "agent '1'", "lines 2 and 4"):
            read_eth_ucy(p)

    def test_same_time_different_agents_is_fine(self, tmp_path):
        p = write(tmp_path, "ok.txt", "0 1 0 0\n0 2 1 1\n")
        assert len(read_eth_ucy(p)) == 2

    @pytest.mark.parametrize("text", ["", "\n\n  \n"])
    def test_empty_file(self, tmp_path, text):
        p = write(tmp_path, "empty.txt", text)
        with raises_at("empty.txt", None, "empty file"):
            read_eth_ucy(p)

    def test_bad_seconds_per_frame(self, tmp_path):
        p = write(tmp_path, "a.txt", "0 1 0 0\n")
        with pytest.raises(ValueError, match="seconds_per_frame"):
            read_eth_ucy(p, seconds_per_frame=0.0)


# ---------------------------------------------------------------------------------------------
# read_obsmat
# ---------------------------------------------------------------------------------------------


def obsmat_line(frame: float, pid: float, x: float, y: float) -> str:
    vals = [frame, pid, x, 0.0, y, 1.0, 0.0, 0.5]
    return "   " + "   ".join(f"{v:.7e}" for v in vals) + "\n"


class TestObsmat:
    def test_infers_seconds_per_frame_from_frame_step(self, tmp_path):
        text = "".join(obsmat_line(780 + 6 * k, 1, 0.1 * k, -0.2 * k) for k in range(5))
        text += obsmat_line(792, 2, 5.0, 5.0)
        rec = read_obsmat(write(tmp_path, "obsmat.txt", text))
        assert rec.meta["seconds_per_frame"] == pytest.approx(0.4 / 6)
        assert rec.meta["frame_step"] == 6
        np.testing.assert_allclose(np.diff(rec["1"].t), 0.4, rtol=1e-12)
        np.testing.assert_allclose(rec["1"].t[0], 52.0)
        np.testing.assert_allclose(rec["1"].xy[:, 0], 0.1 * np.arange(5))  # column 3
        np.testing.assert_allclose(rec["1"].xy[:, 1], -0.2 * np.arange(5))  # column 5
        assert list(rec.tracks) == ["1", "2"]

    def test_explicit_seconds_per_frame(self, tmp_path):
        text = "".join(obsmat_line(10 * k, 3, k, k) for k in range(3))
        rec = read_obsmat(write(tmp_path, "o.txt", text), seconds_per_frame=0.04)
        np.testing.assert_allclose(rec["3"].t, [0.0, 0.4, 0.8])
        assert rec.meta["seconds_per_frame_inferred"] is False

    def test_errors(self, tmp_path):
        p = write(tmp_path, "o.txt", obsmat_line(0, 1, 0, 0) + "1 2 3 4 5 6 7\n")
        with raises_at("o.txt", 2, "expected 8 fields"):
            read_obsmat(p)
        p = write(tmp_path, "o1.txt", obsmat_line(0, 1, 0, 0))
        with raises_at("o1.txt", None, "cannot infer seconds_per_frame"):
            read_obsmat(p)
        p = write(tmp_path, "o2.txt", obsmat_line(0, 1, 0, 0) + obsmat_line(6, 1, 0, 0).replace("0.0000000e+00", "x", 1))
        with raises_at("o2.txt", 2, "non-numeric field 'x'"):
            read_obsmat(p)


# ---------------------------------------------------------------------------------------------
# read_csv
# ---------------------------------------------------------------------------------------------


class TestCsv:
    @pytest.mark.parametrize("delim", [",", "\t", ";"])
    def test_sniffs_delimiter(self, tmp_path, delim):
        rows = [["t", "agent", "x", "y"], ["0.5", "robot", "1", "2"], ["0.0", "robot", "0", "1"], ["0.0", "h1", "3", "3"]]
        p = write(tmp_path, "log.csv", "".join(delim.join(r) + "\n" for r in rows))
        rec = read_csv(p)
        assert rec.meta["delimiter"] == delim
        assert list(rec.tracks) == ["robot", "h1"]
        np.testing.assert_allclose(rec["robot"].t, [0.0, 0.5])
        np.testing.assert_allclose(rec["robot"].xy, [[0, 1], [1, 2]])

    def test_custom_columns_and_ignored_columns(self, tmp_path):
        p = write(tmp_path, "log.tsv", "time\tid\tpx\tpy\tspeed\n0\t1\t0\t0\t1.0\n0.1\t1\t0.1\t0\t1.0\n")
        rec = read_csv(p, columns={"t": "time", "agent": "id", "x": "px", "y": "py"})
        assert rec.ignored_columns == ("speed",)
        s = rec.summary()
        assert s.ignored_columns == ("speed",) and "ignored columns: speed" in str(s)
        with raises_at("log.tsv", 1, "unexpected column(s) ['speed']", "strict=True"):
            read_csv(p, columns={"t": "time", "agent": "id", "x": "px", "y": "py"}, strict=True)

    def test_missing_column_names_it_and_lists_header(self, tmp_path):
        p = write(tmp_path, "m.csv", "time,agent,x,y\n0,a,0,0\n")
        with raises_at("m.csv", 1, "required column 't'", "['time', 'agent', 'x', 'y']") as info:
            read_csv(p)
        assert info.value.column == "t"

    def test_unknown_mapping_key(self, tmp_path):
        p = write(tmp_path, "m.csv", "t,agent,x,y\n0,a,0,0\n")
        with pytest.raises(ValueError, match="unknown key"):
            read_csv(p, columns={"z": "z"})

    def test_row_errors(self, tmp_path):
        p = write(tmp_path, "r.csv", "t,agent,x,y\n0,a,0,0\n0.1,a,0\n")
        with raises_at("r.csv", 3, "expected 4 fields, got 3"):
            read_csv(p)
        p = write(tmp_path, "r2.csv", "t,agent,x,y\n0,a,0,0\n0.1,a,zz,0\n")
        with raises_at("r2.csv", 3, "non-numeric field 'zz' in column 'x'"):
            read_csv(p)
        p = write(tmp_path, "r3.csv", "t,agent,x,y\n0,,0,0\n")
        with raises_at("r3.csv", 2, "empty agent id"):
            read_csv(p)
        p = write(tmp_path, "r4.csv", "t,agent,x,y\n0,a,0,0\n0.2,b,0,0\n0,a,1,1\n")
        with raises_at("r4.csv", 4, "duplicate timestamp", "lines 2 and 4"):
            read_csv(p)
        p = write(tmp_path, "r5.csv", "t,agent,x,y\n")
        with raises_at("r5.csv", None, "empty file"):
            read_csv(p)
        p = write(tmp_path, "r6.csv", "t agent x y\n0 a 0 0\n")
        with raises_at("r6.csv", 1, "cannot detect the delimiter"):
            read_csv(p)

    def test_quoted_fields_and_blank_lines(self, tmp_path):
        p = write(tmp_path, "q.csv", 't,agent,x,y\n0,"ped, 1",0,0\n\n0.4,"ped, 1",1,0\n')
        rec = read_csv(p)
        assert list(rec.tracks) == ["ped, 1"] and len(rec["ped, 1"]) == 2
        assert rec.summary().rows == 2


# ---------------------------------------------------------------------------------------------
# read_trajnetpp
# ---------------------------------------------------------------------------------------------


def ndjson(objs) -> str:
    return "".join(json.dumps(o) + "\n" for o in objs)


class TestTrajnetpp:
    def test_tracks_and_scenes(self, tmp_path):
        objs = [{"scene": {"id": 0, "p": 1, "s": 0, "e": 2}}]
        objs += [{"track": {"f": f, "p": 1, "x": 0.1 * f, "y": 1.0}} for f in (2, 0, 1)]
        objs += [{"track": {"f": 1, "p": 2, "x": 5.0, "y": 5.0, "prediction_number": 0}}]
        rec = read_trajnetpp(write(tmp_path, "t.ndjson", ndjson(objs)))
        assert rec.meta["scene_lines"] == 1 and rec.summary().extra["scene_lines"] == 1
        assert rec.meta["seconds_per_frame"] == pytest.approx(0.4)
        np.testing.assert_allclose(rec["1"].t, [0.0, 0.4, 0.8])
        np.testing.assert_allclose(rec["1"].xy[:, 0], [0.0, 0.1, 0.2])
        assert rec.summary().rows == 4

    def test_frame_step_ten_and_fps(self, tmp_path):
        objs = [{"track": {"f": f, "p": 1, "x": 0, "y": 0}} for f in (0, 10, 20)]
        rec = read_trajnetpp(write(tmp_path, "a.ndjson", ndjson(objs)))
        np.testing.assert_allclose(rec["1"].t, [0.0, 0.4, 0.8])
        objs2 = [{"scene": {"id": 0, "p": 1, "s": 0, "e": 2, "fps": 5}}] + objs
        rec2 = read_trajnetpp(write(tmp_path, "b.ndjson", ndjson(objs2)))
        np.testing.assert_allclose(rec2["1"].t, [0.0, 0.2, 0.4])
        rec3 = read_trajnetpp(write(tmp_path, "c.ndjson", ndjson(objs)), seconds_per_frame=1.0)
        np.testing.assert_allclose(rec3["1"].t, [0.0, 10.0, 20.0])

    def test_errors(self, tmp_path):
        good = json.dumps({"track": {"f": 0, "p": 1, "x": 0, "y": 0}})
        p = write(tmp_path, "bad.ndjson", good + "\n{not json\n")
        with raises_at("bad.ndjson", 2, "invalid JSON"):
            read_trajnetpp(p)
        p = write(tmp_path, "k.ndjson", good + "\n" + json.dumps({"track": {"f": 1, "p": 1, "x": 0}}) + "\n")
        with raises_at("k.ndjson", 2, "missing key 'y'"):
            read_trajnetpp(p)
        p = write(tmp_path, "n.ndjson", good + "\n" + json.dumps({"track": {"f": 1, "p": 1, "x": "a", "y": 0}}) + "\n")
        with raises_at("n.ndjson", 2, "non-numeric field 'a' in column 'x'"):
            read_trajnetpp(p)
        p = write(tmp_path, "u.ndjson", good + "\n" + json.dumps({"other": 1}) + "\n")
        with raises_at("u.ndjson", 2, "expected a {'track'"):
            read_trajnetpp(p)
        p = write(tmp_path, "d.ndjson", good + "\n" + good + "\n")
        with raises_at("d.ndjson", 2, "duplicate timestamp", "lines 1 and 2"):
            read_trajnetpp(p)
        p = write(tmp_path, "s.ndjson", ndjson([{"scene": {"id": 0}}]))
        with raises_at("s.ndjson", None, "empty file", "1 scene lines"):
            read_trajnetpp(p)


# ---------------------------------------------------------------------------------------------
# read_rosbag, read_log
# ---------------------------------------------------------------------------------------------


@pytest.mark.skipif(importlib.util.find_spec("rosbags") is not None, reason="rosbags is installed")
def test_read_rosbag_without_rosbags_says_how_to_install(tmp_path):
    with pytest.raises(ImportError, match=r"pip install gsc_torch\[rosbag\]"):
        read_rosbag(tmp_path / "x.bag", "/odom")


class TestReadLog:
    def test_dispatch(self, tmp_path):
        eth = write(tmp_path, "a.txt", "0\t1\t0\t0\n10\t1\t1\t1\n")
        assert read_log(eth).meta["seconds_per_frame"] == 0.04
        om = write(tmp_path, "obsmat.txt", obsmat_line(0, 1, 0, 0) + obsmat_line(6, 1, 1, 1))
        assert read_log(om).meta["frame_step"] == 6
        om2 = write(tmp_path, "b.txt", obsmat_line(0, 1, 0, 0) + obsmat_line(10, 1, 1, 1))
        assert read_log(om2).meta["frame_step"] == 10
        csvp = write(tmp_path, "c.txt", "t;agent;x;y\n0;a;0;0\n")
        assert read_log(csvp).meta["delimiter"] == ";"
        tj = write(tmp_path, "d.ndjson", ndjson([{"track": {"f": 0, "p": 1, "x": 0, "y": 0}}]))
        assert read_log(tj).meta["scene_lines"] == 0
        tj2 = write(tmp_path, "e.txt", ndjson([{"track": {"f": 0, "p": 1, "x": 0, "y": 0}}]))
        assert "scene_lines" in read_log(tj2).meta
        assert read_log(eth, format="eth_ucy", seconds_per_frame=0.1)["1"].t[1] == pytest.approx(1.0)

    def test_unknown(self, tmp_path):
        p = write(tmp_path, "w.txt", "1 2 3\n")
        with raises_at("w.txt", None, "cannot tell the format"):
            read_log(p)
        with pytest.raises(ValueError, match="unknown format"):
            read_log(p, format="xml")


# ---------------------------------------------------------------------------------------------
# data root
# ---------------------------------------------------------------------------------------------


class TestDataRoot:
    def test_explicit_and_env(self, tmp_path, monkeypatch):
        (tmp_path / "eth_ucy").mkdir()
        assert data_root(tmp_path) == tmp_path
        monkeypatch.setenv(DATA_ROOT_ENV, str(tmp_path))
        assert data_root() == tmp_path and find_data_root() == tmp_path

    def test_missing(self, tmp_path, monkeypatch):
        monkeypatch.delenv(DATA_ROOT_ENV, raising=False)
        with pytest.raises(FileNotFoundError, match=DATA_ROOT_ENV):
            data_root()
        assert find_data_root() is None
        monkeypatch.setenv(DATA_ROOT_ENV, str(tmp_path))
        with pytest.raises(FileNotFoundError, match="no eth_ucy/ folder"):
            data_root()
        with pytest.raises(FileNotFoundError, match=DATA_ROOT_ENV):
            data_root(tmp_path / "nowhere")

    def test_leave_one_out(self):
        train, test = leave_one_out("zara1")
        assert test == ["zara1"] and "zara1" not in train
        assert set(train) == set(SCENES) - {"zara1"}
        assert leave_one_out("eth", include_extras=False)[0] == ["hotel", "univ", "zara1", "zara2"]
        with pytest.raises(ValueError):
            leave_one_out("zara3")


# ---------------------------------------------------------------------------------------------
# real data
# ---------------------------------------------------------------------------------------------

PEDESTRIANS = {
    "biwi_eth": 360,
    "biwi_hotel": 389,
    "crowds_zara01": 148,
    "crowds_zara02": 204,
    "crowds_zara03": 137,
    "students001": 415,
    "students003": 434,
    "uni_examples": 118,
}


class TestRealData:
    pytestmark = pytest.mark.realdata  # skipped without the recordings (tests/conftest.py)

    @pytest.mark.parametrize("stem, count", sorted(PEDESTRIANS.items()))
    def test_processed_pedestrian_counts(self, stem, count):
        rec = read_eth_ucy(DATA_ROOT / "eth_ucy" / "processed" / f"{stem}.txt")
        s = rec.summary()
        assert s.agents == count
        assert s.median_dt == pytest.approx(0.4)
        assert s.gaps == 0

    def test_eth_obsmat_steps_by_0p4_s(self):
        rec = read_obsmat(DATA_ROOT / "eth_ucy" / "eth" / "obsmat.txt")
        assert len(rec) == 360 and rec.summary().rows == 8908
        assert rec.meta["frame_step"] == 6
        d = np.concatenate([np.diff(tr.t) for tr in rec if len(tr) > 1])
        np.testing.assert_allclose(d, 0.4, rtol=1e-9)

    def test_hotel_obsmat_vs_processed(self):
        om = read_obsmat(DATA_ROOT / "eth_ucy" / "hotel" / "obsmat.txt")
        pr = read_eth_ucy(DATA_ROOT / "eth_ucy" / "processed" / "biwi_hotel.txt")
        assert om.meta["frame_step"] == 10 and om.meta["seconds_per_frame"] == pytest.approx(0.04)
        assert set(om.tracks) - set(pr.tracks) == {"314"} and len(om["314"]) == 1

    def test_load_scene(self):
        for scene, files in SCENES.items():
            recs = load_scene(scene, DATA_ROOT)
            assert len(recs) == len(files)
            assert all(r.name.startswith(scene + "/") for r in recs)
            for r in recs:
                assert r.summary().median_dt == pytest.approx(0.4)
        with pytest.raises(ValueError, match="unknown scene"):
            load_scene("nowhere", DATA_ROOT)

    def test_destinations_groups_homography(self):
        d = load_destinations("eth", DATA_ROOT)
        assert d.shape == (4, 2) and np.isfinite(d).all()
        assert load_destinations("hotel", DATA_ROOT).shape[1] == 2
        groups = load_groups("eth", DATA_ROOT)
        ids = set(load_scene("eth", DATA_ROOT)[0].tracks)
        assert groups and all(set(g) <= ids for g in groups)
        assert load_homography("hotel", DATA_ROOT).shape == (3, 3)
        with pytest.raises(ValueError):
            load_destinations("zara1", DATA_ROOT)

    @pytest.mark.parametrize("scene, min_clearance", [("eth", 0.2)])
    def test_tracks_lie_in_free_space(self, scene, min_clearance):
        occ = obstacle_map(scene, DATA_ROOT)
        assert occ.ndim == 2 and occ.shape[1] == 2 and len(occ) > 100
        xy = np.concatenate([tr.xy for tr in load_scene(scene, DATA_ROOT)[0]])[::5]
        dmin = np.full(len(xy), np.inf)
        for chunk in np.array_split(occ, 8):
            d = np.sqrt(((xy[:, None, :] - chunk[None]) ** 2).sum(-1)).min(1)
            dmin = np.minimum(dmin, d)
        assert dmin.min() > min_clearance
