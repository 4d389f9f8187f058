"""Exact 2D line ground truth: project 3D feature edges into a rendered view.

Visibility rule (what :func:`project_lines` keeps)
--------------------------------------------------
For every 3D segment ``P(t) = P0 + t (P1 - P0)``, ``t`` in [0, 1] (world frame at the
frame's time, see ``World.lines_at``):

1. **Back-face test.** The edge can only be seen if at least one adjacent face looks
   at the camera centre ``c``: ``n . (c - P0) > 0`` for one of the two rows of
   ``LineSet.normals`` (a boundary edge stores its one face twice). An edge whose
   normals are both zero (unknown) passes. This removes the hidden edges of a box
   exactly, which a depth test alone cannot do at the silhouette.
2. **Frustum clipping.** The segment is clipped analytically (Liang-Barsky in the
   camera frame) against the near plane ``z >= near_m`` and the four image borders
   ``-0.5 <= u <= W - 0.5``, ``-0.5 <= v <= H - 0.5`` (OpenCV pixel convention, see
   :mod:`plvo_bench.conventions`). Clipped endpoints are therefore exact too.
3. **Dense sampling.** The clipped segment is sampled uniformly *in the image* every
   ``step_px`` pixels (default 0.5); the 3D parameter and z of each sample follow
   from perspective-correct interpolation (1/z is linear in the image), so no sample
   is approximated.
4. **Depth test.** A sample at depth ``z`` is visible when
   ``z <= D * (1 + depth_rel_tol) + depth_abs_tol``, where ``D`` is the *largest*
   z-depth over the ``(2r+1) x (2r+1)`` pixel neighbourhood (r = ``neighbourhood_px``,
   default 1, i.e. 3x3) of the sample's nearest pixel centre, with sky (depth 0)
   counting as infinitely far. The maximum keeps silhouette edges (one side of the
   edge sees the background) and crease edges (the buffer holds the edge's own
   surface) while a line behind a building (every neighbour is nearer) is removed.
   Consequences worth knowing: occluders thinner than ``2r`` pixels do not hide a
   line, and a line passing behind an occluder stays visible for up to ``r`` pixels
   past the occluder's silhouette.
5. **Runs.** Invisible gaps shorter than ``fill_gap_px`` between visible samples are
   closed (aliasing of the depth buffer at grazing angles); the maximal visible runs
   become pieces. Inner piece ends lie halfway between the last visible and the first
   hidden sample (error <= step_px / 2); ends at the clipped segment ends are exact.
   Pieces shorter than ``min_length_px`` are dropped; by default that is
   :func:`gt_min_length_px`, the one length rule of the GT (below).

Length rule
-----------
A piece is kept when it is at least ``MIN_LENGTH_FRAC`` (1/80) of the image diagonal long:
10 px at 640x480, 5 px at 320x240, 1.5 px at 96x72, 9.05 px at 512x512. A fixed pixel cut
would delete whole structures at small sizes (at 96x72 every edge of a crosswalk stripe is
3-6 px) and, once the labels are rescaled (the SOLD2 export), would cut at a length that has
nothing to do with the export's own threshold. The rule scales with the image, so a
rescaled GT is exactly as complete as one projected at the new size: an isotropic rescale by
``s`` maps the cut ``f * d`` to ``f * d * s``, the rule at the new size. Every consumer that
rescales (``plvo_bench.dataset.export_sold2``) applies the same function at its size.

Every piece keeps the ``line_id`` of its 3D line and its parameter range ``t_range``
on that line, so stereo and temporal correspondences between pieces are exact (see
:func:`plvo_bench.gt.correspondences.gt_line_matches`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter

from ..conventions import Intrinsics, invert, transform
from ..world.types import LineSet

MIN_LENGTH_FRAC = 1.0 / 80.0
"""Shortest GT piece, as a fraction of the image diagonal (the length rule in the module doc)."""


def gt_min_length_px(width: int, height: int) -> float:
    """The GT's minimum piece length (px) in a ``width`` x ``height`` image."""
    return float(MIN_LENGTH_FRAC * np.hypot(float(width), float(height)))


@dataclass
class Lines2D:
    """Visible 2D pieces of 3D lines in one image."""

    segments: np.ndarray  # (S, 4) float32 x1, y1, x2, y2 (OpenCV pixels)
    line_id: np.ndarray  # (S,) int64 id of the 3D line
    instance_id: np.ndarray  # (S,) int64 owning object's instance id
    endpoints3d: np.ndarray  # (S, 2, 3) float64 world coordinates of the piece ends
    t_range: np.ndarray  # (S, 2) float64 parameter range on the 3D line (0 = P0, 1 = P1)

    FIELDS = ("segments", "line_id", "instance_id", "endpoints3d", "t_range")
    # Canonical dtype and per-row shape of each field (what the dataset stores).
    SCHEMA = {
        "segments": (np.float32, (4,)),
        "line_id": (np.int64, ()),
        "instance_id": (np.int64, ()),
        "endpoints3d": (np.float64, (2, 3)),
        "t_range": (np.float64, (2,)),
    }

    def __len__(self) -> int:
        return int(self.segments.shape[0])

    @staticmethod
    def empty() -> "Lines2D":
        return Lines2D(
            np.zeros((0, 4), np.float32),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros((0, 2, 3)),
            np.zeros((0, 2)),
        )

    def subset(self, mask: np.ndarray) -> "Lines2D":
        return Lines2D(*(getattr(self, f)[mask] for f in self.FIELDS))

    @staticmethod
    def concat(parts: "list[Lines2D]") -> "Lines2D":
        if not parts:
            return Lines2D.empty()
        return Lines2D(*(np.concatenate([getattr(p, f) for p in parts]) for f in Lines2D.FIELDS))

    @property
    def silhouette(self) -> np.ndarray:
        """(S,) bool: the piece is a per-frame silhouette (``plvo_bench.gt.silhouettes``),
        not a piece of a fixed 3D line; silhouette ids are negative, 3D line ids positive."""
        return np.asarray(self.line_id) < 0

    def fixed_lines(self) -> "Lines2D":
        """Only the pieces of fixed 3D lines: what cross-view line-id matching may use."""
        return self.subset(~self.silhouette)

    @property
    def lengths(self) -> np.ndarray:
        s = self.segments.astype(np.float64)
        return np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1])

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        return {prefix + f: np.asarray(getattr(self, f), dtype=self.SCHEMA[f][0]) for f in self.FIELDS}

    @staticmethod
    def from_arrays(arrays, prefix: str = "") -> "Lines2D":
        return Lines2D(*(np.asarray(arrays[prefix + f]) for f in Lines2D.FIELDS))


def _clip_planes(intr: Intrinsics, near_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Half-spaces a . p + b >= 0 (camera frame) bounding the visible frustum."""
    fx, fy, cx, cy = intr.fx, intr.fy, intr.cx, intr.cy
    a = np.array(
        [
            [0.0, 0.0, 1.0],  # z >= near
            [fx, 0.0, cx + 0.5],  # u >= -0.5
            [-fx, 0.0, intr.width - 0.5 - cx],  # u <= W - 0.5
            [0.0, fy, cy + 0.5],  # v >= -0.5
            [0.0, -fy, intr.height - 0.5 - cy],  # v <= H - 0.5
        ]
    )
    b = np.array([-near_m, 0.0, 0.0, 0.0, 0.0])
    return a, b


def clip_to_frustum(p0: np.ndarray, p1: np.ndarray, intr: Intrinsics, near_m: float):
    """Liang-Barsky clipping of camera-frame segments; returns (t_lo, t_hi, keep)."""
    a, b = _clip_planes(intr, near_m)
    f0 = p0 @ a.T + b  # (L, 5)
    f1 = p1 @ a.T + b
    t_lo = np.zeros(len(p0))
    t_hi = np.ones(len(p0))
    keep = ~np.any((f0 < 0) & (f1 < 0), axis=1)
    crossing = (f0 < 0) != (f1 < 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        tc = np.where(crossing, f0 / (f0 - f1), 0.0)
    enter = crossing & (f0 < 0)
    leave = crossing & (f0 >= 0)
    t_lo = np.max(np.where(enter, tc, 0.0), axis=1, initial=0.0)
    t_hi = np.min(np.where(leave, tc, 1.0), axis=1, initial=1.0)
    keep &= t_hi > t_lo
    return t_lo, t_hi, keep


def front_facing(lines: LineSet, cam_centre: np.ndarray) -> np.ndarray:
    """True for edges with at least one adjacent face looking at the camera."""
    n = lines.normals  # (L, 2, 3)
    to_cam = cam_centre[None, :] - lines.endpoints[:, 0, :]
    facing = np.einsum("lkj,lj->lk", n, to_cam) > 0
    unknown = np.all(np.abs(n) < 1e-12, axis=(1, 2))
    return facing.any(axis=1) | unknown


def _visibility_depth(depth: np.ndarray, radius: int) -> np.ndarray:
    d = np.where(depth > 0, depth.astype(np.float64), np.inf)
    if radius <= 0:
        return d
    return maximum_filter(d, size=2 * radius + 1, mode="nearest")


def _runs(group: np.ndarray, value: np.ndarray):
    """Run-length encoding over a flat array split by group: (start, end_incl, value)."""
    n = len(value)
    brk = np.ones(n, bool)
    brk[1:] = (group[1:] != group[:-1]) | (value[1:] != value[:-1])
    starts = np.flatnonzero(brk)
    ends = np.append(starts[1:] - 1, n - 1)
    return starts, ends, value[starts]


def project_lines(
    lines: LineSet,
    intr: Intrinsics,
    T_world_cam: np.ndarray,
    depth: np.ndarray,
    *,
    min_length_px: float | None = None,
    step_px: float = 0.5,
    near_m: float = 0.05,
    depth_rel_tol: float = 0.02,
    depth_abs_tol: float = 0.05,
    neighbourhood_px: int = 1,
    fill_gap_px: float = 1.0,
) -> Lines2D:
    """Visible 2D pieces of ``lines`` in a camera (rule in the module docstring).

    ``depth`` is the rendered (H, W) z-depth of the same view (0 = sky). ``min_length_px``
    None: :func:`gt_min_length_px` of the image.
    """
    H, W = intr.height, intr.width
    if min_length_px is None:
        min_length_px = gt_min_length_px(W, H)
    if depth.shape != (H, W):
        raise ValueError(f"project_lines: depth shape {depth.shape} != intrinsics {(H, W)}")
    if len(lines) == 0:
        return Lines2D.empty()
    T_world_cam = np.asarray(T_world_cam, dtype=np.float64)

    # 1. back faces, 2. frustum.
    keep = front_facing(lines, T_world_cam[:3, 3])
    T_cam_world = invert(T_world_cam)
    p0 = transform(T_cam_world, lines.endpoints[:, 0])
    p1 = transform(T_cam_world, lines.endpoints[:, 1])
    t_lo, t_hi, in_view = clip_to_frustum(p0, p1, intr, near_m)
    idx = np.flatnonzero(keep & in_view)
    if len(idx) == 0:
        return Lines2D.empty()
    t_lo, t_hi = t_lo[idx], t_hi[idx]
    d = p1[idx] - p0[idx]
    # Unclipped ends keep the exact transformed endpoint (no t * d round-off).
    a3 = np.where((t_lo > 0)[:, None], p0[idx] + t_lo[:, None] * d, p0[idx])
    b3 = np.where((t_hi < 1)[:, None], p0[idx] + t_hi[:, None] * d, p1[idx])
    uva, za = intr.project(a3)
    uvb, zb = intr.project(b3)

    # 3. dense samples, uniform in the image.
    len_px = np.linalg.norm(uvb - uva, axis=1)
    n = np.maximum(np.ceil(len_px / step_px).astype(np.int64), 1) + 1
    li = np.repeat(np.arange(len(idx)), n)
    first = np.cumsum(n) - n
    k = np.arange(len(li)) - first[li]
    s = k / (n[li] - 1).astype(np.float64)
    uv = uva[li] + s[:, None] * (uvb - uva)[li]
    z = za[li] * zb[li] / ((1.0 - s) * zb[li] + s * za[li])

    # 4. depth test.
    dvis = _visibility_depth(depth, neighbourhood_px)
    col = np.clip(np.floor(uv[:, 0] + 0.5).astype(np.int64), 0, W - 1)
    row = np.clip(np.floor(uv[:, 1] + 0.5).astype(np.int64), 0, H - 1)
    vis = z <= dvis[row, col] * (1.0 + depth_rel_tol) + depth_abs_tol

    # 5. runs: close short inner gaps, then keep visible runs.
    starts, ends, val = _runs(li, vis)
    if fill_gap_px > 0 and len(starts) > 2:
        step_line = len_px / (n - 1)
        gap_px = (ends - starts + 1) * step_line[li[starts]]
        inner = np.zeros(len(starts), bool)
        inner[1:-1] = (li[starts[1:-1]] == li[starts[:-2]]) & (li[starts[1:-1]] == li[starts[2:]])
        fill = inner & ~val & (gap_px < fill_gap_px)
        if fill.any():
            vis = vis.copy()
            vis[np.repeat(fill, ends - starts + 1)] = True
            starts, ends, val = _runs(li, vis)
    starts, ends = starts[val], ends[val]
    if len(starts) == 0:
        return Lines2D.empty()
    run_line = li[starts]
    ks, ke, nl = k[starts], k[ends], n[run_line]
    # Inner ends halfway to the first hidden sample; clipped ends exact.
    s0 = np.where(ks == 0, 0.0, (ks - 0.5) / (nl - 1))
    s1 = np.where(ke == nl - 1, 1.0, (ke + 0.5) / (nl - 1))

    ua, ub = uva[run_line], uvb[run_line]
    seg_a = np.where((s0 == 0)[:, None], ua, ua + s0[:, None] * (ub - ua))
    seg_b = np.where((s1 == 1)[:, None], ub, ua + s1[:, None] * (ub - ua))
    length = np.linalg.norm(seg_b - seg_a, axis=1)
    ok = length >= min_length_px
    if not ok.any():
        return Lines2D.empty()
    run_line, s0, s1, seg_a, seg_b = run_line[ok], s0[ok], s1[ok], seg_a[ok], seg_b[ok]

    # Image parameter -> 3D parameter (perspective-correct), then onto the full line.
    zar, zbr = za[run_line], zb[run_line]
    tl0 = s0 * zar / ((1.0 - s0) * zbr + s0 * zar)
    tl1 = s1 * zar / ((1.0 - s1) * zbr + s1 * zar)
    tlo, thi = t_lo[run_line], t_hi[run_line]
    t0 = tlo + tl0 * (thi - tlo)
    t1 = tlo + tl1 * (thi - tlo)
    gi = idx[run_line]
    e0, e1 = lines.endpoints[gi, 0], lines.endpoints[gi, 1]
    ep3 = np.stack([e0 + t0[:, None] * (e1 - e0), e0 + t1[:, None] * (e1 - e0)], axis=1)
    ep3[t0 == 0, 0] = e0[t0 == 0]
    ep3[t1 == 1, 1] = e1[t1 == 1]
    return Lines2D(
        segments=np.concatenate([seg_a, seg_b], axis=1).astype(np.float32),
        line_id=lines.line_id[gi].astype(np.int64),
        instance_id=lines.instance_id[gi].astype(np.int64),
        endpoints3d=ep3,
        t_range=np.stack([t0, t1], axis=1),
    )
