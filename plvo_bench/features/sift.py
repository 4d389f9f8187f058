"""SIFT (OpenCV): DoG keypoints, 128-d float descriptors (L2 matching)."""

from __future__ import annotations

import cv2
import numpy as np

from .opencv_points import OpenCVPoints


class SIFT(OpenCVPoints):
    default_conf = {
        "max_keypoints": 1000,
        "n_octave_layers": 3,
        "contrast_threshold": 0.04,
        "edge_threshold": 10.0,
        "sigma": 1.6,
        "root_sift": True,
    }
    conf_ranges = {
        "max_keypoints": (1, 100_000),
        "n_octave_layers": (1, 16),
        "contrast_threshold": (0.0, 1.0),
        "edge_threshold": (0.0, 1000.0),
        "sigma": (0.1, 10.0),
    }
    desc_kind = "float"
    desc_dim = 128
    desc_dtype = np.float32

    def _create(self, c: dict):
        return cv2.SIFT_create(
            nfeatures=int(c["max_keypoints"]),
            nOctaveLayers=int(c["n_octave_layers"]),
            contrastThreshold=float(c["contrast_threshold"]),
            edgeThreshold=float(c["edge_threshold"]),
            sigma=float(c["sigma"]),
        )

    def _post(self, desc: np.ndarray) -> np.ndarray:
        desc = desc.astype(np.float32)
        if self.conf["root_sift"]:
            # RootSIFT: L1-normalise then sqrt -> L2 distance behaves like the Hellinger kernel.
            desc = np.sqrt(desc / np.maximum(desc.sum(axis=1, keepdims=True), 1e-9))
        return desc
