"""Plain data passed from the world layer to the renderer and the ground-truth layer.

Nothing here knows about Mitsuba. Geometry is numpy; poses follow
:mod:`plvo_bench.conventions` (world z up, ``T_world_obj`` maps object -> world).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Semantic classes; "dynamic" is a property of an object, not a class.
SEMANTICS = (
    "sky",
    "road",
    "sidewalk",
    "curb",
    "building",
    "window",
    "marking",
    "pole",
    "lamp",
    "sign",
    "bridge",
    "car",
    "pedestrian",
    "ground",
)


@dataclass
class Material:
    name: str
    color: tuple[float, float, float]  # linear RGB albedo in [0, 1]
    texture: str | None = None  # procedural texture kind (see world.textures) or None = untextured
    texture_scale_m: float = 1.0  # metres covered by one texture tile
    roughness: float | None = None  # None = Lambertian; else rough conductor-ish plastic
    emission: tuple[float, float, float] | None = None  # radiance when emissive
    emissive_in: tuple[str, ...] = ()  # condition kinds in which `emission` is on


@dataclass
class WorldObject:
    name: str  # unique; also the Mitsuba shape id
    instance_id: int  # >= 1 (0 is the sky / no hit)
    semantic: str  # one of SEMANTICS
    vertices: np.ndarray  # (V, 3) float64, object frame (== world frame for static objects)
    faces: np.ndarray  # (F, 3) int64
    material: str
    uv: np.ndarray | None = None  # (V, 2) texture coordinates (already scaled to tiles)
    actor: str | None = None  # name of the Actor moving it; None = static

    @property
    def dynamic(self) -> bool:
        return self.actor is not None


@dataclass
class LineSet:
    """3D line segments: mesh feature edges (creases, marking outlines).

    ``endpoints`` are in the owning object's frame (the world frame for static
    objects). ``normals`` are the unit normals of the (up to two) faces adjacent to
    the edge, used for exact back-face culling of hidden edges; for a boundary edge
    both rows hold the one face's normal.
    """

    line_id: np.ndarray  # (L,) int64, unique and stable for a given seed
    endpoints: np.ndarray  # (L, 2, 3) float64
    normals: np.ndarray  # (L, 2, 3) float64
    instance_id: np.ndarray  # (L,) int64 owning object's instance id

    def __len__(self) -> int:
        return int(self.line_id.shape[0])

    @staticmethod
    def empty() -> "LineSet":
        return LineSet(np.zeros(0, np.int64), np.zeros((0, 2, 3)), np.zeros((0, 2, 3)), np.zeros(0, np.int64))

    def subset(self, mask: np.ndarray) -> "LineSet":
        return LineSet(self.line_id[mask], self.endpoints[mask], self.normals[mask], self.instance_id[mask])


@dataclass(frozen=True)
class Cylinder:
    """A static vertical round pole, kept as exact geometry for its silhouette GT.

    The mesh renders it as a 16-sided prism whose vertices lie on this circle (its sides are
    no 3D lines, see :mod:`plvo_bench.world.lines3d`); :mod:`plvo_bench.gt.silhouettes`
    derives the view-dependent outline from this record."""

    instance_id: int  # the WorldObject the cylinder is part of
    centre_xy: tuple[float, float]  # axis position, world frame (m)
    z0: float  # bottom of the axis (m)
    z1: float  # top of the axis (m)
    radius_m: float


@dataclass
class Light:
    """A delta light (spot or point). Visible lamp heads are separate emissive objects."""

    kind: str  # "spot" | "point"
    position: np.ndarray  # (3,) in the actor's frame, or world frame when actor is None
    direction: np.ndarray  # (3,) unit, spot axis (ignored for point lights)
    intensity: float  # W/sr-like scale, multiplied by the condition's lamp/headlight intensity
    color: tuple[float, float, float] = (1.0, 0.9, 0.75)
    cutoff_deg: float = 60.0
    group: str = "street_lamp"  # street_lamp | headlight
    actor: str | None = None


@dataclass
class Actor:
    """A moving thing (car, pedestrian) following a polyline at constant speed.

    The object frame has +x forward, +z up; the pose is evaluated analytically so
    any time (any frame rate) is exact.
    """

    name: str
    path: np.ndarray  # (P, 3) polyline in world frame, z = ground height
    speed_mps: float
    offset_m: float = 0.0  # arc length at t = 0
    loop: bool = True

    def pose_at(self, t: float) -> np.ndarray:
        seg = np.diff(self.path, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        total = float(seg_len.sum())
        s = self.offset_m + self.speed_mps * t
        s = s % total if self.loop else float(np.clip(s, 0.0, total - 1e-9))
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
        a = (s - cum[i]) / max(seg_len[i], 1e-12)
        pos = self.path[i] + a * seg[i]
        fwd = seg[i] / max(seg_len[i], 1e-12)
        fwd = np.array([fwd[0], fwd[1], 0.0])
        fwd /= max(np.linalg.norm(fwd), 1e-12)
        up = np.array([0.0, 0.0, 1.0])
        left = np.cross(up, fwd)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = fwd, left, up, pos
        return T


@dataclass
class World:
    seed: int
    materials: dict[str, Material]
    objects: list[WorldObject]
    lines: LineSet
    lights: list[Light]
    actors: dict[str, Actor]
    # Drivable lane centre-lines for the ego drive planner: list of (P, 3) polylines.
    routes: list[np.ndarray] = field(default_factory=list)
    bounds: np.ndarray = field(default_factory=lambda: np.array([[-100.0, -100.0, 0.0], [100.0, 100.0, 50.0]]))
    # Static vertical cylinders (lamp and sign poles), for the silhouette line GT.
    cylinders: list[Cylinder] = field(default_factory=list)

    def object_by_instance(self) -> dict[int, WorldObject]:
        return {o.instance_id: o for o in self.objects}

    def actor_poses(self, t: float) -> dict[str, np.ndarray]:
        return {name: a.pose_at(t) for name, a in self.actors.items()}

    def lines_at(self, t: float) -> LineSet:
        """All 3D lines in the world frame at time t (dynamic lines moved by their actor)."""
        if len(self.lines) == 0:
            return self.lines
        by_inst = self.object_by_instance()
        poses = self.actor_poses(t)
        ep = self.lines.endpoints.copy()
        nr = self.lines.normals.copy()
        for inst in np.unique(self.lines.instance_id):
            obj = by_inst.get(int(inst))
            if obj is None or obj.actor is None:
                continue
            T = poses[obj.actor]
            m = self.lines.instance_id == inst
            ep[m] = ep[m] @ T[:3, :3].T + T[:3, 3]
            nr[m] = nr[m] @ T[:3, :3].T
        return LineSet(self.lines.line_id, ep, nr, self.lines.instance_id)


@dataclass
class Drive:
    """The ego rig trajectory: left-camera poses at frame timestamps."""

    timestamps: np.ndarray  # (N,) seconds
    T_world_left: np.ndarray  # (N, 4, 4) OpenCV-frame camera poses
    speed_mps: np.ndarray  # (N,) ego speed, for reports (0 at stops)
    # The continuous-time trajectory (plvo_bench.world.drive.DriveMotion: ``pose_at(t)``),
    # for poses inside an exposure or at a rolling-shutter row; None for a drive known only
    # at its frames (e.g. read back from a dataset).
    motion: Any = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return int(self.timestamps.shape[0])

    def head(self, n: int) -> "Drive":
        """The first ``n`` frames, keeping the continuous-time trajectory."""
        return Drive(self.timestamps[:n], self.T_world_left[:n], self.speed_mps[:n], self.motion)

    def pose_at(self, t: float) -> np.ndarray:
        """Left-camera pose at any drive time ``t`` (exact, from the planner)."""
        if self.motion is None:
            raise ValueError("this Drive has no continuous-time trajectory (plan it with plan_drive)")
        return self.motion.pose_at(t)
