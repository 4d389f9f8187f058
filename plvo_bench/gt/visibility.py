"""Per-condition visibility of the 2D line GT: the measured contrast across each segment.

The GT of :mod:`plvo_bench.gt.lines2d` is geometric: a piece is kept when its 3D edge is
front-facing and unoccluded, whether or not the image shows it. A crease between two
equally lit faces, or a distant edge in fog, is in the GT but shows no gradient, so a
detector cannot find it and recall over *all* GT lines mixes matching quality with
lines that are not there to match. This module measures, in one condition's image, how
much each GT segment stands out; the evaluation reports recall over all lines and over
the visible ones (``plvo_bench.eval.matching``).

Contrast rule (what :func:`segment_contrast` returns)
-----------------------------------------------------
For a segment from ``a`` to ``b`` (OpenCV pixels, pixel centres at integers) with unit
normal ``n`` and length ``l``:

1. **Samples.** ``k = floor((l - 2 e) / s) + 1`` points every ``s = step_px`` (2 px) along
   the segment, centred, keeping ``e = end_skip_px`` (2 px) from both ends (an end is
   often a corner where a third surface starts). ``l < 2 e``: no sample.
2. **Across the line.** At each point ``p`` the luminance is sampled bilinearly at
   ``p + d n`` and ``p - d n``, ``d = offset_px`` (1.5 px): outside the one-pixel
   anti-aliased ramp of the edge, inside the two surfaces it separates. A sample whose
   two positions are not both inside ``[0, W-1] x [0, H-1]`` is dropped.
3. **Signed Michelson contrast per sample** ``c = (L+ - L-) / (L+ + L- + eps)`` with
   ``eps = dark_floor * mean(L)`` over the image (``dark_floor`` = 0.01): invariant to a
   global exposure scale (both sides and ``eps`` scale together), equal to the
   textbook Michelson contrast on lit surfaces, and pulled towards 0 on surfaces darker
   than ~1 % of the mean, where an exposed camera has no levels left to show an edge.
   Fog with transmittance ``t`` and airlight ``A`` maps ``L -> t L + (1 - t) A``, which
   lowers the contrast by ``t (L+ + L-) / (t (L+ + L-) + 2 (1 - t) A)``: distant lines fade.
4. **Per segment** ``|median(c)|`` over its samples: robust to a few samples on a texture
   detail, a sign or a car crossing the line, and, because the sign is kept until after
   the median, zero-mean render noise cancels instead of adding its own ``|L+ - L-|``
   (on the 64-spp night frames of the measurement below it halves the contrast of
   segments shifted 5 px off their edge, median 0.12 -> 0.07, while the contrast of the
   GT segments is unchanged within 0.01). A silhouette whose background changes
   polarity along the segment gets the majority side's contrast, reduced. NaN when the
   segment has no valid sample (too short, or its neighbourhood leaves the image).

A segment is **visible** when its contrast is >= :data:`VISIBLE_CONTRAST` (NaN: not
visible). Luminance is linear radiance (Rec. 709 weights of the HDR RGB); it should be
the converged (or denoised) radiance of the condition, not a noisy 16-spp frame: Monte
Carlo noise still raises the contrast of flat regions where it does not cancel.

How the threshold was chosen
----------------------------
Measured on a copy of scenarios/tiny.toml with the default town (2x2 blocks, seed 7),
320x240, 64 spp, HDR written, 6 frames 1 s apart, both cameras, clear / fog (visibility
70 m) / night: 3060 GT segments per condition. Reference detector: OpenCV LSD (the
benchmark's line detector, default parameters) on the HDR luminance tone-mapped without
sensor noise (key 0.18 on the log-mean, gamma 2.2, 8 bit); a GT segment counts as
detected when an LSD segment is assigned to it by ``plvo_bench.eval.matching``'s rule
(3 px, 5 deg, 50 % overlap). Over segments >= 20 px the detection rate is flat and low
below a contrast of 0.08 (clear 0.15, fog 0.02), rises between 0.08 and 0.12 in clear
and fog (0.12-0.15 at night, whose HDR is noisier) and stays up above (clear 0.33-0.46
up to 0.3 and 0.64 beyond, short of 1 for reasons unrelated to contrast such as LSD
fragmenting window frames; fog 0.64-0.75 up to 0.3, 1.0 beyond). Split at 0.1: detected
18 % / 58 % below / above in clear, 2 % / 74 % in fog, 15 % / 53 % at night; the balanced
accuracy of "contrast >= thr" against "LSD detects it" over all 9180 segments is flat
between 0.10 and 0.15 (0.753-0.757) and falls below (0.655 at 0.05). It agrees with the
image gradient: on a mid-grey surface (8-bit ~117 after the gamma) a contrast c spans
about 117 * 2c / 2.2 levels, ~10 levels at c = 0.1, twice LSD's gradient threshold
(~5.2 levels/px). Visible fractions at 0.1: clear 84 %, fog 19 %, night 82 % (the night
HDR at 64 spp is not converged, so its figure is an upper bound). The rendered 8-bit
benchmark images gave the same detection rates within 0.05 in clear and fog.
"""

from __future__ import annotations

import numpy as np

from ..conventions import REC709_LUMA
from .lines2d import Lines2D

STEP_PX = 2.0
END_SKIP_PX = 2.0
OFFSET_PX = 1.5
DARK_FLOOR = 0.01
# Rec. 709 / sRGB primaries (the renderer's linear RGB).
LUMA_WEIGHTS = np.array(REC709_LUMA, np.float32)

VISIBLE_CONTRAST = 0.1
"""Contrast from which a GT segment counts as visible (measurement in the module docstring)."""


def luminance(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 linear luminance of an (H, W, 3) linear RGB image; (H, W) passes."""
    img = np.asarray(image, np.float32)
    if img.ndim == 3 and img.shape[2] == 3:
        return img @ LUMA_WEIGHTS
    if img.ndim == 2:
        return img
    raise ValueError(f"luminance: expected an (H, W) or (H, W, 3) image, got shape {img.shape}")


def _segments(segments: Lines2D | np.ndarray) -> np.ndarray:
    s = segments.segments if isinstance(segments, Lines2D) else segments
    return np.asarray(s, np.float64).reshape(-1, 4)


def _sample_points(segs: np.ndarray, step_px: float, end_skip_px: float):
    """(seg index (K,), points (K, 2), unit normals (K, 2)) of the samples of every segment."""
    a, d = segs[:, :2], segs[:, 2:] - segs[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    usable = length - 2.0 * end_skip_px
    n = np.where((usable >= 0) & (length > 0), np.floor(usable / step_px).astype(np.int64) + 1, 0)
    si = np.repeat(np.arange(len(segs)), n)
    k = np.arange(len(si)) - np.repeat(np.cumsum(n) - n, n)
    # Centre the samples: the slack of the last partial step is split between both ends.
    start = end_skip_px + (usable - (n - 1) * step_px) / 2.0
    dist = start[si] + k * step_px
    unit = d / np.maximum(length, 1e-12)[:, None]
    pts = a[si] + dist[:, None] * unit[si]
    normal = np.stack([-unit[:, 1], unit[:, 0]], axis=1)[si]
    return si, pts, normal


def _bilinear(img: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values at (K, 2) x, y positions (pixel centres at integers) and an inside mask."""
    H, W = img.shape
    x, y = xy[:, 0], xy[:, 1]
    inside = (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
    x, y = np.clip(x, 0, W - 1), np.clip(y, 0, H - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(W - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(H - 2, 0))
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    fx, fy = x - x0, y - y0
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bot * fy, inside


def _group_median(group: np.ndarray, values: np.ndarray, n_groups: int) -> np.ndarray:
    """Median of ``values`` per group index in [0, n_groups), NaN for empty groups."""
    out = np.full(n_groups, np.nan)
    if len(values) == 0:
        return out
    order = np.lexsort((values, group))
    g, v = group[order], values[order]
    count = np.bincount(g, minlength=n_groups)
    first = np.cumsum(count) - count
    has = np.flatnonzero(count)
    lo = first[has] + (count[has] - 1) // 2
    hi = first[has] + count[has] // 2
    out[has] = 0.5 * (v[lo] + v[hi])
    return out


def segment_contrast(
    segments: Lines2D | np.ndarray,
    luminance: np.ndarray,
    *,
    offset_px: float = OFFSET_PX,
    step_px: float = STEP_PX,
    end_skip_px: float = END_SKIP_PX,
    dark_floor: float = DARK_FLOOR,
) -> np.ndarray:
    """(N,) float32 Michelson contrast across each 2D GT segment (rule in the module doc).

    ``segments``: the :class:`Lines2D` of one image (or its (N, 4) ``segments`` array);
    ``luminance``: that image's (H, W) linear radiance. NaN for segments without a sample.
    """
    lum = np.asarray(luminance, np.float64)
    if lum.ndim != 2 or min(lum.shape) < 2:
        raise ValueError(f"segment_contrast: expected an (H, W) luminance image, got shape {lum.shape}")
    if step_px <= 0 or offset_px <= 0 or end_skip_px < 0 or dark_floor < 0:
        raise ValueError("segment_contrast: step_px and offset_px must be > 0, end_skip_px and dark_floor >= 0")
    # Renderer output can hold NaN or tiny negative values; radiance is >= 0.
    lum = np.clip(np.nan_to_num(lum, nan=0.0, posinf=0.0, neginf=0.0), 0.0, None)
    segs = _segments(segments)
    si, pts, normal = _sample_points(segs, step_px, end_skip_px)
    lp, in_p = _bilinear(lum, pts + offset_px * normal)
    lm, in_m = _bilinear(lum, pts - offset_px * normal)
    ok = in_p & in_m
    eps = max(dark_floor * float(lum.mean()), 1e-30)  # > 0: a black image gives 0, not NaN
    # Signed per sample, magnitude of the median: zero-mean render noise cancels instead
    # of adding its own |L+ - L-| (measured: it halves the noise floor of a 64-spp night).
    c = (lp - lm) / (lp + lm + eps)
    return np.abs(_group_median(si[ok], c[ok], len(segs))).astype(np.float32)


def is_visible(contrast: np.ndarray, threshold: float = VISIBLE_CONTRAST) -> np.ndarray:
    """Visible segments: contrast >= threshold (NaN, i.e. not measurable, is not visible)."""
    c = np.asarray(contrast, np.float64)
    return np.nan_to_num(c, nan=-np.inf) >= threshold


def line_visibility(
    segments: Lines2D | np.ndarray, luminance: np.ndarray, *, threshold: float = VISIBLE_CONTRAST, **kw
) -> tuple[np.ndarray, np.ndarray]:
    """``(contrast (N,) float32, visible (N,) bool)`` of one image's GT segments."""
    c = segment_contrast(segments, luminance, **kw)
    return c, is_visible(c, threshold)


def frame_contrast(
    lines_left: Lines2D, lines_right: Lines2D, image_left: np.ndarray, image_right: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Contrast of both cameras' GT segments, for ``FrameData.contrast_left`` / ``_right``.

    ``image_*``: the condition's converged linear radiance, (H, W, 3) RGB or (H, W)
    luminance, of the same view as ``lines_*``."""
    return (segment_contrast(lines_left, luminance(image_left)), segment_contrast(lines_right, luminance(image_right)))
