"""Per-condition line visibility (plvo_bench.gt.visibility) on synthetic radiance images."""

from __future__ import annotations

import numpy as np
import pytest

from plvo_bench.gt import Lines2D
from plvo_bench.gt import visibility as vis

H, W = 60, 80
DARK, BRIGHT = 0.2, 1.0


def step_image(p0, p1, dark=DARK, bright=BRIGHT) -> np.ndarray:
    """Radiance with an anti-aliased (1 px ramp) step along the line p0-p1: ``bright`` on
    its left-hand normal side (-dy, dx), ``dark`` on the other."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    u = (p1 - p0) / np.linalg.norm(p1 - p0)
    signed = (x - p0[0]) * -u[1] + (y - p0[1]) * u[0]
    return (dark + (bright - dark) * np.clip(signed + 0.5, 0.0, 1.0)).astype(np.float32)


def lines(*segs) -> Lines2D:
    n = len(segs)
    return Lines2D(
        np.array(segs, np.float32),
        np.arange(n),
        np.zeros(n, np.int64),
        np.zeros((n, 2, 3)),
        np.tile([0.0, 1.0], (n, 1)),
    )


def michelson(a: float, b: float, eps: float = 0.0) -> float:
    return abs(b - a) / (a + b + eps)


def test_step_edge_has_its_michelson_contrast_and_flat_regions_none():
    img = step_image((39.5, 0), (39.5, 59))  # vertical edge between columns 39 and 40
    segs = lines([39.5, 5, 39.5, 55], [15, 5, 15, 55], [55, 50, 75, 10])
    c = vis.segment_contrast(segs, img)
    eps = vis.DARK_FLOOR * img.mean()
    assert c.dtype == np.float32 and c.shape == (3,)
    assert c[0] == pytest.approx(michelson(DARK, BRIGHT, eps), rel=1e-5)
    assert c[1] == 0.0 and c[2] == 0.0  # inside the dark and the bright half
    c_, visible = vis.line_visibility(segs, img)
    assert visible.tolist() == [True, False, False]
    np.testing.assert_array_equal(c_, c)


@pytest.mark.parametrize(
    "p0,p1", [((10.3, 52.1), (70.8, 8.4)), ((70.8, 8.4), (10.3, 52.1)), ((5.0, 30.2), (74.0, 31.7))]
)
def test_oblique_edges_in_either_direction(p0, p1):
    img = step_image(p0, p1)
    c = vis.segment_contrast(lines([*p0, *p1]), img, dark_floor=0.0)
    assert c[0] == pytest.approx(michelson(DARK, BRIGHT), rel=1e-4)


def test_contrast_does_not_depend_on_exposure():
    img = step_image((10.3, 52.1), (70.8, 8.4)) + np.random.default_rng(0).uniform(0, 0.05, (H, W))
    segs = lines([10.3, 52.1, 70.8, 8.4], [20, 10, 60, 12], [3, 3, 3, 40])
    c = vis.segment_contrast(segs, img)
    for scale in (1e-3, 37.0):
        np.testing.assert_allclose(vis.segment_contrast(segs, img * scale), c, rtol=1e-4)


def test_fog_lowers_contrast_by_the_koschmieder_factor():
    """L_fog = t L + (1 - t) A: Michelson contrast t |dL| / (t (L+ + L-) + 2 (1 - t) A)."""
    img = step_image((39.5, 0), (39.5, 59))
    seg = lines([39.5, 5, 39.5, 55])
    clear = vis.segment_contrast(seg, img, dark_floor=0.0)[0]
    for t, airlight in ((0.8, 0.9), (0.3, 0.9), (0.05, 2.0)):
        fog = vis.segment_contrast(seg, t * img + (1 - t) * airlight, dark_floor=0.0)[0]
        expect = t * (BRIGHT - DARK) / (t * (BRIGHT + DARK) + 2 * (1 - t) * airlight)
        assert fog == pytest.approx(expect, rel=1e-4) and fog < clear
    # dense fog: the same edge is no longer visible
    assert not vis.is_visible(vis.segment_contrast(seg, 0.05 * img + 0.95 * 2.0))[0]


def test_median_ignores_a_short_occluder_on_the_line():
    img = step_image((39.5, 0), (39.5, 59))
    img[20:30, 30:50] = 0.5  # flat blob over 20 % of the segment
    c = vis.segment_contrast(lines([39.5, 5, 39.5, 55]), img, dark_floor=0.0)
    assert c[0] == pytest.approx(michelson(DARK, BRIGHT), rel=1e-4)


def test_unmeasurable_segments_are_nan_and_not_visible():
    img = step_image((39.5, 0), (39.5, 59))
    segs = lines(
        [39.5, 10, 39.5, 13],  # 3 px < two 2 px end margins
        [0, 0, 79, 0],  # along the top border: one side is outside the image
        [39.5, 10, 39.5, 10],
    )  # degenerate
    c = vis.segment_contrast(segs, img)
    assert np.isnan(c).all() and not vis.is_visible(c).any()
    assert vis.segment_contrast(Lines2D.empty(), img).shape == (0,)


def test_frame_contrast_takes_rgb_radiance_and_checks_shapes():
    img = step_image((39.5, 0), (39.5, 59))
    rgb = np.repeat(img[..., None], 3, axis=2)
    seg = lines([39.5, 5, 39.5, 55])
    cl, cr = vis.frame_contrast(seg, Lines2D.empty(), rgb, img)
    assert cl == pytest.approx(vis.segment_contrast(seg, img), rel=1e-5) and cr.shape == (0,)
    np.testing.assert_allclose(vis.luminance(rgb), img, rtol=1e-6)
    with pytest.raises(ValueError, match="luminance"):
        vis.segment_contrast(seg, rgb)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        vis.luminance(np.zeros((4, 4, 2)))


def test_a_black_image_gives_zero_not_nan():
    c = vis.segment_contrast(lines([39.5, 5, 39.5, 55]), np.zeros((H, W), np.float32))
    assert c[0] == 0.0
