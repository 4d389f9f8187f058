"""Read a sequence/condition directory lazily, validating every file it touches.

``Sequence.open(path)`` reads the small static files (calibration, timestamps, poses,
instances) at once and every frame on demand; each problem raises
:class:`DatasetError` naming the file and what was wrong.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Iterable

import numpy as np

from ..atomic import write_json
from ..conventions import Intrinsics, StereoRig
from ..errors import DatasetError, PlvoError
from ..fingerprint import fingerprint
from ..gt.lines2d import Lines2D
from ..world.types import LineSet
from . import formats
from .layout import CAMERAS, MANIFEST, SequenceLayout, is_tmp, is_unfinished
from .writer import sha256_file

log = logging.getLogger(__name__)


@dataclass
class Frame:
    index: int
    timestamp: float
    left: np.ndarray  # (H, W) uint8
    right: np.ndarray
    depth_left: np.ndarray  # (H, W) float32 z-depth, 0 = sky
    depth_right: np.ndarray
    instance_left: np.ndarray  # (H, W) uint16, 0 = sky
    instance_right: np.ndarray
    lines_left: Lines2D
    lines_right: Lines2D
    T_world_left: np.ndarray  # (4, 4)
    T_world_right: np.ndarray
    dynamic_mask_left: np.ndarray  # (H, W) bool, pixels of moving objects
    dynamic_mask_right: np.ndarray
    # (S,) float32 contrast of each GT segment in this condition; None without the file
    contrast_left: np.ndarray | None = None
    contrast_right: np.ndarray | None = None


def _validate_lines(path: Path, arrays: dict, prefix: str) -> Lines2D:
    n = None
    for f, (dtype, tail) in Lines2D.SCHEMA.items():
        a = arrays[prefix + f]
        if n is None:
            n = a.shape[0] if a.ndim else -1
        if a.shape != (n, *tail) or a.dtype != dtype:
            raise DatasetError(
                path, f"array '{prefix}{f}': {a.dtype} {a.shape}, expected {np.dtype(dtype)} {(n, *tail)}"
            )
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise DatasetError(path, f"array '{prefix}{f}' has NaN or infinite values")
    return Lines2D.from_arrays(arrays, prefix)


class Sequence:
    """One rendered sequence under one condition."""

    def __init__(self, path):
        self.path = Path(path)
        self.layout = SequenceLayout(self.path)
        if not self.path.is_dir():
            raise DatasetError(self.path, "not a directory")
        L = self.layout
        self.rig: StereoRig = formats.read_calib_json(L.calib_json)
        self.timestamps = formats.read_times(L.times)
        n = len(self.timestamps)
        if n and np.any(np.diff(self.timestamps) <= 0):
            raise DatasetError(L.times, "timestamps must increase strictly")
        poses = {}
        for cam in CAMERAS:
            t, P = formats.read_tum(L.poses_tum(cam))
            if len(t) != n:
                raise DatasetError(L.poses_tum(cam), f"{len(t)} poses, expected {n} (times.txt)")
            if not np.allclose(t, self.timestamps, rtol=0, atol=1e-9):
                raise DatasetError(L.poses_tum(cam), "timestamps differ from times.txt")
            poses[cam] = P
        self.poses_left, self.poses_right = poses["left"], poses["right"]
        expect_right = self.poses_left @ self.rig.T_left_right
        if not np.allclose(self.poses_right, expect_right, atol=1e-6):
            raise DatasetError(L.poses_tum("right"), "right poses are not left poses @ T_left_right")
        raw = formats.read_json(L.instances)
        if not isinstance(raw, dict):
            raise DatasetError(L.instances, f'expected a JSON object {{"<int id>": {{...}}}}, got {type(raw).__name__}')
        try:
            self.instances = {int(k): dict(v) for k, v in raw.items()}
        except (ValueError, TypeError):
            raise DatasetError(L.instances, 'expected {"<int id>": {name, semantic, dynamic}}') from None
        self.dynamic_ids = np.array(sorted(k for k, v in self.instances.items() if v.get("dynamic")), dtype=np.int64)

    @classmethod
    def open(cls, path) -> "Sequence":
        return cls(path)

    # ---- static
    @property
    def intrinsics(self) -> Intrinsics:
        return self.rig.intrinsics

    def __len__(self) -> int:
        return len(self.timestamps)

    @cached_property
    def manifest(self) -> dict:
        man = formats.read_json(self.layout.manifest)
        if not isinstance(man, dict):
            raise DatasetError(self.layout.manifest, f"expected a JSON object, got {type(man).__name__}")
        return man

    @cached_property
    def lines3d(self) -> LineSet:
        """3D lines as stored: static ones in the world frame, dynamic ones in object frame."""
        p = self.layout.lines3d
        a = formats.read_npz(p, ["line_id", "endpoints", "normals", "instance_id"])
        n = a["line_id"].shape[0]
        for k, shape in (("line_id", (n,)), ("endpoints", (n, 2, 3)), ("normals", (n, 2, 3)), ("instance_id", (n,))):
            if a[k].shape != shape:
                raise DatasetError(p, f"array '{k}': shape {a[k].shape}, expected {shape}")
        if not (np.all(np.isfinite(a["endpoints"])) and np.all(np.isfinite(a["normals"]))):
            raise DatasetError(p, "NaN or infinite endpoints/normals")
        return LineSet(a["line_id"], a["endpoints"], a["normals"], a["instance_id"])

    @cached_property
    def actor_poses(self) -> dict[str, np.ndarray]:
        """Actor name -> (N, 4, 4) T_world_obj per frame (empty without actors)."""
        p = self.layout.actors
        if not p.is_file():
            return {}
        a = formats.read_npz(p)
        for k, v in a.items():
            if v.shape != (len(self), 4, 4):
                raise DatasetError(p, f"array '{k}': shape {v.shape}, expected {(len(self), 4, 4)}")
        return a

    def lines3d_at(self, i: int) -> LineSet:
        """All 3D lines in the world frame at frame i (dynamic ones moved by their actor)."""
        ls = self.lines3d
        ep, nr = ls.endpoints.copy(), ls.normals.copy()
        for inst, info in self.instances.items():
            actor = info.get("actor")
            if not info.get("dynamic") or actor is None:
                continue
            if actor not in self.actor_poses:
                raise DatasetError(self.layout.actors, f"missing poses of actor '{actor}'")
            T = self.actor_poses[actor][i]
            m = ls.instance_id == inst
            ep[m] = ep[m] @ T[:3, :3].T + T[:3, 3]
            nr[m] = nr[m] @ T[:3, :3].T
        return LineSet(ls.line_id, ep, nr, ls.instance_id)

    # ---- per-frame files
    def _hw(self) -> tuple[int, int]:
        return self.intrinsics.height, self.intrinsics.width

    def _index(self, i: int) -> int:
        if not -len(self) <= i < len(self):
            raise IndexError(f"{self.path}: frame {i} out of range (0..{len(self) - 1})")
        return i % len(self)

    def image(self, cam: str, i: int) -> np.ndarray:
        return formats.read_png(self.layout.image(cam, self._index(i)), dtype=np.uint8, shape=self._hw())

    def rgb(self, cam: str, i: int) -> np.ndarray:
        return formats.read_png(self.layout.rgb(cam, self._index(i)), dtype=np.uint8, shape=(*self._hw(), 3))

    def hdr(self, cam: str, i: int) -> np.ndarray:
        p = self.layout.hdr(cam, self._index(i))
        img = formats.read_exr(p)
        if img.shape != (*self._hw(), 3):
            raise DatasetError(p, f"shape {img.shape}, expected {(*self._hw(), 3)}")
        return img

    def depth(self, cam: str, i: int) -> np.ndarray:
        p = self.layout.depth(cam, self._index(i))
        d = formats.read_npz(p, ["depth"])["depth"]
        if d.dtype != np.float32 or d.shape != self._hw():
            raise DatasetError(p, f"depth {d.dtype} {d.shape}, expected float32 {self._hw()}")
        if np.isnan(d).any():
            raise DatasetError(p, f"NaN depth ({int(np.isnan(d).sum())} pixels)")
        if not np.all(np.isfinite(d)) or np.any(d < 0):
            raise DatasetError(p, "infinite or negative depth (0 marks no hit)")
        return d

    def instance(self, cam: str, i: int) -> np.ndarray:
        return formats.read_png(self.layout.instance(cam, self._index(i)), dtype=np.uint16, shape=self._hw())

    def lines(self, i: int) -> tuple[Lines2D, Lines2D]:
        return read_lines_file(self.layout.lines(self._index(i)))

    def line_contrast(
        self, i: int, lines: tuple[Lines2D, Lines2D] | None = None
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """(left, right) contrast per GT segment of frame i (plvo_bench.gt.visibility), or
        None when the sequence has no line_contrast file (rendered before it existed).
        ``lines``: frame i's GT lines when already read (their counts are checked)."""
        p = self.layout.line_contrast(self._index(i))
        if not p.is_file():
            return None
        a = formats.read_npz(p, list(CAMERAS))
        counts = [len(x) for x in (lines or self.lines(i))]
        for cam, n in zip(CAMERAS, counts):
            c = a[cam]
            if c.dtype != np.float32 or c.shape != (n,):
                raise DatasetError(
                    p,
                    f"array '{cam}': {c.dtype} {c.shape}, expected float32 "
                    f"({n},), one value per {cam} segment of lines/{p.name}",
                )
            if np.any(np.isinf(c)) or np.any(c < 0):
                raise DatasetError(p, f"array '{cam}': infinite or negative contrast (NaN marks unmeasured)")
        return a["left"], a["right"]

    def dynamic_mask(self, instance: np.ndarray) -> np.ndarray:
        return np.isin(instance, self.dynamic_ids)

    def frame(self, i: int) -> Frame:
        i = self._index(i)
        inst_l, inst_r = self.instance("left", i), self.instance("right", i)
        lines_l, lines_r = self.lines(i)
        contrast = self.line_contrast(i, (lines_l, lines_r)) or (None, None)
        return Frame(
            index=i,
            timestamp=float(self.timestamps[i]),
            left=self.image("left", i),
            right=self.image("right", i),
            depth_left=self.depth("left", i),
            depth_right=self.depth("right", i),
            instance_left=inst_l,
            instance_right=inst_r,
            lines_left=lines_l,
            lines_right=lines_r,
            T_world_left=self.poses_left[i],
            T_world_right=self.poses_right[i],
            dynamic_mask_left=self.dynamic_mask(inst_l),
            dynamic_mask_right=self.dynamic_mask(inst_r),
            contrast_left=contrast[0],
            contrast_right=contrast[1],
        )

    def __getitem__(self, i: int) -> Frame:
        return self.frame(i)

    def __iter__(self):
        return (self.frame(i) for i in range(len(self)))

    # ---- integrity
    def verify_checksums(self) -> int:
        """Compare every file listed in manifest.json with its sha256; returns the count.

        Raises on the first missing or modified file, and on files the manifest lacks.
        """
        listed = self.manifest.get("files")
        if not isinstance(listed, dict):
            raise DatasetError(self.layout.manifest, "key 'files': expected {path: sha256}")
        for rel, digest in sorted(listed.items()):
            if not _inside(rel):  # a hostile manifest must not make us read files elsewhere
                raise DatasetError(self.layout.manifest, f"key 'files': {rel!r} is not a path inside the sequence")
            p = self.path / rel
            if not p.is_file():
                raise DatasetError(p, "missing file (listed in manifest.json)")
            if sha256_file(p) != digest:
                raise DatasetError(p, "sha256 mismatch: file modified since manifest.json was written")
        for p in self.path.rglob("*"):
            if p.is_file() and not is_tmp(p) and p.name != MANIFEST:
                rel = p.relative_to(self.path).as_posix()
                if rel not in listed:
                    raise DatasetError(p, "file not listed in manifest.json")
        return len(listed)


def _inside(rel: str) -> bool:
    parts = Path(rel).parts
    return bool(parts) and not Path(rel).is_absolute() and ".." not in parts


# Result of verify_sequence, beside manifest.json. Named like an atomic-write temporary
# (hidden, ".tmp"): the writer never lists it in a manifest and deletes it when the
# sequence is rendered again, which is right, since that invalidates it anyway.
VERIFY_CACHE = ".verified.tmp.json"
VERIFY_SCHEMA = 2  # 2: ctime in the stat key


def _stat_key(seq: Sequence) -> str:
    """Fingerprint of (size, mtime, ctime, inode) of every file: any edit, swap or addition
    changes it. ctime matters: an in-place edit can keep size, mtime (``touch -r``) and inode,
    but the kernel sets ctime on every write and every utime and no user call sets it back
    (only resetting the system clock could; a chmod also moves it and merely costs a rehash)."""
    stats = {}
    for p in sorted(seq.path.rglob("*")):
        if p.is_file() and not is_tmp(p):
            st = p.stat()
            stats[p.relative_to(seq.path).as_posix()] = [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]
    return fingerprint({"schema": VERIFY_SCHEMA, "files": stats})


def _check_manifest_matches(seq: Sequence) -> None:
    man, m = seq.manifest, seq.layout.manifest
    if len(seq) == 0:
        raise DatasetError(seq.layout.times, "the sequence has 0 frames")
    if man.get("frame_count", len(seq)) != len(seq):
        raise DatasetError(m, f"key 'frame_count' is {man.get('frame_count')!r} but times.txt has {len(seq)} frames")
    size = man.get("image_size")
    intr = seq.intrinsics
    if size is not None and list(size) != [intr.width, intr.height]:
        raise DatasetError(m, f"key 'image_size' is {size!r} but calib.json says {intr.width}x{intr.height}")


def verify_sequence(seq: Sequence, use_cache: bool = True) -> int:
    """Full integrity check of an opened sequence before work is spent on it: calibration
    (checked by ``Sequence.open``), frame count, manifest consistency and every checksum.

    The sha256 pass runs once: its success is cached in :data:`VERIFY_CACHE`, keyed by
    size, mtime and inode of every file, so a later call costs only a stat per file.
    Returns the number of files checked (from the cache when it applies)."""
    _check_manifest_matches(seq)
    cache = seq.path / VERIFY_CACHE
    key = _stat_key(seq)
    if use_cache and cache.is_file():
        try:
            hit = json.loads(cache.read_text(encoding="utf-8"))
            if isinstance(hit, dict) and hit.get("key") == key:
                return int(hit.get("files", 0))
        except (ValueError, OSError):
            pass  # an unreadable cache is just a miss
    n = seq.verify_checksums()
    try:
        write_json(cache, {"schema": VERIFY_SCHEMA, "key": key, "files": n})
    except OSError:
        pass  # a read-only dataset is verified every time
    return n


def find_sequences(roots: Iterable[str | Path]) -> list[Path]:
    """Sequence folders (those holding ``calib.json``): a root that is one is taken as it
    is, any other root expands to the sequences below it (sorted; hidden folders such as
    caches are skipped), e.g. ``out/default`` -> its condition folders. Roots keep their
    order; duplicates are dropped."""
    out: list[Path] = []
    for r in map(Path, roots):
        if not r.is_dir():
            raise DatasetError(r, "folder not found (expected a rendered sequence or a dataset root)")
        if (r / "calib.json").is_file():
            found = [r]
        else:
            below = sorted(
                c.parent
                for c in r.rglob("calib.json")
                if not any(part.startswith(".") for part in c.relative_to(r).parts)
            )
            found = [d for d in below if not is_unfinished(d)]
            for d in sorted(set(below) - set(found)):  # an interrupted render is not a sequence yet
                log.warning("%s: left out, its render did not finish (rerun the render to complete it)", d)
        if not found:
            raise DatasetError(
                r,
                "no rendered sequence below it (no calib.json); render one with 'plvo-bench render SCENARIO --out DIR'",
            )
        out.extend(found)
    return list(dict.fromkeys(out))


def read_lines_file(p: Path) -> tuple[Lines2D, Lines2D]:
    """The (left, right) 2D GT lines of one ``lines/NNNNNN.npz`` file, validated."""
    keys = [f"{cam}_{f}" for cam in CAMERAS for f in Lines2D.FIELDS]
    a = formats.read_npz(p, keys)
    return _validate_lines(p, a, "left_"), _validate_lines(p, a, "right_")


def open_sequence(path: str | Path) -> Sequence:
    """:meth:`Sequence.open` with errors that name the path (a missing or foreign folder is
    one clear line, never a traceback)."""
    p = Path(path)
    if not p.exists():
        raise DatasetError(p, "sequence directory not found")
    if not p.is_dir():
        raise DatasetError(p, "not a directory (expected a sequence written by 'plvo-bench render')")
    try:
        return Sequence.open(p)
    except PlvoError:
        raise
    except Exception as e:  # reader bugs or foreign dirs: still one clear line
        raise DatasetError(p, f"not a readable sequence ({type(e).__name__}: {e})") from e
