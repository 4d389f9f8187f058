"""Matchers by name. ``POINT_MATCHERS.create("mnn", ratio=0.8)`` / ``LINE_MATCHERS.create("lbd-nn")``.

Call signature: ``matcher(a, b, allowed=None, **context) -> Matches`` where a, b are
Keypoints (points) or described Lines (lines) and ``allowed`` an optional (Na, Nb) bool
gate. Learned matchers (plvo_bench.learned) register into these registries and may use
``context`` (e.g. ``image0``, ``image1``).
"""

from __future__ import annotations

from ..registry import Registry
from .lines import LineNN
from .nn import nn_match
from .points import MutualNN
from .types import Matches

POINT_MATCHERS: Registry = Registry("point matcher")
LINE_MATCHERS: Registry = Registry("line matcher")

POINT_MATCHERS.register("mnn", "mutual nearest neighbour + ratio test (Hamming/L2)")(MutualNN)
LINE_MATCHERS.register("lbd-nn", "descriptor mutual NN + ratio + angle/length gates")(LineNN)

__all__ = ["POINT_MATCHERS", "LINE_MATCHERS", "Matches", "MutualNN", "LineNN", "nn_match"]
