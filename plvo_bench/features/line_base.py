"""What every OpenCV line detector shares: the common keys (length cut, count cap, the
noise-adaptive blur), the strict config merge, and the segment post-processing, so that
LSD, FLD and EDLines differ only in the OpenCV object they build and call."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ..registry import Range, merge_config, prefixed
from . import denoise
from .denoise import adaptive_smooth, check_config
from .types import Lines, filter_segments

COMMON_CONF: dict[str, Any] = {"min_length": 20.0, "max_lines": 300, "denoise": dict(denoise.DEFAULT_CONF)}
COMMON_RANGES: dict[str, Range] = {
    "min_length": (0.0, 10_000.0),
    "max_lines": (1, 100_000),
    **prefixed("denoise", denoise.CONF_RANGES),
}


class OpenCVLineDetector:
    """Subclasses declare ``own_conf`` / ``own_ranges`` and implement :meth:`_build` and
    :meth:`_detect`; ``default_conf`` / ``conf_ranges`` are the merged declarations."""

    own_conf: ClassVar[dict[str, Any]] = {}
    own_ranges: ClassVar[dict[str, Range]] = {}
    default_conf: ClassVar[dict[str, Any]]
    conf_ranges: ClassVar[dict[str, Range]]
    # The VO may run it in its worker thread: each instance owns its OpenCV object, which
    # releases the GIL (see vo/pipeline.py).
    thread_safe = True

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        cls.default_conf = {"min_length": COMMON_CONF["min_length"], **cls.own_conf, **COMMON_CONF}
        cls.conf_ranges = {**COMMON_RANGES, **cls.own_ranges}

    def __init__(self, **conf: Any):
        self.conf = merge_config(type(self).__name__, self.default_conf, conf, ranges=self.conf_ranges)
        self._denoise = check_config(self.conf["denoise"])  # noise-adaptive blur, see features/denoise.py
        self._cv = self._build(self.conf)

    def _build(self, c: dict[str, Any]) -> Any:
        raise NotImplementedError

    def _detect(self, image: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def __call__(self, image: np.ndarray, mask: np.ndarray | None = None) -> Lines:
        segs = self._detect(adaptive_smooth(image, self._denoise))
        return Lines(keep_longest(filter_segments(segs, self.conf["min_length"], mask), self.conf["max_lines"]))


def keep_longest(s: np.ndarray, k: int) -> np.ndarray:
    """The ``k`` longest segments (stable order among equals); all of them for k = 0."""
    if k and len(s) > k:
        s = s[np.argsort(-np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1]), kind="stable")[:k]]
    return s
