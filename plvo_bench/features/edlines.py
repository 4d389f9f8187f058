"""EDLines (cv2.ximgproc.EdgeDrawing: edge drawing + line fitting, Akinlar & Topal)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from .line_base import OpenCVLineDetector


class EDLines(OpenCVLineDetector):
    own_conf = {"gradient_threshold": 36, "anchor_threshold": 8, "sigma": 1.0, "line_fit_error": 1.0}
    own_ranges = {
        "gradient_threshold": (1, 255),
        "anchor_threshold": (0, 255),
        "sigma": (0.1, 10.0),
        "line_fit_error": (0.01, 100.0),
    }

    def _build(self, c: dict[str, Any]) -> Any:
        ed = cv2.ximgproc.createEdgeDrawing()
        p = cv2.ximgproc.EdgeDrawing.Params()
        p.GradientThresholdValue = int(c["gradient_threshold"])
        p.AnchorThresholdValue = int(c["anchor_threshold"])
        p.Sigma = float(c["sigma"])
        p.LineFitErrorThreshold = float(c["line_fit_error"])
        p.MinLineLength = int(max(5, c["min_length"] // 2))
        ed.setParams(p)
        return ed

    def _detect(self, image: np.ndarray) -> np.ndarray:
        self._cv.detectEdges(image)
        return self._cv.detectLines()
