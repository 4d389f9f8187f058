"""SIFT (OpenCV): DoG keypoints, 128-d float descriptors (L2 matching)."""
from __future__ import annotations

import cv2
import numpy as np

from .orb import _from_cv
from .types import Keypoints


class SIFT:
    default_conf = {"max_keypoints": 1000, "n_octave_layers": 3, "contrast_threshold": 0.04,
                    "edge_threshold": 10.0, "sigma": 1.6, "root_sift": True}
    desc_kind = "float"
    desc_dim = 128

    def __init__(self, **conf):
        self.conf = {**self.default_conf, **conf}
        c = self.conf
        self._cv = cv2.SIFT_create(nfeatures=int(c["max_keypoints"]), nOctaveLayers=int(c["n_octave_layers"]),
                                   contrastThreshold=float(c["contrast_threshold"]),
                                   edgeThreshold=float(c["edge_threshold"]), sigma=float(c["sigma"]))

    def detect(self, image: np.ndarray, mask: np.ndarray | None = None) -> Keypoints:
        m = None if mask is None else mask.astype(np.uint8) * 255
        kps = list(self._cv.detect(image, m))
        return _from_cv(kps, np.zeros((len(kps), self.desc_dim), np.float32), self.desc_kind)

    def describe(self, image: np.ndarray, kp: Keypoints) -> Keypoints:
        if len(kp) == 0:
            return Keypoints.empty(self.desc_dim, self.desc_kind)
        kps, desc = self._cv.compute(image, kp.cv)
        if desc is None:
            return Keypoints.empty(self.desc_dim, self.desc_kind)
        desc = desc.astype(np.float32)
        if self.conf["root_sift"]:
            # RootSIFT: L1-normalise then sqrt -> L2 distance behaves like the Hellinger kernel.
            desc = np.sqrt(desc / np.maximum(desc.sum(axis=1, keepdims=True), 1e-9))
        return _from_cv(list(kps), desc, self.desc_kind)

    def __call__(self, image: np.ndarray, mask: np.ndarray | None = None) -> Keypoints:
        return self.detect_and_describe(image, mask)

    def detect_and_describe(self, image: np.ndarray, mask: np.ndarray | None = None) -> Keypoints:
        # one call shares the scale space (detect + compute builds it twice)
        m = None if mask is None else mask.astype(np.uint8) * 255
        kps, desc = self._cv.detectAndCompute(image, m)
        if desc is None or len(kps) == 0:
            return Keypoints.empty(self.desc_dim, self.desc_kind)
        desc = desc.astype(np.float32)
        if self.conf["root_sift"]:
            desc = np.sqrt(desc / np.maximum(desc.sum(axis=1, keepdims=True), 1e-9))
        return _from_cv(list(kps), desc, self.desc_kind)
