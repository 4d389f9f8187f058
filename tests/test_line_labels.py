"""Complete 2D line labels (issue 25 item 7): the GT length rule scales with the image,
the SOLD2 export cuts by the same rule, and pole silhouettes are a per-frame GT class."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import TINY

from plvo_bench.conventions import Intrinsics, StereoRig, invert, look_at, transform
from plvo_bench.dataset.export_sold2 import ExportConfig, ExportError, export_min_length_px, validate_config
from plvo_bench.eval import matching as mt
from plvo_bench.gt.correspondences import gt_line_matches
from plvo_bench.gt.lines2d import Lines2D, gt_min_length_px, project_lines
from plvo_bench.gt.silhouettes import (
    decode_silhouette_id,
    frame_lines,
    project_silhouettes,
    tangent_points,
)
from plvo_bench.jobs.render import prepare
from plvo_bench.render.renderer import GeometryRenderer
from plvo_bench.scenario import load_scenario
from plvo_bench.world.assets import MeshBuilder
from plvo_bench.world.types import Cylinder, LineSet, Material, World, WorldObject

# ----------------------------------------------------------------------------- length rule


def test_length_rule_scales_with_the_image():
    assert gt_min_length_px(640, 480) == pytest.approx(10.0)  # the old fixed cut, at VGA
    assert gt_min_length_px(96, 72) == pytest.approx(1.5)
    # an isotropic rescale maps the render's cut onto the rule at the new size
    for s in (0.5, 4.0, 16.0 / 3.0):
        assert gt_min_length_px(96 * s, 72 * s) == pytest.approx(gt_min_length_px(96, 72) * s, rel=1e-12)


def test_project_lines_default_cut_is_the_rule():
    intr = Intrinsics.from_fov(96, 72, 90.0)
    # a 3 px and a 1 px horizontal segment on a wall 5 m ahead (camera looks along +z)
    z, f = 5.0, intr.fx
    ep = np.array([[[0, 0, z], [3 * z / f, 0, z]], [[0, 0.5, z], [1 * z / f, 0.5, z]]], float)
    ls = LineSet(np.array([100000, 100001]), ep, np.zeros((2, 2, 3)), np.array([1, 1]))
    depth = np.full((72, 96), z, np.float32)
    out = project_lines(ls, intr, np.eye(4), depth)
    assert out.line_id.tolist() == [100000]  # 3 px >= 1.5 px kept; 1 px dropped
    assert out.lengths[0] == pytest.approx(3.0, abs=1e-4)


def test_export_cut_equals_the_render_rule_at_the_export_size():
    render = Intrinsics.from_fov(96, 72, 90.0)
    cfg = validate_config(ExportConfig(size=(288, 384)))  # x4, aspect kept
    assert export_min_length_px(cfg, render) == pytest.approx(gt_min_length_px(384, 288), rel=1e-12)
    assert export_min_length_px(cfg, render) == pytest.approx(4 * gt_min_length_px(96, 72), rel=1e-12)
    # 512x512 from 96x72 stretches y by 7.11: the cut is the render's cut on that axis
    sq = validate_config(ExportConfig())
    assert sq.min_length_px is None
    assert export_min_length_px(sq, render) == pytest.approx(1.5 * 512 / 72, rel=1e-12)
    assert export_min_length_px(sq, render) > gt_min_length_px(512, 512)
    # an explicit cut the GT cannot fill is refused, naming the key; one above it is kept
    with pytest.raises(ExportError, match="min_length_px"):
        export_min_length_px(validate_config(ExportConfig(min_length_px=8.0)), render)
    assert export_min_length_px(validate_config(ExportConfig(min_length_px=12.0)), render) == 12.0
    with pytest.raises(ExportError, match="silhouettes"):
        validate_config(ExportConfig(silhouettes="yes"))  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- crosswalk at 96x72


@pytest.fixture(scope="module")
def tiny_frame():
    sc = load_scenario(TINY)
    prep = prepare(sc, 2)
    rig = sc.camera.rig()
    geo = GeometryRenderer(prep.world, rig, with_position=False, variant=sc.render.variant)
    t, T = float(prep.drive.timestamps[0]), prep.drive.T_world_left[0]
    gt = geo.render(t, T).left
    return prep.world, rig.intrinsics, T, gt, project_lines(prep.world.lines_at(t), rig.intrinsics, T, gt.depth)


def _stripe_edges(world: World, lines: LineSet) -> np.ndarray:
    """Indices of the crosswalk stripes' edges: marking lines of a 0.5 m stripe end
    (``crosswalk_stripe_m``) and the long edges that meet them (a dash is 0.15 m wide)."""
    objs = world.object_by_instance()
    mark = np.array([objs[int(i)].semantic == "marking" for i in lines.instance_id])
    length = np.linalg.norm(lines.endpoints[:, 1] - lines.endpoints[:, 0], axis=1)
    ends = {tuple(np.round(p, 6)) for p in lines.endpoints[mark & (np.abs(length - 0.5) < 1e-6)].reshape(-1, 3)}
    touch = np.array([any(tuple(np.round(p, 6)) in ends for p in e) for e in lines.endpoints])
    return np.flatnonzero(mark & touch)


def test_crosswalk_stripe_edges_are_labelled_at_96x72(tiny_frame):
    """Every stripe edge the instance mask shows (both ends and the middle next to a pixel of
    the markings) and that projects to >= 2 px has a GT piece; the old 10 px cut kept none of
    the 3-6 px stripe ends and only the longest sides."""
    world, intr, T, gt, lines2d = tiny_frame
    lines = world.lines_at(0.0)
    Tc = invert(T)
    checked = 0
    for j in _stripe_edges(world, lines):
        p = transform(Tc, lines.endpoints[j])
        if (p[:, 2] < 0.1).any():
            continue
        uv, _ = intr.project(np.vstack([p, p.mean(0)]))
        if not ((uv >= 0).all() and (uv[:, 0] <= intr.width - 1).all() and (uv[:, 1] <= intr.height - 1).all()):
            continue
        if np.linalg.norm(uv[1] - uv[0]) < 2.0:
            continue
        cr = np.round(uv).astype(int)
        seen = all(
            (gt.instance[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2] == lines.instance_id[j]).any() for c, r in cr
        )
        if not seen:
            continue
        checked += 1
        mine = lines2d.line_id == lines.line_id[j]
        assert mine.any(), f"stripe edge {lines.line_id[j]} ({np.linalg.norm(uv[1] - uv[0]):.2f} px) is unlabelled"
        assert lines2d.lengths[mine].sum() >= 0.8 * np.linalg.norm(uv[1] - uv[0])
    assert checked >= 20  # measured: 27 stripe edges of the frame pass the mask check


# ----------------------------------------------------------------------------- pole silhouettes


def test_tangent_points_satisfy_the_tangency_condition():
    """Independent check of the closed form: the tangent plane's normal (p - axis) / r is
    orthogonal to the ray from the camera centre, |p - axis| = r, and side 0 is on the left."""
    rng = np.random.default_rng(3)
    centres = rng.uniform(-20, 20, (200, 2))
    radii = rng.uniform(0.02, 0.5, 200)
    cam = np.array([0.3, -0.7, 1.6])
    tp, ok = tangent_points(centres, radii, cam)
    assert ok.all()
    for s in range(2):
        n = (tp[:, s] - centres) / radii[:, None]
        ray = tp[:, s] - cam[:2]
        cos = np.einsum("ij,ij->i", n, ray) / np.linalg.norm(ray, axis=1)
        assert np.abs(cos).max() < 1e-9
        assert np.abs(np.linalg.norm(tp[:, s] - centres, axis=1) - radii).max() < 1e-12
    # left: the tangent point lies counter-clockwise (seen from above) of the axis direction
    d, lt = centres - cam[:2], tp[:, 0] - cam[:2]
    assert (d[:, 0] * lt[:, 1] - d[:, 1] * lt[:, 0] > 0).all()
    # a camera inside the radius sees no silhouette
    assert not tangent_points(np.zeros((1, 2)), np.array([1.0]), cam * 0.1)[1].any()


def _pole_world() -> World:
    """Ground, one 16-sided lamp-style pole (r = 8 cm, 4 m ahead) and a box hiding its foot."""
    mats = {"m": Material("m", (0.5, 0.5, 0.5))}
    g = MeshBuilder()
    g.quad([-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0], normal=np.array([0.0, 0.0, 1.0]))
    p = MeshBuilder()
    p.cylinder(0.08, 0.0, 5.0, (4.0, 0.3))
    b = MeshBuilder()
    T = np.eye(4)
    T[:3, 3] = [2.0, 0.3, 0.6]
    b.box([0.2, 0.6, 1.2], T)  # top 1.2 m at 2 m: hides the pole below 0.8 m
    objs = [
        WorldObject("ground", 1, "road", *g.build(), "m"),
        WorldObject("pole", 2, "pole", *p.build(), "m"),
        WorldObject("box", 3, "car", *b.build(), "m"),
    ]
    return World(0, mats, objs, LineSet.empty(), [], {}, cylinders=[Cylinder(2, (4.0, 0.3), 0.0, 5.0, 0.08)])


@pytest.fixture(scope="module")
def pole_view():
    world = _pole_world()
    rig = StereoRig(Intrinsics.from_fov(160, 120, 60.0), 0.3)
    T = look_at(np.array([0.0, 0.0, 1.6]), np.array([1.0, 0.0, 1.6]))
    T2 = look_at(np.array([1.0, 0.0, 1.6]), np.array([2.0, 0.0, 1.6]))  # one step forward
    geo = GeometryRenderer(world, rig, with_position=False)
    return world, rig, [(Tk, geo.render(0.0, Tk)) for Tk in (T, T2)]


def test_silhouettes_lie_on_the_rendered_mask_boundary(pole_view):
    """The silhouette of each side runs along the boundary of the pole's instance mask (the
    GT pass samples pixel centres, so the boundary is known to +-0.5 px; the 16-gon lies at
    most 0.02 px inside the circle here). Measured: max |error| 0.18 px (left), 0.38 px
    (right) over every row. The box hides the foot: no silhouette below it."""
    world, rig, views = pole_view
    T, gt = views[0]
    out = project_silhouettes(world.cylinders, rig.intrinsics, T, gt.left.depth)
    inst, side = decode_silhouette_id(out.line_id)
    assert sorted(side.tolist()) == [0, 1] and set(inst.tolist()) == {2}
    assert (out.instance_id == 2).all() and out.silhouette.all()
    mask = gt.left.instance == 2
    hidden_from = np.flatnonzero((gt.left.instance == 3).any(1)).min()  # first row of the box
    for k in range(len(out)):
        x1, y1, x2, y2 = out.segments[k].astype(float)
        assert max(y1, y2) <= hidden_from + 1.0  # occluded part removed by the depth test
        rows = np.arange(int(np.ceil(min(y1, y2))) + 1, int(np.floor(max(y1, y2))))
        assert len(rows) > 50
        u = x1 + (rows - y1) / (y2 - y1) * (x2 - x1)
        cols = [np.flatnonzero(mask[r]) for r in rows]
        edge = np.array([c.min() - 0.5 if side[k] == 0 else c.max() + 0.5 for c in cols])
        assert np.abs(u - edge).max() <= 0.5
    left, right = out.segments[side == 0][0], out.segments[side == 1][0]
    assert left[0] < right[0]  # "left" is the camera's left in an upright image


def test_silhouettes_are_per_frame_and_never_matched(pole_view):
    """A silhouette's id names (object, side) in one view: the same id in the next frame or
    the other camera is another generator of the cylinder. GT line correspondences, matcher
    labels and triangulation ids leave them out; the detection GT keeps them."""
    world, rig, views = pole_view
    per_view = []
    for T, gt in views:
        per_view.append(frame_lines(LineSet.empty(), world.cylinders, rig.intrinsics, T, gt.left.depth))
        T_r = rig.right_pose(T)
        per_view.append(frame_lines(LineSet.empty(), world.cylinders, rig.intrinsics, T_r, gt.right.depth))
    for lines in per_view:
        assert lines.silhouette.sum() == 2 and len(lines.fixed_lines()) == 0
    a, b = per_view[0], per_view[2]  # left camera, frames 0 and 1
    assert set(a.line_id.tolist()) == set(b.line_id.tolist())  # same (object, side) ...
    assert not np.allclose(a.endpoints3d, b.endpoints3d)  # ... but another 3D generator
    for other in per_view[1:]:
        assert len(gt_line_matches(a, other)[0]) == 0
    # a detector segment on the silhouette gets no line id: it cannot make a match correct
    ids_a = mt.assign_line_ids(a.segments, a.segments, a.line_id)
    ids_b = mt.assign_line_ids(b.segments, b.segments, b.line_id)
    assert (ids_a == mt.NO_ID).all() and (ids_b == mt.NO_ID).all()
    assert (mt.line_match_labels(np.array([[0, 0], [1, 1]]), ids_a, ids_b) == -1).all()
    # a fixed 3D line piece next to silhouettes still pairs with itself across views
    crease = LineSet(
        np.array([300000]), np.array([[[6.0, -2.0, 1.0], [6.0, 2.0, 1.0]]]), np.zeros((1, 2, 3)), np.array([3])
    )
    both = [
        frame_lines(crease, world.cylinders, rig.intrinsics, T, np.full_like(gt.left.depth, 0.0)) for T, gt in views
    ]
    ia, ib, _ = gt_line_matches(both[0], both[1])
    assert both[0].line_id[ia].tolist() == [300000] and both[1].line_id[ib].tolist() == [300000]
    assert len(Lines2D.concat([both[0], both[1]])) == len(both[0]) + len(both[1])
