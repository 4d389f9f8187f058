"""The rerun recording of a sequence and of a run, read back with rerun's own Python reader:
every entity on every frame, with the sequence's own numbers in it."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

rr_chunk = pytest.importorskip("rerun.chunk", reason="optional extra 'viewer' (rerun-sdk) not installed")

from plvo_bench.dataset.reader import Sequence  # noqa: E402
from plvo_bench.runs.runner import run_method  # noqa: E402
from plvo_bench.viz.rerun_view import ViewError, view  # noqa: E402

PER_FRAME = (
    "/images/left",
    "/images/right",
    "/images/left/gt_lines",
    "/images/right/gt_lines",
    "/world/camera",
    "/world/camera/image",
    "/world/gt_lines_dynamic",
)
STATIC = ("/world/gt_lines", "/world/trajectory/gt")


def read_rrd(path: Path) -> tuple[dict[str, set[int]], dict[str, dict[int, dict]], dict[str, dict]]:
    """entity -> frames logged, entity -> frame -> row (as Python values), entity -> static row."""
    frames: dict[str, set[int]] = defaultdict(set)
    rows: dict[str, dict[int, dict]] = defaultdict(dict)
    static: dict[str, dict] = {}
    for chunk in rr_chunk.RrdReader(path).store().stream():
        data = chunk.to_record_batch().to_pydict()
        if chunk.is_static:
            static.setdefault(chunk.entity_path, {}).update({k: v[0] for k, v in data.items()})
            continue
        for k, f in enumerate(data.get("frame", [])):
            frames[chunk.entity_path].add(int(f))
            rows[chunk.entity_path].setdefault(int(f), {}).update({c: v[k] for c, v in data.items()})
    return frames, rows, static


@pytest.fixture(scope="module")
def run_dir(tiny_clear, tmp_path_factory) -> Path:
    return run_method("orb+lsd-lbd", tiny_clear, out=tmp_path_factory.mktemp("vrun") / "r", progress=False)


def test_run_recording_has_every_entity_on_every_frame(run_dir, tiny_clear):
    seq = Sequence.open(tiny_clear)
    out = view(run_dir)
    assert out == run_dir / "view.rrd" and out.stat().st_size > 0
    frames, rows, static = read_rrd(out)
    every = set(range(len(seq)))
    for e in (*PER_FRAME, "/images/left/point_matches", "/images/left/line_matches", "/metrics/ape_m"):
        assert frames[e] == every, e
    for e in (*STATIC, "/world/trajectory/estimate"):
        assert e in static, e
    # the numbers are the sequence's and the run's own
    gt_path = np.array(static["/world/trajectory/gt"]["LineStrips3D:strips"][0])
    assert np.abs(gt_path - seq.poses_left[:, :3, 3]).max() < 1e-5  # rerun stores float32
    for i in range(len(seq)):
        strips = rows["/images/left/gt_lines"][i]["LineStrips2D:strips"]
        assert len(strips) == len(seq.lines(i)[0])
        assert np.allclose(np.array(strips).reshape(-1, 4), seq.lines(i)[0].segments, atol=1e-4)
    ape = [rows["/metrics/ape_m"][i]["Scalars:scalars"][0] for i in range(len(seq))]
    want = np.loadtxt(run_dir / "ape.csv", delimiter=",", skiprows=1)[:, 1]
    assert np.allclose(ape, want)
    n_static = len(static["/world/gt_lines"]["LineStrips3D:strips"])
    assert n_static == int(np.sum(~np.isin(seq.lines3d.instance_id, seq.dynamic_ids))) > 0


def test_point_matches_are_the_records_flow(run_dir, tiny_clear):
    from plvo_bench.vo.records import load_records

    recs = {r.index: r for r in load_records(run_dir)}
    assert sum(len(r.point_matches) for r in recs.values()) > 0  # not a vacuous check
    _, rows, _ = read_rrd(view(run_dir, run_dir / "again.rrd"))
    for i, r in recs.items():
        strips = rows["/images/left/point_matches"][i]["LineStrips2D:strips"]
        assert len(strips) == len(r.point_matches)
        if len(r.point_matches):
            m = r.point_matches[0]
            assert np.allclose(strips[0], [r.kpts_prev[m[0]], r.kpts_cur[m[1]]], atol=1e-3)


def test_sequence_recording_and_its_refusals(tiny_clear, tmp_path):
    seq = Sequence.open(tiny_clear)
    with pytest.raises(ViewError, match="give --rrd"):
        view(tiny_clear)  # never written into a checksummed sequence folder
    frames, _, static = read_rrd(view(tiny_clear, tmp_path / "seq.rrd"))
    every = set(range(len(seq)))
    for e in (*PER_FRAME, "/metrics/speed_mps", "/metrics/gt_lines_left"):
        assert frames[e] == every, e
    assert set(STATIC) <= set(static) and "/world/trajectory/estimate" not in static
    assert "/images/left/point_matches" not in frames  # a sequence has no matches
    seq.verify_checksums()  # and the sequence folder is untouched
