"""LBD line descriptor (Zhang & Koch 2013) via cv2.line_descriptor.BinaryDescriptor.

Works in OpenCV 5.1 (checked): ``BinaryDescriptor.compute(image, keylines)`` accepts
KeyLines we build from any detector's segments (octave 0, in-octave points = image
points). It returns 32-byte (256-bit) binary descriptors and may drop KeyLines; we map
the survivors back through ``class_id``.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ..registry import merge_config
from .types import Lines


class LBD:
    default_conf = {"n_octaves": 1, "width_of_band": 7, "reduction_ratio": 2}
    conf_ranges = {
        "n_octaves": (1, 8),
        "width_of_band": (1, 64),
        "reduction_ratio": (1, 16),
    }
    desc_kind = "binary"
    # The VO may run it in its worker thread: each instance owns its OpenCV object, which
    # releases the GIL (see vo/pipeline.py).
    thread_safe = True

    def __init__(self, **conf: Any):
        self.conf = merge_config(type(self).__name__, self.default_conf, conf, ranges=self.conf_ranges)
        self._cv = cv2.line_descriptor.BinaryDescriptor.createBinaryDescriptor()
        # Our KeyLines all live in octave 0; a single octave skips building a pyramid.
        self._cv.setNumOfOctaves(int(self.conf["n_octaves"]))
        self._cv.setWidthOfBand(int(self.conf["width_of_band"]))
        self._cv.setReductionRatio(int(self.conf["reduction_ratio"]))

    def __call__(self, image: np.ndarray, lines: Lines) -> Lines:
        if len(lines) == 0:
            return Lines(lines.segments, np.zeros((0, 32), np.uint8), self.desc_kind)
        kls = [_keyline(s, i, max(image.shape)) for i, s in enumerate(lines.segments)]
        kls, desc = self._cv.compute(image, kls)
        if desc is None or len(kls) == 0:
            return Lines(np.zeros((0, 4), np.float32), np.zeros((0, 32), np.uint8), self.desc_kind)
        keep = np.array([k.class_id for k in kls], np.int64)
        return Lines(lines.segments[keep], np.ascontiguousarray(desc, np.uint8), self.desc_kind)


def _keyline(s: np.ndarray, i: int, size: int):
    k = cv2.line_descriptor.KeyLine()
    x1, y1, x2, y2 = (float(v) for v in s)
    k.startPointX, k.startPointY, k.endPointX, k.endPointY = x1, y1, x2, y2
    k.sPointInOctaveX, k.sPointInOctaveY, k.ePointInOctaveX, k.ePointInOctaveY = x1, y1, x2, y2
    length = float(np.hypot(x2 - x1, y2 - y1))
    k.lineLength, k.size, k.numOfPixels = length, length, int(length)
    k.angle = float(np.arctan2(y2 - y1, x2 - x1))
    k.octave, k.class_id, k.response = 0, i, length / size
    k.pt = ((x1 + x2) / 2.0, (y1 + y2) / 2.0)
    return k
