"""Line matcher on LBD (or any) descriptors: mutual NN + ratio + angle/length consistency.

Between consecutive frames of a driving camera a line keeps roughly its image direction
and length, so pairs whose direction differs by more than ``max_angle_deg`` or whose
length ratio is below ``min_length_ratio`` are gated out before the nearest-neighbour
search (they cannot win the ratio test either).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..features.types import Lines
from ..registry import merge_config
from .nn import nn_match
from .types import Matches


class LineNN:
    # ranks matches (leaderboard PR curve / AP): nn_match's 1 - distance / max distance
    match_score = "1 - descriptor distance / its maximum (Hamming / 256 bits, L2 / 2): nearer = higher"
    default_conf = {"ratio": 0.85, "mutual": True, "max_distance": None, "max_angle_deg": 20.0, "min_length_ratio": 0.4}
    conf_ranges = {
        "ratio": (0.0, 1.0),
        "max_distance": (0.0, 1e6),
        "max_angle_deg": (0.0, 180.0),
        "min_length_ratio": (0.0, 1.0),
    }

    # no state between calls: the VO may run its stereo matching in the worker thread
    # while the main thread matches over time (tracking.worker_stereo)
    thread_safe = True

    def __init__(self, **conf: Any):
        self.conf = merge_config(type(self).__name__, self.default_conf, conf, ranges=self.conf_ranges)

    def gate(self, l0: Lines, l1: Lines) -> np.ndarray:
        c = self.conf
        da = np.abs(l0.angles[:, None] - l1.angles[None, :])
        da = np.minimum(da, np.pi - da)
        ln0, ln1 = l0.lengths[:, None], l1.lengths[None, :]
        lr = np.minimum(ln0, ln1) / np.maximum(np.maximum(ln0, ln1), 1e-9)
        return (da <= np.radians(c["max_angle_deg"])) & (lr >= c["min_length_ratio"])

    def __call__(self, l0: Lines, l1: Lines, allowed: np.ndarray | None = None, **context) -> Matches:
        if l0.desc is None or l1.desc is None:
            raise ValueError("line matcher needs described lines (run a line descriptor first)")
        if len(l0) == 0 or len(l1) == 0:
            return Matches.empty()
        g = self.gate(l0, l1)
        if allowed is not None:
            g &= allowed
        c = self.conf
        return nn_match(l0.desc, l1.desc, l0.desc_kind or "binary", c["ratio"], c["mutual"], c["max_distance"], g)
