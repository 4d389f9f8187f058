"""World layer: procedural town, 3D line ground truth, drive planner, textures, recipe."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from plvo_bench.errors import ScenarioError
from plvo_bench.scenario import CameraSpec, DriveSpec, WorldSpec
from plvo_bench.world import build_world, plan_drive, plot_world_topview
from plvo_bench.world.lines3d import mesh_lines
from plvo_bench.world.textures import texture_file, texture_image
from plvo_bench.world.town import triangle_count
from plvo_bench.world.types import SEMANTICS

TINY = WorldSpec(
    blocks_x=1,
    blocks_y=1,
    floors_min=2,
    floors_max=3,
    bridge=True,
    parked_cars=2,
    moving_cars=2,
    pedestrians=2,
    signs=2,
)


@pytest.fixture(scope="module")
def tiny():
    return build_world(TINY, seed=3)


@pytest.fixture(scope="module")
def tiny_drive(tiny):
    return plan_drive(tiny, DriveSpec(), CameraSpec(), seed=3)


def _arrays(w):
    out = []
    for o in w.objects:
        out += [o.name, o.instance_id, o.vertices, o.faces, o.uv if o.uv is not None else np.zeros(0)]
    return out + [w.lines.line_id, w.lines.endpoints, w.lines.normals, w.lines.instance_id]


def test_same_seed_is_bit_identical_and_seed_matters(tiny):
    again = build_world(TINY, seed=3)
    a, b = _arrays(tiny), _arrays(again)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        if isinstance(x, np.ndarray):
            assert x.shape == y.shape and x.dtype == y.dtype and np.array_equal(x, y)
        else:
            assert x == y
    other = build_world(TINY, seed=4)
    bv = lambda w: np.concatenate([o.vertices for o in w.objects if o.semantic == "building"])  # noqa: E731
    assert bv(tiny).shape != bv(other).shape or not np.array_equal(bv(tiny), bv(other))
    d1 = plan_drive(tiny, DriveSpec(), CameraSpec(), seed=3)
    d2 = plan_drive(again, DriveSpec(), CameraSpec(), seed=3)
    assert np.array_equal(d1.T_world_left, d2.T_world_left) and np.array_equal(d1.speed_mps, d2.speed_mps)


def test_objects_ids_semantics_and_budget(tiny):
    ids = [o.instance_id for o in tiny.objects]
    assert min(ids) >= 1 and len(set(ids)) == len(ids)
    assert len({o.name for o in tiny.objects}) == len(tiny.objects)
    assert all(o.semantic in SEMANTICS for o in tiny.objects)
    assert all(o.material in tiny.materials for o in tiny.objects)
    sems = {o.semantic for o in tiny.objects}
    assert {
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
    } <= sems
    assert 1000 < triangle_count(tiny) < 10000
    assert len(np.unique(tiny.lines.line_id)) == len(tiny.lines)
    # Closed assets have outward normals (positive volume): the renderer's one-sided BSDFs rely on it.
    for o in tiny.objects:
        if o.semantic in ("car", "pedestrian", "sign", "lamp"):
            m = trimesh.Trimesh(o.vertices, o.faces)
            assert m.volume > 0, o.name


def test_box_gives_exactly_12_lines_with_face_normals():
    b = trimesh.creation.box(extents=[1.0, 2.0, 3.0])
    segs, nrm = mesh_lines(b.vertices, b.faces)
    assert len(segs) == 12
    lengths = np.sort(np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1))
    assert np.allclose(lengths, np.repeat([1.0, 2.0, 3.0], 4))
    d = (segs[:, 1] - segs[:, 0]) / lengths.max()
    assert np.allclose(np.einsum("ij,ij->i", nrm[:, 0], nrm[:, 1]), 0.0)  # 90 deg creases
    assert np.allclose(np.einsum("ij,ij->i", nrm[:, 0], d), 0.0)
    # A subdivided box face must still give maximal (merged) segments.
    sub = b.subdivide().subdivide()
    assert len(mesh_lines(sub.vertices, sub.faces)[0]) == 12


def test_line_endpoints_lie_on_their_object(tiny):
    by = tiny.object_by_instance()
    rng = np.random.default_rng(0)
    for inst in np.unique(tiny.lines.instance_id):
        o = by[int(inst)]
        m = tiny.lines.instance_id == inst
        ep = tiny.lines.endpoints[m]
        if len(ep) > 40:
            ep = ep[rng.choice(len(ep), 40, replace=False)]
        pts = np.concatenate([ep[:, 0], ep[:, 1], ep.mean(axis=1)])
        _, dist, _ = trimesh.Trimesh(o.vertices, o.faces, process=False).nearest.on_surface(pts)
        assert dist.max() < 1e-6, (o.name, dist.max())


def test_markings_give_outline_lines(tiny):
    marks = [o for o in tiny.objects if o.semantic == "marking"]
    assert marks
    for o in marks:
        m = tiny.lines.instance_id == o.instance_id
        assert m.sum() == 4 * (len(o.faces) // 2)  # four outline edges per stripe / dash
        n = tiny.lines.normals[m]
        assert np.allclose(n, [0.0, 0.0, 1.0])  # boundary edges: both rows = the face normal
        assert np.allclose(tiny.lines.endpoints[m][..., 2], o.vertices[0, 2])
        assert 0.0 < o.vertices[0, 2] < 0.02


def test_facade_windows_are_recessed_creases(tiny):
    b = next(
        o for o in tiny.objects if o.semantic == "building" and f"{o.name}_glass" in {x.name for x in tiny.objects}
    )
    glass = next(o for o in tiny.objects if o.name == f"{b.name}_glass")
    lines = tiny.lines.subset(tiny.lines.instance_id == b.instance_id)
    # Walls + panes form one conforming mesh: its only open edges are at the building's base.
    mm = trimesh.util.concatenate([trimesh.Trimesh(b.vertices, b.faces), trimesh.Trimesh(glass.vertices, glass.faces)])
    mm.merge_vertices()
    open_edges = trimesh.grouping.group_rows(mm.edges_sorted, require_count=1)
    assert np.allclose(mm.vertices[mm.edges_sorted[open_edges]][..., 2], b.vertices[:, 2].min())
    # Each pane's side edges are creases between reveal and glass (90 deg), owned by the building.
    q = glass.vertices.reshape(-1, 4, 3)
    A, B = lines.endpoints[:, 0], lines.endpoints[:, 1]

    def on_segment(p):
        d = B - A
        t = np.clip(np.einsum("ij,ij->i", p - A, d) / np.einsum("ij,ij->i", d, d), 0, 1)
        return np.linalg.norm(A + t[:, None] * d - p, axis=1) < 1e-9

    for piece in q[:8]:
        hit = on_segment(piece[0]) & on_segment(piece[1])  # the pane's bottom edge
        assert hit.sum() == 1
        n = lines.normals[hit][0]
        assert abs(n[0] @ n[1]) < 1e-9  # reveal floor (up) vs glass (out): 90 deg crease


def test_textured_objects_have_metric_uvs(tiny):
    o = next(o for o in tiny.objects if o.semantic == "sidewalk")
    mat = tiny.materials[o.material]
    assert mat.texture is not None and o.uv is not None and o.uv.shape == (len(o.vertices), 2)
    tri = o.vertices[o.faces]
    up = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2] > 0
    top = np.unique(o.faces[up])
    assert len(top) >= 4
    assert np.allclose(o.uv[top], o.vertices[top, :2] / mat.texture_scale_m)
    plain = [o for o in tiny.objects if tiny.materials[o.material].texture is None]
    assert plain and all(o.uv is None for o in plain)


def test_lights_and_emissive_materials(tiny):
    heads = [o for o in tiny.objects if o.semantic == "lamp"]
    lamps = [lt for lt in tiny.lights if lt.group == "street_lamp"]
    assert len(heads) == len(lamps) > 0
    assert all(np.allclose(lt.direction, [0, 0, -1]) and lt.actor is None for lt in lamps)
    assert all("night" in tiny.materials[o.material].emissive_in for o in heads)
    hl = [lt for lt in tiny.lights if lt.group == "headlight"]
    assert len(hl) == 2 * TINY.moving_cars and all(lt.actor in tiny.actors for lt in hl)
    hl_objs = [o for o in tiny.objects if o.name.endswith("_headlights")]
    assert all(set(tiny.materials[o.material].emissive_in) >= {"night", "glare"} for o in hl_objs)


def test_actor_poses_move_dynamic_objects(tiny):
    dyn = [o for o in tiny.objects if o.dynamic]
    assert {o.semantic for o in dyn} >= {"car", "pedestrian"}
    car = next(o for o in dyn if o.semantic == "car")
    a = tiny.actors[car.actor]
    L0, L1 = tiny.lines_at(0.0), tiny.lines_at(0.5)
    m = L0.instance_id == car.instance_id
    assert m.any()
    shift = np.linalg.norm(L1.endpoints[m] - L0.endpoints[m], axis=-1)
    assert np.allclose(shift, a.speed_mps * 0.5, atol=1e-6) or shift.max() > 0  # straight or turning
    assert shift.min() > 0
    static = np.array([not tiny.object_by_instance()[int(i)].dynamic for i in L0.instance_id])
    assert np.array_equal(L0.endpoints[static], L1.endpoints[static])
    # Actors stand on the ground (+z up) with the x axis along the direction of travel.
    T0, T1 = a.pose_at(0.0), a.pose_at(0.1)
    assert np.allclose(T0[:3, 2], [0, 0, 1])
    step = T1[:3, 3] - T0[:3, 3]
    assert step @ T0[:3, 0] > 0


def _drive_checks(world, drive, spec: DriveSpec, cam: CameraSpec, min_turn_deg: float):
    R = drive.T_world_left[:, :3, :3]
    assert np.allclose(np.einsum("nji,njk->nik", R, R), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    p = drive.T_world_left[:, :3, 3]
    assert len(drive) == spec.frames and np.allclose(np.diff(drive.timestamps), 1 / spec.fps)
    assert np.allclose(p[:, 2], cam.mount_height_m)
    # Full stop: identical positions and zero speed over at least the stop duration.
    still = drive.speed_mps == 0.0
    best, cur = 0, 0
    for s in still:
        cur = cur + 1 if s else 0
        best = max(best, cur)
    assert (best - 1) / spec.fps >= spec.stop_duration_s - 1e-9
    k0 = int(np.flatnonzero(still)[0])
    assert np.allclose(p[k0 : k0 + best], p[k0])
    # Speed never jumps (smooth accelerate/decelerate) and matches the motion.
    assert np.abs(np.diff(drive.speed_mps)).max() * spec.fps < 3.5
    step = np.linalg.norm(np.diff(p, axis=0), axis=1) * spec.fps
    assert np.allclose(step, 0.5 * (drive.speed_mps[1:] + drive.speed_mps[:-1]), atol=0.3)
    # Heading change (camera forward axis) and no sudden rotation.
    f = drive.T_world_left[:, :3, 2]
    h = np.degrees(np.unwrap(np.arctan2(f[:, 1], f[:, 0])))
    assert h.max() - h.min() >= min_turn_deg
    assert np.abs(np.diff(h)).max() < 12.0
    # On the road: never inside a building, sidewalk or curb footprint.
    for o in world.objects:
        if o.semantic in ("building", "sidewalk", "curb") and not o.dynamic:
            lo, hi = o.vertices[:, :2].min(0), o.vertices[:, :2].max(0)
            inside = np.all((p[:, :2] > lo - 0.3) & (p[:, :2] < hi + 0.3), axis=1)
            assert not inside.any(), o.name


def test_grid_drive_stops_turns_and_stays_on_the_road(tiny, tiny_drive):
    _drive_checks(tiny, tiny_drive, DriveSpec(), CameraSpec(), 60.0)


def test_drive_passes_under_the_bridge(tiny, tiny_drive):
    deck = next(o for o in tiny.objects if o.name == "bridge_deck")
    lo, hi = deck.vertices.min(0), deck.vertices.max(0)
    p = tiny_drive.T_world_left[:, :3, 3]
    under = np.all((p[:, :2] > lo[:2]) & (p[:, :2] < hi[:2]), axis=1)
    assert under.any() and lo[2] > CameraSpec().mount_height_m + 2.0


def test_drive_keeps_clear_of_cars_and_sees_moving_cars(tiny, tiny_drive):
    rig = CameraSpec().rig()
    seen = 0
    for k, t in enumerate(tiny_drive.timestamps):
        Tc = tiny_drive.T_world_left[k]
        poses = tiny.actor_poses(float(t))
        for o in tiny.objects:
            if o.semantic != "car":
                continue
            v = o.vertices
            if o.dynamic:
                T = poses[o.actor]
                v = v @ T[:3, :3].T + T[:3, 3]
            lo, hi = v[:, :2].min(0), v[:, :2].max(0)
            # The ego body (about 1.8 m wide) around the camera never overlaps another car.
            assert not np.all((Tc[:2, 3] > lo - 1.0) & (Tc[:2, 3] < hi + 1.0)), (o.name, t)
            if o.dynamic and not o.name.endswith("headlights"):
                pc = (v.mean(0) - Tc[:3, 3]) @ Tc[:3, :3]
                uv, z = rig.intrinsics.project(pc[None])
                if 1.0 < z[0] < 60.0 and rig.intrinsics.in_image(uv)[0]:
                    seen += 1
    assert seen >= 5  # moving cars are in view for several frames: dynamic masking matters


def test_corridor_layout_and_default_budget():
    w = build_world(WorldSpec(layout="corridor", blocks_x=1, floors_max=4), seed=1)
    d = plan_drive(w, DriveSpec(), CameraSpec(pitch_deg=5.0), seed=1)
    _drive_checks(w, d, DriveSpec(), CameraSpec(), 1.0)
    f = d.T_world_left[:, :3, 2]
    assert np.allclose(np.degrees(np.arcsin(-f[:, 2])), 5.0)  # pitched down
    default = build_world(WorldSpec(), seed=0)
    assert triangle_count(default) < 150_000


def test_too_short_drive_is_a_clear_error(tiny):
    with pytest.raises(ScenarioError, match="drive.frames"):
        plan_drive(tiny, DriveSpec(frames=20, turns=2, stops=2), CameraSpec(), seed=0)


def test_bad_recipe_names_file_and_key(tmp_path):
    from pathlib import Path

    src = (Path(__file__).resolve().parents[1] / "scenes" / "urban.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(src.replace('window_material = "glass"', 'window_material = "nope"'))
    with pytest.raises(ScenarioError) as e:
        build_world(dataclasses.replace(TINY, recipe=str(bad)), seed=0)
    assert "bad.toml" in str(e.value) and "building.window_material" in str(e.value)
    bad.write_text(src.replace('texture = "brick"', 'texture = "marble"', 1))
    with pytest.raises(ScenarioError, match="texture"):
        build_world(dataclasses.replace(TINY, recipe=str(bad)), seed=0)
    with pytest.raises(ScenarioError, match="<file>"):
        build_world(dataclasses.replace(TINY, recipe="does_not_exist"), seed=0)


@pytest.mark.parametrize("section,key", [("building", "roof_material"), ("road", "ground_material")])
def test_recipe_rejects_removed_material_keys(tmp_path, section, key):
    """Roofs take the facade's material and the ground plane the asphalt's: a key that
    pretended to choose them is refused like any unknown key, in one line."""
    from pathlib import Path

    from plvo_bench.world.assets import load_recipe

    src = (Path(__file__).resolve().parents[1] / "scenes" / "urban.toml").read_text()
    bad = tmp_path / "old.toml"
    bad.write_text(src.replace(f"[{section}]\n", f'[{section}]\n{key} = "metal"\n', 1))
    with pytest.raises(ScenarioError) as e:
        load_recipe(bad)
    msg = str(e.value)
    assert f"{section}.{key}" in msg and "old.toml" in msg and "known keys" in msg and "\n" not in msg


def test_textures_are_deterministic_seamless_and_cached(tmp_path):
    a, b = texture_image("brick", 128), texture_image("brick", 128)
    assert np.array_equal(a, b) and a.shape == (128, 128, 3) and 0 <= a.min() and a.max() <= 1
    assert not np.array_equal(texture_image("concrete", 128), texture_image("asphalt", 128))
    for kind in ("concrete", "asphalt"):
        g = texture_image(kind, 128).mean(-1)
        wrap = np.abs(g[:, 0] - g[:, -1]).mean()
        inner = np.abs(np.diff(g, axis=1)).mean()
        assert wrap < 3 * inner  # the seam is no worse than any neighbouring column pair
    p = texture_file("tiles", tmp_path, size=64, tint=(0.4, 0.4, 0.4))
    mtime = p.stat().st_mtime_ns
    assert texture_file("tiles", tmp_path, size=64, tint=(0.4, 0.4, 0.4)) == p and p.stat().st_mtime_ns == mtime
    assert not list(tmp_path.glob(".*tmp*"))


def test_topview_png(tiny, tiny_drive, tmp_path):
    out = plot_world_topview(tiny, tiny_drive, tmp_path / "top.png")
    assert out.is_file() and out.stat().st_size > 10_000


def test_drive_pose_at_is_the_continuous_trajectory_of_the_frames(tiny_drive):
    d = tiny_drive
    # at frame timestamps it is the frame poses, bit for bit
    assert np.array_equal(d.motion.poses_at(d.timestamps), d.T_world_left)
    assert np.array_equal(d.pose_at(float(d.timestamps[5])), d.T_world_left[5])
    # between frames the camera moves at the planned speed (finite difference over 1 ms)
    moving = np.flatnonzero(d.speed_mps > 2.0)
    for k in moving[:5]:
        t = float(d.timestamps[k]) + 0.037
        c0, c1 = d.pose_at(t - 5e-4)[:3, 3], d.pose_at(t + 5e-4)[:3, 3]
        v = np.linalg.norm(c1 - c0) / 1e-3
        assert abs(v - float(d.motion.speed_at(t))) < 0.02 * v
    head = d.head(4)
    assert len(head) == 4 and head.motion is d.motion
    assert np.array_equal(head.pose_at(0.05), d.pose_at(0.05))
