"""Stereo point+line VO: ``run_vo(source, method, mode, mask) -> VOResult``.

Per frame: detect + describe once (left image; right image for points, and for lines only
when ``stereo.line_stereo = "match"``), stereo -> 3D points/lines in the left camera frame,
temporal matching against the reference frame (the last tracked frame; the last strong
keyframe too when that tracking is weak), pose from 2D-3D correspondences (see
:mod:`.pose`), constant-velocity fallback when tracking fails. Each frame's detections and
3D structure are reused as the next frame's reference (nothing is detected twice).

Two cores: with OpenCV line components the left image's lines and both images' point
features run in one worker thread (OpenCV releases the GIL) while the main thread detects
the right image's lines; :func:`run_vo` queues the *next* frame's worker job too, so it
runs while the current frame is matched and its pose solved. Results are identical to a
serial run (``tracking.threads = 1``). The worker runs only when the point feature, line
detector and line descriptor each declare ``thread_safe = True`` (a class attribute: the
OpenCV ones and XFeat do); a component without it keeps the frame serial. The frame's
left-right matching goes to the worker too (``tracking.worker_stereo``, default the
points) when its matcher declares ``thread_safe`` (the main thread uses the same matcher
for temporal matching at the same time).

Stage timings stored per frame (seconds): ``detect`` (point + line detection; fused ORB /
SIFT detect+describe counts here), ``describe`` (line descriptors, point descriptors when
not fused), ``stereo`` (left-right matching, sub-pixel refinement, 3D line fitting),
``match`` (temporal matching), ``pose`` (PnP + robust refinement). detect / describe are
work summed over both threads (a prefetched frame's line work counts for that frame);
``total`` is the step's wall-clock time.

Feature cache (``tracking.feature_cache``, :mod:`.feature_cache`): each frame's features +
stereo and each (reference, current) pair's temporal matches, none of which depends on the
pose, are read from / written to a folder, so a rerun that perturbs only the pose solve
(``pose.ransac_seed``) redoes only the pose-dependent part; the results are the same bytes.

Dynamic objects: ``mask='gt'`` drops features on the frame's ``dynamic_mask_left``
(dilated by a few pixels). SegFormer weights are not available offline, so the GT mask
stands in as the upper bound a semantic segmenter could reach.
"""

from __future__ import annotations

import copy
import sys
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable

import cv2
import numpy as np
from tqdm import tqdm

from ..conventions import invert, rotation_angle_deg
from ..errors import ConfigError, _short
from ..features import LINE_DESCRIPTORS, LINE_DETECTORS, POINT_FEATURES
from ..features.types import Keypoints, Lines
from ..matching import LINE_MATCHERS, POINT_MATCHERS
from ..registry import Registry, merge_config, prefixed
from ..settings import deep_merge
from . import line_verify, pose, stereo
from .feature_cache import FeatureCache, frame_digest, key_inputs, source_identity
from .geometry import nearest_pose, segment_lines
from .methods import MODES, MethodSpec, get_method
from .pose import estimate_pose
from .seeded import apply_seeded, seeded_effect
from .stereo import SparseStereo, StereoLines, StereoPoints, make_stereo
from .types import FrameRecord, VOResult

MASKS = ("none", "gt")
WORKER_STEREO = ("none", "points", "lines", "both")


class VOConfigError(ConfigError):
    pass


# The VO config sections (a method's ``conf`` and ``run_vo(config=...)``): stereo, pose and
# line_verify from their modules, tracking from this one. Component sections default to
# None: the component checks its own keys when it is built.
COMPONENT_SECTIONS = (
    "point_feature",
    "point_matcher",
    "line_detector",
    "line_descriptor",
    "line_matcher",
    "right_line_detector",
)
DEFAULT_CONF = {
    "stereo": stereo.DEFAULT_CONF,
    "pose": pose.DEFAULT_CONF,
    # temporal line matches checked in 3D against the tracked motion (vo/line_verify.py)
    "line_verify": line_verify.DEFAULT_CONF,
    "tracking": {
        "min_point_inliers": 12,
        "min_line_inliers": 8,
        "min_total_inliers": 12,
        "weak_inliers": 40,
        "max_step_m": 5.0,
        "max_step_deg": 30.0,
        "reanchor_after": 3,
        "mask_dilate_px": 5,
        "threads": 2,
        # torch intra-op threads while a learned method runs (restored on
        # close). Measured with method2 on the default clear drive, 2 cores
        # with one busy with another job: 0.42 s/frame with 1 thread vs
        # 2.4-4.2 s with 2 (torch's worker threads wait on the busy core).
        # 0 = leave torch's setting.
        "torch_threads": 1,
        # Left-right matching (stereo) that the worker thread runs with the frame's
        # features, a frame ahead like them: "points", "lines", "both" or "none". It
        # depends on nothing but the frame itself, so it moves off the main thread, which
        # then only tracks (temporal matching + pose): for method2 the main thread held
        # ~250 ms of a frame's ~370 ms CPU against the worker's ~120. Only for the sparse
        # back end and matchers that declare thread_safe; results are the same either way.
        "worker_stereo": "points",
        # A folder caching each frame's features + stereo and each pair's temporal matches
        # (vo/feature_cache.py): reruns that perturb only the pose solve (pose.ransac_seed,
        # seeded pose noise) redo only it. "" = off. Results are the same either way.
        "feature_cache": "",
    },
    **dict.fromkeys(COMPONENT_SECTIONS),
    # a seeded regression for the gate's calibration trials (vo/seeded.py); None: the unchanged pipeline
    "seeded": None,
}
VO_SECTIONS = ("stereo", "pose", "line_verify", "tracking")
TRACKING_RANGES: dict[str, tuple[float, float]] = {
    "min_point_inliers": (0, 100_000),
    "min_line_inliers": (0, 100_000),
    "min_total_inliers": (0, 100_000),
    "weak_inliers": (0, 100_000),
    "max_step_m": (0.001, 10_000.0),
    "max_step_deg": (0.01, 180.0),
    "reanchor_after": (0, 100_000),
    "mask_dilate_px": (0, 1000),
    "threads": (1, 1024),
    "torch_threads": (0, 1024),
}
# Both ends of every number of the VO sections, keyed as merge_config reports them.
CONF_RANGES = {
    **prefixed("stereo", stereo.CONF_RANGES),
    **prefixed("pose", pose.CONF_RANGES),
    **prefixed("line_verify", line_verify.CONF_RANGES),
    **prefixed("tracking", TRACKING_RANGES),
}


def vo_sections(spec: MethodSpec, config: dict | None) -> dict:
    """Stereo / pose / line_verify / tracking settings: defaults < the method's conf < the
    run config, each layer checked key by key (unknown section or key, wrong type)."""
    method = merge_config(f"method '{spec.name}' conf", DEFAULT_CONF, spec.conf, VOConfigError, ranges=CONF_RANGES)
    layered = {**DEFAULT_CONF, **{k: method[k] for k in VO_SECTIONS}}
    out = merge_config("run_vo config", layered, config, VOConfigError, ranges=CONF_RANGES)
    uv = out["line_verify"]["unverifiable"]
    if uv not in line_verify.UNVERIFIABLE:
        raise VOConfigError(
            f"run_vo config: key 'line_verify.unverifiable': expected one of {line_verify.UNVERIFIABLE}, got {uv!r}"
        )
    return out


# component section -> (its registry, the MethodSpec field naming the component)
COMPONENTS: dict[str, tuple[Registry, str]] = {
    "point_feature": (POINT_FEATURES, "point_feature"),
    "point_matcher": (POINT_MATCHERS, "point_matcher"),
    "line_detector": (LINE_DETECTORS, "line_detector"),
    "line_descriptor": (LINE_DESCRIPTORS, "line_descriptor"),
    "line_matcher": (LINE_MATCHERS, "line_matcher"),
    "right_line_detector": (LINE_DETECTORS, "line_detector"),  # the right image's copy of the detector
}


def component_conf(spec: MethodSpec, config: dict | None, section: str) -> dict:
    """A component's settings: the method's conf < the run config, merged key by key (a
    nested override keeps its sibling keys); the component checks them strictly when it is
    built. ``right_line_detector`` starts from the line detector's settings (the right
    image's lines only give disparities: it may, e.g., use a coarser LSD scale). The same
    rule gives the ``seeded`` section (vo/seeded.py)."""
    layers = [(f"method '{spec.name}' conf", spec.conf), ("run_vo config", config or {})]
    keys = ("line_detector", "right_line_detector") if section == "right_line_detector" else (section,)
    out: dict = {}
    for key in keys:
        for where, conf in layers:
            table = conf.get(key)
            if table is None:
                continue
            if not isinstance(table, dict):
                raise VOConfigError(f"{where}: key '{key}': expected a table, got {_short(repr(table))}")
            out = deep_merge(out, table)
    return out


def build_component(spec: MethodSpec, config: dict | None, section: str) -> Any:
    """The component of ``section`` built from :func:`component_conf` by its registry."""
    registry, field = COMPONENTS[section]
    return registry.create(getattr(spec, field), **component_conf(spec, config, section))


def check_method(spec: MethodSpec, config: dict | None = None) -> None:
    """Everything :class:`StereoVO` checks of a method's settings, without running it: the
    VO sections, that each component section belongs to a component the method has, and
    each component whose settings are given passes its own strict check (it is built: the
    classical ones in microseconds and without torch; a learned one loads its network)."""
    vo_sections(spec, config)
    given = set(spec.conf) | set(config or {})
    for section in COMPONENT_SECTIONS:
        if section in given and getattr(spec, COMPONENTS[section][1]) is None:
            raise VOConfigError(
                f"method '{spec.name}' conf: key '{section}': the method has no {COMPONENTS[section][1]} "
                f"({', '.join(c for c in COMPONENT_SECTIONS if getattr(spec, COMPONENTS[c][1]) is not None)} it has)"
            )
    if "seeded" in given:
        seeded_effect(component_conf(spec, config, "seeded"))
    get_method(spec)  # its modules register its components
    for section, (registry, field) in COMPONENTS.items():
        name = getattr(spec, field)
        if name is None:
            continue
        if name not in registry:
            raise VOConfigError(
                f"method '{spec.name}': key '{field}': unknown {registry.kind} '{name}'; "
                f"expected one of {', '.join(registry.names())}"
            )
        if section in given:
            try:
                build_component(spec, config, section)  # the component's own strict check
            except ConfigError as e:
                raise VOConfigError(f"method '{spec.name}' conf: {section}: {e}") from None


def static_mask(dynamic: np.ndarray, dilate_px: int) -> np.ndarray:
    """True = usable pixel for ``mask='gt'``: the GT dynamic-object mask, dilated by
    ``dilate_px`` (features on an object's silhouette edge move with it), inverted."""
    dyn = np.asarray(dynamic, bool)
    if dilate_px > 0 and dyn.any():
        k = np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8)
        dyn = cv2.dilate(dyn.astype(np.uint8), k) > 0
    return ~dyn


def thread_safe(component: object) -> bool:
    """Whether ``component`` may run in the worker thread while the main thread works:
    it says so itself (``thread_safe = True``); unknown components are assumed not to."""
    return getattr(component, "thread_safe", False) is True


def set_torch_threads(n: int | None) -> int:
    """Set torch's intra-op threads if torch is in use (a learned component imported it);
    returns the previous setting to restore, 0 when nothing was changed."""
    torch = sys.modules.get("torch")
    if not n or torch is None:
        return 0
    old = torch.get_num_threads()
    torch.set_num_threads(int(n))
    return old


class _Job:
    """Named tasks of one frame, each run once by whichever thread claims it first: the
    worker runs them in order (:meth:`run_all`), the main thread may claim one it is
    ready for before the worker got to it (:meth:`run`). A task is the same computation
    in either thread, so results do not depend on who ran it."""

    def __init__(self, tasks: dict[str, Callable[[], Any]]):
        self.tasks = tasks
        self.results: dict[str, Any] = {}
        self._errors: dict[str, BaseException] = {}
        self._done = {name: threading.Event() for name in tasks}
        self._claimed: set[str] = set()
        self._lock = threading.Lock()

    def run(self, name: str) -> bool:
        """Run task ``name`` in this thread unless a thread has claimed it already;
        True when this call ran it."""
        with self._lock:
            if name not in self.tasks or name in self._claimed:
                return False
            self._claimed.add(name)
        try:
            self.results[name] = self.tasks[name]()
        except BaseException as e:  # a thread waiting in get() re-raises it
            self._errors[name] = e
            raise
        finally:
            self._done[name].set()
        return True

    def get(self, name: str) -> Any:
        """The result of task ``name``: run here if unclaimed, else wait for its thread."""
        self.run(name)
        self._done[name].wait()
        if name in self._errors:
            raise self._errors[name]
        return self.results[name]

    def run_all(self) -> dict[str, Any]:
        for name in self.tasks:
            self.run(name)
        return self.results


@dataclass
class _Frame:
    index: int
    kp: Keypoints | None
    P: StereoPoints | None
    lines: Lines | None
    L: StereoLines | None
    T_world: np.ndarray
    digest: str = ""  # of the frame's input bytes (feature_cache.frame_digest), when the cache is on

    @property
    def n_3d(self) -> int:
        return int(
            (self.P.valid.sum() if self.P is not None else 0) + (self.L.valid.sum() if self.L is not None else 0)
        )


class StereoVO:
    """Stateful VO over frames; :func:`run_vo` drives it over a whole source."""

    def __init__(
        self,
        rig,
        method: str | MethodSpec,
        mode: str | None = None,
        mask: str = "none",
        config: dict | None = None,
        sequence_id: str = "",
    ):
        self.spec = get_method(method)
        self.mode = mode or self.spec.mode
        if self.mode not in MODES:
            raise VOConfigError(f"run_vo: key 'mode': expected one of {MODES}, got {self.mode!r}")
        if mask not in MASKS:
            raise VOConfigError(f"run_vo: key 'mask': expected one of {MASKS}, got {mask!r}")
        self.spec.check_mode(self.mode)
        self.mask_kind = mask
        self.rig, self.K = rig, rig.intrinsics
        cfg = copy.deepcopy(config or {})
        sections = vo_sections(self.spec, cfg)
        self.use_points = self.mode in ("points", "both")
        self.use_lines = self.mode in ("lines", "both")

        def comp(section: str, used: bool) -> Any:
            return build_component(self.spec, cfg, section) if used else None

        self.pf, self.pm = comp("point_feature", self.use_points), comp("point_matcher", self.use_points)
        self.ld, self.lde = comp("line_detector", self.use_lines), comp("line_descriptor", self.use_lines)
        self.lm = comp("line_matcher", self.use_lines)
        # OpenCV detector objects are not thread-safe: the right image gets its own pair
        self.ld_r, self.lde_r = comp("right_line_detector", self.use_lines), comp("line_descriptor", self.use_lines)
        # a method may carry its own stereo / pose / tracking settings; the run config wins
        self.stereo_conf, self.pose_conf, self.track_conf = (sections[k] for k in ("stereo", "pose", "tracking"))
        self.verify_conf = sections["line_verify"]
        self.stereo = make_stereo(rig, self.stereo_conf)
        self._estimate_pose = estimate_pose  # the solver _track calls (a seeded effect may wrap it)
        seeded = component_conf(self.spec, cfg, "seeded") if "seeded" in {*cfg, *self.spec.conf} else None
        self.config = {
            "method": self.spec.to_dict(),
            "mode": self.mode,
            "mask": mask,
            "stereo": self.stereo_conf,
            "pose": self.pose_conf,
            "tracking": self.track_conf,
            "line_verify": self.verify_conf,
            "components": {
                k: getattr(c, "conf", {})
                for k, c in [
                    ("point_feature", self.pf),
                    ("point_matcher", self.pm),
                    ("line_detector", self.ld),
                    ("line_descriptor", self.lde),
                    ("line_matcher", self.lm),
                ]
                if c is not None
            },
        }
        effect = None
        if seeded is not None:  # after the components exist, before any frame: the effect wraps them
            effect = apply_seeded(self, seeded)
            self.config["seeded"] = effect.conf
        self._cache = self._open_cache(cfg, sequence_id, effect)
        self.prev: _Frame | None = None  # last tracked frame (reference)
        self.key: _Frame | None = None  # last strongly tracked frame
        self.poses: list[np.ndarray] = []
        self.n_lost = 0
        self._ref_images: dict[int, np.ndarray] = {}  # left images of prev/key (for learned matchers)
        # one worker thread (see worker_job / prefetch); "threads": 1 runs serially
        in_worker = (self.ld, self.lde, self.pf) if self.use_points else (self.ld, self.lde)
        threaded = self.use_lines and self.track_conf["threads"] > 1 and all(map(thread_safe, in_worker))
        self._pool = ThreadPoolExecutor(1) if threaded else None
        ws = self.track_conf["worker_stereo"]
        if ws not in WORKER_STEREO:
            raise VOConfigError(f"run_vo: key 'tracking.worker_stereo': expected one of {WORKER_STEREO}, got {ws!r}")
        # SGBM caches the frame's disparity map on its object: one thread only
        sparse = type(self.stereo) is SparseStereo
        self._worker_points = bool(
            threaded and self.use_points and ws in ("points", "both") and sparse and thread_safe(self.pm)
        )
        self._worker_lines = bool(
            threaded
            and ws in ("lines", "both")
            and sparse
            and thread_safe(self.lm)
            and thread_safe(self.ld_r)
            and thread_safe(self.lde_r)
        )
        self._torch_threads = set_torch_threads(self.track_conf["torch_threads"])
        self._pending: dict = {}  # frame index -> (its worker job, future of run_all) (see prefetch)
        # The line objects are not thread-safe (OpenCV): either thread may run a frame's
        # line tasks, and the worker may start the next frame's while this thread still
        # runs one of the current frame's, so each side's detector + descriptor is locked.
        self._left_lock, self._right_lock = threading.Lock(), threading.Lock()

    def _open_cache(self, cfg: dict, sequence_id: str, effect) -> FeatureCache | None:
        """The feature cache ``tracking.feature_cache`` names (None: off), keyed by what the
        cached stages depend on (feature_cache.key_inputs)."""
        root = self.track_conf["feature_cache"]
        if not root:
            return None
        if not sequence_id:
            raise VOConfigError(
                "run_vo: key 'tracking.feature_cache': needs the sequence identity (StereoVO(sequence_id=...); "
                "run_vo passes it)"
            )
        used = {
            "point_feature": self.pf,
            "point_matcher": self.pm,
            "line_detector": self.ld,
            "right_line_detector": self.ld_r,
            "line_descriptor": self.lde,
            "line_matcher": self.lm,
        }
        components = {
            s: (getattr(self.spec, COMPONENTS[s][1]), component_conf(self.spec, cfg, s), obj)
            for s, obj in used.items()
            if obj is not None
        }
        # an effect on these stages keys its own entries; pose noise shares the unperturbed ones
        seeded = self.config.get("seeded") if effect is not None and effect.perturbs_features else None
        inputs = key_inputs(
            sequence_id,
            self.rig,
            self.mode,
            self.mask_kind,
            int(self.track_conf["mask_dilate_px"]),
            components,
            self.stereo_conf,
            seeded,
        )
        return FeatureCache(root, inputs)

    # ------------------------------------------------------------------ features
    def _static_mask(self, frame) -> np.ndarray | None:
        if self.mask_kind == "none":
            return None
        dyn = getattr(frame, "dynamic_mask_left", None)
        if dyn is None:
            raise VOConfigError("mask='gt' needs frames with 'dynamic_mask_left' (this source has none)")
        return static_mask(dyn, int(self.track_conf["mask_dilate_px"]))

    def _left_lines(self, left, mask) -> tuple[Lines, float, float]:
        with self._left_lock:  # one frame at a time (see __init__)
            t0 = time.perf_counter()
            sl = self.ld(left, mask)
            t1 = time.perf_counter()
            sl = self.lde(left, sl)
            return sl, t1 - t0, time.perf_counter() - t1

    def _points(self, image, mask=None) -> tuple[Keypoints, float, float]:
        t0 = time.perf_counter()
        fused = getattr(self.pf, "detect_and_describe", None)
        if fused is not None:  # one pass shares the pyramid; counted as detection time
            return fused(image, mask), time.perf_counter() - t0, 0.0
        k = self.pf.detect(image, mask)
        t1 = time.perf_counter()
        return self.pf.describe(image, k), t1 - t0, time.perf_counter() - t1

    def _right_lines(self, right) -> tuple[Lines, float, float]:
        with self._right_lock:
            t0 = time.perf_counter()
            sr = self.ld_r(right)
            t1 = time.perf_counter()
            sr = self.lde_r(right, sr)
            return sr, t1 - t0, time.perf_counter() - t1

    def _job(self, left, right, mask) -> _Job:
        """A frame's features and stereo as tasks for the two threads (:class:`_Job`). The
        worker runs them in this order: both images' point features when the method has
        points, the stereo points when ``tracking.worker_stereo`` gives them to it, the
        right image's lines, the left image's lines, the stereo lines when it gives them.
        The main thread, when it starts the frame, claims the lines and stereo lines the
        worker has not started (:meth:`_features`), so each thread takes what the other
        has not reached: a frame ahead the worker does them, otherwise the main thread.
        For ORB + LSD/LBD at 640x480 the point features are ~57 ms of ~127 CPU per frame;
        for method2 (2 cores, ~345 ms CPU per frame) XFeat on both images (~85) and the
        left-right point GNN (~65) stay with the worker, the lines (~35) go to whichever
        thread gets there first, the stereo lines (~75) and tracking (~70) are the main
        thread's, ~170 ms each."""
        t = time.perf_counter
        tasks: dict[str, Callable[[], Any]] = {}
        if self.use_points:
            tasks["points"] = lambda: (self._points(left, mask), self._points(right))
        if self._worker_points:

            def stereo_points():
                (kl, _, _), (kr, _, _) = job.get("points")
                t0 = t()
                return self.stereo.points(left, right, kl, kr, self.pm), t() - t0

            tasks["P"] = stereo_points
        if self.use_lines:
            if getattr(self.stereo, "needs_right_lines", True):
                tasks["right_lines"] = lambda: self._right_lines(right)
            tasks["lines"] = lambda: self._left_lines(left, mask)
        if self._worker_lines:

            def stereo_lines():
                sl, sr = job.get("lines")[0], job.get("right_lines")[0] if "right_lines" in tasks else None
                t0 = t()
                return self.stereo.lines(left, right, sl, sr, self.lm), t() - t0

            tasks["L"] = stereo_lines
        job = _Job(tasks)
        return job

    def worker_job(self, left, right, mask) -> dict:
        """Run the worker thread's usual share of a frame here and return its results: the
        tasks of :meth:`_job` but the right image's lines, which the main thread takes
        first when it starts a frame (the split is dynamic; this is its common case).
        Public so that a benchmark can time the worker's share alone (``plvo-bench bench
        vo``)."""
        job = self._job(left, right, mask)
        for name in job.tasks:
            if name != "right_lines":
                job.run(name)
        return job.results

    def _features(self, index, left, right, mask, tm) -> _Frame:
        """The frame's features and stereo (:meth:`_compute_features`), from the feature cache
        when it holds them (a frame the worker is already computing is taken from it)."""
        if self._cache is None:
            return self._compute_features(index, left, right, mask, tm)
        t0 = time.perf_counter()
        digest = frame_digest(left, right, mask)
        hit = None if index in self._pending else self._cache.load_frame(index, digest)
        if hit is not None:
            tm.update(detect=0.0, describe=0.0, stereo=0.0, feature_cache=time.perf_counter() - t0)
            return _Frame(index, *hit, np.eye(4), digest)
        cur = self._compute_features(index, left, right, mask, tm)
        cur.digest = digest
        t1 = time.perf_counter()
        self._cache.store_frame(index, digest, cur.kp, cur.P, cur.lines, cur.L)
        tm["feature_cache"] = time.perf_counter() - t1
        return cur

    def _compute_features(self, index, left, right, mask, tm) -> _Frame:
        """Detect + describe both images, stereo -> 3D. With the worker thread, the point
        features and (``tracking.worker_stereo``) the stereo run there (see :meth:`_job`,
        usually queued a frame ahead by :meth:`prefetch`) while this thread takes the
        line tasks the worker has not started; the rest (here: the stereo the worker does
        not get) follows. Stage times are per-thread work summed over both threads,
        ``total`` is wall-clock."""
        t = time.perf_counter
        kp = P = lines = L = None
        det = desc = 0.0
        pending = self._pending.pop(index, None)
        if pending is None and self._pool:
            pending = self._submit(left, right, mask)
        sr = None
        if pending is not None:
            job, fut = pending
            for name in ("right_lines", "lines", "L"):  # unless the worker has them already
                job.run(name)
            job = fut.result()
        else:
            job = None
            if self.use_lines and getattr(self.stereo, "needs_right_lines", True):
                sr, a, b = self._right_lines(right)
                det, desc = det + a, desc + b
        st = 0.0
        if job and "right_lines" in job:
            sr, a, b = job["right_lines"]
            det, desc = det + a, desc + b
        if self.use_points:
            (kl, a, b), (kr, a2, b2) = job["points"] if job else (self._points(left, mask), self._points(right))
            det, desc = det + a + a2, desc + b + b2
            if job and "P" in job:  # matched in the worker thread
                P, dt = job["P"]
                st += dt
            else:
                t2 = t()
                P = self.stereo.points(left, right, kl, kr, self.pm)
                st += t() - t2
            kp = kl
        if self.use_lines:
            sl, a, b = job["lines"] if job else self._left_lines(left, mask)
            det, desc = det + a, desc + b
            if job and "L" in job:
                L, dt = job["L"]
                st += dt
            else:
                t3 = t()
                L = self.stereo.lines(left, right, sl, sr, self.lm)
                st += t() - t3
            lines = sl
        tm.update(detect=det, describe=desc, stereo=st)
        return _Frame(index, kp, P, lines, L, np.eye(4))

    def close(self) -> None:
        """Stop the worker thread (a later :meth:`step` runs serially)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self._pending.clear()
        if self._torch_threads:
            set_torch_threads(self._torch_threads)
            self._torch_threads = 0

    def _submit(self, left, right, mask) -> tuple[_Job, Future]:
        job = self._job(left, right, mask)
        assert self._pool is not None
        return job, self._pool.submit(job.run_all)

    def prefetch(self, index: int, frame) -> None:
        """Start the worker's share (:meth:`_job`) of a *later* frame, so
        it runs while this frame is still being tracked (stereo, matching, pose); the
        frame's own :meth:`step` then picks the result up. A no-op without the worker."""
        if self._pool is None or index in self._pending:
            return
        if self._cache is not None and self._cache.has_frame(index):
            return  # step() loads it (and computes it there if the file turns out stale)
        left, right = np.asarray(frame.left), np.asarray(frame.right)
        self._pending[index] = self._submit(left, right, self._static_mask(frame))

    # ------------------------------------------------------------------ tracking
    def _track(self, ref: _Frame, cur: _Frame, T_pred_cur_ref: np.ndarray, left, ref_img, rec: FrameRecord, tm):
        t0 = time.perf_counter()
        P, uv = np.zeros((0, 3)), np.zeros((0, 2))
        L3, l2 = np.zeros((0, 2, 3)), np.zeros((0, 3))
        pm, ps, lm, ls = self._matches(ref, cur, ref_img, left)
        if self.use_points and len(ref.kp) and len(cur.kp):
            P, uv = ref.P.P[pm[:, 0]], cur.kp.xy[pm[:, 1]].astype(np.float64)
        if self.use_lines and len(ref.lines) and len(cur.lines):
            L3, l2 = ref.L.P[lm[:, 0]], segment_lines(cur.lines.segments[lm[:, 1]].astype(np.float64))
        t1 = time.perf_counter()
        res = self._estimate_pose(self.K, P, uv, L3, l2, T_pred_cur_ref, self.pose_conf)
        t_match, t_pose = t1 - t0, time.perf_counter() - t1
        if self.verify_conf["enabled"] and len(lm):
            # the lines checked in 3D against the motion just estimated (robust, so the few
            # wrong lines hardly move it); the pose is solved again without the rejected ones
            t2 = time.perf_counter()
            Lr, Lc = ref.L.P[lm[:, 0]], cur.L.P[lm[:, 1]]
            keep = line_verify.verify_line_matches(Lr, Lc, res.T_cur_ref, self.verify_conf)
            t_match += time.perf_counter() - t2  # the check counts as matching
            if not keep.all():
                lm, ls = lm[keep], (ls[keep] if ls is not None else None)
                t3 = time.perf_counter()
                res = self._estimate_pose(self.K, P, uv, L3[keep], l2[keep], T_pred_cur_ref, self.pose_conf)
                t_pose += time.perf_counter() - t3
        tm["match"] = tm.get("match", 0.0) + t_match
        tm["pose"] = tm.get("pose", 0.0) + t_pose
        rec.kpts_prev = ref.kp.xy if ref.kp is not None else rec.kpts_prev
        rec.lines_prev = ref.lines.segments if ref.lines is not None else rec.lines_prev
        rec.point_matches, rec.line_matches, rec.point_scores, rec.line_scores = pm, lm, ps, ls
        rec.n_point_inliers, rec.n_line_inliers = int(res.point_inliers.sum()), int(res.line_inliers.sum())
        rec.ref_index = ref.index
        return res

    def _matches(self, ref: _Frame, cur: _Frame, ref_img, left):
        """Temporal matches of ``cur`` against ``ref``, (ref, cur) index pairs and scores for
        points and for lines: a function of the two frames alone (no pose goes in), so the
        feature cache keeps them per pair; which ``ref`` is asked for is the tracking's choice."""
        digest = f"{cur.digest}:{ref.digest}"
        hit = self._cache.load_pair(cur.index, ref.index, digest) if self._cache is not None else None
        if hit is not None:
            return hit
        pm = lm = np.zeros((0, 2), np.int64)
        ps = ls = None
        if self.use_points and len(ref.kp) and len(cur.kp):
            vi = np.where(ref.P.valid)[0]
            m = self.pm(ref.kp.subset(vi), cur.kp, image0=ref_img, image1=left)
            pm = np.stack([vi[m.idx[:, 0]], m.idx[:, 1]], 1) if len(m) else pm
            ps = m.scores
        if self.use_lines and len(ref.lines) and len(cur.lines):
            vi = np.where(ref.L.valid)[0]
            m = self.lm(ref.lines.subset(vi), cur.lines, image0=ref_img, image1=left)
            lm = np.stack([vi[m.idx[:, 0]], m.idx[:, 1]], 1) if len(m) else lm
            ls = m.scores
        if self._cache is not None:
            self._cache.store_pair(cur.index, ref.index, digest, pm, ps, lm, ls)
        return pm, ps, lm, ls

    def _accept(self, res, rec: FrameRecord) -> bool:
        c = self.track_conf
        npi, nli = rec.n_point_inliers, rec.n_line_inliers
        enough = {
            "points": npi >= c["min_point_inliers"],
            "lines": nli >= c["min_line_inliers"],
            "both": npi >= c["min_point_inliers"]
            or nli >= c["min_line_inliers"]
            or npi + nli >= c["min_total_inliers"],
        }[self.mode]
        T = res.T_cur_ref
        sane = np.linalg.norm(T[:3, 3]) <= c["max_step_m"] and rotation_angle_deg(T[:3, :3]) <= c["max_step_deg"]
        return bool(enough and sane)

    # ------------------------------------------------------------------ step
    def step(self, index: int, timestamp: float, frame) -> FrameRecord:
        t_start = time.perf_counter()
        tm: dict[str, float] = {}
        left, right = np.asarray(frame.left), np.asarray(frame.right)
        if left.ndim != 2 or left.dtype != np.uint8 or right.shape != left.shape:
            raise VOConfigError(
                f"frame {index}: expected left/right uint8 (H, W) gray images of one size, "
                f"got {left.dtype}{left.shape} / {right.dtype}{right.shape}"
            )
        cur = self._features(index, left, right, self._static_mask(frame), tm)
        rec = FrameRecord(index=index, timestamp=float(timestamp), status="init")
        rec.kpts_cur = cur.kp.xy if cur.kp is not None else rec.kpts_cur
        rec.lines_cur = cur.lines.segments if cur.lines is not None else rec.lines_cur
        rec.n_stereo_points = int(cur.P.valid.sum()) if cur.P is not None else 0
        rec.n_stereo_lines = int(cur.L.valid.sum()) if cur.L is not None else 0
        if cur.L is not None:
            rec.lines3d_idx = np.where(cur.L.valid)[0].astype(np.int64)
            rec.lines3d_cur = cur.L.P[rec.lines3d_idx].astype(np.float64)
        if not self.poses:
            cur.T_world = np.asarray(frame.T_world_left, dtype=np.float64)
            self.prev = self.key = cur
            self._finish(rec, cur, left, tm, t_start)
            return rec
        T_last = self.poses[-1]
        V = invert(self.poses[-2]) @ T_last if len(self.poses) >= 2 else np.eye(4)
        T_world_pred = T_last @ V
        best = None
        for ref in self._refs():
            r = FrameRecord(index=index, timestamp=float(timestamp), status="ok")
            res = self._track(ref, cur, invert(T_world_pred) @ ref.T_world, left, self._ref_img(ref), r, tm)
            ok = self._accept(res, r)
            score = (ok, r.n_point_inliers + r.n_line_inliers)
            if best is None or score > best[0]:
                best = (score, r, res, ref)
            if ok and score[1] >= self.track_conf["weak_inliers"]:
                break
        (ok, n_inl), r, res, ref = best
        for k in (
            "kpts_prev",
            "point_matches",
            "lines_prev",
            "line_matches",
            "point_scores",
            "line_scores",
            "n_point_inliers",
            "n_line_inliers",
            "ref_index",
        ):
            setattr(rec, k, getattr(r, k))
        if ok:
            rec.status = "ok"
            cur.T_world = ref.T_world @ invert(res.T_cur_ref)
            self.n_lost = 0
            self.prev = cur
            if n_inl >= self.track_conf["weak_inliers"]:
                self.key = cur
        else:
            rec.status = "fallback"
            cur.T_world = T_world_pred
            self.n_lost += 1
            # a long loss: start over from this frame's features at the predicted pose
            if self.n_lost >= self.track_conf["reanchor_after"] and cur.n_3d > 0:
                self.prev = self.key = cur
                self.n_lost = 0
        self._finish(rec, cur, left, tm, t_start)
        return rec

    def _refs(self):
        refs = [self.prev]
        if self.key is not None and self.key is not self.prev:
            refs.append(self.key)
        return refs

    def _ref_img(self, ref):
        return self._ref_images.get(ref.index)

    def _finish(self, rec, cur, left, tm, t_start):
        self._ref_images[cur.index] = left
        keep = {f.index for f in (self.prev, self.key) if f is not None}
        self._ref_images = {k: v for k, v in self._ref_images.items() if k in keep}
        T = np.asarray(cur.T_world, dtype=np.float64)
        if not np.all(np.isfinite(T)):  # never seen after nearest_pose; a NaN pose must not spread
            T = self.poses[-1] if self.poses else np.eye(4)
        cur.T_world = nearest_pose(T)  # later frames are tracked against it (ref.T_world)
        self.poses.append(cur.T_world)
        tm["total"] = time.perf_counter() - t_start
        rec.timings = tm


def run_vo(
    source,
    method: str | MethodSpec,
    mode: str | None = None,
    mask: str = "none",
    config: dict | None = None,
    progress: bool = True,
) -> VOResult:
    """Run stereo VO over every frame of ``source`` (see :mod:`.source`). ``mode`` defaults
    to the method's own; ``config`` overrides sections ``stereo``, ``pose``, ``tracking`` and
    component configs (``point_feature``, ``line_detector``, ...; ``right_line_detector``
    overrides the line detector's config for the right image only)."""
    track = vo_sections(get_method(method), config)["tracking"]
    sequence_id = source_identity(source) if track["feature_cache"] else ""
    vo = StereoVO(source.rig, method, mode, mask, config, sequence_id=sequence_id)
    ts = np.asarray(source.timestamps, dtype=np.float64)
    records = []
    try:
        frame = source.frame(0) if len(source) else None
        for i in tqdm(range(len(source)), desc=f"vo {vo.spec.name}/{vo.mode}", disable=not progress, leave=False):
            nxt = source.frame(i + 1) if i + 1 < len(source) else None
            # the worker thread queues this frame's job, then the next frame's: that one
            # runs while this frame is tracked (one frame of look-ahead, same results)
            vo.prefetch(i, frame)
            if nxt is not None:
                vo.prefetch(i + 1, nxt)
            records.append(vo.step(i, ts[i], frame))
            frame = nxt
    finally:
        vo.close()
    if vo._cache is not None:  # run.json says how much came from the cache (the VO's timings do not measure it)
        vo.config["feature_cache"] = vo._cache.summary()
    return VOResult(
        method=vo.spec.name,
        mode=vo.mode,
        mask=mask,
        timestamps=ts,
        T_world_left=np.stack(vo.poses),
        records=records,
        config=vo.config,
    )
