"""SOLD2 export: h5 layout, exact label round trip, label sharing, errors, idempotent rerun."""
from __future__ import annotations

import argparse
import json

import h5py
import numpy as np
import pytest

from plvo_bench.dataset.export_sold2 import ExportError, export_sold2, segments_to_labels
from plvo_bench.dataset.reader import Sequence
from plvo_bench.errors import PlvoError

SIZE = (128, 160)  # (H, W): non-uniform scaling of the 72x96 render, sides multiples of 8
CONDS = ("clear", "fog", "night", "glare")


@pytest.fixture(scope="module")
def export(tiny_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("sold2") / "ds"
    export_sold2([tiny_root / "tiny"], out, size=SIZE, progress=False)
    return out


def _read_h5(path):
    with h5py.File(path, "r") as f:
        return {k: (f[k]["junctions"][()], f[k]["line_map"][()]) for k in f}


def _to_resized(xy, src_hw, dst_hw):
    """Independent pixel-centre mapping (integer = pixel centre): u' = (u + 0.5) s - 0.5."""
    s = np.array([dst_hw[1] / src_hw[1], dst_hw[0] / src_hw[0]])
    return (np.asarray(xy, float) + 0.5) * s - 0.5


def test_h5_layout(export):
    m = json.loads((export / "export.json").read_text())
    labels = _read_h5(export / m["h5"])
    pngs = {p.stem for p in (export / "images").glob("*.png")}
    splits = json.loads((export / "splits.json").read_text())
    assert set(labels) == pngs == set(splits["train"]) | set(splits["val"])
    assert not set(splits["train"]) & set(splits["val"])
    assert len(labels) == m["counts"]["images"] == 4 * 3  # 4 conditions x 3 frames
    assert m["sold2_config"]["gt_source_train"] == m["sold2_config"]["gt_source_test"] == "plvo_sold2.h5"
    for key, (j, lm) in labels.items():
        n = j.shape[0]
        assert n > 0 and j.dtype == np.float32 and j.shape == (n, 2)
        assert lm.dtype == np.int32 and lm.shape == (n, n)
        assert np.array_equal(lm, lm.T) and not lm.diagonal().any()
        assert set(np.unique(lm)) <= {0, 1}
        assert lm.sum(1).min() >= 1  # every junction ends a line
        assert j[:, 0].min() >= 0 and j[:, 0].max() <= SIZE[0] - 1  # rows
        assert j[:, 1].min() >= 0 and j[:, 1].max() <= SIZE[1] - 1  # cols
    from plvo_bench.dataset.formats import read_png

    read_png(export / "images" / f"{key}.png", dtype=np.uint8, shape=SIZE)
    assert (export / "preview.png").is_file() and (export / "README.md").is_file()


def test_junctions_round_trip(tiny_root, tmp_path):
    """Every kept GT segment's endpoints, in (row, col) of the resized frame, are junctions
    connected in line_map (merge tolerance ~0 so junctions are the endpoints themselves)."""
    out = export_sold2([tiny_root / "tiny"], tmp_path / "ds", conditions=["clear"], size=SIZE,
                       merge_px=1e-4, min_length_px=4.0, preview=0, progress=False)
    labels = _read_h5(out / "export_datasets" / "plvo_sold2.h5")
    seq = Sequence.open(tiny_root / "tiny" / "clear")
    hw = (seq.intrinsics.height, seq.intrinsics.width)
    checked = 0
    for i in range(len(seq)):
        j, lm = labels[f"tiny__clear__left_{i:06d}"]
        seg = seq.lines(i)[0].segments.reshape(-1, 2, 2)
        p = _to_resized(seg, hw, SIZE)
        p[..., 0] = np.clip(p[..., 0], 0, SIZE[1] - 1)
        p[..., 1] = np.clip(p[..., 1], 0, SIZE[0] - 1)
        for a_xy, b_xy in p[np.linalg.norm(p[:, 0] - p[:, 1], axis=1) >= 4.0]:
            da = np.linalg.norm(j - a_xy[::-1], axis=1)
            db = np.linalg.norm(j - b_xy[::-1], axis=1)
            assert da.min() < 1e-3 and db.min() < 1e-3
            assert lm[da.argmin(), db.argmin()] == 1
            checked += 1
        assert lm.sum() // 2 <= len(seg)
    assert checked > 20


def test_same_frame_shares_labels(export):
    with h5py.File(export / "export_datasets" / "plvo_sold2.h5", "r") as f:
        for i in range(3):
            keys = [f"tiny__{c}__left_{i:06d}" for c in CONDS]
            ref = f[keys[0]]
            for k in keys[1:]:
                assert f[k] == ref  # the same HDF5 object (hard link), not a copy
                assert np.array_equal(f[k]["junctions"][()], ref["junctions"][()])
        assert f["tiny__clear__left_000000"] != f["tiny__clear__left_000002"]
    splits = json.loads((export / "splits.json").read_text())
    for i in range(3):
        owners = {name for name, keys in splits.items() for c in CONDS
                  if f"tiny__{c}__left_{i:06d}" in keys}
        assert len(owners) == 1  # a frame never straddles train/val
    from plvo_bench.dataset.formats import read_png

    clear = read_png(export / "images" / "tiny__clear__left_000000.png", dtype=np.uint8, shape=SIZE)
    fog = read_png(export / "images" / "tiny__fog__left_000000.png", dtype=np.uint8, shape=SIZE)
    assert np.abs(clear.astype(int) - fog.astype(int)).mean() > 1.0


def test_labels_merge_drop_and_clip():
    # A 20 px square whose corners meet within 1 px, plus one 3 px segment and one at the border.
    sq = np.array([[10, 10, 30, 10], [30.6, 10, 30, 30], [30, 30.4, 10, 30], [10, 30, 10, 10.5]])
    extra = np.array([[50, 50, 53, 50], [-0.5, 40, 20, 40]])
    lab = segments_to_labels(np.vstack([sq, extra]), (64, 64), min_length_px=8.0, merge_px=1.5)
    assert lab.dropped_short == 1 and lab.num_lines == 5 and len(lab.junctions) == 6
    deg = lab.line_map.sum(1)
    assert sorted(deg.tolist()) == [1, 1, 2, 2, 2, 2]
    corner = np.linalg.norm(lab.junctions - [10.25, 10.0], axis=1)  # mean of (10,10),(10.5,10)
    assert corner.min() < 1e-5
    assert np.linalg.norm(lab.junctions - [40.0, 0.0], axis=1).min() < 1e-5  # clipped col -0.5 -> 0


@pytest.mark.parametrize("size", [(500, 512), (512, 0), (512,), ("a", 512)])
def test_bad_size(tiny_root, tmp_path, size):
    with pytest.raises(PlvoError, match="size"):
        export_sold2([tiny_root / "tiny"], tmp_path / "ds", size=size, progress=False)
    assert not (tmp_path / "ds").exists()


def test_bad_sources(tiny_root, tmp_path):
    with pytest.raises(ExportError, match="condition folder.*tiny"):
        export_sold2([tiny_root / "tiny" / "clear"], tmp_path / "a", progress=False)
    with pytest.raises(ExportError, match="not a directory"):
        export_sold2([tmp_path / "missing"], tmp_path / "b", progress=False)
    with pytest.raises(ExportError, match="'snow' not rendered.*clear"):
        export_sold2([tiny_root / "tiny"], tmp_path / "c", conditions=["snow"], progress=False)
    with pytest.raises(ExportError, match="no conditions"):
        export_sold2([tiny_root / "tiny"], tmp_path / "d", conditions=[], progress=False)
    with pytest.raises(ExportError, match="no condition folders"):
        export_sold2([tiny_root], tmp_path / "e", progress=False)
    with pytest.raises(ExportError, match="unknown sequence 'other'"):
        export_sold2([tiny_root / "tiny"], tmp_path / "f", split={"train": ["tiny"], "val": ["other"]},
                     progress=False)


def test_idempotent_rerun(tiny_root, tmp_path):
    kw = dict(conditions=["clear", "night"], size=(72, 96), progress=False)
    out = export_sold2([tiny_root / "tiny"], tmp_path / "ds", **kw)
    files = {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.suffix != ".h5"}
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "images").glob("*.png")}
    labels = _read_h5(out / "export_datasets" / "plvo_sold2.h5")
    export_sold2([tiny_root / "tiny"], out, **kw)
    assert {p: p.read_bytes() for p in files} == files
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes  # finished images are kept
    again = _read_h5(out / "export_datasets" / "plvo_sold2.h5")
    assert again.keys() == labels.keys()
    assert all(np.array_equal(again[k][0], labels[k][0]) and np.array_equal(again[k][1], labels[k][1])
               for k in labels)
    assert not [p for p in out.rglob("*.tmp*")]
    with pytest.raises(ExportError, match="other parameters"):
        export_sold2([tiny_root / "tiny"], out, **{**kw, "size": (64, 96)})
    export_sold2([tiny_root / "tiny"], out, **{**kw, "size": (64, 96)}, overwrite=True)
    assert json.loads((out / "export.json").read_text())["size_hw"] == [64, 96]
    export_sold2([tiny_root / "tiny"], out, **{**kw, "conditions": ["clear"]}, overwrite=True)
    assert {p.stem.split("__")[1] for p in (out / "images").glob("*.png")} == {"clear"}


def test_split_by_sequence_and_cli(tiny_root, tmp_path, capsys):
    from plvo_bench.harness import export as cli

    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers())
    args = parser.parse_args(["export-sold2", str(tiny_root / "tiny"), "--out", str(tmp_path / "ds"),
                              "--conditions", "clear", "fog", "--size", "72", "96",
                              "--val-sequences", "tiny", "--no-progress"])
    assert args.func(args) == 0
    assert "6 images" in capsys.readouterr().out
    splits = json.loads((tmp_path / "ds" / "splits.json").read_text())
    assert splits["train"] == [] and len(splits["val"]) == 6
    bad = parser.parse_args(["export-sold2", str(tiny_root / "tiny"), "--out", str(tmp_path / "x"),
                             "--size", "70", "96"])
    with pytest.raises(PlvoError, match="multiples of 8"):
        bad.func(bad)
