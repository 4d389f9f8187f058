"""Camera motion inside one frame: exposure-linked motion blur and a rolling shutter.

Timing model (every time is drive time in seconds):

* A frame's timestamp ``t`` is the time its ground truth (pose, depth, lines) refers to.
  Every exposure is **centred** on it: a global-shutter frame integrates light over
  ``[t - e/2, t + e/2]`` for the exposure time ``e`` the auto-exposure chose, so the GT is
  the same in every condition of a drive whatever its exposure.
* A rolling shutter reads row ``r`` (``0`` = top) ``readout_s`` / ``H`` after row ``r - 1``;
  the rows are centred on the middle of the frame: row ``r`` integrates over
  ``[t_r - e/2, t_r + e/2]`` with ``t_r = t + ((r + 0.5) / H - 0.5) * readout_s``. The image
  as a whole is then centred on ``t`` too, and each row's exact pose is
  ``drive.pose_at(t_r)`` (:meth:`Shutter.row_times` is the per-frame row-time table).
* The frame's *span* is the union of all rows' exposures, ``[t - (e + readout)/2,
  t + (e + readout)/2]``. The renderer places the sensor at the exact pose of the span's
  start, ``T0``, and the camera moves over the span with the constant twist of
  ``T0^-1 T1`` (``T1``: exact pose at the span's end): ``T(u) = T0 exp(u xi)``, ``u`` in
  [0, 1]. A constant twist (constant body-frame linear and angular velocity) is a screw
  motion: exact for a car on a circular arc at constant speed, first order otherwise.
  :func:`twist_model_error` measures its error against the planner's exact poses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from ..conventions import Intrinsics, invert
from .camera_model import AutoExposureLoop, Exposure

PoseFn = Callable[[float], np.ndarray]  # drive time -> T_world_cam (OpenCV frame)
BLUR_MODES = ("auto", "on", "off")


@dataclass(frozen=True)
class Shutter:
    """When one frame's pixels collect light (see module docstring)."""

    t_frame: float
    exposure_s: float = 0.0  # 0: an instant (no blur)
    readout_s: float = 0.0  # 0: global shutter

    @property
    def span_s(self) -> float:
        return float(self.exposure_s + self.readout_s)

    @property
    def moving(self) -> bool:
        """True when the frame's pixels see more than one instant."""
        return self.span_s > 0.0

    @property
    def start_s(self) -> float:
        return float(self.t_frame - 0.5 * self.span_s)

    @property
    def end_s(self) -> float:
        return float(self.t_frame + 0.5 * self.span_s)

    def row_times(self, height: int) -> np.ndarray:
        """(H,) centre time of each row's exposure (all ``t_frame`` for a global shutter)."""
        r = (np.arange(int(height)) + 0.5) / int(height) - 0.5
        return self.t_frame + r * self.readout_s

    def time_of(self, u: np.ndarray | float) -> np.ndarray:
        """Normalised span time ``u`` in [0, 1] -> drive time."""
        return self.start_s + np.asarray(u, float) * self.span_s


def row_poses(pose_at: PoseFn, shutter: Shutter, height: int) -> np.ndarray:
    """(H, 4, 4) exact camera pose at each row's exposure centre (the rolling-shutter GT)."""
    return np.stack([np.asarray(pose_at(float(t))) for t in shutter.row_times(height)])


# ----------------------------------------------------------------------------- SE(3)


def _hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    """V(w) of the SE(3) exponential: translation = V(w) nu."""
    th = float(np.linalg.norm(w))
    W = _hat(w)
    if th < 1e-6:
        return np.eye(3) + 0.5 * W + W @ W / 6.0
    return np.eye(3) + (1 - math.cos(th)) / th**2 * W + (th - math.sin(th)) / th**3 * (W @ W)


def se3_log(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Twist (omega, nu) with ``exp([omega, nu]) = T`` (body frame of ``T``'s parent)."""
    omega = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    nu = np.linalg.solve(_left_jacobian(omega), T[:3, 3])
    return omega, nu


def se3_exp(omega: np.ndarray, nu: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(omega).as_matrix()
    T[:3, 3] = _left_jacobian(np.asarray(omega, float)) @ np.asarray(nu, float)
    return T


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, u: float) -> np.ndarray:
    """``T0 exp(u log(T0^-1 T1))``: the constant-twist pose at ``u`` in [0, 1]."""
    omega, nu = se3_log(invert(T0) @ T1)
    return T0 @ se3_exp(u * omega, u * nu)


@dataclass(frozen=True)
class RayMotion:
    """What ``plvo_path`` needs to move one camera's rays (integrator.set_motion).

    World-frame twist of the span: the rotation vector ``omega`` and ``nu`` with
    ``T(u) R0^T = exp(u [omega])`` and ``centre(u) = c0 + V(u omega) u nu``; ``y_axis`` /
    ``z_axis``: the camera's OpenCV down / forward axes at ``T0`` (a ray's film row);
    ``u = ray.time * time_scale + row / H * row_scale``.
    """

    centre: np.ndarray
    omega: np.ndarray
    nu: np.ndarray
    y_axis: np.ndarray
    z_axis: np.ndarray
    time_scale: float
    row_scale: float
    fy: float
    cy: float
    height: int

    @staticmethod
    def between(T0: np.ndarray, T1: np.ndarray, shutter: Shutter, K: Intrinsics) -> "RayMotion":
        omega_b, nu_b = se3_log(invert(T0) @ T1)
        R0 = T0[:3, :3]
        span = shutter.span_s
        return RayMotion(
            centre=T0[:3, 3].copy(),
            omega=R0 @ omega_b,
            nu=R0 @ nu_b,
            y_axis=R0[:, 1].copy(),
            z_axis=R0[:, 2].copy(),
            time_scale=shutter.exposure_s / span,
            row_scale=shutter.readout_s / span,
            fy=float(K.fy),
            cy=float(K.cy),
            height=int(K.height),
        )


def twist_model_error(pose_fn: PoseFn, shutter: Shutter, samples: int = 9) -> tuple[float, float]:
    """Largest (position m, rotation rad) gap between the constant-twist pose and the exact
    pose over the frame's span, at ``samples`` evenly spaced times."""
    T0, T1 = pose_fn(shutter.start_s), pose_fn(shutter.end_s)
    dp, dr = 0.0, 0.0
    for u in np.linspace(0.0, 1.0, samples):
        Ti, Te = interpolate_pose(T0, T1, float(u)), pose_fn(float(shutter.time_of(u)))
        dp = max(dp, float(np.linalg.norm(Ti[:3, 3] - Te[:3, 3])))
        dr = max(dr, float(np.linalg.norm(Rotation.from_matrix(Ti[:3, :3].T @ Te[:3, :3]).as_rotvec())))
    return dp, dr


# ----------------------------------------------------------------------------- blur prediction


def predicted_image_motion(depth: np.ndarray, K: Intrinsics, T_ref: np.ndarray, T0: np.ndarray, T1: np.ndarray):
    """(H, W) pixel displacement of the static scene point seen at each pixel (z-depth
    ``depth`` at pose ``T_ref``) between poses ``T0`` and ``T1``. Depth 0 (sky) counts as
    infinitely far: only the rotation moves it."""
    uv = K.pixel_grid().reshape(-1, 2)
    z = np.asarray(depth, np.float64).reshape(-1)
    ray = K.unproject(uv, np.ones(len(uv)))  # z = 1
    far = z <= 0
    p_ref = ray * np.where(far, 1.0, z)[:, None]
    moved = []
    for T in (T0, T1):
        M = invert(T) @ T_ref
        # a point at infinity moves by the rotation only (homogeneous w = 0)
        q = p_ref @ M[:3, :3].T + np.where(far, 0.0, 1.0)[:, None] * M[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            moved.append(np.stack([K.fx * q[:, 0] / q[:, 2], K.fy * q[:, 1] / q[:, 2]], axis=1))
    d = np.linalg.norm(moved[1] - moved[0], axis=1)
    return np.where(np.isfinite(d), d, 0.0).reshape(np.shape(depth))


@dataclass(frozen=True)
class BlurDecision:
    enabled: bool
    median_px: float  # predicted median image motion over the exposure (full-resolution px)
    reason: str


def decide_blur(mode: str, threshold_px: float, motion_px: np.ndarray | None) -> BlurDecision:
    """``on`` / ``off`` as asked; ``auto``: on when the median predicted image motion over
    the exposure exceeds ``threshold_px`` (without a prediction, e.g. with Mitsuba's
    integrators that write no depth, ``auto`` stays off)."""
    if mode not in BLUR_MODES:
        raise ValueError(f"motion_blur must be one of {BLUR_MODES}, got {mode!r}")
    med = float(np.median(motion_px)) if motion_px is not None and np.size(motion_px) else float("nan")
    if mode != "auto":
        return BlurDecision(mode == "on", med, mode)
    if not np.isfinite(med):
        return BlurDecision(False, med, "auto: no depth to predict the blur")
    on = med > threshold_px
    return BlurDecision(on, med, f"auto: median {med:.3f} px {'>' if on else '<='} {threshold_px} px")


# ----------------------------------------------------------------------------- the record


@dataclass
class FrameExposure:
    """When and how one frame was exposed: one row per frame in the manifest."""

    frame: int
    timestamp_s: float  # the GT time; every exposure is centred on it
    exposure_s: float  # exposure time of every row
    gain: float
    readout_s: float  # rolling-shutter readout (0: global shutter)
    motion_blur: bool  # True: the exposure was integrated over time (not an instant)
    predicted_blur_px: float  # median predicted image motion over the exposure (NaN: none)
    metered_log_average: float  # this frame's metering-pass luminance (feeds later frames' AE)
    height: int = field(default=0, repr=False)

    @property
    def shutter(self) -> Shutter:
        """The shutter the renderer used (an instant unless blurred or rolling)."""
        return Shutter(self.timestamp_s, self.exposure_s if self.motion_blur else 0.0, self.readout_s)

    @property
    def exposure(self) -> Exposure:
        """For ``camera_model.apply_camera_model`` (both cameras of the pair)."""
        return Exposure(self.exposure_s, self.gain)

    @property
    def exposure_start_s(self) -> float:
        """Start of the exposure (of the middle row under a rolling shutter)."""
        return float(self.timestamp_s - 0.5 * self.exposure_s)

    def to_dict(self) -> dict:
        d = {
            "frame": int(self.frame),
            "timestamp_s": float(self.timestamp_s),
            "exposure_start_s": self.exposure_start_s,
            "exposure_s": float(self.exposure_s),
            "gain": float(self.gain),
            "readout_s": float(self.readout_s),
            "motion_blur": bool(self.motion_blur),
            "predicted_blur_px": None if not np.isfinite(self.predicted_blur_px) else float(self.predicted_blur_px),
            "metered_log_average": float(self.metered_log_average),
        }
        if self.readout_s > 0 and self.height > 0:
            # exposure start of every row (row r's exposure is [start_r, start_r + exposure_s])
            d["row_start_s"] = (self.shutter.row_times(self.height) - 0.5 * self.exposure_s).tolist()
        return d


# ----------------------------------------------------------------------------- one frame's plan


def plan_frame(
    k: int,
    t: float,
    pose_at: PoseFn,
    readings: dict,
    loop,
    cond,
    *,
    readout_s: float = 0.0,
    width: int,
    height: int,
    blur_supported: bool = True,
) -> FrameExposure:
    """Exposure, gain and shutter of frame ``k`` (timestamp ``t``), decided before it renders.

    ``readings``: frame index -> ``renderer.MeterReading``; it must hold ``loop.history(k)``
    (the auto-exposure loop, ``camera_model.AutoExposureLoop``) and ``k`` itself (its depth
    predicts the blur; its luminance is recorded for later frames). ``cond``: the condition
    (``motion_blur``, ``motion_blur_threshold_px`` and the camera-model keys).
    """
    if cond.motion_blur == "on" and not blur_supported:
        raise ValueError("motion_blur = 'on' needs render.integrator = 'plvo' (it moves the camera rays)")
    exp = loop.exposure(k, {j: r.log_average for j, r in readings.items()}, cond)
    own = readings[k]
    motion_px = None
    if own.depth is not None and blur_supported:
        half = 0.5 * exp.time_s
        T_ref, T0, T1 = pose_at(t), pose_at(t - half), pose_at(t + half)
        motion_px = predicted_image_motion(own.depth, own.intrinsics, T_ref, T0, T1) * (width / own.intrinsics.width)
    decision = decide_blur(cond.motion_blur if blur_supported else "off", cond.motion_blur_threshold_px, motion_px)
    return FrameExposure(
        frame=int(k),
        timestamp_s=float(t),
        exposure_s=exp.time_s,
        gain=exp.gain,
        readout_s=float(readout_s),
        motion_blur=decision.enabled,
        predicted_blur_px=decision.median_px,
        metered_log_average=float(own.log_average),
        height=int(height),
    )


class ExposurePlanner:
    """The drive's auto-exposure loop and shutter plan for one condition's renderer.

    ``plan(i)`` meters (once each, cached) the frames the loop needs for frame ``i`` and returns
    its :class:`FrameExposure`. Every reading is a pure function of its frame (seeded metering
    pass), so the plan of a frame is the same in a full render, a resumed one or a work unit
    that starts mid-drive (it meters ``AutoExposureLoop.window`` frames before its first).
    """

    def __init__(self, renderer, drive, cond, camera, fps: float):
        self.renderer, self.drive, self.cond, self.camera = renderer, drive, cond, camera
        self.loop = AutoExposureLoop(cond.auto_exposure_time_constant_s, 1.0 / float(fps))
        self.readings: dict = {}

    def reading(self, j: int):
        """Frame ``j``'s metering reading (metered once, then cached)."""
        if j not in self.readings:
            d = self.drive
            self.readings[j] = self.renderer.meter(float(d.timestamps[j]), d.T_world_left[j], frame_index=j)
        return self.readings[j]

    def plan(self, i: int) -> FrameExposure:
        for j in [*self.loop.history(i), i]:
            self.reading(j)
        # a long drive must not keep every frame's depth map: older frames are not needed
        # again by a job that moves forward (one that goes back meters them anew, identically)
        for j in [j for j in self.readings if j < i - self.loop.window]:
            del self.readings[j]
        return plan_frame(
            i,
            float(self.drive.timestamps[i]),
            self.drive.pose_at,
            self.readings,
            self.loop,
            self.cond,
            readout_s=self.camera.rolling_shutter_readout_s,
            width=self.camera.width,
            height=self.camera.height,
            blur_supported=self.renderer.supports_motion,
        )

    def manifest(self) -> dict:
        """The shutter model and loop settings, for the sequence manifest."""
        return {
            "model": "exposures centred on the frame timestamp; rolling-shutter rows centred on it too; "
            "camera motion over a frame's span as the constant twist between the exact poses at its ends",
            "auto_exposure_time_constant_s": self.loop.time_constant_s,
            "auto_exposure_window_frames": self.loop.window,
            "motion_blur": self.cond.motion_blur,
            "motion_blur_threshold_px": self.cond.motion_blur_threshold_px,
            "rolling_shutter_readout_s": self.camera.rolling_shutter_readout_s,
            "moving_actors_blurred": False,
        }
