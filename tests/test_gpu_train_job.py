"""tools/gpu_train_job.py end to end at the smallest scale, on the CPU: prep -> run -> the
weights in the project's P-point matcher -> evaluate on held-out 3D-GT pairs."""

from __future__ import annotations

import json
from pathlib import Path

import gpu_train_job as job
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def val_root(tmp_path_factory) -> Path:
    """A held-out world: scenarios/tiny.toml under another name and seed (12), 2 frames, clear."""
    from plvo_bench.jobs.render import render_scenario

    d = tmp_path_factory.mktemp("gpu_job_val")
    text = (ROOT / "scenarios" / "tiny.toml").read_text()
    sc = d / "tiny_val.toml"
    sc.write_text(text.replace('name = "tiny"', 'name = "tiny_val"').replace("seed = 11", "seed = 12"))
    render_scenario(sc, d / "out", frames=2, conditions=["clear"], progress=False, cache_dir=d / ".cache")
    return d / "out"


def _prep(tmp_path: Path, train: Path, val: Path, *extra: str) -> int:
    args = ["prep", "--out", str(tmp_path / "gj"), "--tiny", "--no-packages", "--repo", ""]
    return job.main([*args, "--train", str(train), "--val", str(val), *extra])


def test_prep_run_evaluate_at_the_smallest_scale(tiny_root, val_root, tmp_path):
    from plvo_bench.learned.checkpoint import load_torch_file
    from plvo_bench.learned.point_gnn import point_gnn

    train = tiny_root / "tiny"
    assert _prep(tmp_path, train / "clear", val_root) == 0
    man = json.loads((tmp_path / "gj" / "manifest.json").read_text())
    assert {e["split"] for e in man["images"]} == {"train", "val"}
    assert all(man["files"][e["file"]]["bytes"] > 0 for e in man["images"])

    out = tmp_path / "out"
    run = ["run", "--data", str(tmp_path / "gj"), "--out", str(out), "--minutes", "3", "--device", "cpu"]
    assert job.main([*run, "--workers", "1", "--steps", "2", "--work", str(tmp_path / "work")]) == 0
    rec = json.loads((out / "record.json").read_text())
    g = rec["gpu_job"]
    assert rec["net"] == "points" and rec["step"] == g["steps_done"] == 2 and g["stop"] == "steps"
    assert {"loss", "precision", "recall"} <= set(rec["val"]) and rec["val_curve"]
    assert g["data_seed"]["homography"] == rec["homography_config"]["seed"]
    assert g["versions"]["torch"] and g["time_s"]["total"] > 0 and g["labels"]["train"]["positive"] > 0
    assert rec["model_config"]["layers"] == job.job_config(True, "cpu", {})["train"]["model"]["layers"]
    assert (out / "curve.png").stat().st_size > 0

    # the weights are a train-matcher checkpoint: the method's matcher loads them, 18 layers
    st = load_torch_file(out / "model.pt")
    m = point_gnn(weights=out / "model.pt")
    assert len(m.conf["layers"]) == 18 and st["net"] == "points"
    assert all(np.array_equal(v.numpy(), st["model"][k].numpy()) for k, v in m.state_dict().items())

    assert job.main(["evaluate", "--run", str(out), "--val", str(val_root), "--cache", str(tmp_path / "c"),
                     "--no-lighterglue"]) == 0  # fmt: skip
    ev = json.loads((out / "eval.json").read_text())
    assert {"trained", "untrained", "mnn"} <= set(ev["metrics"]) and ev["val_labels"]["pairs"] > 0
    assert ev["metrics"]["mnn"]["n_gt"] == ev["metrics"]["trained"]["n_gt"] > 0
    # a training world is refused as validation
    assert job.main(["evaluate", "--run", str(out), "--val", str(train / "clear")]) == 2


def test_prep_refuses_shared_worlds_and_run_refuses_a_changed_file(tiny_root, val_root, tmp_path, capsys):
    assert _prep(tmp_path / "a", tiny_root / "tiny" / "clear", tiny_root / "tiny" / "night") == 2
    assert "share" in capsys.readouterr().err
    assert _prep(tmp_path, tiny_root / "tiny" / "clear", val_root) == 0
    png = next((tmp_path / "gj" / "images" / "train").glob("*.png"))
    png.write_bytes(png.read_bytes() + b"\0")
    assert job.main(["run", "--data", str(tmp_path / "gj"), "--out", str(tmp_path / "o"), "--minutes", "1"]) == 2
    assert "sha256" in capsys.readouterr().err


def test_prep_refuses_a_carry_over_the_budget(tiny_root, val_root, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(job, "CARRY_LIMIT", 1000)  # bytes: less than one frame
    assert _prep(tmp_path, tiny_root / "tiny" / "clear", val_root) == 2
    assert "over the budget" in capsys.readouterr().err


def test_a_frames_pairs_do_not_depend_on_the_other_frames(tiny_root, val_root, tmp_path):
    """Seeds are per frame (its bytes and the run's seed): one frame's pairs are the same
    whether it is built alone or after another, so any worker count gives the same data."""
    assert _prep(tmp_path, tiny_root / "tiny", val_root) == 0
    data = tmp_path / "gj"
    man = json.loads((data / "manifest.json").read_text())
    cfg = job.job_config(True, "cpu", {})
    jobs = [
        job.Job(e["file"], man["files"][e["file"]]["sha256"], 2, 0, cfg["homography"], cfg["data"]["xfeat"])
        for e in man["images"]
        if e["split"] == "train"
    ][:2]
    both, alone = job.build_pairs(jobs, data, 1, 0), job.build_pairs(jobs[1:], data, 1, 0)
    assert len(both) == 4 and len(alone) == 2
    for a, b in zip(both[2:], alone):
        assert np.array_equal(a.keypoints1, b.keypoints1) and np.array_equal(a.matches0, b.matches0)
        assert np.allclose(a.meta["H"], b.meta["H"])
    assert not np.allclose(both[0].meta["H"], both[2].meta["H"])  # another frame, other warps
