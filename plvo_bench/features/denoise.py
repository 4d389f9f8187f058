"""Noise-adaptive smoothing in front of the line detectors.

Why: gradient-based line detectors (LSD, FLD, EDLines) assume mild noise. The fog and
night renders carry strong noise (Monte Carlo + sensor), and LSD then finds 3-10x fewer
segments (measured on ``scenarios/default.toml``: 14 / 4 per frame in fog / night vs 161
in clear). Blurring every image would cost clean images their fine lines, so the blur is
chosen per image from an estimate of its noise: none below ``threshold``, otherwise a
Gaussian whose sigma grows with the noise. The estimate only looks at the image, so a
method never learns which condition it is in.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ..errors import PlvoError
from ..registry import merge_config

# Immerkaer's operator: the difference of two Laplacians, blind to linear intensity ramps
# and (mostly) to image structure, so its response is dominated by the noise.
_KERNEL = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)

DEFAULT_CONF: dict[str, Any] = {
    "mode": "auto",  # "auto" (blur from the noise estimate) | "off"
    # Measured noise sigma (8-bit levels): clear/glare 8-12, fog 24-38, night 26-47
    # (default + val scenarios), so 15 separates them with margin.
    "threshold": 15.0,
    # Gaussian sigma (px) per unit of noise sigma; 0.05 found the most GT-labelled LSD
    # segments on the held-out val scenarios among 0.04 / 0.05 / 0.06 / 0.08.
    "sigma_per_noise": 0.05,
    "max_sigma": 3.0,
}
CONF_RANGES: dict[str, tuple[float, float]] = {
    "threshold": (0.0, 255.0),
    "sigma_per_noise": (0.0, 10.0),
    "max_sigma": (0.0, 50.0),
}


def estimate_noise_sigma(image: np.ndarray) -> float:
    """Standard deviation of additive white noise in a gray image (Immerkaer 1996)."""
    im = np.asarray(image)
    if im.ndim != 2 or min(im.shape) < 3:
        raise PlvoError(f"noise estimate: expected a 2-D gray image of at least 3x3 pixels, got shape {im.shape}")
    r = cv2.filter2D(im.astype(np.float32), -1, _KERNEL, borderType=cv2.BORDER_REFLECT)[1:-1, 1:-1]
    return float(np.sqrt(np.pi / 2.0) * np.abs(r).mean() / 6.0)


def smoothing_sigma(noise_sigma: float, config: dict[str, Any]) -> float:
    """Blur sigma (px) for an image with the given noise; 0 means leave it as it is."""
    if config["mode"] == "off" or noise_sigma < config["threshold"]:
        return 0.0
    return float(min(config["sigma_per_noise"] * noise_sigma, config["max_sigma"]))


def check_config(config: dict[str, Any] | None) -> dict[str, Any]:
    c = merge_config("denoise config", DEFAULT_CONF, config, ranges=CONF_RANGES)
    if c["mode"] not in ("auto", "off"):
        raise PlvoError(f"denoise config: key 'mode': expected 'auto' or 'off', got {c['mode']!r}")
    return c


def adaptive_smooth(image: np.ndarray, config: dict[str, Any]) -> np.ndarray:
    """The image, Gaussian-blurred as much as its estimated noise calls for."""
    if config["mode"] == "off":
        return image
    s = smoothing_sigma(estimate_noise_sigma(image), config)
    return cv2.GaussianBlur(image, (0, 0), s) if s > 0 else image
