"""The one place that owns camera, pixel and frame conventions.

Every other module imports from here instead of re-deriving a convention.

World frame
    Right-handed, metres, **z up** (x east, y north). Ground plane is z = 0.

Camera frame (OpenCV)
    x right, y down, z forward (optical axis). A pose is ``T_world_cam``: the 4x4
    rigid transform that maps camera-frame points to world-frame points,
    ``p_world = T_world_cam @ p_cam``.

Mitsuba camera frame
    Mitsuba's sensors look along +z with +x **left** and +y **up**. The conversion
    happens exactly once, in :func:`mitsuba_to_world`, by flipping x and y.

Pixels
    OpenCV convention: integer coordinates are pixel *centres*; the image covers
    [-0.5, W - 0.5] x [-0.5, H - 0.5]. Mitsuba's film uses continuous coordinates in
    [0, W] with pixel centres at i + 0.5, hence ``cx = W / 2 - 0.5`` for a centred
    principal point.

Stereo rig
    Rectified pair; the right camera sits ``baseline`` metres along the left camera's
    +x axis, same orientation: ``T_left_right = [I | (b, 0, 0)]``. Disparity
    ``d = u_left - u_right = fx * b / z``.

Depth
    "depth" in this project is always **z-depth** (distance along the optical axis),
    never ray length. Invalid depth (sky / no hit) is 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

# Mitsuba camera axes expressed in OpenCV camera axes (and its own inverse).
CV_FROM_MITSUBA = np.diag([-1.0, -1.0, 1.0, 1.0])

# Luminance of the renderer's linear RGB: Rec. 709 / sRGB primaries, D65 white (the Y row of
# the RGB -> XYZ matrix). The one definition: camera model, line visibility and photometry
# (plvo_bench.render.photometry: Y x 683 lm/W) all weight RGB with it.
REC709_LUMA = (0.2126, 0.7152, 0.0722)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in the OpenCV pixel convention (no distortion)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> "Intrinsics":
        """Square pixels, centred principal point, horizontal field of view."""
        fx = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(width, height, fx, fx, width / 2.0 - 0.5, height / 2.0 - 0.5)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov_deg(self) -> float:
        return float(np.degrees(2.0 * np.arctan((self.width / 2.0) / self.fx)))

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """Same field of view at another resolution (pixel-centre aware)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            width, height, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5
        )

    def project(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame points (N, 3) -> pixels (N, 2) and z (N,). No clipping."""
        p = np.asarray(p_cam, dtype=np.float64)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * p[..., 0] / z + self.cx
            v = self.fy * p[..., 1] / z + self.cy
        return np.stack([u, v], axis=-1), z

    def unproject(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) with z-depth (N,) -> camera-frame points (N, 3)."""
        uv = np.asarray(uv, dtype=np.float64)
        z = np.asarray(z, dtype=np.float64)
        x = (uv[..., 0] - self.cx) / self.fx * z
        y = (uv[..., 1] - self.cy) / self.fy * z
        return np.stack([x, y, z], axis=-1)

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        u, v = uv[..., 0], uv[..., 1]
        return (
            (u >= -0.5 + margin)
            & (u <= self.width - 0.5 - margin)
            & (v >= -0.5 + margin)
            & (v <= self.height - 0.5 - margin)
        )

    def pixel_grid(self) -> np.ndarray:
        """(H, W, 2) pixel-centre coordinates (u, v)."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        return np.stack([u, v], axis=-1)

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}

    @classmethod
    def from_dict(cls, d: dict) -> "Intrinsics":
        return cls(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]))


@dataclass(frozen=True)
class StereoRig:
    intrinsics: Intrinsics
    baseline: float  # metres, right camera at +x of the left camera

    @property
    def T_left_right(self) -> np.ndarray:
        T = np.eye(4)
        T[0, 3] = self.baseline
        return T

    def right_pose(self, T_world_left: np.ndarray) -> np.ndarray:
        return T_world_left @ self.T_left_right

    def disparity_from_depth(self, z: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return np.where(z > 0, self.intrinsics.fx * self.baseline / np.maximum(z, 1e-12), 0.0)

    def depth_from_disparity(self, d: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return np.where(d > 0, self.intrinsics.fx * self.baseline / np.maximum(d, 1e-12), 0.0)


# ----------------------------------------------------------------------------- poses


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (cheaper and exacter than np.linalg.inv)."""
    R, t = T[:3, :3], T[:3, 3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ t
    return Ti


def transform(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to (..., 3) points."""
    p = np.asarray(p, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_cam (OpenCV frame) of a camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))  # right = forward x up (z-up world)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to the up vector")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # down
    return make_pose(np.stack([x, y, z], axis=1), eye)


def mitsuba_to_world(T_world_cam: np.ndarray) -> np.ndarray:
    """Mitsuba sensor ``to_world`` matrix for an OpenCV-frame camera pose."""
    return np.asarray(T_world_cam, dtype=np.float64) @ CV_FROM_MITSUBA


def world_from_mitsuba(to_world: np.ndarray) -> np.ndarray:
    """Inverse of :func:`mitsuba_to_world`."""
    return np.asarray(to_world, dtype=np.float64) @ CV_FROM_MITSUBA


def project_world(K_intr: Intrinsics, T_world_cam: np.ndarray, p_world: np.ndarray):
    """World points -> (pixels, z) in the camera with pose T_world_cam."""
    return K_intr.project(transform(invert(T_world_cam), p_world))


def rotation_angle_deg(R: np.ndarray) -> float:
    c = (np.trace(R[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


# ----------------------------------------------------------------------------- quaternions


def rotmat_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (x, y, z, w), w >= 0 (TUM order)."""
    q = Rotation.from_matrix(R[:3, :3]).as_quat()  # x, y, z, w
    return q if q[3] >= 0 else -q


def quat_xyzw_to_rotmat(q: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(np.asarray(q, dtype=np.float64)).as_matrix()
