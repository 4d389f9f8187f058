"""Adapters registering the learned components into the project registries.

``import plvo_bench.learned.register`` adds:

- ``POINT_FEATURES``: ``xfeat`` (Keypoints, float 64-d; also ``describe_at`` for any pixel)
- ``POINT_MATCHERS``: ``lighterglue`` (pretrained), ``point-gnn`` (ours, needs ``weights``
  for meaningful output)
- ``LINE_DESCRIPTORS``: ``xfeat-line`` (mean XFeat descriptor along the segment; it also
  computes the frame's dense maps that the learned line matchers read)
- ``LINE_MATCHERS``: ``sold2-nw`` (paper's Method 1), ``lpoint-gnn`` (paper's Method 2),
  ``lpoint-lighterglue`` (Method 2's L-points and vote, pretrained LighterGlue as the matcher)

The matchers need the images' dense XFeat maps: pass ``image0=`` / ``image1=`` in the
matcher call's context. Dense maps are cached by image content, so the point detector,
the point matcher and the line matcher of one frame run XFeat once.
"""

from __future__ import annotations

import dataclasses
import hashlib
import threading
from collections import OrderedDict
from typing import Any

import numpy as np

from ..errors import PlvoError
from ..features import LINE_DESCRIPTORS, POINT_FEATURES
from ..features.types import Keypoints, Lines, sample_segments
from ..matching import LINE_MATCHERS, POINT_MATCHERS
from ..matching.types import Matches
from ..registry import merge_config, prefixed
from .dense import DenseFeatures
from .lighterglue import lighterglue
from .line_gnn import line_gnn
from .line_vote import vote_score
from .lpoint_lighterglue import LPointLighterGlue, lpoint_lighterglue
from .point_gnn import point_gnn
from .sold2_matcher import sold2_matcher
from .xfeat_features import XFeatDense

_CACHE: "OrderedDict[tuple, DenseFeatures]" = OrderedDict()
_DETECTORS: dict[tuple, XFeatDense] = {}
# frames: current + previous + keyframe, left + right, and the next frame the VO's worker
# thread prefetches
_CACHE_SIZE = 10
_LOCK = threading.Lock()  # guards the dicts only; networks run outside it
_IN_FLIGHT: dict[tuple, threading.Event] = {}


def _image_key(img: np.ndarray, ck: tuple) -> tuple:
    # every matcher call looks its two images up (~14 lookups a frame in the VO): SHA-1
    # (hardware-accelerated) hashes a 640x480 image in ~0.17 ms, BLAKE2b in ~0.33
    return (hashlib.sha1(memoryview(img).cast("B")).hexdigest(), img.shape, img.dtype.str, ck)


def xfeat_conf(where: str = "xfeat", overrides: dict | None = None) -> dict[str, Any]:
    """The XFeat config, checked once (at a component's construction, not per image)."""
    return merge_config(where, XFeatDense.default_conf, overrides, ranges=XFeatDense.conf_ranges)


def dense_features(image: np.ndarray, conf: dict[str, Any]) -> DenseFeatures:
    """XFeat dense features of ``image``, computed once per image content and config.
    ``conf`` is a full config that :func:`xfeat_conf` checked.

    Thread-safe: the VO's worker thread runs XFeat on one image while the main thread runs
    it on another (torch releases the GIL, so two images cost about one on two cores); a
    thread asking for an image that another thread is computing waits for that result."""
    ck = tuple(sorted(conf.items()))
    img = np.ascontiguousarray(image)
    key = _image_key(img, ck)
    while True:
        with _LOCK:
            if key in _CACHE:
                _CACHE.move_to_end(key)
                return _CACHE[key]
            busy = _IN_FLIGHT.get(key)
            if busy is None:
                _IN_FLIGHT[key] = threading.Event()
                if ck not in _DETECTORS:
                    _DETECTORS[ck] = XFeatDense(**conf)
                det = _DETECTORS[ck]
                break
        busy.wait()  # computed by another thread; loop to read it (or redo it if it failed)
    try:
        f = det.detect(img)
        with _LOCK:
            _CACHE[key] = f
            while len(_CACHE) > _CACHE_SIZE:
                _CACHE.popitem(last=False)
        return f
    finally:
        with _LOCK:
            _IN_FLIGHT.pop(key).set()


def _context_image(context: dict, k: int, who: str) -> np.ndarray:
    img = context.get(f"image{k}")
    if img is None:
        raise PlvoError(f"{who}: needs the images in the matcher context (image0=..., image1=...)")
    return img


def _subset_features(f: DenseFeatures, kp: Keypoints) -> DenseFeatures:
    """Features restricted to the given keypoints (e.g. after masking), maps shared."""
    return dataclasses.replace(
        f,
        keypoints=kp.xy.astype(np.float32),
        scores=kp.scores.astype(np.float32),
        descriptors=kp.desc.astype(np.float32),
    )


def _gate(m: np.ndarray, s: np.ndarray, allowed: np.ndarray | None) -> Matches:
    if allowed is not None and len(m):
        keep = allowed[m[:, 0], m[:, 1]]
        m, s = m[keep], s[keep]
    return Matches(np.asarray(m, np.int64).reshape(-1, 2), np.asarray(s, np.float32))


class XFeatPoints:
    """XFeat keypoints with 64-d float descriptors (shipped weights, CPU)."""

    default_conf = dict(XFeatDense.default_conf)
    conf_ranges = XFeatDense.conf_ranges
    desc_kind = "float"
    desc_dim = 64
    # The VO may run it in its worker thread: torch releases the GIL and the dense cache is
    # locked, so the worker's XFeat on one image overlaps the main thread's on the other.
    thread_safe = True

    def __init__(self, **conf: Any):
        # detector built lazily, shared with the matchers
        self.conf = merge_config(type(self).__name__, self.default_conf, conf, ranges=self.conf_ranges)

    def __call__(self, image: np.ndarray, mask: np.ndarray | None = None) -> Keypoints:
        f = dense_features(image, self.conf)
        xy, sc, d = f.keypoints, f.scores, f.descriptors
        if mask is not None and len(xy):
            h, w = mask.shape
            u = np.clip(np.rint(xy[:, 0]).astype(int), 0, w - 1)
            v = np.clip(np.rint(xy[:, 1]).astype(int), 0, h - 1)
            keep = mask[v, u]
            xy, sc, d = xy[keep], sc[keep], d[keep]
        return Keypoints(xy, sc, d, self.desc_kind)

    # XFeat detects and describes in one network pass: the VO pipeline calls the fused form.
    detect_and_describe = __call__

    def detect(self, image: np.ndarray, mask: np.ndarray | None = None) -> Keypoints:
        return self(image, mask)

    def describe(self, image: np.ndarray, kp: Keypoints) -> Keypoints:
        return Keypoints(kp.xy, kp.scores, self.describe_at(image, kp.xy).astype(np.float32), self.desc_kind)

    def describe_at(self, image: np.ndarray, xy: np.ndarray) -> np.ndarray:
        return dense_features(image, self.conf).sample_descriptors(xy).numpy()


class XFeatLineDescriptor:
    """Lines described by the mean of XFeat descriptors at evenly spaced samples (float,
    L2-normalised). The learned line matchers read the dense maps themselves; this
    descriptor gives them a frame's maps from the same cache."""

    default_conf = {"num_samples": 8, "xfeat": dict(XFeatDense.default_conf)}  # nested: checked key by key
    conf_ranges = {"num_samples": (2, 256), **prefixed("xfeat", XFeatDense.conf_ranges)}
    desc_kind = "float"
    thread_safe = True  # as XFeatPoints: the same locked dense cache

    def __init__(self, **conf: Any):
        self.conf = merge_config(type(self).__name__, self.default_conf, conf, ranges=self.conf_ranges)

    def __call__(self, image: np.ndarray, lines: Lines) -> Lines:
        f = dense_features(image, self.conf["xfeat"])
        if len(lines) == 0:
            return Lines(lines.segments, np.zeros((0, f.dim), np.float32), self.desc_kind)
        n = int(self.conf["num_samples"])
        pts = sample_segments(np.asarray(lines.segments, np.float64), n).reshape(-1, 2)
        d = f.sample_descriptors(pts).numpy().reshape(len(lines), n, -1).mean(1)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        return Lines(lines.segments, d.astype(np.float32), self.desc_kind)


class _PointMatcher:
    def __init__(self, build, **conf: Any):
        # the model checks its own keys; the XFeat ones are checked here, not at the first frame
        self.xfeat_conf = xfeat_conf(f"{type(self).__name__} xfeat", conf.pop("xfeat", {}))
        self.conf = conf
        self.model = build(**conf)

    def __call__(self, kp0: Keypoints, kp1: Keypoints, allowed: np.ndarray | None = None, **context) -> Matches:
        if len(kp0) == 0 or len(kp1) == 0:
            return Matches.empty()
        who = type(self).__name__
        f0 = _subset_features(dense_features(_context_image(context, 0, who), self.xfeat_conf), kp0)
        f1 = _subset_features(dense_features(_context_image(context, 1, who), self.xfeat_conf), kp1)
        m, s = self.model.match_features(f0, f1)
        return _gate(m, s, allowed)


class LighterGlueAdapter(_PointMatcher):
    match_score = "LighterGlue's match confidence (assignment probability)"
    # as PointGNNAdapter: an eval network under inference_mode, no state between calls but
    # the filter threshold it sets to the same value each call (method2's stereo points
    # run in the worker thread beside the main thread's temporal matching)
    thread_safe = True

    def __init__(self, **conf: Any):
        super().__init__(lighterglue, **conf)


class PointGNNAdapter(_PointMatcher):
    match_score = "the GNN's Sinkhorn assignment probability"
    # no state between calls (an eval network under inference_mode, the locked dense
    # cache): the VO's worker thread may run its stereo matching beside the main thread's
    thread_safe = True

    def __init__(self, **conf: Any):
        super().__init__(point_gnn, **conf)


class _LineMatcher:
    def __init__(self, **conf: Any):
        self.xfeat_conf = xfeat_conf(f"{type(self).__name__} xfeat", conf.pop("xfeat", {}))
        self.conf = conf

    def _features(self, context: dict) -> tuple[DenseFeatures, DenseFeatures]:
        who = type(self).__name__
        return (
            dense_features(_context_image(context, 0, who), self.xfeat_conf),
            dense_features(_context_image(context, 1, who), self.xfeat_conf),
        )


class Sold2Adapter(_LineMatcher):
    match_score = "Needleman-Wunsch score of the best candidate / its maximum (num_samples * (1 - offset))"

    def __init__(self, **conf: Any):
        super().__init__(**conf)
        self.model = sold2_matcher(**self.conf)

    def __call__(self, l0: Lines, l1: Lines, allowed: np.ndarray | None = None, **context) -> Matches:
        if len(l0) == 0 or len(l1) == 0:
            return Matches.empty()
        f0, f1 = self._features(context)
        m, s = self.model.match(l0.segments, f0, l1.segments, f1)
        # NW scores are at most num_samples * (1 - offset): map to [0, 1].
        top = self.model.conf["num_samples"] * (1.0 - self.model.conf["score_offset"])
        return _gate(m, np.clip(s / top, 0.0, 1.0), allowed)


class _LPointVoteAdapter(_LineMatcher):
    """A line matcher over L-points with the majority vote: ``self.model.match_lines``."""

    model: Any
    match_score = "vote support: votes + majority share s, mapped s / (1 + s) (line_vote.vote_score)"

    def __call__(self, l0: Lines, l1: Lines, allowed: np.ndarray | None = None, **context) -> Matches:
        if len(l0) == 0 or len(l1) == 0:
            return Matches.empty()
        f0, f1 = self._features(context)
        r = self.model.match_lines(l0.segments, f0, l1.segments, f1, allowed)  # gate inside the vote
        return _gate(r.matches, vote_score(r.votes, r.ratio), allowed)


class LPointGNNAdapter(_LPointVoteAdapter):
    thread_safe = True  # as PointGNNAdapter (tracking.worker_stereo = "lines" / "both")

    def __init__(self, **conf: Any):
        super().__init__(**conf)
        self.model = line_gnn(**self.conf)


class LPointLighterGlueAdapter(_LPointVoteAdapter):
    """Method 2's L-points and vote with the pretrained LighterGlue in place of our GNN."""

    thread_safe = True  # as LighterGlueAdapter (tracking.worker_stereo = "lines" / "both")

    # The model's keys (the XFeat ones are popped by _LineMatcher, as for the other rows)
    default_conf = LPointLighterGlue.default_conf
    conf_ranges = LPointLighterGlue.conf_ranges

    def __init__(self, **conf: Any):
        super().__init__(**conf)
        self.model = lpoint_lighterglue(**self.conf)


def _register() -> None:
    for reg, name, factory, doc in [
        (POINT_FEATURES, "xfeat", XFeatPoints, "XFeat (shipped weights): keypoints + dense 64-d descriptors"),
        (POINT_MATCHERS, "lighterglue", LighterGlueAdapter, "LighterGlue for XFeat (pretrained baseline)"),
        (POINT_MATCHERS, "point-gnn", PointGNNAdapter, "paper's P-point attention GNN + Sinkhorn (shipped weights)"),
        (LINE_DESCRIPTORS, "xfeat-line", XFeatLineDescriptor, "mean XFeat descriptor along each segment (float)"),
        (LINE_MATCHERS, "sold2-nw", Sold2Adapter, "SOLD2-style NW line matcher on XFeat samples (Method 1)"),
        (
            LINE_MATCHERS,
            "lpoint-gnn",
            LPointGNNAdapter,
            "paper's L-point GNN + line voting (Method 2, shipped weights)",
        ),
        (
            LINE_MATCHERS,
            "lpoint-lighterglue",
            LPointLighterGlueAdapter,
            "Method 2's L-points matched by pretrained LighterGlue + line voting",
        ),
    ]:
        reg.register(name, doc)(factory)  # idempotent for the same factory; a clash raises


_register()
