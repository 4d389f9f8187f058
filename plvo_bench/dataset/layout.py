"""On-disk layout of a rendered plvo-bench sequence (format version 1).

One directory per sequence and condition::

    <root>/<sequence>/<condition>/
      left/000000.png, right/000000.png   8-bit grayscale images (the VO input)
      rgb/{left,right}/000000.png         optional 8-bit sRGB colour images
      hdr/{left,right}/000000.exr         optional linear HDR radiance (float32 RGB OpenEXR)
      depth/{left,right}/000000.npz       key 'depth': float32 (H, W) z-depth in metres,
                                          0 = no hit (sky); np.savez_compressed
      instance/{left,right}/000000.png    uint16 (H, W) instance ids, 0 = sky
      lines/000000.npz                    2D line GT of both cameras, keys
                                          left_segments (S, 4) float32 x1 y1 x2 y2,
                                          left_line_id (S,) int64, left_instance_id (S,) int64,
                                          left_endpoints3d (S, 2, 3) float64 world frame,
                                          left_t_range (S, 2) float64; the same for right_*
                                          (see plvo_bench.gt.lines2d for the visibility rule);
                                          line_id < 0: a pole silhouette of this view
                                          only (plvo_bench.gt.silhouettes)
      line_contrast/000000.npz            optional, per condition: keys left (S_left,) and
                                          right (S_right,) float32 Michelson contrast across
                                          each GT segment of lines/000000.npz, index for index,
                                          NaN = not measurable (plvo_bench.gt.visibility)
      poses_left.tum, poses_right.tum     TUM: "t tx ty tz qx qy qz qw" of T_world_cam per
                                          frame (evo_ape reads them as they are)
      poses_left.kitti, poses_right.kitti KITTI: 12 numbers per frame, row-major 3x4 T_world_cam
      times.txt                           one timestamp (seconds) per frame, KITTI style
      calib.txt                           KITTI style: "P0:" left and "P1:" right 3x4
                                          projection matrices (P1 has -fx*b in column 4)
      calib.json                          {"intrinsics": {width, height, fx, fy, cx, cy},
                                          "baseline": b, "T_left_right": 4x4}
      lines3d.npz                         3D line GT: line_id (L,), endpoints (L, 2, 3),
                                          normals (L, 2, 3), instance_id (L,). Static lines are
                                          in the world frame, lines of dynamic objects in their
                                          object frame (as in plvo_bench.world.types.LineSet)
      actors.npz                          actor poses per frame: key "<actor name>" ->
                                          (N, 4, 4) T_world_obj; instances.json maps an instance
                                          to its actor (only written when there are actors)
      instances.json                      {"<id>": {"name", "semantic", "dynamic", "actor"}}
      manifest.json                       format_version, sequence, condition, frame_count,
                                          scenario, seeds, package versions, renderer variant,
                                          condition parameters (caller-supplied) and
                                          "files": {relative path: sha256} of every other file

Conventions (camera frames, pixel centres, z-depth) are those of
:mod:`plvo_bench.conventions`. Frame files are named by the zero-padded frame index.
Every file is written atomically (temporary hidden name in the same directory, then
``os.replace``, see :mod:`plvo_bench.atomic`), so a visible file is always complete;
temporary names start with "." and contain ".tmp". The depth, instance and line GT of one drive are identical across
conditions; they may be hard links to one copy (see :func:`plvo_bench.dataset.writer.link_or_copy`).
The line contrast is measured in each condition's own radiance, so it is never linked.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

FORMAT_VERSION = 1
CAMERAS = ("left", "right")
TMP_MARK = ".tmp"

# Per-frame file kinds; the GT kinds are the condition-independent ones.
FRAME_KINDS = ("image", "depth", "instance", "lines")
GT_KINDS = ("depth", "instance", "lines")
OPTIONAL_KINDS = ("rgb", "hdr", "line_contrast")
# Kinds stored as one file for both cameras.
PAIR_KINDS = ("lines", "line_contrast")

STATIC_FILES = (
    "poses_left.tum",
    "poses_right.tum",
    "poses_left.kitti",
    "poses_right.kitti",
    "times.txt",
    "calib.txt",
    "calib.json",
    "instances.json",
    "lines3d.npz",
)
MANIFEST = "manifest.json"
# written when a render claims a sequence folder; the manifest comes only when it is complete
RENDER_KEY = "render_key.json"
ACTORS = "actors.npz"


def frame_name(i: int) -> str:
    return f"{int(i):06d}"


@dataclass(frozen=True)
class SequenceLayout:
    """Paths of one sequence/condition directory."""

    dir: Path

    @classmethod
    def of(cls, root, sequence: str, condition: str) -> "SequenceLayout":
        return cls(Path(root) / sequence / condition)

    # ---- per-frame files
    def image(self, cam: str, i: int) -> Path:
        return self.dir / cam / f"{frame_name(i)}.png"

    def rgb(self, cam: str, i: int) -> Path:
        return self.dir / "rgb" / cam / f"{frame_name(i)}.png"

    def hdr(self, cam: str, i: int) -> Path:
        return self.dir / "hdr" / cam / f"{frame_name(i)}.exr"

    def depth(self, cam: str, i: int) -> Path:
        return self.dir / "depth" / cam / f"{frame_name(i)}.npz"

    def instance(self, cam: str, i: int) -> Path:
        return self.dir / "instance" / cam / f"{frame_name(i)}.png"

    def lines(self, i: int) -> Path:
        return self.dir / "lines" / f"{frame_name(i)}.npz"

    def line_contrast(self, i: int) -> Path:
        return self.dir / "line_contrast" / f"{frame_name(i)}.npz"

    def frame_files(self, i: int, kinds=FRAME_KINDS) -> list[Path]:
        """All files of frame i for the given kinds (PAIR_KINDS: one file for both cameras)."""
        out = []
        for kind in kinds:
            if kind in PAIR_KINDS:
                out.append(getattr(self, kind)(i))
            else:
                out.extend(getattr(self, kind)(cam, i) for cam in CAMERAS)
        return out

    # ---- sequence files
    def poses_tum(self, cam: str) -> Path:
        return self.dir / f"poses_{cam}.tum"

    def poses_kitti(self, cam: str) -> Path:
        return self.dir / f"poses_{cam}.kitti"

    @property
    def times(self) -> Path:
        return self.dir / "times.txt"

    @property
    def calib_txt(self) -> Path:
        return self.dir / "calib.txt"

    @property
    def calib_json(self) -> Path:
        return self.dir / "calib.json"

    @property
    def lines3d(self) -> Path:
        return self.dir / "lines3d.npz"

    @property
    def actors(self) -> Path:
        return self.dir / ACTORS

    @property
    def instances(self) -> Path:
        return self.dir / "instances.json"

    @property
    def manifest(self) -> Path:
        return self.dir / MANIFEST


def is_tmp(path: Path) -> bool:
    """A temporary of an atomic write (see plvo_bench.atomic.atomic_path)."""
    return path.name.startswith(".") and TMP_MARK in path.name


def is_unfinished(folder: Path) -> bool:
    """A folder a render claimed and did not complete (interrupted, or still running): its
    frames are not to be read, and folders that expand to sequences leave it out."""
    return (Path(folder) / RENDER_KEY).is_file() and not (Path(folder) / MANIFEST).is_file()
