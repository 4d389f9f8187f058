"""Write one sequence/condition directory (layout in :mod:`plvo_bench.dataset.layout`).

Typical use by the render harness::

    w = SequenceWriter(root, "town01", "fog")
    w.write_static(rig, drive.timestamps, drive.T_world_left, lines3d=world.lines,
                   instances=instances_from_objects(world.objects), actor_poses=poses)
    for i in range(len(drive)):
        if not w.frame_done(i):                      # resume after an interruption
            w.write_frame(i, FrameData(...), gt_from=clear_writer.layout)
    w.finalize({"scenario": ..., "seeds": ..., "mitsuba_variant": ..., "condition": ...})
"""

from __future__ import annotations

import hashlib
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import write_json
from ..conventions import StereoRig
from ..errors import DatasetError
from ..gt.lines2d import Lines2D
from ..provenance import PACKAGES, package_versions  # noqa: F401  (re-exported: manifests record them)
from ..world.types import LineSet
from . import formats
from .layout import CAMERAS, FORMAT_VERSION, FRAME_KINDS, GT_KINDS, STATIC_FILES, SequenceLayout, frame_name, is_tmp


@dataclass
class FrameData:
    """Everything rendered for one frame. GT fields may be None when linked from elsewhere."""

    left: np.ndarray  # (H, W) uint8
    right: np.ndarray
    depth_left: np.ndarray | None = None  # (H, W) float32 z-depth, 0 = sky
    depth_right: np.ndarray | None = None
    instance_left: np.ndarray | None = None  # (H, W) uint16
    instance_right: np.ndarray | None = None
    lines_left: Lines2D | None = None
    lines_right: Lines2D | None = None
    rgb_left: np.ndarray | None = None  # (H, W, 3) uint8
    rgb_right: np.ndarray | None = None
    hdr_left: np.ndarray | None = None  # (H, W, 3) float32 linear
    hdr_right: np.ndarray | None = None
    # (S,) float32 contrast of each GT segment of lines_* in THIS condition's radiance
    # (plvo_bench.gt.visibility.frame_contrast); given even when the GT is linked.
    contrast_left: np.ndarray | None = None
    contrast_right: np.ndarray | None = None


def link_or_copy(src, dst) -> None:
    """Hard-link ``src`` to ``dst`` (copy where links are impossible), atomically."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise DatasetError(src, "missing file (cannot link it)")
    if dst.exists() and os.path.samefile(src, dst):
        return
    with formats.atomic_path(dst) as tmp:
        tmp.unlink()  # atomic_path pre-creates the temporary; a link needs a free name
        try:
            os.link(src, tmp)
        except OSError:  # other file system, or links not supported
            shutil.copy2(src, tmp)


def instances_from_objects(objects) -> dict[int, dict]:
    """instances.json content from ``World.objects``."""
    return {
        int(o.instance_id): {"name": o.name, "semantic": o.semantic, "dynamic": bool(o.dynamic), "actor": o.actor}
        for o in objects
    }


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


class SequenceWriter:
    """Atomic, resumable writer of ``<root>/<sequence>/<condition>/``."""

    def __init__(
        self,
        root,
        sequence: str,
        condition: str,
        *,
        with_rgb: bool = False,
        with_hdr: bool = False,
        with_line_contrast: bool = False,
        clean_tmp: bool = True,
    ):
        self.sequence, self.condition = sequence, condition
        self.layout = SequenceLayout.of(root, sequence, condition)
        self.layout.dir.mkdir(parents=True, exist_ok=True)
        self.kinds = FRAME_KINDS + tuple(
            k for k, on in (("rgb", with_rgb), ("hdr", with_hdr), ("line_contrast", with_line_contrast)) if on
        )
        self._rig: StereoRig | None = None
        if clean_tmp:
            self.remove_stale_tmp()

    # ---- bookkeeping
    def remove_stale_tmp(self) -> int:
        """Delete temporary files left by an interrupted run (one writer per directory)."""
        n = 0
        for p in self.layout.dir.rglob(".*"):
            if p.is_file() and is_tmp(p):
                p.unlink()
                n += 1
        return n

    @property
    def rig(self) -> StereoRig | None:
        if self._rig is None and self.layout.calib_json.is_file():
            self._rig = formats.read_calib_json(self.layout.calib_json)
        return self._rig

    def frame_files(self, i: int) -> list[Path]:
        return self.layout.frame_files(i, self.kinds)

    def frame_done(self, i: int) -> bool:
        """True when every file of frame i is present (each is complete: writes are atomic)."""
        return all(p.is_file() for p in self.frame_files(i))

    # ---- static files
    def write_static(
        self,
        rig: StereoRig,
        timestamps: np.ndarray,
        T_world_left: np.ndarray,
        *,
        lines3d: LineSet | None = None,
        instances: dict[int, dict] | None = None,
        actor_poses: dict[str, np.ndarray] | None = None,
    ) -> None:
        """Calibration, timestamps, poses of both cameras, 3D lines, instances, actor poses."""
        L = self.layout
        timestamps = np.asarray(timestamps, dtype=np.float64)
        T_world_left = np.asarray(T_world_left, dtype=np.float64)
        if T_world_left.shape != (len(timestamps), 4, 4):
            raise ValueError(f"T_world_left {T_world_left.shape} does not match {len(timestamps)} timestamps")
        T_world_right = T_world_left @ rig.T_left_right
        self._rig = rig
        formats.write_calib(L.calib_txt, L.calib_json, rig)
        formats.write_times(L.times, timestamps)
        for cam, poses in (("left", T_world_left), ("right", T_world_right)):
            formats.write_tum(L.poses_tum(cam), timestamps, poses)
            formats.write_kitti(L.poses_kitti(cam), poses)
        ls = lines3d if lines3d is not None else LineSet.empty()
        formats.write_npz(
            L.lines3d,
            line_id=ls.line_id.astype(np.int64),
            endpoints=ls.endpoints,
            normals=ls.normals,
            instance_id=ls.instance_id.astype(np.int64),
        )
        write_json(L.instances, {str(k): v for k, v in (instances or {}).items()}, sort_keys=True)
        if actor_poses:
            for name, P in actor_poses.items():
                if np.shape(P) != (len(timestamps), 4, 4):
                    raise ValueError(f"actor '{name}': poses {np.shape(P)}, expected ({len(timestamps)}, 4, 4)")
            formats.write_npz(L.actors, **{k: np.asarray(v, np.float64) for k, v in actor_poses.items()})

    # ---- frames
    def _check(self, name: str, a: np.ndarray, dtype, shape) -> None:
        if a.dtype != dtype or a.shape != shape:
            raise ValueError(f"frame field '{name}': expected {np.dtype(dtype)} {shape}, got {a.dtype} {a.shape}")

    def write_frame(self, i: int, frame: FrameData, *, gt_from: SequenceLayout | None = None) -> None:
        """Write frame i. With ``gt_from`` (another condition of the same drive), the depth,
        instance and line GT are hard-linked from there instead of written from ``frame``."""
        L = self.layout
        rig = self.rig
        hw = (rig.intrinsics.height, rig.intrinsics.width) if rig else frame.left.shape
        for cam in CAMERAS:
            self._check(cam, getattr(frame, cam), np.uint8, hw)
        if gt_from is not None:
            self.link_gt(i, gt_from)
        else:
            for cam in CAMERAS:
                depth = getattr(frame, f"depth_{cam}")
                inst = getattr(frame, f"instance_{cam}")
                if depth is None or inst is None or getattr(frame, f"lines_{cam}") is None:
                    raise ValueError(f"frame {i}: GT for '{cam}' missing and no gt_from given")
                self._check(f"depth_{cam}", depth, np.float32, hw)
                self._check(f"instance_{cam}", inst, np.uint16, hw)
                if not np.all(np.isfinite(depth)) or np.any(depth < 0):
                    raise ValueError(f"frame {i}: depth_{cam} has NaN/inf/negative values")
                formats.write_npz(L.depth(cam, i), depth=depth)
                formats.write_png(L.instance(cam, i), inst)
            lines_l, lines_r = frame.lines_left, frame.lines_right
            if lines_l is None or lines_r is None:  # checked per camera above; says so to the type checker
                raise ValueError(f"frame {i}: line GT missing and no gt_from given")
            arrays = {**lines_l.to_arrays("left_"), **lines_r.to_arrays("right_")}
            formats.write_npz(L.lines(i), **arrays)
        for cam in CAMERAS:
            rgb, hdr = getattr(frame, f"rgb_{cam}"), getattr(frame, f"hdr_{cam}")
            if "rgb" in self.kinds or rgb is not None:
                if rgb is None:
                    raise ValueError(f"frame {i}: writer expects rgb_{cam}")
                self._check(f"rgb_{cam}", rgb, np.uint8, (*hw, 3))
                formats.write_png(L.rgb(cam, i), rgb)
            if "hdr" in self.kinds or hdr is not None:
                if hdr is None:
                    raise ValueError(f"frame {i}: writer expects hdr_{cam}")
                self._check(f"hdr_{cam}", hdr, np.float32, (*hw, 3))
                formats.write_exr(L.hdr(cam, i), hdr)
        self._write_contrast(i, frame, gt_from)
        # Images last: a frame whose images exist has its GT too.
        for cam in CAMERAS:
            formats.write_png(L.image(cam, i), getattr(frame, cam))

    def _write_contrast(self, i: int, frame: FrameData, gt_from: SequenceLayout | None) -> None:
        """line_contrast/NNNNNN.npz, checked against the segment count of the frame's GT."""
        cl, cr = frame.contrast_left, frame.contrast_right
        if cl is None and cr is None and "line_contrast" not in self.kinds:
            return
        if cl is None or cr is None:
            raise ValueError(f"frame {i}: writer expects contrast_left and contrast_right")
        if gt_from is None:
            if frame.lines_left is None or frame.lines_right is None:
                raise ValueError(f"frame {i}: line contrast given without line GT")
            counts = (len(frame.lines_left), len(frame.lines_right))
        else:  # GT linked from another condition (already done): count what is stored
            a = formats.read_npz(self.layout.lines(i), ["left_line_id", "right_line_id"])
            counts = (len(a["left_line_id"]), len(a["right_line_id"]))
        for cam, c, n in (("left", cl, counts[0]), ("right", cr, counts[1])):
            self._check(f"contrast_{cam}", np.asarray(c), np.float32, (n,))
            if np.any(np.isinf(c)) or np.any(c < 0):
                raise ValueError(
                    f"frame {i}: contrast_{cam} has infinite or negative values "
                    "(NaN marks a segment that could not be measured)"
                )
        formats.write_npz(self.layout.line_contrast(i), left=cl, right=cr)

    def link_gt(self, i: int, src: SequenceLayout) -> None:
        """Hard-link (or copy) the condition-independent GT files of frame i from ``src``."""
        for s, d in zip(src.frame_files(i, GT_KINDS), self.layout.frame_files(i, GT_KINDS)):
            link_or_copy(s, d)

    # ---- manifest
    def finalize(self, manifest_extra: dict | None = None) -> dict:
        """Check completeness, checksum every file, write manifest.json atomically."""
        L = self.layout
        missing = [n for n in STATIC_FILES if not (L.dir / n).is_file()]
        if missing:
            raise DatasetError(L.dir, f"cannot finalize: missing {missing} (call write_static)")
        n = len(formats.read_times(L.times))
        for i in range(n):
            if not self.frame_done(i):
                absent = [str(p.relative_to(L.dir)) for p in self.frame_files(i) if not p.is_file()]
                raise DatasetError(L.dir, f"cannot finalize: frame {frame_name(i)} incomplete, missing {absent}")
        files = {}
        for p in sorted(L.dir.rglob("*")):
            if p.is_file() and not is_tmp(p) and p != L.manifest:
                files[p.relative_to(L.dir).as_posix()] = sha256_file(p)
        rig = self.rig
        if rig is None:
            raise DatasetError(L.dir, "cannot finalize: no calibration (call write_static)")
        manifest = {
            "format_version": FORMAT_VERSION,
            "sequence": self.sequence,
            "condition": self.condition,
            "frame_count": n,
            "image_size": [rig.intrinsics.width, rig.intrinsics.height],
            "optional_outputs": [k for k in self.kinds if k not in FRAME_KINDS],
            "package_versions": package_versions(),
            **(manifest_extra or {}),
            "files": files,
        }
        write_json(L.manifest, manifest, sort_keys=True)
        return manifest
