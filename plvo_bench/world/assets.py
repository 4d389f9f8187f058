"""Mesh assets of the procedural town and the scene recipe that sizes and colours them.

All meshes are built from planar quads and boxes (no polygon triangulation engine is
needed). Winding is counter-clockwise seen from outside so face normals point out: the
renderer's one-sided BSDFs and the line layer's back-face culling both rely on it.

Object frames: static assets are built directly in world coordinates; cars and
pedestrians in their own frame (+x forward, +z up, origin on the ground), matching
:class:`plvo_bench.world.types.Actor`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import trimesh

from ..errors import ScenarioError
from ..scenario import from_table, read_toml
from .textures import KINDS
from .types import Material

Z = np.array([0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------- recipe


@dataclass
class BuildingStyle:
    # facade materials; the roof closes the facade mesh and takes its material
    textured_materials: list[str] = field(default_factory=lambda: ["brick_red", "brick_yellow", "concrete"])
    plain_materials: list[str] = field(default_factory=lambda: ["plaster_white", "plaster_grey"])
    window_material: str = "glass"
    window_width_m: float = 1.2
    window_height_m: float = 1.5
    window_spacing_m: float = 3.0
    window_recess_m: float = 0.15
    sill_height_m: float = 0.9
    shop_window_width_m: float = 2.6
    shop_window_height_m: float = 2.2
    shop_window_spacing_m: float = 4.0
    corner_margin_m: float = 0.8
    lot_width_min_m: float = 12.0
    lot_width_max_m: float = 22.0


@dataclass
class RoadStyle:
    asphalt_material: str = "asphalt"  # roads and the ground plane around the town
    sidewalk_material: str = "sidewalk"
    curb_material: str = "curb"
    marking_material: str = "paint"
    lane_offset_frac: float = 0.2  # ego lane centre from the road centre, x road width
    curb_width_m: float = 0.25
    curb_height_m: float = 0.15
    sidewalk_height_m: float = 0.14  # 1 cm below the curb top: a real, exact step
    marking_height_m: float = 0.005
    marking_width_m: float = 0.15
    dash_m: float = 3.0
    gap_m: float = 3.0
    crosswalk_stripe_m: float = 0.5
    crosswalk_gap_m: float = 0.6
    crosswalk_length_m: float = 3.0


@dataclass
class CarStyle:
    paint_materials: list[str] = field(default_factory=lambda: ["car_red", "car_blue", "car_silver", "car_black"])
    headlight_material: str = "headlight"
    length_m: float = 4.4
    width_m: float = 1.8
    clearance_m: float = 0.2
    body_height_m: float = 0.75
    cabin_height_m: float = 0.6
    cabin_length_m: float = 2.3
    cabin_taper_m: float = 0.35
    speed_mps_min: float = 5.0
    speed_mps_max: float = 9.0


@dataclass
class PedestrianStyle:
    materials: list[str] = field(default_factory=lambda: ["cloth_dark", "cloth_red", "cloth_blue"])
    height_m: float = 1.75
    width_m: float = 0.5
    depth_m: float = 0.3
    speed_mps_min: float = 1.0
    speed_mps_max: float = 1.6


@dataclass
class LampStyle:
    pole_material: str = "metal"
    head_material: str = "lamp_head"
    # 8.3 m pole: the light sits ~8.1 m above the road (EN 13201 mounting height 8-12 m)
    height_m: float = 8.3
    pole_radius_m: float = 0.08
    arm_m: float = 1.5
    head_size_m: list[float] = field(default_factory=lambda: [0.6, 0.3, 0.15])
    light_cutoff_deg: float = 70.0  # full cut-off: no light above 70 deg from the nadir


@dataclass
class SignStyle:
    pole_material: str = "metal"
    plate_materials: list[str] = field(default_factory=lambda: ["sign_red", "sign_blue"])
    height_m: float = 2.6
    pole_radius_m: float = 0.04
    plate_size_m: float = 0.7
    plate_thickness_m: float = 0.04


@dataclass
class BridgeStyle:
    deck_material: str = "concrete"
    truss_material: str = "steel"
    clearance_m: float = 5.5
    deck_width_m: float = 4.0
    deck_thickness_m: float = 0.6
    truss_height_m: float = 2.0
    member_m: float = 0.2
    bay_m: float = 2.5


@dataclass
class Recipe:
    path: Path
    materials: dict[str, Material]
    building: BuildingStyle
    road: RoadStyle
    car: CarStyle
    pedestrian: PedestrianStyle
    lamp: LampStyle
    sign: SignStyle
    bridge: BridgeStyle


_STYLE_SECTIONS = {
    "building": BuildingStyle,
    "road": RoadStyle,
    "car": CarStyle,
    "pedestrian": PedestrianStyle,
    "lamp": LampStyle,
    "sign": SignStyle,
    "bridge": BridgeStyle,
}


def resolve_recipe(name: str, recipe_dir: Path | None = None) -> Path:
    """Absolute path as is; else ``<recipe_dir or repo/scenes>/<name>.toml``."""
    p = Path(name)
    if p.is_absolute():
        return p
    base = Path(recipe_dir) if recipe_dir is not None else Path(__file__).resolve().parents[2] / "scenes"
    return base / (name if name.endswith(".toml") else f"{name}.toml")


def _material(name: str, table, file: str) -> Material:
    key = f"materials.{name}"
    m = from_table(Material, table, file, key, base={"name": name})
    col = tuple(float(c) for c in m.color)
    if len(col) != 3 or not all(0.0 <= c <= 1.0 for c in col):
        raise ScenarioError(file, f"{key}.color", "three linear RGB values in [0, 1]", m.color)
    m.color = col
    if m.texture is not None and m.texture not in KINDS:
        raise ScenarioError(file, f"{key}.texture", f"one of {', '.join(KINDS)}", m.texture)
    if m.texture_scale_m <= 0:
        raise ScenarioError(file, f"{key}.texture_scale_m", "a positive tile size in metres", m.texture_scale_m)
    if m.emission is not None:
        if len(m.emission) != 3 or min(m.emission) < 0:
            raise ScenarioError(file, f"{key}.emission", "three non-negative radiance values", m.emission)
        m.emission = tuple(float(e) for e in m.emission)
    m.emissive_in = tuple(m.emissive_in)
    return m


def load_recipe(path: str | Path) -> Recipe:
    """Read and validate a scene recipe; errors name the file, the key and what was expected."""
    path = Path(path)
    file = str(path)
    data = read_toml(path, "scene recipe", {"materials", *_STYLE_SECTIONS})
    mats_t = data.get("materials")
    if not isinstance(mats_t, dict) or not mats_t:
        raise ScenarioError(file, "materials", "a non-empty table of [materials.<name>] tables", mats_t)
    materials = {n: _material(n, t, file) for n, t in mats_t.items()}
    styles = {s: from_table(cls, data.get(s, {}), file, s) for s, cls in _STYLE_SECTIONS.items()}
    # Every material a style names must exist in the palette.
    for s, obj in styles.items():
        for f in fields(obj):
            if not f.name.endswith(("material", "materials")):
                continue
            val = getattr(obj, f.name)
            names = val if isinstance(val, list) else [val]
            if not names:
                raise ScenarioError(file, f"{s}.{f.name}", "at least one material name", val)
            for n in names:
                if n not in materials:
                    raise ScenarioError(
                        file,
                        f"{s}.{f.name}",
                        f"a material defined under [materials] ({', '.join(sorted(materials))})",
                        n,
                    )
    if len(styles["lamp"].head_size_m) != 3 or not all(0 < v <= MAX_SIZE_M for v in styles["lamp"].head_size_m):
        raise ScenarioError(
            file, "lamp.head_size_m", f"three sizes in (0, {MAX_SIZE_M:g}] metres", styles["lamp"].head_size_m
        )
    _check_style_ranges(styles, file)
    return Recipe(path=path, materials=materials, **styles)


MAX_SIZE_M = 100.0  # no asset part is bigger; lengths also drive loops (dashes, lots, bays)
# (section.key, low, high, inclusive low): ranges other than the generic (0, MAX_SIZE_M]
_STYLE_RANGES = {
    "building.lot_width_min_m": (2.0, MAX_SIZE_M),
    "road.lane_offset_frac": (0.0, 0.5),
    "lamp.light_cutoff_deg": (1.0, 89.0),
    "bridge.bay_m": (0.1, MAX_SIZE_M),
    "road.dash_m": (0.1, MAX_SIZE_M),
    "road.gap_m": (0.1, MAX_SIZE_M),
}


def _check_style_ranges(styles: dict, file: str) -> None:
    """Both ends of every style number (NaN fails ``lo <= x <= hi``): a zero lot width or
    dash length would loop forever, a negative size builds inside-out meshes."""
    for s, obj in styles.items():
        for f in fields(obj):
            v = getattr(obj, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            key = f"{s}.{f.name}"
            lo, hi = _STYLE_RANGES.get(key, (0.0, 40.0 if "mps" in f.name else MAX_SIZE_M))
            strict = key not in _STYLE_RANGES  # generic sizes and speeds must be > 0
            if not (lo < v <= hi if strict else lo <= v <= hi):
                raise ScenarioError(file, key, f"a value in {'(' if strict else '['}{lo:g}, {hi:g}]", v)
    for s, lo_key, hi_key in (
        ("building", "lot_width_min_m", "lot_width_max_m"),
        ("car", "speed_mps_min", "speed_mps_max"),
        ("pedestrian", "speed_mps_min", "speed_mps_max"),
    ):
        obj = styles[s]
        if getattr(obj, lo_key) > getattr(obj, hi_key):
            raise ScenarioError(
                file, f"{s}.{lo_key}", f"at most {s}.{hi_key} ({getattr(obj, hi_key)})", getattr(obj, lo_key)
            )


# ----------------------------------------------------------------------------- mesh building


class MeshBuilder:
    """Accumulates triangles; vertices are shared only inside one added part."""

    def __init__(self) -> None:
        self._v: list[np.ndarray] = []
        self._f: list[np.ndarray] = []
        self._n = 0

    def add(self, vertices, faces) -> None:
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self._v.append(v)
        self._f.append(f + self._n)
        self._n += len(v)

    def quad(self, p0, p1, p2, p3, normal=None) -> None:
        """Planar quad p0..p3 (CCW from outside); flipped to face ``normal`` if given."""
        q = np.array([p0, p1, p2, p3], dtype=np.float64)
        if normal is not None and np.dot(np.cross(q[1] - q[0], q[2] - q[0]), normal) < 0:
            q = q[::-1]
        self.add(q, [[0, 1, 2], [0, 2, 3]])

    def box(self, extents, transform=None) -> None:
        b = trimesh.creation.box(extents=extents, transform=transform)
        self.add(b.vertices, b.faces)

    def aabox(self, lo, hi) -> None:
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        T = np.eye(4)
        T[:3, 3] = (lo + hi) / 2
        self.box(hi - lo, T)

    def member(self, a, b, section: float) -> None:
        """A square beam from a to b (used for truss members)."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        x = b - a
        length = np.linalg.norm(x)
        x /= length
        ref = Z if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        y = np.cross(ref, x)
        y /= np.linalg.norm(y)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, y, np.cross(x, y)], axis=1)
        T[:3, 3] = (a + b) / 2
        self.box([length, section, section], T)

    def prism(self, bottom, top, cap_bottom: bool = True) -> None:
        """Convex prism between two CCW (from above) quads of 4 points each."""
        bottom, top = np.asarray(bottom, float), np.asarray(top, float)
        centre = (bottom.mean(0) + top.mean(0)) / 2
        for i in range(4):
            j = (i + 1) % 4
            q = [bottom[i], bottom[j], top[j], top[i]]
            self.quad(*q, normal=np.mean(q, axis=0) - centre)
        self.quad(*top, normal=Z)
        if cap_bottom:
            self.quad(*bottom, normal=-Z)

    def cylinder(self, radius: float, z0: float, z1: float, xy, sections: int = 16) -> None:
        # 16 sections: 22.5 deg between side faces, below the line layer's crease angle,
        # so round poles give no spurious crease lines.
        T = np.eye(4)
        T[:3, 3] = [xy[0], xy[1], (z0 + z1) / 2]
        c = trimesh.creation.cylinder(radius=radius, height=z1 - z0, sections=sections, transform=T)
        self.add(c.vertices, c.faces)

    @property
    def n_faces(self) -> int:
        return int(sum(len(f) for f in self._f))

    def build(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._v:
            return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
        return np.concatenate(self._v), np.concatenate(self._f)


def box_uv(vertices: np.ndarray, faces: np.ndarray, tile_m: float):
    """Metric box mapping: each face projects onto the plane of its dominant normal axis.

    Vertices are unshared between face groups of different projection axis (and side)
    so UVs do not smear across a crease. Returns (vertices, faces, uv) with uv already
    divided by the tile size (one texture image per ``tile_m`` metres).
    """
    if len(faces) == 0:
        return vertices, faces, np.zeros((len(vertices), 2))
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.argmax(np.abs(n), axis=1)
    sign = np.take_along_axis(n, axis[:, None], 1)[:, 0] >= 0
    group = axis * 2 + sign
    key = np.stack([faces.ravel(), np.repeat(group, 3)], axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    new_v = vertices[uniq[:, 0]]
    g = uniq[:, 1] // 2
    # (u, v) per axis: x-facing -> (y, z), y-facing -> (x, z), z-facing -> (x, y).
    uax = np.where(g == 0, 1, 0)
    vax = np.where(g == 2, 1, 2)
    idx = np.arange(len(new_v))
    uv = np.stack([new_v[idx, uax], new_v[idx, vax]], axis=1) / float(tile_m)
    return new_v, inv.reshape(-1, 3).astype(np.int64), uv


# ----------------------------------------------------------------------------- buildings


@dataclass
class Facade:
    """One wall: origin (bottom-left seen from outside), unit direction along it, width."""

    origin: np.ndarray
    u: np.ndarray
    width: float
    windows: bool


def _window_columns(width: float, spacing: float, win_w: float, margin: float) -> list[tuple[float, float]]:
    n = int(np.floor((width - 2 * margin) / spacing))
    if n < 1:
        return []
    x0 = (width - n * spacing) / 2 + spacing / 2
    return [(x0 + k * spacing - win_w / 2, x0 + k * spacing + win_w / 2) for k in range(n)]


def building_meshes(
    x0: float,
    y0: float,
    x1: float,
    y1: float,
    base_z: float,
    floors: int,
    floor_h: float,
    street: tuple[bool, bool, bool, bool],
    windows: bool,
    st: BuildingStyle,
):
    """Walls + roof mesh and glass mesh of a box building with recessed window grids.

    ``street`` flags the four walls (south, east, north, west) that face a street; only
    those get windows (the others face neighbours or the courtyard). Every wall is split
    at the same heights so neighbouring walls and the roof share vertices: the mesh is
    conforming and its creases are exact edges (corners, window reveals).
    """
    top = base_z + floors * floor_h
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)  # CCW
    facades = []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        d = b - a
        w = float(np.linalg.norm(d))
        facades.append(
            Facade(np.array([a[0], a[1], base_z]), np.array([d[0] / w, d[1] / w, 0.0]), w, windows and street[i])
        )
    # Window rows: a shop-window row on the ground floor, regular rows above.
    rows = []
    if windows:
        rows.append(("shop", base_z + 0.4, base_z + 0.4 + min(st.shop_window_height_m, floor_h - 0.7)))
        for k in range(1, floors):
            za = base_z + k * floor_h + st.sill_height_m
            rows.append(("win", za, za + min(st.window_height_m, floor_h - st.sill_height_m - 0.3)))
    zs = sorted({base_z, top, *[r[1] for r in rows], *[r[2] for r in rows]})
    walls, glass = MeshBuilder(), MeshBuilder()
    roof_ring = []
    d = st.window_recess_m
    for fa in facades:
        n_out = np.cross(fa.u, Z)
        holes = []
        if fa.windows:
            for kind, za, zb in rows:
                if kind == "shop":
                    cols = _window_columns(
                        fa.width, st.shop_window_spacing_m, st.shop_window_width_m, st.corner_margin_m
                    )
                else:
                    cols = _window_columns(fa.width, st.window_spacing_m, st.window_width_m, st.corner_margin_m)
                holes += [(xa, xb, za, zb) for xa, xb in cols]
        xs = sorted({0.0, fa.width, *[h[0] for h in holes], *[h[1] for h in holes]})
        xs_a, zs_a = np.array(xs), np.array(zs)
        P = fa.origin[None, None, :] + xs_a[None, :, None] * fa.u + (zs_a[:, None, None] - fa.origin[2]) * Z
        hole_set = set()
        for xa, xb, za, zb in holes:
            i0, i1 = xs.index(xa), xs.index(xb)
            j0, j1 = zs.index(za), zs.index(zb)
            for i in range(i0, i1):
                for j in range(j0, j1):
                    hole_set.add((i, j))
        # Wall cells as one grid part (shared vertices -> conforming).
        nx, nz = len(xs), len(zs)
        vid = lambda i, j, nx=nx: j * nx + i  # noqa: E731
        cells = [(i, j) for j in range(nz - 1) for i in range(nx - 1) if (i, j) not in hole_set]
        fcs = []
        for i, j in cells:
            fcs += [[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1)], [vid(i, j), vid(i + 1, j + 1), vid(i, j + 1)]]
        walls.add(P.reshape(-1, 3), fcs)
        # Recesses: four reveal faces (into the wall) and a glass pane at the back.
        # Holes may span several grid columns (shop and upper windows use different
        # spacings): reveals and panes are split at the same columns to stay conforming.
        for xa, xb, za, zb in holes:

            def p(x, z, depth=0.0, fa=fa, n_out=n_out):
                return fa.origin + x * fa.u + (z - fa.origin[2]) * Z - depth * n_out

            cuts = [x for x in xs if xa <= x <= xb]
            for ca, cb in zip(cuts[:-1], cuts[1:]):
                walls.quad(p(ca, za), p(cb, za), p(cb, za, d), p(ca, za, d), normal=Z)
                walls.quad(p(ca, zb), p(cb, zb), p(cb, zb, d), p(ca, zb, d), normal=-Z)
                glass.quad(p(ca, za, d), p(cb, za, d), p(cb, zb, d), p(ca, zb, d), normal=n_out)
            walls.quad(p(xa, za), p(xa, zb), p(xa, zb, d), p(xa, za, d), normal=fa.u)
            walls.quad(p(xb, za), p(xb, zb), p(xb, zb, d), p(xb, za, d), normal=-fa.u)
        roof_ring += [P[-1, i] for i in range(nx - 1)]
    ring = np.array(roof_ring)
    centre = ring.mean(axis=0)
    m = len(ring)
    walls.add(np.vstack([centre, ring]), [[0, 1 + k, 1 + (k + 1) % m] for k in range(m)])
    return walls.build(), glass.build(), top


# ----------------------------------------------------------------------------- actors and props


def car_meshes(st: CarStyle):
    """(body+cabin mesh, headlight mesh, headlight positions) in the car frame."""
    L, W, c, h = st.length_m, st.width_m, st.clearance_m, st.body_height_m
    body = MeshBuilder()
    body.aabox([-L / 2, -W / 2, c], [L / 2, W / 2, c + h])
    zb, zt = c + h, c + h + st.cabin_height_m
    cx0, cx1 = -L / 2 + 0.5, -L / 2 + 0.5 + st.cabin_length_m
    wb, wt, tp = W / 2 - 0.08, W / 2 - 0.18, st.cabin_taper_m
    bottom = [[cx0, -wb, zb], [cx1, -wb, zb], [cx1, wb, zb], [cx0, wb, zb]]
    top = [[cx0 + tp * 0.6, -wt, zt], [cx1 - tp, -wt, zt], [cx1 - tp, wt, zt], [cx0 + tp * 0.6, wt, zt]]
    body.prism(bottom, top, cap_bottom=False)  # open base: the cabin/body seam is a boundary line
    lights = MeshBuilder()
    zl = c + h - 0.2
    pos = []
    for s in (-1.0, 1.0):
        y = s * (W / 2 - 0.3)
        lights.aabox([L / 2, y - 0.15, zl - 0.06], [L / 2 + 0.03, y + 0.15, zl + 0.06])
        pos.append(np.array([L / 2 + 0.04, y, zl]))
    return body.build(), lights.build(), pos


def pedestrian_mesh(st: PedestrianStyle):
    H, W, D = st.height_m, st.width_m, st.depth_m
    b = MeshBuilder()
    leg_h, torso_h = 0.48 * H, 0.36 * H
    head = H - leg_h - torso_h
    b.aabox([-D / 2, -0.7 * W / 2, 0.0], [D / 2, 0.7 * W / 2, leg_h])
    b.aabox([-D / 2, -W / 2, leg_h], [D / 2, W / 2, leg_h + torso_h])
    b.aabox([-head / 2, -head / 2.2, leg_h + torso_h], [head / 2, head / 2.2, H])
    return b.build()


def lamp_meshes(xy, toward, base_z: float, st: LampStyle):
    """Pole+arm mesh, head mesh and the head's world position. ``toward``: unit 2D vector to the road."""
    pole = MeshBuilder()
    pole.cylinder(st.pole_radius_m, base_z, base_z + st.height_m, xy)
    t = np.array([toward[0], toward[1], 0.0])
    a = np.array([xy[0], xy[1], base_z + st.height_m - 0.1])
    b = a + t * st.arm_m
    pole.member(a - t * 0.05, b, 0.1)
    hx, hy, hz = st.head_size_m
    head = MeshBuilder()
    T = np.eye(4)
    T[:3, :3] = np.stack([t, np.cross(Z, t), Z], axis=1)
    T[:3, 3] = b - Z * (0.05 + hz / 2)
    head.box([hx, hy, hz], T)
    return pole.build(), head.build(), b - Z * (0.07 + hz)


def sign_meshes(xy, facing, base_z: float, st: SignStyle):
    pole = MeshBuilder()
    pole.cylinder(st.pole_radius_m, base_z, base_z + st.height_m, xy)
    f = np.array([facing[0], facing[1], 0.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([f, np.cross(Z, f), Z], axis=1)
    T[:3, 3] = [
        xy[0] + f[0] * (st.pole_radius_m + st.plate_thickness_m / 2),
        xy[1] + f[1] * (st.pole_radius_m + st.plate_thickness_m / 2),
        base_z + st.height_m - st.plate_size_m / 2,
    ]
    plate = MeshBuilder()
    plate.box([st.plate_thickness_m, st.plate_size_m, st.plate_size_m], T)
    return pole.build(), plate.build()


def bridge_meshes(a, b, base_z: float, st: BridgeStyle):
    """Deck mesh and truss mesh of a footbridge from a to b (2D points), crossing a road."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    L = float(np.linalg.norm(d))
    x = np.array([d[0] / L, d[1] / L, 0.0])
    y = np.cross(Z, x)
    z0 = base_z + st.clearance_m
    mid = np.array([(a[0] + b[0]) / 2, (a[1] + b[1]) / 2, z0 + st.deck_thickness_m / 2])
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, Z], axis=1)
    T[:3, 3] = mid
    deck = MeshBuilder()
    deck.box([L, st.deck_width_m, st.deck_thickness_m], T)
    truss = MeshBuilder()
    A = np.array([a[0], a[1], 0.0])
    s = st.member_m
    zt = z0 + st.deck_thickness_m
    nb = max(2, int(round(L / st.bay_m)))
    for side in (-1.0, 1.0):
        off = y * side * (st.deck_width_m / 2 - s / 2)
        lo = lambda k, off=off: A + x * (L * k / nb) + off + Z * (zt + s / 2)  # noqa: E731
        hi = lambda k, off=off: A + x * (L * k / nb) + off + Z * (zt + st.truss_height_m)  # noqa: E731
        truss.member(lo(0), lo(nb), s)
        truss.member(hi(0), hi(nb), s)
        for k in range(nb + 1):
            truss.member(lo(k), hi(k), s)
        for k in range(nb):
            truss.member(lo(k), hi(k + 1), s) if k % 2 == 0 else truss.member(hi(k), lo(k + 1), s)
    # Piers at both ends, down to the sidewalk.
    for p in (a + (b - a) * 0.02, b - (b - a) * 0.02):
        for side in (-1.0, 1.0):
            c = np.array([p[0], p[1], 0.0]) + y * side * (st.deck_width_m / 2 - 0.3)
            truss.aabox([c[0] - 0.2, c[1] - 0.2, base_z], [c[0] + 0.2, c[1] + 0.2, z0])
    return deck.build(), truss.build()
