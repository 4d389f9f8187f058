"""Training pairs from rendered sequences (any condition), labelled from exact depth + poses.

Pairs of one sequence: temporal left/left pairs ``(i, i + g)`` for each gap ``g`` in
``gaps`` and stereo left/right pairs ``(i, i)``. Labels follow PROTOCOLS.md through
:func:`plvo_bench.gt.correspondences.keypoint_match_labels`: positive = mutual nearest
under the max of both reprojection distances and < ``pos_px``; dustbin = out of view,
occluded or one-way nearest > ``neg_px``; ignored = no depth, on a dynamic object
(``dynamic_mask_*``) or ambiguous.

Two kinds of pair, both with the same labelling rule:

- ``points``: XFeat keypoints (P-points) of both views;
- ``lines``: L-points sampled along OpenCV LSD segments on XFeat's dense maps.

XFeat, LSD and the labels are computed once per sequence and config and cached as one
``.npz`` (descriptors as float16), so training epochs never re-run XFeat.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Protocol, Union, overload
from typing import Sequence as Seq

import numpy as np

from ..atomic import atomic_path
from ..dataset.identity import sequence_identity
from ..dataset.reader import Sequence
from ..dataset.reader import find_sequences as _find
from ..features import LINE_DETECTORS
from ..gt.correspondences import keypoint_match_labels
from ..registry import prefixed
from . import lpoints
from .glue_matcher import ConfigError, merge_config
from .lpoints import sample_lpoints
from .pairs import MatchPair
from .xfeat_features import XFeatDense

log = logging.getLogger(__name__)

KINDS = ("points", "lines")
CACHE_VERSION = 2  # 2: LSD denoises noisy images (features/denoise.py)

DEFAULT_CONF: dict[str, Any] = {
    "gaps": [1, 2, 3, 4],  # temporal pair gaps in frames (left camera)
    "stereo": True,  # also the left/right pair of every frame
    "pos_px": 3.0,
    "neg_px": 5.0,
    "occlusion_rel": 0.1,
    "xfeat": {"top_k": 1024},  # XFeatDense config
    "lsd": {},  # LINE_DETECTORS 'lsd' config (the VO methods' line detector)
    # L-point sampling (saved with the lines network, so inference samples the same way);
    # every key of lpoints.DEFAULT_CONF, line-aware descriptors included.
    "lpoints": {**lpoints.DEFAULT_CONF, "max_per_line": 16},
    # Pairs with fewer positives (a wall filling the view, a dark night frame) teach nothing.
    "min_positive": 8,
}
CONF_RANGES: dict[str, tuple[float, float]] = {
    "gaps": (1, 1000),
    "pos_px": (0.1, 50.0),
    "neg_px": (0.1, 100.0),
    "occlusion_rel": (0.0, 1.0),
    "xfeat.top_k": (16, 16384),
    **prefixed("lpoints", lpoints.CONF_RANGES),
    "lpoints.max_per_line": (1, 256),
    "min_positive": (0, 100_000),
}


def data_config(config: dict[str, Any] | None) -> dict[str, Any]:
    cfg = merge_config("data config", DEFAULT_CONF, config, ranges=CONF_RANGES)
    if not cfg["gaps"] and not cfg["stereo"]:
        raise ConfigError("data config: key 'gaps' is empty and 'stereo' is false: no pairs to build")
    if any(int(g) < 1 for g in cfg["gaps"]):
        raise ConfigError(f"data config: key 'gaps': expected positive frame gaps, got {cfg['gaps']}")
    return cfg


def pair_index(n_frames: int, gaps: Iterable[int], stereo: bool) -> list[tuple[int, str, int, str]]:
    """(frame0, cam0, frame1, cam1) of every pair of a sequence of ``n_frames``."""
    out = []
    for i in range(n_frames):
        if stereo:
            out.append((i, "left", i, "right"))
        for g in gaps:
            if i + int(g) < n_frames:
                out.append((i, "left", i + int(g), "left"))
    return out


def find_sequences(roots: Iterable[str | Path]) -> list[Path]:
    """Training/validation sequences under ``roots``, sorted (see
    :func:`plvo_bench.dataset.reader.find_sequences`)."""
    return sorted(_find(roots))


@dataclass(frozen=True)
class SequenceSource:
    """One rendered sequence to train or validate on: its folder, the name and seed of its
    world (``seed`` None when the folder has no manifest) and where it came from. A suite's
    cached sequences all live in folders named ``<key>/seq/<condition>``, so their name
    comes from the suite, not from the folder."""

    path: Path
    name: str
    seed: int | None
    origin: str = "folder"

    @property
    def condition(self) -> str:
        return self.path.name


SourceLike = Union[str, Path, SequenceSource]


def manifest_seed(seq_path: Path) -> int | None:
    man = seq_path / "manifest.json"
    return int(json.loads(man.read_text())["seeds"]["scenario"]) if man.is_file() else None


def as_sources(items: Iterable[SourceLike]) -> list[SequenceSource]:
    """Sources as given, and every sequence below a folder (named by its scenario folder)."""
    out: list[SequenceSource] = []
    folders: list[str | Path] = []
    for it in items:
        if isinstance(it, SequenceSource):
            out.append(it)
        else:
            folders.append(it)
    for p in find_sequences(folders) if folders else []:
        out.append(SequenceSource(p, p.parent.name, manifest_seed(p), "folder"))
    return out


class PairSource(Protocol):
    def pair(self, k: int, kind: str) -> MatchPair: ...

    def matches(self, k: int, kind: str) -> tuple[np.ndarray, np.ndarray]: ...


class PairList(SequenceABC):
    """Labelled pairs built on access from the per-sequence arrays, which hold the
    descriptors once as float16: tens of worlds' pairs cost those arrays, not a float32
    copy of every pair (a list of MatchPair would hold each image once per pair)."""

    def __init__(self, items: Seq[tuple[PairSource, int]], kind: str):
        self._items = list(items)
        self.kind = kind

    def __len__(self) -> int:
        return len(self._items)

    @overload
    def __getitem__(self, i: int) -> MatchPair: ...

    @overload
    def __getitem__(self, i: slice) -> "PairList": ...

    def __getitem__(self, i):
        if isinstance(i, slice):
            return PairList(self._items[i], self.kind)
        src, k = self._items[i]
        return src.pair(k, self.kind)

    def __iter__(self) -> Iterator[MatchPair]:
        for src, k in self._items:
            yield src.pair(k, self.kind)

    def labels(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """(matches0, matches1) of every pair without building its descriptors."""
        for src, k in self._items:
            yield src.matches(k, self.kind)


def _cache_key(seq_path: Path, cfg: dict[str, Any]) -> str:
    ident = sequence_identity(seq_path).encode()  # the content, not the folder it lies in
    h = hashlib.blake2b(digest_size=8)
    h.update(ident)
    # min_positive only filters pairs after loading: it does not change the cached content.
    h.update(
        json.dumps(
            {"v": CACHE_VERSION, **{k: v for k, v in cfg.items() if k != "min_positive"}}, sort_keys=True
        ).encode()
    )
    return h.hexdigest()


_KIND_KEY = {
    "points": re.compile(r"^(f\d+_\w+?_(kp|sc|de)|p\d+_points_m[01])$"),
    "lines": re.compile(r"^(f\d+_\w+?_(lkp|lsc|lde|lidx|segs)|p\d+_lines_(m[01]|gt))$"),
}


def kept_key(key: str, kinds: Seq[str]) -> bool:
    """Whether a cached array is needed for pairs of ``kinds`` (shared arrays always are)."""
    own = [k for k, rx in _KIND_KEY.items() if rx.match(key)]
    return not own or own[0] in kinds


def default_cache_dir(seq_path: Path) -> Path:
    # <root>/<scenario>/<condition>: the cache sits beside the scenarios, outside any sequence.
    return seq_path.parent.parent / ".learned_cache"


class SequencePairs:
    """Features and labelled pairs of one rendered sequence (built once, then cached)."""

    def __init__(
        self,
        seq_path: str | Path,
        config: dict[str, Any] | None = None,
        cache_dir: str | Path | None = None,
        rebuild: bool = False,
        name: str | None = None,
        kinds: Seq[str] = KINDS,
    ):
        """``name``: the world's name in pair metadata and cache file names (default: the
        scenario folder); ``kinds``: the pair kinds kept in memory (the cache holds both)."""
        self.path = Path(seq_path)
        self.cfg = data_config(config)
        cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir(self.path)
        self.scenario, self.condition = name or self.path.parent.name, self.path.name
        self.cache_file = cache_dir / f"{self.scenario}__{self.condition}__{_cache_key(self.path, self.cfg)}.npz"
        if self.cache_file.is_file() and not rebuild:
            with np.load(self.cache_file, allow_pickle=False) as z:
                self.arrays = {k: z[k] for k in z.files if kept_key(k, kinds)}
        else:
            arrays = self._build()
            self.cache_file.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(self.cache_file) as tmp:
                with open(tmp, "wb") as fh:
                    np.savez_compressed(fh, **arrays)
            self.arrays = {k: v for k, v in arrays.items() if kept_key(k, kinds)}
        self.pairs_ijk = [tuple(r) for r in self.arrays["pairs"].tolist()]

    # ---- build
    def _build(self) -> dict[str, np.ndarray]:
        seq = Sequence.open(self.path)
        cfg = self.cfg
        xf = XFeatDense(**cfg["xfeat"])
        lsd = LINE_DETECTORS.create("lsd", **cfg["lsd"])
        index = pair_index(len(seq), cfg["gaps"], cfg["stereo"])
        needed = sorted({v for i, c0, j, c1 in index for v in ((i, c0), (j, c1))})
        a: dict[str, np.ndarray] = {}
        frames: "dict[int, Any]" = {}

        def frame(i: int):
            # Pairs and views come in frame order: a few frames in memory are enough.
            if i not in frames:
                if len(frames) >= 6:
                    frames.pop(min(frames))
                frames[i] = seq.frame(i)
            return frames[i]

        for i, cam in needed:
            fr = frame(i)
            img = getattr(fr, cam)
            f = xf.detect(img)
            segs = lsd(img).segments
            q = sample_lpoints(segs, f, **cfg["lpoints"])
            p = f"f{i}_{cam}_"
            a[p + "kp"], a[p + "sc"], a[p + "de"] = f.keypoints, f.scores, f.descriptors.astype(np.float16)
            a[p + "lkp"], a[p + "lsc"], a[p + "lde"] = q.keypoints, q.scores, q.descriptors.astype(np.float16)
            a[p + "lidx"], a[p + "segs"] = q.line_index, segs.astype(np.float32)
        intr = seq.intrinsics
        for k, (i, c0, j, c1) in enumerate(index):
            fa, fb = frame(i), frame(j)
            d0, d1 = getattr(fa, f"depth_{c0}"), getattr(fb, f"depth_{c1}")
            T0, T1 = getattr(fa, f"T_world_{c0}"), getattr(fb, f"T_world_{c1}")
            m0_, m1_ = getattr(fa, f"dynamic_mask_{c0}"), getattr(fb, f"dynamic_mask_{c1}")
            for kind, key in (("points", "kp"), ("lines", "lkp")):
                lab = keypoint_match_labels(
                    a[f"f{i}_{c0}_{key}"],
                    a[f"f{j}_{c1}_{key}"],
                    d0,
                    T0,
                    d1,
                    T1,
                    intr,
                    pos_px=cfg["pos_px"],
                    neg_px=cfg["neg_px"],
                    occlusion_rel=cfg["occlusion_rel"],
                    ignore_mask_a=m0_,
                    ignore_mask_b=m1_,
                )
                a[f"p{k}_{kind}_m0"], a[f"p{k}_{kind}_m1"] = lab.matches0, lab.matches1
        cams = {"left": 0, "right": 1}
        a["pairs"] = np.array([[i, cams[c0], j, cams[c1]] for i, c0, j, c1 in index], np.int64).reshape(-1, 4)
        a["image_size"] = np.array([intr.width, intr.height], np.int64)
        log.info("%s/%s: %d pairs labelled", self.scenario, self.condition, len(index))
        return a

    # ---- access
    def __len__(self) -> int:
        return len(self.pairs_ijk)

    def pair(self, k: int, kind: str) -> MatchPair:
        if kind not in KINDS:
            raise ConfigError(f"data: kind must be one of {KINDS}, got {kind!r}")
        i, c0, j, c1 = self.pairs_ijk[k]
        cams = ("left", "right")
        p0, p1 = f"f{i}_{cams[c0]}_", f"f{j}_{cams[c1]}_"
        pre = "" if kind == "points" else "l"
        a = self.arrays
        size = tuple(int(v) for v in a["image_size"])
        meta = {
            "scenario": self.scenario,
            "condition": self.condition,
            "frame0": i,
            "cam0": cams[c0],
            "frame1": j,
            "cam1": cams[c1],
            "kind": "stereo" if i == j else f"gap{j - i}",
        }
        if kind == "lines":
            meta["line_index0"], meta["line_index1"] = a[p0 + "lidx"], a[p1 + "lidx"]
        return MatchPair(
            a[p0 + pre + "kp"],
            a[p0 + pre + "sc"],
            a[p0 + pre + "de"].astype(np.float32),
            size,
            a[p1 + pre + "kp"],
            a[p1 + pre + "sc"],
            a[p1 + pre + "de"].astype(np.float32),
            size,
            a[f"p{k}_{kind}_m0"],
            a[f"p{k}_{kind}_m1"],
            meta,
        )

    def matches(self, k: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
        return self.arrays[f"p{k}_{kind}_m0"], self.arrays[f"p{k}_{kind}_m1"]

    def pairs(self, kind: str) -> list[MatchPair]:
        return [self.pair(k, kind) for k in range(len(self))]


def load_pairs(
    roots: Seq[SourceLike], kind: str, config: dict[str, Any] | None = None, cache_dir: str | Path | None = None
) -> tuple[PairList, list[str]]:
    """All labelled pairs of ``roots`` (dataset roots, sequence folders or
    :class:`SequenceSource`) with at least ``min_positive`` positives, and the
    ``scenario/condition`` names they came from."""
    if kind not in KINDS:
        raise ConfigError(f"data: kind must be one of {KINDS}, got {kind!r}")
    cfg = data_config(config)
    items: list[tuple[PairSource, int]] = []
    names = []
    for src in as_sources(roots):
        sp = SequencePairs(src.path, cfg, cache_dir, name=src.name, kinds=(kind,))
        names.append(f"{sp.scenario}/{sp.condition}")
        items += [(sp, k) for k in range(len(sp)) if int((sp.matches(k, kind)[0] >= 0).sum()) >= cfg["min_positive"]]
    return PairList(items, kind), names


def label_stats(pairs: Seq[MatchPair] | PairList) -> dict[str, int]:
    """Counts of positive / dustbin / ignored labels over both images of every pair."""
    labels = pairs.labels() if isinstance(pairs, PairList) else ((p.matches0, p.matches1) for p in pairs)
    parts = [np.concatenate([m0, m1]) for m0, m1 in labels]
    m = np.concatenate(parts) if parts else np.zeros(0)
    return {
        "pairs": len(pairs),
        "positive": int((m >= 0).sum()),
        "dustbin": int((m == -1).sum()),
        "ignored": int((m == -2).sum()),
    }
