"""Noise-adaptive smoothing in front of the line detectors (features/denoise.py)."""

import numpy as np
import pytest

from plvo_bench.errors import PlvoError
from plvo_bench.features import LINE_DETECTORS
from plvo_bench.features.denoise import (
    DEFAULT_CONF,
    adaptive_smooth,
    check_config,
    estimate_noise_sigma,
    smoothing_sigma,
)

BOXES = ((40, 40, 150, 200), (190, 60, 290, 180))  # x0, y0, x1, y1 (exclusive)


def _scene(h=240, w=320, contrast=40.0):
    """Smooth shading plus two boxes of fog-like contrast, float 0-255."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = 110 + 30 * x / w + 10 * y / h
    for (x0, y0, x1, y1), a in zip(BOXES, (contrast, -contrast)):
        img[y0:y1, x0:x1] += a
    return img


def _on_box_edge(seg, tol=3.0):
    """Both endpoints within ``tol`` px of the same box edge (edges lie at pixel borders)."""
    for x0, y0, x1, y1 in BOXES:
        xs, ys = (x0 - 0.5, x1 - 0.5), (y0 - 0.5, y1 - 0.5)
        for xv in xs:
            if abs(seg[0] - xv) <= tol and abs(seg[2] - xv) <= tol:
                return True
        for yv in ys:
            if abs(seg[1] - yv) <= tol and abs(seg[3] - yv) <= tol:
                return True
    return False


def _noisy(sigma, seed=0):
    rng = np.random.default_rng(seed)
    return np.clip(_scene() + rng.normal(0, sigma, _scene().shape), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("sigma", [5.0, 15.0, 30.0])
def test_noise_estimate_recovers_added_noise(sigma):
    est = estimate_noise_sigma(_noisy(sigma))
    # box edges and 8-bit rounding add a little; clipping is negligible at these levels
    assert abs(est - sigma) < 0.15 * sigma + 0.6


def test_clean_image_is_left_untouched_and_noisy_one_is_blurred():
    clean = np.clip(_scene(), 0, 255).astype(np.uint8)
    assert estimate_noise_sigma(clean) < 2.0
    assert adaptive_smooth(clean, check_config({})) is clean
    noisy = _noisy(30.0)
    out = adaptive_smooth(noisy, check_config({}))
    assert out.shape == noisy.shape and out.dtype == np.uint8
    assert estimate_noise_sigma(out) < 0.5 * estimate_noise_sigma(noisy)
    assert adaptive_smooth(noisy, check_config({"mode": "off"})) is noisy


def test_smoothing_sigma_grows_with_noise_and_is_capped():
    c = check_config({})
    assert smoothing_sigma(c["threshold"] - 1e-3, c) == 0.0
    s1, s2 = smoothing_sigma(20.0, c), smoothing_sigma(40.0, c)
    assert 0 < s1 < s2
    assert smoothing_sigma(1e6, c) == DEFAULT_CONF["max_sigma"]


@pytest.mark.parametrize("name", ["lsd", "fld"])
@pytest.mark.parametrize("seed", [0, 1])
def test_denoise_recovers_box_edges_in_heavy_noise(name, seed):
    """Eight box edges (each >= 100 px, contrast 40) under noise of sigma 25 (our fog renders):
    with the adaptive blur the detector finds segments on at least 4 of them, more than
    twice as many as on the raw image."""
    noisy = _noisy(25.0, seed=seed)

    def on_edges(mode):
        det = LINE_DETECTORS.create(name, min_length=30.0, denoise={"mode": mode})
        return sum(_on_box_edge(s) for s in det(noisy).segments)

    on, off = on_edges("auto"), on_edges("off")
    assert on >= 4 and on > 2 * off


def test_bad_denoise_config_names_the_key():
    with pytest.raises(PlvoError, match="mode"):
        check_config({"mode": "always"})
    with pytest.raises(PlvoError, match="unknown key"):
        LINE_DETECTORS.create("lsd", denoise={"sigma": 2})
    with pytest.raises(PlvoError, match="2-D gray"):
        estimate_noise_sigma(np.zeros((4, 4, 3), np.uint8))
