"""The learned line detector `sold2-lite`: network shapes, labels, SOLD2-style extraction,
a few training steps on drawn rectangles, checkpoints, strict configs and the CLI
(all fast: 64x48 images, tens of steps)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers.drawn_lines import rect_edges, write_drawn_sequence

from plvo_bench.cli import main
from plvo_bench.errors import ConfigError, PlvoError
from plvo_bench.eval.line_detection import score_image
from plvo_bench.features import LINE_DETECTORS
from plvo_bench.jobs.train_detector import detection_score, load_config
from plvo_bench.learned import detector_data, line_detector, line_extraction, train_detector
from plvo_bench.learned.detector_data import DUSTBIN, DetectorData, frame_labels, heatmap_labels, junction_labels
from plvo_bench.learned.line_detector import HeatmapLineNet, Sold2Lite, predict_maps
from plvo_bench.registry import merge_config, unranged_keys

ROOT = Path(__file__).resolve().parents[1]
STILL = {"flip": False, "gamma": [1.0, 1.0], "gain": [1.0, 1.0], "offset": [0.0, 0.0], "blur_prob": 0.0}
TINY = {
    "train": {"steps": 12, "batch_size": 4, "crop": [48, 64], "lr": 3e-3, "val_every": 6, "checkpoint_every": 4},
    "augment": {**STILL, "noise_std": [0.0, 0.0]},
    "data": {"cameras": ["left"], "val_stride": 1},
}


# ----------------------------------------------------------------------------- network


def test_network_shapes_and_size():
    net = HeatmapLineNet().eval()
    out = net(torch.rand(2, 1, 48, 64))
    assert out["junction_logits"].shape == (2, 65, 6, 8) and out["heatmap_logits"].shape == (2, 1, 48, 64)
    n = sum(p.numel() for p in net.parameters())
    assert 0.3e6 <= n <= 2e6, n  # a CPU trains it in an hour or two
    prob, heat = predict_maps(net, np.zeros((50, 70), np.uint8))  # padded to the 8-px cells and cropped back
    assert prob.shape == heat.shape == (50, 70) and prob.dtype == np.float32
    assert 0.0 <= prob.min() and prob.max() <= 1.0 and 0.0 <= heat.min() and heat.max() <= 1.0


def test_untrained_detector_runs_and_respects_the_interface():
    det = LINE_DETECTORS.create("sold2-lite", weights="untrained", max_lines=7)
    img = np.random.default_rng(0).integers(0, 255, (48, 64), dtype=np.uint8)
    lines = det(img)
    assert lines.segments.dtype == np.float32 and lines.segments.shape[1] == 4 and len(lines) <= 7
    assert len(lines) == 0 or lines.lengths.min() >= 20.0
    with pytest.raises(PlvoError, match="grayscale uint8"):
        det(np.zeros((48, 64, 3), np.uint8))


def test_missing_weights_name_the_file_and_the_training_command(tmp_path):
    with pytest.raises(
        PlvoError, match=r"nope\.pt: line-detector weights file not found; train them with 'plvo-bench train-detector"
    ):
        LINE_DETECTORS.create("sold2-lite", weights=str(tmp_path / "nope.pt"))
    if not line_detector.SHIPPED_FILE.is_file():
        with pytest.raises(
            PlvoError, match="no shipped line-detector weights; train them with 'plvo-bench train-detector"
        ):
            LINE_DETECTORS.create("sold2-lite")
    bad = tmp_path / "other.pt"
    torch.save({"kind": "point_gnn", "model": {}}, bad)
    with pytest.raises(PlvoError, match="not a line-detector checkpoint"):
        LINE_DETECTORS.create("sold2-lite", weights=str(bad))


def test_importing_the_features_does_not_import_torch():
    code = (
        "import sys, plvo_bench.features as f; assert 'sold2-lite' in f.LINE_DETECTORS; print('torch' in sys.modules)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stderr


# ----------------------------------------------------------------------------- extraction


def _perfect_maps(segs: np.ndarray, junctions: np.ndarray, size=(48, 64)) -> tuple[np.ndarray, np.ndarray]:
    prob = np.zeros(size, np.float32)
    xy = np.rint(junctions).astype(int)
    prob[xy[:, 1], xy[:, 0]] = 1.0
    return prob, heatmap_labels(segs, size)


def test_extraction_recovers_a_rectangle_from_perfect_maps():
    edges = rect_edges(10, 8, 50, 40)  # 40 x 32 px
    corners = edges[:, :2]
    mid = np.array([[30.0, 7.5]])  # a junction halfway along the top edge (a T-junction)
    prob, heat = _perfect_maps(edges, np.concatenate([corners, mid]))
    segs = line_extraction.extract_lines(prob, heat, {"min_length": 10.0})
    assert len(segs) == 4  # the top edge once, end to end; no diagonal (no heat inside the box)
    c = score_image(segs, edges)
    assert c.precision == 1.0 and c.recall == 1.0 and c.length_recall > 0.97


def test_extraction_of_empty_maps_and_bad_config():
    z = np.zeros((24, 32), np.float32)
    assert line_extraction.extract_lines(z, z).shape == (0, 4)
    with pytest.raises(ConfigError, match="unknown key 'treshold'"):
        line_extraction.extract_lines(z, z, {"treshold": 0.5})
    with pytest.raises(ConfigError, match=r"'min_inlier_fraction': expected a number in \[0, 1\]"):
        line_extraction.extract_lines(z, z, {"min_inlier_fraction": 2.0})


# ----------------------------------------------------------------------------- labels


def test_junction_and_heatmap_labels():
    lab = junction_labels(np.array([[9.0, 3.0], [63.4, 47.0]]), (48, 64), None)
    assert lab.shape == (6, 8) and lab[0, 1] == 3 * 8 + 1 and lab[5, 7] == 7 * 8 + 7
    assert (lab == DUSTBIN).sum() == 46
    heat = heatmap_labels(np.array([[2.0, 5.0, 30.0, 5.0]]), (48, 64))
    assert heat[5, 2:31].all() and heat.sum() == 29
    # a segment leaving the frame ends at its border, and that end is a junction
    seg, junc, _ = frame_labels(np.array([[-10.0, 20.0, 30.0, 20.0]]), (48, 64), 8.0)
    assert np.allclose(seg, [[0.0, 20.0, 30.0, 20.0]]) and junc[2, 0] == 4 * 8 + 0


@pytest.fixture(scope="module")
def worlds(tmp_path_factory) -> dict[str, list[Path]]:
    root = tmp_path_factory.mktemp("drawn_worlds")
    train = [write_drawn_sequence(root, f"train_{k}", seed=100 + k, frames=4) for k in range(2)]
    val = [write_drawn_sequence(root, "val", seed=200, frames=3)]
    return {"train": train, "val": val, "root": [root]}


def test_samples_are_seeded_and_labels_follow_the_image(worlds):
    data = DetectorData(worlds["train"], 1, ["left", "right"])
    assert len(data) == 16
    aug = detector_data.augment_config(None)
    a = data.sample(3, (32, 32), aug, np.random.default_rng(5))
    b = data.sample(3, (32, 32), aug, np.random.default_rng(5))
    assert np.array_equal(a.image, b.image) and np.array_equal(a.heatmap, b.heatmap)
    assert a.image.shape == (32, 32) and a.junctions.shape == (4, 4)
    # without photometric jitter, the heatmap's pixels sit on the drawn edges (strong gradient)
    for seed in range(4):
        s = data.sample(1, (48, 64), detector_data.augment_config(STILL), np.random.default_rng(seed))
        gy, gx = np.gradient(s.image)
        g = np.hypot(gx, gy)
        assert g[s.heatmap > 0].mean() > 5 * g[s.heatmap == 0].mean()
    with pytest.raises(ConfigError, match="larger than"):
        data.sample(0, (64, 64), aug, np.random.default_rng(0))


# ----------------------------------------------------------------------------- training


def _train(worlds, out: Path, **kw):
    train = DetectorData(worlds["train"], 1, ["left"])
    val = DetectorData(worlds["val"], 1, ["left"])
    seeds = {"train": {"train_0": 100, "train_1": 101}, "val": {"val": 200}}
    cfg = kw.pop("config", TINY)
    return train_detector.train_detector(
        cfg, train, val, out, score=detection_score, progress=False, data_seeds=seeds, **kw
    )


def test_a_few_steps_lower_the_loss_and_write_a_loadable_checkpoint(worlds, tmp_path):
    torch.set_num_threads(1)
    rec = _train(worlds, tmp_path / "run")
    c = np.asarray(rec["curve"])
    assert c.shape == (12, 4) and c[-3:, 1].mean() < 0.7 * c[:3, 1].mean()
    assert [v["step"] for v in rec["val_curve"]] == [6, 12] and rec["selected"]["select"] == "f1"
    assert set(rec["val"]) >= {"loss", "precision", "recall", "f1", "length_recall"}
    assert rec["torch"] == torch.__version__ and rec["elapsed_s"] > 0 and rec["parameters"] > 3e5
    saved = json.loads((tmp_path / "run" / "record.json").read_text())
    assert saved["data"]["seeds"]["val"] == {"val": 200} and saved["step"] == 12
    det = LINE_DETECTORS.create("sold2-lite", weights=str(tmp_path / "run" / "model.pt"))
    assert isinstance(det, Sold2Lite) and det.seen_seeds == {100, 101, 200}
    img = DetectorData(worlds["val"], 1, ["left"]).image(0)
    assert det(img).segments.shape[1] == 4


def test_resume_continues_exactly(worlds, tmp_path):
    torch.set_num_threads(1)
    cfg8 = {**TINY, "train": {**TINY["train"], "steps": 8, "val_every": 0}}
    straight = _train(worlds, tmp_path / "a", config=cfg8)
    _train(worlds, tmp_path / "b", config={**cfg8, "train": {**cfg8["train"], "steps": 4}})
    resumed = _train(worlds, tmp_path / "b", config=cfg8, resume=True)
    assert np.allclose(np.asarray(resumed["curve"]), np.asarray(straight["curve"]), atol=1e-4)
    other = {**cfg8, "train": {**cfg8["train"], "lr": 1e-4}}
    with pytest.raises(ConfigError, match="checkpoint of another config"):
        _train(worlds, tmp_path / "b", config=other, resume=True)


# ----------------------------------------------------------------------------- configs


def test_every_number_has_a_range_holding_its_default():
    for defaults, ranges in (
        (Sold2Lite.default_conf, Sold2Lite.conf_ranges),
        (line_extraction.DEFAULT_CONF, line_extraction.CONF_RANGES),
        (train_detector.DEFAULT_CONF, train_detector.CONF_RANGES),
    ):
        assert unranged_keys(defaults, ranges) == []
        merge_config("defaults", defaults, defaults, ranges=ranges)
    cfg = load_config("cpu")  # the shipped schedule is valid
    assert cfg["train"]["crop"] == [256, 256] and cfg["data_dirs"] == ["out/train"]


@pytest.mark.parametrize(
    "config, msg",
    [
        ({"train": {"stpes": 3}}, "unknown key 'train.stpes'"),
        ({"model": {"widths": [8, 8]}}, "'widths': expected 4 integers"),
        ({"train": {"crop": [250, 256]}}, "multiples of 8"),
        ({"train": {"lr": 30.0}}, r"'train.lr': expected a number in \[1e-08, 1\]"),
        ({"augment": {"gain": [1.5, 0.5]}}, "low <= high"),
        ({"train": {"select": "auc"}}, "'train.select'"),
    ],
)
def test_strict_training_config(config, msg):
    with pytest.raises(ConfigError, match=msg):
        train_detector.detector_config(config)


def test_strict_detector_config():
    with pytest.raises(ConfigError, match="line detector 'sold2-lite': Sold2Lite: unknown key 'bogus'"):
        LINE_DETECTORS.create("sold2-lite", weights="untrained", bogus=1)
    with pytest.raises(ConfigError, match="unknown key 'extract.nms'"):
        LINE_DETECTORS.create("sold2-lite", weights="untrained", extract={"nms": 2})


# ----------------------------------------------------------------------------- CLI


def test_cli_trains_refuses_shared_worlds_and_seen_worlds(worlds, tmp_path, capsys):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(
        "[train]\nsteps = 3\nbatch_size = 2\ncrop = [48, 64]\nval_every = 0\ncheckpoint_every = 3\n"
        "[data]\ncameras = ['left']\nval_stride = 2\n"
    )
    tr, va = [str(p) for p in worlds["train"]], [str(p) for p in worlds["val"]]
    out = tmp_path / "run"
    base = ["train-detector", "--config", str(cfg), "--out", str(out), "--no-progress"]
    assert main([*base, "--data", *tr, "--val", *va]) == 0
    printed = capsys.readouterr().out
    assert "sold2-lite: val precision" in printed and "baseline lsd" in printed
    rec = json.loads((out / "record.json").read_text())
    assert rec["val_baselines"]["lsd"]["recall"] is not None and (out / "curve.png").stat().st_size > 1000
    # a second run into the same folder needs --resume
    assert main([*base, "--data", *tr, "--val", *va]) == 2
    assert "pass --resume" in capsys.readouterr().err
    # validation on a training world is refused
    assert main([*base[:-3], "--out", str(tmp_path / "r2"), "--data", *tr, "--val", tr[0]]) == 2
    assert "share" in capsys.readouterr().err
    # the bench refuses to score the weights on the worlds they were trained / validated on
    bench = ["bench", "line-detect", va[0], "--weights", str(out / "model.pt"), "--json", str(tmp_path / "b.json")]
    assert main([*bench, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "trained or validated on" in err and "\n" not in err.strip()
    assert main([*bench, "--no-progress", "--allow-seen-worlds"]) == 0
    js = json.loads((tmp_path / "b.json").read_text())
    assert set(js["detectors"]) == {"lsd", "sold2-lite"} and "sold2-lite" in js["comparison"]


@pytest.mark.parametrize(
    "text, msg",
    [
        ("[train]\nstpes = 3\n", "unknown key 'train.stpes'"),
        ("[trian]\nsteps = 3\n", "unknown key(s) ['trian']"),
        ("[train\n", "not valid TOML"),
        ("data_dirs = 'out/train'\n", "key 'data_dirs': expected a list"),
    ],
)
def test_cli_bad_config_is_one_line(tmp_path, capsys, text, msg):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["train-detector", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and str(f) in err and "\n" not in err, err


def test_cli_without_data_says_what_to_give(tmp_path, capsys):
    f = tmp_path / "nodata.toml"
    f.write_text("data_dirs = []\nval_dirs = []\n")
    assert main(["train-detector", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "no training data: give --data DIR, --suite SUITE" in capsys.readouterr().err
