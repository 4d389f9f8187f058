"""EuRoC / KITTI / ROS 2 bag exports read back through the libraries' own readers (evo,
rosbags) and through an EuRoC loader written here from the ASL spec alone."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from evo.core import metrics
from evo.tools import file_interface
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from plvo_bench.dataset.export import ExportError, ExportOptions, export_path, export_run, export_sequence
from plvo_bench.dataset.export.common import auto_rate
from plvo_bench.dataset.reader import Sequence
from plvo_bench.eval import trajectory as tr
from plvo_bench.runs.runner import run_method
from plvo_bench.world import imu

BAGS = ("rosbag2", "mcap")


@pytest.fixture(scope="module")
def seq(tiny_clear) -> Sequence:
    return Sequence.open(tiny_clear)


@pytest.fixture(scope="module")
def run_dir(tiny_clear, tmp_path_factory) -> Path:
    return run_method("orb", tiny_clear, mode="points", out=tmp_path_factory.mktemp("run") / "orb", progress=False)


@pytest.fixture(scope="module")
def exported(tiny_clear, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("exports")
    return {f: export_sequence(tiny_clear, root / f, f) for f in ("euroc", "kitti", *BAGS)}


@pytest.fixture(scope="module")
def run_exported(run_dir, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("run_exports")
    return {f: export_run(run_dir, root / f, f) for f in ("euroc", "kitti", *BAGS)}


def _ape(gt, est) -> dict:
    out = tr.ape(gt, est)
    out.pop("timestamps"), out.pop("errors")
    return out


def _ape_path(gt, est) -> dict:
    """APE of two stamp-less paths (KITTI), index by index, as evo_ape kitti does."""
    m = metrics.APE(metrics.PoseRelation.translation_part)
    m.process_data((gt, est))
    return tr.Stats.of(m.error).to_dict()


def _same(a: dict, b: dict) -> None:
    for k in ("rmse", "mean", "median", "std", "min", "max"):
        assert a[k] == pytest.approx(b[k], rel=1e-12, abs=1e-12), k  # far below evo's printed digits
    assert a["n"] == b["n"]


# ----------------------------------------------------------------------------- evo reads every GT


def test_evo_reads_every_exported_gt_with_the_tum_ape(exported, seq, run_dir):
    gt_tum = file_interface.read_tum_trajectory_file(str(seq.layout.poses_tum("left")))
    est = file_interface.read_tum_trajectory_file(str(run_dir / "trajectory.tum"))
    ref = _ape(gt_tum, est)
    assert ref["rmse"] > 0.01  # a real error (ORB at 96x72 hardly moves), not a trivially equal zero
    gt_euroc = file_interface.read_euroc_csv_trajectory(
        str(exported["euroc"] / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    )
    _same(_ape(gt_euroc, est), ref)
    for f in BAGS:
        with Reader(exported[f]) as r:
            _same(_ape(file_interface.read_bag_trajectory(r, "/ground_truth/pose"), est), ref)


def test_kitti_poses_start_at_identity_and_keep_the_ape(exported, run_exported, seq, run_dir):
    gt = file_interface.read_kitti_poses_file(str(exported["kitti"] / "poses" / "00.txt"))
    assert np.array_equal(gt.poses_se3[0], np.eye(4))
    # the sequence's poses in its first camera frame: T_0^-1 T_k
    want = np.linalg.inv(seq.poses_left[0]) @ seq.poses_left
    assert np.abs(np.array(gt.poses_se3) - want).max() < 1e-12
    ref = _ape(tr.read_tum(run_dir / "gt.tum"), tr.read_tum(run_dir / "trajectory.tum"))
    gt_r = file_interface.read_kitti_poses_file(str(run_exported["kitti"] / "poses" / "00.txt"))
    est_r = file_interface.read_kitti_poses_file(str(run_exported["kitti"] / "results" / "00.txt"))
    _same(_ape_path(gt_r, est_r), ref)
    assert np.abs(np.array(gt_r.poses_se3) - np.array(gt.poses_se3)).max() < 1e-12


def test_kitti_calib_has_p0_to_p3_and_tr(exported, seq):
    d = exported["kitti"] / "sequences" / "00"
    rows = dict(line.split(":", 1) for line in (d / "calib.txt").read_text().splitlines())
    P = {k: np.array(v.split(), float).reshape(3, 4) for k, v in rows.items()}
    assert sorted(P) == ["P0", "P1", "P2", "P3", "Tr"]
    K = seq.intrinsics.K
    assert np.allclose(P["P0"][:, :3], K) and np.allclose(P["P0"][:, 3], 0)
    assert P["P1"][0, 3] == pytest.approx(-seq.intrinsics.fx * seq.rig.baseline)
    assert np.array_equal(P["P2"], P["P0"]) and np.array_equal(P["P3"], P["P1"])
    assert np.array_equal(P["Tr"], np.eye(4)[:3])
    assert np.allclose(np.loadtxt(d / "times.txt"), seq.timestamps)
    for i in range(len(seq)):
        img = cv2.imread(str(d / "image_1" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(img, seq.image("right", i))


def test_run_trajectories_read_back_with_the_run_ape(run_exported, run_dir):
    ref = json.loads((run_dir / "metrics.json").read_text())["trajectory"]["ate"]
    est = file_interface.read_euroc_csv_trajectory(str(run_exported["euroc"] / "trajectory.csv"))
    gt = file_interface.read_euroc_csv_trajectory(str(run_exported["euroc"] / "gt.csv"))
    _same(_ape(gt, est), ref)
    for f in BAGS:
        with Reader(run_exported[f]) as r:
            est_b = file_interface.read_bag_trajectory(r, "/estimate/pose")
            gt_b = file_interface.read_bag_trajectory(r, "/ground_truth/pose")
        _same(_ape(gt_b, est_b), ref)


# ----------------------------------------------------------------------------- bags


@pytest.mark.parametrize("fmt", BAGS)
def test_bag_counts_types_and_monotone_stamps(exported, seq, fmt):
    n = len(seq)
    n_imu = int(round((seq.timestamps[-1] - seq.timestamps[0]) * 200)) + 1
    want = {
        "/cam0/image_raw": ("sensor_msgs/msg/Image", n),
        "/cam1/image_raw": ("sensor_msgs/msg/Image", n),
        "/cam0/camera_info": ("sensor_msgs/msg/CameraInfo", n),
        "/cam1/camera_info": ("sensor_msgs/msg/CameraInfo", n),
        "/tf_static": ("tf2_msgs/msg/TFMessage", 1),
        "/ground_truth/pose": ("geometry_msgs/msg/PoseStamped", n),
        "/imu0": ("sensor_msgs/msg/Imu", n_imu),
        "/imu0/noise_free": ("sensor_msgs/msg/Imu", n_imu),
    }
    ts = get_typestore(Stores.LATEST)
    with Reader(exported[fmt]) as r:
        # the storage is what was asked: the file's own magic bytes say so
        (data,) = [p for p in exported[fmt].iterdir() if p.name != "metadata.yaml"]
        magic = {"rosbag2": b"SQLite format 3\x00", "mcap": b"\x89MCAP0\r\n"}[fmt]
        assert data.read_bytes()[: len(magic)] == magic
        assert {t: (i.msgtype, i.msgcount) for t, i in r.topics.items()} == want
        stamps: dict[str, list[int]] = {t: [] for t in want}
        last = -1
        for conn, t, raw in r.messages():
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            if conn.topic != "/tf_static":
                assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t  # header = bag time
            assert t >= last  # the file is in time order
            last = t
            stamps[conn.topic].append(t)
            if conn.topic == "/cam1/image_raw" and len(stamps[conn.topic]) == 2:
                img = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width)
                assert msg.encoding == "mono8" and np.array_equal(img, seq.image("right", 1))
            if conn.topic == "/cam1/camera_info":
                assert msg.p[3] == pytest.approx(-seq.intrinsics.fx * seq.rig.baseline) and not np.any(msg.d)
            if conn.topic == "/tf_static":
                tf = {(x.header.frame_id, x.child_frame_id): x.transform for x in msg.transforms}
                assert tf[("cam0", "cam1")].translation.x == pytest.approx(seq.rig.baseline)
                assert tf[("body", "cam0")].rotation.w == 1.0
    frame_ns = list(np.round(seq.timestamps * 1e9).astype(np.int64))
    for topic, s in stamps.items():
        assert all(b > a for a, b in zip(s, s[1:])), topic
    assert stamps["/cam0/image_raw"] == frame_ns and stamps["/ground_truth/pose"] == frame_ns
    assert stamps["/imu0"][0] == frame_ns[0] and stamps["/imu0"][-1] == frame_ns[-1]


# ----------------------------------------------------------------------------- EuRoC, read by hand


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.strip("[]").split(",")]


def _yaml_by_hand(path: Path) -> dict:
    """The subset of YAML EuRoC's sensor.yaml uses: 'key: value' lines, '# comments', a
    bracketed list that may span lines, and the indented T_BS block (cols, rows, data)."""
    out: dict = {}
    key, buf = "", None
    for raw in path.read_text().splitlines():
        line = re.sub(r"(^|\s)#.*$", "", raw).rstrip()
        if buf is not None:  # inside a list spanning lines
            buf += line.strip()
            if buf.endswith("]"):
                out[key], buf = _floats(buf), None
            continue
        if not line.strip():
            continue
        k, _, v = line.strip().partition(":")
        k, v = (f"T_BS.{k}" if line.startswith("  ") else k), v.strip()
        if v.startswith("[") and not v.endswith("]"):
            key, buf = k, v
        elif v.startswith("["):
            out[k] = _floats(v)
        else:
            out[k] = v.strip("'")
    return out


def _csv_by_hand(path: Path) -> tuple[str, list[list[str]]]:
    lines = path.read_text().splitlines()
    assert lines[0].startswith("#")
    return lines[0], [line.split(",") for line in lines[1:]]


def test_euroc_layout_loads_in_an_independent_asl_loader(exported, seq):
    mav0 = exported["euroc"] / "mav0"
    ns = [int(round(t * 1e9)) for t in seq.timestamps]
    for cam, src, T_expected in (("cam0", "left", np.eye(4)), ("cam1", "right", seq.rig.T_left_right)):
        y = _yaml_by_hand(mav0 / cam / "sensor.yaml")
        assert y["sensor_type"] == "camera" and y["camera_model"] == "pinhole"
        T_BS = np.array(y["T_BS.data"]).reshape(int(y["T_BS.rows"]), int(y["T_BS.cols"]))
        assert np.allclose(T_BS, T_expected)
        K = seq.intrinsics
        assert y["intrinsics"] == [K.fx, K.fy, K.cx, K.cy] and y["resolution"] == [K.width, K.height]
        assert y["distortion_model"] == "radial-tangential" and y["distortion_coefficients"] == [0.0] * 4
        assert float(y["rate_hz"]) == pytest.approx(1 / np.diff(seq.timestamps).mean())
        header, rows = _csv_by_hand(mav0 / cam / "data.csv")
        assert header == "#timestamp [ns],filename"
        assert [int(r[0]) for r in rows] == ns
        for i, (stamp, name) in enumerate(rows):
            assert name == f"{stamp}.png"
            img = cv2.imread(str(mav0 / cam / "data" / name), cv2.IMREAD_UNCHANGED)
            assert img.dtype == np.uint8 and np.array_equal(img, seq.image(src, i))
    # ground truth: 17 columns, ns stamps at the IMU rate, the frame poses at the frame stamps
    header, rows = _csv_by_hand(mav0 / "state_groundtruth_estimate0" / "data.csv")
    assert header.split(",")[1:8] == [
        "p_RS_R_x [m]",
        "p_RS_R_y [m]",
        "p_RS_R_z [m]",
        "q_RS_w []",
        "q_RS_x []",
        "q_RS_y []",
        "q_RS_z []",
    ]
    gt = np.array(rows, dtype=float)
    assert gt.shape[1] == 17 and np.all(np.diff(gt[:, 0].astype(np.int64)) == 5_000_000)
    at = {int(r[0]): r for r in gt}
    for k, stamp in enumerate(ns):
        r = at[stamp]
        w, x, yq, z = r[4:8]
        R = _quat_wxyz_to_matrix(w, x, yq, z)
        assert np.allclose(r[1:4], seq.poses_left[k, :3, 3], atol=1e-12)
        assert np.allclose(R, seq.poses_left[k, :3, :3], atol=1e-9)
    # velocity column: the positions' finite difference (independent of the IMU model's spline)
    v_fd = np.diff(gt[:, 1:4], axis=0) / 0.005
    assert np.abs(0.5 * (gt[:-1, 8:11] + gt[1:, 8:11]) - v_fd).max() < 1e-3
    # IMU: 7 columns, same stamps; noisy - noise-free - GT bias is white noise of the stated density
    y = _yaml_by_hand(mav0 / "imu0" / "sensor.yaml")
    assert y["sensor_type"] == "imu" and float(y["rate_hz"]) == 200.0
    _, noisy = _csv_by_hand(mav0 / "imu0" / "data.csv")
    _, clean = _csv_by_hand(mav0 / "imu0" / "data_noise_free.csv")
    noisy, clean = np.array(noisy, float), np.array(clean, float)
    assert noisy.shape == clean.shape == (len(gt), 7) and np.array_equal(noisy[:, 0], gt[:, 0])
    white_g = noisy[:, 1:4] - clean[:, 1:4] - gt[:, 11:14]
    sigma_g = float(y["gyroscope_noise_density"]) * np.sqrt(200.0)
    assert 0.7 < np.std(white_g) / sigma_g < 1.3  # 183 draws: a 5 % standard error


def _quat_wxyz_to_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Hamilton convention, written out (not the library's), as the ASL spec defines q_RS."""
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_euroc_imu_dead_reckons_onto_the_gt(exported, seq):
    """The exported noise-free CSV (not the in-memory model) integrated from the first GT row."""
    mav0 = exported["euroc"] / "mav0"
    _, clean = _csv_by_hand(mav0 / "imu0" / "data_noise_free.csv")
    _, rows = _csv_by_hand(mav0 / "state_groundtruth_estimate0" / "data.csv")
    clean, gt = np.array(clean, float), np.array(rows, float)
    z = np.zeros((len(clean), 3))
    samples = imu.ImuSamples(clean[:, 0] / 1e9, clean[:, 1:4], clean[:, 4:7], z, z)
    g0 = gt[0]
    t, T = imu.integrate(samples, g0[1:4], g0[8:11], _quat_wxyz_to_matrix(*g0[4:8]))
    k = np.searchsorted(t, seq.timestamps - 1e-9)
    assert np.abs(T[k, :3, 3] - seq.poses_left[:, :3, 3]).max() < 1e-3


# ----------------------------------------------------------------------------- refusals


def test_export_refuses_a_used_folder_a_bad_format_and_a_foreign_folder(tiny_clear, tmp_path):
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("keep me")
    with pytest.raises(ExportError, match="not an empty folder"):
        export_sequence(tiny_clear, tmp_path / "used", "euroc")
    assert (tmp_path / "used" / "x").read_text() == "keep me"
    with pytest.raises(ExportError, match="format: expected one of"):
        export_sequence(tiny_clear, tmp_path / "o", "tum2")
    with pytest.raises(ExportError, match="neither a sequence"):
        export_path(tmp_path / "used", tmp_path / "o", "kitti")
    with pytest.raises(ExportError, match="even number"):
        export_sequence(tiny_clear, tmp_path / "o", "euroc", ExportOptions(imu_rate_hz=150.0))
    assert not (tmp_path / "o").exists() and not list(tmp_path.glob(".o.*"))  # nothing half-written
    with pytest.raises(ExportError, match="kitti_sequence"):
        ExportOptions(kitti_sequence=100)


def test_the_default_imu_rate_fits_every_frame_rate():
    for fps, want in ((5.0, 200.0), (10.0, 200.0), (15.0, 210.0), (30.0, 240.0), (7.0, 210.0)):
        t = np.arange(20) / fps
        assert auto_rate(t) == pytest.approx(want)
        imu.check_rate(t, auto_rate(t))  # frames are even sample counts apart


# ----------------------------------------------------------------------------- evo's own CLI

EVO_APE = Path(sys.executable).parent / "evo_ape"


def _evo_ape(tmp: Path, *args: str) -> dict:
    zp = tmp / f"res{len(list(tmp.glob('res*.zip')))}.zip"
    cmd = [str(EVO_APE), *args, "--save_results", str(zp), "--no_warnings"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    with zipfile.ZipFile(zp) as z:
        return json.loads(z.read("stats.json"))


@pytest.mark.skipif(not EVO_APE.exists(), reason="evo CLI not installed beside this python")
def test_evo_cli_modes_print_the_tum_digits(exported, run_exported, seq, run_dir, tmp_path):
    """evo_ape's euroc, kitti and bag2 modes on the exports give the stats of its tum mode."""
    est = str(run_dir / "trajectory.tum")
    ref = _evo_ape(tmp_path, "tum", str(seq.layout.poses_tum("left")), est)
    gt_csv = exported["euroc"] / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    k = run_exported["kitti"]
    got = {
        "euroc": _evo_ape(tmp_path, "euroc", str(gt_csv), est),
        "kitti": _evo_ape(tmp_path, "kitti", str(k / "poses" / "00.txt"), str(k / "results" / "00.txt")),
        "bag2": _evo_ape(tmp_path, "bag2", str(run_exported["mcap"]), "/ground_truth/pose", "/estimate/pose"),
    }
    for mode, stats in got.items():
        for key in ("rmse", "mean", "median", "max", "min", "std"):
            assert stats[key] == pytest.approx(ref[key], rel=1e-12, abs=1e-12), (mode, key)
