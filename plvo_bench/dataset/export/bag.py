"""ROS 2 bags through ``rosbags`` (sqlite3 or MCAP storage, rosbag2 format 9, Jazzy types).

Topics of a sequence (stamps = the sequence timestamps; receive time = stamp)::

    /cam0/image_raw, /cam1/image_raw      sensor_msgs/msg/Image, mono8, frame cam0 / cam1
    /cam0/camera_info, /cam1/camera_info  sensor_msgs/msg/CameraInfo, plumb_bob with d = 0,
                                          P of the rectified pair (cam1: P[3] = -fx * baseline)
    /tf_static                            tf2_msgs/msg/TFMessage, once, transient-local QoS:
                                          body -> cam0 (identity), cam0 -> cam1 (T_left_right),
                                          body -> imu0 (identity)
    /ground_truth/pose                    geometry_msgs/msg/PoseStamped, frame world: T_world_body
                                          at every frame
    /imu0                                 sensor_msgs/msg/Imu, frame imu0, noisy readings
                                          (orientation unknown: orientation_covariance[0] = -1;
                                          the diagonal covariances are the discrete noise variances)
    /imu0/noise_free                      sensor_msgs/msg/Imu, the same without noise or bias

The bag's ``custom_data`` states the frames and the IMU noise model.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np
from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from ..formats import projection_matrices
from ..reader import Sequence
from .common import BODY, CAM0, CAM1, IMU0, WORLD, ExportOptions, SequenceImu, imu_yaml_lines, quat_wxyz, to_ns

Msg = Any  # rosbags message classes are generated at run time from the type store
STORAGES = {"rosbag2": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
BAG_VERSION: Literal[9] = 9  # rosbag2 format of Jazzy
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
T = TYPESTORE.types
IMAGE, INFO, TF, POSE, IMU = (
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CameraInfo",
    "tf2_msgs/msg/TFMessage",
    "geometry_msgs/msg/PoseStamped",
    "sensor_msgs/msg/Imu",
)
_ZERO = QosTime(0, 0)
TF_STATIC_QOS = Qos(
    QosHistory.KEEP_LAST,
    1,
    QosReliability.RELIABLE,
    QosDurability.TRANSIENT_LOCAL,  # late subscribers (rviz, a VIO node) still get the rig
    _ZERO,
    _ZERO,
    QosLiveliness.AUTOMATIC,
    _ZERO,
    False,
)


# ----------------------------------------------------------------------------- messages


def header(ns: int, frame: str) -> Msg:
    stamp = T["builtin_interfaces/msg/Time"](sec=int(ns // 10**9), nanosec=int(ns % 10**9))
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def _vec(v) -> Msg:
    return T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quat(R: np.ndarray) -> Msg:
    w, x, y, z = quat_wxyz(R)
    return T["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w))


def pose_msg(ns: int, P: np.ndarray, frame: str = WORLD) -> Msg:
    p = T["geometry_msgs/msg/Point"](x=float(P[0, 3]), y=float(P[1, 3]), z=float(P[2, 3]))
    return T[POSE](header=header(ns, frame), pose=T["geometry_msgs/msg/Pose"](position=p, orientation=_quat(P[:3, :3])))


def _transform(ns: int, parent: str, child: str, P: np.ndarray) -> Msg:
    tf = T["geometry_msgs/msg/Transform"](translation=_vec(P[:3, 3]), rotation=_quat(P[:3, :3]))
    return T["geometry_msgs/msg/TransformStamped"](header=header(ns, parent), child_frame_id=child, transform=tf)


def image_msg(ns: int, frame: str, img: np.ndarray) -> Msg:
    h, w = img.shape
    return T[IMAGE](
        header=header(ns, frame),
        height=h,
        width=w,
        encoding="mono8",
        is_bigendian=0,
        step=w,
        data=np.ascontiguousarray(img, np.uint8).reshape(-1),
    )


def info_msg(ns: int, frame: str, seq: Sequence, P: np.ndarray) -> Msg:
    K = seq.intrinsics
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return T[INFO](
        header=header(ns, frame),
        height=K.height,
        width=K.width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=K.K.reshape(-1).astype(np.float64),
        r=np.eye(3).reshape(-1),  # already rectified
        p=np.asarray(P, np.float64).reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def imu_msg(ns: int, gyro: np.ndarray, accel: np.ndarray, var_g: float, var_a: float) -> Msg:
    no_orientation = np.zeros(9)
    no_orientation[0] = -1.0  # REP 145: no orientation estimate
    return T[IMU](
        header=header(ns, IMU0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=no_orientation,
        angular_velocity=_vec(gyro),
        angular_velocity_covariance=np.diag([var_g] * 3).reshape(-1),
        linear_acceleration=_vec(accel),
        linear_acceleration_covariance=np.diag([var_a] * 3).reshape(-1),
    )


# ----------------------------------------------------------------------------- writing


class BagWriter:
    """A thin wrapper: one connection per topic, CDR serialisation, stamps in ns."""

    def __init__(self, writer: Writer):
        self.w = writer
        self.conns: dict[str, Connection] = {}

    def topic(self, name: str, msgtype: str, qos: Qos | None = None) -> None:
        profiles = [qos] if qos is not None else []
        self.conns[name] = self.w.add_connection(name, msgtype, typestore=TYPESTORE, offered_qos_profiles=profiles)

    def write(self, name: str, ns: int, msg: Msg) -> None:
        conn = self.conns[name]
        self.w.write(conn, int(ns), TYPESTORE.serialize_cdr(msg, conn.msgtype))


def open_writer(path: Path, fmt: str) -> Writer:
    return Writer(path, version=BAG_VERSION, storage_plugin=STORAGES[fmt])


def _rig_tf(ns: int, seq: Sequence) -> Msg:
    return T[TF](
        transforms=[
            _transform(ns, BODY, CAM0, np.eye(4)),
            _transform(ns, CAM0, CAM1, seq.rig.T_left_right),
            _transform(ns, BODY, IMU0, np.eye(4)),
        ]
    )


Event = tuple[int, int, str, Callable[[], Msg]]  # (ns, order within a stamp, topic, message)


def _camera_events(bw: BagWriter, seq: Sequence, ns: np.ndarray) -> list[Event]:
    P0, P1 = projection_matrices(seq.rig)
    out: list[Event] = []
    for k, (cam, src, P) in enumerate(((CAM0, "left", P0), (CAM1, "right", P1))):
        bw.topic(f"/{cam}/image_raw", IMAGE)
        bw.topic(f"/{cam}/camera_info", INFO)
        for i, n in enumerate(ns):
            # images are read when written (a long drive does not sit in memory)
            out.append((n, 2 + 2 * k, f"/{cam}/image_raw", partial(_image_of, n, cam, seq, src, i)))
            out.append((n, 3 + 2 * k, f"/{cam}/camera_info", partial(info_msg, n, cam, seq, P)))
    return out


def _image_of(n: int, cam: str, seq: Sequence, src: str, i: int) -> Msg:
    return image_msg(n, cam, seq.image(src, i))


def _imu_events(bw: BagWriter, si: SequenceImu) -> list[Event]:
    dt = 1.0 / si.ideal.rate_hz
    var_g = si.noise.gyroscope_noise_density**2 / dt
    var_a = si.noise.accelerometer_noise_density**2 / dt
    bw.topic("/imu0", IMU)
    bw.topic("/imu0/noise_free", IMU)
    out: list[Event] = []
    for n, g, a, g0, a0 in zip(to_ns(si.noisy.t), si.noisy.gyro, si.noisy.accel, si.ideal.gyro, si.ideal.accel):
        out.append((n, 0, "/imu0", partial(imu_msg, n, g, a, var_g, var_a)))
        out.append((n, 1, "/imu0/noise_free", partial(imu_msg, n, g0, a0, 0.0, 0.0)))
    return out


def _write_sorted(bw: BagWriter, events: list[Event]) -> None:
    """In stamp order, so every reader and player sees time advance."""
    for n, _, topic, make in sorted(events, key=lambda e: (e[0], e[1], e[2])):
        bw.write(topic, n, make())


FRAMES_NOTE = (
    "world: z up; body = cam0 = imu0: left camera, OpenCV axes (x right, y down, z forward); "
    "cam1 at T_left_right (x + baseline); poses are T_world_body"
)


def export(seq: Sequence, out: Path, opts: ExportOptions, si: SequenceImu | None, fmt: str = "rosbag2") -> None:
    ns = to_ns(seq.timestamps)
    with open_writer(out, fmt) as w:
        bw = BagWriter(w)
        w.set_custom_data("plvo_bench.frames", FRAMES_NOTE)
        w.set_custom_data("plvo_bench.sequence", str(seq.path))
        bw.topic("/tf_static", TF, TF_STATIC_QOS)
        events: list[Event] = [(ns[0], -1, "/tf_static", partial(_rig_tf, ns[0], seq))]
        events += _camera_events(bw, seq, ns)
        bw.topic("/ground_truth/pose", POSE)
        events += [(n, 6, "/ground_truth/pose", partial(pose_msg, n, P)) for n, P in zip(ns, seq.poses_left)]
        if si is not None:
            w.set_custom_data("plvo_bench.imu0", "; ".join(imu_yaml_lines(si)))
            events += _imu_events(bw, si)
        _write_sorted(bw, events)


def write_trajectories(out: Path, fmt: str, topics: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """A bag of PoseStamped topics ``{name: (timestamps s, T_world_body poses)}``."""
    with open_writer(out, fmt) as w:
        bw = BagWriter(w)
        w.set_custom_data("plvo_bench.frames", FRAMES_NOTE)
        events: list[Event] = []
        for k, (name, (ts, poses)) in enumerate(topics.items()):
            bw.topic(name, POSE)
            events += [(n, k, name, partial(pose_msg, n, P)) for n, P in zip(to_ns(ts), poses)]
        _write_sorted(bw, events)
