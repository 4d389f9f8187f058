"""A tiny exact stereo world for the tests (numpy ray casting).

Textured (or uniform) rectangles in a street canyon; each view is ray-cast exactly
(pinhole, rectified pair from :class:`~plvo_bench.conventions.StereoRig`), textures are
sampled bilinearly with ``cv2.remap`` on 2x2 supersampled rays, so the only image error
is the texture resampling itself. Optionally one box moves with the camera (a "dynamic
object", flagged in ``dynamic_mask_left``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from plvo_bench.conventions import Intrinsics, StereoRig, look_at

SKY = 200.0


@dataclass
class Rect:
    origin: np.ndarray  # corner (3,)
    u: np.ndarray  # unit edge direction (3,)
    v: np.ndarray  # unit edge direction (3,), orthogonal to u
    size: tuple[float, float]  # extent along u, v (m)
    texture: object  # (Hv, Wu) float32 texture (texel rows along v), a constant, or f(a, b) -> values
    texel: float = 0.04  # metres per texel
    dynamic: bool = False


def _tex(rng: np.random.Generator, w_m: float, h_m: float, texel: float, windows: bool) -> np.ndarray:
    w, h = max(4, int(np.ceil(w_m / texel)) + 2), max(4, int(np.ceil(h_m / texel)) + 2)
    t = np.zeros((h, w), np.float32)
    for scale, amp in ((24, 60.0), (6, 45.0), (2, 35.0)):  # blobs at several scales -> corners at all levels
        n = rng.standard_normal((h // scale + 2, w // scale + 2)).astype(np.float32)
        t += amp * cv2.resize(n, (w, h), interpolation=cv2.INTER_CUBIC)
    t = cv2.GaussianBlur(t, (0, 0), 1.2) + 120.0
    if windows and w > 60 and h > 60:  # dark rectangles with sharp edges: straight lines in several directions
        for _ in range(max(1, int(w_m * h_m / 6))):
            x0, y0 = rng.integers(0, w - 20), rng.integers(0, h - 20)
            ww, hh = rng.integers(12, 40), rng.integers(15, 50)
            t[y0 : y0 + hh, x0 : x0 + ww] = rng.uniform(20, 70)
    return np.clip(t, 5, 250).astype(np.float32)


def _box(center, size, tex, texel=0.04, dynamic=False) -> list[Rect]:
    """Four sides and the top of an axis-aligned box standing on z = 0 (world z up)."""
    cx, cy = center[0], center[1]
    sx, sy, sz = size
    X, Y, Z = np.eye(3)
    o = np.array([cx - sx / 2, cy - sy / 2, 0.0])
    faces = [
        (o, X, Z, (sx, sz)),
        (o + sy * Y, X, Z, (sx, sz)),
        (o, Y, Z, (sy, sz)),
        (o + sx * X, Y, Z, (sy, sz)),
        (o + sz * Z, X, Y, (sx, sy)),
    ]
    out = []
    for _k, (org, u, v, sz2) in enumerate(faces):
        t = tex(sz2) if callable(tex) else tex
        out.append(Rect(org, u, v, sz2, t, texel, dynamic))
    return out


def street_world(seed: int = 0, textured: bool = True, dynamic_box: bool = False) -> list[Rect]:
    rng = np.random.default_rng(seed)
    X, Y, Z = np.eye(3)
    if textured:
        tex = lambda s: _tex(rng, s[0], s[1], 0.04, windows=True)  # noqa: E731
    else:
        shades = iter(rng.uniform(40, 170, size=200))
        tex = lambda s: float(next(shades))  # noqa: E731
    rects = [
        Rect(np.array([-5.0, -5, 0]), Y, Z, (70.0, 8.0), tex((70.0, 8.0))),
        Rect(np.array([5.0, -5, 0]), Y, Z, (70.0, 6.0), tex((70.0, 6.0))),
        Rect(np.array([-5.0, -5, 0]), X, Y, (10.0, 70.0), tex((10.0, 70.0)) if textured else 90.0),
        Rect(np.array([-5.0, 65, 0]), X, Z, (10.0, 10.0), tex((10.0, 10.0))),
    ]
    for c, s in [((-3.2, 9.0), (1.2, 1.5, 1.6)), ((3.0, 14.0), (1.5, 2.5, 2.2)), ((-2.5, 22.0), (2.0, 2.0, 3.0))]:
        rects += _box(c, s, tex)
    for y in (6.0, 12.0, 18.0, 26.0):  # thin poles: long vertical lines, few corners
        for x in (-4.2, 4.2):
            rects += _box((x, y), (0.15, 0.15, 4.0), tex)
    if dynamic_box:
        dtex = (lambda s: _tex(rng, s[0], s[1], 0.04, windows=True)) if textured else tex
        rects += _box((0.9, 5.0), (1.4, 1.2, 1.8), dtex, dynamic=True)
    return rects


def stripes(
    angle_deg: float, period: float = 1.6, width: float = 0.4, base: float = 80.0, amp: float = 90.0, edge: float = 0.01
):
    """Procedural parallel stripes on a plane (in-plane coordinates a, b in metres)."""
    ca, sa = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))

    def f(a, b):
        s = np.mod(-a * sa + b * ca, period)
        inside = np.clip((width / 2 - np.abs(s - width / 2)) / edge + 0.5, 0, 1)  # soft edges, no aliasing steps
        return (base + amp * inside).astype(np.float32)

    return f


def stripes_world() -> list[Rect]:
    """Texture-poor canyon: two huge walls, each with one family of parallel stripes, a plain sky.

    Straight stripe edges give many long lines in two non-parallel 3D directions (the pose
    is observable from lines alone) and, by design, almost no corners: point VO starves."""
    X, Y, Z = np.eye(3)
    return [
        Rect(np.array([-5.0, -20, -60]), Y, Z, (170.0, 200.0), stripes(50.0)),
        Rect(np.array([5.0, -20, -60]), Y, Z, (170.0, 200.0), stripes(-35.0, base=110.0, amp=-80.0)),
    ]


def render(
    rects: list[Rect], K: Intrinsics, T_world_cam: np.ndarray, offsets: dict[int, np.ndarray] | None = None, ss: int = 2
):
    """Ray-cast one view: (uint8 image (H, W), z-depth (H, W), dynamic mask (H, W))."""
    W, H = K.width, K.height
    o = (np.arange(ss) + 0.5) / ss - 0.5
    u = (np.arange(W)[:, None] + o[None]).ravel()
    v = (np.arange(H)[:, None] + o[None]).ravel()
    uu, vv = np.meshgrid(u, v)
    d_cam = np.stack([(uu - K.cx) / K.fx, (vv - K.cy) / K.fy, np.ones_like(uu)], -1)  # z = 1: t is z-depth
    R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d = d_cam @ R.T
    best_t = np.full(uu.shape, np.inf)
    img = np.full(uu.shape, SKY, np.float32)
    dyn = np.zeros(uu.shape, bool)
    Rcw, ccw = R.T, -R.T @ c  # world -> camera, for culling by the projected corners
    for k, r in enumerate(rects):
        org = r.origin + (offsets.get(k, 0.0) if offsets else 0.0)
        win = _window(org, r, Rcw, ccw, K, ss, uu.shape)
        if win is None:
            continue
        dd, bt = d[win], best_t[win]
        n = np.cross(r.u, r.v)
        den = dd @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((org - c) @ n) / den
        hit_ok = np.isfinite(t) & (t > 1e-3) & (t < bt)
        if not hit_ok.any():
            continue
        p = c + t[..., None] * dd - org
        a, b = p @ r.u, p @ r.v
        hit_ok &= (a >= 0) & (a <= r.size[0]) & (b >= 0) & (b <= r.size[1])
        if not hit_ok.any():
            continue
        bt[hit_ok] = t[hit_ok]
        best_t[win] = bt
        dyn[win] = np.where(hit_ok, r.dynamic, dyn[win])
        im = img[win]
        if callable(r.texture):
            im[hit_ok] = r.texture(a[hit_ok], b[hit_ok])
        elif np.isscalar(r.texture) or np.ndim(r.texture) == 0:
            im[hit_ok] = float(r.texture)
        else:
            im[hit_ok] = _sample(r.texture, a[hit_ok] / r.texel, b[hit_ok] / r.texel)
        img[win] = im
    shp = (H, ss, W, ss)
    image = img.reshape(shp).mean(axis=(1, 3))
    depth = np.where(np.isfinite(best_t), best_t, 0.0).reshape(shp)[:, ss // 2, :, ss // 2]
    dmask = dyn.reshape(shp).any(axis=(1, 3))
    return np.clip(np.rint(image), 0, 255).astype(np.uint8), depth, dmask


def _window(org, r: Rect, Rcw, ccw, K: Intrinsics, ss: int, shape):
    """Slice of the (supersampled) ray grid that can hit rectangle ``r``; None if it cannot."""
    corners = org + np.array([[0, 0], [1, 0], [0, 1], [1, 1]]) @ np.stack([r.size[0] * r.u, r.size[1] * r.v])
    pc = corners @ Rcw.T + ccw
    if np.all(pc[:, 2] <= 1e-3):
        return None
    if np.any(pc[:, 2] <= 1e-3):  # straddles the camera plane: no cheap bound
        return (slice(None), slice(None))
    uv = K.project(pc)[0]
    hs, ws = shape
    x0 = int(np.floor((uv[:, 0].min() + 0.5) * ss)) - 1
    x1 = int(np.ceil((uv[:, 0].max() + 0.5) * ss)) + 1
    y0 = int(np.floor((uv[:, 1].min() + 0.5) * ss)) - 1
    y1 = int(np.ceil((uv[:, 1].max() + 0.5) * ss)) + 1
    if x1 <= 0 or y1 <= 0 or x0 >= ws or y0 >= hs:
        return None
    return (slice(max(0, y0), min(hs, y1)), slice(max(0, x0), min(ws, x1)))


def _sample(tex: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    # cv2.remap wants maps below 32767 columns: lay the flat lookup out as rows of 1024
    n = len(x)
    m = -(-n // 1024) * 1024
    mx = np.zeros(m, np.float32)
    my = np.zeros(m, np.float32)
    mx[:n], my[:n] = x, y
    out = cv2.remap(tex, mx.reshape(-1, 1024), my.reshape(-1, 1024), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.ravel()[:n]


@dataclass
class SyntheticFrame:
    left: np.ndarray
    right: np.ndarray
    depth_left: np.ndarray
    dynamic_mask_left: np.ndarray
    T_world_left: np.ndarray


@dataclass
class SyntheticStereo:
    """A stereo source (see :mod:`.source`) over :func:`street_world`."""

    rig: StereoRig
    poses_left: np.ndarray  # (N, 4, 4)
    rects: list[Rect]
    timestamps: np.ndarray
    black_frames: tuple[int, ...] = ()
    dynamic_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/frame of dynamic rects
    _cache: dict = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(self.poses_left)

    def frame(self, i: int) -> SyntheticFrame:
        if i in self._cache:
            return self._cache[i]
        T = self.poses_left[i]
        off = {k: i * self.dynamic_velocity for k, r in enumerate(self.rects) if r.dynamic}
        K = self.rig.intrinsics
        left, depth, dyn = render(self.rects, K, T, off)
        right, _, _ = render(self.rects, K, self.rig.right_pose(T), off)
        if i in self.black_frames:
            left, right = np.zeros_like(left), np.zeros_like(right)
        f = SyntheticFrame(left, right, depth, dyn, T)
        self._cache[i] = f
        return f

    @property
    def path_length(self) -> float:
        p = self.poses_left[:, :3, 3]
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def make_sequence(
    n_frames: int = 8,
    width: int = 320,
    height: int = 240,
    hfov_deg: float = 70.0,
    baseline: float = 0.5,
    step_m: float = 0.35,
    seed: int = 0,
    textured: bool = True,
    dynamic_box: bool = False,
    scene: str | None = None,
    black_frames: tuple[int, ...] = (),
    fps: float = 10.0,
) -> SyntheticStereo:
    """A forward drive down the canyon with a gentle weave and yaw (known GT poses).

    ``scene``: None = :func:`street_world` (``textured`` picks textured or uniform faces),
    ``"stripes"`` = :func:`stripes_world` (texture-poor, lines only)."""
    K = Intrinsics.from_fov(width, height, hfov_deg)
    poses = []
    for i in range(n_frames):
        y = i * step_m
        x = 0.15 * np.sin(0.5 * i)
        yaw = np.radians(3.0) * np.sin(0.4 * i)
        eye = np.array([x, y, 1.5])
        target = eye + np.array([np.sin(yaw), np.cos(yaw), -0.03])
        poses.append(look_at(eye, target))
    vel = np.array([0.0, step_m, 0.0])
    world = stripes_world() if scene == "stripes" else street_world(seed, textured, dynamic_box)
    return SyntheticStereo(
        StereoRig(K, baseline), np.stack(poses), world, np.arange(n_frames) / fps, tuple(black_frames), vel
    )
