"""Per-frame cache of the VO's pose-independent stages, so reruns redo only what they perturb.

A null rerun (``pose.ransac_seed = k``) or a seeded pose-noise trial changes the pose solve
and what follows from it (tracking state, which frame is the reference), never a frame's
features: each frame's detection, description and stereo depend on its two images (and the
``mask='gt'`` mask) alone, and the temporal matches of a (reference, current) pair on those
two frames' features alone -- the matchers get no pose (``StereoVO._track``: the motion
prediction goes to the solver only). What *is* pose-dependent stays uncached: the choice of
reference (previous frame or keyframe), the 3D line check against the estimated motion
(``line_verify``) and the pose itself.

Opt-in through the VO setting ``tracking.feature_cache`` (a folder; "" = off), e.g.
``--set orb+lsd-lbd:tracking.feature_cache="cache/features"``. Layout::

    <folder>/<key[:24]>/key.json              the full key and what went into it
    <folder>/<key[:24]>/NNNNNN.npz            frame NNNNNN: left keypoints + descriptors, stereo
                                              3D points, left segments + descriptors, 3D lines
    <folder>/<key[:24]>/pairs/NNNNNN_RRRRRR.npz  temporal matches of frame NNNNNN against RRRRRR

The key (:func:`key_inputs`) is the sequence identity, the method's components with their
settings for exactly these stages (point feature, point matcher -- it matches left-right too
--, line detector, right-image detector, line descriptor, line matcher), the stereo section,
mode, mask, a seeded effect that perturbs these stages (:attr:`~.seeded._Effect.perturbs_features`;
pose noise does not, so it shares the unperturbed entries), the versions of the packages that
compute them and the sha256 of the source files that do (:func:`code_hash`, plus any plug-in
component's own file). Each file also holds the digest of its frame's input bytes (both
images and the mask), checked on every load: a frame whose images differ is recomputed, so a
source without a manifest, whose identity is only its timestamps and poses, cannot read
another drive's features. Files are written atomically (:mod:`plvo_bench.atomic`); two runs
writing the same frame write the same bytes.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import logging
import zipfile
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..atomic import atomic_open, write_json
from ..dataset.identity import manifest_fingerprint
from ..errors import ConfigError
from ..features.types import Keypoints, Lines
from ..fingerprint import fingerprint, package_version
from ..provenance import package_versions
from .stereo import StereoLines, StereoPoints

FORMAT = 1
KEY_FILE = "key.json"
_PKG = Path(__file__).resolve().parents[1]
# The code that computes the cached stages: the components, the stereo back ends, and the
# pipeline that calls them (its feature and matching steps; the tracking in the same file is
# keyed too, which costs a cold cache after a tracking edit, never a stale entry).
CODE_DIRS = ("features", "matching", "learned")
CODE_FILES = ("vo/pipeline.py", "vo/stereo.py", "vo/geometry.py", "vo/seeded.py", "vo/feature_cache.py")
FEATURE_PACKAGES = ("numpy", "scipy", "opencv-contrib-python-headless", "torch")
log = logging.getLogger(__name__)


class FeatureCacheError(ConfigError):
    """A cache folder that holds another key (a prefix clash or a hand-edited folder)."""


@lru_cache(maxsize=1)
def code_hash() -> str:
    """sha256 over the files that compute the cached stages (relative path + bytes, sorted).
    Bytes, not syntax trees: an edited comment only costs one cold cache."""
    found = {p for d in CODE_DIRS for p in (_PKG / d).rglob("*.py")} | {_PKG / f for f in CODE_FILES}
    h = hashlib.sha256()
    for p in sorted(found):
        h.update(p.relative_to(_PKG).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def outside_code(components: list[Any]) -> dict[str, str]:
    """sha256 of the source file of each component class defined outside plvo_bench (a
    plug-in): :func:`code_hash` does not see it."""
    out = {}
    for c in components:
        try:
            f = inspect.getsourcefile(type(c))
        except TypeError:  # a built-in type: no file to hash
            continue
        if f and not Path(f).resolve().is_relative_to(_PKG):
            out[type(c).__qualname__] = hashlib.sha256(Path(f).read_bytes()).hexdigest()
    return out


def source_identity(source: Any) -> str:
    """What the sequence is, wherever it lies: its manifest's identity
    (:func:`~plvo_bench.dataset.identity.manifest_fingerprint`), or for a source without one
    its timestamps and GT poses (each frame's image digest is checked on load besides)."""
    man = getattr(source, "manifest", None)
    if isinstance(man, dict):
        return manifest_fingerprint(man)
    poses = getattr(source, "poses_left", None)
    return fingerprint(
        {
            "timestamps": np.asarray(source.timestamps, np.float64),
            "poses_left": None if poses is None else np.asarray(poses, np.float64),
        }
    )


def frame_digest(left: np.ndarray, right: np.ndarray, mask: np.ndarray | None) -> str:
    """Digest of a frame's inputs to the cached stages: both images and the usable-pixel mask."""
    h = hashlib.blake2b(digest_size=16)
    for a in (left, right, mask):
        if a is None:
            h.update(b"none\0")
            continue
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}\0".encode() + a.tobytes())
    return h.hexdigest()


def key_inputs(
    sequence: str,
    rig: Any,
    mode: str,
    mask: str,
    mask_dilate_px: int,
    components: dict[str, tuple[str, dict, Any]],
    stereo_conf: dict,
    seeded: dict | None,
) -> dict:
    """Everything the cached stages of one run depend on. ``components``: section ->
    (registered name, the settings it was built from, the built object)."""
    K = rig.intrinsics
    return {
        "format": FORMAT,
        "sequence": sequence,
        "rig": {"K": np.asarray(K.K, np.float64), "size": [K.width, K.height], "baseline": float(rig.baseline)},
        "mode": mode,
        "mask": {"kind": mask, "dilate_px": mask_dilate_px if mask != "none" else None},
        "components": {
            s: {"name": name, "settings": conf, "resolved": getattr(obj, "conf", None)}
            for s, (name, conf, obj) in components.items()
        },
        "stereo": stereo_conf,
        "seeded": seeded,
        "code": {
            "package": package_version(),
            "sources_sha256": code_hash(),
            "outside": outside_code([o for _, _, o in components.values()]),
        },
        "versions": package_versions(FEATURE_PACKAGES),
    }


# ----------------------------------------------------------------------------- (de)serialising


def _put_keypoints(out: dict, kp: Keypoints) -> None:
    out.update(kp_xy=kp.xy, kp_scores=kp.scores, kp_desc=kp.desc, kp_desc_kind=np.array(kp.desc_kind))
    if kp.cv is not None:  # the cv2.KeyPoint fields, so a component reading them sees the same
        out["kp_cv"] = np.array(
            [(*k.pt, k.size, k.angle, k.response, k.octave, k.class_id) for k in kp.cv], np.float64
        ).reshape(-1, 7)


def _get_keypoints(z: Any) -> Keypoints:
    cv = None
    if "kp_cv" in z:
        cv = [
            cv2.KeyPoint(float(x), float(y), float(s), float(a), float(r), int(o), int(c))
            for x, y, s, a, r, o, c in z["kp_cv"]
        ]
    return Keypoints(z["kp_xy"], z["kp_scores"], z["kp_desc"], str(z["kp_desc_kind"]), cv)


def _put_lines(out: dict, ln: Lines) -> None:
    out["ln_segments"] = ln.segments
    if ln.desc is not None:
        out.update(ln_desc=ln.desc, ln_desc_kind=np.array(ln.desc_kind or ""))


def _get_lines(z: Any) -> Lines:
    if "ln_desc" not in z:
        return Lines(z["ln_segments"])
    return Lines(z["ln_segments"], z["ln_desc"], str(z["ln_desc_kind"]) or None)


def _put_optional(out: dict, name: str, a: np.ndarray | None) -> None:
    if a is not None:
        out[name] = np.asarray(a)


class FeatureCache:
    """One key's folder: frames and pairs loaded (digest-checked) and stored; counts hits."""

    def __init__(self, root: str | Path, inputs: dict):
        self.key = fingerprint(inputs)
        self.dir = Path(root) / self.key[:24]
        self.stats = {"frames_hit": 0, "frames_computed": 0, "pairs_hit": 0, "pairs_computed": 0}
        kf = self.dir / KEY_FILE
        if kf.is_file():
            try:
                held = json.loads(kf.read_text()).get("key")
            except (OSError, ValueError, AttributeError):
                held = None
            if held != self.key:
                raise FeatureCacheError(
                    f"{kf}: key '{self.key}' expected, the folder holds {held!r}; "
                    "remove the folder (a feature cache is safe to delete)"
                )
        else:
            write_json(kf, {"key": self.key, "inputs": inputs}, sort_keys=True, finite=True)

    def summary(self) -> dict:
        """What run.json records: the key and how much came from the cache."""
        return {"key": self.key, **self.stats}

    def _frame_file(self, index: int) -> Path:
        return self.dir / f"{index:06d}.npz"

    def _pair_file(self, index: int, ref: int) -> Path:
        return self.dir / "pairs" / f"{index:06d}_{ref:06d}.npz"

    def has_frame(self, index: int) -> bool:
        return self._frame_file(index).is_file()

    def _load(self, path: Path, digest: str) -> dict | None:
        """The arrays of ``path`` if it exists, reads, and was made from inputs of ``digest``."""
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile) as e:  # unreadable: recomputed and rewritten
            log.warning("%s: unreadable (%s); recomputing", path, e)
            return None
        if str(data.get("digest", "")) != digest:
            log.info("%s: made from other input bytes; recomputing", path)
            return None
        return data

    @staticmethod
    def _save(path: Path, arrays: dict) -> None:
        with atomic_open(path, binary=True) as fh:
            np.savez(fh, **arrays)

    def load_frame(self, index: int, digest: str):
        """(kp, P, lines, L) of frame ``index`` (None for a kind the mode lacks), or None."""
        z = self._load(self._frame_file(index), digest)
        if z is None:
            return None
        self.stats["frames_hit"] += 1
        kp = _get_keypoints(z) if "kp_xy" in z else None
        P = StereoPoints(z["P_P"], z["P_valid"]) if "P_P" in z else None
        lines = _get_lines(z) if "ln_segments" in z else None
        L = StereoLines(z["L_P"], z["L_valid"]) if "L_P" in z else None
        return kp, P, lines, L

    def store_frame(self, index: int, digest: str, kp, P, lines, L) -> None:
        out: dict = {"digest": np.array(digest)}
        if kp is not None:
            _put_keypoints(out, kp)
            out.update(P_P=P.P, P_valid=P.valid)
        if lines is not None:
            _put_lines(out, lines)
            out.update(L_P=L.P, L_valid=L.valid)
        self.stats["frames_computed"] += 1
        self._save(self._frame_file(index), out)

    def load_pair(self, index: int, ref: int, digest: str):
        """(point matches, point scores, line matches, line scores) of ``index`` against
        ``ref`` (scores None where the matcher gave none), or None."""
        z = self._load(self._pair_file(index, ref), digest)
        if z is None:
            return None
        self.stats["pairs_hit"] += 1
        return z["pm"], z.get("ps"), z["lm"], z.get("ls")

    def store_pair(self, index: int, ref: int, digest: str, pm, ps, lm, ls) -> None:
        out: dict = {"digest": np.array(digest), "pm": pm, "lm": lm}
        _put_optional(out, "ps", ps)
        _put_optional(out, "ls", ls)
        self.stats["pairs_computed"] += 1
        self._save(self._pair_file(index, ref), out)
