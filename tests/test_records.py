"""FrameRecord files (plvo_bench.vo.records): every field round-trips, the entry order is the
one of the files written so far, and records from before later fields load with defaults."""

from __future__ import annotations

import dataclasses
import json
import zipfile

import numpy as np
import pytest

from plvo_bench.errors import PlvoError
from plvo_bench.vo.records import load_record, load_records, save_record, save_records
from plvo_bench.vo.types import FrameRecord

# the member order of records written before the field lists were derived from the dataclass
SCHEMA1_ORDER = [
    "kpts_prev",
    "kpts_cur",
    "point_matches",
    "lines_prev",
    "lines_cur",
    "line_matches",
    "lines3d_idx",
    "lines3d_cur",
    "point_scores",
    "line_scores",
    "index",
    "n_point_inliers",
    "n_line_inliers",
    "n_stereo_points",
    "n_stereo_lines",
    "timestamp",
    "status",
    "timings",
    "ref_index",
]


def _full_record() -> FrameRecord:
    rng = np.random.default_rng(0)
    return FrameRecord(
        7,
        0.7,
        "fallback",
        kpts_prev=rng.random((5, 2), np.float32),
        kpts_cur=rng.random((6, 2), np.float32),
        point_matches=np.array([[0, 1], [2, 3]]),
        lines_prev=rng.random((3, 4), np.float32),
        lines_cur=rng.random((2, 4), np.float32),
        line_matches=np.array([[1, 0]]),
        point_scores=np.array([0.5, 0.25], np.float32),
        line_scores=np.array([0.75], np.float32),
        n_point_inliers=2,
        n_line_inliers=1,
        n_stereo_points=4,
        n_stereo_lines=2,
        timings={"detect": 0.01, "total": 0.05},
        ref_index=5,
        lines3d_idx=np.array([0, 1]),
        lines3d_cur=rng.random((2, 2, 3)),
    )


def test_every_field_round_trips_in_the_schema1_order(tmp_path):
    rec = _full_record()
    save_record(tmp_path / "r.npz", rec)
    with zipfile.ZipFile(tmp_path / "r.npz") as z:
        assert [n.removesuffix(".npy") for n in z.namelist()] == SCHEMA1_ORDER
    back = load_record(tmp_path / "r.npz")
    for f in dataclasses.fields(FrameRecord):
        a, b = getattr(rec, f.name), getattr(back, f.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and np.array_equal(a, b), f.name
        else:
            assert a == b, f.name


def test_unset_optional_fields_and_older_records(tmp_path):
    save_record(tmp_path / "r.npz", FrameRecord(1, 0.1, "ok"))
    with zipfile.ZipFile(tmp_path / "r.npz") as z:
        assert "point_scores.npy" not in z.namelist()
    back = load_record(tmp_path / "r.npz")
    assert back.point_scores is None and back.ref_index is None and back.timings == {}
    # a record written before ref_index and the stereo lines existed
    old = {k: v for k, v in np.load(tmp_path / "r.npz").items() if k not in ("ref_index", "lines3d_idx", "lines3d_cur")}
    np.savez_compressed(tmp_path / "old.npz", **old)
    back = load_record(tmp_path / "old.npz")
    assert back.ref_index is None and back.lines3d_cur.shape == (0, 2, 3)
    del old["kpts_prev"]
    np.savez_compressed(tmp_path / "bad.npz", **old)
    with pytest.raises(PlvoError, match="bad.npz: not a frame record.*kpts_prev"):
        load_record(tmp_path / "bad.npz")


def test_save_records_replaces_an_older_run(tmp_path):
    save_records(tmp_path, [FrameRecord(i, 0.1 * i, "ok") for i in range(3)])
    save_records(tmp_path, [FrameRecord(0, 0.0, "init")])
    assert [r.status for r in load_records(tmp_path)] == ["init"]
    assert json.loads(str(np.load(tmp_path / "matches" / "000000.npz")["timings"])) == {}
    with pytest.raises(PlvoError, match="no per-frame match files"):
        load_records(tmp_path / "nope")
