"""Plain data produced by matchers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Matches:
    idx: np.ndarray  # (M, 2) int64: (index in set 0, index in set 1)
    scores: np.ndarray  # (M,) float32 in [0, 1], higher = more confident

    def __len__(self) -> int:
        return int(len(self.idx))

    @classmethod
    def empty(cls) -> "Matches":
        return cls(np.zeros((0, 2), np.int64), np.zeros(0, np.float32))
