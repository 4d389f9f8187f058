"""Export rendered drives as SOLD2 fine-tuning data that SOLD2's own code loads unmodified.

The paper (Sec. III) fine-tunes SOLD2 on weather/lighting variants of CARLA drives and
uses SOLD2's own clear-day detections as pseudo ground truth for the adverse variants.
We render the same drive under every condition *and* know the exact 2D lines, so the
label of a frame is its GT line set (:mod:`plvo_bench.gt.lines2d`), shared by the
image of that frame under every condition.

SOLD2 (cvg/SOLD2) has no generic image-folder dataset: ``get_dataset`` knows only
synthetic_shape | wireframe | holicity | merge. We write the layout of its **Wireframe**
class, so ``out/`` *is* a SOLD2 ``DATASET_ROOT``::

    wireframe/train/<stem>_0.png         3-channel uint8 (R = G = B): ``gray_scale: true``
    wireframe/train/<stem>_0_label.npz   runs skimage's rgb2gray, which needs 3 channels
    wireframe/valid/<stem>_0.png ...     (+ <stem>_line.mat: checked in SOLD2's test mode)
    export_datasets/<name>_train.h5      key = zero-padded index of the sorted PNG list of
    export_datasets/<name>_valid.h5      the split (num_pad = ceil(log10(n)) + 1): groups
                                         junctions (N, 2) float32 (row, col), line_map
                                         (N, N) int32; one frame's conditions are hard
                                         links to one group
    sold2_wireframe_<name>.yaml          SOLD2 dataset config that works as written
    export.json, splits.json, README.md, preview.png

``stem = <sequence>__<condition>__<camera>_<frame:06d>``; the ``_0`` suffix is L-CNN's
(SOLD2 derives the ``_line.mat`` name by cutting the last two characters of the prefix).
``wireframe/valid`` is SOLD2's test split. Train/valid are split by **world** (the
scenario seed, the rule of :func:`plvo_bench.suites.check_heldout`): a world's drives,
conditions and frames are all on one side, so held-out worlds never reach training.

Labels (:mod:`plvo_bench.dataset.sold2_labels`) are in the resized training frame
(SOLD2 does not rescale exported junctions): endpoints are mapped with the pixel-centre
scaling of :meth:`plvo_bench.conventions.Intrinsics.scaled`, clipped along the line to the
pixel-centre extent, clustered without chaining (radius <= 1.5 px), and every GT segment
is accounted for as dropped (by reason), merged (duplicate junction pair) or kept.

Length rule: the render keeps GT pieces from :func:`plvo_bench.gt.lines2d.gt_min_length_px`
of the render size (1/80 of the diagonal); the export cuts, by default, at the same rule of
the *export* size (:func:`export_min_length_px`), which is the render's cut rescaled when
the aspect ratio is kept. When the resize stretches one axis more than the other, a piece
just under the render's cut can grow past the export rule on that axis, and it was never
labelled; the export then cuts at the render's cut times the larger scale instead, so the
labels are complete down to the length they claim. An explicit ``min_length_px`` below that
floor is refused. Pole silhouettes (:mod:`plvo_bench.gt.silhouettes`) are labels by default
(``silhouettes = true``): they are real image lines, and without them a detector learns
pole outlines as negatives.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, cast

import cv2
import h5py
import numpy as np
from scipy.io import savemat
from tqdm import tqdm

from ..atomic import atomic_path, write_json, write_text
from ..conventions import Intrinsics
from ..errors import DatasetError, PlvoError
from ..gt.lines2d import gt_min_length_px
from ..paths import NAME_RULE, is_safe_name, relative_path
from ..seeding import rng
from .cache import KEY_FILE, SEQUENCE_DIR
from .formats import read_json, read_png, write_npz, write_png
from .identity import sequence_identity
from .layout import CAMERAS, MANIFEST, is_tmp
from .reader import Sequence, find_sequences
from .sold2_labels import MAX_MERGE_PX, NMS_MODES, FrameLabels, LabelParams, LabelStats, lcnn_label, segments_to_labels
from .sold2_yaml import sold2_dataset_yaml

log = logging.getLogger(__name__)

CONDITION_ORDER = ("clear", "fog", "night", "night_unlit", "glare", "fog_night", "wet")
FORMAT = "plvo-sold2-wireframe"
FORMAT_VERSION = 2
SPLITS = ("train", "valid")  # SOLD2's folder names; "valid" is its test mode
PARAMS_FILE = ".export_params.json"  # written first: guards resuming into a foreign export
LCNN_SUFFIX = "_0"
SOLD2_CACHE_NAMES = ("wireframe_train_cache.pkl", "wireframe_test_cache.pkl")


class ExportError(PlvoError):
    def __init__(self, where: object, what: str):
        self.where, self.what = str(where), what
        super().__init__(f"{where}: {what}")


# ----------------------------------------------------------------------------- config


@dataclass
class ExportConfig:
    """Every export parameter; a TOML file with these keys (top level) is read strictly."""

    size: tuple[int, int] = (512, 512)  # (H, W) training frame, sides multiples of 8
    cameras: tuple[str, ...] = ("left",)
    conditions: tuple[str, ...] | None = None  # None: every rendered condition of each drive
    # None: the GT's length rule at the export size (export_min_length_px); px otherwise
    min_length_px: float | None = None
    silhouettes: bool = True  # label pole silhouettes (plvo_bench.gt.silhouettes)
    merge_px: float = MAX_MERGE_PX
    nms: str = "off"  # "cell": one junction per nms_cell_px cell, then at most max_junctions
    nms_cell_px: int = 8
    max_junctions: int = 300
    val_fraction: float = 0.2  # of the worlds (ignored when val_worlds is given)
    val_worlds: tuple[int | str, ...] = ()  # world seeds or sequence names held out as valid
    seed: int = 0
    name: str = "plvo"

    def labels(self, min_length_px: float) -> LabelParams:
        """Label parameters at the cut :func:`export_min_length_px` gives for a drive."""
        return LabelParams(min_length_px, self.merge_px, self.nms, self.nms_cell_px, self.max_junctions)


def check_size(size: Any, where: str = "size") -> tuple[int, int]:
    """(H, W) of the training frame; SOLD2's backbone needs sides that are multiples of 8."""
    try:
        h, w = (int(s) for s in size)
    except (TypeError, ValueError):
        raise ExportError(where, f"expected (H, W) two integers, got {size!r}") from None
    if h <= 0 or w <= 0 or h % 8 or w % 8 or (h, w) != tuple(size):
        raise ExportError(
            where, f"expected positive integer sides that are multiples of 8 (e.g. 512 512), got {tuple(size)!r}"
        )
    return h, w


def _is_int(v: object) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_num(v: object) -> bool:
    return (_is_int(v) or isinstance(v, float)) and math.isfinite(float(v))  # type: ignore[arg-type]


def _str_list(v: object, where: str, allowed: tuple[str, ...] | None = None) -> tuple[str, ...]:
    if isinstance(v, str) or not isinstance(v, (list, tuple)) or not v or not all(isinstance(x, str) for x in v):
        raise ExportError(where, f"expected a non-empty list of names, got {v!r}")
    bad = [x for x in v if allowed is not None and x not in allowed]
    if bad:
        raise ExportError(where, f"expected names from {allowed}, got {bad[0]!r}")
    return tuple(dict.fromkeys(v))


def validate_config(cfg: ExportConfig, where: str = "config") -> ExportConfig:
    """Every value checked; errors name the key and what was expected."""
    k = lambda key: f"{where}: key '{key}'"  # noqa: E731
    size = check_size(cfg.size, k("size"))
    cams = _str_list(cfg.cameras, k("cameras"), CAMERAS)
    conds = None if cfg.conditions is None else _str_list(cfg.conditions, k("conditions"))
    if cfg.min_length_px is not None and (not _is_num(cfg.min_length_px) or cfg.min_length_px < 0):
        raise ExportError(k("min_length_px"), f"expected a length >= 0 px, got {cfg.min_length_px!r}")
    if not isinstance(cfg.silhouettes, bool):
        raise ExportError(k("silhouettes"), f"expected true or false, got {cfg.silhouettes!r}")
    if not _is_num(cfg.merge_px) or not 0 <= cfg.merge_px <= MAX_MERGE_PX:
        raise ExportError(
            k("merge_px"),
            f"expected a radius in [0, {MAX_MERGE_PX}] px (junctions stay "
            f"within it of their endpoints), got {cfg.merge_px!r}",
        )
    if cfg.nms not in NMS_MODES:
        raise ExportError(k("nms"), f"expected one of {NMS_MODES}, got {cfg.nms!r}")
    for key in ("nms_cell_px", "max_junctions", "seed"):
        v = getattr(cfg, key)
        if not _is_int(v) or v < (0 if key == "seed" else 1):
            raise ExportError(k(key), f"expected an integer >= {0 if key == 'seed' else 1}, got {v!r}")
    if not _is_num(cfg.val_fraction) or not 0 < cfg.val_fraction < 1:
        raise ExportError(k("val_fraction"), f"expected a fraction of the worlds in (0, 1), got {cfg.val_fraction!r}")
    vw = cfg.val_worlds
    if (
        isinstance(vw, str)
        or not isinstance(vw, (list, tuple))
        or not all(_is_int(x) or isinstance(x, str) for x in vw)
    ):
        raise ExportError(k("val_worlds"), f"expected a list of world seeds or sequence names, got {vw!r}")
    if not is_safe_name(cfg.name):
        raise ExportError(k("name"), f"expected {NAME_RULE}, got {cfg.name!r}")
    return ExportConfig(
        size,
        cams,
        conds,
        None if cfg.min_length_px is None else float(cfg.min_length_px),
        cfg.silhouettes,
        float(cfg.merge_px),
        cfg.nms,
        int(cfg.nms_cell_px),
        int(cfg.max_junctions),
        float(cfg.val_fraction),
        tuple(int(x) if _is_int(x) else x for x in vw),
        int(cfg.seed),
        cfg.name,
    )


def config_from_dict(data: dict, where: str = "config") -> ExportConfig:
    """Strict: an unknown key is an error naming it and the known keys."""
    if not isinstance(data, dict):
        raise ExportError(where, f"expected a table of export keys, got {type(data).__name__}")
    known = [f.name for f in fields(ExportConfig)]
    for key in data:
        if key not in known:
            raise ExportError(f"{where}: key '{key}'", f"unknown key (expected one of {', '.join(known)})")
    values: dict[str, Any] = {key: tuple(v) if isinstance(v, list) else v for key, v in data.items()}
    return validate_config(ExportConfig(**values), where)


def load_config(path: str | Path) -> ExportConfig:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise ExportError(path, f"cannot read the export config ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ExportError(path, f"not valid TOML: {e}") from None
    return config_from_dict(data, str(path))


# ----------------------------------------------------------------------------- drives


@dataclass
class Drive:
    """One rendered drive (a sequence name + its seeds) and its condition folders."""

    name: str
    world: int  # scenario seed: a world is its seed (plvo_bench.suites.check_heldout)
    identity: str
    sequences: dict[str, Sequence] = field(repr=False)

    @property
    def conditions(self) -> list[str]:
        return sorted(self.sequences, key=_condition_key)

    @property
    def reference(self) -> Sequence:
        return self.sequences[self.conditions[0]]

    def __len__(self) -> int:
        return len(self.reference)


def _condition_key(name: str) -> tuple[int, str]:
    return (CONDITION_ORDER.index(name) if name in CONDITION_ORDER else len(CONDITION_ORDER), name)


def _drive_name(folder: Path, seq: str) -> str:
    """A suite cache stores every drive as ``<key>/seq/<condition>`` (the key ignores names):
    the entry's key.json label ("suite NAME: <sequence>/<condition>") names the drive."""
    if seq != SEQUENCE_DIR or folder.parent.name != SEQUENCE_DIR:
        return seq
    try:
        label = json.loads((folder.parent.parent / KEY_FILE).read_text())["label"]
        name = label.rsplit(": ", 1)[-1].rsplit("/", 1)[0]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return seq
    return name if is_safe_name(name) else seq


def _drive_of(folder: Path) -> tuple[str, str, int, str]:
    """(identity, sequence name, world seed, condition) of one condition folder's manifest.
    The identity is what makes two condition folders renders of one drive: the world, drive
    and camera settings and their seeds (not the condition, not the render settings)."""
    man_path = folder / MANIFEST
    if not man_path.is_file():
        raise ExportError(
            folder,
            f"no {MANIFEST}: the render is incomplete (finish it, e.g. "
            "'plvo-bench suite render SUITE' or 'plvo-bench render SCENARIO')",
        )
    man = read_json(man_path)
    try:
        seq, cond, seeds, sc = man["sequence"], man["condition"], man["seeds"], man["scenario"]
        world = int(seeds["scenario"])
        identity = json.dumps(
            {
                "seeds": [seeds["scenario"], seeds.get("world"), seeds.get("drive")],
                **{k: sc.get(k) for k in ("world", "drive", "camera")},
            },
            sort_keys=True,
        )
    except (KeyError, TypeError, ValueError, AttributeError):
        raise ExportError(
            man_path, "expected keys 'sequence', 'condition', 'seeds.scenario' and 'scenario' (a table)"
        ) from None
    name = _drive_name(folder, seq)
    if not is_safe_name(name) or "__" in name:
        raise ExportError(man_path, f"key 'sequence': expected {NAME_RULE} without '__', got {name!r}")
    return identity, name, world, cond


def find_drives(roots: list[Path], conditions: tuple[str, ...] | None) -> list[Drive]:
    """Rendered sequences under ``roots`` (sequence folders, scenario outputs, suite caches:
    :func:`plvo_bench.dataset.reader.find_sequences`), grouped into drives by manifest."""
    if not roots:
        raise ExportError("roots", "expected one or more rendered sequence folders or suite caches")
    try:
        folders = find_sequences(roots)
    except DatasetError as e:
        raise ExportError(e.path, e.what) from None
    drives: dict[str, Drive] = {}
    where: dict[tuple[str, str], Path] = {}
    for folder in folders:
        identity, seq, world, cond = _drive_of(folder)
        d = drives.setdefault(identity, Drive(seq, world, identity, {}))
        if cond in d.sequences:
            if where[identity, cond].resolve() != folder.resolve():
                raise ExportError(
                    folder, f"drive '{seq}' condition '{cond}' is also at {where[identity, cond]}: give it once"
                )
            continue
        where[identity, cond] = folder
        d.sequences[cond] = Sequence.open(folder)
    out = _unique_names(list(drives.values()))
    return [_select(d, conditions) for d in sorted(out, key=lambda d: (d.name, d.world))]


def _unique_names(drives: list[Drive]) -> list[Drive]:
    """Distinct drives sharing a name get ``_w<world seed>``, then a hash of their identity:
    image names must not collide, and the same inputs must always give the same names."""
    for suffix in (lambda d: f"_w{d.world}", lambda d: "_" + hashlib.sha1(d.identity.encode()).hexdigest()[:8]):
        names = [d.name for d in drives]
        for d in drives:
            if names.count(d.name) > 1:
                d.name += suffix(d)
    return drives


def _select(d: Drive, conditions: tuple[str, ...] | None) -> Drive:
    if conditions is not None:
        missing = [c for c in conditions if c not in d.sequences]
        if missing:
            raise ExportError(
                d.reference.path.parent / missing[0],
                f"condition '{missing[0]}' of drive '{d.name}' not rendered (available: {', '.join(d.conditions)})",
            )
        d = Drive(d.name, d.world, d.identity, {c: d.sequences[c] for c in conditions})
    ref = d.reference
    for s in d.sequences.values():
        if len(s) != len(ref) or s.intrinsics != ref.intrinsics:
            raise ExportError(
                s.path,
                f"{len(s)} frames {s.intrinsics.width}x{s.intrinsics.height}, "
                f"expected those of '{d.conditions[0]}' ({len(ref)} frames "
                f"{ref.intrinsics.width}x{ref.intrinsics.height}): conditions "
                "must be renders of the same drive",
            )
    return d


def _check_same_gt(d: Drive, i: int, lines_ref) -> None:
    """The labels are shared across conditions only if the GT lines really are the same."""
    for c in d.conditions[1:]:
        other = d.sequences[c].lines(i)
        for cam, a, b in zip(CAMERAS, lines_ref, other):
            if a.segments.shape != b.segments.shape or not np.array_equal(a.segments, b.segments):
                raise ExportError(
                    d.sequences[c].layout.lines(i),
                    f"{cam} GT lines differ from condition '{d.conditions[0]}': "
                    "not the same drive, labels cannot be shared",
                )


# ----------------------------------------------------------------------------- split


def split_worlds(drives: list[Drive], cfg: ExportConfig) -> dict[int, str]:
    """World seed -> "train" | "valid". SOLD2 builds its test set from wireframe/valid and
    fails on an empty folder (``log10(0)``), so both sides must get a world."""
    worlds = sorted({d.world for d in drives})
    if cfg.val_worlds:
        by_name = {d.name: d.world for d in drives}
        val = set()
        for w in cfg.val_worlds:
            if isinstance(w, str) and w not in by_name or _is_int(w) and w not in worlds:
                raise ExportError(
                    "val_worlds", f"unknown world {w!r} (exported worlds: {worlds}, sequences: {sorted(by_name)})"
                )
            val.add(by_name[w] if isinstance(w, str) else int(w))
    else:
        n_val = min(len(worlds) - 1, max(1, round(cfg.val_fraction * len(worlds))))
        order = rng(cfg.seed, "sold2-world-split").permutation(len(worlds))
        val = {worlds[k] for k in order[:n_val]}
    if len(worlds) < 2 or not val or val == set(worlds):
        raise ExportError(
            "split",
            f"{len(worlds)} world(s) {worlds}, {len(val)} held out: SOLD2 needs "
            "images in both wireframe/train and wireframe/valid, split by world; "
            "export drives of two or more worlds (e.g. a suite's cache)",
        )
    return {w: "valid" if w in val else "train" for w in worlds}


# ----------------------------------------------------------------------------- labels


def scale_segments(segments: np.ndarray, src: Intrinsics, dst: Intrinsics) -> np.ndarray:
    """(S, 4) x1 y1 x2 y2 in ``src`` pixels -> ``dst`` pixels (same field of view)."""
    s = np.asarray(segments, np.float64).reshape(-1, 2, 2)
    u = (s[..., 0] - src.cx) / src.fx * dst.fx + dst.cx
    v = (s[..., 1] - src.cy) / src.fy * dst.fy + dst.cy
    return np.stack([u, v], -1).reshape(-1, 4)


@dataclass
class LabelSet:
    """The labels of one (drive, camera, frame): shared by its images under every condition."""

    drive: Drive
    camera: str
    frame: int
    labels: FrameLabels
    split: str

    def stems(self) -> list[str]:
        return [image_stem(self.drive.name, c, self.camera, self.frame) for c in self.drive.conditions]


def image_stem(sequence: str, condition: str, camera: str, frame: int) -> str:
    return f"{sequence}__{condition}__{camera}_{int(frame):06d}{LCNN_SUFFIX}"


def export_min_length_px(cfg: ExportConfig, src: Intrinsics, where: object = "min_length_px") -> float:
    """The export's length cut (px in the training frame) for GT rendered at ``src``'s size.

    The GT's rule at the export size, raised to the render's cut times the larger axis
    scale when the resize changes the aspect ratio (module doc); an explicit
    ``cfg.min_length_px`` must be at least that floor (shorter pieces were never labelled)."""
    h, w = cfg.size
    floor = gt_min_length_px(src.width, src.height) * max(w / src.width, h / src.height)
    if cfg.min_length_px is None:
        return max(gt_min_length_px(w, h), floor)
    if cfg.min_length_px < floor * (1.0 - 1e-9):
        raise ExportError(
            where,
            f"expected min_length_px >= {floor:.3f} px: the GT rendered at {src.width}x{src.height} keeps "
            f"pieces from {gt_min_length_px(src.width, src.height):.3f} px, up to {floor:.3f} px at "
            f"{w}x{h}; shorter labels would be incomplete (leave the key out for the GT's rule), "
            f"got {cfg.min_length_px!r}",
        )
    return float(cfg.min_length_px)


def drive_min_lengths(drives: list[Drive], cfg: ExportConfig) -> dict[str, float]:
    """:func:`export_min_length_px` of every drive (by name), as the manifest records it."""
    return {d.name: export_min_length_px(cfg, d.reference.intrinsics, f"{d.name}: min_length_px") for d in drives}


def compute_labels(drives: list[Drive], cfg: ExportConfig, split: dict[int, str], progress: bool) -> list[LabelSet]:
    total = sum(len(d) for d in drives) * len(cfg.cameras)
    cuts = drive_min_lengths(drives, cfg)
    out = []
    with tqdm(total=total, desc="export-sold2 labels", unit="frame", disable=not progress) as bar:
        for d in drives:
            K = d.reference.intrinsics
            dst = K.scaled(cfg.size[1], cfg.size[0])
            params = cfg.labels(cuts[d.name])
            for i in range(len(d)):
                lines = d.reference.lines(i)  # both cameras come in one file
                _check_same_gt(d, i, lines)
                for cam in cfg.cameras:
                    gt = lines[CAMERAS.index(cam)]
                    gt = gt if cfg.silhouettes else gt.fixed_lines()
                    seg = scale_segments(gt.segments, K, dst)
                    out.append(LabelSet(d, cam, i, segments_to_labels(seg, cfg.size, params), split[d.world]))
                    bar.update(1)
    return out


# ----------------------------------------------------------------------------- writing


def sold2_key(index: int, n: int) -> str:
    """SOLD2's h5 key of the ``index``-th of ``n`` sorted images (Wireframe.get_padded_filename)."""
    num_pad = int(math.ceil(math.log10(n)) + 1)
    return f"{index:0{num_pad}d}"


def _resize(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    if img.shape[:2] == (h, w):
        return img
    # INTER_AREA averages when shrinking (no aliasing); it degrades to nearest when growing.
    down = h <= img.shape[0] and w <= img.shape[1]
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA if down else cv2.INTER_LINEAR)


def _clean_split_dir(folder: Path, expected: set[str]) -> None:
    """SOLD2 lists every ``*.png`` of the folder: a killed run's temporaries (named
    ``.<name>.<random>.tmp.png``) or images of an earlier export would shift the keys."""
    if not folder.is_dir():
        return
    for p in folder.iterdir():
        base = p.name[: -len("_label.npz")] if p.name.endswith("_label.npz") else p.stem
        if (
            is_tmp(p)
            or (p.suffix == ".png" and p.stem not in expected)
            or (p.name.endswith("_label.npz") and base not in expected)
        ):
            p.unlink()
        elif p.name.endswith("_line.mat") and p.name[: -len("_line.mat")] + LCNN_SUFFIX not in expected:
            p.unlink()


def _write_image_files(folder: Path, stem: str, img: np.ndarray, npz: dict, lab: FrameLabels, valid: bool) -> None:
    """Labels first, the PNG last: a PNG on disk means its image is complete (resume)."""
    write_npz(folder / f"{stem}_label.npz", **npz)
    if valid:
        # SOLD2 only checks that it exists (test mode); we store the lines as x1 y1 x2 y2.
        seg = lab.segments_rc()[..., ::-1].reshape(-1, 4).astype(np.float64)
        with atomic_path(folder / f"{stem[: -len(LCNN_SUFFIX)]}_line.mat") as tmp:
            savemat(tmp, {"lines": seg})
    rgb = np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img
    write_png(folder / f"{stem}.png", rgb)


def _done(folder: Path, stem: str, valid: bool) -> bool:
    need = [f"{stem}.png", f"{stem}_label.npz"] + ([f"{stem[: -len(LCNN_SUFFIX)]}_line.mat"] if valid else [])
    return all((folder / n).is_file() for n in need)


def write_images(out: Path, sets: list[LabelSet], size: tuple[int, int], overwrite: bool, progress: bool) -> int:
    """Every image of every label set with its ``_label.npz`` (+ ``_line.mat`` in valid);
    finished images are kept (resume). Returns the number written now."""
    written = 0
    total = sum(len(s.drive.conditions) for s in sets)
    with tqdm(total=total, desc="export-sold2 images", unit="img", disable=not progress) as bar:
        for s in sets:
            folder, valid = out / "wireframe" / s.split, s.split == "valid"
            todo = [
                (c, st) for c, st in zip(s.drive.conditions, s.stems()) if overwrite or not _done(folder, st, valid)
            ]
            npz = lcnn_label(s.labels, size) if todo else {}
            for c, stem in todo:
                img = _resize(s.drive.sequences[c].image(s.camera, s.frame), size)
                _write_image_files(folder, stem, img, npz, s.labels, valid)
                written += 1
            bar.update(len(s.drive.conditions))
    return written


def write_h5(path: Path, sets: list[LabelSet], keys: dict[str, str]) -> None:
    """One group per image key; the images of one label set are hard links to one group."""
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["coordinates"] = "junctions (row, col) in the training frame, integer = pixel centre"
            for s in sets:
                ks = [keys[st] for st in s.stems()]
                g = f.create_group(ks[0])
                g.create_dataset("junctions", data=s.labels.junctions.astype(np.float32))
                # line_map is mostly zeros: gzip keeps a 500-junction map at a few kB.
                g.create_dataset("line_map", data=s.labels.line_map, compression="gzip", compression_opts=4)
                for k in ks[1:]:
                    f[k] = g


def draw_labels(rgb: np.ndarray, lab: FrameLabels) -> np.ndarray:
    img = np.ascontiguousarray(rgb[..., ::-1])
    for (r1, c1), (r2, c2) in lab.segments_rc():
        cv2.line(
            img,
            (int(round(c1 * 16)), int(round(r1 * 16))),
            (int(round(c2 * 16)), int(round(r2 * 16))),
            (0, 255, 0),
            1,
            cv2.LINE_AA,
            shift=4,
        )
    for r, c in lab.junctions:
        cv2.circle(img, (int(round(c * 16)), int(round(r * 16))), 3 * 16, (0, 0, 255), 1, cv2.LINE_AA, shift=4)
    return img


def write_preview(out: Path, sets: list[LabelSet], size: tuple[int, int], n: int, tile_max: int = 384) -> Path:
    """Grid of exported images with their junctions (red) and lines (green)."""
    tiles = []
    for s in sets[:n]:
        stem = s.stems()[0]
        rgb = read_png(out / "wireframe" / s.split / f"{stem}.png", dtype=np.uint8, shape=(*size, 3))
        t = draw_labels(rgb, s.labels)
        text = f"{s.split}/{stem} J={len(s.labels.junctions)} L={s.labels.num_lines}"
        for col, th in (((0, 0, 0), 3), ((255, 255, 255), 1)):
            cv2.putText(t, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4, col, th, cv2.LINE_AA)
        tiles.append(t)
    sc = min(1.0, tile_max / max(size))
    if sc < 1:
        tiles = [cv2.resize(t, (round(size[1] * sc), round(size[0] * sc)), interpolation=cv2.INTER_AREA) for t in tiles]
    cols = min(2, len(tiles))
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.vstack([np.hstack(tiles[r : r + cols]) for r in range(0, len(tiles), cols)])
    path = out / "preview.png"
    write_png(path, grid[..., ::-1])  # write_png takes RGB
    return path


# ----------------------------------------------------------------------------- driver


def _guard_params(out: Path, params: dict, overwrite: bool) -> None:
    pfile = out / PARAMS_FILE
    if pfile.is_file() and not overwrite:
        if json.loads(pfile.read_text()) != json.loads(json.dumps(params)):
            raise ExportError(
                out, "holds an export with other parameters (see export.json); use another --out folder or --overwrite"
            )
    write_json(pfile, params)


def _split_sets(sets: list[LabelSet]) -> tuple[dict[str, list[LabelSet]], dict[str, LabelStats], LabelStats]:
    """Label sets with at least one line, per split; every label set's counts go in."""
    by_split: dict[str, list[LabelSet]] = {k: [] for k in SPLITS}
    stats = {k: LabelStats() for k in SPLITS}
    total = LabelStats()
    for s in sets:
        stats[s.split].add(s.labels.stats)
        total.add(s.labels.stats)
        if s.labels.num_lines:  # SOLD2's line sampling and heat maps need at least one line
            by_split[s.split].append(s)
    for k in SPLITS:
        stats[k].check()
    total.check()
    return by_split, stats, total


def _keys(sets: list[LabelSet]) -> dict[str, str]:
    """stem -> SOLD2 key: the padded index in the sorted list of the split's PNG paths."""
    names = sorted(f"{st}.png" for s in sets for st in s.stems())
    return {n[:-4]: sold2_key(i, len(names)) for i, n in enumerate(names)}


def _verify_listing(folder: Path, keys: dict[str, str]) -> None:
    got = sorted(p.name for p in folder.iterdir() if p.suffix == ".png")
    if got != sorted(f"{k}.png" for k in keys):
        raise ExportError(
            folder,
            f"holds {len(got)} PNGs, expected exactly the {len(keys)} exported: "
            "SOLD2 keys the labels by the sorted PNG list",
        )


def export_sold2(
    roots: list[Path],
    out: Path,
    cfg: ExportConfig | None = None,
    *,
    overwrite: bool = False,
    preview: int = 4,
    progress: bool = True,
) -> Path:
    """Write a SOLD2 Wireframe-layout dataset root of the drives under ``roots`` into ``out``.

    Rerunning with the same parameters keeps finished images (resume) and rewrites the
    labels, h5 files and manifest, giving the same result; other parameters into the same
    folder need ``overwrite=True``.
    """
    cfg = validate_config(cfg or ExportConfig())
    out = Path(out)
    drives = find_drives([Path(r) for r in roots], cfg.conditions)
    split = split_worlds(drives, cfg)
    params = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": asdict(cfg),
        # what each source is, not where it lies: a moved cache resumes its export
        "sources": [
            {
                "sequence": d.name,
                "world": d.world,
                "conditions": d.conditions,
                "identities": [sequence_identity(d.sequences[c].path) for c in d.conditions],
            }
            for d in drives
        ],
    }
    _guard_params(out, params, overwrite)
    cuts = drive_min_lengths(drives, cfg)  # a refused min_length_px fails before any work
    sets = compute_labels(drives, cfg, split, progress)
    by_split, stats, total = _split_sets(sets)
    keys = {k: _keys(v) for k, v in by_split.items()}
    for k in SPLITS:
        if not keys[k]:
            raise ExportError(
                out / "wireframe" / k,
                f"no image with a line of >= {min(cuts.values()):.3f} px: SOLD2 needs both splits",
            )
        _clean_split_dir(out / "wireframe" / k, set(keys[k]))
    written = write_images(out, [s for k in SPLITS for s in by_split[k]], cfg.size, overwrite, progress)
    for k in SPLITS:
        _verify_listing(out / "wireframe" / k, keys[k])
        write_h5(out / "export_datasets" / f"{cfg.name}_{k}.h5", by_split[k], keys[k])
    for name in SOLD2_CACHE_NAMES:  # SOLD2's filename cache would map old keys to old images
        (out / "wireframe" / name).unlink(missing_ok=True)
    yaml_path = out / f"sold2_wireframe_{cfg.name}.yaml"
    write_text(yaml_path, sold2_dataset_yaml(cfg.name, cfg.size, cfg.seed))
    manifest = _manifest(params, cfg, drives, split, sets, by_split, keys, stats, total, yaml_path)
    manifest["min_length_px_by_sequence"] = cuts  # the cut each drive's labels were made with
    manifest["sources"] = [  # and where they were, relative to the export folder
        {**src, "paths": [relative_path(d.sequences[c].path, out) for c in d.conditions]}
        for src, d in zip(cast(list, params["sources"]), drives)
    ]
    if preview:
        manifest["preview"] = write_preview(
            out, by_split["train"][:1] + by_split["valid"][:1] + by_split["train"][1:], cfg.size, preview
        ).name
    write_json(
        out / "splits.json",
        {k: {"worlds": sorted(w for w, s in split.items() if s == k), "keys": v} for k, v in keys.items()},
    )
    write_json(out / "export.json", manifest)
    write_text(out / "README.md", _readme(manifest))
    log.info("export-sold2: %s images (%d written now) -> %s", manifest["counts"]["images"], written, out)
    return out


def _manifest(
    params: dict,
    cfg: ExportConfig,
    drives: list[Drive],
    split: dict[int, str],
    sets: list[LabelSet],
    by_split: dict[str, list[LabelSet]],
    keys: dict[str, dict[str, str]],
    stats: dict[str, LabelStats],
    total: LabelStats,
    yaml_path: Path,
) -> dict:
    counts = {
        "images": {k: len(v) for k, v in keys.items()},
        "label_sets": {k: len(v) for k, v in by_split.items()},
        # a label set whose every segment was dropped or merged has no image: SOLD2's
        # line sampling and heat maps need a line
        "label_sets_without_lines": {
            k: sum(1 for s in sets if s.split == k and not s.labels.num_lines) for k in SPLITS
        },
        "segments": total.as_dict(),
        "segments_by_split": {k: v.as_dict() for k, v in stats.items()},
    }
    return {
        **params,
        "layout": "SOLD2 Wireframe dataset root (DATASET_ROOT)",
        "h5": {k: f"export_datasets/{cfg.name}_{k}.h5" for k in SPLITS},
        "sold2_config": yaml_path.name,
        "worlds": {k: sorted(w for w, s in split.items() if s == k) for k in SPLITS},
        "counts": counts,
        "label_source": "exact GT 2D lines (plvo_bench.gt.lines2d), shared by all conditions of a frame",
        "invariant": "segments.dropped_total + segments.merged + segments.kept == segments.gt_segments",
        "source_manifests": {d.name: {"world": d.world, "seeds": d.reference.manifest.get("seeds")} for d in drives},
    }


def _readme(m: dict) -> str:
    h, w = m["config"]["size"]
    c, name = m["counts"], m["config"]["name"]
    return f"""# SOLD2 fine-tuning data exported by plvo-bench

This folder is a SOLD2 `DATASET_ROOT` in the layout of SOLD2's Wireframe dataset class
(exact GT line labels, not detector pseudo-GT; every condition of a frame shares its labels).

- `wireframe/train/*_0.png`, `wireframe/valid/*_0.png`: 3-channel uint8 {h}x{w} (R = G = B),
  each with `<image>_label.npz` (L-CNN format) and, in valid, `<prefix>_line.mat`.
- `export_datasets/{name}_train.h5`, `export_datasets/{name}_valid.h5`: key = zero-padded
  index of the split's sorted PNG list; `junctions` (N, 2) float32 (row, col), `line_map`
  (N, N) int32.
- Images: {c["images"]}; worlds train {m["worlds"]["train"]}, valid {m["worlds"]["valid"]}.

Train with SOLD2's unmodified code (numpy < 1.24: SOLD2 uses `np.int`):

    DATASET_ROOT=$PWD python -m sold2.experiment --mode train \\
        --dataset_config {m["sold2_config"]} --model_config sold2/config/train_detector.yaml \\
        --exp_name plvo_finetune

Run it from the SOLD2 checkout with the yaml copied there (or given by absolute path);
add `--pretrained --pretrained_path DIR --checkpoint_name FILE` to start from SOLD2's weights.
On first use SOLD2 pickles its file list (paths under DATASET_ROOT) to
`wireframe/wireframe_{{train,test}}_cache.pkl` and trusts it afterwards: delete those two
files after moving or copying this folder (a re-export deletes them).
"""
