"""ORB (OpenCV): FAST corners on a pyramid + rotated BRIEF, 256-bit binary descriptors."""

from __future__ import annotations

import cv2

from .opencv_points import OpenCVPoints


class ORB(OpenCVPoints):
    default_conf = {
        "max_keypoints": 1000,
        "scale_factor": 1.2,
        "n_levels": 8,
        "fast_threshold": 20,
        "edge_threshold": 19,
        "patch_size": 31,
    }
    # Both ends of every number (registry.check_range); OpenCV asserts far from the config otherwise.
    conf_ranges = {
        "max_keypoints": (1, 100_000),
        "scale_factor": (1.01, 4.0),
        "n_levels": (1, 32),
        "fast_threshold": (1, 255),
        "edge_threshold": (0, 255),
        "patch_size": (2, 255),
    }
    desc_kind = "binary"
    desc_dim = 32

    def _create(self, c: dict):
        return cv2.ORB_create(
            nfeatures=int(c["max_keypoints"]),
            scaleFactor=float(c["scale_factor"]),
            nlevels=int(c["n_levels"]),
            edgeThreshold=int(c["edge_threshold"]),
            patchSize=int(c["patch_size"]),
            fastThreshold=int(c["fast_threshold"]),
        )
