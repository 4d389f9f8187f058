"""Report: paper-shaped tables hold the right numbers in the right cells; plots are written."""

from __future__ import annotations

import json

import matplotlib.image as mpimg
import numpy as np
import pytest
from test_eval import FakeSequence, FakeSequenceContrast, make_run

from plvo_bench.errors import PlvoError
from plvo_bench.gt.visibility import VISIBLE_CONTRAST
from plvo_bench.jobs import report as rp
from plvo_bench.runs import runner as hr

K = np.sqrt(14 / 4)  # ATE RMSE of the fake lateral drift = offset * K (APE 0, o, 2o, 3o)


@pytest.fixture
def runs(tmp_path, monkeypatch):
    monkeypatch.setattr(hr, "open_sequence", lambda p: FakeSequence())
    monkeypatch.setattr(rp, "open_sequence", lambda p: FakeSequence())
    spec = [
        ("street_fog", "m2", "both", 0.1),
        ("street_fog", "m2", "points", 0.2),
        ("street_fog", "m1", "both", 0.3),
        ("street_clear", "m2", "both", 0.05),
        ("street_clear", "m2", "lines", 0.4),
    ]
    return [make_run(tmp_path, name, method, mode, off) for name, method, mode, off in spec]


def _table(md: str, heading: str) -> list[list[str]]:
    part = md.split(heading, 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in part.splitlines() if ln.startswith("|")]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in rows[2:]]  # drop header + rule


def test_tables_have_the_right_numbers(runs, tmp_path):
    md_path = rp.make_report(runs, tmp_path / "rep", with_plots=False)
    md = md_path.read_text()
    t1 = {(r[0], r[1]): r[2:] for r in _table(md, "## Table I")}
    # every ATE with its tracked share beside it (the fake runs track 3 of 4 frames)
    assert t1[("fog", "m2")] == [f"{0.2 * K:.4f} (75.0 %)", "-", f"{0.1 * K:.4f} (75.0 %)"]
    assert t1[("fog", "m1")] == ["-", "-", f"{0.3 * K:.4f} (75.0 %)"]
    assert t1[("clear", "m2")] == ["-", f"{0.4 * K:.4f} (75.0 %)", f"{0.05 * K:.4f} (75.0 %)"]
    assert ("clear", "m1") not in t1  # no run at all: no row
    # condition order follows the scenario kinds: clear before fog
    assert [k[0] for k in t1] == ["clear", "fog", "fog"]

    t2 = _table(md, "## Table II")
    header = md.split("## Table II", 1)[1].split("\n## ", 1)[0]
    assert "| Method | Features |  | clear | fog |" in header
    cells = {(r[0], r[1], r[2]): r[3:] for r in t2}
    # m2 has 'both' runs in clear and fog: 3 pairs x 5 points (3 right), x 3 lines (2 matched, 1 right)
    assert cells[("m2", "points", "D")] == ["15", "15"]
    assert cells[("m2", "points", "M")] == ["15", "15"]
    assert cells[("m2", "points", "%")] == ["100.0", "100.0"]
    assert cells[("m2", "points", "precision %")] == ["60.0", "60.0"]
    assert cells[("m2", "points", "recall %")] == ["60.0", "60.0"]
    assert cells[("m2", "lines", "D")] == ["9", "9"]
    assert cells[("m2", "lines", "M")] == ["6", "6"]
    assert cells[("m2", "lines", "%")] == ["66.7", "66.7"]
    assert cells[("m2", "lines", "precision %")] == ["50.0", "50.0"]
    assert cells[("m1", "points", "D")] == ["-", "15"]  # m1 has no clear run
    # the fake sequences store no line contrast: no recall over visible lines
    assert cells[("m2", "lines", "recall visible %")] == ["-", "-"]
    assert ("m2", "points", "recall visible %") not in cells

    t3 = _table(md, "## Table III")
    row = next(r for r in t3 if r[:3] == ["m2", "points", "fog"])
    assert row[3] == "none" and row[4] == f"{0.2 * K:.4f}" and row[6] == f"{0.6:.4f}"
    assert row[-2] == "75.0" and row[-1] == "20.0"  # tracked %, FPS
    assert len(t3) == len(runs)

    rj = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert rj["table_rmse"]["fog"]["m2"]["points"] == pytest.approx(0.2 * K)
    assert rj["table_rmse"]["fog"]["m2"]["lines"] is None
    assert rj["table_rmse_tracked"]["fog"]["m2"] == {"points": 75.0, "lines": None, "both": 75.0}
    assert rj["table_matches"]["m2"]["lines"]["fog"]["recall"] == pytest.approx(0.5)
    assert len(rj["runs"]) == len(runs)


def test_table_ii_shows_recall_over_visible_lines(runs, tmp_path):
    hr.eval_run(runs[0], sequence=FakeSequenceContrast((0.5, 0.0)), progress=False)  # m2 both fog
    md = rp.make_report(runs, tmp_path / "rep", with_plots=False).read_text()
    cells = {(r[0], r[1], r[2]): r[3:] for r in _table(md, "## Table II")}
    assert cells[("m2", "lines", "recall %")] == ["50.0", "50.0"]
    assert cells[("m2", "lines", "recall visible %")] == ["-", "100.0"]
    assert "Recall visible" in md and f"line >= {VISIBLE_CONTRAST}" in md


def test_plots_are_written(runs, tmp_path):
    out = tmp_path / "rep"
    rp.make_report(runs, out)
    rj = json.loads((out / "report.json").read_text())
    assert rj["notes"] == []
    names = set(rj["figures"])
    for f in (
        "trajectory_fog.png",
        "trajectory_clear.png",
        "ape_time_fog.png",
        "ape_box.png",
        "counts_m2_both.png",
        "counts_m1_both.png",
    ):
        assert f in names, f
    assert {n for n in names if n.startswith("matches_")} == {
        "matches_clear_m2_000002.jpg",
        "matches_fog_m1_000002.jpg",
        "matches_fog_m2_000002.jpg",
    }
    for n in names:
        img = mpimg.imread(out / n)
        assert img.shape[0] > 50 and img.shape[1] > 50 and img[..., :3].std() > 0.01, n
        assert f"]({n})" in (out / "report.md").read_text()
    # the match image shows correct (green) and wrong (red) point matches
    img = mpimg.imread(out / "matches_fog_m2_000002.jpg")[..., :3]
    green = (img[..., 1] > 0.8) & (img[..., 0] < 0.3) & (img[..., 2] < 0.3)
    red = (img[..., 0] > 0.8) & (img[..., 1] < 0.2) & (img[..., 2] < 0.2)
    assert green.sum() > 10 and red.sum() > 10


def test_missing_sequence_is_a_note_not_a_crash(runs, tmp_path, monkeypatch):
    def gone(p):
        raise hr.RunError(f"{p}: sequence directory not found")

    monkeypatch.setattr(hr, "open_sequence", gone)
    monkeypatch.setattr(rp, "open_sequence", gone)
    rp.make_report(runs[:1], tmp_path / "rep2")
    rj = json.loads((tmp_path / "rep2" / "report.json").read_text())
    assert len(rj["notes"]) == 1 and "not found" in rj["notes"][0]
    assert "## Notes" in (tmp_path / "rep2" / "report.md").read_text()


def test_report_errors(runs, tmp_path):
    with pytest.raises(PlvoError, match="run directory not found"):
        rp.make_report([tmp_path / "nope"], tmp_path / "r")
    (tmp_path / "empty").mkdir()
    with pytest.raises(PlvoError, match="metrics.json"):
        rp.make_report([tmp_path / "empty"], tmp_path / "r")
    with pytest.raises(PlvoError, match="two runs"):
        rp.make_report([runs[0], runs[0]], tmp_path / "r", with_plots=False)
    with pytest.raises(PlvoError, match="no run directories"):
        rp.make_report([], tmp_path / "r")


def test_cli_registration(runs, tmp_path):
    import argparse

    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd")
    from plvo_bench.harness import report as report_cli
    from plvo_bench.harness import run as run_cli

    run_cli.register(sub)
    report_cli.register(sub)
    a = ap.parse_args(["run", "m2", "seq", "--mode", "lines", "--mask", "gt", "--out", "x"])
    assert (a.method, a.mode, a.mask, str(a.out)) == ("m2", "lines", "gt", "x")
    with pytest.raises(SystemExit):
        ap.parse_args(["run", "m2", "seq", "--mode", "edges"])
    a = ap.parse_args(["report", str(runs[0]), str(runs[1]), "--out", str(tmp_path / "cli")])
    a.func(a)
    assert (tmp_path / "cli" / "report.md").is_file()
    a = ap.parse_args(["eval", str(runs[0])])
    assert a.run_dir == runs[0]


def test_stereo_line_table_and_orbslam3_vocabulary_note(tmp_path, monkeypatch):
    from test_eval import FakeSequenceL3D, _stereo_record, fake_runner

    from plvo_bench.vo.types import VOResult

    seq = FakeSequenceL3D(3)
    monkeypatch.setattr(hr, "open_sequence", lambda p: seq)
    monkeypatch.setattr(rp, "open_sequence", lambda p: seq)

    def lines_runner(s, method, mode, mask, config=None, progress=True):
        recs = [_stereo_record(s, i, depth_err=0.2) for i in range(len(s))]
        return VOResult(method, mode, mask, s.timestamps.copy(), s.poses_left.copy(), recs)

    def slam_runner(s, method, mode, mask, config=None, progress=True):
        r = fake_runner(0.0)(s, method, "points", mask)
        r.config = {
            "vocab": {
                "vocabulary": "trained by plvo-bench orb-vocab (NOT the stock ORBvoc.txt)",
                "params": {"n_words": 100, "k": 10, "levels": 2, "n_images": 2},
                "source": "trained from this sequence's left frames",
            }
        }
        return r

    (tmp_path / "s_clear").mkdir()
    a = hr.run_method("m2", tmp_path / "s_clear", out=tmp_path / "a", runner=lines_runner, progress=False)
    b = hr.run_method("orbslam3", tmp_path / "s_clear", out=tmp_path / "b", runner=slam_runner, progress=False)
    md = rp.make_report([a, b], tmp_path / "rep", with_plots=False).read_text()
    t4 = _table(md, "## Table IV")
    assert len(t4) == 1  # the ORB-SLAM3 run has no lines
    assert t4[0][:3] == ["m2", "both", "clear"] and t4[0][3:7] == ["9", "9", "100.0", "6"]
    # per frame endpoint errors 0, 0, .2, .2: median and mean 0.1, half within 10 cm
    assert t4[0][7:] == ["0.100", "0.100", "50.0"]
    notes = md.split("## Notes", 1)[1]
    assert "ORB-SLAM3" in notes and "NOT the stock ORBvoc.txt" in notes and "100 words" in notes
    rj = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert rj["table_stereo_lines"][0]["n_eval_lines"] == 6
    # a report without ORB-SLAM3 runs carries no such note
    md2 = rp.make_report([a], tmp_path / "rep2", with_plots=False).read_text()
    assert "ORBvoc" not in md2
