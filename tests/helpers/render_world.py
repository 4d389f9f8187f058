"""Small hand-made worlds and a texture provider for the render tests.

The camera of these worlds stands at (0, 0, 1.6) looking along world +x
(:func:`view_pose`); objects are placed relative to that view.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import cv2
import numpy as np

from plvo_bench.conventions import look_at
from plvo_bench.world.types import Actor, Light, LineSet, Material, World, WorldObject

EYE = np.array([0.0, 0.0, 1.6])


def view_pose(eye=EYE, yaw_deg: float = 0.0) -> np.ndarray:
    a = np.radians(yaw_deg)
    eye = np.asarray(eye, float)
    return look_at(eye, eye + np.array([np.cos(a), np.sin(a), 0.0]))


def texture_provider(kind: str, cache_dir: Path) -> Path:
    """Deterministic PNG textures: 'checker' (8x8 squares) or seeded noise for any other kind."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    path = cache_dir / f"test_{kind}.png"
    if not path.exists():
        if kind == "checker":
            i, j = np.meshgrid(np.arange(128), np.arange(128))
            img = np.where(((i // 16) + (j // 16)) % 2 == 0, 230, 25).astype(np.uint8)
        else:
            rng = np.random.default_rng(zlib.crc32(kind.encode()))
            small = rng.integers(40, 220, (16, 16)).astype(np.uint8)
            img = cv2.resize(small, (128, 128), interpolation=cv2.INTER_NEAREST)
        cv2.imwrite(str(path), img)
    return path


def box_mesh(center, size) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis-aligned box: 24 vertices (per-face uv), 12 outward-facing triangles."""
    c, s = np.asarray(center, float), np.asarray(size, float) / 2
    V, F, UV = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u_ax, v_ax = [a for a in range(3) if a != axis]
            quad = []
            for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis], p[u_ax], p[v_ax] = sign, du, dv
                quad.append(c + p * s)
            base = len(V)
            V += quad
            UV += [[0, 0], [1, 0], [1, 1], [0, 1]]
            # winding chosen so the normal points along sign * axis
            n = np.cross(quad[1] - quad[0], quad[2] - quad[0])
            tri = [[0, 1, 2], [0, 2, 3]] if n[axis] * sign > 0 else [[0, 2, 1], [0, 3, 2]]
            F += [[base + a, base + b, base + d] for a, b, d in tri]
    return np.array(V), np.array(F, np.int64), np.array(UV, float)


def quad_mesh(corners, uv_scale=(1.0, 1.0)):
    V = np.asarray(corners, float)
    UV = np.array([[0, 0], [uv_scale[0], 0], [uv_scale[0], uv_scale[1]], [0, uv_scale[1]]], float)
    return V, np.array([[0, 1, 2], [0, 2, 3]], np.int64), UV


def wall_x(x: float, y0: float, y1: float, z0: float, z1: float, tiles=(1.0, 1.0)):
    """A wall in the plane x = const, facing -x (towards the camera)."""
    return quad_mesh([[x, y1, z0], [x, y0, z0], [x, y0, z1], [x, y1, z1]], tiles)


class _Builder:
    def __init__(self):
        self.objects: list[WorldObject] = []

    def add(self, name, semantic, mesh, material, actor=None) -> WorldObject:
        V, F, UV = mesh
        o = WorldObject(name, len(self.objects) + 1, semantic, V, F, material, UV, actor)
        self.objects.append(o)
        return o


def make_test_world(
    *,
    wall_distance: float = 10.0,
    with_car: bool = True,
    with_lamp: bool = True,
    targets: bool = False,
    wall: bool = True,
    car_path: np.ndarray | None = None,
    seed: int = 0,
) -> World:
    """Ground, a fronto-parallel wall at ``wall_distance`` m, a box, a lamp, a moving car.

    ``targets=True`` replaces the wall with two checker panels subtending the same
    angle: a near one (5 m, left of the view) and a far one (40 m, right of the view).
    """
    mats = {
        "ground": Material("ground", (0.3, 0.3, 0.3), texture="noise", texture_scale_m=2.0),
        "wall": Material("wall", (0.6, 0.55, 0.5), texture="noise"),
        "checker": Material("checker", (0.8, 0.8, 0.8), texture="checker"),
        "box": Material("box", (0.2, 0.4, 0.7)),
        "pole": Material("pole", (0.2, 0.2, 0.2)),
        "lamp_head": Material("lamp_head", (0.9, 0.9, 0.8), emission=(40.0, 36.0, 30.0), emissive_in=("night",)),
        "car": Material("car", (0.7, 0.1, 0.1), roughness=0.3),
        "headlight": Material(
            "headlight", (0.9, 0.9, 0.9), emission=(200.0, 200.0, 180.0), emissive_in=("night", "glare")
        ),
    }
    b = _Builder()
    b.add(
        "ground",
        "ground",
        quad_mesh([[-150, -150, 0], [150, -150, 0], [150, 150, 0], [-150, 150, 0]], (150.0, 150.0)),
        "ground",
    )
    if targets:
        # same angular size: 2 m at 5 m and 16 m at 40 m, centred at +-12 deg off axis
        for name, dist, half in (("near_target", 5.0, 1.0), ("far_target", 40.0, 8.0)):
            side = 1.0 if name == "near_target" else -1.0  # +y is the camera's left
            yc = side * dist * np.tan(np.radians(12.0))
            b.add(
                name,
                "building",
                wall_x(dist, yc - half, yc + half, EYE[2] - half, EYE[2] + half, (0.5, 0.5)),
                "checker",
            )
    elif wall:
        b.add("wall", "building", wall_x(wall_distance, -30, 30, 0, 20, (6.0, 2.0)), "wall")
    b.add("box", "building", box_mesh([0.6 * wall_distance, 3.0, 1.0], [2.0, 2.0, 2.0]), "box")
    lights: list[Light] = []
    if with_lamp:
        lx, ly = 0.5 * wall_distance, -3.0  # pole; the head hangs 1.2 m towards +y on an arm
        b.add("pole", "pole", box_mesh([lx, ly, 2.5], [0.15, 0.15, 5.0]), "pole")
        b.add("lamp_arm", "pole", box_mesh([lx, ly + 0.6, 5.0], [0.1, 1.2, 0.1]), "pole")
        b.add("lamp_head", "lamp", box_mesh([lx, ly + 1.2, 4.9], [0.5, 0.5, 0.1]), "lamp_head")
        lights.append(
            Light(
                "spot",
                np.array([lx, ly + 1.2, 4.8]),
                np.array([0.0, 0.0, -1.0]),
                0.1,
                cutoff_deg=45.0,
                group="street_lamp",
            )
        )
    actors: dict[str, Actor] = {}
    if with_car:
        # drives across the view (towards -y, i.e. left to right in the image) at 0.7 wall distance
        x = 0.7 * wall_distance
        path = np.array([[x, 6.0, 0.0], [x, -60.0, 0.0]]) if car_path is None else np.asarray(car_path, float)
        actors["car0"] = Actor("car0", path, speed_mps=5.0, loop=False)
        b.add("car0_body", "car", box_mesh([0.0, 0.0, 0.75], [4.0, 1.8, 1.5]), "car", actor="car0")
        for k, side in enumerate((-0.6, 0.6)):
            b.add(f"car0_headlight{k}", "car", box_mesh([2.01, side, 0.7], [0.02, 0.3, 0.2]), "headlight", actor="car0")
            lights.append(
                Light(
                    "spot",
                    np.array([2.05, side, 0.7]),
                    np.array([1.0, 0.0, -0.05]),
                    0.1,
                    cutoff_deg=30.0,
                    group="headlight",
                    actor="car0",
                )
            )
    return World(
        seed=seed,
        materials=mats,
        objects=b.objects,
        lines=LineSet.empty(),
        lights=lights,
        actors=actors,
        bounds=np.array([[-150.0, -150.0, 0.0], [150.0, 150.0, 40.0]]),
    )
