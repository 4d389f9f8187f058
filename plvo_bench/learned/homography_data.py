"""Homography pre-training pairs from rendered frames (SuperGlue / LightGlue style).

Every left and right image of a rendered sequence (any condition) is warped by random
homographies; the original and its warp make a pair whose labels are exact and cost no
render: P-points (XFeat keypoints) and L-points (sampled along LSD lines on XFeat's dense
maps, as in :mod:`plvo_bench.learned.data`) are labelled by
:func:`~plvo_bench.learned.pairs.homography_labels` (the glue-factory rule: positive =
mutual nearest under the max of both warp distances and < ``pos_px``; dustbin = out of
view or one-way nearest > ``neg_px``; the rest ignored).

L-points add the line ground truth: the image-0 LSD segments warped by H are the true
lines of image 1, and an L-point may only be the partner of an L-point whose line
coincides with its own warped line (directed angle within ``line_angle_deg``, both lines
within ``line_px`` of each other where they overlap). Two parallel lines a few pixels
apart, the two sides of a thin bar (opposite gradient direction) or crossing lines then
never label each other's L-points as matches, although their points lie within
``pos_px``.

The warped view is a quadrilateral lying inside the render (scale, rotation and a
perspective pull of each corner), so every pixel of it comes from the render: no border,
no reflected copy that would show the network matchable content labelled unmatched.
Photometric jitter (gain, offset, noise) is applied to the warp only. Half the pairs put
the warp first (``swap``), so both images see both roles.

Features and labels are computed once per sequence and config and cached as one ``.npz``
(descriptors float16), like the rendered 3D-GT pairs; pairs are built on access
(:class:`~plvo_bench.learned.data.PairList`).
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any, Iterable
from typing import Sequence as Seq

import cv2
import numpy as np

from ..atomic import atomic_path
from ..dataset.identity import sequence_identity
from ..dataset.reader import Sequence
from ..features import LINE_DETECTORS
from .data import KINDS, PairList, PairSource, SourceLike, as_sources, data_config, default_cache_dir, kept_key
from .glue_matcher import ConfigError, merge_config
from .lpoints import sample_lpoints
from .pairs import MatchPair, homography_labels
from .synthetic import warp_lines
from .xfeat_features import XFeatDense

log = logging.getLogger(__name__)

CACHE_VERSION = 1
CAMERAS = ("left", "right")

DEFAULT_CONF: dict[str, Any] = {
    "seed": 0,
    "per_view": 1,  # homographies per rendered image (each one pair)
    "frame_stride": 1,  # every n-th frame of a sequence (consecutive 5 Hz frames look alike)
    "cameras": ["left", "right"],
    # The warped view: a convex quadrilateral inside the render. Its side is scale x the
    # image side (scale drawn in [min_scale, 1]: up to 1 / min_scale zoom), each corner
    # pulled inwards by up to perspective x that side, rotated by up to max_rotation_deg.
    "min_scale": 0.6,
    "max_rotation_deg": 20.0,
    "perspective": 0.15,
    # Photometric jitter of the warp: gain in [1 - contrast, 1 + contrast], offset up to
    # brightness x 255, Gaussian noise of noise_std 8-bit levels.
    "contrast": 0.2,
    "brightness": 0.1,
    "noise_std": 2.0,
    "swap": True,  # half the pairs put the warp first
    "pos_px": 3.0,
    "neg_px": 5.0,
    # L-points: partners only on lines that coincide under H (the warped image-0 lines
    # are image 1's line ground truth)
    "line_px": 1.5,
    "line_angle_deg": 5.0,
    "min_positive": 8,
}
CONF_RANGES: dict[str, tuple[float, float]] = {
    "seed": (0, 2**63 - 1),
    "per_view": (1, 64),
    "frame_stride": (1, 10_000),
    "min_scale": (0.1, 1.0),
    "max_rotation_deg": (0.0, 180.0),
    "perspective": (0.0, 0.3),  # folded (non-convex) draws are redrawn
    "contrast": (0.0, 0.9),
    "brightness": (0.0, 0.5),
    "noise_std": (0.0, 50.0),
    "pos_px": (0.1, 50.0),
    "neg_px": (0.1, 100.0),
    "line_px": (0.1, 20.0),
    "line_angle_deg": (0.1, 90.0),
    "min_positive": (0, 100_000),
}


def homography_config(config: dict[str, Any] | None) -> dict[str, Any]:
    cfg = merge_config("homography config", DEFAULT_CONF, config, ranges=CONF_RANGES)
    cams = cfg["cameras"]
    if not cams or any(c not in CAMERAS for c in cams) or len(set(cams)) != len(cams):
        raise ConfigError(f"homography config: key 'cameras': expected distinct names from {list(CAMERAS)}, got {cams}")
    if cfg["neg_px"] < cfg["pos_px"]:
        raise ConfigError(f"homography config: key 'neg_px' ({cfg['neg_px']}) is below 'pos_px' ({cfg['pos_px']})")
    return cfg


# ----------------------------------------------------------------------------- warps


def _corners(width: int, height: int) -> np.ndarray:
    """The image's corner pixel centres (OpenCV convention: integer = pixel centre)."""
    W, H = width - 1.0, height - 1.0
    return np.array([[0.0, 0.0], [W, 0.0], [W, H], [0.0, H]])


def sample_homography(rng: np.random.Generator, width: int, height: int, cfg: dict[str, Any]) -> np.ndarray:
    """H (3x3) mapping image-0 pixels to image-1 pixels, where image 1 shows a
    quadrilateral lying inside image 0 (so ``warp_view`` needs no border)."""
    rect = _corners(width, height)
    size = rect[2]
    centre = size / 2.0
    for _ in range(100):
        s = rng.uniform(cfg["min_scale"], 1.0)
        a = np.deg2rad(rng.uniform(-cfg["max_rotation_deg"], cfg["max_rotation_deg"]))
        q = (rect - centre) * s
        q -= np.sign(q) * rng.uniform(0.0, cfg["perspective"], (4, 2)) * size * s  # inwards
        q = q @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
        lo, hi = -q.min(0), size - q.max(0)
        e = np.roll(q, -1, 0) - q
        convex = np.all(e[:, 0] * np.roll(e, -1, 0)[:, 1] - e[:, 1] * np.roll(e, -1, 0)[:, 0] > 0)
        if convex and np.all(lo <= hi):
            quad = q + rng.uniform(lo, hi)
            return cv2.getPerspectiveTransform(quad.astype(np.float32), rect.astype(np.float32)).astype(np.float64)
    # nothing fitted (a large rotation of a wide image at scale ~1): the unrotated view
    q = (rect - centre) * cfg["min_scale"] + centre
    return cv2.getPerspectiveTransform(q.astype(np.float32), rect.astype(np.float32)).astype(np.float64)


def warp_view(image: np.ndarray, H: np.ndarray, rng: np.random.Generator, cfg: dict[str, Any]) -> np.ndarray:
    """The warped image (uint8), photometric jitter applied."""
    w = cv2.warpPerspective(
        image, H, (image.shape[1], image.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    ).astype(np.float64)
    gain = rng.uniform(1.0 - cfg["contrast"], 1.0 + cfg["contrast"])
    offset = rng.uniform(-cfg["brightness"], cfg["brightness"]) * 255.0
    w = w * gain + offset
    if cfg["noise_std"] > 0:
        w = w + rng.normal(0.0, cfg["noise_std"], w.shape)
    return np.clip(np.rint(w), 0, 255).astype(np.uint8)


def line_correspondences(
    segs0: np.ndarray, segs1: np.ndarray, H: np.ndarray, line_px: float, angle_deg: float, gap_px: float = 3.0
) -> np.ndarray:
    """(L0, L1) bool: image-1 segment j lies on image-0 segment i warped by H. Directed
    angle (LSD orients a segment by its gradient, which a warp keeps) within
    ``angle_deg``; along the warped segment they overlap or leave a gap of at most
    ``gap_px``; across it, segment j stays within ``line_px`` over that common stretch."""
    L0, L1 = len(segs0), len(segs1)
    if L0 == 0 or L1 == 0:
        return np.zeros((L0, L1), bool)
    w = warp_lines(segs0, H)
    p, d = w[:, :2], w[:, 2:] - w[:, :2]
    length = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
    u = d / length[:, None]
    n = np.stack([-u[:, 1], u[:, 0]], 1)
    a, b = np.asarray(segs1[:, :2], float), np.asarray(segs1[:, 2:], float)
    d1 = b - a
    u1 = d1 / np.maximum(np.linalg.norm(d1, axis=1), 1e-9)[:, None]
    cos_ok = u @ u1.T >= np.cos(np.deg2rad(angle_deg))
    ra, rb = a[None] - p[:, None], b[None] - p[:, None]  # (L0, L1, 2)
    ta, tb = (ra * u[:, None]).sum(-1), (rb * u[:, None]).sum(-1)
    na, nb = (ra * n[:, None]).sum(-1), (rb * n[:, None]).sum(-1)
    lo = np.maximum(np.minimum(ta, tb), 0.0)
    hi = np.minimum(np.maximum(ta, tb), length[:, None])
    span = np.where(np.abs(tb - ta) > 1e-9, tb - ta, 1e-9)

    def across(t: np.ndarray) -> np.ndarray:  # segment j's offset from warped i at position t
        return np.abs(na + (t - ta) / span * (nb - na))

    return cos_ok & (hi - lo >= -gap_px) & (np.maximum(across(lo), across(hi)) <= line_px)


def lpoint_labels(
    kp0: np.ndarray,
    line0: np.ndarray,
    segs0: np.ndarray,
    kp1: np.ndarray,
    line1: np.ndarray,
    segs1: np.ndarray,
    H: np.ndarray,
    size: tuple[int, int],
    cfg: dict[str, Any],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """L-point labels of a pair related by H (image 0 -> 1): the point rule, partners
    restricted to coinciding lines. Returns (matches0, matches1, line_gt (L0, L1))."""
    line_gt = line_correspondences(segs0, segs1, H, cfg["line_px"], cfg["line_angle_deg"], cfg["pos_px"])
    allowed = line_gt[np.asarray(line0, np.int64)][:, np.asarray(line1, np.int64)]
    m0, m1 = homography_labels(kp0, kp1, H, size, pos_px=cfg["pos_px"], neg_px=cfg["neg_px"], allowed=allowed)
    return m0, m1, line_gt


# ----------------------------------------------------------------------------- per sequence


def _cache_key(seq_path: Path, dcfg: dict[str, Any], hcfg: dict[str, Any]) -> str:
    ident = sequence_identity(seq_path).encode()  # the content, not the folder it lies in
    h = hashlib.blake2b(digest_size=8)
    h.update(ident)
    feat = {k: dcfg[k] for k in ("xfeat", "lsd", "lpoints")}  # what makes the features
    own = {k: v for k, v in hcfg.items() if k != "min_positive"}  # min_positive filters after loading
    h.update(json.dumps({"v": CACHE_VERSION, "features": feat, "homography": own}, sort_keys=True).encode())
    return h.hexdigest()


def view_seed(seq_path: Path, seed: int) -> int:
    """The warps' seed for one sequence: the run's seed and the sequence's content."""
    ident = sequence_identity(seq_path).encode()  # the content, not the folder it lies in
    return int.from_bytes(hashlib.blake2b(ident + str(seed).encode(), digest_size=8).digest(), "little")


class HomographyPairs:
    """Warped-view pairs of one rendered sequence (built once, then cached)."""

    def __init__(
        self,
        seq_path: str | Path,
        data: dict[str, Any] | None = None,
        config: dict[str, Any] | None = None,
        cache_dir: str | Path | None = None,
        rebuild: bool = False,
        name: str | None = None,
        kinds: Seq[str] = KINDS,
    ):
        """``data``: the rendered-pair data config, whose ``xfeat`` / ``lsd`` / ``lpoints``
        make the features (the same as the 3D-GT pairs and inference); ``config``: this
        module's :data:`DEFAULT_CONF` keys."""
        self.path = Path(seq_path)
        self.dcfg = data_config(data)
        self.cfg = homography_config(config)
        cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir(self.path)
        self.scenario, self.condition = name or self.path.parent.name, self.path.name
        key = _cache_key(self.path, self.dcfg, self.cfg)
        self.cache_file = cache_dir / f"{self.scenario}__{self.condition}__homography__{key}.npz"
        if self.cache_file.is_file() and not rebuild:
            with np.load(self.cache_file, allow_pickle=False) as z:
                self.arrays = {k: z[k] for k in z.files if kept_key(k, kinds)}
        else:
            arrays = self._build()
            with atomic_path(self.cache_file) as tmp:
                with open(tmp, "wb") as fh:
                    np.savez_compressed(fh, **arrays)
            self.arrays = {k: v for k, v in arrays.items() if kept_key(k, kinds)}
        self.views = self.arrays["views"]  # (P, 4): frame, camera, warp index, swapped

    def _build(self) -> dict[str, np.ndarray]:
        seq = Sequence.open(self.path)
        cfg, dcfg = self.cfg, self.dcfg
        xf = XFeatDense(**dcfg["xfeat"])
        lsd = LINE_DETECTORS.create("lsd", **dcfg["lsd"])
        W, Hh = seq.intrinsics.width, seq.intrinsics.height
        rng = np.random.default_rng(view_seed(self.path, cfg["seed"]))
        a: dict[str, np.ndarray] = {}

        def features(img: np.ndarray, prefix: str) -> None:
            f = xf.detect(img)
            segs = lsd(img).segments
            q = sample_lpoints(segs, f, **dcfg["lpoints"])
            a[prefix + "kp"], a[prefix + "sc"] = f.keypoints, f.scores
            a[prefix + "de"] = f.descriptors.astype(np.float16)
            a[prefix + "lkp"], a[prefix + "lsc"] = q.keypoints, q.scores
            a[prefix + "lde"], a[prefix + "lidx"] = q.descriptors.astype(np.float16), q.line_index
            a[prefix + "segs"] = np.asarray(segs, np.float32).reshape(-1, 4)

        views: list[list[int]] = []
        homs: list[np.ndarray] = []
        for i in range(0, len(seq), cfg["frame_stride"]):
            fr = seq.frame(i)
            for cam in cfg["cameras"]:
                img = np.asarray(getattr(fr, cam))
                c = CAMERAS.index(cam)
                features(img, f"f{i}_{cam}_")
                for _ in range(cfg["per_view"]):
                    k = len(views)
                    H = sample_homography(rng, W, Hh, cfg)
                    swapped = bool(cfg["swap"] and rng.random() < 0.5)
                    features(warp_view(img, H, rng, cfg), f"f{i}_w{k}_")
                    o, v = f"f{i}_{cam}_", f"f{i}_w{k}_"
                    pm0, pm1 = homography_labels(
                        a[o + "kp"], a[v + "kp"], H, (W, Hh), pos_px=cfg["pos_px"], neg_px=cfg["neg_px"]
                    )
                    lm0, lm1, gt = lpoint_labels(
                        a[o + "lkp"], a[o + "lidx"], a[o + "segs"], a[v + "lkp"], a[v + "lidx"], a[v + "segs"], H,
                        (W, Hh), cfg,
                    )  # fmt: skip
                    if swapped:  # the warp first: labels and line GT swap sides
                        pm0, pm1, lm0, lm1, gt = pm1, pm0, lm1, lm0, gt.T
                    a[f"p{k}_points_m0"], a[f"p{k}_points_m1"] = pm0, pm1
                    a[f"p{k}_lines_m0"], a[f"p{k}_lines_m1"] = lm0, lm1
                    a[f"p{k}_lines_gt"] = np.argwhere(gt).astype(np.int32).reshape(-1, 2)
                    views.append([i, c, k, int(swapped)])
                    homs.append(np.linalg.inv(H) if swapped else H)
        a["views"] = np.array(views, np.int64).reshape(-1, 4)
        a["H"] = np.array(homs, np.float64).reshape(-1, 3, 3)  # image 0 -> image 1 of each pair
        a["image_size"] = np.array([W, Hh], np.int64)
        log.info("%s/%s: %d homography pairs labelled", self.scenario, self.condition, len(views))
        return a

    def __len__(self) -> int:
        return len(self.views)

    def homography(self, k: int) -> np.ndarray:
        """H mapping image 0 of pair ``k`` to its image 1."""
        return self.arrays["H"][k]

    def matches(self, k: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
        return self.arrays[f"p{k}_{kind}_m0"], self.arrays[f"p{k}_{kind}_m1"]

    def pair(self, k: int, kind: str) -> MatchPair:
        if kind not in KINDS:
            raise ConfigError(f"homography data: kind must be one of {KINDS}, got {kind!r}")
        i, c, w, swapped = (int(v) for v in self.views[k])
        cam = CAMERAS[c]
        orig, warp = f"f{i}_{cam}_", f"f{i}_w{w}_"
        p0, p1 = (warp, orig) if swapped else (orig, warp)
        pre = "" if kind == "points" else "l"
        a = self.arrays
        size = (int(a["image_size"][0]), int(a["image_size"][1]))
        m0, m1 = self.matches(k, kind)
        meta: dict[str, Any] = {
            "scenario": self.scenario,
            "condition": self.condition,
            "frame0": i,
            "cam0": cam,
            "frame1": i,
            "cam1": cam,
            "kind": "homography",
            "swapped": bool(swapped),
            "H": self.homography(k),
        }
        if kind == "lines":
            meta["line_index0"], meta["line_index1"] = a[p0 + "lidx"], a[p1 + "lidx"]
            meta["lines0"], meta["lines1"] = a[p0 + "segs"], a[p1 + "segs"]
            meta["line_gt"] = a[f"p{k}_lines_gt"]
        return MatchPair(
            a[p0 + pre + "kp"],
            a[p0 + pre + "sc"],
            a[p0 + pre + "de"].astype(np.float32),
            size,
            a[p1 + pre + "kp"],
            a[p1 + pre + "sc"],
            a[p1 + pre + "de"].astype(np.float32),
            size,
            m0,
            m1,
            meta,
        )


def load_homography_pairs(
    roots: Iterable[SourceLike],
    kind: str,
    data: dict[str, Any] | None = None,
    config: dict[str, Any] | None = None,
    cache_dir: str | Path | None = None,
) -> tuple[PairList, list[str]]:
    """Homography pairs of every sequence of ``roots`` with at least ``min_positive``
    positives, and the ``scenario/condition`` names they came from."""
    if kind not in KINDS:
        raise ConfigError(f"homography data: kind must be one of {KINDS}, got {kind!r}")
    cfg = homography_config(config)
    items: list[tuple[PairSource, int]] = []
    names = []
    for src in as_sources(roots):
        hp = HomographyPairs(src.path, data, cfg, cache_dir, name=src.name, kinds=(kind,))
        names.append(f"{hp.scenario}/{hp.condition}")
        items += [(hp, k) for k in range(len(hp)) if int((hp.matches(k, kind)[0] >= 0).sum()) >= cfg["min_positive"]]
    return PairList(items, kind), names
