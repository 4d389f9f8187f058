"""Outside systems scored without code: a trajectory file (TUM / KITTI / EuRoC) becomes a run
folder with the built-in evaluation's digits, marked external, that the report includes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from plvo_bench.dataset.export import export_run
from plvo_bench.eval.external import ExternalError, guess_format
from plvo_bench.jobs.report import make_report
from plvo_bench.runs.external import score_external
from plvo_bench.runs.runner import run_method


@pytest.fixture(scope="module")
def builtin(tiny_clear, tmp_path_factory) -> Path:
    return run_method("orb", tiny_clear, mode="points", out=tmp_path_factory.mktemp("b") / "orb", progress=False)


def _metrics(d: Path) -> dict:
    return json.loads((d / "metrics.json").read_text())


def test_external_tum_scores_identically_to_the_builtin_run(builtin, tiny_clear, tmp_path):
    ext = score_external(builtin / "trajectory.tum", tiny_clear, tmp_path / "ext", name="orb-file", mode="points")
    a, b = _metrics(builtin), _metrics(ext)
    assert a["trajectory"]["ate"]["rmse"] > 0.01  # a real error, not a trivially equal 0
    assert b["trajectory"] == a["trajectory"]  # every number, to the last digit
    assert (ext / "ape.csv").read_bytes() == (builtin / "ape.csv").read_bytes()
    assert b["external"] is True and json.loads((ext / "run.json").read_text())["external"] is True
    assert b["source"]["format"] == "tum" and b["condition"] == a["condition"] == "clear"
    # what a trajectory cannot tell is null, never a measured zero
    assert b["matching"]["points"] is None and b["tracking"]["frames_tracked_pct"] is None
    assert b["timing"]["fps"] is None and b["tracking"]["frames_with_pose_pct"] == 100.0


@pytest.mark.parametrize("fmt", ["euroc", "kitti"])
def test_kitti_and_euroc_files_score_the_same_ate(builtin, tiny_clear, tmp_path, fmt):
    exp = export_run(builtin, tmp_path / fmt, fmt)
    f = exp / ("trajectory.csv" if fmt == "euroc" else "results/00.txt")
    assert guess_format(f) == fmt
    ext = score_external(f, tiny_clear, tmp_path / f"ext_{fmt}", name=f"orb-{fmt}", mode="points")
    a, b = _metrics(builtin)["trajectory"], _metrics(ext)["trajectory"]
    for k in ("rmse", "mean", "max", "n"):
        assert b["ate"][k] == pytest.approx(a["ate"][k], rel=1e-12, abs=1e-12)
    assert b["rpe_frame"]["trans_m"]["mean"] == pytest.approx(a["rpe_frame"]["trans_m"]["mean"], abs=1e-12)


def test_report_includes_the_external_row_marked_and_without_invented_counts(builtin, tiny_clear, tmp_path):
    ext = score_external(builtin / "trajectory.tum", tiny_clear, tmp_path / "ext", name="other-slam", mode="both")
    md = make_report([builtin, ext], tmp_path / "report", with_plots=True).read_text()
    (row,) = [line for line in md.splitlines() if line.startswith("| clear | other-slam [external]")]
    assert f"{_metrics(ext)['trajectory']['ate']['rmse']:.4f}" in row
    # Table II has no row for it: it has no matches (no '0' counts printed in its name)
    assert not [line for line in md.splitlines() if "other-slam" in line and "| points |" in line]
    rep = json.loads((tmp_path / "report" / "report.json").read_text())
    assert any(r.get("external") is True for r in rep["runs"])


def test_external_input_errors_are_one_clear_line(builtin, tiny_clear, tmp_path):
    short = tmp_path / "00.txt"
    short.write_text(" ".join(["1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0"]) + "\n")
    with pytest.raises(ExternalError, match="1 KITTI poses for a sequence of"):
        score_external(short, tiny_clear, tmp_path / "a")
    bad = tmp_path / "bad.csv"
    bad.write_text("#timestamp\n0,1,2\n")
    with pytest.raises(ExternalError, match="line 2: expected"):
        score_external(bad, tiny_clear, tmp_path / "b")
    with pytest.raises(ExternalError, match="mode: expected one of"):
        score_external(builtin / "trajectory.tum", tiny_clear, tmp_path / "c", mode="edges")
    with pytest.raises(ExternalError, match="not an external run"):
        score_external(builtin / "trajectory.tum", tiny_clear, builtin)  # never over a built-in run
    assert np.isfinite(_metrics(builtin)["trajectory"]["ate"]["rmse"])
