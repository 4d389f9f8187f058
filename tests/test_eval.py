"""Evaluation: ATE/RPE against the evo CLI, precision/recall on constructed cases, run dirs."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from plvo_bench.conventions import Intrinsics, StereoRig, look_at, make_pose, project_world
from plvo_bench.errors import PlvoError
from plvo_bench.eval import matching as mt
from plvo_bench.eval import trajectory as tr
from plvo_bench.eval.frames import frame_match_stats, frame_stereo_lines, ref_index
from plvo_bench.eval.run_eval import evaluate_records
from plvo_bench.gt.lines2d import Lines2D
from plvo_bench.gt.visibility import VISIBLE_CONTRAST
from plvo_bench.runs import runner as hr
from plvo_bench.vo.records import load_record, save_record
from plvo_bench.vo.types import FrameRecord, VOResult

EVO_APE = Path(sys.executable).parent / "evo_ape"


# ----------------------------------------------------------------------------- fakes


def wavy_path(n: int, rng: np.random.Generator, noise: float = 0.1):
    ts = np.arange(n) * 0.1
    gt = np.stack(
        [make_pose(Rotation.from_euler("z", 0.01 * i).as_matrix(), [0.5 * i, 0.02 * i**1.2, 0.0]) for i in range(n)]
    )
    est = gt.copy()
    est[:, :3, 3] += rng.normal(0.0, noise, (n, 3))
    est[:, :3, :3] = est[:, :3, :3] @ Rotation.from_rotvec(rng.normal(0, 0.01, (n, 3))).as_matrix()
    return ts, gt, est


WALL_X = 12.0  # a wall facing the camera: z-depth of camera i is WALL_X - i
INTR = Intrinsics.from_fov(64, 48, 90.0)  # fx = 32, cx = 31.5, cy = 23.5
LINES3D = {7: ((WALL_X, 2.0, 0.5), (WALL_X, 2.0, 2.5)), 9: ((WALL_X, -3.0, 2.0), (WALL_X, 1.0, 2.0))}


class FakeFrame:
    def __init__(self, i: int, rng: np.random.Generator):
        self.T_world_left = look_at((float(i), 0.0, 1.5), (float(i) + 1.0, 0.0, 1.5))
        self.depth_left = np.full((INTR.height, INTR.width), WALL_X - i, np.float32)
        self.left = rng.integers(0, 255, (INTR.height, INTR.width), dtype=np.uint8)
        self.right = self.left.copy()
        segs, ids = [], []
        for lid, (a, b) in LINES3D.items():
            uv, _ = project_world(INTR, self.T_world_left, np.array([a, b]))
            segs.append(uv.reshape(4))
            ids.append(lid)
        n = len(ids)
        self.lines_left = Lines2D(
            np.array(segs, np.float32),
            np.array(ids, np.int64),
            np.zeros(n, np.int64),
            np.zeros((n, 2, 3)),
            np.tile([0.0, 1.0], (n, 1)),
        )


class FakeSequence:
    """Camera driving at 1 m/frame straight at a wall; exact depth, poses and 2D lines."""

    def __init__(self, n: int = 4, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.intrinsics = INTR
        self.rig = StereoRig(INTR, 0.5)
        self.frames = [FakeFrame(i, rng) for i in range(n)]
        self.timestamps = np.arange(n) * 0.1
        self.poses_left = np.stack([f.T_world_left for f in self.frames])

    def __len__(self):
        return len(self.frames)

    def frame(self, i):
        return self.frames[i]


def wall_reproject(uv: np.ndarray, i_prev: int) -> np.ndarray:
    """Exact image motion of wall pixels from frame i_prev to i_prev + 1 (pure zoom)."""
    c = np.array([INTR.cx, INTR.cy])
    za, zb = WALL_X - i_prev, WALL_X - i_prev - 1
    return c + (np.asarray(uv, np.float64) - c) * za / zb


KPTS = np.array([[20.0, 15.0], [40.0, 15.0], [25.0, 30.0], [38.0, 32.0], [31.0, 22.0]])


def fake_records(seq: FakeSequence) -> list[FrameRecord]:
    """Per pair: 5 point matches, 3 correct + 2 swapped; 2 line matches, 1 correct + 1 to a
    spurious segment (no GT id)."""
    recs = [
        FrameRecord(
            0,
            0.0,
            "init",
            kpts_cur=KPTS.astype(np.float32),
            lines_cur=seq.frames[0].lines_left.segments,
            timings={"total": 0.05},
        )
    ]
    for i in range(1, len(seq)):
        cur = wall_reproject(KPTS, i - 1)
        lp = seq.frames[i - 1].lines_left.segments + 0.5
        lc = np.vstack([seq.frames[i].lines_left.segments - 0.5, [[2, 40, 12, 46]]])
        recs.append(
            FrameRecord(
                i,
                float(seq.timestamps[i]),
                "ok" if i != 2 else "fallback",
                kpts_prev=KPTS.astype(np.float32),
                kpts_cur=cur.astype(np.float32),
                point_matches=np.array([[0, 0], [1, 1], [2, 2], [3, 4], [4, 3]]),
                lines_prev=lp.astype(np.float32),
                lines_cur=lc.astype(np.float32),
                line_matches=np.array([[0, 0], [1, 2]]),
                n_point_inliers=3,
                n_line_inliers=1,
                timings={"detect": 0.02, "match": 0.01, "total": 0.05},
            )
        )
    return recs


def fake_runner(offset: float = 0.1):
    def run(seq, method, mode, mask, config=None, progress=True):
        est = seq.poses_left.copy()
        est[1:, 1, 3] += offset * np.arange(1, len(seq))  # lateral drift
        return VOResult(method, mode, mask, seq.timestamps.copy(), est, fake_records(seq), config={"seed": 0})

    return run


def make_run(
    tmp_path: Path, name: str = "street_fog", method: str = "m2", mode: str = "both", offset: float = 0.1, n: int = 4
) -> Path:
    seq_dir = tmp_path / name
    seq_dir.mkdir(exist_ok=True)
    seq = FakeSequence(n)
    hr.open_sequence = lambda p, _s=seq: _s  # the dataset reader is not what is tested here
    return hr.run_method(
        method,
        seq_dir,
        mode=mode,
        out=tmp_path / f"run_{name}_{method}_{mode}",
        runner=fake_runner(offset),
        progress=False,
    )


@pytest.fixture(autouse=True)
def _restore_open_sequence(monkeypatch):
    monkeypatch.setattr(hr, "open_sequence", hr.open_sequence)


# ----------------------------------------------------------------------------- trajectory


def _evo_cli_stats(tmp_path: Path, gt: Path, est: Path, *flags: str) -> dict:
    zp = tmp_path / f"res{len(list(tmp_path.glob('res*.zip')))}.zip"
    subprocess.run(
        [str(EVO_APE), "tum", str(gt), str(est), *flags, "--save_results", str(zp), "--no_warnings"],
        check=True,
        capture_output=True,
        timeout=120,
    )
    with zipfile.ZipFile(zp) as z:
        return json.loads(z.read("stats.json"))


@pytest.mark.skipif(not EVO_APE.exists(), reason="evo CLI not installed beside this python")
def test_ate_matches_evo_cli(tmp_path):
    ts, gt, est = wavy_path(60, np.random.default_rng(1))
    hr._write_trajectory(tmp_path / "gt.tum", "tum", ts, gt)
    hr._write_trajectory(tmp_path / "est.tum", "tum", ts, est)
    g, e = tr.read_tum(tmp_path / "gt.tum"), tr.read_tum(tmp_path / "est.tum")
    for align, flags in (("none", ()), ("se3", ("-a",)), ("sim3", ("-a", "-s"))):
        ours = tr.ape(g, e, align)
        cli = _evo_cli_stats(tmp_path, tmp_path / "gt.tum", tmp_path / "est.tum", *flags)
        for k in ("rmse", "mean", "median", "max", "min", "std"):
            assert ours[k] == pytest.approx(cli[k], abs=1e-6), (align, k)
    # the three alignments really differ on this trajectory
    assert tr.ape(g, e, "none")["rmse"] > tr.ape(g, e, "se3")["rmse"] + 1e-4


def test_se3_alignment_removes_rigid_offset_and_none_keeps_it():
    ts, gt, _ = wavy_path(40, np.random.default_rng(2), 0.0)
    T = make_pose(Rotation.from_euler("z", 5, degrees=True).as_matrix(), [1.0, -2.0, 0.5])
    est = np.stack([T @ p for p in gt])
    g, e = tr.to_evo(ts, gt), tr.to_evo(ts, est)
    assert tr.ape(g, e, "se3")["rmse"] < 1e-9
    assert tr.ape(g, e, "none")["rmse"] > 0.5
    # rigid offsets leave the relative motion untouched
    assert tr.rpe_frames(g, e)["trans_m"]["max"] < 1e-9


def test_rpe_per_distance_measures_scale_drift_kitti_style():
    n = 101  # straight 100 m at 1 m / frame; estimate 2 % too long
    ts = np.arange(n) * 0.1
    gt = np.stack([make_pose(np.eye(3), [float(i), 0, 0]) for i in range(n)])
    est = np.stack([make_pose(np.eye(3), [1.02 * i, 0, 0]) for i in range(n)])
    r = tr.evaluate_trajectory(tr.to_evo(ts, gt), tr.to_evo(ts, est), rpe_distances=(10, 50, 200))
    assert r["rpe_distance"]["10m"]["trans_pct"] == pytest.approx(2.0, abs=1e-9)
    assert r["rpe_distance"]["50m"]["trans_pct"] == pytest.approx(2.0, abs=1e-9)
    assert r["rpe_distance"]["10m"]["rot_deg_per_100m"] == pytest.approx(0.0, abs=1e-9)
    assert r["rpe_distance"]["200m"] is None  # longer than the 100 m path
    assert r["rpe_frame"]["trans_m"]["mean"] == pytest.approx(0.02, abs=1e-9)
    assert r["ate"]["max"] == pytest.approx(2.0, abs=1e-9)  # 2 % of 100 m at the end
    assert r["path_length_m"] == pytest.approx(100.0)


def test_bad_alignment_and_bad_tum_file(tmp_path):
    ts, gt, est = wavy_path(5, np.random.default_rng(0))
    with pytest.raises(PlvoError, match="align"):
        tr.ape(tr.to_evo(ts, gt), tr.to_evo(ts, est), "affine")
    (tmp_path / "bad.tum").write_text("0 1 2\n")
    with pytest.raises(PlvoError, match="bad.tum"):
        tr.read_tum(tmp_path / "bad.tum")
    with pytest.raises(PlvoError, match="not found"):
        tr.read_tum(tmp_path / "missing.tum")


# ----------------------------------------------------------------------------- matching


def test_point_precision_recall_constructed():
    proj = np.array([[10.0, 10.0], [40.0, 10.0], [10.0, 40.0], [40.0, 40.0], [60.0, 60.0]])
    valid = np.array([True, True, True, True, False])  # point 4: occluded / no depth
    cur = np.array([proj[0] + [1, 0], proj[1] + [0, 2], proj[2] + [10, 0], proj[3], [80.0, 5.0]])
    matches = np.array([[0, 0], [1, 1], [2, 3], [3, 2], [4, 4]])
    s = mt.point_match_stats(proj, cur, matches, proj, valid)
    assert (s.detections, s.matches, s.evaluable, s.correct) == (5, 5, 4, 2)
    assert s.precision == pytest.approx(0.5)
    # GT pairs: 0-0, 1-1, 3-3 (point 2's nearest is 10 px away, point 4 invalid)
    assert mt.gt_point_pairs(proj, valid, cur).tolist() == [[0, 0], [1, 1], [3, 3]]
    assert s.gt_pairs == 3 and s.recalled == 2
    assert s.recall == pytest.approx(2 / 3)
    assert s.match_ratio_pct == pytest.approx(100.0)
    # without GT only the paper's counts are filled
    s0 = mt.point_match_stats(proj, cur[:4], matches[:3])
    assert (s0.detections, s0.matches, s0.precision, s0.recall) == (4, 3, None, None)


def test_point_gt_pairs_are_mutual_nearest():
    proj = np.array([[10.0, 10.0], [11.0, 10.0]])  # both closest to cur 0
    cur = np.array([[10.8, 10.0]])
    assert mt.gt_point_pairs(proj, np.array([True, True]), cur).tolist() == [[1, 0]]


def test_line_id_assignment_thresholds():
    gt = np.array([[10, 10, 50, 10], [20, 20, 20, 60], [60, 0, 60, 40]], float)
    ids = np.array([10, 20, 30])
    det = np.array(
        [
            [12, 11, 45, 12],  # 1-2 px off, 1.7 deg: id 10
            [20.5, 25, 21, 55],  # id 20
            [10, 14.5, 50, 14.5],  # 4.5 px off: none
            [40, 10, 80, 10],  # only 25 % of its length on the GT segment: none
            [10, 10, 50, 14],  # 5.7 deg and 4 px: none
            [60.5, 30, 60, 5],  # reversed direction is the same line: id 30
        ]
    )
    assert mt.assign_line_ids(det, gt, ids).tolist() == [10, 20, -1, -1, -1, 30]
    # overlap threshold is a parameter: at 20 % the partial segment gets its id
    assert mt.assign_line_ids(det[3:4], gt, ids, min_overlap=0.2).tolist() == [10]


def test_line_precision_recall_constructed():
    ids_prev = np.array([10, 20, 30, -1, 40])
    ids_cur = np.array([20, 10, -1, -1, 50])
    matches = np.array([[0, 1], [1, 2], [3, 3], [4, 4], [2, 0]])
    s = mt.line_match_stats(5, 5, matches, ids_prev, ids_cur)
    # evaluable: all but 3-3 (two unlabelled segments); correct: only 0-1
    assert (s.evaluable, s.correct) == (4, 1)
    assert s.precision == pytest.approx(0.25)
    # recallable prev lines: 10 and 20 appear in cur; only 10 is matched right
    assert (s.gt_pairs, s.recalled) == (2, 1)
    assert s.recall == pytest.approx(0.5)
    with pytest.raises(ValueError, match="outside"):
        mt.line_match_stats(2, 2, np.array([[0, 5]]))


def test_line_recall_over_visible_lines_constructed():
    ids_prev = np.array([10, 20, 30, 40, -1])
    ids_cur = np.array([20, 10, 30, 40, 40])
    matches = np.array([[0, 1], [1, 0], [2, 2], [3, 4]])
    # GT segment under each detection (-1: none) and which GT segments are visible
    vis_prev = mt.detection_visibility(np.array([0, 1, 2, 3, -1]), np.array([1, 1, 0, 1], bool))
    vis_cur = mt.detection_visibility(np.array([0, 1, 2, 3, 4]), np.array([0, 1, 1, 1, 0], bool))
    assert vis_prev.tolist() == [True, True, False, True, False]
    assert vis_cur.tolist() == [False, True, True, True, False]
    s = mt.line_match_stats(5, 5, matches, ids_prev, ids_cur, vis_prev, vis_cur)
    assert (s.gt_pairs, s.recalled) == (4, 4)  # all lines over all GT
    # visible pairs: 10 (prev vis, cur det 1 vis) and 40 (prev vis, cur det 3 vis);
    # 20 is hidden in cur, 30 in prev. 40 was matched to the invisible cur piece 4: same id,
    # so recalled like the all-lines recall counts it.
    assert (s.gt_pairs_visible, s.recalled_visible) == (2, 2)
    assert s.recall_visible == pytest.approx(1.0)
    s2 = mt.line_match_stats(5, 5, matches[:1], ids_prev, ids_cur, vis_prev, vis_cur)
    assert s2.recall_visible == pytest.approx(0.5) and s2.recall == pytest.approx(0.25)
    # without visibility: None, and sums keep the known part only
    s3 = mt.line_match_stats(5, 5, matches, ids_prev, ids_cur)
    assert s3.recall_visible is None and s3.to_dict()["gt_pairs_visible"] is None
    t = mt.total([s2, s3])
    assert (t.gt_pairs_visible, t.recalled_visible) == (2, 1) and t.recall == pytest.approx(5 / 8)
    with pytest.raises(ValueError, match="visibility"):
        mt.line_match_stats(5, 5, matches, ids_prev, ids_cur, vis_prev[:3], vis_cur)


def test_assign_line_segments_returns_the_gt_index():
    gt = np.array([[0, 0, 40, 0], [0, 10, 40, 10]], float)
    det = np.array([[5, 10.5, 30, 10.2], [2, 0.3, 20, -0.2], [0, 50, 40, 50]], float)
    assert mt.assign_line_segments(det, gt).tolist() == [1, 0, -1]
    assert mt.assign_line_ids(det, gt, np.array([7, 9])).tolist() == [9, 7, -1]
    assert mt.assign_line_ids(det, np.zeros((0, 4)), np.zeros(0)).tolist() == [-1, -1, -1]


def test_stats_add_up():
    a = mt.MatchStats(10, 5, 4, 3, 4, 2)
    b = mt.MatchStats(20, 15, 10, 5, 8, 6)
    t = mt.total([a, b])
    assert t.to_dict()["match_ratio_pct"] == pytest.approx(100 * 20 / 30)
    assert t.precision == pytest.approx(8 / 14) and t.recall == pytest.approx(8 / 12)


def test_stereo_line_metrics():
    gt = np.array([[[0, 0, 0], [1, 0, 0]], [[0, 0, 5], [0, 1, 5]]], float)
    tri = np.array([[[0.5, 0.3, 0.4], [2, 0, 0]], [[0, 3, 5.1], [0.2, 0, 5]]], float)
    m = mt.stereo_line_metrics(5, tri, gt)
    assert m["stereo_ratio"] == pytest.approx(0.4)
    assert m["err_mean_m"] == pytest.approx((0.5 + 0 + 0.1 + 0.2) / 4)
    assert m["err_median_m"] == pytest.approx(0.15)
    empty = mt.stereo_line_metrics(3, np.zeros((0, 2, 3)), np.zeros((0, 2, 3)))
    assert empty["stereo_ratio"] == 0.0 and empty["err_mean_m"] is None


# ----------------------------------------------------------------------------- run dirs


def test_run_dir_contents_and_numbers(tmp_path):
    rd = make_run(tmp_path)
    for f in ("run.json", "trajectory.tum", "trajectory.kitti", "gt.tum", "metrics.json", "frames.csv", "ape.csv"):
        assert (rd / f).is_file() and (rd / f).stat().st_size > 0, f
    assert len(list((rd / "matches").glob("*.npz"))) == 4
    assert not list(rd.rglob(".*.tmp"))
    m = json.loads((rd / "metrics.json").read_text())
    assert (m["method"], m["mode"], m["mask"], m["condition"]) == ("m2", "both", "none", "fog")
    p, l = m["matching"]["points"], m["matching"]["lines"]
    # 3 pairs x (5 points: 3 right, 2 swapped) and x (2 line matches: 1 right, 1 to a spurious)
    assert (p["detections"], p["matches"], p["evaluable"], p["correct"]) == (15, 15, 15, 9)
    assert (p["gt_pairs"], p["recalled"]) == (15, 9)
    assert (l["detections"], l["matches"], l["evaluable"], l["correct"]) == (9, 6, 6, 3)
    assert l["precision"] == pytest.approx(0.5) and l["recall"] == pytest.approx(0.5)
    assert l["match_ratio_pct"] == pytest.approx(100 * 6 / 9)
    assert m["tracking"]["frames_tracked_pct"] == pytest.approx(75.0)
    assert m["timing"]["fps"] == pytest.approx(20.0)
    assert m["timing"]["mean_stage_s"]["detect"] == pytest.approx(0.02)
    # lateral drift 0.1 m per frame: APE = 0, .1, .2, .3
    assert m["trajectory"]["ate"]["rmse"] == pytest.approx(np.sqrt(np.mean([0, 0.01, 0.04, 0.09])))
    assert m["trajectory"]["ate"]["max"] == pytest.approx(0.3)
    with open(rd / "frames.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and rows[2]["status"] == "fallback"
    assert float(rows[3]["pt_precision"]) == pytest.approx(0.6)
    assert float(rows[3]["ape_m"]) == pytest.approx(0.3)
    # GT trajectory written is the sequence's
    g = tr.read_tum(rd / "gt.tum")
    assert np.allclose(g.poses_se3[3], FakeSequence().poses_left[3], atol=1e-9)
    kitti = np.loadtxt(rd / "trajectory.kitti")
    assert kitti.shape == (4, 12)


def test_eval_run_recomputes_same_metrics(tmp_path):
    rd = make_run(tmp_path)
    before = json.loads((rd / "metrics.json").read_text())
    (rd / "metrics.json").unlink()
    after = hr.eval_run(rd, sequence=FakeSequence(), progress=False)
    assert (rd / "metrics.json").is_file()
    for k in ("trajectory", "matching", "tracking"):
        assert after[k] == before[k], k
    # the fake drive is a straight line: Umeyama is degenerate and says so
    with pytest.raises(PlvoError, match="Umeyama"):
        hr.eval_run(rd, sequence=FakeSequence(), align="se3", progress=False)


@pytest.mark.skipif(not EVO_APE.exists(), reason="evo CLI not installed beside this python")
def test_run_dir_ate_matches_evo_cli(tmp_path):
    rd = make_run(tmp_path)
    m = json.loads((rd / "metrics.json").read_text())
    cli = _evo_cli_stats(tmp_path, rd / "gt.tum", rd / "trajectory.tum")
    assert m["trajectory"]["ate"]["rmse"] == pytest.approx(cli["rmse"], abs=1e-6)


def test_bad_inputs_raise_clear_errors(tmp_path):
    with pytest.raises(PlvoError, match="run directory not found"):
        hr.eval_run(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(PlvoError, match="run.json"):
        hr.eval_run(tmp_path / "empty")
    with pytest.raises(PlvoError, match="sequence directory not found"):
        hr.run_method("m2", tmp_path / "nope", runner=fake_runner())
    with pytest.raises(PlvoError, match="mode"):
        hr.run_method("m2", tmp_path, mode="edges", runner=fake_runner())
    with pytest.raises(PlvoError, match="mask"):
        hr.run_method("m2", tmp_path, mask="semantic", runner=fake_runner())
    with pytest.raises(PlvoError, match="unknown method"):
        hr.run_method("no-such-method", tmp_path)
    (tmp_path / "not_a_sequence").mkdir()
    with pytest.raises(PlvoError, match="not_a_sequence"):  # the real reader names the file
        hr.run_method("m2", tmp_path / "not_a_sequence", runner=fake_runner())
    rd = make_run(tmp_path)
    for f in (rd / "matches").glob("*.npz"):
        f.unlink()
    with pytest.raises(PlvoError, match="matches"):
        hr.eval_run(rd, sequence=FakeSequence())


def test_condition_from_manifest_or_dir_name(tmp_path):
    d = tmp_path / "canyon_night_seed3"
    d.mkdir()
    assert hr.condition_of(d) == "night"
    (d / "manifest.json").write_text(json.dumps({"condition": {"name": "night_dim", "kind": "night"}}))
    assert hr.condition_of(d) == "night_dim"
    assert hr.condition_of(tmp_path / "misc") == "misc"


def test_reference_keyframe_is_used_for_gt(tmp_path):
    seq = FakeSequence(4)
    kp = np.array([INTR.cx, INTR.cy]) + np.array([[-15, -10], [15, -10], [-15, 10], [15, 10], [16, 0]])
    cur = wall_reproject(wall_reproject(wall_reproject(kp, 0), 1), 2)  # frame 0 -> 3 (keyframe)
    rec = FrameRecord(
        3, 0.3, "ok", kpts_prev=kp, kpts_cur=cur, point_matches=np.stack([np.arange(5)] * 2, 1), ref_index=0
    )
    ps, _ = frame_match_stats(rec, seq.frame(ref_index(rec)), seq.frame(3), INTR)
    assert ps.precision == 1.0 and ps.recall == 1.0
    rec.ref_index = None  # taken as frame 2: the same pixels are now > 3 px off
    ps, _ = frame_match_stats(rec, seq.frame(ref_index(rec)), seq.frame(3), INTR)
    assert ps.correct == 0
    rec.ref_index = 0
    save_record(tmp_path / "r.npz", rec)
    back = load_record(tmp_path / "r.npz")
    assert back.ref_index == 0 and np.allclose(back.kpts_cur, cur)
    assert back.point_scores is None and back.status == "ok"


def test_real_vo_on_synthetic_source_end_to_end(tmp_path, monkeypatch):
    """run_vo (ORB + LSD/LBD) on the exact synthetic canyon: GT precision must be high and
    the ATE small; a wrong GT reprojection or frame pairing would make precision collapse."""
    from helpers.stereo_world import make_sequence

    src = make_sequence(n_frames=5, width=160, height=120, seed=0)
    monkeypatch.setattr(hr, "open_sequence", lambda p: src)
    (tmp_path / "synthetic_clear").mkdir()
    rd = hr.run_method("orb+lsd-lbd", tmp_path / "synthetic_clear", out=tmp_path / "run", progress=False)
    m = json.loads((rd / "metrics.json").read_text())
    p = m["matching"]["points"]
    assert p["matches"] > 50 and p["evaluable"] > 0.8 * p["matches"]
    assert p["precision"] > 0.8 and 0.0 < p["recall"] <= 1.0
    assert m["matching"]["lines"]["matches"] > 0 and m["matching"]["lines"]["precision"] is None
    assert m["trajectory"]["ate"]["rmse"] < 0.2
    assert m["condition"] == "clear" and m["timing"]["fps"] > 0


# ----------------------------------------------------------------------------- stereo lines


class FakeSequenceL3D(FakeSequence):
    """FakeSequence with the world-frame GT 3D lines of LINES3D."""

    def lines3d_at(self, i):
        from plvo_bench.world.types import LineSet

        ids = np.array(sorted(LINES3D), np.int64)
        ep = np.array([LINES3D[k] for k in ids], np.float64)
        return LineSet(ids, ep, np.zeros_like(ep), np.zeros(len(ids), np.int64))


def _stereo_record(seq, i: int, depth_err: float = 0.2) -> FrameRecord:
    """Frame i's two GT segments + one spurious, all 'triangulated': line 7 exact, line 9
    pushed ``depth_err`` m along the optical axis (perpendicular to it: it runs along world y)."""
    f = seq.frame(i)
    T_cam_world = np.linalg.inv(f.T_world_left)
    cam = [np.array(LINES3D[k]) @ T_cam_world[:3, :3].T + T_cam_world[:3, 3] for k in (7, 9)]
    cam[1] = cam[1] + [0.0, 0.0, depth_err]
    segs = np.vstack([f.lines_left.segments, [[2, 40, 12, 46]]]).astype(np.float32)
    return FrameRecord(
        i,
        float(seq.timestamps[i]),
        "ok",
        lines_cur=segs,
        lines3d_idx=np.array([0, 1, 2]),
        lines3d_cur=np.stack([cam[0], cam[1], cam[1] + 5.0]),
        n_stereo_lines=3,
    )


def test_stereo_line_metrics_per_frame_against_gt_lines():
    seq = FakeSequenceL3D(3)
    rec = _stereo_record(seq, 1)
    fs = frame_stereo_lines(rec, seq.frame(1), seq.lines3d_at(1))
    assert fs.n_left == 3 and fs.n_stereo == 3 and fs.stereo_ratio == 1.0
    assert fs.n_eval == 2  # the spurious segment has no GT id: not evaluated
    assert np.allclose(np.sort(fs.errors), [0, 0, 0.2, 0.2], atol=1e-6)
    # without GT lines: the ratio only
    no = frame_stereo_lines(rec, seq.frame(1), None)
    assert no.stereo_ratio == 1.0 and no.errors is None and no.median_error is None
    # a record with fewer triangulated lines
    rec.lines3d_idx, rec.lines3d_cur = rec.lines3d_idx[:1], rec.lines3d_cur[:1]
    fs1 = frame_stereo_lines(rec, seq.frame(1), seq.lines3d_at(1))
    assert fs1.stereo_ratio == pytest.approx(1 / 3) and np.allclose(fs1.errors, 0, atol=1e-6)


def test_stereo_lines_in_metrics_frames_csv_and_records(tmp_path, monkeypatch):
    seq = FakeSequenceL3D(3)
    monkeypatch.setattr(hr, "open_sequence", lambda p: seq)

    def runner(s, method, mode, mask, config=None, progress=True):
        recs = [_stereo_record(s, i, depth_err=0.1 * (i + 1)) for i in range(len(s))]
        recs[0].status = "init"
        return VOResult(method, mode, mask, s.timestamps.copy(), s.poses_left.copy(), recs)

    (tmp_path / "seq_clear").mkdir()
    rd = hr.run_method("m", tmp_path / "seq_clear", out=tmp_path / "run", runner=runner, progress=False)
    st = json.loads((rd / "metrics.json").read_text())["stereo_lines"]
    assert st["n_left"] == 9 and st["n_stereo"] == 9 and st["stereo_ratio"] == 1.0 and st["gt_evaluated"]
    assert st["n_eval_lines"] == 6
    # endpoint errors: 0 (x6 line 7, both ends) and 0.1, 0.2, 0.3 (line 9, both ends)
    assert st["err_mean_m"] == pytest.approx((0.1 + 0.2 + 0.3) * 2 / 12)
    assert st["err_median_m"] == pytest.approx(0.05)
    assert st["err_below_10cm_pct"] == pytest.approx(100 * 8 / 12)
    rows = list(csv.DictReader(open(rd / "frames.csv")))
    assert [float(r["ln_stereo_ratio"]) for r in rows] == [1.0] * 3
    assert [float(r["ln3d_err_median_m"]) for r in rows] == pytest.approx([0.05, 0.1, 0.15])
    back = load_record(rd / "matches" / "000002.npz")
    assert np.array_equal(back.lines3d_idx, [0, 1, 2]) and back.lines3d_cur.shape == (3, 2, 3)
    assert hr.eval_run(rd, progress=False)["stereo_lines"] == st


def test_external_peer_dispatch(tmp_path, monkeypatch):
    import dataclasses

    from plvo_bench.vo.peers import EXTERNAL_RUNNERS

    seq = FakeSequence(3)
    monkeypatch.setattr(hr, "open_sequence", lambda p: seq)
    calls = []

    def fake(s, method, mode, mask, config=None, progress=True):
        calls.append((method.name, mode, mask))  # the peer gets the method entry, its conf included
        return fake_runner(0.0)(s, method.name, "points", mask, config, progress)

    peer = EXTERNAL_RUNNERS.get("orbslam3")
    monkeypatch.setitem(EXTERNAL_RUNNERS._factories, "orbslam3", dataclasses.replace(peer, run=fake))
    assert hr.external_runner("orb+lsd-lbd") is None
    (tmp_path / "seq_clear").mkdir()
    rd = hr.run_method("orbslam3", tmp_path / "seq_clear", out=tmp_path / "run", progress=False)
    assert calls == [("orbslam3", "both", "none")]
    assert json.loads((rd / "metrics.json").read_text())["method"] == "orbslam3"


def test_methods_command_lists_the_peer_cli(capsys):
    from plvo_bench.cli import main

    assert main(["methods"]) == 0
    text = capsys.readouterr().out
    line = next(ln for ln in text.splitlines() if ln.startswith("orbslam3 "))
    assert "GPL-3.0" in line and "subprocess" in line and "orb-vocab" in line and "NOT the stock" in line
    assert "orb+lsd-lbd" in text


def test_evaluate_records_with_an_old_keyframe_reference():
    """A record whose reference frame is older than the frame cache keeps working."""
    import numpy as np

    from plvo_bench.eval.trajectory import to_evo

    class Seq:
        intrinsics = None

        def __init__(self):
            self.reads = []

        def frame(self, i):
            self.reads.append(i)
            return None  # no GT: match statistics are then counted without precision/recall

    recs = [FrameRecord(index=i, timestamp=float(i), status="ok", ref_index=i - 1 if i else None) for i in range(8)]
    recs[7].ref_index = 0  # re-localised against the first keyframe
    poses = np.repeat(np.eye(4)[None], 8, axis=0)
    poses[:, 0, 3] = np.arange(8)
    seq = Seq()
    traj = to_evo(np.arange(8.0), poses)
    ev = evaluate_records(recs, traj, to_evo(np.arange(8.0), poses), seq, "none", False)
    assert len(ev.frames) == 8 and seq.reads.count(0) >= 1


class FakeSequenceContrast(FakeSequence):
    """FakeSequence whose frames carry a line contrast per GT segment (lines 7 and 9)."""

    def __init__(self, contrast, n: int = 4):
        super().__init__(n)
        for f in self.frames:
            f.contrast_left = np.asarray(contrast, np.float32)


@pytest.mark.parametrize("contrast,expect", [((0.5, 0.0), 1.0), ((0.0, 0.5), 0.0), ((0.5, np.nan), 1.0)])
def test_run_reports_recall_over_visible_lines(tmp_path, contrast, expect):
    """Per pair line 7 is matched right, line 9 to a spurious segment (recall 1/2 over all):
    over visible lines it is 1 when only 7 is visible, 0 when only 9 is."""
    rd = make_run(tmp_path)
    m0 = json.loads((rd / "metrics.json").read_text())["matching"]["lines"]
    assert m0["recall_visible"] is None and m0["gt_pairs_visible"] is None
    m = hr.eval_run(rd, sequence=FakeSequenceContrast(contrast), progress=False)
    lines = m["matching"]["lines"]
    assert lines["recall"] == pytest.approx(0.5) and lines["gt_pairs"] == m0["gt_pairs"]
    assert lines["gt_pairs_visible"] == 3 and lines["recall_visible"] == pytest.approx(expect)
    assert m["matching"]["thresholds"]["line_visible_contrast"] == VISIBLE_CONTRAST
    with open(rd / "frames.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows[0]["ln_recall_visible"] == "" and float(rows[1]["ln_recall_visible"]) == expect


def test_a_peer_that_exposes_no_matches_records_none_not_zero():
    """Issue 25: ORB-SLAM3's point recall printed as a measured 0.000 in the suite report."""
    from plvo_bench.eval.matching import MatchStats
    from plvo_bench.eval.record import _match_metrics
    from plvo_bench.eval.run_eval import _matching

    stats = [MatchStats(detections=100, gt_pairs=40)]
    shown = _matching(stats, stats, gt=True, exposed=True)
    hidden = _matching(stats, stats, gt=True, exposed=False)
    assert shown["points"]["recall"] == 0.0  # an own method that matched nothing: a measured 0
    assert hidden["points"]["recall"] is None and hidden["points"]["matches"] is None
    assert hidden["points"]["detections"] == 100 and hidden["matches_exposed"] is False
    m = _match_metrics({**hidden, "n_pairs": 1}, "points")
    assert m == {"point_detections_per_pair": 100.0}  # nothing about matches, not a 0
