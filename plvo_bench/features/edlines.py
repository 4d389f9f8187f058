"""EDLines (cv2.ximgproc.EdgeDrawing: edge drawing + line fitting, Akinlar & Topal)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ..registry import merge_config, prefixed
from . import denoise
from .denoise import adaptive_smooth, check_config
from .lsd import _keep_longest
from .types import Lines, filter_segments


class EDLines:
    default_conf = {
        "min_length": 20.0,
        "gradient_threshold": 36,
        "anchor_threshold": 8,
        "sigma": 1.0,
        "line_fit_error": 1.0,
        "max_lines": 300,
        "denoise": dict(denoise.DEFAULT_CONF),
    }  # nested: checked key by key
    conf_ranges = {
        "min_length": (0.0, 10_000.0),
        "gradient_threshold": (1, 255),
        "anchor_threshold": (0, 255),
        "sigma": (0.1, 10.0),
        "line_fit_error": (0.01, 100.0),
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
        self._cv = cv2.ximgproc.createEdgeDrawing()
        p = cv2.ximgproc.EdgeDrawing.Params()
        p.GradientThresholdValue = int(c["gradient_threshold"])
        p.AnchorThresholdValue = int(c["anchor_threshold"])
        p.Sigma = float(c["sigma"])
        p.LineFitErrorThreshold = float(c["line_fit_error"])
        p.MinLineLength = int(max(5, c["min_length"] // 2))
        self._cv.setParams(p)

    def __call__(self, image: np.ndarray, mask: np.ndarray | None = None) -> Lines:
        image = adaptive_smooth(image, self._denoise)
        self._cv.detectEdges(image)
        segs = self._cv.detectLines()
        return Lines(_keep_longest(filter_segments(segs, self.conf["min_length"], mask), self.conf["max_lines"]))
