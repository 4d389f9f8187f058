"""Contact sheet of a rendered sequence: one frame under every condition with its GT lines,
plus the depth and the instance map of that frame (what a person wants to look at first)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_path
from ..dataset.layout import MANIFEST, is_unfinished
from ..dataset.reader import Sequence
from ..errors import DatasetError

CONDITION_ORDER = ("clear", "fog", "night", "night_unlit", "glare", "fog_night", "wet")


def condition_dirs(sequence_root: Path) -> list[Path]:
    """Condition folders of a sequence (a condition folder given directly maps to its parent)."""
    root = Path(sequence_root)
    if (root / MANIFEST).is_file() or (root / "calib.json").is_file():
        root = root.parent
    if not root.is_dir():
        raise DatasetError(root, "not a directory (expected a rendered sequence, e.g. out/default)")
    dirs = [d for d in sorted(root.iterdir()) if d.is_dir() and (d / "calib.json").is_file() and not is_unfinished(d)]
    if not dirs:
        raise DatasetError(root, "no condition folders with calib.json inside: render the scenario first")

    def key(d: Path):
        return (CONDITION_ORDER.index(d.name) if d.name in CONDITION_ORDER else len(CONDITION_ORDER), d.name)

    return sorted(dirs, key=key)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    scale = max(0.4, img.shape[1] / 900)
    cv2.putText(out, text, (6, int(22 * scale) + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (6, int(22 * scale) + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _id_colour(ids: np.ndarray, saturation: int = 200) -> np.ndarray:
    """Stable pseudo-random colour per id (golden-ratio hue walk)."""
    h = (ids.astype(np.float64) * 0.618034) % 1.0
    hsv = np.stack([h * 179, np.full_like(h, saturation), np.full_like(h, 255)], -1).astype(np.uint8)
    return cv2.cvtColor(hsv[None], cv2.COLOR_HSV2BGR)[0]


def draw_lines(gray: np.ndarray, segments: np.ndarray, line_ids: np.ndarray) -> np.ndarray:
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    cols = _id_colour(line_ids) if len(line_ids) else np.zeros((0, 3), np.uint8)
    for (x1, y1, x2, y2), c in zip(segments, cols):
        # 4 fractional bits: sub-pixel GT endpoints are drawn where they are.
        p1 = (int(round(x1 * 16)), int(round(y1 * 16)))
        p2 = (int(round(x2 * 16)), int(round(y2 * 16)))
        cv2.line(img, p1, p2, tuple(int(v) for v in c), 1, cv2.LINE_AA, shift=4)
    return img


def depth_view(depth: np.ndarray) -> np.ndarray:
    valid = depth > 0
    inv = np.zeros_like(depth, dtype=np.float64)
    inv[valid] = 1.0 / depth[valid]
    if valid.any():
        lo, hi = np.percentile(inv[valid], [1, 99])
        inv = np.clip((inv - lo) / max(hi - lo, 1e-9), 0, 1)
    img = cv2.applyColorMap((inv * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~valid] = 0
    return img


def instance_view(inst: np.ndarray, dynamic: np.ndarray) -> np.ndarray:
    # Static instances in pale colours so the dynamic ones (saturated magenta) stand out.
    img = _id_colour(inst.ravel(), saturation=90).reshape(*inst.shape, 3)
    img[inst == 0] = 0
    img[dynamic] = (255, 0, 255)
    return img


def default_out(sequence_root: str | Path) -> Path:
    return condition_dirs(Path(sequence_root))[0].parent / "preview.png"


def check_image_path(out: str | Path) -> None:
    """OpenCV picks the encoder by suffix; an unknown one fails only after all the work."""
    if not cv2.haveImageWriter(str(out)):
        raise DatasetError(out, "--out: unknown image type; expected a .png, .jpg, .bmp, .tif or .webp path")


MIN_TILE_WIDTH = 480  # px: tiny renders (96x72) are upscaled so that labels and lines can be read


def _upscale(img: np.ndarray, k: int) -> np.ndarray:
    # nearest neighbour: each rendered pixel stays a visible block, nothing is invented
    return img if k == 1 else cv2.resize(img, None, fx=k, fy=k, interpolation=cv2.INTER_NEAREST)


def make_preview(
    sequence_root: str | Path,
    out: str | Path | None = None,
    frame: int | None = None,
    conditions: list[str] | None = None,
) -> Path:
    """Contact sheet of one frame: every condition's left image and GT lines, plus depth and
    instances; only ``conditions`` when given (a condition left unfinished is never read)."""
    if out is not None:
        check_image_path(out)
    dirs = condition_dirs(Path(sequence_root))
    if conditions is not None:
        dirs = [d for d in dirs if d.name in conditions]
        if not dirs:
            raise DatasetError(sequence_root, f"none of the conditions {conditions} is rendered here")
    seqs = [Sequence.open(d) for d in dirs]
    n = min(len(s) for s in seqs)
    i = n // 2 if frame is None else frame
    if not 0 <= i < n:
        raise DatasetError(dirs[0], f"frame {i} out of range: the sequence has {n} frames")
    k = max(1, -(-MIN_TILE_WIDTH // seqs[0].intrinsics.width))
    tiles = []
    for d, s in zip(dirs, seqs):
        f = s.frame(i)
        left = _upscale(f.left, k)
        tiles.append(_label(cv2.cvtColor(left, cv2.COLOR_GRAY2BGR), f"{d.name} (left)"))
        # pixel centres map to pixel centres: x' = (x + 0.5) k - 0.5
        segs = (np.asarray(f.lines_left.segments, np.float64) + 0.5) * k - 0.5
        tiles.append(_label(draw_lines(left, segs, f.lines_left.line_id), f"{d.name}: {len(f.lines_left)} GT lines"))
    f0 = seqs[0].frame(i)
    extra = [
        _label(_upscale(depth_view(f0.depth_left), k), "z-depth (left)"),
        _label(_upscale(instance_view(f0.instance_left, f0.dynamic_mask_left), k), "instances (dynamic magenta)"),
    ]
    rows = [np.hstack(tiles[k : k + 2]) for k in range(0, len(tiles), 2)] + [np.hstack(extra)]
    sheet = np.vstack(rows)
    out = Path(out) if out else dirs[0].parent / "preview.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        if not cv2.imwrite(str(tmp), sheet):  # the temp name keeps the .png suffix
            raise DatasetError(out, "could not write the PNG")
    return out
