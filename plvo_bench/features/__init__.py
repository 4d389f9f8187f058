"""Feature components by name: point detectors/descriptors, line detectors, line descriptors.

``POINT_FEATURES.create("orb", max_keypoints=500)`` etc. Each component has a
``default_conf`` dict; keyword arguments override it. Learned features (another module)
register themselves into these same registries.
"""

from __future__ import annotations

from typing import Any

from ..registry import Registry, import_object
from .dense import DenseDescriptor, sample_descriptor_map
from .edlines import EDLines
from .fld import FLD
from .lbd import LBD
from .lsd import LSD
from .orb import ORB
from .sift import SIFT
from .types import Keypoints, Lines, filter_segments, sample_segments

POINT_FEATURES: Registry = Registry("point feature")
LINE_DETECTORS: Registry = Registry("line detector")
LINE_DESCRIPTORS: Registry = Registry("line descriptor")

POINT_FEATURES.register("orb", "ORB (OpenCV): FAST + rotated BRIEF, binary")(ORB)
POINT_FEATURES.register("sift", "SIFT (OpenCV): DoG + 128-d RootSIFT, float")(SIFT)
LINE_DETECTORS.register("lsd", "OpenCV LSD line segment detector")(LSD)
LINE_DETECTORS.register("fld", "OpenCV ximgproc Fast Line Detector")(FLD)
LINE_DETECTORS.register("edlines", "OpenCV ximgproc EdgeDrawing (EDLines)")(EDLines)


@LINE_DETECTORS.register("sold2-lite", "learned junction + line-heatmap detector (SOLD2-class; needs weights)")
def _sold2_lite(**conf: Any) -> Any:
    """plvo_bench.learned.line_detector.Sold2Lite. Named, not imported, like the learned
    modules a method's data entry names: it needs torch (importing this package must not)
    and lives in the learned layer, above this one."""
    return import_object("plvo_bench.learned.line_detector", "Sold2Lite")(**conf)


LINE_DESCRIPTORS.register("lbd", "LBD binary line band descriptor (cv2.line_descriptor)")(LBD)

__all__ = [
    "POINT_FEATURES",
    "LINE_DETECTORS",
    "LINE_DESCRIPTORS",
    "Keypoints",
    "Lines",
    "DenseDescriptor",
    "sample_descriptor_map",
    "sample_segments",
    "filter_segments",
    "ORB",
    "SIFT",
    "LSD",
    "FLD",
    "EDLines",
    "LBD",
]
