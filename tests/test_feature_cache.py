"""tracking.feature_cache (plvo_bench/vo/feature_cache.py): a cold or warm cache gives the
bytes a run without it gives, a rerun that perturbs only the pose solve reads every frame from
it, and a change to a cached stage (its settings, a seeded effect on it, other images) never
reads another stage's entries."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from helpers.stereo_world import make_sequence

from plvo_bench.runs.runner import run_method
from plvo_bench.suites.nightly import NightlyUnit, nightly_unit
from plvo_bench.vo import run_vo
from plvo_bench.vo.feature_cache import FeatureCacheError
from plvo_bench.vo.records import load_records

METHOD = "orb+lsd-lbd"
N = 8
DROP = {"effect": "seeded-keypoint-drop", "fraction": 0.3, "seed": 3}


@pytest.fixture(scope="module")
def seq():
    return make_sequence(N, width=320, height=240, seed=0)


def _conf(cache: Path | str = "", **sections) -> dict:
    return {"tracking": {"feature_cache": str(cache)}, **sections}


def _vo(seq, cache: Path | str = "", **sections):
    return run_vo(seq, METHOD, "both", config=_conf(cache, **sections), progress=False)


def _same_records(a, b) -> bool:
    """Everything a FrameRecord holds but its timings, byte for byte."""
    for ra, rb in zip(a.records, b.records, strict=True):
        for k, va in vars(ra).items():
            if k == "timings":
                continue
            vb = getattr(rb, k)
            if isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
                if va is None or vb is None or va.dtype != vb.dtype or va.tobytes() != vb.tobytes():
                    return False
            elif va != vb:
                return False
    return True


def _same(a, b) -> bool:
    return a.T_world_left.tobytes() == b.T_world_left.tobytes() and _same_records(a, b)


def test_cold_and_warm_cache_give_the_uncached_bytes(seq, tmp_path):
    plain = _vo(seq)
    cold = _vo(seq, tmp_path)
    warm = _vo(seq, tmp_path)
    assert _same(cold, plain) and _same(warm, plain)
    assert cold.config["feature_cache"]["frames_computed"] == N and cold.config["feature_cache"]["frames_hit"] == 0
    stats = warm.config["feature_cache"]
    assert stats["frames_hit"] == N and stats["frames_computed"] == 0
    assert stats["pairs_hit"] == N - 1 and stats["pairs_computed"] == 0  # every frame tracked against the last
    # nothing but the pose solve ran: no detection, description or stereo time on any frame
    assert all(r.timings["detect"] == r.timings["stereo"] == 0.0 for r in warm.records)


def test_a_ransac_seed_rerun_reads_every_frame_and_equals_its_uncached_rerun(seq, tmp_path):
    _vo(seq, tmp_path)  # warm, with seed 0
    plain = _vo(seq, pose={"ransac_seed": 5})
    cached = _vo(seq, tmp_path, pose={"ransac_seed": 5})
    assert plain.T_world_left.tobytes() != _vo(seq).T_world_left.tobytes()  # the seed does change the run
    assert _same(cached, plain)
    assert cached.config["feature_cache"]["frames_hit"] == N


def test_a_changed_cached_stage_misses_and_a_pose_setting_does_not(seq, tmp_path):
    key = _vo(seq, tmp_path).config["feature_cache"]["key"]
    fewer = _vo(seq, tmp_path, point_feature={"max_keypoints": 300})
    stereo = _vo(seq, tmp_path, stereo={"row_tol": 0.5})
    for r in (fewer, stereo):
        assert r.config["feature_cache"]["key"] != key and r.config["feature_cache"]["frames_hit"] == 0
    assert _same(fewer, _vo(seq, point_feature={"max_keypoints": 300}))
    pose = _vo(seq, tmp_path, pose={"huber_px": 2.0})
    assert pose.config["feature_cache"]["key"] == key and pose.config["feature_cache"]["frames_hit"] == N
    keys = (key, fewer.config["feature_cache"]["key"], stereo.config["feature_cache"]["key"])
    assert {p.name for p in tmp_path.iterdir()} == {k[:24] for k in keys}


def test_a_keypoint_drop_never_reads_the_undropped_features_and_repeats_its_bytes(seq, tmp_path):
    base = _vo(seq, tmp_path).config["feature_cache"]["key"]
    plain = _vo(seq, seeded=DROP)
    cold = _vo(seq, tmp_path, seeded=DROP)
    warm = _vo(seq, tmp_path, seeded=DROP)
    assert cold.config["feature_cache"]["key"] != base and cold.config["feature_cache"]["frames_hit"] == 0
    assert warm.config["feature_cache"]["frames_hit"] == N
    assert _same(cold, plain) and _same(warm, plain)
    assert len(plain.records[1].kpts_cur) < len(_vo(seq).records[1].kpts_cur)  # the drop did drop


def test_pose_noise_shares_the_unperturbed_entries(seq, tmp_path):
    base = _vo(seq, tmp_path).config["feature_cache"]["key"]
    noise = {"effect": "seeded-pose-noise", "rot_deg": 0.2, "seed": 1}
    cached = _vo(seq, tmp_path, seeded=noise)
    assert cached.config["feature_cache"]["key"] == base and cached.config["feature_cache"]["frames_hit"] == N
    assert _same(cached, _vo(seq, seeded=noise))


def test_other_images_under_the_same_identity_are_recomputed(seq, tmp_path):
    """A source without a manifest is known by its timestamps and poses only: a drive with
    the same poses through another world hits the same key, and its frames' digests refuse it."""
    _vo(seq, tmp_path)
    other = make_sequence(N, width=320, height=240, seed=1)
    cached = run_vo(other, METHOD, "both", config=_conf(tmp_path), progress=False)
    assert cached.config["feature_cache"]["frames_hit"] == 0 and cached.config["feature_cache"]["pairs_hit"] == 0
    assert _same(cached, run_vo(other, METHOD, "both", config=_conf(), progress=False))


def test_a_folder_of_another_key_is_refused(seq, tmp_path):
    key = _vo(seq, tmp_path).config["feature_cache"]["key"]
    (tmp_path / key[:24] / "key.json").write_text(json.dumps({"key": "0" * 64}))
    with pytest.raises(FeatureCacheError, match="key.json: key .* expected"):
        _vo(seq, tmp_path)


def _frames_csv(run_dir: Path) -> list[dict]:
    with open(run_dir / "frames.csv", newline="") as fh:
        return [{k: v for k, v in row.items() if not k.startswith("t_")} for row in csv.DictReader(fh)]


def _metrics(run_dir: Path) -> dict:
    m = json.loads((run_dir / "metrics.json").read_text())
    # what names the run's settings and its times; the rest is what the VO computed
    return {k: v for k, v in m.items() if k not in ("config", "fingerprint", "timing", "vo_wall_s")}


def test_runs_on_a_rendered_drive_write_the_same_trajectory_and_metrics(tiny_clear, tmp_path):
    cache = tmp_path / "features"
    dirs = {}
    for name, c in (("plain", ""), ("cold", cache), ("warm", cache)):
        dirs[name] = run_method(METHOD, tiny_clear, "both", out=tmp_path / name, config=_conf(c), progress=False)
    for name in ("cold", "warm"):
        for f in ("trajectory.tum", "trajectory.kitti", "ape.csv"):
            assert (dirs[name] / f).read_bytes() == (dirs["plain"] / f).read_bytes(), (name, f)
        assert _metrics(dirs[name]) == _metrics(dirs["plain"])
        assert _frames_csv(dirs[name]) == _frames_csv(dirs["plain"])
        assert len(load_records(dirs[name])) == len(load_records(dirs["plain"]))
    warm = json.loads((dirs["warm"] / "run.json").read_text())["config"]["feature_cache"]
    assert warm["frames_hit"] == 3 and warm["frames_computed"] == 0


def test_a_nightly_run_from_the_cache_records_no_speed(tiny_clear, tmp_path):
    def unit(name: str, cache: Path | str) -> dict:
        u = NightlyUnit(METHOD, "points", "none", str(tiny_clear), str(tmp_path / name), _conf(cache), name)
        r = nightly_unit(u)
        assert r["ok"], r
        return r["metrics"]

    plain, cached = unit("plain", ""), unit("cached", tmp_path / "features")
    assert "cpu_s" in plain and "fps" in plain
    assert "cpu_s" not in cached and "fps" not in cached  # the cache's time is not the method's
    assert cached == {k: v for k, v in plain.items() if k not in ("cpu_s", "fps", "n_frames")}
