"""SOLD2 export: read back through a reader written from SOLD2's documented loading rules,
bounded clustering, segment accounting, world-level split, resume, config and CLI errors."""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from plvo_bench.dataset.export_sold2 import (
    ExportConfig,
    ExportError,
    config_from_dict,
    export_sold2,
    load_config,
    sold2_key,
)
from plvo_bench.dataset.sold2_labels import LabelParams, cluster_endpoints, lcnn_label, segments_to_labels
from plvo_bench.errors import PlvoError

ROOT = Path(__file__).resolve().parents[1]
SIZE = (128, 160)  # (H, W): non-uniform scaling of the 72x96 render, sides multiples of 8


@pytest.fixture(scope="module")
def second_world(tmp_path_factory) -> Path:
    """scenarios/tiny.toml with another seed (a second world), clear + fog, 3 frames."""
    from plvo_bench.jobs.render import render_scenario

    root = tmp_path_factory.mktemp("world12")
    text = (ROOT / "scenarios" / "tiny.toml").read_text()
    text = text.replace('name = "tiny"', 'name = "tinyb"').replace("seed = 11", "seed = 12")
    (root / "tinyb.toml").write_text(text)
    render_scenario(
        root / "tinyb.toml",
        root / "out",
        conditions=["clear", "fog"],
        frames=3,
        progress=False,
        cache_dir=root / ".cache",
    )
    return root / "out"


@pytest.fixture(scope="module")
def export(tiny_root, second_world, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sold2") / "ds"
    export_sold2([tiny_root / "tiny", second_world], out, ExportConfig(size=SIZE), progress=False)
    return out


# ----------------------------------------------------------------------------- SOLD2 reader


def _yaml_values(text: str) -> dict:
    """The few top-level scalars and preprocessing.resize of the yaml, without PyYAML."""
    out = {}
    for key in ("dataset_name", "gt_source_train", "gt_source_test", "gray_scale"):
        m = re.search(rf"^{key}:\s*\"?([^\"\s#]+)\"?", text, re.M)
        out[key] = m.group(1) if m else None
    m = re.search(r"^preprocessing:\n\s+resize:\s*\[(\d+),\s*(\d+)\]", text, re.M)
    out["resize"] = [int(m.group(1)), int(m.group(2))] if m else None
    return out


def sold2_read(dataset_root: Path, yaml_name: str) -> dict[str, list[dict]]:
    """What SOLD2's Wireframe dataset does on its way to the first batch, from its rules:
    DATASET_ROOT/wireframe/{train,valid}/*.png sorted, ``<img>_label.npz`` beside each
    (``<prefix[:-2]>_line.mat`` too in test mode), h5 at DATASET_ROOT/export_datasets keyed
    by the zero-padded index (num_pad = ceil(log10(n)) + 1), junctions (N, 2) float32
    (row, col) and line_map (N, N) int32 in the resize frame, 3-channel images for
    gray_scale: true (skimage rgb2gray)."""
    from plvo_bench.dataset.formats import read_png

    cfg = _yaml_values((dataset_root / yaml_name).read_text())
    assert cfg["dataset_name"] == "wireframe"  # the only name get_dataset maps to this layout
    h, w = cfg["resize"]
    assert h % 8 == 0 and w % 8 == 0
    out = {}
    for mode, folder in (("train", "train"), ("test", "valid")):
        d = dataset_root / "wireframe" / folder
        images = sorted(str(d / n) for n in __import__("os").listdir(d) if Path(n).suffix == ".png")
        assert images, f"empty {d}: SOLD2's log10(len) fails"
        num_pad = int(math.ceil(math.log10(len(images))) + 1)
        h5_path = dataset_root / "export_datasets" / cfg[f"gt_source_{mode}"]
        items = []
        with h5py.File(h5_path, "r") as f:
            assert len(f.keys()) == len(images)
            for idx, img_path in enumerate(images):
                prefix = img_path.split(".png")[0]
                assert Path(prefix + "_label.npz").is_file()
                if mode == "test":
                    assert Path(prefix[:-2] + "_line.mat").is_file()
                label = dict(np.load(prefix + "_label.npz"))
                key = "0" * (num_pad - len(str(idx))) + str(idx)
                j, lm = f[key]["junctions"][()], f[key]["line_map"][()]
                img = read_png(img_path, dtype=np.uint8)
                assert img.shape == (h, w, 3) and cfg["gray_scale"] == "True"
                items.append(
                    {"key": key, "path": img_path, "junctions": j, "line_map": lm, "label": label, "image": img}
                )
        out[mode] = items
    return out


def test_sold2_reader_accepts_the_export(export):
    data = sold2_read(export, "sold2_wireframe_plvo.yaml")
    m = json.loads((export / "export.json").read_text())
    assert {k: len(v) for k, v in data.items()} == {
        "train": m["counts"]["images"]["train"],
        "test": m["counts"]["images"]["valid"],
    }
    for item in data["train"] + data["test"]:
        j, lm = item["junctions"], item["line_map"]
        n = len(j)
        assert n > 0 and j.dtype == np.float32 and j.shape == (n, 2)
        assert lm.dtype == np.int32 and lm.shape == (n, n)
        assert np.array_equal(lm, lm.T) and not lm.diagonal().any() and set(np.unique(lm)) <= {0, 1}
        assert lm.sum(1).min() >= 1  # every junction ends a line
        assert 0 <= j[:, 0].min() and j[:, 0].max() <= SIZE[0] - 1  # rows
        assert 0 <= j[:, 1].min() and j[:, 1].max() <= SIZE[1] - 1  # cols
        assert np.array_equal(item["image"][..., 0], item["image"][..., 2])  # gray in 3 channels
        lab = item["label"]
        # L-CNN junc on the 128 grid: SOLD2's junc * size / 128 gives back the h5 junctions
        back = lab["junc"][:, :2] * np.array(SIZE) / 128
        assert np.allclose(back, j, atol=1e-3)
        assert lab["Lpos"].shape == (lm.sum() // 2, 2) and lab["Lpos"].dtype == np.int64
        assert all(lm[a, b] for a, b in lab["Lpos"]) and not any(lm[a, b] for a, b in lab["Lneg"])
        assert lab["jmap"].shape == (1, 128, 128) and lab["jmap"].sum() > 0 and lab["lmap"].max() > 0
    assert (export / "preview.png").is_file() and (export / "README.md").is_file()


def test_rows_and_cols_are_not_swapped(export):
    """A junction's (row, col) sits where the GT line endpoint is in the image: the h5 of the
    first valid image against its source GT, mapped independently."""
    from plvo_bench.dataset.reader import Sequence

    data = sold2_read(export, "sold2_wireframe_plvo.yaml")
    item = next(i for i in data["test"] + data["train"] if "tiny__clear__left_000000" in i["path"])
    seq_dir = json.loads((export / "export.json").read_text())["sources"]
    src = next(s for s in seq_dir if s["sequence"] == "tiny")["paths"][0]
    seq = Sequence.open(export / src)  # recorded relative to the export folder
    hw = (seq.intrinsics.height, seq.intrinsics.width)
    seg = seq.lines(0)[0].segments.reshape(-1, 2, 2).astype(float)
    xy = (seg + 0.5) * np.array([SIZE[1] / hw[1], SIZE[0] / hw[0]]) - 0.5
    inside = (xy[..., 0] >= 0) & (xy[..., 0] <= SIZE[1] - 1) & (xy[..., 1] >= 0) & (xy[..., 1] <= SIZE[0] - 1)
    rc = xy[inside][:, ::-1]
    d = np.linalg.norm(item["junctions"][:, None] - rc[None], axis=2).min(0)
    assert np.median(d) < 1e-3 and d.max() <= 1.5 + 1e-6


def test_padded_keys_follow_sold2():
    assert [sold2_key(i, 1) for i in range(1)] == ["0"]
    assert sold2_key(9, 10) == "09" and sold2_key(10, 11) == "010" and sold2_key(99, 100) == "099"
    assert sold2_key(5, 101) == "0005"


# ----------------------------------------------------------------------------- labels


def test_chain_does_not_collapse_and_radius_is_bounded():
    chain = np.stack([np.arange(21.0), np.zeros(21)], axis=1)  # 1 px apart: single linkage joins all
    labels, centres = cluster_endpoints(chain, 1.5)
    assert len(centres) >= 7
    assert np.linalg.norm(chain - centres[labels], axis=1).max() <= 1.5
    # Two segments in a chain of ends 1 px apart keep distinct junctions.
    segs = np.array([[10, 10, 40, 10], [11, 10, 11, 40], [12, 10, 60, 30], [13, 10, 13, 50]], float)
    lab = segments_to_labels(segs, (64, 64), LabelParams(merge_px=1.5))
    assert len(lab.junctions) >= 6
    assert lab.stats.max_junction_dist_px <= 1.5 and lab.stats.as_dict()["junctions_over_1.5px"] == 0


def test_random_endpoints_never_exceed_the_cap():
    rng = np.random.default_rng(3)
    base = rng.uniform(5, 120, (60, 2))
    pts = np.repeat(base, 6, axis=0) + rng.normal(0, 0.8, (360, 2))  # blobs wider than the cap
    labels, centres = cluster_endpoints(pts, 1.5)
    assert np.linalg.norm(pts - centres[labels], axis=1).max() <= 1.5 + 1e-12


def test_counts_invariant_with_every_reason():
    sq = np.array([[10, 10, 30, 10], [30.6, 10, 30, 30], [30, 30.4, 10, 30], [10, 30, 10, 10.5]])
    extra = np.array(
        [
            [50, 50, 53, 50],  # short
            [-0.5, 40, 20, 40],  # border end: clipped along the line to col 0
            [10.2, 10, 30, 10.3],  # duplicate of the first side: merged
            [-5, -5, -1, -1],
        ]
    )  # outside
    lab = segments_to_labels(np.vstack([sq, extra]), (64, 64))
    st = lab.stats.as_dict()
    assert st["gt_segments"] == 8 and st["dropped"]["short"] == 1 and st["dropped"]["outside"] == 1
    assert st["merged"] == 1 and st["kept"] == 5 == lab.num_lines
    assert st["dropped_total"] + st["merged"] + st["kept"] == st["gt_segments"]
    assert np.linalg.norm(lab.junctions - [40.0, 0.0], axis=1).min() < 1e-9


def test_nms_one_junction_per_cell_and_cap():
    rng = np.random.default_rng(0)
    segs = rng.uniform(0, 127, (400, 4))
    lab = segments_to_labels(segs, (128, 128), LabelParams(nms="cell", max_junctions=50))
    st = lab.stats.as_dict()
    cells = np.round(lab.junctions).astype(int) // 8
    assert len({tuple(c) for c in cells}) == len(cells) <= 50
    assert st["junctions_before_nms"] > st["junctions"] and st["dropped"]["nms_cell"] > 0
    assert st["dropped_total"] + st["merged"] + st["kept"] == st["gt_segments"] == 400
    npz = lcnn_label(lab, (128, 128))
    assert npz["Lneg"].shape[1] == 2 and len(npz["Lneg"]) <= 4000


def test_export_counts_invariant(export):
    m = json.loads((export / "export.json").read_text())
    for st in [m["counts"]["segments"], *m["counts"]["segments_by_split"].values()]:
        assert st["dropped_total"] + st["merged"] + st["kept"] == st["gt_segments"] > 0
        assert st["junctions_over_1.5px"] == 0 and st["max_junction_dist_px"] <= 1.5


# ----------------------------------------------------------------------------- split


def test_split_is_by_world(export):
    m = json.loads((export / "export.json").read_text())
    assert m["worlds"]["train"] and m["worlds"]["valid"]
    assert not set(m["worlds"]["train"]) & set(m["worlds"]["valid"])
    world_of = {s["sequence"]: s["world"] for s in m["sources"]}
    for folder, split in (("train", "train"), ("valid", "valid")):
        for p in (export / "wireframe" / folder).glob("*.png"):
            assert world_of[p.name.split("__")[0]] in m["worlds"][split]


def test_val_worlds_and_single_world_refused(tiny_root, second_world, tmp_path):
    out = export_sold2(
        [tiny_root / "tiny", second_world],
        tmp_path / "a",
        ExportConfig(size=SIZE, conditions=("clear",), val_worlds=("tiny",)),
        progress=False,
        preview=0,
    )
    m = json.loads((out / "export.json").read_text())
    assert m["worlds"] == {"train": [12], "valid": [11]}
    with pytest.raises(ExportError, match="both wireframe/train and wireframe/valid"):
        export_sold2([tiny_root / "tiny"], tmp_path / "b", ExportConfig(size=SIZE), progress=False)
    with pytest.raises(ExportError, match="unknown world 99"):
        export_sold2(
            [tiny_root / "tiny", second_world],
            tmp_path / "c",
            ExportConfig(size=SIZE, val_worlds=(99,)),
            progress=False,
        )


# ----------------------------------------------------------------------------- resume, errors


def test_resume_keeps_images_and_cleans_temporaries(tiny_root, second_world, tmp_path):
    cfg = ExportConfig(size=(72, 96), conditions=("clear", "fog"))
    out = export_sold2([tiny_root / "tiny", second_world], tmp_path / "ds", cfg, progress=False)
    pngs = sorted((out / "wireframe").rglob("*.png"))
    mtimes = {p: p.stat().st_mtime_ns for p in pngs}
    h5 = {p.name: p.read_bytes() for p in (out / "export_datasets").glob("*.h5")}
    (out / "wireframe" / "train" / ".x.png.ab12.tmp.png").write_bytes(b"junk")  # a killed write
    (out / "wireframe" / "wireframe_train_cache.pkl").write_bytes(b"stale")  # SOLD2's file cache
    export_sold2([tiny_root / "tiny", second_world], out, cfg, progress=False)
    assert {p: p.stat().st_mtime_ns for p in pngs} == mtimes
    assert sorted((out / "wireframe").rglob("*.png")) == pngs
    assert not (out / "wireframe" / "wireframe_train_cache.pkl").exists()
    for name, _data in h5.items():
        with h5py.File(out / "export_datasets" / name) as f:
            assert len(f) == len([p for p in pngs if p.parent.name == name.split("_")[-1][:-3]])
    with pytest.raises(ExportError, match="other parameters"):
        export_sold2([tiny_root / "tiny", second_world], out, ExportConfig(size=(64, 96)), progress=False)


def test_strict_config(tmp_path):
    with pytest.raises(ExportError, match="key 'merge_pix': unknown key"):
        config_from_dict({"merge_pix": 1.0})
    with pytest.raises(ExportError, match=r"key 'merge_px'.*\[0, 1.5\]"):
        config_from_dict({"merge_px": 3.0})
    with pytest.raises(ExportError, match="key 'nms'"):
        config_from_dict({"nms": "top"})
    with pytest.raises(ExportError, match="key 'size'.*multiples of 8"):
        config_from_dict({"size": [500, 512]})
    p = tmp_path / "e.toml"
    p.write_text('nms = "cell"\nmax_junctions = 200\nsize = [256, 256]\n')
    cfg = load_config(p)
    assert cfg.nms == "cell" and cfg.max_junctions == 200 and cfg.size == (256, 256)
    p.write_text("colour = 1\n")
    with pytest.raises(ExportError, match=f"{re.escape(str(p))}: key 'colour'"):
        load_config(p)


def test_bad_sources(tiny_root, tmp_path):
    with pytest.raises(ExportError, match="folder not found"):
        export_sold2([tmp_path / "missing"], tmp_path / "b", progress=False)
    with pytest.raises(ExportError, match="'snow' of drive 'tiny' not rendered"):
        export_sold2([tiny_root / "tiny"], tmp_path / "c", ExportConfig(conditions=("snow",)), progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(PlvoError, match="no rendered sequence"):
        export_sold2([tmp_path / "empty"], tmp_path / "d", progress=False)


def test_cli(tiny_root, second_world, tmp_path, capsys):
    from plvo_bench.harness import export as cli

    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers())
    args = parser.parse_args(
        [
            "export-sold2",
            str(tiny_root / "tiny"),
            str(second_world),
            "--out",
            str(tmp_path / "ds"),
            "--conditions",
            "clear",
            "--size",
            "72",
            "96",
            "--val-worlds",
            "12",
            "--nms",
            "cell",
            "--no-progress",
        ]
    )
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "worlds [11] / [12]" in text and "= dropped" in text
    assert json.loads((tmp_path / "ds" / "export.json").read_text())["config"]["nms"] == "cell"
    bad = parser.parse_args(
        ["export-sold2", str(tiny_root / "tiny"), "--out", str(tmp_path / "x"), "--size", "70", "96"]
    )
    with pytest.raises(PlvoError, match="multiples of 8"):
        bad.func(bad)
