"""Fast Line Detector (cv2.ximgproc.createFastLineDetector, Lee et al. 2014)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ..registry import merge_config, prefixed
from . import denoise
from .denoise import adaptive_smooth, check_config
from .lsd import _keep_longest
from .types import Lines, filter_segments


class FLD:
    default_conf = {
        "min_length": 20.0,
        "distance_threshold": 1.414,
        "canny_th1": 50.0,
        "canny_th2": 50.0,
        "canny_aperture": 3,
        "do_merge": False,
        "max_lines": 300,
        "denoise": dict(denoise.DEFAULT_CONF),
    }  # nested: checked key by key
    conf_ranges = {
        "min_length": (0.0, 10_000.0),
        "distance_threshold": (0.01, 100.0),
        "canny_th1": (0.0, 10_000.0),
        "canny_th2": (0.0, 10_000.0),
        "canny_aperture": (3, 7),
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
        # length_threshold is applied by us (same rule for every detector).
        self._cv = cv2.ximgproc.createFastLineDetector(
            10,
            float(c["distance_threshold"]),
            float(c["canny_th1"]),
            float(c["canny_th2"]),
            int(c["canny_aperture"]),
            bool(c["do_merge"]),
        )

    def __call__(self, image: np.ndarray, mask: np.ndarray | None = None) -> Lines:
        image = adaptive_smooth(image, self._denoise)
        segs = self._cv.detect(image)
        return Lines(_keep_longest(filter_segments(segs, self.conf["min_length"], mask), self.conf["max_lines"]))
