"""What every export format shares: the staged output folder, nanosecond stamps, the IMU of a
sequence, the GT state at IMU rate and the small text writers.

Frames (from :mod:`plvo_bench.conventions`, none redefined here): world z up; the body is the
left camera (``cam0``, OpenCV axes), as in :mod:`plvo_bench.world.imu`; ``cam1`` sits at
``T_left_right`` of the rig; the IMU coincides with the body.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...conventions import rotmat_to_quat_xyzw
from ...errors import PlvoError
from ...seeding import derive_seed
from ...world import imu as imu_model
from ..reader import Sequence, open_sequence, verify_sequence

IMU_RATE_HZ = 200.0  # EuRoC's ADIS16448 rate: the default is the first rate at or above it that fits the frames
BODY, CAM0, CAM1, IMU0, WORLD = "body", "cam0", "cam1", "imu0", "world"


class ExportError(PlvoError):
    pass


@dataclass(frozen=True)
class ExportOptions:
    """Settings of one export (the CLI's flags); ranges checked on construction."""

    imu: bool = True  # EuRoC and bags carry imu0
    imu_rate_hz: float | None = None  # None: auto_rate (200 Hz at 5 or 10 fps)
    noise: imu_model.ImuNoise = field(default_factory=imu_model.ImuNoise)
    imu_seed: int | None = None  # None: derived from the sequence's scenario seed
    kitti_sequence: int = 0  # KITTI 'sequences/NN'

    def __post_init__(self) -> None:
        if self.imu_rate_hz is not None and not (np.isfinite(self.imu_rate_hz) and 1.0 <= self.imu_rate_hz <= 10000.0):
            raise ExportError(f"imu_rate_hz: expected a number in [1, 10000], got {self.imu_rate_hz!r}")
        if not (isinstance(self.kitti_sequence, int) and 0 <= self.kitti_sequence <= 99):
            raise ExportError(f"kitti_sequence: expected a whole number in [0, 99], got {self.kitti_sequence!r}")
        if self.imu_seed is not None and not (isinstance(self.imu_seed, int) and 0 <= self.imu_seed < 2**63):
            raise ExportError(f"imu_seed: expected a whole number in [0, 2^63), got {self.imu_seed!r}")


# ----------------------------------------------------------------------------- output folder


@contextmanager
def staged_output(out: str | Path) -> Iterator[Path]:
    """A not-yet-existing temporary path beside ``out`` (hidden, '.tmp' in its name); moved to
    ``out`` when the block succeeds, removed when it fails, so ``out`` is complete or absent.
    ``out`` must not exist or be an empty folder: an export never mixes with other files."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ExportError(f"{out}: exists and is not an empty folder; choose a new --out")
    out.parent.mkdir(parents=True, exist_ok=True)
    holder = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    tmp = holder / out.name
    try:
        yield tmp
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    finally:
        shutil.rmtree(holder, ignore_errors=True)


def open_checked(seq_dir: str | Path, verify: bool = True) -> Sequence:
    seq = open_sequence(seq_dir)
    if len(seq) < 2:
        raise ExportError(f"{seq_dir}: {len(seq)} frame(s); an export needs at least 2")
    if verify:
        verify_sequence(seq)
    return seq


# ----------------------------------------------------------------------------- time and poses


def to_ns(t: np.ndarray | float) -> np.ndarray:
    """Seconds -> integer nanoseconds (rounded: our stamps are multiples of 1/fps)."""
    return np.round(np.asarray(t, np.float64) * 1e9).astype(np.int64)


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = rotmat_to_quat_xyzw(R)
    return np.array([w, x, y, z])


def frame_rate(timestamps: np.ndarray) -> float:
    return float(1.0 / np.median(np.diff(timestamps)))


def num(x: float) -> str:
    """Shortest text that reads back as the same float."""
    return repr(float(x))


def matrix_text(M: np.ndarray) -> str:
    return " ".join(num(v) for v in np.asarray(M, np.float64).reshape(-1))


# ----------------------------------------------------------------------------- IMU


@dataclass
class SequenceImu:
    """The IMU of a sequence: motion model, ideal and noisy samples, the seed of the noise."""

    traj: imu_model.SmoothTrajectory
    ideal: imu_model.ImuSamples
    noisy: imu_model.ImuSamples
    seed: int
    noise: imu_model.ImuNoise
    check: dict  # imu_model.consistency of the ideal samples against the frame poses
    rate_hz: float


def imu_seed(seq: Sequence, opts: ExportOptions) -> int:
    """The recorded seed of the IMU noise: given, or derived from the scenario seed (the same
    for every condition of a drive, like its geometry)."""
    if opts.imu_seed is not None:
        return int(opts.imu_seed)
    seeds = seq.manifest.get("seeds")
    if not isinstance(seeds, dict) or not isinstance(seeds.get("scenario"), int):
        raise ExportError(f"{seq.layout.manifest}: key 'seeds.scenario' missing; pass an explicit IMU seed")
    return derive_seed(seeds["scenario"], "imu0")


def auto_rate(timestamps: np.ndarray) -> float:
    """The least rate >= IMU_RATE_HZ with an even number of samples per frame interval (the
    frames must be IMU samples, and the RK4 check steps two): 200 Hz at 5 or 10 fps, 210 Hz
    at 15 fps."""
    dt = float(np.median(np.diff(timestamps)))
    per_frame = 2.0 * np.ceil(IMU_RATE_HZ * dt / 2.0 - 1e-9)
    return float(per_frame / dt)  # 20 / 0.1 is exactly 200.0


def sequence_imu(seq: Sequence, opts: ExportOptions) -> SequenceImu:
    rate = opts.imu_rate_hz if opts.imu_rate_hz is not None else auto_rate(seq.timestamps)
    try:
        imu_model.check_rate(seq.timestamps, rate)
        traj = imu_model.SmoothTrajectory(seq.timestamps, seq.poses_left)
    except imu_model.ImuError as e:
        raise ExportError(f"{seq.path}: IMU: {e}") from e
    ideal = imu_model.ideal_imu(traj, rate)
    seed = imu_seed(seq, opts)
    noisy = imu_model.add_noise(ideal, opts.noise, seed)
    return SequenceImu(traj, ideal, noisy, seed, opts.noise, imu_model.consistency(traj, ideal), rate)


@dataclass
class GtStates:
    """GT body states at IMU sample times (frame times included, with the exact frame poses)."""

    t: np.ndarray  # (n,) s
    poses: np.ndarray  # (n, 4, 4) T_world_body
    velocity: np.ndarray  # (n, 3) world frame, m/s
    bias_gyro: np.ndarray  # (n, 3) the noisy IMU's bias at t
    bias_accel: np.ndarray


def gt_states(si: SequenceImu) -> GtStates:
    t = si.ideal.t
    return GtStates(t, si.traj.poses_at(t), si.traj.position(t, 1), si.noisy.bias_gyro, si.noisy.bias_accel)


def imu_yaml_lines(si: SequenceImu) -> list[str]:
    """The noise model as sensor.yaml / bag metadata states it (Kalibr names and units)."""
    n = si.noise
    return [
        f"rate_hz: {num(si.rate_hz)}",
        f"gyroscope_noise_density: {num(n.gyroscope_noise_density)}  # [rad / s / sqrt(Hz)] white noise",
        f"gyroscope_random_walk: {num(n.gyroscope_random_walk)}  # [rad / s^2 / sqrt(Hz)] bias diffusion",
        f"accelerometer_noise_density: {num(n.accelerometer_noise_density)}  # [m / s^2 / sqrt(Hz)] white noise",
        f"accelerometer_random_walk: {num(n.accelerometer_random_walk)}  # [m / s^3 / sqrt(Hz)] bias diffusion",
        f"gravity_mps2: {num(imu_model.GRAVITY_MPS2)}  # along world -z (z up)",
        f"noise_seed: {si.seed}",
        "bias_initial: 0  # both biases start at 0 and walk; their true values are in the GT",
        "noise_model: 'meas = ideal + bias + white; white std = density / sqrt(dt);"
        " bias_k+1 = bias_k + random_walk * sqrt(dt) * N(0,1)'",
        "noise_free_file: data_noise_free.csv",
        "body_frame: 'cam0 (left camera, OpenCV axes x right, y down, z forward); IMU axes = body axes'",
        f"check_max_position_error_m: {num(si.check['max_position_error_m'])}"
        "  # noise-free IMU dead-reckoned from the first GT state, at the frames",
        f"check_max_rotation_error_deg: {num(si.check['max_rotation_error_deg'])}",
    ]
