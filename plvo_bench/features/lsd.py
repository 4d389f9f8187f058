"""OpenCV LSD line segment detector (cv2.createLineSegmentDetector, sub-pixel segments)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from .line_base import OpenCVLineDetector

_REFINE = {"none": cv2.LSD_REFINE_NONE, "standard": cv2.LSD_REFINE_STD, "advanced": cv2.LSD_REFINE_ADV}


class LSD(OpenCVLineDetector):
    own_conf = {
        "refine": "standard",
        "scale": 0.8,
        "sigma_scale": 0.6,
        "quant": 2.0,
        "ang_th": 22.5,
        "log_eps": 0.0,
        "density_th": 0.7,
    }
    own_ranges = {
        "scale": (0.01, 4.0),
        "sigma_scale": (0.01, 10.0),
        "quant": (0.01, 100.0),
        "ang_th": (0.1, 180.0),
        "log_eps": (-100.0, 100.0),
        "density_th": (0.0, 1.0),
    }

    def _build(self, c: dict[str, Any]) -> Any:
        return cv2.createLineSegmentDetector(
            _REFINE[c["refine"]], c["scale"], c["sigma_scale"], c["quant"], c["ang_th"], c["log_eps"], c["density_th"]
        )

    def _detect(self, image: np.ndarray) -> np.ndarray:
        return self._cv.detect(image)[0]
