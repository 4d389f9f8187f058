"""Line *detection* against the exact 2D GT: segment-level and length-weighted precision /
recall of a line detector's segments on rendered frames, per condition.

The GT of a frame is :mod:`plvo_bench.gt.lines2d`'s visible pieces of the world's 3D
feature edges and the pole silhouettes of that view (:mod:`plvo_bench.gt.silhouettes`,
both counted: a silhouette is a real image line) (``Sequence.lines(i)``), the same in
every condition of a drive; what the condition changes is the image the detector sees.

Matching rule (one image; detections D, GT segments G)
------------------------------------------------------
1. **Candidates.** (d, g) is a candidate when both endpoints of d lie within ``px``
   (3 px) of g's infinite line, their directions differ by at most ``max_deg`` (5 deg),
   and at least ``min_overlap`` (50 %) of d's length projects inside g. This is the rule
   by which :mod:`plvo_bench.eval.matching` gives a detected segment its GT line
   (:func:`~plvo_bench.eval.matching.assign_line_segments`), so detection and matching are
   judged alike.
2. **One-to-one.** Candidates are taken greedily, longest overlap (in pixels) first
   (ties: smaller mean endpoint distance, then lower indices); a pair is kept when
   neither its detection nor its GT segment is taken yet. Kept pairs are true positives.
   A GT segment found in three pieces thus gives one true positive and two false
   positives: fragmentation costs precision (the length-weighted numbers below do not
   penalise it).
3. **Short GT is ignored.** GT segments shorter than ``min_gt_length`` (20 px, the
   built-in detectors' own ``min_length``) are not in the recall denominator; a detection
   paired with one counts neither as true nor as false positive (``ignored``).

* ``precision`` = TP / (detections - ignored), ``recall`` = TP / counted GT, ``f1``;
* ``recall_visible``: the same over the counted GT segments visible in the condition
  (contrast >= :data:`~plvo_bench.gt.visibility.VISIBLE_CONTRAST` where the sequence
  stores line contrast; None without it). Fog hides distant edges: recall over all GT
  mixes the detector with lines the image does not show.

Length-weighted (structural-AP style)
-------------------------------------
Every segment is sampled every ``sample_px`` (1 px; centres of equal sub-intervals, each
carrying its share of the length). A sample is *covered* when a segment of the other set
whose direction is within ``max_deg`` passes within ``px`` of it (point-to-segment
distance). ``length_precision`` = covered detected length / detected length (against
every GT segment, short ones included: a detection on a short GT edge lies on a real
line); ``length_recall`` = covered counted-GT length / counted-GT length (and
``length_recall_visible``). Counts are summed over frames (micro average), per condition
and overall.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from ..dataset.layout import CAMERAS
from ..dataset.reader import Sequence
from ..errors import PlvoError
from ..gt.visibility import VISIBLE_CONTRAST
from .matching import LINE_DEG, LINE_OVERLAP, LINE_PX

MIN_GT_LENGTH = 20.0  # px: the built-in detectors' default min_length
_CHUNK = 1 << 21  # elements of one (points x segments) block in the coverage test


class LineDetectionError(PlvoError):
    pass


@dataclass(frozen=True)
class DetectionRule:
    """The tolerances of the module docstring's rule."""

    px: float = LINE_PX
    max_deg: float = LINE_DEG
    min_overlap: float = LINE_OVERLAP
    min_gt_length: float = MIN_GT_LENGTH
    sample_px: float = 1.0

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _ratio(num: float, den: float | None) -> float | None:
    return float(num) / float(den) if den else None


def _f1(p: float | None, r: float | None) -> float | None:
    if p is None or r is None:
        return None
    return 2 * p * r / (p + r) if p + r > 0 else 0.0


@dataclass
class DetectionCounts:
    """Counts of one image, or summed over images. Ratios are None when undefined."""

    images: int = 0
    detections: int = 0
    ignored: int = 0  # detections paired with a GT segment shorter than min_gt_length
    tp: int = 0
    gt: int = 0  # counted GT segments (>= min_gt_length)
    gt_visible: int | None = None  # of them visible in the condition; None: no contrast data
    tp_visible: int | None = None
    det_length: float = 0.0
    det_length_covered: float = 0.0
    gt_length: float = 0.0
    gt_length_covered: float = 0.0
    gt_length_visible: float | None = None
    gt_length_visible_covered: float | None = None

    def add(self, o: "DetectionCounts") -> None:
        first = self.images == 0
        for k in ("images", "detections", "ignored", "tp", "gt"):
            setattr(self, k, getattr(self, k) + getattr(o, k))
        for k in ("det_length", "det_length_covered", "gt_length", "gt_length_covered"):
            setattr(self, k, getattr(self, k) + getattr(o, k))
        # visibility is known for the sum only when known for every image in it
        for k in ("gt_visible", "tp_visible", "gt_length_visible", "gt_length_visible_covered"):
            a, b = getattr(self, k), getattr(o, k)
            setattr(self, k, b if first else (None if a is None or b is None else a + b))

    @property
    def precision(self) -> float | None:
        return _ratio(self.tp, self.detections - self.ignored)

    @property
    def recall(self) -> float | None:
        return _ratio(self.tp, self.gt)

    @property
    def f1(self) -> float | None:
        return _f1(self.precision, self.recall)

    @property
    def recall_visible(self) -> float | None:
        return None if self.tp_visible is None else _ratio(self.tp_visible, self.gt_visible)

    @property
    def length_precision(self) -> float | None:
        return _ratio(self.det_length_covered, self.det_length)

    @property
    def length_recall(self) -> float | None:
        return _ratio(self.gt_length_covered, self.gt_length)

    @property
    def length_f1(self) -> float | None:
        return _f1(self.length_precision, self.length_recall)

    @property
    def length_recall_visible(self) -> float | None:
        if self.gt_length_visible_covered is None:
            return None
        return _ratio(self.gt_length_visible_covered, self.gt_length_visible)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = asdict(self)
        for k in ("det_length", "det_length_covered", "gt_length", "gt_length_covered"):
            out[k] = round(out[k], 1)
        for k in ("gt_length_visible", "gt_length_visible_covered"):
            out[k] = None if out[k] is None else round(out[k], 1)
        for k in RATIOS:
            v = getattr(self, k)
            out[k] = None if v is None else round(v, 4)
        out["detections_per_image"] = round(self.detections / self.images, 1) if self.images else None
        return out


RATIOS = (
    "precision",
    "recall",
    "f1",
    "recall_visible",
    "length_precision",
    "length_recall",
    "length_f1",
    "length_recall_visible",
)

# ----------------------------------------------------------------------------- geometry


def _as_segments(s: Any) -> np.ndarray:
    a = np.asarray(getattr(s, "segments", s), np.float64).reshape(-1, 4)
    if not np.all(np.isfinite(a)):
        raise LineDetectionError("segments: NaN or infinite coordinates")
    return a


def _lengths(s: np.ndarray) -> np.ndarray:
    return np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1])


def _units(s: np.ndarray) -> np.ndarray:
    d = s[:, 2:] - s[:, :2]
    return d / np.maximum(_lengths(s), 1e-9)[:, None]


def candidates(det: np.ndarray, gt: np.ndarray, rule: DetectionRule) -> tuple[np.ndarray, ...]:
    """(det index, GT index, overlap px, mean endpoint distance) of every candidate pair
    (rule step 1)."""
    empty = np.zeros(0, np.int64)
    if len(det) == 0 or len(gt) == 0:
        return empty, empty, np.zeros(0), np.zeros(0)
    a, g_len, g_unit = gt[:, :2], _lengths(gt), _units(gt)
    g_norm = np.stack([-g_unit[:, 1], g_unit[:, 0]], axis=1)
    p, q, d_len = det[:, :2], det[:, 2:], _lengths(det)
    dp = np.abs(np.einsum("sgk,gk->sg", p[:, None] - a[None], g_norm))
    dq = np.abs(np.einsum("sgk,gk->sg", q[:, None] - a[None], g_norm))
    cos = np.abs(_units(det) @ g_unit.T)
    tp = np.einsum("sgk,gk->sg", p[:, None] - a[None], g_unit)
    tq = np.einsum("sgk,gk->sg", q[:, None] - a[None], g_unit)
    inter = np.clip(np.minimum(np.maximum(tp, tq), g_len[None]) - np.maximum(np.minimum(tp, tq), 0.0), 0.0, None)
    ok = (dp <= rule.px) & (dq <= rule.px) & (cos >= np.cos(np.radians(rule.max_deg)))
    ok &= (inter >= rule.min_overlap * d_len[:, None]) & (g_len[None] > 1e-9) & (d_len[:, None] > 1e-9)
    di, gi = np.nonzero(ok)
    return di, gi, inter[di, gi], (dp[di, gi] + dq[di, gi]) / 2


def one_to_one(det: np.ndarray, gt: np.ndarray, rule: DetectionRule) -> np.ndarray:
    """GT index paired with each detection (-1: none), rule steps 1-2."""
    di, gi, overlap, dist = candidates(det, gt, rule)
    out = np.full(len(det), -1, np.int64)
    taken = np.zeros(len(gt), bool)
    for k in np.lexsort((gi, di, dist, -overlap)):
        if out[di[k]] < 0 and not taken[gi[k]]:
            out[di[k]] = gi[k]
            taken[gi[k]] = True
    return out


def _samples(s: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample points (P, 2), their segment index (P,) and length weight (P,)."""
    lens = _lengths(s)
    n = np.maximum(np.ceil(lens / step), 1).astype(np.int64)
    seg = np.repeat(np.arange(len(s)), n)
    start = np.repeat(np.cumsum(n) - n, n)
    t = (np.arange(len(seg)) - start + 0.5) / n[seg]
    pts = s[seg, :2] + t[:, None] * (s[seg, 2:] - s[seg, :2])
    return pts, seg, lens[seg] / n[seg]


def covered(src: np.ndarray, dst: np.ndarray, rule: DetectionRule) -> tuple[np.ndarray, np.ndarray]:
    """Per segment of ``src``: its length and the part of it within ``px`` of a segment of
    ``dst`` of a compatible direction (the length-weighted rule)."""
    lens = _lengths(src)
    cov = np.zeros(len(src))
    if len(src) == 0 or len(dst) == 0:
        return lens, cov
    compat = np.abs(_units(src) @ _units(dst).T) >= np.cos(np.radians(rule.max_deg))  # (S, T)
    pts, seg, w = _samples(src, rule.sample_px)
    a, d = dst[:, :2], dst[:, 2:] - dst[:, :2]
    dd = np.maximum((d**2).sum(1), 1e-18)
    hit = np.zeros(len(pts), bool)
    step = max(1, _CHUNK // len(dst))
    for i in range(0, len(pts), step):
        p = pts[i : i + step, None, :] - a[None]  # (P, T, 2)
        t = np.clip((p * d[None]).sum(-1) / dd[None], 0.0, 1.0)
        dist2 = ((p - t[..., None] * d[None]) ** 2).sum(-1)
        hit[i : i + step] = ((dist2 <= rule.px**2) & compat[seg[i : i + step]]).any(1)
    np.add.at(cov, seg[hit], w[hit])
    return lens, cov


# ----------------------------------------------------------------------------- one image


def score_image(
    detections: Any, gt: Any, gt_visible: np.ndarray | None = None, rule: DetectionRule | None = None
) -> DetectionCounts:
    """Counts of one image: ``detections`` and ``gt`` are (N, 4) x1 y1 x2 y2 arrays (or
    objects with ``.segments``); ``gt_visible`` (G,) bool per GT segment, or None."""
    rule = rule or DetectionRule()
    det, g = _as_segments(detections), _as_segments(gt)
    counted = _lengths(g) >= rule.min_gt_length
    pair = one_to_one(det, g, rule)
    matched = pair >= 0
    ignored = np.zeros(len(det), bool)
    ignored[matched] = ~counted[pair[matched]]
    tp_gt = np.zeros(len(g), bool)
    tp_gt[pair[matched & ~ignored]] = True
    det_len, det_cov = covered(det, g, rule)
    gt_len, gt_cov = covered(g, det, rule)
    c = DetectionCounts(
        images=1,
        detections=len(det),
        ignored=int(ignored.sum()),
        tp=int(tp_gt.sum()),
        gt=int(counted.sum()),
        det_length=float(det_len.sum()),
        det_length_covered=float(det_cov.sum()),
        gt_length=float(gt_len[counted].sum()),
        gt_length_covered=float(gt_cov[counted].sum()),
    )
    if gt_visible is not None:
        vis = np.asarray(gt_visible, bool).reshape(-1)
        if vis.shape != (len(g),):
            raise LineDetectionError(f"gt_visible: {vis.shape}, expected ({len(g)},), one flag per GT segment")
        v = vis & counted
        c.gt_visible, c.tp_visible = int(v.sum()), int((tp_gt & v).sum())
        c.gt_length_visible, c.gt_length_visible_covered = float(gt_len[v].sum()), float(gt_cov[v].sum())
    return c


# ----------------------------------------------------------------------------- sequences


Detector = Callable[[np.ndarray], Any]  # grayscale uint8 image -> Lines (or (N, 4) segments)


@dataclass
class Preview:
    """One image with its GT and every detector's segments, for the figure."""

    label: str
    image: np.ndarray
    gt: np.ndarray
    detections: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class DetectorScores:
    name: str
    conditions: dict[str, DetectionCounts] = field(default_factory=dict)
    overall: DetectionCounts = field(default_factory=DetectionCounts)
    ms: list[float] = field(default_factory=list)  # detector time per image

    def as_dict(self) -> dict[str, Any]:
        ms = np.asarray(self.ms, float)
        return {
            "conditions": {c: v.as_dict() for c, v in self.conditions.items()},
            "overall": self.overall.as_dict(),
            "ms_per_image_median": round(float(np.median(ms)), 2) if len(ms) else None,
        }


@dataclass
class EvalSequence:
    """A sequence to score and the condition its counts go to."""

    sequence: Sequence
    condition: str


def frame_indices(n: int, stride: int) -> list[int]:
    if stride < 1:
        raise LineDetectionError(f"stride: expected an integer >= 1, got {stride}")
    return list(range(0, n, stride))


def gt_of(seq: Sequence, i: int, camera: str) -> tuple[np.ndarray, np.ndarray | None]:
    """GT segments of frame ``i`` / ``camera`` and their visibility in this condition."""
    lines = seq.lines(i)
    k = CAMERAS.index(camera)
    contrast = seq.line_contrast(i, lines)
    vis = None if contrast is None else np.nan_to_num(contrast[k], nan=-1.0) >= VISIBLE_CONTRAST
    return lines[k].segments, vis


def evaluate_detectors(
    sequences: Iterable[EvalSequence],
    detectors: dict[str, Detector],
    *,
    stride: int = 1,
    cameras: tuple[str, ...] = ("left",),
    rule: DetectionRule | None = None,
    progress: bool = True,
    previews: int = 1,
) -> tuple[dict[str, DetectorScores], list[Preview]]:
    """Run every detector on every ``stride``-th frame of each sequence (each camera in
    ``cameras``) and score it against the GT. Returns the scores per detector and up to
    ``previews`` preview images per condition (frames spread over its first sequence)."""
    rule = rule or DetectionRule()
    seqs = list(sequences)
    bad = [c for c in cameras if c not in CAMERAS]
    if bad or not cameras:
        raise LineDetectionError(f"cameras: expected some of {list(CAMERAS)}, got {list(cameras)}")
    if not detectors:
        raise LineDetectionError("no line detectors to evaluate")
    scores = {n: DetectorScores(n) for n in detectors}
    shown: list[Preview] = []
    todo = [(s, i) for s in seqs for i in frame_indices(len(s.sequence), stride)]
    preview_at = _preview_frames(seqs, stride, previews)
    for es, i in tqdm(todo, desc="line detection", unit="frame", disable=not progress):
        for cam in cameras:
            image = es.sequence.image(cam, i)
            gt, vis = gt_of(es.sequence, i, cam)
            pv = None
            if cam == cameras[0] and (id(es), i) in preview_at:
                pv = Preview(f"{es.condition} {cam} {i:06d}", image, gt.astype(np.float32))
                shown.append(pv)
            for name, det in detectors.items():
                t0 = time.perf_counter()
                segs = _as_segments(det(image))
                scores[name].ms.append(1000 * (time.perf_counter() - t0))
                c = score_image(segs, gt, vis, rule)
                scores[name].conditions.setdefault(es.condition, DetectionCounts()).add(c)
                scores[name].overall.add(c)
                if pv is not None:
                    pv.detections[name] = segs.astype(np.float32)
    return scores, shown


def _preview_frames(seqs: list[EvalSequence], stride: int, n: int) -> set[tuple[int, int]]:
    """(id of the sequence, frame) of ``n`` frames spread over each condition's first sequence."""
    out: set[tuple[int, int]] = set()
    seen: set[str] = set()
    for es in seqs:
        if es.condition in seen or n <= 0:
            continue
        seen.add(es.condition)
        idx = frame_indices(len(es.sequence), stride)
        picks = np.linspace(0, len(idx) - 1, n + 2)[1:-1] if len(idx) > n else np.arange(len(idx))
        out |= {(id(es), idx[int(round(k))]) for k in picks}
    return out


def compare_to_reference(scores: dict[str, DetectorScores], reference: str = "lsd") -> dict[str, Any]:
    """Per detector other than ``reference``: its segment F1 and length F1 next to the
    reference's, per condition and overall, and ``beats_reference``: a higher segment F1
    in every condition and overall (the bar a learned detector must clear before it may
    replace LSD in Method 2)."""
    if reference not in scores:
        return {}
    ref = scores[reference]
    out: dict[str, Any] = {}
    for name, s in scores.items():
        if name == reference:
            continue
        rows = {}
        for cond, c in [*s.conditions.items(), ("overall", s.overall)]:
            r = ref.overall if cond == "overall" else ref.conditions.get(cond)
            f, rf = c.f1, None if r is None else r.f1
            rows[cond] = {
                "f1": f,
                "reference_f1": rf,
                "length_f1": c.length_f1,
                "reference_length_f1": None if r is None else r.length_f1,
                "better": f is not None and rf is not None and f > rf,
            }
        out[name] = {"reference": reference, "rows": rows, "beats_reference": all(v["better"] for v in rows.values())}
    return out
