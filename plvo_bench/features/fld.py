"""Fast Line Detector (cv2.ximgproc.createFastLineDetector, Lee et al. 2014)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from .line_base import OpenCVLineDetector


class FLD(OpenCVLineDetector):
    own_conf = {
        "distance_threshold": 1.414,
        "canny_th1": 50.0,
        "canny_th2": 50.0,
        "canny_aperture": 3,
        "do_merge": False,
    }
    own_ranges = {
        "distance_threshold": (0.01, 100.0),
        "canny_th1": (0.0, 10_000.0),
        "canny_th2": (0.0, 10_000.0),
        "canny_aperture": (3, 7),
    }

    def _build(self, c: dict[str, Any]) -> Any:
        # length_threshold (10) is applied by us afterwards (the same rule for every detector)
        return cv2.ximgproc.createFastLineDetector(
            10,
            float(c["distance_threshold"]),
            float(c["canny_th1"]),
            float(c["canny_th2"]),
            int(c["canny_aperture"]),
            bool(c["do_merge"]),
        )

    def _detect(self, image: np.ndarray) -> np.ndarray:
        return self._cv.detect(image)
