"""Example plvo-bench plug-in (interface: ``plvo_bench/plugins.py``).

* ``spatial-mnn`` point matcher: mutual nearest neighbour on descriptor distance (Hamming
  for binary, L1 for float descriptors), restricted to keypoints at most ``radius_px``
  apart in the image: consecutive frames of a drive move little, so the gate removes
  far-away look-alikes (repetitive windows) that a global NN picks.
* ``geom-nn`` line matcher: mutual nearest neighbour on segment geometry only (midpoint
  distance, undirected angle, log length ratio), no descriptor at all.
* ``orb+geom`` VO method: ORB + ``spatial-mnn``, LSD + LBD + ``geom-nn``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from plvo_bench.features.types import Keypoints, Lines
from plvo_bench.matching.types import Matches

ROWS_PER_CHUNK = 64  # L1 distances chunk-wise: a (1000, 1000, 128) float array would be 512 MB


def _hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(Na, Nb) bit distances of uint8 byte descriptors: |a| + |b| - 2 a.b on the bits."""
    ba = np.unpackbits(a, axis=1).astype(np.float32)
    bb = np.unpackbits(b, axis=1).astype(np.float32)
    return ba.sum(1)[:, None] + bb.sum(1)[None, :] - 2.0 * ba @ bb.T


def _l1(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = a.astype(np.float32), b.astype(np.float32)
    out = np.empty((len(a), len(b)), np.float32)
    for s in range(0, len(a), ROWS_PER_CHUNK):
        out[s : s + ROWS_PER_CHUNK] = np.abs(a[s : s + ROWS_PER_CHUNK, None, :] - b[None, :, :]).sum(-1)
    return out


def mutual_nn(cost: np.ndarray) -> np.ndarray:
    """(M, 2) pairs that are each other's lowest finite cost."""
    if cost.size == 0:
        return np.zeros((0, 2), np.int64)
    i_best = np.argmin(cost, axis=1)
    j_best = np.argmin(cost, axis=0)
    rows = np.arange(cost.shape[0])
    keep = (j_best[i_best] == rows) & np.isfinite(cost[rows, i_best])
    return np.stack([rows[keep], i_best[keep]], axis=1).astype(np.int64)


class SpatialMNN:
    """Mutual NN on descriptor distance among keypoints within ``radius_px``."""

    default_conf = {"radius_px": 40.0, "max_distance": None}

    def __init__(self, **conf: Any):
        unknown = set(conf) - set(self.default_conf)
        if unknown:
            raise ValueError(f"spatial-mnn: unknown key(s) {sorted(unknown)}; expected {sorted(self.default_conf)}")
        self.conf = {**self.default_conf, **conf}

    def __call__(self, kp0: Keypoints, kp1: Keypoints, allowed: np.ndarray | None = None, **context: Any) -> Matches:
        if len(kp0) == 0 or len(kp1) == 0:
            return Matches.empty()
        binary = kp0.desc_kind == "binary"
        d = _hamming(kp0.desc, kp1.desc) if binary else _l1(kp0.desc, kp1.desc)
        far = np.linalg.norm(kp0.xy[:, None, :] - kp1.xy[None, :, :], axis=-1) > self.conf["radius_px"]
        cost = np.where(far, np.inf, d)
        if allowed is not None:
            cost = np.where(allowed, cost, np.inf)
        if self.conf["max_distance"] is not None:
            cost = np.where(cost <= self.conf["max_distance"], cost, np.inf)
        m = mutual_nn(cost)
        top = 8.0 * kp0.desc.shape[1] if binary else max(float(d.max()), 1e-9)
        scores = 1.0 - cost[m[:, 0], m[:, 1]] / top
        return Matches(m, np.clip(scores, 0.0, 1.0).astype(np.float32))


class GeometricLineNN:
    """Mutual NN on segment geometry: cost = midpoint distance / radius + angle / max angle
    + |log length ratio|, pairs beyond any gate excluded."""

    default_conf = {"radius_px": 30.0, "max_angle_deg": 8.0, "max_length_ratio": 2.0}

    def __init__(self, **conf: Any):
        unknown = set(conf) - set(self.default_conf)
        if unknown:
            raise ValueError(f"geom-nn: unknown key(s) {sorted(unknown)}; expected {sorted(self.default_conf)}")
        self.conf = {**self.default_conf, **conf}

    def __call__(self, l0: Lines, l1: Lines, allowed: np.ndarray | None = None, **context: Any) -> Matches:
        if len(l0) == 0 or len(l1) == 0:
            return Matches.empty()
        c = self.conf
        s0, s1 = np.asarray(l0.segments, np.float64), np.asarray(l1.segments, np.float64)
        mid = np.linalg.norm((s0[:, None, :2] + s0[:, None, 2:] - s1[None, :, :2] - s1[None, :, 2:]) / 2, axis=-1)
        da = np.abs(l0.angles[:, None] - l1.angles[None, :])
        ang = np.degrees(np.minimum(da, np.pi - da))
        ratio = np.abs(np.log(np.maximum(l0.lengths[:, None], 1e-6) / np.maximum(l1.lengths[None, :], 1e-6)))
        cost = mid / c["radius_px"] + ang / c["max_angle_deg"] + ratio
        ok = (mid <= c["radius_px"]) & (ang <= c["max_angle_deg"]) & (ratio <= np.log(c["max_length_ratio"]))
        if allowed is not None:
            ok &= allowed
        m = mutual_nn(np.where(ok, cost, np.inf))
        scores = 1.0 - cost[m[:, 0], m[:, 1]] / (2.0 + np.log(c["max_length_ratio"]))
        return Matches(m, np.clip(scores, 0.0, 1.0).astype(np.float32))


def register(api: Any) -> None:
    """Entry point ``plvo_bench.plugins``: called once with a :class:`plvo_bench.plugins.PluginAPI`."""
    api.point_matcher(
        "spatial-mnn",
        SpatialMNN,
        "mutual NN within a pixel radius (Hamming / L1)",
        feature="orb",
        label="ORB + spatial MNN (plug-in)",
    )
    api.line_matcher(
        "geom-nn",
        GeometricLineNN,
        "mutual NN on segment geometry (no descriptor)",
        detector="lsd",
        descriptor="lbd",
        label="LSD + geometric NN (plug-in)",
    )
    api.method(
        "orb+geom",
        description="ORB + spatial MNN points; LSD lines matched by geometry (example plug-in)",
        point_feature="orb",
        point_matcher="spatial-mnn",
        line_detector="lsd",
        line_descriptor="lbd",
        line_matcher="geom-nn",
        mode="both",
    )
