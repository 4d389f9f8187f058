"""Exact 2D line GT and point/line correspondences on analytic scenes (numpy ray casting)."""

from __future__ import annotations

import numpy as np
import pytest

from plvo_bench.conventions import Intrinsics, invert, look_at, project_world, transform
from plvo_bench.gt import (
    IGNORE,
    UNMATCHED,
    Lines2D,
    gt_line_matches,
    gt_point_matches,
    keypoint_match_labels,
    project_lines,
    reproject_points,
)
from plvo_bench.gt.correspondences import OCCLUDED, OUT_OF_VIEW, VISIBLE
from plvo_bench.world.types import LineSet

INTR = Intrinsics.from_fov(160, 120, 70.0)


# ----------------------------------------------------------------------------- synthetic scenes


def cam_rays(intr: Intrinsics, T_world_cam):
    """Per pixel centre: camera origin and world ray with unit z in the camera (t == z-depth)."""
    g = intr.pixel_grid()
    d_cam = np.stack([(g[..., 0] - intr.cx) / intr.fx, (g[..., 1] - intr.cy) / intr.fy, np.ones(g.shape[:2])], axis=-1)
    return T_world_cam[:3, 3], d_cam @ T_world_cam[:3, :3].T


def render_depth(intr, T_world_cam, boxes=(), planes=()):
    """z-depth of axis-aligned boxes (lo, hi) and planes (n, offset: n . x = offset); 0 = sky."""
    o, d = cam_rays(intr, T_world_cam)
    best = np.full(d.shape[:2], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo, hi in boxes:
            t1 = (np.asarray(lo) - o) / d
            t2 = (np.asarray(hi) - o) / d
            tn = np.nanmax(np.minimum(t1, t2), axis=-1)
            tf = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (tf >= tn) & (tn > 0)
            best = np.where(hit & (tn < best), tn, best)
        for n, off in planes:
            n = np.asarray(n, float)
            t = (off - n @ o) / (d @ n)
            best = np.where((t > 0) & (t < best), t, best)
    return np.where(np.isfinite(best), best, 0.0).astype(np.float32)


def box_lines(lo, hi, first_id=0, instance=1) -> LineSet:
    """The 12 edges of an axis-aligned box with the normals of their two faces."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    eps, nrm = [], []
    for a in range(3):
        b, c = [k for k in range(3) if k != a]
        for sb in (0, 1):
            for sc in (0, 1):
                p = lo.copy()
                p[b] = hi[b] if sb else lo[b]
                p[c] = hi[c] if sc else lo[c]
                q = p.copy()
                q[a] = hi[a]
                nb, nc = np.zeros(3), np.zeros(3)
                nb[b] = 1.0 if sb else -1.0
                nc[c] = 1.0 if sc else -1.0
                eps.append([p, q])
                nrm.append([nb, nc])
    n = len(eps)
    return LineSet(np.arange(first_id, first_id + n), np.array(eps), np.array(nrm), np.full(n, instance))


def segment_lines(endpoints, normal=(0.0, 0.0, 0.0), first_id=100, instance=2) -> LineSet:
    ep = np.asarray(endpoints, float).reshape(-1, 2, 3)
    nr = np.broadcast_to(np.asarray(normal, float), ep.shape).copy()
    return LineSet(np.arange(first_id, first_id + len(ep)), ep, nr, np.full(len(ep), instance))


# Camera at 1.5 m looking along world +y: camera x = world x, camera y = -world z.
T_CAM = look_at([0.0, 0.0, 1.5], [0.0, 10.0, 1.5])
WALL = ((0.0, 1.0, 0.0), 20.0)  # plane y = 20, facing the camera with normal -y
WALL_NORMAL = (0.0, -1.0, 0.0)


# ----------------------------------------------------------------------------- lines2d


def test_unoccluded_endpoints_project_exactly():
    depth = render_depth(INTR, T_CAM, planes=[WALL])
    ep = [[[-2.0, 10.0, 1.0], [1.5, 12.0, 2.5]], [[0.5, 8.0, 0.3], [-0.7, 15.0, 2.0]]]
    ls = segment_lines(ep, normal=WALL_NORMAL)
    out = project_lines(ls, INTR, T_CAM, depth)
    assert len(out) == 2
    uv, _ = project_world(INTR, T_CAM, ls.endpoints.reshape(-1, 3))
    expect = uv.reshape(2, 4).astype(np.float32)
    order = np.argsort(out.line_id)
    np.testing.assert_array_equal(out.segments[order], expect)
    np.testing.assert_array_equal(out.line_id[order], ls.line_id)
    np.testing.assert_array_equal(out.instance_id, [2, 2])
    np.testing.assert_array_equal(out.t_range[order], [[0.0, 1.0], [0.0, 1.0]])
    np.testing.assert_array_equal(out.endpoints3d[order], ls.endpoints)


def test_line_behind_box_is_split_with_the_right_gap():
    box = ([-0.5, 10.0, 0.5], [0.5, 11.0, 2.5])
    depth = render_depth(INTR, T_CAM, boxes=[box], planes=[WALL])
    # A horizontal line on the wall at eye height, behind the box.
    ls = segment_lines([[[-4.0, 20.0, 1.5], [4.0, 20.0, 1.5]]], normal=WALL_NORMAL)
    out = project_lines(ls, INTR, T_CAM, depth)
    assert len(out) == 2
    assert np.all(out.line_id == ls.line_id[0])
    order = np.argsort(out.segments[:, 0])
    seg, tr = out.segments[order], out.t_range[order]
    # Silhouette of the box in the image: its front face x = +-0.5 at y = 10.
    corners = np.array([[-0.5, 10.0, 1.5], [0.5, 10.0, 1.5]])
    (u_left, u_right), _ = project_world(INTR, T_CAM, corners)[0].T
    # The 3x3 max filter lets the line survive up to one pixel into the occluder.
    assert u_left - 0.5 <= seg[0, 2] <= u_left + 1.5
    assert u_right - 1.5 <= seg[1, 0] <= u_right + 0.5
    # Outer ends are the exact projections of the 3D endpoints.
    uv, _ = project_world(INTR, T_CAM, ls.endpoints[0])
    np.testing.assert_allclose(seg[0, :2], uv[0], atol=1e-4)
    np.testing.assert_allclose(seg[1, 2:], uv[1], atol=1e-4)
    assert tr[0, 0] == 0.0 and tr[1, 1] == 1.0 and tr[0, 1] < tr[1, 0]
    # 3D ends lie on the 3D line where the 2D ends are.
    uv3, _ = project_world(INTR, T_CAM, out.endpoints3d[order].reshape(-1, 3))
    np.testing.assert_allclose(uv3.reshape(2, 4), seg, atol=1e-3)
    # Without the box the line is one piece.
    full = project_lines(ls, INTR, T_CAM, render_depth(INTR, T_CAM, planes=[WALL]))
    assert len(full) == 1


def test_back_face_culling_removes_hidden_edges_of_a_box():
    lo, hi = np.array([1.0, 6.0, 0.0]), np.array([2.5, 8.0, 1.2])
    T = look_at([-1.0, 1.0, 4.0], (lo + hi) / 2)  # sees the front (-y), left (-x) and top faces
    ls = box_lines(lo, hi)
    hidden_corner = np.array([hi[0], hi[1], lo[2]])
    touches_hidden = np.array([np.any(np.all(np.isclose(e, hidden_corner), axis=1)) for e in ls.endpoints])
    assert touches_hidden.sum() == 3
    # Back faces alone (an all-sky depth buffer never occludes).
    sky = np.zeros((INTR.height, INTR.width), np.float32)
    out = project_lines(ls, INTR, T, sky, min_length_px=1)
    assert set(out.line_id) == set(ls.line_id[~touches_hidden])
    # With the real depth buffer silhouette and crease edges survive, each in one piece.
    depth = render_depth(INTR, T, boxes=[(lo, hi)])
    out = project_lines(ls, INTR, T, depth, min_length_px=1)
    assert sorted(out.line_id) == sorted(ls.line_id[~touches_hidden])
    np.testing.assert_allclose(np.sort(out.t_range, axis=0), np.sort(np.tile([0.0, 1.0], (9, 1)), axis=0))


def test_ground_markings_survive_at_grazing_angles():
    """Far on the ground one pixel spans metres of depth: the neighbourhood max keeps them."""
    ground = ((0.0, 0.0, 1.0), 0.0)
    depth = render_depth(INTR, T_CAM, planes=[ground])
    up = (0.0, 0.0, 1.0)
    ls = segment_lines(
        [
            [[-3.0, 40.0, 0.0], [3.0, 40.0, 0.0]],  # across, 40 m ahead
            [[1.0, 5.0, 0.0], [1.0, 60.0, 0.0]],  # along the road
            [[-1.2, 8.0, 0.0], [-1.7, 30.0, 0.0]],
        ],
        normal=up,
    )
    out = project_lines(ls, INTR, T_CAM, depth, min_length_px=1)
    assert sorted(out.line_id) == sorted(ls.line_id)
    np.testing.assert_array_equal(out.t_range, np.tile([0.0, 1.0], (3, 1)))
    # The same lines seen from below the ground (back faces) vanish.
    below = look_at([0.0, 0.0, -1.5], [0.0, 10.0, -1.5])
    assert len(project_lines(ls, INTR, below, np.zeros_like(depth))) == 0


def test_clipping_at_image_border_and_near_plane():
    depth = np.zeros((INTR.height, INTR.width), np.float32)
    # A horizontal line much wider than the view, on the optical axis row.
    ls = segment_lines([[[-50.0, 10.0, 1.5], [50.0, 10.0, 1.5]]])
    out = project_lines(ls, INTR, T_CAM, depth)
    assert len(out) == 1
    x1, y1, x2, y2 = out.segments[0]
    assert abs(x1 - (-0.5)) < 1e-4 and abs(x2 - (INTR.width - 0.5)) < 1e-4
    assert abs(y1 - INTR.cy) < 1e-4 and abs(y2 - INTR.cy) < 1e-4
    np.testing.assert_allclose(
        out.t_range[0],
        [0.5 - 0.5 * 10 / 50 * (INTR.cx + 0.5) / INTR.fx, 0.5 + 0.5 * 10 / 50 * (INTR.width - 0.5 - INTR.cx) / INTR.fx],
    )
    # A line running from behind the camera forward, clipped at a 2 m near plane.
    ls = segment_lines([[[0.3, -5.0, 1.2], [0.3, 10.0, 1.2]]])
    out = project_lines(ls, INTR, T_CAM, depth, near_m=2.0)
    assert len(out) == 1
    p_cam = transform(invert(T_CAM), out.endpoints3d[0])
    np.testing.assert_allclose(p_cam[0, 2], 2.0, atol=1e-9)
    np.testing.assert_allclose(out.t_range[0], [7.0 / 15.0, 1.0], atol=1e-12)
    uv, _ = INTR.project(p_cam)
    np.testing.assert_allclose(out.segments[0], uv.reshape(4), atol=1e-4)
    # Entirely behind the camera: nothing.
    behind = segment_lines([[[0.3, -5.0, 1.2], [0.3, -1.0, 1.2]]])
    assert len(project_lines(behind, INTR, T_CAM, depth)) == 0


def test_min_length_drops_short_pieces():
    depth = np.zeros((INTR.height, INTR.width), np.float32)
    px = 10.0 / INTR.fx  # metres per pixel at 10 m
    ls = segment_lines([[[0.0, 10.0, 1.5], [5 * px, 10.0, 1.5]], [[0.0, 10.0, 1.0], [15 * px, 10.0, 1.0]]])
    out = project_lines(ls, INTR, T_CAM, depth, min_length_px=10)
    np.testing.assert_array_equal(out.line_id, [ls.line_id[1]])
    np.testing.assert_allclose(out.lengths, [15.0], atol=1e-3)


# ----------------------------------------------------------------------------- points


def test_fronto_parallel_plane_with_known_motion_gives_exact_uv():
    T_a = look_at([0.0, 0.0, 1.5], [0.0, 10.0, 1.5])
    t = np.array([0.5, -0.2, 1.0])  # camera-frame motion (x right, y down, z forward)
    T_b = T_a.copy()
    T_b[:3, 3] += T_a[:3, :3] @ t
    da = render_depth(INTR, T_a, planes=[WALL])
    db = render_depth(INTR, T_b, planes=[WALL])
    rng = np.random.default_rng(0)
    uv = rng.uniform([10, 10], [150, 110], size=(50, 2))
    uv_b, valid = gt_point_matches(uv, da, T_a, INTR, db, T_b)
    z = 20.0  # fronto-parallel wall: z-depth 20 m everywhere in view a
    x, y = (uv[:, 0] - INTR.cx) / INTR.fx * z, (uv[:, 1] - INTR.cy) / INTR.fy * z
    exp = np.stack([INTR.fx * (x - t[0]) / (z - t[2]) + INTR.cx, INTR.fy * (y - t[1]) / (z - t[2]) + INTR.cy], axis=1)
    inside = INTR.in_image(exp)
    np.testing.assert_array_equal(valid, inside)
    np.testing.assert_allclose(uv_b[valid], exp[valid], atol=1e-6)
    assert valid.sum() > 30


def _segment_hits_box(o, p, lo, hi):
    d = p - o
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tn, tf = np.nanmax(np.minimum(t1, t2)), np.nanmin(np.maximum(t1, t2))
    return tf >= tn and 0 < tn < 1


def test_occlusion_detected():
    box = (np.array([-0.3, 12.0, 0.0]), np.array([0.3, 12.6, 3.0]))
    T_a = look_at([-1.5, 0.0, 1.5], [-1.5, 10.0, 1.5])
    T_b = look_at([1.5, 0.0, 1.5], [1.5, 10.0, 1.5])
    da = render_depth(INTR, T_a, boxes=[box], planes=[WALL])
    db = render_depth(INTR, T_b, boxes=[box], planes=[WALL])
    uv = np.stack([np.arange(0.0, INTR.width, 2.0), np.full(INTR.width // 2, 70.0)], axis=1)
    rp = reproject_points(uv, da, T_a, INTR, db, T_b)
    p_world = transform(T_a, INTR.unproject(uv, da[70, ::2]))
    expect_occ = np.array(
        [da[70, int(u)] > 15 and _segment_hits_box(T_b[:3, 3], p, *box) for u, p in zip(uv[:, 0], p_world)]
    )
    assert expect_occ.sum() >= 3
    in_b = INTR.in_image(project_world(INTR, T_b, p_world)[0])
    # Points next to the box silhouette in b may be decided either way at pixel level.
    sil = np.array(
        [
            abs(np.diff(db[70, max(int(u) - 2, 0) : int(u) + 3].astype(float))).max() > 1 if i else False
            for (u, _), i in zip(rp.uv, in_b)
        ]
    )
    ok = ~sil
    np.testing.assert_array_equal((rp.status == OCCLUDED)[ok], expect_occ[ok])
    np.testing.assert_array_equal((rp.status == OUT_OF_VIEW)[ok], ~in_b[ok])
    np.testing.assert_array_equal((rp.status == VISIBLE)[ok], (in_b & ~expect_occ)[ok])


def test_keypoint_labels_on_constructed_keypoints():
    wall_box = ([-30.0, 20.0, -1.0], [30.0, 20.5, 4.0])  # finite wall: sky above 4 m
    T_a = look_at([0.0, 0.0, 1.5], [0.0, 10.0, 1.5])
    T_b = T_a.copy()
    T_b[:3, 3] += T_a[:3, :3] @ np.array([0.4, 0.5, 0.0])
    da = render_depth(INTR, T_a, boxes=[wall_box])
    db = render_depth(INTR, T_b, boxes=[wall_box])
    kpts_a = np.array(
        [
            [40.0, 60.0],  # 0 positive with b0 (b4 is farther)
            [80.0, 60.0],  # 1 ambiguous: b1 4 px away -> ignored
            [120.0, 70.0],  # 2 nothing within 5 px -> unmatched
            [80.0, 2.0],  # 3 sky -> ignored
            [1.0, 60.0],
        ]
    )  # 4 leaves the view of b -> unmatched
    assert da[2, 80] == 0 and da[60, 80] > 0
    rp = reproject_points(kpts_a, da, T_a, INTR, db, T_b)
    assert rp.status[4] == OUT_OF_VIEW
    kpts_b = np.array(
        [
            rp.uv[0] + [0.5, 0.0],
            rp.uv[1] + [0.0, 4.0],
            rp.uv[2] + [20.0, 0.0],
            [100.0, 66.0],  # 3 far from every a keypoint -> unmatched
            rp.uv[0] + [0.0, -1.5],
        ]
    )  # 4 second-nearest to a0 -> ignored
    lab = keypoint_match_labels(kpts_a, kpts_b, da, T_a, db, T_b, INTR)
    np.testing.assert_array_equal(lab.matches0, [0, IGNORE, UNMATCHED, IGNORE, UNMATCHED])
    np.testing.assert_array_equal(lab.matches1, [0, IGNORE, UNMATCHED, UNMATCHED, IGNORE])
    assert lab.assignment.sum() == 1 and lab.assignment[0, 0]
    np.testing.assert_array_equal(lab.pairs, [[0, 0]])
    # A dynamic-object mask turns a would-be positive into "ignore".
    mask = np.zeros(da.shape, bool)
    mask[55:65, 35:45] = True
    lab = keypoint_match_labels(kpts_a, kpts_b, da, T_a, db, T_b, INTR, ignore_mask_a=mask)
    assert lab.matches0[0] == IGNORE


# ----------------------------------------------------------------------------- lines


def _l2d(ids, t_ranges):
    n = len(ids)
    return Lines2D(
        np.zeros((n, 4), np.float32),
        np.asarray(ids, np.int64),
        np.ones(n, np.int64),
        np.zeros((n, 2, 3)),
        np.asarray(t_ranges, float),
    )


def test_line_matches_by_id_and_overlap():
    a = _l2d([5, 5, 7, 9], [[0.0, 0.3], [0.6, 1.0], [0.0, 1.0], [0.0, 0.2]])
    b = _l2d([7, 5, 9, 11], [[0.2, 0.5], [0.0, 0.9], [0.5, 1.0], [0.0, 1.0]])
    ia, ib, ov = gt_line_matches(a, b)
    got = sorted(zip(ia.tolist(), ib.tolist()))
    assert got == [(0, 1), (1, 1), (2, 0)]  # 9: disjoint ranges, 11: not in a
    ov_of = dict(zip(zip(ia.tolist(), ib.tolist()), ov))
    assert ov_of[(0, 1)] == pytest.approx(1.0)
    assert ov_of[(1, 1)] == pytest.approx(0.3 / 0.4)
    ia, ib, _ = gt_line_matches(a, b, one_to_one=True)
    assert sorted(zip(ia.tolist(), ib.tolist())) == [(0, 1), (2, 0)]


def test_stereo_line_gt_shares_ids():
    box = ([-0.5, 10.0, 0.5], [0.5, 11.0, 2.5])
    T_r = T_CAM.copy()
    T_r[:3, 3] += T_CAM[:3, 0] * 0.3
    ls = box_lines(*box)
    la = project_lines(ls, INTR, T_CAM, render_depth(INTR, T_CAM, boxes=[box]))
    lb = project_lines(ls, INTR, T_r, render_depth(INTR, T_r, boxes=[box]))
    ia, ib, ov = gt_line_matches(la, lb)
    assert len(ia) >= 4
    np.testing.assert_array_equal(la.line_id[ia], lb.line_id[ib])
    # Pieces of the same 3D point project consistently: horizontal rows agree (rectified).
    np.testing.assert_allclose(la.segments[ia][:, [1, 3]].mean(1), lb.segments[ib][:, [1, 3]].mean(1), atol=1.0)


def _dense_labels(ka, kb, ra, rb, pos_px=3.0, neg_px=5.0):
    """Brute-force reference of the labelling rule on full N x M matrices."""
    N, M = len(ka), len(kb)
    d_ab = np.where(ra.valid[:, None], np.linalg.norm(ra.uv[:, None] - kb[None], axis=-1), np.inf)
    d_ba = np.where(rb.valid[None, :], np.linalg.norm(ka[:, None] - rb.uv[None], axis=-1), np.inf)
    d = np.maximum(d_ab, d_ba)
    m0, m1 = np.full(N, IGNORE), np.full(M, IGNORE)
    m0[(ra.status == OUT_OF_VIEW) | (ra.status == OCCLUDED)] = UNMATCHED
    m1[(rb.status == OUT_OF_VIEW) | (rb.status == OCCLUDED)] = UNMATCHED
    m0[ra.valid & (d_ab.min(1) > neg_px)] = UNMATCHED
    m1[rb.valid & (d_ba.min(0) > neg_px)] = UNMATCHED
    nn0, nn1 = d.argmin(1), d.argmin(0)
    for i in range(N):
        if nn1[nn0[i]] == i and d[i, nn0[i]] < pos_px:
            m0[i], m1[nn0[i]] = nn0[i], i
    return m0, m1


def test_keypoint_labels_equal_brute_force_reference():
    box = ([-0.5, 12.0, 0.0], [0.5, 12.5, 2.5])
    wall_box = ([-30.0, 20.0, -10.0], [30.0, 20.5, 4.0])
    T_a = look_at([0.0, 0.0, 1.5], [0.0, 10.0, 1.5])
    T_b = T_a.copy()
    T_b[:3, 3] += T_a[:3, :3] @ np.array([0.8, 0.1, 1.0])
    da = render_depth(INTR, T_a, boxes=[box, wall_box])
    db = render_depth(INTR, T_b, boxes=[box, wall_box])
    rng = np.random.default_rng(3)
    ka = rng.uniform([0, 0], [160, 120], (300, 2))
    # b keypoints: noisy true reprojections of half of a's, plus random clutter.
    rp = reproject_points(ka, da, T_a, INTR, db, T_b)
    near = rp.uv[rp.valid][:100] + rng.normal(0, 2.0, (100, 2))
    kb = np.concatenate([near, rng.uniform([0, 0], [160, 120], (150, 2))])
    lab = keypoint_match_labels(ka, kb, da, T_a, db, T_b, INTR)
    m0, m1 = _dense_labels(ka, kb, lab.proj_a_in_b, lab.proj_b_in_a)
    np.testing.assert_array_equal(lab.matches0, m0)
    np.testing.assert_array_equal(lab.matches1, m1)
    assert (m0 >= 0).sum() > 30 and (m0 == UNMATCHED).sum() > 30 and (m0 == IGNORE).sum() > 10
