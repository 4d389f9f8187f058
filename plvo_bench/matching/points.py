"""Point matcher: mutual nearest neighbour + ratio test (Hamming for binary, L2 for float)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..features.types import Keypoints
from ..registry import merge_config
from .nn import nn_match
from .types import Matches


class MutualNN:
    # ranks matches (leaderboard PR curve / AP): nn_match's 1 - distance / max distance
    match_score = "1 - descriptor distance / its maximum (Hamming / 256 bits, L2 / 2): nearer = higher"
    default_conf = {"ratio": 0.85, "mutual": True, "max_distance": None}
    # no state between calls (a new OpenCV matcher per call): the VO may run its stereo
    # matching in the worker thread while the main thread matches over time
    thread_safe = True
    conf_ranges = {
        "ratio": (0.0, 1.0),
        "max_distance": (0.0, 1e6),
    }

    def __init__(self, **conf: Any):
        self.conf = merge_config(type(self).__name__, self.default_conf, conf, ranges=self.conf_ranges)

    def __call__(self, kp0: Keypoints, kp1: Keypoints, allowed: np.ndarray | None = None, **context) -> Matches:
        if kp0.desc_kind != kp1.desc_kind:
            raise ValueError(f"cannot match {kp0.desc_kind} against {kp1.desc_kind} descriptors")
        c = self.conf
        return nn_match(kp0.desc, kp1.desc, kp0.desc_kind, c["ratio"], c["mutual"], c["max_distance"], allowed)
