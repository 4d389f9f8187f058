"""What the VO needs from a dataset: the minimal "stereo source" protocol.

``plvo_bench.dataset.reader.Sequence`` satisfies it; so does the synthetic test world.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..conventions import StereoRig


class StereoFrame(Protocol):
    left: np.ndarray  # (H, W) uint8
    right: np.ndarray  # (H, W) uint8
    T_world_left: np.ndarray  # (4, 4); only frame 0's is used (anchors the start pose)
    # optional: dynamic_mask_left (H, W) bool, True on dynamic objects


class StereoSource(Protocol):
    rig: StereoRig
    timestamps: np.ndarray

    def __len__(self) -> int: ...

    def frame(self, i: int) -> StereoFrame: ...
