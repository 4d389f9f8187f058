"""Seeded procedural town: street grid or urban canyon, facades, street furniture, actors.

``build_world(spec, seed)`` is a pure function of its arguments and the recipe file: the
same seed gives bit-identical vertices, faces, lines and ids. All randomness comes from
one ``numpy.random.Generator`` seeded with ``seed`` and consumed in a fixed order.

Layouts (world z up, road surface z = 0):

- ``grid``: ``blocks_x x blocks_y`` blocks of ``block_size_m``; road centre-lines at
  multiples of the pitch ``block_size_m + road_width_m``. The ego drives clockwise around
  one block in the right-hand lane (right turns at every intersection); moving cars drive
  the same ring counter-clockwise in the oncoming lane, so they cross the ego's view.
- ``corridor``: one street along +x with a continuous row of buildings on each side; two
  lanes per direction; the ego route changes lanes (gentle S-bends).

Each block is a 0.14 m sidewalk slab inside a 0.15 m curb ring (a real 1 cm step); the
buildings stand on the slab. Lines are computed per object (buildings together with their
glass panes) by :mod:`plvo_bench.world.lines3d`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ScenarioError
from ..scenario import WorldSpec
from . import assets
from .assets import MeshBuilder, Recipe, box_uv, load_recipe, resolve_recipe
from .lines3d import build_lineset
from .types import SEMANTICS, Actor, Cylinder, Light, World, WorldObject

Z = np.array([0.0, 0.0, 1.0])


@dataclass
class _Town:
    """Mutable build state; objects get consecutive instance ids in creation order."""

    recipe: Recipe
    objects: list[WorldObject] = field(default_factory=list)
    groups: list = field(default_factory=list)  # (owner id, [(V, F)], boundary) for lines3d
    lights: list[Light] = field(default_factory=list)
    actors: dict[str, Actor] = field(default_factory=dict)
    cylinders: list[Cylinder] = field(default_factory=list)

    def add(
        self,
        name: str,
        semantic: str,
        mesh,
        material: str,
        actor: str | None = None,
        lines: bool = True,
        extra_line_parts=(),
    ) -> WorldObject:
        assert semantic in SEMANTICS, semantic
        V, F = mesh
        if len(F) == 0:
            raise ValueError(f"empty mesh for {name}")
        mat = self.recipe.materials[material]
        iid = len(self.objects) + 1
        if lines:
            self.groups.append((iid, [(V, F), *extra_line_parts], True))
        uv = None
        if mat.texture is not None:
            V, F, uv = box_uv(V, F, mat.texture_scale_m)
        obj = WorldObject(
            name=name, instance_id=iid, semantic=semantic, vertices=V, faces=F, material=material, uv=uv, actor=actor
        )
        self.objects.append(obj)
        return obj

    def pole(self, obj: WorldObject, xy, z0: float, height_m: float, radius_m: float) -> None:
        """Record the exact cylinder of a pole built by ``MeshBuilder.cylinder`` (same numbers)."""
        c = Cylinder(obj.instance_id, (float(xy[0]), float(xy[1])), float(z0), float(z0 + height_m), float(radius_m))
        self.cylinders.append(c)


def _rect_ring(x0, y0, x1, y1, w, z0, z1):
    """Closed rectangular frame (outer rect, inner rect inset by w) from z0 to z1."""
    b = MeshBuilder()
    o = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)
    i = o + np.array([[w, w], [-w, w], [-w, -w], [w, -w]])
    P = lambda p, z: [p[0], p[1], z]  # noqa: E731
    for k in range(4):
        m = (k + 1) % 4
        b.quad(P(o[k], z1), P(o[m], z1), P(i[m], z1), P(i[k], z1), normal=Z)  # top
        d = o[m] - o[k]
        n_out = np.array([d[1], -d[0], 0.0])
        b.quad(P(o[k], z0), P(o[m], z0), P(o[m], z1), P(o[k], z1), normal=n_out)
        b.quad(P(i[k], z0), P(i[m], z0), P(i[m], z1), P(i[k], z1), normal=-n_out)
    return b.build()


def _slab(x0, y0, x1, y1, z1):
    b = MeshBuilder()
    b.prism(
        [[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]],
        [[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]],
        cap_bottom=False,
    )
    return b.build()


def _flat_quads(rects, z):
    """Open axis-free quads (each 4 xy corners, CCW from above) at height z."""
    b = MeshBuilder()
    for r in rects:
        b.quad(*[[p[0], p[1], z] for p in r], normal=Z)
    return b.build()


def _oriented_rect(c, d, length, width):
    """Corners (CCW from above) of a rectangle centred at c, long side along unit d."""
    c, d = np.asarray(c, float), np.asarray(d, float)
    n = np.array([-d[1], d[0]])
    hl, hw = d * length / 2, n * width / 2
    return [c - hl - hw, c + hl - hw, c + hl + hw, c - hl + hw]


def _offset_polyline(P: np.ndarray, off: float) -> np.ndarray:
    """Mitre offset of a 2D polyline to its right by ``off`` (closed if first == last)."""
    closed = np.allclose(P[0], P[-1])
    Q = P[:-1] if closed else P
    n = len(Q)
    out = []
    for k in range(n):
        if closed or 0 < k < n - 1:
            a, b, c = Q[k - 1], Q[k], Q[(k + 1) % n]
            d1 = (b - a) / np.linalg.norm(b - a)
            d2 = (c - b) / np.linalg.norm(c - b)
            r1, r2 = np.array([d1[1], -d1[0]]), np.array([d2[1], -d2[0]])
            out.append(b + off * (r1 + r2) / (1.0 + d1 @ d2))
        else:
            d = (Q[1] - Q[0]) if k == 0 else (Q[-1] - Q[-2])
            d = d / np.linalg.norm(d)
            out.append(Q[k] + off * np.array([d[1], -d[0]]))
    out = np.array(out)
    return np.vstack([out, out[:1]]) if closed else out


def _with_z(P2: np.ndarray, z: float = 0.0) -> np.ndarray:
    return np.column_stack([P2, np.full(len(P2), z)])


# ----------------------------------------------------------------------------- pieces


def _block(t: _Town, name: str, rect, spec: WorldSpec, rng: np.random.Generator, rows: str) -> list:
    """Curb, sidewalk and buildings of one block; returns building footprints."""
    rs, bs = t.recipe.road, t.recipe.building
    x0, y0, x1, y1 = rect
    t.add(f"{name}_curb", "curb", _rect_ring(x0, y0, x1, y1, rs.curb_width_m, 0.0, rs.curb_height_m), rs.curb_material)
    cw = rs.curb_width_m
    t.add(
        f"{name}_sidewalk",
        "sidewalk",
        _slab(x0 + cw, y0 + cw, x1 - cw, y1 - cw, rs.sidewalk_height_m),
        rs.sidewalk_material,
    )
    S = spec.sidewalk_width_m
    ix0, iy0, ix1, iy1 = x0 + S, y0 + S, x1 - S, y1 - S
    if ix1 - ix0 < 4 or iy1 - iy0 < 4:
        return []
    # rows: "both" (south + north half), "south" (street on the south side only), "north".
    if rows == "both":
        ym = (iy0 + iy1) / 2
        row_rects = [((ix0, iy0, ix1, ym), "S"), ((ix0, ym, ix1, iy1), "N")]
    else:
        row_rects = [((ix0, iy0, ix1, iy1), rows[0].upper())]
    footprints = []
    for (rx0, ry0, rx1, ry1), side in row_rects:
        xs = [rx0]
        while rx1 - xs[-1] > bs.lot_width_max_m:
            xs.append(xs[-1] + float(rng.uniform(bs.lot_width_min_m, bs.lot_width_max_m)))
        if rx1 - xs[-1] < bs.lot_width_min_m / 2 and len(xs) > 1:
            xs.pop()
        xs.append(rx1)
        ends = rows == "both"  # corner lots face side streets only in the grid layout
        for k in range(len(xs) - 1):
            floors = int(rng.integers(spec.floors_min, spec.floors_max + 1))
            windows = bool(rng.random() < spec.window_facade_ratio)
            plain = bool(rng.random() < spec.plain_wall_ratio)
            pool = bs.plain_materials if plain else bs.textured_materials
            mat = pool[int(rng.integers(len(pool)))]
            street = (side == "S", ends and k == len(xs) - 2, side == "N", ends and k == 0)
            walls, glass, top = assets.building_meshes(
                xs[k], ry0, xs[k + 1], ry1, rs.sidewalk_height_m, floors, spec.floor_height_m, street, windows, bs
            )
            bname = f"{name}_bldg{len(footprints)}"
            extra = []
            if len(glass[1]):
                extra = [glass]
            b = t.add(bname, "building", walls, mat, extra_line_parts=extra)
            if len(glass[1]):
                # Glass lines are the reveal creases, already owned by the building.
                t.add(f"{bname}_glass", "window", glass, bs.window_material, lines=False)
            footprints.append((xs[k], ry0, xs[k + 1], ry1, top, b.instance_id))
    return footprints


def _markings(t: _Town, name: str, a, b, spec: WorldSpec, crosswalk_a: bool, crosswalk_b: bool, clear_m: float):
    """Dashed centre line and zebra crossings of the road segment a -> b (2D centre-line)."""
    rs = t.recipe.road
    a, b = np.asarray(a, float), np.asarray(b, float)
    L = float(np.linalg.norm(b - a))
    d = (b - a) / L
    n = np.array([-d[1], d[0]])
    R = spec.road_width_m
    rects = []
    cz = rs.crosswalk_length_m + 1.0
    s0, s1 = clear_m + (cz if crosswalk_a else 0.5), L - clear_m - (cz if crosswalk_b else 0.5)
    s = s0
    while s + rs.dash_m <= s1:
        rects.append(_oriented_rect(a + d * (s + rs.dash_m / 2), d, rs.dash_m, rs.marking_width_m))
        s += rs.dash_m + rs.gap_m
    pitch = rs.crosswalk_stripe_m + rs.crosswalk_gap_m
    k = int(np.floor((R - 1.0) / pitch))
    for flag, s_c in (
        (crosswalk_a, clear_m + 0.5 + rs.crosswalk_length_m / 2),
        (crosswalk_b, L - clear_m - 0.5 - rs.crosswalk_length_m / 2),
    ):
        if not (flag and spec.crosswalks):
            continue
        for j in range(k):
            off = (j - (k - 1) / 2) * pitch
            rects.append(_oriented_rect(a + d * s_c + n * off, d, rs.crosswalk_length_m, rs.crosswalk_stripe_m))
    if rects:
        t.add(f"{name}_markings", "marking", _flat_quads(rects, rs.marking_height_m), rs.marking_material)


def _lamp(t: _Town, name: str, xy, toward):
    ls = t.recipe.lamp
    base_z = t.recipe.road.sidewalk_height_m
    pole, head, pos = assets.lamp_meshes(xy, toward, base_z, ls)
    obj = t.add(f"{name}_pole", "pole", pole, ls.pole_material)
    t.pole(obj, xy, base_z, ls.height_m, ls.pole_radius_m)
    t.add(f"{name}_head", "lamp", head, ls.head_material)
    t.lights.append(
        Light(
            kind="spot",
            position=pos,
            direction=np.array([0.0, 0.0, -1.0]),
            intensity=1.0,
            cutoff_deg=ls.light_cutoff_deg,
            group="street_lamp",
        )
    )


def _sign(t: _Town, name: str, xy, facing, rng):
    ss = t.recipe.sign
    base_z = t.recipe.road.sidewalk_height_m
    pole, plate = assets.sign_meshes(xy, facing, base_z, ss)
    obj = t.add(f"{name}_pole", "pole", pole, ss.pole_material)
    t.pole(obj, xy, base_z, ss.height_m, ss.pole_radius_m)
    t.add(f"{name}_plate", "sign", plate, ss.plate_materials[int(rng.integers(len(ss.plate_materials)))])


def _car(t: _Town, name: str, rng, actor: Actor | None, T_world: np.ndarray | None = None):
    """A car; static (T_world places it) or moving (mesh in the car frame, actor moves it)."""
    cs = t.recipe.car
    (bv, bf), (lv, lf), lpos = assets.car_meshes(cs)
    paint = cs.paint_materials[int(rng.integers(len(cs.paint_materials)))]
    if actor is None:
        R, p = T_world[:3, :3], T_world[:3, 3]
        t.add(name, "car", (bv @ R.T + p, bf), paint)
        return
    t.actors[actor.name] = actor
    t.add(name, "car", (bv, bf), paint, actor=actor.name)
    # Headlights: a separate instance only because a WorldObject has one material.
    t.add(f"{name}_headlights", "car", (lv, lf), cs.headlight_material, actor=actor.name)
    d = np.array([1.0, 0.0, -0.08])
    for p in lpos:
        t.lights.append(
            Light(
                kind="spot",
                position=p,
                direction=d / np.linalg.norm(d),
                intensity=1.0,
                cutoff_deg=30.0,
                color=(1.0, 0.95, 0.85),
                group="headlight",
                actor=actor.name,
            )
        )


def _pose2d(xy, heading, z=0.0):
    c, s = np.cos(heading), np.sin(heading)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [xy[0], xy[1], z]
    return T


def _arc_point(path2: np.ndarray, s: float):
    seg = np.diff(path2, axis=0)
    L = np.linalg.norm(seg, axis=1)
    cum = np.r_[0.0, np.cumsum(L)]
    s = s % cum[-1]
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    return path2[i] + seg[i] * (s - cum[i]) / L[i], np.arctan2(seg[i, 1], seg[i, 0])


def _pedestrians(t: _Town, loops: list[np.ndarray], n: int, rng):
    ps = t.recipe.pedestrian
    for k in range(n):
        loop = loops[int(rng.integers(len(loops)))]
        if rng.random() < 0.5:
            loop = loop[::-1].copy()
        speed = float(rng.uniform(ps.speed_mps_min, ps.speed_mps_max))
        total = float(np.linalg.norm(np.diff(loop, axis=0), axis=1).sum())
        a = Actor(
            f"ped{k}",
            _with_z(loop, t.recipe.road.sidewalk_height_m),
            speed,
            offset_m=float(rng.uniform(0, total)),
            loop=True,
        )
        t.actors[a.name] = a
        mat = ps.materials[int(rng.integers(len(ps.materials)))]
        t.add(f"ped{k}", "pedestrian", assets.pedestrian_mesh(ps), mat, actor=a.name)


def _parked(t: _Town, slots: list[tuple[np.ndarray, float]], n: int, rng):
    if n <= 0 or not slots:
        return
    pick = rng.choice(len(slots), size=min(n, len(slots)), replace=False)
    for k, i in enumerate(sorted(pick.tolist())):
        xy, h = slots[i]
        _car(t, f"parked{k}", rng, None, _pose2d(xy, h))


def _slots_along(a, b, side_off: float, clear: float, spacing: float = 6.5):
    """Parking slots along a -> b at lateral offset (right of travel), heading of travel."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    L = np.linalg.norm(b - a)
    d = (b - a) / L
    r = np.array([d[1], -d[0]])
    h = float(np.arctan2(d[1], d[0]))
    out = []
    s = clear + spacing / 2
    while s <= L - clear - spacing / 2:
        out.append((a + d * s + r * side_off, h))
        s += spacing
    return out


def _bridge(t: _Town, a, b, base_z: float):
    bs = t.recipe.bridge
    deck, truss = assets.bridge_meshes(a, b, base_z, bs)
    t.add("bridge_deck", "bridge", deck, bs.deck_material)
    t.add("bridge_truss", "bridge", truss, bs.truss_material)


# ----------------------------------------------------------------------------- layouts


def _grid(t: _Town, spec: WorldSpec, rng) -> tuple[list[np.ndarray], np.ndarray]:
    B, R, S = spec.block_size_m, spec.road_width_m, spec.sidewalk_width_m
    P = B + R
    nx, ny = spec.blocks_x, spec.blocks_y
    rs = t.recipe.road
    footprints = []
    for i in range(nx):
        for j in range(ny):
            rect = (i * P + R / 2, j * P + R / 2, (i + 1) * P - R / 2, (j + 1) * P - R / 2)
            footprints += _block(t, f"block{i}_{j}", rect, spec, rng, "both")
    # Road segments between intersections.
    segs = []
    for j in range(ny + 1):
        for i in range(nx):
            segs.append(((i * P, j * P), ((i + 1) * P, j * P)))
    for i in range(nx + 1):
        for j in range(ny):
            segs.append(((i * P, j * P), (i * P, (j + 1) * P)))
    for k, (a, b) in enumerate(segs):
        _markings(t, f"road{k}", a, b, spec, True, True, R / 2)
    # The ego ring: clockwise around one block whose west and north roads are interior
    # when the grid allows (buildings on both sides, and a bridge can span them).
    bi, bj = nx - 1, 0
    x0, y0, x1, y1 = bi * P, bj * P, (bi + 1) * P, (bj + 1) * P
    ring = np.array([[x0, y0], [x0, y1], [x1, y1], [x1, y0], [x0, y0]], float)
    lane = rs.lane_offset_frac * R
    ego = _offset_polyline(ring, lane)
    oncoming = _offset_polyline(ring, -lane)[::-1].copy()
    # Street lamps along every block side, arm towards the road.
    lamp_k = 0
    for i in range(nx):
        for j in range(ny):
            bx0, by0, bx1, by1 = i * P + R / 2, j * P + R / 2, (i + 1) * P - R / 2, (j + 1) * P - R / 2
            sides = [
                ((bx0, by0), (bx1, by0), (0, -1)),
                ((bx1, by0), (bx1, by1), (1, 0)),
                ((bx1, by1), (bx0, by1), (0, 1)),
                ((bx0, by1), (bx0, by0), (-1, 0)),
            ]
            for a, b, out in sides:
                a, b, out = np.array(a), np.array(b), np.array(out, float)
                L = np.linalg.norm(b - a)
                d = (b - a) / L
                m = max(1, int(np.floor((L - 10) / spec.lamp_spacing_m)) + 1)
                for q in range(m):
                    s = L / 2 + (q - (m - 1) / 2) * spec.lamp_spacing_m
                    _lamp(t, f"lamp{lamp_k}", a + d * s + out * -0.5, out)
                    lamp_k += 1
    # Signs near intersections, on the sidewalk corners, facing the approaching traffic.
    corners = []
    for i in range(nx):
        for j in range(ny):
            bx0, by0, bx1, by1 = i * P + R / 2, j * P + R / 2, (i + 1) * P - R / 2, (j + 1) * P - R / 2
            corners += [
                ((bx0 + 0.6, by0 + 2.5), (0, -1)),
                ((bx1 - 0.6, by1 - 2.5), (0, 1)),
                ((bx1 - 2.5, by0 + 0.6), (1, 0)),
                ((bx0 + 2.5, by1 - 0.6), (-1, 0)),
            ]
    pick = rng.choice(len(corners), size=min(spec.signs, len(corners)), replace=False)
    for k, ci in enumerate(sorted(pick.tolist())):
        _sign(t, f"sign{k}", corners[ci][0], corners[ci][1], rng)
    # Parked cars at the curb of every road segment, away from intersections.
    cw = t.recipe.car.width_m
    slots = []
    for a, b in segs:
        off = R / 2 - cw / 2 - 0.1
        slots += _slots_along(a, b, off, R / 2 + 8.0)
        slots += _slots_along(b, a, off, R / 2 + 8.0)
    _parked(t, slots, spec.parked_cars, rng)
    # Moving cars on the oncoming lane of the ego ring, timed to pass the ring's first
    # corner (where the drive planner puts the first turn) a few seconds apart.
    cs = t.recipe.car
    ring_len = float(np.linalg.norm(np.diff(oncoming, axis=0), axis=1).sum())
    corner_s = ring_len - (y1 - y0)  # the NW corner, measured along the reversed ring
    for k in range(spec.moving_cars):
        v = float(rng.uniform(cs.speed_mps_min, cs.speed_mps_max))
        t_pass = 2.0 + 3.0 * k + float(rng.uniform(0.0, 1.5))
        a = Actor(f"car{k}", _with_z(oncoming), v, offset_m=float((corner_s - v * t_pass) % ring_len), loop=True)
        _car(t, f"car{k}", rng, a)
    # Pedestrians on the sidewalk ring of random blocks (1.3 m from the curb).
    loops = []
    for i in range(nx):
        for j in range(ny):
            q = 1.3
            bx0, by0, bx1, by1 = i * P + R / 2 + q, j * P + R / 2 + q, (i + 1) * P - R / 2 - q, (j + 1) * P - R / 2 - q
            loops.append(np.array([[bx0, by0], [bx1, by0], [bx1, by1], [bx0, by1], [bx0, by0]]))
    _pedestrians(t, loops, spec.pedestrians, rng)
    if spec.bridge:
        # Over the ego's approach to its first turn, where the planner puts the first stop.
        yb = y1 - (R / 2 + 7.5)
        half = R / 2 + S
        _bridge(t, (x0 - half, yb), (x0 + half, yb), rs.sidewalk_height_m)
    hmax = max([f[4] for f in footprints], default=10.0)
    bounds = np.array([[-R / 2 - 30, -R / 2 - 30, 0.0], [nx * P + R / 2 + 30, ny * P + R / 2 + 30, hmax + 10]])
    return [_with_z(ego)], bounds, footprints


def _lane_change_route(x_start, x_end, y_a, y_b, every, length):
    """Polyline along +x alternating between lanes y_a and y_b with smoothstep S-bends."""
    pts = [[x_start, y_a]]
    y, x = y_a, x_start + every
    while x + length < x_end - 5.0:
        other = y_b if y == y_a else y_a
        pts.append([x, y])
        for u in np.linspace(0, 1, 13)[1:]:
            pts.append([x + u * length, y + (other - y) * (3 * u**2 - 2 * u**3)])
        y, x = other, x + length + every
    pts.append([x_end, y])
    return np.array(pts)


def _corridor(t: _Town, spec: WorldSpec, rng):
    B, R, S = spec.block_size_m, spec.road_width_m, spec.sidewalk_width_m
    Lc = max(1, spec.blocks_x) * (B + R) * 2
    depth = max(B / 2, S + 8.0)
    rs = t.recipe.road
    fp = _block(t, "south", (0.0, -R / 2 - depth, Lc, -R / 2), spec, rng, "north")
    fp += _block(t, "north", (0.0, R / 2, Lc, R / 2 + depth), spec, rng, "south")
    _markings(t, "road0", (0.0, 0.0), (Lc, 0.0), spec, True, True, 0.0)
    # Lane lines between the two lanes of each direction (dashed, same style).
    for k, y in enumerate((-R / 4, R / 4)):
        _markings(t, f"lanes{k}", (0.0, y), (Lc, y), spec, False, False, 0.0)
    ego = _lane_change_route(5.0, Lc - 5.0, -3 * R / 8, -R / 8, 30.0, 25.0)
    oncoming = np.array([[Lc - 5.0, R / 8], [5.0, R / 8]])
    m = max(1, int(np.floor((Lc - 10) / spec.lamp_spacing_m)) + 1)
    k = 0
    for q in range(m):
        x = Lc / 2 + (q - (m - 1) / 2) * spec.lamp_spacing_m
        _lamp(t, f"lamp{k}", (x, -R / 2 - 0.5), (0.0, 1.0))
        _lamp(t, f"lamp{k + 1}", (x + spec.lamp_spacing_m / 2, R / 2 + 0.5), (0.0, -1.0))
        k += 2
    corners = [((x, -R / 2 - 0.6), (1.0, 0.0)) for x in np.linspace(20, Lc - 20, max(spec.signs, 1))]
    for k2, ci in enumerate(range(min(spec.signs, len(corners)))):
        _sign(t, f"sign{k2}", corners[ci][0], corners[ci][1], rng)
    # Parked cars at the north (westbound) curb only: the ego uses both eastbound lanes.
    cw = t.recipe.car.width_m
    slots = _slots_along((Lc, 0.0), (0.0, 0.0), R / 2 - cw / 2 - 0.1, 10.0)
    _parked(t, slots, spec.parked_cars, rng)
    cs = t.recipe.car
    for k in range(spec.moving_cars):
        v = float(rng.uniform(cs.speed_mps_min, cs.speed_mps_max))
        a = Actor(f"car{k}", _with_z(oncoming), v, offset_m=float(rng.uniform(0, Lc / 2)), loop=True)
        _car(t, f"car{k}", rng, a)
    loops = []
    for y in (-R / 2 - 1.3, R / 2 + 1.3):
        s = -1.0 if y < 0 else 1.0
        loops.append(np.array([[5, y], [Lc - 5, y], [Lc - 5, y + s], [5, y + s], [5, y]], float))
    _pedestrians(t, loops, spec.pedestrians, rng)
    if spec.bridge:
        xb = 32.0  # over the approach to the first lane change (first stop)
        _bridge(t, (xb, -R / 2 - S), (xb, R / 2 + S), rs.sidewalk_height_m)
    hmax = max([f[4] for f in fp], default=10.0)
    bounds = np.array([[-30.0, -R / 2 - depth - 30, 0.0], [Lc + 30, R / 2 + depth + 30, hmax + 10]])
    return [_with_z(ego)], bounds, fp


# ----------------------------------------------------------------------------- API


def build_world(spec: WorldSpec, seed: int, recipe_dir: Path | None = None) -> World:
    """Build the town described by ``spec`` with all random choices drawn from ``seed``."""
    recipe_name = getattr(spec, "recipe", "urban")
    recipe = load_recipe(resolve_recipe(recipe_name, recipe_dir))
    if spec.layout not in ("grid", "corridor"):
        raise ScenarioError(str(recipe.path), "world.layout", "grid or corridor", spec.layout)
    rng = np.random.default_rng(int(seed))
    t = _Town(recipe)
    routes, bounds, footprints = (_grid if spec.layout == "grid" else _corridor)(t, spec, rng)
    rs = recipe.road
    # The ground plane (road surface everywhere); no lines: its outline is the world edge.
    (lo, hi) = bounds
    g = MeshBuilder()
    g.quad([lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0], normal=Z)
    t.add("ground", "road", g.build(), rs.asphalt_material, lines=False)
    lines = build_lineset(t.groups)
    world = World(
        seed=int(seed),
        materials=dict(recipe.materials),
        objects=t.objects,
        lines=lines,
        lights=t.lights,
        actors=t.actors,
        routes=routes,
        bounds=bounds,
        cylinders=t.cylinders,
    )
    return world


def triangle_count(world: World) -> int:
    return int(sum(len(o.faces) for o in world.objects))


def plot_world_topview(world: World, drive=None, path: str | Path = "topview.png") -> Path:
    """Quick top view (matplotlib, Agg): objects by semantic, routes, actors, ego drive."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {
        "building": "#8c6d5a",
        "window": "#3a5f7a",
        "sidewalk": "#c8c3b8",
        "curb": "#999999",
        "marking": "#ffffff",
        "pole": "#333333",
        "lamp": "#ffcc00",
        "sign": "#cc2222",
        "bridge": "#556b2f",
        "car": "#1f77b4",
        "pedestrian": "#d62728",
    }
    fig, ax = plt.subplots(figsize=(9, 9))
    ax.set_facecolor("#3a3a3a")
    order = ["sidewalk", "curb", "marking", "building", "bridge", "pole", "lamp", "sign", "car", "pedestrian"]
    poses = world.actor_poses(float(drive.timestamps[0]) if drive is not None else 0.0)
    for sem in order:
        for o in world.objects:
            if o.semantic != sem:
                continue
            v = o.vertices
            if o.actor is not None:
                T = poses[o.actor]
                v = v @ T[:3, :3].T + T[:3, 3]
            tri = v[o.faces][:, :, :2]
            e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
            up = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 1e-9
            if not up.any():
                continue
            from matplotlib.collections import PolyCollection

            ax.add_collection(
                PolyCollection(
                    tri[up], facecolors=colors.get(sem, "#777777"), edgecolors="none", zorder=order.index(sem)
                )
            )
    for r in world.routes:
        ax.plot(r[:, 0], r[:, 1], "--", color="#00ff88", lw=0.8, zorder=20)
    for a in world.actors.values():
        ax.plot(a.path[:, 0], a.path[:, 1], ":", color="#ff8800", lw=0.6, zorder=19)
    if drive is not None:
        p = drive.T_world_left[:, :3, 3]
        ax.plot(p[:, 0], p[:, 1], "-", color="#ff00ff", lw=2.0, zorder=21)
        f = drive.T_world_left[:, :3, 2]
        for k in range(0, len(p), max(1, len(p) // 12)):
            ax.arrow(p[k, 0], p[k, 1], 3 * f[k, 0], 3 * f[k, 1], color="#ff00ff", width=0.3, zorder=22)
        stop = drive.speed_mps < 1e-6
        ax.plot(p[stop, 0], p[stop, 1], "o", color="yellow", ms=5, zorder=23)
    lo, hi = world.bounds
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_title(
        f"seed {world.seed}: {len(world.objects)} objects, {triangle_count(world)} triangles, {len(world.lines)} lines"
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
