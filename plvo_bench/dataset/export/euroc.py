"""EuRoC MAV / ASL layout (what ORB-SLAM3's, OpenVINS', Kimera's and VINS-Fusion's EuRoC
loaders and ``evo_traj euroc`` read)::

    OUT/mav0/body.yaml
    OUT/mav0/cam0|cam1/sensor.yaml            T_BS (body <- sensor), rate, resolution, pinhole
                                              intrinsics, zero radial-tangential distortion
    OUT/mav0/cam0|cam1/data.csv               '#timestamp [ns],filename'
    OUT/mav0/cam0|cam1/data/<ns>.png          the 8-bit grayscale images, bytes as rendered
    OUT/mav0/imu0/sensor.yaml                 noise model (Kalibr names), seed, rate
    OUT/mav0/imu0/data.csv                    noisy gyro (rad/s) and accel (m/s^2), body frame
    OUT/mav0/imu0/data_noise_free.csv         the same samples without noise or bias
    OUT/mav0/state_groundtruth_estimate0/data.csv   at IMU rate: p_RS_R, q_RS (w x y z),
                                              v_RS_R, b_w_RS_S, b_a_RS_S (the noisy IMU's biases)
    OUT/timestamps.txt                        one ns per line (ORB-SLAM3's EuRoC_TimeStamps file)

R (reference) is the world (z up), S the body (= cam0 = imu0; see export.common). Stamps are the
sequence timestamps in ns.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from ...atomic import write_text
from ...conventions import StereoRig
from ..reader import Sequence
from .common import (
    CAM0,
    CAM1,
    ExportOptions,
    GtStates,
    SequenceImu,
    frame_rate,
    gt_states,
    imu_yaml_lines,
    num,
    quat_wxyz,
    to_ns,
)

IMU_HEADER = (
    "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
    "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"
)
GT_HEADER = (
    "#timestamp,p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z [],"
    "v_RS_R_x [m s^-1],v_RS_R_y [m s^-1],v_RS_R_z [m s^-1],"
    "b_w_RS_S_x [rad s^-1],b_w_RS_S_y [rad s^-1],b_w_RS_S_z [rad s^-1],"
    "b_a_RS_S_x [m s^-2],b_a_RS_S_y [m s^-2],b_a_RS_S_z [m s^-2]"
)
POSE_HEADER = "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"


def _t_bs_yaml(T: np.ndarray) -> list[str]:
    rows = [", ".join(num(v) for v in r) for r in np.asarray(T, np.float64)]
    return ["T_BS:", "  cols: 4", "  rows: 4", "  data: [" + ",\n         ".join(rows) + "]"]


def camera_yaml(rig: StereoRig, T_BS: np.ndarray, rate_hz: float, comment: str) -> str:
    K = rig.intrinsics
    lines = [
        "# General sensor definitions.",
        "sensor_type: camera",
        f"comment: {comment}",
        "",
        "# Sensor extrinsics wrt. the body-frame (p_body = T_BS p_sensor).",
        *_t_bs_yaml(T_BS),
        "",
        "# Camera specific definitions.",
        f"rate_hz: {num(rate_hz)}",
        f"resolution: [{K.width}, {K.height}]",
        "camera_model: pinhole",
        f"intrinsics: [{num(K.fx)}, {num(K.fy)}, {num(K.cx)}, {num(K.cy)}]  # fu, fv, cu, cv",
        "distortion_model: radial-tangential",
        "distortion_coefficients: [0.0, 0.0, 0.0, 0.0]  # rendered pinhole: no distortion",
    ]
    return "\n".join(lines) + "\n"


def _csv(rows: list[str], header: str) -> str:
    return header + "\n" + "".join(r + "\n" for r in rows)


def pose_rows(ns: np.ndarray, poses: np.ndarray) -> list[str]:
    """'ns,px,py,pz,qw,qx,qy,qz' per pose (the first 8 columns of the GT csv)."""
    return [
        ",".join([str(int(n)), *(num(v) for v in T[:3, 3]), *(num(v) for v in quat_wxyz(T[:3, :3]))])
        for n, T in zip(ns, poses)
    ]


def write_pose_csv(path: Path, timestamps: np.ndarray, poses: np.ndarray) -> None:
    write_text(path, _csv(pose_rows(to_ns(timestamps), poses), POSE_HEADER))


def _gt_csv(gt: GtStates) -> str:
    ns = to_ns(gt.t)
    base = pose_rows(ns, gt.poses)
    rows = [
        ",".join([b, *(num(x) for x in np.r_[v, bw, ba])])
        for b, v, bw, ba in zip(base, gt.velocity, gt.bias_gyro, gt.bias_accel)
    ]
    return _csv(rows, GT_HEADER)


def _imu_csv(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> str:
    rows = [",".join([str(int(n)), *(num(x) for x in np.r_[g, a])]) for n, g, a in zip(to_ns(t), gyro, accel)]
    return _csv(rows, IMU_HEADER)


def _imu_yaml(si: SequenceImu) -> str:
    lines = [
        "sensor_type: imu",
        "comment: simulated IMU at the body (cam0) origin, ideal readings of the C2 motion model "
        "through the frame poses (plvo_bench.world.imu) plus the noise below",
        "",
        "# Sensor extrinsics wrt. the body-frame.",
        *_t_bs_yaml(np.eye(4)),
        *imu_yaml_lines(si),
    ]
    return "\n".join(lines) + "\n"


def _write_camera(mav0: Path, cam: str, src: str, seq: Sequence, T_BS: np.ndarray, rate: float) -> None:
    d = mav0 / cam
    (d / "data").mkdir(parents=True)
    ns = to_ns(seq.timestamps)
    for i, n in enumerate(ns):
        shutil.copyfile(seq.layout.image(src, i), d / "data" / f"{n}.png")  # the rendered bytes
    write_text(d / "data.csv", _csv([f"{n},{n}.png" for n in ns], "#timestamp [ns],filename"))
    comment = f"rendered {src} camera of the rectified stereo rig"
    write_text(d / "sensor.yaml", camera_yaml(seq.rig, T_BS, rate, comment))


def export(seq: Sequence, out: Path, opts: ExportOptions, si: SequenceImu | None) -> None:
    mav0 = out / "mav0"
    mav0.mkdir(parents=True)
    rate = frame_rate(seq.timestamps)
    _write_camera(mav0, CAM0, "left", seq, np.eye(4), rate)
    _write_camera(mav0, CAM1, "right", seq, seq.rig.T_left_right, rate)
    write_text(
        mav0 / "body.yaml",
        "comment: the body frame is cam0 (left camera, OpenCV axes x right, y down, z forward); world (R) is z up\n",
    )
    write_text(out / "timestamps.txt", "".join(f"{n}\n" for n in to_ns(seq.timestamps)))
    gt_dir = mav0 / "state_groundtruth_estimate0"
    gt_dir.mkdir()
    if si is None:  # no IMU: GT poses at the frames only (no velocity, no biases)
        write_pose_csv(gt_dir / "data.csv", seq.timestamps, seq.poses_left)
        return
    write_text(gt_dir / "data.csv", _gt_csv(gt_states(si)))
    imu_dir = mav0 / "imu0"
    imu_dir.mkdir()
    write_text(imu_dir / "data.csv", _imu_csv(si.noisy.t, si.noisy.gyro, si.noisy.accel))
    write_text(imu_dir / "data_noise_free.csv", _imu_csv(si.ideal.t, si.ideal.gyro, si.ideal.accel))
    write_text(imu_dir / "sensor.yaml", _imu_yaml(si))
