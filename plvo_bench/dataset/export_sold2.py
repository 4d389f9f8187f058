"""Export rendered drives as a SOLD2 fine-tuning dataset with *exact* line labels.

The paper (Sec. III) fine-tunes SOLD2 on weather/lighting variants of CARLA drives and
uses SOLD2's own clear-day detections as pseudo ground truth for the adverse variants.
We render the same drive under every condition *and* know the exact 2D lines, so the
label of a frame is its GT line set (:mod:`plvo_bench.gt.lines2d`), shared by the
image of that frame under every condition.

Output layout (``out/``)::

    images/<key>.png                 gray uint8, resized to the training frame (H, W)
    export_datasets/<name>.h5        one group per key: junctions (N, 2) float32 (row, col),
                                     line_map (N, N) int32; the groups of one frame's
                                     conditions are HDF5 hard links to one group
    splits.json, train.txt, val.txt  image keys per split (all conditions of a frame in
                                     the same split, so no frame leaks across splits)
    export.json                      manifest: sources, conditions, resize, counts, seed,
                                     the SOLD2 config keys to set
    README.md, preview.png

``key = <sequence>__<condition>__<camera>_<frame:06d>``.

Label construction, in the resized frame (SOLD2 reads the coordinates as they are):

1. Segment endpoints are mapped with the pixel-centre-aware scaling of
   :meth:`plvo_bench.conventions.Intrinsics.scaled` (``u' = (u + 0.5) W'/W - 0.5``),
   the same mapping ``cv2.resize`` applies to the image.
2. Endpoints are clipped to the pixel-centre extent ``[0, W'-1] x [0, H'-1]``: GT
   segments cut by the image border end at -0.5 / W-0.5, and SOLD2 rounds junctions to
   pixel indices when it draws its heatmaps. This moves a border endpoint by <= 0.5 px.
3. Segments shorter than ``min_length_px`` (resized frame) are dropped.
4. Endpoints closer than ``merge_px`` (default 1.5 px) are merged into one junction
   (single linkage: connected components of the "closer than merge_px" graph; the
   junction is the mean of its endpoints), so lines meeting at a corner share a
   junction. Exact GT corners coincide to float precision; the tolerance absorbs the
   clipping of step 2 and the <= step_px/2 error of occlusion-cut ends. A segment whose
   two ends merge is dropped.
5. ``line_map[a, b] = line_map[b, a] = 1`` for every kept segment (a, b); the diagonal is 0.

Known simplification: a T-junction (one line ending on another line's interior) does not
split the through line; SOLD2's line_map has no notion of it either.
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..atomic import atomic_path, write_json, write_text
from ..conventions import Intrinsics
from ..errors import PlvoError
from ..seeding import rng
from .formats import read_png, write_png
from .layout import CAMERAS, MANIFEST
from .reader import Sequence

log = logging.getLogger(__name__)

CONDITION_ORDER = ("clear", "fog", "night", "glare")
FORMAT = "plvo-sold2-export"
FORMAT_VERSION = 1
DEFAULT_SPLIT = {"train": 0.9, "val": 0.1}
PARAMS_FILE = ".export_params.json"  # written first: guards resuming into a foreign export


class ExportError(PlvoError):
    def __init__(self, where: object, what: str):
        self.where, self.what = str(where), what
        super().__init__(f"{where}: {what}")


@dataclass
class FrameLabels:
    """SOLD2 labels of one image, in the resized frame."""

    junctions: np.ndarray  # (N, 2) float32 (row, col)
    line_map: np.ndarray  # (N, N) int32 symmetric 0/1, zero diagonal
    dropped_short: int = 0
    merged: int = 0  # endpoints absorbed into another endpoint's junction

    @property
    def num_lines(self) -> int:
        return int(self.line_map.sum() // 2)

    def segments_rc(self) -> np.ndarray:
        """(L, 2, 2) junction pairs (row, col) of the lines, i < j."""
        i, j = np.nonzero(np.triu(self.line_map, 1))
        return np.stack([self.junctions[i], self.junctions[j]], axis=1)


# ----------------------------------------------------------------------------- labels

def check_size(size) -> tuple[int, int]:
    """(H, W) of the training frame; SOLD2's backbone needs sides that are multiples of 8."""
    try:
        h, w = (int(s) for s in size)
    except (TypeError, ValueError):
        raise ExportError("size", f"expected (H, W) two integers, got {size!r}") from None
    if h <= 0 or w <= 0 or h % 8 or w % 8 or (h, w) != tuple(size):
        raise ExportError("size", f"expected positive integer sides that are multiples of 8 "
                                  f"(e.g. 512 512), got {tuple(size)!r}")
    return h, w


def scale_segments(segments: np.ndarray, src: Intrinsics, dst: Intrinsics) -> np.ndarray:
    """(S, 4) x1 y1 x2 y2 in ``src`` pixels -> ``dst`` pixels (same field of view)."""
    s = np.asarray(segments, np.float64).reshape(-1, 2, 2)
    u = (s[..., 0] - src.cx) / src.fx * dst.fx + dst.cx
    v = (s[..., 1] - src.cy) / src.fy * dst.fy + dst.cy
    return np.stack([u, v], -1).reshape(-1, 4)


def segments_to_labels(segments_xy: np.ndarray, size: tuple[int, int], *,
                       min_length_px: float, merge_px: float) -> FrameLabels:
    """Segments (S, 4) x1 y1 x2 y2 already in the (H, W) training frame -> SOLD2 labels."""
    h, w = size
    s = np.asarray(segments_xy, np.float64).reshape(-1, 2, 2).copy()
    s[..., 0] = np.clip(s[..., 0], 0.0, w - 1.0)
    s[..., 1] = np.clip(s[..., 1], 0.0, h - 1.0)
    keep = np.linalg.norm(s[:, 0] - s[:, 1], axis=1) >= min_length_px
    dropped = int((~keep).sum())
    s = s[keep]
    if len(s) == 0:
        return FrameLabels(np.zeros((0, 2), np.float32), np.zeros((0, 0), np.int32), dropped, 0)
    pts = s.reshape(-1, 2)  # endpoint 2k, 2k+1 of segment k
    pairs = cKDTree(pts).query_pairs(merge_px, output_type="ndarray")
    n = len(pts)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    ncomp, comp = connected_components(graph, directed=False)
    counts = np.bincount(comp, minlength=ncomp)
    junc_xy = np.zeros((ncomp, 2))
    np.add.at(junc_xy, comp, pts)
    junc_xy /= counts[:, None]
    a, b = comp[0::2], comp[1::2]
    ok = a != b
    # Junctions of collapsed segments only: drop them so every junction has a line.
    used = np.unique(np.concatenate([a[ok], b[ok]]))
    remap = np.full(ncomp, -1)
    remap[used] = np.arange(len(used))
    line_map = np.zeros((len(used), len(used)), np.int32)
    line_map[remap[a[ok]], remap[b[ok]]] = 1
    line_map[remap[b[ok]], remap[a[ok]]] = 1
    junctions = junc_xy[used][:, ::-1].astype(np.float32)  # (x, y) -> (row, col)
    return FrameLabels(junctions, line_map, dropped + int((~ok).sum()), n - ncomp)


# ----------------------------------------------------------------------------- sources

@dataclass
class Source:
    """One sequence root (``<render out>/<sequence>``) and the conditions to export."""

    root: Path
    name: str
    conditions: list[str]
    sequences: dict[str, Sequence] = field(repr=False)

    @property
    def reference(self) -> Sequence:
        """Condition whose GT lines are the labels (all conditions must agree)."""
        return self.sequences[self.conditions[0]]

    def __len__(self) -> int:
        return len(self.reference)


def _condition_key(name: str):
    return (CONDITION_ORDER.index(name) if name in CONDITION_ORDER else len(CONDITION_ORDER), name)


def open_source(root, conditions=None) -> Source:
    root = Path(root)
    if not root.is_dir():
        raise ExportError(root, "not a directory (expected a rendered sequence folder, e.g. out/tiny)")
    if (root / "calib.json").is_file() or (root / MANIFEST).is_file():
        raise ExportError(root, f"is a condition folder; pass the sequence folder {root.parent}")
    found = sorted((d.name for d in root.iterdir() if d.is_dir() and (d / "calib.json").is_file()),
                   key=_condition_key)
    if not found:
        raise ExportError(root, "no condition folders with calib.json inside "
                                "(expected <root>/<condition>/calib.json; render the scenario first)")
    if conditions is None:
        conds = found
    else:
        conds = list(dict.fromkeys(conditions))
        if not conds:
            raise ExportError(root, "no conditions selected (expected one or more of "
                                    f"{', '.join(found)})")
        missing = [c for c in conds if c not in found]
        if missing:
            raise ExportError(root / missing[0], f"condition '{missing[0]}' not rendered here "
                                                 f"(available: {', '.join(found)})")
    seqs = {c: Sequence.open(root / c) for c in conds}
    ref = seqs[conds[0]]
    for c, s in seqs.items():
        if len(s) != len(ref) or s.intrinsics != ref.intrinsics:
            raise ExportError(root / c, f"{len(s)} frames {s.intrinsics.width}x{s.intrinsics.height}"
                                        f", expected those of '{conds[0]}' ({len(ref)} frames "
                                        f"{ref.intrinsics.width}x{ref.intrinsics.height}): "
                                        "conditions must be renders of the same drive")
    return Source(root, root.name, conds, seqs)


def _check_same_gt(src: Source, i: int, lines_ref) -> None:
    """The labels are shared across conditions only if the GT lines really are the same."""
    for c in src.conditions[1:]:
        other = src.sequences[c].lines(i)
        for cam, a, b in zip(CAMERAS, lines_ref, other):
            if a.segments.shape != b.segments.shape or not np.array_equal(a.segments, b.segments):
                raise ExportError(src.sequences[c].layout.lines(i),
                                  f"{cam} GT lines differ from condition '{src.conditions[0]}': "
                                  "not the same drive, labels cannot be shared")


# ----------------------------------------------------------------------------- split

def image_key(sequence: str, condition: str, camera: str, frame: int) -> str:
    return f"{sequence}__{condition}__{camera}_{int(frame):06d}"


def _fraction_counts(n: int, fractions: dict[str, float]) -> dict[str, int]:
    names = list(fractions)
    f = np.array([fractions[k] for k in names], np.float64)
    f = f / f.sum()
    raw = f * n
    cnt = np.floor(raw).astype(int)
    for k in np.argsort(-(raw - cnt), kind="stable")[: n - cnt.sum()]:
        cnt[k] += 1
    # A requested split is never empty when there are enough frames for all of them.
    for k in range(len(names)):
        if f[k] > 0 and cnt[k] == 0 and n >= int((f > 0).sum()):
            cnt[k] += 1
            cnt[int(np.argmax(cnt))] -= 1
    return dict(zip(names, cnt.tolist()))


def assign_splits(groups: list[tuple[str, str, int]], split, seed: int) -> dict[tuple, str]:
    """Frame groups (sequence, camera, frame) -> split name.

    ``split`` maps split names either to fractions (random by frame group, from ``seed``)
    or to lists of sequence names (by sequence; every sequence exactly once).
    """
    split = DEFAULT_SPLIT if split is None else split
    if not isinstance(split, dict) or not split:
        raise ExportError("split", f"expected {{name: fraction}} or {{name: [sequence, ...]}}, got {split!r}")
    values = list(split.values())
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        if any(v < 0 for v in values) or sum(values) <= 0:
            raise ExportError("split", f"fractions must be >= 0 with a positive sum, got {split!r}")
        order = rng(seed, "sold2-split").permutation(len(groups))
        out, start = {}, 0
        for name, c in _fraction_counts(len(groups), split).items():
            for k in order[start:start + c]:
                out[groups[k]] = name
            start += c
        return out
    if all(isinstance(v, (list, tuple)) and all(isinstance(s, str) for s in v) for v in values):
        owner: dict[str, str] = {}
        for name, seqs in split.items():
            for s in seqs:
                if s in owner:
                    raise ExportError(f"split.{name}", f"sequence '{s}' is also in split '{owner[s]}'")
                owner[s] = name
        present = sorted({g[0] for g in groups})
        for s in present:
            if s not in owner:
                raise ExportError("split", f"sequence '{s}' is in no split (splits: {', '.join(split)})")
        for s in owner:
            if s not in present:
                raise ExportError("split", f"unknown sequence '{s}' (exported: {', '.join(present)})")
        return {g: owner[g[0]] for g in groups}
    raise ExportError("split", f"expected all fractions or all lists of sequence names, got {split!r}")


# ----------------------------------------------------------------------------- writing

def _resize(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    if img.shape == (h, w):
        return img
    # INTER_AREA averages when shrinking (no aliasing); it degrades to nearest when growing.
    down = h <= img.shape[0] and w <= img.shape[1]
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA if down else cv2.INTER_LINEAR)


def _write_h5(path: Path, entries: list[tuple[list[str], FrameLabels]]) -> None:
    import h5py

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["coordinates"] = "junctions (row, col) in the resized frame, integer = pixel centre"
            for keys, lab in entries:
                g = f.create_group(keys[0])
                g.create_dataset("junctions", data=lab.junctions.astype(np.float32))
                g.create_dataset("line_map", data=lab.line_map.astype(np.int32))
                for k in keys[1:]:
                    f[k] = g  # hard link: one frame's conditions share one label group


def draw_labels(gray: np.ndarray, lab: FrameLabels) -> np.ndarray:
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    for (r1, c1), (r2, c2) in lab.segments_rc():
        cv2.line(img, (int(round(c1 * 16)), int(round(r1 * 16))), (int(round(c2 * 16)), int(round(r2 * 16))),
                 (0, 255, 0), 1, cv2.LINE_AA, shift=4)
    for r, c in lab.junctions:
        cv2.circle(img, (int(round(c * 16)), int(round(r * 16))), 3 * 16, (0, 0, 255), 1, cv2.LINE_AA, shift=4)
    return img


def _label_text(img: np.ndarray, text: str) -> np.ndarray:
    for col, th in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.putText(img, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, col, th, cv2.LINE_AA)
    return img


def write_preview(out: Path, samples: list[tuple[str, FrameLabels]], size: tuple[int, int],
                  path: Path | None = None, tile_max: int = 384) -> Path:
    """Grid of exported images with their junctions (red) and lines (green)."""
    tiles = []
    for key, lab in samples:
        gray = read_png(out / "images" / f"{key}.png", dtype=np.uint8, shape=size)
        tiles.append(_label_text(draw_labels(gray, lab), f"{key}  J={len(lab.junctions)} L={lab.num_lines}"))
    s = min(1.0, tile_max / max(size))
    tiles = [cv2.resize(t, (round(size[1] * s), round(size[0] * s)), interpolation=cv2.INTER_AREA)
             if s < 1 else t for t in tiles]
    cols = min(2, len(tiles))
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.vstack([np.hstack(tiles[r:r + cols]) for r in range(0, len(tiles), cols)])
    path = path or out / "preview.png"
    write_png(path, grid[..., ::-1])  # write_png takes RGB
    return path


def _readme(name: str, size: tuple[int, int], manifest: dict) -> str:
    h, w = size
    c = manifest["counts"]
    return f"""# {name}: SOLD2 fine-tuning data exported by plvo-bench

Exact line ground truth of rendered drives (not detector pseudo-GT); every condition of a
frame shares that frame's labels.

- `images/<key>.png`: gray uint8 {h}x{w} (H x W); key = `<sequence>__<condition>__<camera>_<frame>`.
- `export_datasets/{name}.h5`: group per key with `junctions` (N, 2) float32 **(row, col)**
  in the {h}x{w} frame (integer = pixel centre) and `line_map` (N, N) int32 symmetric 0/1.
  The groups of one frame's conditions are HDF5 hard links to one group.
- `splits.json`, `train.txt`, `val.txt`: keys per split (all conditions of a frame together).
- `export.json`: sources, parameters, counts ({c['images']} images, {c['label_sets']} label sets,
  {c['lines']} lines, {c['junctions']} junctions over the label sets).

SOLD2 config (dataset section): `gt_source_train: {name}.h5`, `gt_source_test: {name}.h5`
(SOLD2 joins them with its `export_dataroot`: point it at `export_datasets/` or link the file
there), `preprocessing.resize: [{h}, {w}]` (the images already have that size, so the
loader rescales nothing), `gray_scale: true`. SOLD2 has no generic image-folder dataset: the
dataset class lists `images/<key>.png` of the split and reads `f[key]` from the h5 file.
"""


def export_sold2(sequence_roots: list[Path], out: Path, *, conditions=None, size=(512, 512),
                 cameras=("left",), min_length_px: float = 8.0, merge_px: float = 1.5,
                 split=None, seed: int = 0, name: str = "plvo_sold2", overwrite: bool = False,
                 preview: int = 4, progress: bool = True) -> Path:
    """Write a SOLD2-compatible dataset of ``sequence_roots`` into ``out``; returns ``out``.

    ``size`` is (H, W) of the training frame, ``min_length_px`` and ``merge_px`` are in that
    frame. ``split``: ``{name: fraction}`` (by frame, seeded by ``seed``; default
    train 0.9 / val 0.1) or ``{name: [sequence names]}``. Rerunning with the same parameters
    keeps finished images (resume) and rewrites the labels and manifest, giving the same
    result; other parameters into the same folder need ``overwrite=True``.
    """
    from tqdm import tqdm

    size = check_size(size)
    out = Path(out)
    roots = [Path(r) for r in sequence_roots]
    if not roots:
        raise ExportError("sequence_roots", "expected one or more rendered sequence folders")
    cams = list(dict.fromkeys(cameras))
    bad = [c for c in cams if c not in CAMERAS]
    if not cams or bad:
        raise ExportError("cameras", f"expected a non-empty subset of {CAMERAS}, got {tuple(cameras)!r}")
    if not (min_length_px >= 0 and merge_px >= 0):
        raise ExportError("min_length_px/merge_px", "expected non-negative pixel distances")
    if not name or "/" in name or name.startswith("."):
        raise ExportError("name", f"expected a plain file stem, got {name!r}")
    sources = [open_source(r, conditions) for r in roots]
    names = [s.name for s in sources]
    for s in sources:
        if names.count(s.name) > 1:
            raise ExportError(s.root, f"sequence name '{s.name}' given twice: keys would collide")

    params = {"format": FORMAT, "format_version": FORMAT_VERSION, "name": name, "size_hw": list(size),
              "cameras": cams, "min_length_px": float(min_length_px), "merge_px": float(merge_px),
              "split": split if split is not None else DEFAULT_SPLIT, "seed": int(seed),
              "sources": [{"path": str(s.root.resolve()), "sequence": s.name, "conditions": s.conditions}
                          for s in sources]}
    pfile = out / PARAMS_FILE
    if pfile.is_file() and not overwrite:
        old = json.loads(pfile.read_text())
        if old != json.loads(json.dumps(params)):
            raise ExportError(out, "holds an export with other parameters (see export.json); "
                                   "use another --out folder or overwrite=True (--overwrite)")
    write_json(pfile, params)

    groups = [(s.name, cam, i) for s in sources for cam in cams for i in range(len(s))]
    assignment = assign_splits(groups, split, seed)
    by_name = {s.name: s for s in sources}
    entries: list[tuple[list[str], FrameLabels]] = []
    splits: dict[str, list[str]] = {k: [] for k in (split or DEFAULT_SPLIT)}
    written = 0
    counts = dict(images=0, label_sets=0, empty_frames=0, lines=0, junctions=0,
                  gt_segments=0, dropped_segments=0, merged_endpoints=0)
    bar = tqdm(total=len(groups), desc="export-sold2", unit="frame", disable=not progress)
    cur = None
    for seq_name, cam, i in groups:
        src = by_name[seq_name]
        if cur != (seq_name, i):  # lines of both cameras come in one file
            cur, lines_ref = (seq_name, i), src.reference.lines(i)
            _check_same_gt(src, i, lines_ref)
        K = src.reference.intrinsics
        lines = lines_ref[CAMERAS.index(cam)]
        seg = scale_segments(lines.segments, K, K.scaled(size[1], size[0]))
        lab = segments_to_labels(seg, size, min_length_px=min_length_px, merge_px=merge_px)
        counts["gt_segments"] += len(lines)
        counts["dropped_segments"] += lab.dropped_short
        counts["merged_endpoints"] += lab.merged
        bar.update(1)
        if lab.num_lines == 0:  # SOLD2's heatmap/descriptor code needs at least one line
            counts["empty_frames"] += 1
            continue
        keys = [image_key(seq_name, c, cam, i) for c in src.conditions]
        for c, key in zip(src.conditions, keys):
            png = out / "images" / f"{key}.png"
            if overwrite or not png.is_file():  # atomic writes: an existing PNG is complete
                write_png(png, _resize(src.sequences[c].image(cam, i), size))
                written += 1
        entries.append((keys, lab))
        splits[assignment[(seq_name, cam, i)]].extend(keys)
        counts["images"] += len(keys)
        counts["label_sets"] += 1
        counts["lines"] += lab.num_lines
        counts["junctions"] += len(lab.junctions)
    bar.close()
    if not entries:
        raise ExportError(out, f"no frame has a line of >= {min_length_px} px in the {size[0]}x{size[1]} "
                               "frame: nothing to export")

    # Only reachable with overwrite=True (other parameters are refused): images of the old
    # export that this one does not have would otherwise look like part of it.
    current = {k for keys, _ in entries for k in keys}
    for png in (out / "images").glob("*.png"):
        if png.stem not in current:
            png.unlink()
    h5 = out / "export_datasets" / f"{name}.h5"
    _write_h5(h5, entries)
    write_json(out / "splits.json", splits)
    for k, v in splits.items():
        write_text(out / f"{k}.txt", "".join(f"{key}\n" for key in v))
    manifest = dict(params)
    manifest.update({
        "h5": h5.relative_to(out).as_posix(),
        "images": "images/<key>.png",
        "key_format": "<sequence>__<condition>__<camera>_<frame:06d>",
        "label_source": "exact GT 2D lines (plvo_bench.gt.lines2d), shared by all conditions of a frame",
        "counts": counts,
        "split_counts": {k: len(v) for k, v in splits.items()},
        "source_manifests": {s.name: {c: {"seeds": s.sequences[c].manifest.get("seeds"),
                                          "scenario": s.sequences[c].manifest.get("scenario")}
                                      for c in s.conditions} for s in sources},
        "sold2_config": {"dataset_name": name, "gt_source_train": h5.name, "gt_source_test": h5.name,
                         "export_dataroot": str(h5.parent.resolve()),
                         "preprocessing": {"resize": list(size)}, "gray_scale": True},
    })
    if preview:
        first = entries[0]
        samples = [(k, first[1]) for k in first[0]][:preview]
        samples += [(keys[0], lab) for keys, lab in entries[1:]][: max(0, preview - len(samples))]
        manifest["preview"] = write_preview(out, samples, size).name
    write_json(out / "export.json", manifest)
    write_text(out / "README.md", _readme(name, size, manifest))
    log.info("export-sold2: %d images (%d written now), %d label sets, %d lines -> %s",
             counts["images"], written, counts["label_sets"], counts["lines"], out)
    return out
