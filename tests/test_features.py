"""Classical features and matchers: registries, detections, descriptors, matching."""

import cv2
import numpy as np
import pytest

from plvo_bench.features import LINE_DESCRIPTORS, LINE_DETECTORS, POINT_FEATURES, Lines, sample_descriptor_map
from plvo_bench.matching import LINE_MATCHERS, POINT_MATCHERS, nn_match
from plvo_bench.registry import UnknownComponent


def _texture(h=240, w=320, seed=0):
    rng = np.random.default_rng(seed)
    t = np.zeros((h, w), np.float32)
    for s, a in ((16, 60), (4, 40)):
        t += a * cv2.resize(
            rng.standard_normal((h // s + 1, w // s + 1)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC
        )
    return np.clip(t + 128, 0, 255).astype(np.uint8)


def _shift(img, dx, dy):
    return cv2.warpAffine(
        img,
        np.float32([[1, 0, dx], [0, 1, dy]]),
        img.shape[::-1],
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REFLECT,
    )


def _boxes_image(h=240, w=320):
    img = np.full((h, w), 60, np.uint8)
    cv2.rectangle(img, (40, 40), (150, 200), 200, -1)
    cv2.fillConvexPoly(img, np.array([[200, 30], [300, 60], [280, 210], [190, 180]], np.int32), 140)
    return img


def test_registries_list_and_unknown_names():
    assert {"orb", "sift"} <= set(POINT_FEATURES.names())
    assert {"lsd", "fld", "edlines"} <= set(LINE_DETECTORS.names())
    assert "lbd" in LINE_DESCRIPTORS.names()
    assert "mnn" in POINT_MATCHERS.names() and "lbd-nn" in LINE_MATCHERS.names()
    assert all(POINT_FEATURES.describe().values())
    with pytest.raises(UnknownComponent, match="unknown point feature 'surf'.*orb"):
        POINT_FEATURES.create("surf")
    with pytest.raises(UnknownComponent, match="line detector 'hough'"):
        LINE_DETECTORS.create("hough")


@pytest.mark.parametrize("name,kind,dim,tol", [("orb", "binary", 32, 0.7), ("sift", "float", 128, 0.9)])
def test_point_features_recover_a_known_shift(name, kind, dim, tol):
    img = _texture()
    img2 = _shift(img, 4.0, -3.0)
    f = POINT_FEATURES.create(name, max_keypoints=500)
    a, b = f(img), f(img2)
    assert a.desc_kind == kind and a.desc.shape == (len(a), dim) and a.xy.dtype == np.float32
    assert len(a) > 50
    m = POINT_MATCHERS.create("mnn")(a, b)
    assert len(m) > 30
    d = b.xy[m.idx[:, 1]] - a.xy[m.idx[:, 0]]
    assert np.mean(np.linalg.norm(d - [4.0, -3.0], axis=1) < 1.5) > tol


def test_point_detector_respects_mask():
    img = _texture()
    mask = np.ones(img.shape, bool)
    mask[:, :160] = False
    kp = POINT_FEATURES.create("orb")(img, mask)
    assert len(kp) > 10 and kp.xy[:, 0].min() >= 159


@pytest.mark.parametrize("name", ["lsd", "fld", "edlines"])
def test_line_detectors_find_the_drawn_edges(name):
    img = _boxes_image()
    det = LINE_DETECTORS.create(name, min_length=25.0)
    lines = det(img)
    assert len(lines) >= 4 and lines.segments.dtype == np.float32
    assert lines.lengths.min() >= 25.0
    # the left edge of the rectangle (x ~ 40, y 40..200) is found to about a pixel
    vert = lines.segments[(np.abs(lines.segments[:, 0] - 39.5) < 2) & (np.abs(lines.segments[:, 2] - 39.5) < 2)]
    assert len(vert) >= 1 and np.abs(vert[:, 3] - vert[:, 1]).max() > 100
    mask = np.ones(img.shape, bool)
    mask[:, :160] = False  # hides the rectangle
    kept = det(img, mask)
    assert len(kept) < len(lines) and np.all(np.minimum(kept.segments[:, 0], kept.segments[:, 2]) > 150)


def test_lbd_describes_and_matches_shifted_lines():
    img = _boxes_image()
    img = cv2.add(img, (_texture() // 8))  # some texture in the bands
    img2 = _shift(img, 6.0, 2.0)
    det, lbd = LINE_DETECTORS.create("lsd"), LINE_DESCRIPTORS.create("lbd")
    a, b = lbd(img, det(img)), lbd(img2, det(img2))
    assert a.desc.shape == (len(a), 32) and a.desc.dtype == np.uint8 and a.desc_kind == "binary"
    m = LINE_MATCHERS.create("lbd-nn")(a, b)
    assert len(m) >= 4
    mid = lambda s: (s[:, :2] + s[:, 2:]) / 2  # noqa: E731
    # the matched lines lie on the shifted line: distance of shifted a-mid to b's infinite line
    sa, sb = a.segments[m.idx[:, 0]] + [6, 2, 6, 2], b.segments[m.idx[:, 1]]
    n = np.stack([-(sb[:, 3] - sb[:, 1]), sb[:, 2] - sb[:, 0]], 1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    dist = np.abs(((mid(sa) - sb[:, :2]) * n).sum(1))
    assert np.mean(dist < 1.5) > 0.9


def test_line_matcher_gates_angle_and_length():
    m = LINE_MATCHERS.create("lbd-nn", max_angle_deg=10.0, min_length_ratio=0.5)
    l0 = Lines(np.array([[0, 0, 100, 0], [0, 0, 0, 100]], np.float32))
    l1 = Lines(np.array([[0, 0, 100, 5], [0, 0, 30, 0], [0, 0, 3, 100]], np.float32))
    g = m.gate(l0, l1)
    assert g.tolist() == [[True, False, False], [False, False, True]]
    # identical descriptors everywhere: only the gate decides, so each line gets its one allowed partner
    d = np.zeros((2, 32), np.uint8)
    res = m(Lines(l0.segments, d, "binary"), Lines(l1.segments, np.zeros((3, 32), np.uint8), "binary"))
    assert sorted(map(tuple, res.idx.tolist())) == [(0, 0), (1, 2)]
    with pytest.raises(ValueError, match="described"):
        m(l0, l1)


def test_nn_match_mutual_and_ratio():
    rng = np.random.default_rng(1)
    d0 = rng.standard_normal((20, 16)).astype(np.float32)
    d1 = d0[::-1] + 0.01 * rng.standard_normal((20, 16)).astype(np.float32)
    m = nn_match(d0, d1, "float", ratio=0.8)
    assert len(m) == 20 and np.all(m.idx[:, 1] == 19 - m.idx[:, 0])
    amb = np.concatenate([d1, d1[:1] + 1e-3])  # a near-duplicate of d1[0] makes d0[19] ambiguous
    m2 = nn_match(d0, amb, "float", ratio=0.8)
    assert 19 not in m2.idx[:, 0] and len(m2) == 19
    b0 = rng.integers(0, 256, (30, 32), dtype=np.uint8)
    mb = nn_match(b0, b0.copy(), "binary")
    assert len(mb) == 30 and np.all(mb.idx[:, 0] == mb.idx[:, 1]) and np.allclose(mb.scores, 1.0)


@pytest.mark.parametrize("kind", ["binary", "float"])
def test_sparse_match_equals_masked_brute_force(kind):
    """The stereo point matcher compares only epipolar candidates; it must give exactly the
    matches of the brute-force matcher under the same gate."""
    from plvo_bench.matching.nn import sparse_nn_match
    from plvo_bench.vo.stereo import epipolar_pairs

    rng = np.random.default_rng(3)
    n0, n1 = 300, 280
    xy0 = rng.uniform(0, [320, 60], (n0, 2)).astype(np.float32)
    xy1 = rng.uniform(0, [320, 60], (n1, 2)).astype(np.float32)
    xy1[:200] = xy0[:200] - [8.0, 0.0] + rng.normal(0, 0.3, (200, 2)).astype(np.float32)
    if kind == "binary":
        d0 = rng.integers(0, 256, (n0, 32), dtype=np.uint8)
        d1 = rng.integers(0, 256, (n1, 32), dtype=np.uint8)
        flip = (
            rng.integers(0, 256, (200, 32), dtype=np.uint8)
            & rng.integers(0, 256, (200, 32), dtype=np.uint8)
            & rng.integers(0, 256, (200, 32), dtype=np.uint8)
        )
        d1[:200] = d0[:200] ^ flip
    else:
        d0 = rng.standard_normal((n0, 16)).astype(np.float32)
        d1 = rng.standard_normal((n1, 16)).astype(np.float32)
        d1[:200] = d0[:200] + 0.3 * rng.standard_normal((200, 16)).astype(np.float32)
    i, j = epipolar_pairs(xy0, xy1, 1.0, 1.0, 64.0)
    dv = np.abs(xy0[:, None, 1] - xy1[None, :, 1])
    du = xy0[:, None, 0] - xy1[None, :, 0]
    allowed = (dv <= 1.0) & (du >= 1.0) & (du <= 64.0)
    assert set(zip(i.tolist(), j.tolist())) == set(zip(*np.nonzero(allowed)))
    dense = nn_match(d0, d1, kind, 0.85, True, None, allowed)
    sparse = sparse_nn_match(d0, d1, i, j, kind, 0.85, True)
    assert len(dense) > 100
    assert set(map(tuple, dense.idx.tolist())) == set(map(tuple, sparse.idx.tolist()))


def test_orb_fused_detect_describe_equals_detect_then_describe():
    img = _texture()
    orb = POINT_FEATURES.create("orb", max_keypoints=300)
    a = orb.detect_and_describe(img)
    b = orb.describe(img, orb.detect(img))
    assert len(a) > 100 and abs(len(a) - len(b)) <= 0.05 * len(b)
    ka = {tuple(np.round(p, 2)) for p in a.xy.tolist()}
    kb = {tuple(np.round(p, 2)) for p in b.xy.tolist()}
    assert len(ka & kb) >= 0.9 * len(kb)


def test_sample_descriptor_map_is_bilinear_in_pixel_centres():
    stride = 8
    hd, wd = 6, 9
    jj, ii = np.meshgrid(np.arange(wd), np.arange(hd))
    xc, yc = (jj + 0.5) * stride - 0.5, (ii + 0.5) * stride - 0.5  # image pixel each cell describes
    dmap = np.stack([2.0 * xc + 1.0, -yc + 3.0, xc + yc]).astype(np.float64)
    xy = np.array([[3.5, 3.5], [10.2, 20.7], [40.0, 30.1], [60.0, 40.0]])
    out = sample_descriptor_map(dmap, xy, stride=stride, normalize=False)
    exp = np.stack([2 * xy[:, 0] + 1, -xy[:, 1] + 3, xy[:, 0] + xy[:, 1]], 1)
    np.testing.assert_allclose(out, exp, rtol=1e-5, atol=1e-4)
    n = sample_descriptor_map(dmap, xy, stride=stride)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, rtol=1e-5)
