"""Silhouette line GT of vertical cylinders (lamp and sign poles): a per-frame GT class.

A round pole has no 3D feature edge along its side (its mesh facets meet at 22.5 degrees,
below the crease angle of :mod:`plvo_bench.world.lines3d`), yet its outline is a strong,
straight image edge. That outline is *view-dependent*: it is the pair of generator lines
of the cylinder whose tangent plane contains the camera centre, so it moves over the
surface as the camera moves and is a different 3D line in every frame and in each camera
of the rig.

Geometry (exact, per camera centre ``c`` and cylinder of axis ``(x, y)``, radius ``r``,
heights ``z0..z1``): in the ground plane let ``d = (x, y) - c_xy``, ``rho = |d|``,
``u = d / rho`` and ``e = (-u_y, u_x)`` (``e`` points to the camera's left when it faces
the pole with the world's z up). The tangent points of the circle seen from ``c_xy`` are
``p = (x, y) + r (-cos(a) u +- sin(a) e)`` with ``cos(a) = r / rho``; they satisfy
``(p - axis) . (p - c) = 0``, so the vertical line through ``p`` lies in the tangent plane
whose normal ``(p - axis) / r`` is orthogonal to the ray from ``c`` (tested to 1e-12).
``+`` is the **left** silhouette (side 0), ``-`` the **right** one (side 1). A camera
within the radius (``rho <= r``) sees no silhouette.

Each generator (``z0`` to ``z1``, parameter 0 at the bottom) goes through the visibility
rule of :func:`plvo_bench.gt.lines2d.project_lines` like every 3D line, except the
back-face test (the tangent plane contains the camera centre, so both rows of its normals
are zero: "unknown", i.e. not culled): frustum clipping, the depth test against the GT depth
(the silhouette is on the surface, and the 3x3 maximum sees the background behind it, as
for a box's silhouette edge), the runs and the length rule. Occluders (a car, the sign
plate, the lamp arm) therefore split it exactly as they split a crease.

IDs: ``line_id = -(2 * instance_id + side)``, always negative, so a silhouette can never
collide with a 3D line id (``instance_id * 100000 + k >= 100000``) and
:attr:`plvo_bench.gt.lines2d.Lines2D.silhouette` is ``line_id < 0``. The id names the
object and side *in this frame only*: the same id in another frame or the other camera is
a different 3D line, so silhouettes are kept out of every cross-view use of line ids
(GT line correspondences, matcher labels, line triangulation metrics) and counted where
only the image matters (line detection, the SOLD2 export). ``endpoints3d`` hold this
frame's tangent points at the piece ends; ``t_range`` is the height fraction on the pole.

The rendered mesh is a 16-sided prism inscribed in the circle: its outline lies at most
``r (1 - cos(pi / 16)) = 0.019 r`` (1.5 mm for an 8 cm lamp pole) inside the exact
silhouette; ``tests/test_line_labels.py`` measures the agreement with the rendered
instance mask.
"""

from __future__ import annotations

import numpy as np

from ..conventions import Intrinsics
from ..world.types import Cylinder, LineSet
from .lines2d import Lines2D, project_lines

SIDES = ("left", "right")


def silhouette_id(instance_id: np.ndarray | int, side: np.ndarray | int) -> np.ndarray:
    """Per-frame id of a silhouette: ``-(2 * instance_id + side)`` (side 0 left, 1 right)."""
    return -(2 * np.asarray(instance_id, np.int64) + np.asarray(side, np.int64))


def decode_silhouette_id(line_id: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
    """``(instance_id, side)`` of silhouette ids (inverse of :func:`silhouette_id`)."""
    v = -np.asarray(line_id, np.int64)
    return v // 2, v % 2


def tangent_points(centre_xy: np.ndarray, radius: np.ndarray, cam_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangent points (C, 2, 2) [left, right] of circles seen from ``cam_xy``, and a (C,)
    mask of the circles the camera is outside of (the others have no tangent)."""
    centre_xy = np.asarray(centre_xy, np.float64).reshape(-1, 2)
    radius = np.asarray(radius, np.float64).reshape(-1)
    d = centre_xy - np.asarray(cam_xy, np.float64)[None, :2]
    rho = np.hypot(d[:, 0], d[:, 1])
    ok = rho > radius
    u = d / np.where(ok, rho, 1.0)[:, None]
    e = np.stack([-u[:, 1], u[:, 0]], axis=1)
    cos_a = np.where(ok, radius / np.where(ok, rho, 1.0), 1.0)
    sin_a = np.sqrt(np.clip(1.0 - cos_a**2, 0.0, None))
    back = centre_xy - (radius * cos_a)[:, None] * u
    side = (radius * sin_a)[:, None] * e
    return np.stack([back + side, back - side], axis=1), ok


def silhouette_lineset(cylinders: list[Cylinder], cam_centre: np.ndarray) -> LineSet:
    """The two silhouette generators of each cylinder seen from ``cam_centre`` (world frame),
    as a :class:`LineSet` with silhouette ids and zero ("unknown") normals."""
    if not cylinders:
        return LineSet.empty()
    xy = np.array([c.centre_xy for c in cylinders], np.float64)
    r = np.array([c.radius_m for c in cylinders], np.float64)
    z = np.array([(c.z0, c.z1) for c in cylinders], np.float64)
    inst = np.array([c.instance_id for c in cylinders], np.int64)
    tp, ok = tangent_points(xy, r, np.asarray(cam_centre, np.float64))
    tp, z, inst = tp[ok], z[ok], inst[ok]
    n = len(inst)
    # (n, 2 sides, 2 ends, 3)
    ep = np.empty((n, 2, 2, 3))
    ep[:, :, :, :2] = tp[:, :, None, :]
    ep[:, :, 0, 2] = z[:, None, 0]
    ep[:, :, 1, 2] = z[:, None, 1]
    side = np.tile(np.arange(2, dtype=np.int64), n)
    inst2 = np.repeat(inst, 2)
    return LineSet(silhouette_id(inst2, side), ep.reshape(-1, 2, 3), np.zeros((2 * n, 2, 3)), inst2)


def project_silhouettes(
    cylinders: list[Cylinder], intr: Intrinsics, T_world_cam: np.ndarray, depth: np.ndarray, **kw
) -> Lines2D:
    """Visible silhouette pieces of ``cylinders`` in one camera (rule in the module doc)."""
    T = np.asarray(T_world_cam, np.float64)
    return project_lines(silhouette_lineset(cylinders, T[:3, 3]), intr, T, depth, **kw)


def frame_lines(
    lines: LineSet,
    cylinders: list[Cylinder],
    intr: Intrinsics,
    T_world_cam: np.ndarray,
    depth: np.ndarray,
    *,
    silhouettes: bool = True,
    **kw,
) -> Lines2D:
    """All 2D line GT of one camera: the pieces of the 3D lines, then (``silhouettes``) the
    cylinder silhouettes; the same visibility and length rule for both."""
    parts = [project_lines(lines, intr, T_world_cam, depth, **kw)]
    if silhouettes:
        parts.append(project_silhouettes(cylinders, intr, T_world_cam, depth, **kw))
    return Lines2D.concat(parts)
