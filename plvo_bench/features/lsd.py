"""OpenCV LSD line segment detector (cv2.createLineSegmentDetector, sub-pixel segments)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ..registry import merge_config, prefixed
from . import denoise
from .denoise import adaptive_smooth, check_config
from .types import Lines, filter_segments


class LSD:
    default_conf = {
        "min_length": 20.0,
        "refine": "standard",
        "scale": 0.8,
        "sigma_scale": 0.6,
        "quant": 2.0,
        "ang_th": 22.5,
        "log_eps": 0.0,
        "density_th": 0.7,
        "max_lines": 300,
        "denoise": dict(denoise.DEFAULT_CONF),
    }  # nested: checked key by key
    conf_ranges = {
        "min_length": (0.0, 10_000.0),
        "scale": (0.01, 4.0),
        "sigma_scale": (0.01, 10.0),
        "quant": (0.01, 100.0),
        "ang_th": (0.1, 180.0),
        "log_eps": (-100.0, 100.0),
        "density_th": (0.0, 1.0),
        "max_lines": (1, 100_000),
        **prefixed("denoise", denoise.CONF_RANGES),
    }
    # The VO may run it in its worker thread: each instance owns its OpenCV object, which
    # releases the GIL (see vo/pipeline.py).
    thread_safe = True

    def __init__(self, **conf: Any):
        self.conf = merge_config(type(self).__name__, self.default_conf, conf, ranges=self.conf_ranges)
        c = self.conf
        self._denoise = check_config(c["denoise"])  # noise-adaptive blur, see features/denoise.py
        refine = {"none": cv2.LSD_REFINE_NONE, "standard": cv2.LSD_REFINE_STD, "advanced": cv2.LSD_REFINE_ADV}
        self._cv = cv2.createLineSegmentDetector(
            refine[c["refine"]], c["scale"], c["sigma_scale"], c["quant"], c["ang_th"], c["log_eps"], c["density_th"]
        )

    def __call__(self, image: np.ndarray, mask: np.ndarray | None = None) -> Lines:
        image = adaptive_smooth(image, self._denoise)
        segs = self._cv.detect(image)[0]
        return Lines(_keep_longest(filter_segments(segs, self.conf["min_length"], mask), self.conf["max_lines"]))


def _keep_longest(s: np.ndarray, k: int) -> np.ndarray:
    if k and len(s) > k:
        s = s[np.argsort(-np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1]), kind="stable")[:k]]
    return s
