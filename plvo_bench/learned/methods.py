"""The learned VO methods (imported lazily by :mod:`plvo_bench.vo.methods`).

- ``method1``: paper's Method 1 -- our P-point GNN on XFeat points, LSD lines matched by
  the SOLD2-style Needleman-Wunsch matcher on XFeat descriptors (``sold2-nw``);
- ``method2``: paper's Method 2 -- the same points, LSD lines matched by the L-point GNN
  with majority voting (``lpoint-gnn``);
- ``xfeat+lighterglue`` (points only) and ``xfeat+lighterglue+lsd-lbd``: the pretrained
  external point matcher, alone and with classical LSD + LBD lines;
- ``xfeat+mnn``: XFeat with mutual nearest neighbours (no learned matcher).

The GNN matchers load the weights shipped in ``plvo_bench/learned/weights``.
"""
from __future__ import annotations

from ..vo.methods import MethodSpec, register_method
from . import register  # noqa: F401  (adds xfeat, lighterglue, point-gnn, ... to the registries)

METHODS = [
    MethodSpec("method1", "paper's Method 1: XFeat + P-point GNN; LSD lines + SOLD2-style NW line matcher",
               point_feature="xfeat", point_matcher="point-gnn", line_detector="lsd",
               line_descriptor="xfeat-line", line_matcher="sold2-nw", mode="both"),
    MethodSpec("method2", "paper's Method 2: XFeat + P-point GNN; LSD lines + L-point GNN with majority vote",
               point_feature="xfeat", point_matcher="point-gnn", line_detector="lsd",
               line_descriptor="xfeat-line", line_matcher="lpoint-gnn", mode="both"),
    MethodSpec("xfeat+lighterglue", "XFeat points + pretrained LighterGlue (points only)",
               point_feature="xfeat", point_matcher="lighterglue", mode="points"),
    MethodSpec("xfeat+lighterglue+lsd-lbd", "XFeat + LighterGlue points; LSD lines with LBD descriptors",
               point_feature="xfeat", point_matcher="lighterglue", line_detector="lsd",
               line_descriptor="lbd", line_matcher="lbd-nn", mode="both"),
    MethodSpec("xfeat+mnn", "XFeat points, mutual nearest neighbour L2 matching (points only)",
               point_feature="xfeat", point_matcher="mnn", mode="points"),
]

for _m in METHODS:
    register_method(_m)
