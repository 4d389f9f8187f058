"""A body IMU (gyroscope + accelerometer) that agrees with the frame poses of a drive.

Body frame
    The body is the **left camera** (OpenCV axes of :mod:`plvo_bench.conventions`: x right,
    y down, z forward); the world has no separate vehicle frame. The IMU sits at the left
    camera's centre with its axes, so ``T_body_imu = I`` and ``T_body_cam0 = I``.

Why not differentiate the drive directly
    :func:`plvo_bench.world.drive.plan_drive` evaluates poses by *linear* interpolation of a
    path sampled every 5 cm in arc length and in time: between samples the position moves at
    constant velocity, so its acceleration is a train of impulses and has no IMU reading.
    What is rendered, and so what is ground truth, is only the pose at each frame time.

Motion model (:class:`SmoothTrajectory`)
    A C2 body trajectory through every frame pose *exactly*: position per world axis and the
    rotation vector ``phi`` of ``R(t) = R_0 Exp(phi(t))`` are quintic interpolating B-splines
    (C4 inside a piece). Stretches where consecutive frames have the same pose (a stop) are held
    exactly still; the pieces of motion between them end there with zero velocity and zero
    acceleration (C2 joins), so the IMU reads pure gravity during a stop. A drive end that is
    not a stop has zero jerk and snap (the quintic analogue of a natural spline).

Readings (ideal)
    ``gyro = omega_body = J_r(phi) phi_dot`` (rad/s, right Jacobian of SO(3)) and
    ``accel = R^T (p_ddot - g)`` (m/s^2, specific force) with ``g = (0, 0, -9.81)`` in the
    z-up world: an IMU at rest reads ``+9.81`` along the body's world-up direction.

Noise model (:class:`ImuNoise`, the continuous-time parameters of Kalibr / EuRoC)
    per axis, independent: ``meas = ideal + bias + n``, white ``n`` of standard deviation
    ``noise_density / sqrt(dt)`` per sample; ``bias`` starts at 0 and walks,
    ``b_{k+1} = b_k + random_walk * sqrt(dt) * N(0, 1)``. Defaults: the ADIS16448 of the EuRoC
    MAV dataset. Every draw comes from one recorded seed.

Check (:func:`integrate`, :func:`consistency`)
    RK4 on (p, v, q) over two samples per step (the middle sample is the RK4 midpoint),
    started from the first GT state; its error at the frame times is what the export records.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline
from scipy.spatial.transform import Rotation

from ..conventions import rotation_angle_deg

GRAVITY_MPS2 = 9.81
G_WORLD = np.array([0.0, 0.0, -GRAVITY_MPS2])  # world z up (conventions.py)
STILL_M = 1e-9  # consecutive frames closer than this (and STILL_RAD) are one stop
STILL_RAD = 1e-9
DEGREE = 5  # quintic: C4 pieces, two end conditions each side


class ImuError(ValueError):
    pass


# ----------------------------------------------------------------------------- SO(3)


def _hat(w: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) skew matrices."""
    w = np.asarray(w, np.float64)
    z = np.zeros(w.shape[:-1])
    return np.stack(
        [
            np.stack([z, -w[..., 2], w[..., 1]], -1),
            np.stack([w[..., 2], z, -w[..., 0]], -1),
            np.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def right_jacobian(phi: np.ndarray) -> np.ndarray:
    """J_r(phi) of SO(3), (..., 3) -> (..., 3, 3): ``d/dt Exp(phi) = Exp(phi) [J_r phi_dot]x``."""
    phi = np.asarray(phi, np.float64)
    th = np.linalg.norm(phi, axis=-1)[..., None, None]
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    # series below 1e-4 rad: the closed forms lose all digits to cancellation there
    a = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    b = np.where(small, 1.0 / 6.0 - th**2 / 120.0, (ths - np.sin(ths)) / ths**3)
    K = _hat(phi)
    return np.eye(3) - a * K + b * (K @ K)


def _unwrapped_rotvecs(R_rel: np.ndarray) -> np.ndarray:
    """Rotation vectors of (N, 3, 3) rotations, continued across |phi| = pi (a U-turn or a
    loop would otherwise jump by 2 pi)."""
    phi = Rotation.from_matrix(R_rel).as_rotvec()
    for k in range(1, len(phi)):
        th = np.linalg.norm(phi[k])
        if th < 1e-12:
            continue
        u = phi[k] / th
        cands = [phi[k] + 2.0 * np.pi * m * u for m in (-2, -1, 0, 1, 2)]
        phi[k] = min(cands, key=lambda c: float(np.linalg.norm(c - phi[k - 1])))
    return phi


# ----------------------------------------------------------------------------- motion model


def still_intervals(poses: np.ndarray) -> np.ndarray:
    """(N-1,) bool: frame k and k+1 have the same pose (the drive holds at a stop)."""
    dp = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    dR = np.array([np.radians(rotation_angle_deg(a[:3, :3].T @ b[:3, :3])) for a, b in zip(poses[:-1], poses[1:])])
    return (dp <= STILL_M) & (dR <= STILL_RAD)


def _pieces(still: np.ndarray) -> list[tuple[int, int]]:
    """Frame ranges [a, b] of motion between stops."""
    out, a = [], None
    for k, s in enumerate(still):
        if not s and a is None:
            a = k
        if s and a is not None:
            out.append((a, k))
            a = None
    if a is not None:
        out.append((a, len(still)))
    return out


def _end_conditions(at_stop: bool, dim: int) -> list[tuple[int, np.ndarray]]:
    z = np.zeros(dim)
    return [(1, z), (2, z)] if at_stop else [(3, z), (4, z)]


@dataclass
class _Piece:
    t0: float
    t1: float
    pos: BSpline
    rot: BSpline


class SmoothTrajectory:
    """C2 body trajectory through every frame pose exactly (module docstring)."""

    def __init__(self, timestamps: np.ndarray, poses: np.ndarray):
        t = np.asarray(timestamps, np.float64)
        P = np.asarray(poses, np.float64)
        if t.ndim != 1 or P.shape != (len(t), 4, 4) or len(t) < 2:
            raise ImuError(f"need (N,) timestamps and (N, 4, 4) poses with N >= 2, got {t.shape} and {P.shape}")
        if np.any(np.diff(t) <= 0):
            raise ImuError("timestamps must increase strictly")
        self.t, self.poses = t, P
        self.R0 = P[0, :3, :3].copy()
        self.phi = _unwrapped_rotvecs(np.einsum("ji,njk->nik", self.R0, P[:, :3, :3]))
        self.still = still_intervals(P)
        self.pieces = [self._fit(a, b) for a, b in _pieces(self.still)]

    def _fit(self, a: int, b: int) -> _Piece:
        left_stop = a > 0 and bool(self.still[a - 1])
        right_stop = b < len(self.t) - 1 and bool(self.still[b])
        ts = self.t[a : b + 1]
        bc = (_end_conditions(left_stop, 3), _end_conditions(right_stop, 3))
        pos = make_interp_spline(ts, self.poses[a : b + 1, :3, 3], k=DEGREE, bc_type=bc)
        rot = make_interp_spline(ts, self.phi[a : b + 1], k=DEGREE, bc_type=bc)
        return _Piece(float(ts[0]), float(ts[-1]), pos, rot)

    @property
    def t_start(self) -> float:
        return float(self.t[0])

    @property
    def t_end(self) -> float:
        return float(self.t[-1])

    def _eval(self, which: str, tq: np.ndarray, nu: int) -> np.ndarray:
        tq = np.atleast_1d(np.asarray(tq, np.float64))
        if np.any(tq < self.t[0] - 1e-9) or np.any(tq > self.t[-1] + 1e-9):
            raise ImuError(f"time outside the drive [{self.t[0]}, {self.t[-1]}]")
        # a stop holds the value of its frame; its derivatives are 0
        k = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, len(self.t) - 2)
        base = self.poses[k, :3, 3] if which == "pos" else self.phi[k]
        out = base.copy() if nu == 0 else np.zeros_like(base)
        for pc in self.pieces:
            m = (tq >= pc.t0) & (tq <= pc.t1)
            if np.any(m):
                out[m] = getattr(pc, which)(tq[m], nu)
        return out

    def position(self, tq: np.ndarray, nu: int = 0) -> np.ndarray:
        """(n, 3) world position of the body (nu-th time derivative)."""
        return self._eval("pos", tq, nu)

    def rotation(self, tq: np.ndarray) -> np.ndarray:
        """(n, 3, 3) R_world_body."""
        return self.R0 @ Rotation.from_rotvec(self._eval("rot", tq, 0)).as_matrix()

    def angular_velocity(self, tq: np.ndarray) -> np.ndarray:
        """(n, 3) body-frame angular rate (rad/s)."""
        phi, dphi = self._eval("rot", tq, 0), self._eval("rot", tq, 1)
        return np.einsum("nij,nj->ni", right_jacobian(phi), dphi)

    def specific_force(self, tq: np.ndarray) -> np.ndarray:
        """(n, 3) body-frame specific force R^T (a - g) (m/s^2)."""
        a = self.position(tq, 2) - G_WORLD
        return np.einsum("nji,nj->ni", self.rotation(tq), a)

    def poses_at(self, tq: np.ndarray) -> np.ndarray:
        """(n, 4, 4) T_world_body, the frame poses themselves at frame times."""
        tq = np.atleast_1d(np.asarray(tq, np.float64))
        T = np.tile(np.eye(4), (len(tq), 1, 1))
        T[:, :3, :3] = self.rotation(tq)
        T[:, :3, 3] = self.position(tq)
        at_frame = np.isin(tq, self.t)  # exact frame poses (no spline rounding) where they exist
        T[at_frame] = self.poses[np.searchsorted(self.t, tq[at_frame])]
        return T


# ----------------------------------------------------------------------------- samples and noise


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time noise parameters (Kalibr / EuRoC ``sensor.yaml`` names)."""

    gyroscope_noise_density: float = 1.6968e-04  # rad / s / sqrt(Hz)
    gyroscope_random_walk: float = 1.9393e-05  # rad / s^2 / sqrt(Hz)
    accelerometer_noise_density: float = 2.0e-03  # m / s^2 / sqrt(Hz)
    accelerometer_random_walk: float = 3.0e-03  # m / s^3 / sqrt(Hz)

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not (np.isfinite(v) and 0.0 <= v <= 1.0):
                raise ImuError(f"ImuNoise.{k}: expected a number in [0, 1], got {v!r}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class ImuSamples:
    t: np.ndarray  # (n,) seconds
    gyro: np.ndarray  # (n, 3) rad/s, body frame
    accel: np.ndarray  # (n, 3) m/s^2, body frame
    bias_gyro: np.ndarray  # (n, 3) the bias contained in gyro (0 for ideal samples)
    bias_accel: np.ndarray  # (n, 3)

    @property
    def rate_hz(self) -> float:
        return float((len(self.t) - 1) / (self.t[-1] - self.t[0]))


def sample_times(t_start: float, t_end: float, rate_hz: float) -> np.ndarray:
    """``t_start + j / rate`` up to ``t_end``; the rate must put a sample on every frame of a
    constant-fps drive, which the caller checks (:func:`check_rate`)."""
    n = int(np.floor((t_end - t_start) * rate_hz + 1e-6))
    return t_start + np.arange(n + 1) / rate_hz


def check_rate(timestamps: np.ndarray, rate_hz: float) -> None:
    """Every frame time must be an IMU sample time (an even multiple: the RK4 check steps two)."""
    steps = (np.asarray(timestamps) - timestamps[0]) * rate_hz
    if not (np.isfinite(rate_hz) and 1.0 <= rate_hz <= 10000.0):
        raise ImuError(f"rate_hz: expected a number in [1, 10000], got {rate_hz!r}")
    if np.any(np.abs(steps - np.round(steps)) > 1e-6) or np.any(np.round(steps).astype(np.int64) % 2):
        raise ImuError(
            f"rate_hz: {rate_hz:g} Hz does not put an even number of IMU samples between frames "
            f"(frame steps {np.unique(np.round(np.diff(timestamps), 9))} s)"
        )


def ideal_imu(traj: SmoothTrajectory, rate_hz: float) -> ImuSamples:
    t = sample_times(traj.t_start, traj.t_end, rate_hz)
    z = np.zeros((len(t), 3))
    return ImuSamples(t, traj.angular_velocity(t), traj.specific_force(t), z, z.copy())


def add_noise(ideal: ImuSamples, noise: ImuNoise, seed: int) -> ImuSamples:
    """White noise + bias random walk (module docstring), all drawn from ``seed``."""
    rng = np.random.default_rng(int(seed))
    n = len(ideal.t)
    dt = 1.0 / ideal.rate_hz

    def walk(sigma: float) -> np.ndarray:
        steps = sigma * np.sqrt(dt) * rng.standard_normal((n, 3))
        steps[0] = 0.0  # the bias starts at 0
        return np.cumsum(steps, axis=0)

    bg = walk(noise.gyroscope_random_walk)
    ba = walk(noise.accelerometer_random_walk)
    wg = noise.gyroscope_noise_density / np.sqrt(dt) * rng.standard_normal((n, 3))
    wa = noise.accelerometer_noise_density / np.sqrt(dt) * rng.standard_normal((n, 3))
    return ImuSamples(ideal.t, ideal.gyro + bg + wg, ideal.accel + ba + wa, bg, ba)


# ----------------------------------------------------------------------------- integration


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (w, x, y, z) quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _qrot(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q[1], q[2], q[3], q[0]
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def _deriv(y: tuple, w: np.ndarray, f: np.ndarray) -> tuple:
    p, v, q = y
    return v, _qrot(q) @ f + G_WORLD, 0.5 * _qmul(q, np.r_[0.0, w])


def _axpy(y: tuple, h: float, k: tuple) -> tuple:
    return tuple(a + h * b for a, b in zip(y, k))


def integrate(imu: ImuSamples, p0: np.ndarray, v0: np.ndarray, R0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dead-reckon (p, R) at the even-indexed samples from the state at ``imu.t[0]``.

    Returns sample times (m,) and T_world_body (m, 4, 4)."""
    q = Rotation.from_matrix(R0).as_quat()
    y = (np.asarray(p0, float), np.asarray(v0, float), np.r_[q[3], q[:3]])
    idx = np.arange(0, len(imu.t), 2)
    out = np.tile(np.eye(4), (len(idx), 1, 1))
    out[0, :3, :3], out[0, :3, 3] = R0, p0
    for n, j in enumerate(idx[:-1]):
        h = imu.t[j + 2] - imu.t[j]
        k1 = _deriv(y, imu.gyro[j], imu.accel[j])
        k2 = _deriv(_axpy(y, h / 2, k1), imu.gyro[j + 1], imu.accel[j + 1])
        k3 = _deriv(_axpy(y, h / 2, k2), imu.gyro[j + 1], imu.accel[j + 1])
        k4 = _deriv(_axpy(y, h, k3), imu.gyro[j + 2], imu.accel[j + 2])
        p, v, q = (a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4))
        y = (p, v, q / np.linalg.norm(q))
        out[n + 1, :3, :3], out[n + 1, :3, 3] = _qrot(y[2]), y[0]
    return imu.t[idx], out


def consistency(traj: SmoothTrajectory, imu: ImuSamples) -> dict:
    """Integrate ``imu`` from the first GT state; errors against the frame poses."""
    v0 = traj.position(np.array([traj.t_start]), 1)[0]
    t, T = integrate(imu, traj.poses[0, :3, 3], v0, traj.poses[0, :3, :3])
    k = np.searchsorted(t, traj.t - 1e-9)
    if np.any(np.abs(t[np.minimum(k, len(t) - 1)] - traj.t) > 1e-9):
        raise ImuError("frame times are not IMU sample times (see check_rate)")
    est = T[k]
    dp = np.linalg.norm(est[:, :3, 3] - traj.poses[:, :3, 3], axis=1)
    # |log(R_est^T R_gt)| through quaternions: arccos of the trace has no digits below 1e-8 rad
    rel = np.einsum("nji,njk->nik", est[:, :3, :3], traj.poses[:, :3, :3])
    dr = np.degrees(Rotation.from_matrix(rel).magnitude())
    return {
        "rate_hz": imu.rate_hz,
        "duration_s": traj.t_end - traj.t_start,
        "n_frames": int(len(traj.t)),
        "max_position_error_m": float(dp.max()),
        "final_position_error_m": float(dp[-1]),
        "max_rotation_error_deg": float(dr.max()),
        "final_rotation_error_deg": float(dr[-1]),
    }


def min_forward_speed(traj: SmoothTrajectory, rate_hz: float = 1000.0) -> float:
    """Least velocity along the body's forward (+z) axis between frames: negative when the
    model rolls backwards (overshoot at a stop); a check of the motion model, not used by it."""
    t = sample_times(traj.t_start, traj.t_end, rate_hz)
    v = traj.position(t, 1)
    fwd = traj.rotation(t)[:, :, 2]
    return float(np.min(np.einsum("ni,ni->n", v, fwd)))
