"""Seeded regressions for the gate's calibration and power trials: effects of known size
applied to one stage of the VO, by name, through the VO config section ``seeded``::

    conf.seeded = {effect = "seeded-stereo-bias", bias_px = 0.25}

(a method's ``conf``, ``run_vo(config=...)``, or ``--set METHOD:seeded.effect=...``), or as a
wrapped method: :func:`seeded_spec` / :func:`register_seeded` give ``orb+lsd-lbd`` with
an effect a name of its own (``orb+lsd-lbd+seeded-stereo-bias-0.25``).

Effects (:data:`SEEDED_EFFECTS`, a :class:`~plvo_bench.registry.Registry`):

``seeded-stereo-bias`` (``bias_px``)
    Every stereo disparity (points and line endpoints) read ``bias_px`` pixels too large:
    the stage's 3D output is moved to the depth of disparity d + b. With Z = f B / d, a
    point at P moves to P d / (d + b) (its pixel stays; the ray is kept), a projective map
    of 3D space, so a 3D line's endpoints moved alike still span the moved line. A point
    whose disparity would become <= 0 is dropped.
``seeded-keypoint-drop`` (``fraction``, ``seed``)
    The point feature loses ``fraction`` of its keypoints in every image (left and right
    alike, drawn independently), after description; which ones is seeded by ``seed`` and
    the image's bytes, so a frame loses the same keypoints in every run and thread order.
``seeded-pose-noise`` (``rot_deg``, ``trans_m``, ``seed``)
    The pose solver's relative pose T_cur_ref is composed with a rigid motion of exactly
    ``rot_deg`` about a random axis and ``trans_m`` in a random direction, drawn per solve
    from ``seed`` and the solver's 2D inputs: a worse solver of known per-frame error.

The hook in :class:`~plvo_bench.vo.pipeline.StereoVO` is the ``seeded`` section (None by
default: a run without it is the unchanged pipeline) and the solver it calls through
``_estimate_pose``; the stereo stage is not a registry component, so the effects replace
the built objects' bound methods (``stereo.points`` / ``stereo.lines`` /
``pf.detect_and_describe``), keeping their types (the worker thread's rules read them).
"""

from __future__ import annotations

import dataclasses
import zlib
from typing import Any

import numpy as np

from ..conventions import make_pose
from ..errors import ConfigError, _short
from ..features.types import Keypoints
from ..registry import Registry, merge_config
from .methods import MethodSpec, get_method, register_method
from .pose import PoseResult
from .stereo import StereoLines, StereoPoints

SEEDED_EFFECTS: Registry = Registry("seeded effect")


class SeededError(ConfigError):
    """A ``seeded`` section that names no effect, or an effect key out of its range."""


class _Effect:
    """An effect: its defaults and ranges, checked by :func:`~plvo_bench.registry.merge_config`."""

    DEFAULTS: dict[str, Any] = {}
    RANGES: dict[str, tuple[float, float]] = {}
    # Whether the effect changes a stage the feature cache keeps (vo/feature_cache.py: a
    # frame's features and stereo, a pair's temporal matches): then its settings enter the
    # cache key, so its runs never read the unperturbed entries. True unless an effect says
    # otherwise (an outside effect may wrap anything).
    perturbs_features = True

    def __init__(self, **conf: Any):
        self.conf = merge_config(type(self).__name__, self.DEFAULTS, conf, SeededError, ranges=self.RANGES)

    def apply(self, vo: Any) -> None:
        raise NotImplementedError


def _image_seed(seed: int, *arrays: np.ndarray) -> np.random.Generator:
    """A generator fixed by ``seed`` and the bytes of ``arrays``: the same input gets the same draw
    in every run, whichever thread or order computes it."""
    crc = 0
    for a in arrays:
        crc = zlib.crc32(np.ascontiguousarray(a).tobytes(), crc)
    return np.random.default_rng([int(seed), crc])


# ----------------------------------------------------------------------------- stereo bias


def biased_depth_factor(P: np.ndarray, fx_baseline: float, bias_px: float) -> np.ndarray:
    """d / (d + b) per 3D point (last axis xyz) with d = f B / Z; NaN where d + b <= 0 or P is."""
    z = P[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        d = fx_baseline / z
        f = d / (d + bias_px)
    return np.where((d + bias_px > 0) & np.isfinite(f), f, np.nan)


def bias_points(out: StereoPoints, fx_baseline: float, bias_px: float) -> StereoPoints:
    f = biased_depth_factor(out.P, fx_baseline, bias_px)
    P = out.P * f[:, None]
    valid = out.valid & np.isfinite(f)
    return StereoPoints(np.where(valid[:, None], P, np.nan), valid)


def bias_lines(out: StereoLines, fx_baseline: float, bias_px: float) -> StereoLines:
    f = biased_depth_factor(out.P, fx_baseline, bias_px)  # (L, 2): one factor per endpoint
    P = out.P * f[..., None]
    valid = out.valid & np.isfinite(f).all(axis=1)
    return StereoLines(np.where(valid[:, None, None], P, np.nan), valid)


@SEEDED_EFFECTS.register("seeded-stereo-bias", "every stereo disparity bias_px pixels too large")
class StereoBias(_Effect):
    DEFAULTS = {"effect": "", "bias_px": 0.25}
    RANGES = {"bias_px": (-5.0, 5.0)}

    def apply(self, vo: Any) -> None:
        st, b = vo.stereo, float(self.conf["bias_px"])
        fb = float(vo.rig.intrinsics.fx * vo.rig.baseline)
        points, lines = st.points, st.lines
        st.points = lambda *a, **k: bias_points(points(*a, **k), fb, b)
        st.lines = lambda *a, **k: bias_lines(lines(*a, **k), fb, b)


# ----------------------------------------------------------------------------- keypoint drop


def drop_keypoints(kp: Keypoints, image: np.ndarray, fraction: float, seed: int) -> Keypoints:
    """``kp`` without ``fraction`` of its keypoints (round(n * fraction) of them), chosen by
    ``seed`` and the image's bytes; order kept."""
    n = len(kp)
    k = int(round(n * fraction))
    if k == 0:
        return kp
    gone = _image_seed(seed, image).choice(n, size=k, replace=False)
    keep = np.setdiff1d(np.arange(n), gone)
    return kp.subset(keep)


@SEEDED_EFFECTS.register("seeded-keypoint-drop", "the point feature loses fraction of its keypoints per image")
class KeypointDrop(_Effect):
    DEFAULTS = {"effect": "", "fraction": 0.2, "seed": 0}
    RANGES = {"fraction": (0.0, 1.0), "seed": (0, 2**31 - 1)}

    def apply(self, vo: Any) -> None:
        pf = vo.pf
        if pf is None:
            return  # a lines-only run has no keypoints to drop
        f, s = float(self.conf["fraction"]), int(self.conf["seed"])
        fused = getattr(pf, "detect_and_describe", None)
        if fused is not None:
            pf.detect_and_describe = lambda image, mask=None: drop_keypoints(fused(image, mask), image, f, s)
        else:
            detect = pf.detect
            pf.detect = lambda image, mask=None: drop_keypoints(detect(image, mask), image, f, s)


# ----------------------------------------------------------------------------- pose noise


def random_motion(rng: np.random.Generator, rot_deg: float, trans_m: float) -> np.ndarray:
    """A rigid 4x4 motion: rotation of exactly ``rot_deg`` about a uniform random axis,
    translation of length ``trans_m`` in a uniform random direction."""
    axis, direction = rng.standard_normal(3), rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    direction /= np.linalg.norm(direction)
    a = np.radians(rot_deg)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K  # Rodrigues
    return make_pose(R, trans_m * direction)


def perturb_pose(res: PoseResult, rng: np.random.Generator, rot_deg: float, trans_m: float) -> PoseResult:
    return dataclasses.replace(res, T_cur_ref=random_motion(rng, rot_deg, trans_m) @ res.T_cur_ref)


@SEEDED_EFFECTS.register("seeded-pose-noise", "the pose solver's relative pose off by rot_deg / trans_m")
class PoseNoise(_Effect):
    DEFAULTS = {"effect": "", "rot_deg": 0.05, "trans_m": 0.0, "seed": 0}
    RANGES = {"rot_deg": (0.0, 10.0), "trans_m": (0.0, 1.0), "seed": (0, 2**31 - 1)}
    perturbs_features = False  # the solver's output only: features, stereo and matches are the unperturbed ones

    def apply(self, vo: Any) -> None:
        solve, c = vo._estimate_pose, self.conf
        r, t, s = float(c["rot_deg"]), float(c["trans_m"]), int(c["seed"])

        def noisy(K, P, uv, L3, l2, T_pred, conf):
            res = solve(K, P, uv, L3, l2, T_pred, conf)
            return perturb_pose(res, _image_seed(s, np.asarray(uv), np.asarray(l2)), r, t)

        vo._estimate_pose = noisy


# ----------------------------------------------------------------------------- the hook


def seeded_effect(conf: dict) -> _Effect:
    """The effect a ``seeded`` section names, its keys checked (nothing applied yet): what
    :func:`apply_seeded` builds, and what a ``--set`` of it is checked with before any work."""
    if not isinstance(conf, dict) or not isinstance(conf.get("effect"), str):
        raise SeededError(
            f"run_vo config: key 'seeded': expected a table with 'effect' = one of "
            f"{', '.join(SEEDED_EFFECTS.names())}, got {_short(repr(conf))}"
        )
    return SEEDED_EFFECTS.create(conf["effect"], **conf)  # an unknown name: one line listing the known ones


def apply_seeded(vo: Any, conf: dict) -> _Effect:
    """Apply the effect ``conf`` names to a built StereoVO; returns it (``.conf``: its checked config)."""
    effect = seeded_effect(conf)
    effect.apply(vo)
    return effect


def seeded_spec(base: str | MethodSpec, effect: str, **params: Any) -> MethodSpec:
    """``base`` with ``effect`` in its conf, named ``<base>+<effect>-<value>`` (the first
    number of ``params``); the effect's keys are checked when the VO is built."""
    spec = get_method(base)
    if spec.external:
        raise SeededError(f"method '{spec.name}': an external peer cannot carry a seeded effect")
    size = next((v for v in params.values() if isinstance(v, (int, float))), None)
    name = f"{spec.name}+{effect}" + ("" if size is None else f"-{size:g}")
    conf = {**spec.conf, "seeded": {"effect": effect, **params}}
    return dataclasses.replace(spec, name=name, conf=conf)


def register_seeded(base: str | MethodSpec, effect: str, **params: Any) -> MethodSpec:
    """:func:`seeded_spec`, registered so that it runs by name (in this process)."""
    return register_method(seeded_spec(base, effect, **params))
