"""SOLD2 labels of one image from exact GT segments: bounded junction clustering, counted
duplicates, optional SOLD2-like NMS, and L-CNN's ``_label.npz`` arrays.

All coordinates here are in the (H, W) training frame, integer = pixel centre.

Segment accounting (per label set; the invariant ``sum(dropped) + merged + kept ==
gt_segments`` holds by construction and is checked):

- ``dropped["outside"]``: nothing of the segment lies in the pixel-centre extent;
- ``dropped["short"]``: shorter than ``min_length_px`` after clipping;
- ``dropped["collapsed"]``: both ends fall into one junction cluster;
- ``merged``: another kept segment already joins the same junction pair (a duplicate:
  SOLD2's ``line_map`` can hold one line per pair);
- ``dropped["nms_cell"]`` / ``dropped["nms_topk"]``: an end junction was removed by the
  optional NMS (``nms = "cell"``);
- ``kept``: one ``line_map`` entry each.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import zoom
from scipy.spatial import cKDTree

MAX_MERGE_PX = 1.5  # cluster radius cap: no junction is farther than this from its endpoints
NMS_MODES = ("off", "cell")
DROP_REASONS = ("outside", "short", "collapsed", "nms_cell", "nms_topk")
LCNN_GRID = 128  # L-CNN label grid (SOLD2 multiplies junc by image_size / 128)
LCNN_MAX_LNEG_IDX = 4000  # L-CNN keeps the 4000 best negative index pairs ...
LCNN_MAX_LNEG = 2000  # ... and 2000 negative coordinate pairs


@dataclass
class LabelParams:
    min_length_px: float = 8.0
    merge_px: float = MAX_MERGE_PX
    nms: str = "off"
    nms_cell_px: int = 8
    max_junctions: int = 300


@dataclass
class LabelStats:
    gt_segments: int = 0
    dropped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(DROP_REASONS, 0))
    merged: int = 0
    kept: int = 0
    endpoints: int = 0  # endpoints of the segments that reached clustering
    junctions_before_nms: int = 0
    junctions: int = 0
    max_junction_dist_px: float = 0.0  # farthest endpoint from the junction representing it
    junctions_over_cap: int = 0  # clusters with an endpoint > MAX_MERGE_PX away (0 by construction)

    def add(self, other: "LabelStats") -> None:
        for k in (
            "gt_segments",
            "merged",
            "kept",
            "endpoints",
            "junctions_before_nms",
            "junctions",
            "junctions_over_cap",
        ):
            setattr(self, k, getattr(self, k) + getattr(other, k))
        for k, v in other.dropped.items():
            self.dropped[k] += v
        self.max_junction_dist_px = max(self.max_junction_dist_px, other.max_junction_dist_px)

    def check(self) -> None:
        total = sum(self.dropped.values()) + self.merged + self.kept
        if total != self.gt_segments:  # a bug, never a data problem
            raise AssertionError(
                f"segment accounting: dropped {self.dropped} + merged {self.merged} + "
                f"kept {self.kept} = {total} != gt_segments {self.gt_segments}"
            )

    def as_dict(self) -> dict:
        return {
            "gt_segments": self.gt_segments,
            "dropped": dict(self.dropped),
            "dropped_total": sum(self.dropped.values()),
            "merged": self.merged,
            "kept": self.kept,
            "endpoints": self.endpoints,
            "junctions_before_nms": self.junctions_before_nms,
            "junctions": self.junctions,
            "max_junction_dist_px": round(self.max_junction_dist_px, 6),
            f"junctions_over_{MAX_MERGE_PX:g}px": self.junctions_over_cap,
        }


@dataclass
class FrameLabels:
    """SOLD2 labels of one image, in the training frame. The lines are kept as index pairs
    (a suite export holds thousands of label sets; an (N, N) map each would not fit)."""

    junctions: np.ndarray  # (N, 2) float32 (row, col)
    pairs: np.ndarray  # (L, 2) int64 junction indices i < j, one row per line
    stats: LabelStats

    @property
    def num_lines(self) -> int:
        return len(self.pairs)

    @property
    def line_map(self) -> np.ndarray:
        """(N, N) int32 symmetric 0/1 adjacency with zero diagonal (SOLD2's ``line_map``)."""
        n = len(self.junctions)
        m = np.zeros((n, n), np.int32)
        m[self.pairs[:, 0], self.pairs[:, 1]] = 1
        m[self.pairs[:, 1], self.pairs[:, 0]] = 1
        return m

    def segments_rc(self) -> np.ndarray:
        """(L, 2, 2) junction pairs (row, col) of the lines."""
        return np.stack([self.junctions[self.pairs[:, 0]], self.junctions[self.pairs[:, 1]]], axis=1)


# ----------------------------------------------------------------------------- geometry


def clip_segments(seg_xy: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Clip (S, 2, 2) x, y segments to the pixel-centre box ``[0, W-1] x [0, H-1]`` along the
    segment (Liang-Barsky), so a clipped end still lies on the GT line. GT segments cut by
    the image border end at -0.5 / W-0.5: this moves such an end by <= 0.5 px along the line.
    Returns the clipped segments and the mask of segments with anything inside."""
    h, w = size
    p0, d = seg_xy[:, 0], seg_xy[:, 1] - seg_xy[:, 0]
    t0, t1 = np.zeros(len(seg_xy)), np.ones(len(seg_xy))
    lo, hi = np.array([0.0, 0.0]), np.array([w - 1.0, h - 1.0])
    for k in range(2):
        with np.errstate(divide="ignore", invalid="ignore"):
            ta, tb = (lo[k] - p0[:, k]) / d[:, k], (hi[k] - p0[:, k]) / d[:, k]
        flat = d[:, k] == 0
        inside_flat = (p0[:, k] >= lo[k]) & (p0[:, k] <= hi[k])
        t0 = np.where(flat, np.where(inside_flat, t0, 2.0), np.maximum(t0, np.minimum(ta, tb)))
        t1 = np.where(flat, np.where(inside_flat, t1, -1.0), np.minimum(t1, np.maximum(ta, tb)))
    ok = t0 <= t1
    out = np.stack([p0 + t0[:, None] * d, p0 + t1[:, None] * d], axis=1)
    # Round-off of the parametric form must not leave a point a hair outside the box.
    out = np.clip(out, lo, hi)
    return out, ok


def cluster_endpoints(pts: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounded greedy clustering: ``(labels (P,), centres (K, 2))``.

    Seeds are taken densest first (most neighbours within ``radius``, then index); a point
    joins the cluster of the first seed within ``radius`` of it. Membership is tested
    against the seed, never against other members, so clusters cannot chain: every member
    is within ``radius`` of its seed. The centre is the members' mean when that mean is
    also within ``radius`` of every member, else the seed itself.
    """
    n = len(pts)
    labels = np.full(n, -1, np.int64)
    if n == 0:
        return labels, np.zeros((0, 2))
    nbrs = cKDTree(pts).query_ball_point(pts, radius)
    order = sorted(range(n), key=lambda i: (-len(nbrs[i]), i))
    centres: list[np.ndarray] = []
    for i in order:
        if labels[i] >= 0:
            continue
        members = [j for j in nbrs[i] if labels[j] < 0]
        labels[members] = len(centres)
        mean = pts[members].mean(axis=0)
        bounded = np.linalg.norm(pts[members] - mean, axis=1).max() <= radius
        centres.append(mean if bounded else pts[i])
    return labels, np.asarray(centres, np.float64)


# ----------------------------------------------------------------------------- labels


def segments_to_labels(
    segments_xy: np.ndarray, size: tuple[int, int], params: LabelParams | None = None
) -> FrameLabels:
    """Segments (S, 4) x1 y1 x2 y2 already in the (H, W) training frame -> SOLD2 labels."""
    p = params or LabelParams()
    st = LabelStats(gt_segments=len(segments_xy))
    seg = np.asarray(segments_xy, np.float64).reshape(-1, 2, 2)
    seg, inside = clip_segments(seg, size)
    st.dropped["outside"] = int((~inside).sum())
    seg = seg[inside]
    long_enough = np.linalg.norm(seg[:, 0] - seg[:, 1], axis=1) >= p.min_length_px
    st.dropped["short"] = int((~long_enough).sum())
    seg = seg[long_enough]
    pts = seg.reshape(-1, 2)
    st.endpoints = len(pts)
    comp, centres = cluster_endpoints(pts, p.merge_px)
    pairs = _unique_pairs(comp.reshape(-1, 2), st)
    if len(pts):
        dist = np.linalg.norm(pts - centres[comp], axis=1)
        st.max_junction_dist_px = float(dist.max())
        worst = np.zeros(len(centres))
        np.maximum.at(worst, comp, dist)
        st.junctions_over_cap = int((worst > MAX_MERGE_PX).sum())
    used = np.unique(pairs)
    st.junctions_before_nms = len(used)
    if p.nms == "cell":
        pairs = _nms(pairs, centres, size, p, st)
    return _assemble(pairs, centres, st)


def _unique_pairs(ends: np.ndarray, st: LabelStats) -> np.ndarray:
    """Cluster index pairs (L, 2) sorted within a pair; collapsed and duplicate segments
    are counted, not silently lost."""
    collapsed = ends[:, 0] == ends[:, 1]
    st.dropped["collapsed"] = int(collapsed.sum())
    e = np.sort(ends[~collapsed], axis=1)
    uniq = np.unique(e, axis=0) if len(e) else e.reshape(0, 2)
    st.merged = len(e) - len(uniq)
    return uniq


def _nms(pairs: np.ndarray, centres: np.ndarray, size: tuple[int, int], p: LabelParams, st: LabelStats) -> np.ndarray:
    """SOLD2-like junction set: one junction per ``nms_cell_px`` cell of the rounded pixel
    (SOLD2's junction loss has one label per 8x8 cell), then at most ``max_junctions``.
    Without detector scores, a junction ranks by its degree, then by the total length of
    its lines. A removed junction drops its lines: moving them onto the cell's survivor
    would put ends up to ~11 px off the GT."""
    used = np.unique(pairs)
    deg = np.bincount(pairs.ravel(), minlength=len(centres)).astype(np.float64)
    length = np.zeros(len(centres))
    ln = np.linalg.norm(centres[pairs[:, 0]] - centres[pairs[:, 1]], axis=1)
    np.add.at(length, pairs[:, 0], ln)
    np.add.at(length, pairs[:, 1], ln)
    rank = sorted(used.tolist(), key=lambda j: (-deg[j], -length[j], j))
    h, w = size
    rc = np.clip(np.round(centres[:, ::-1]), 0, [h - 1, w - 1]).astype(np.int64) // p.nms_cell_px
    seen, cell_keep = set(), []
    for j in rank:
        cell = (rc[j, 0], rc[j, 1])
        if cell not in seen:
            seen.add(cell)
            cell_keep.append(j)
    pairs = _drop_lines(pairs, set(cell_keep), st, "nms_cell")
    alive = set(np.unique(pairs).tolist())
    top = [j for j in cell_keep if j in alive][: p.max_junctions]
    return _drop_lines(pairs, set(top), st, "nms_topk")


def _drop_lines(pairs: np.ndarray, keep: set[int], st: LabelStats, reason: str) -> np.ndarray:
    ok = np.array([a in keep and b in keep for a, b in pairs.tolist()], bool).reshape(-1)
    st.dropped[reason] += int((~ok).sum())
    return pairs[ok]


def _assemble(pairs: np.ndarray, centres: np.ndarray, st: LabelStats) -> FrameLabels:
    used = np.unique(pairs)  # junctions without a line are not labelled
    remap = np.full(len(centres), -1, np.int64)
    remap[used] = np.arange(len(used))
    out = np.sort(remap[pairs].reshape(-1, 2), axis=1)
    st.kept, st.junctions = len(out), len(used)
    st.check()
    junctions = centres[used][:, ::-1].astype(np.float32).reshape(-1, 2)  # (x, y) -> (row, col)
    return FrameLabels(junctions, out, st)


# ----------------------------------------------------------------------------- L-CNN npz


def _wu_pixels(p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Anti-aliased (Wu) rasterisation of M segments between integer (row, col) points at
    once: returns (seg index, rows, cols, weights) of the pixels with weight > 0. Each step
    along the major axis splits its weight between the two pixels bracketing the line."""
    d = (p1 - p0).astype(np.float64)
    n = np.abs(d).max(axis=1)
    steps = np.divide(d, n[:, None], out=np.zeros_like(d), where=n[:, None] > 0)
    t = np.arange(int(n.max()) + 1 if len(n) else 0)
    valid = t[None, :] <= n[:, None]
    pos = p0[:, None, :] + t[None, :, None] * steps[:, None, :]  # (M, T, 2)
    base = np.floor(pos)
    frac = (pos - base).sum(-1)  # the major coordinate is an integer: only the minor is fractional
    nxt = base + (pos - base > 0)
    seg = np.broadcast_to(np.arange(len(p0))[:, None], valid.shape)
    out = []
    for px, wgt in ((base, 1.0 - frac), (nxt, frac)):
        m = valid & (wgt > 0)
        out.append((seg[m], px[m][:, 0].astype(np.int64), px[m][:, 1].astype(np.int64), wgt[m]))
    return tuple(np.concatenate(v) for v in zip(*out))  # type: ignore[return-value]


def lcnn_label(lab: FrameLabels, size: tuple[int, int]) -> dict[str, np.ndarray]:
    """L-CNN's ``_label.npz`` arrays (the Wireframe class reads them next to every image,
    and uses ``junc`` / ``Lpos`` / ``Lneg`` when ``gt_source`` is "official") from our labels.

    ``junc`` (Na, 3) float32 is (row, col, 0) scaled to the 128 grid, so SOLD2's
    ``junc * image_size / 128`` gives back our junctions exactly; ``jmap``, ``joff``,
    ``lmap`` are L-CNN's heat maps on that grid; ``Lneg`` lists the non-line junction pairs
    ranked by their overlap with the half-resolution line map, as L-CNN's preprocessing
    does (its ``line_aa`` weights replaced by the Wu weights of :func:`_wu_pixels`).
    """
    h, w = size
    g = LCNN_GRID
    junc = np.zeros((len(lab.junctions), 3), np.float32)
    junc[:, 0] = lab.junctions[:, 0] * (g / h)
    junc[:, 1] = lab.junctions[:, 1] * (g / w)
    cell = junc[:, :2].astype(np.int64)  # L-CNN's int() truncation
    jmap = np.zeros((1, g, g), np.float32)
    joff = np.zeros((1, 2, g, g), np.float32)
    jmap[0, cell[:, 0], cell[:, 1]] = 1.0
    # Mixed basic/advanced indexing puts the junction axis first: (Na, 2) on the right.
    joff[0, :, cell[:, 0], cell[:, 1]] = junc[:, :2] - cell - 0.5
    pos = lab.pairs
    lmap = np.zeros((g, g), np.float32)
    if len(pos):
        _, r, c, v = _wu_pixels(cell[pos[:, 0]], cell[pos[:, 1]])
        np.maximum.at(lmap, (r, c), v.astype(np.float32))
    neg, score = _negatives(junc, pos, zoom(lmap, [0.5, 0.5]))
    order = np.argsort(-score, kind="stable")
    neg = neg[order]
    return {
        "aspect_ratio": np.float64(w / h),
        "jmap": jmap,
        "joff": joff,
        "lmap": lmap,
        "junc": junc,
        "Lpos": pos.astype(np.int64).reshape(-1, 2),
        "Lneg": neg[:LCNN_MAX_LNEG_IDX].astype(np.int64).reshape(-1, 2),
        "lpos": junc[pos].astype(np.float32).reshape(-1, 2, 3),
        "lneg": junc[neg[:LCNN_MAX_LNEG]].astype(np.float32).reshape(-1, 2, 3),
    }


def _negatives(junc: np.ndarray, pos: np.ndarray, llmap: np.ndarray, chunk: int = 1 << 21):
    """Every junction pair that is not a line, with L-CNN's score: the mean over the pair's
    pixels on the half grid of min(pixel weight, half-resolution line map). Dense per chunk
    of similar lengths (no per-pixel compaction): a 500-junction frame has 125k pairs."""
    n = len(junc)
    i0, i1 = np.triu_indices(n, 1)  # the order of itertools.combinations
    is_line = np.zeros((n, n), bool)
    is_line[pos[:, 0], pos[:, 1]] = True
    keep = ~is_line[i0, i1]
    neg = np.stack([i0[keep], i1[keep]], axis=1).astype(np.int64)
    half = (junc[:, :2] / 2).astype(np.int64)
    p0, d = half[neg[:, 0]].astype(np.float64), (half[neg[:, 1]] - half[neg[:, 0]]).astype(np.float64)
    steps_n = np.abs(d).max(axis=1) if len(neg) else np.zeros(0)
    score = np.zeros(len(neg))
    order = np.argsort(steps_n, kind="stable")
    s = 0
    while s < len(order):
        e = s + max(1, chunk // (int(steps_n[order[-1]]) + 1))
        idx = order[s:e]
        score[idx] = _pair_scores(p0[idx], d[idx], steps_n[idx], llmap)
        s = e
    return neg, score


def _pair_scores(p0: np.ndarray, d: np.ndarray, n: np.ndarray, llmap: np.ndarray) -> np.ndarray:
    t = np.arange(int(n.max()) + 1, dtype=np.float64)
    steps = np.divide(d, n[:, None], out=np.zeros_like(d), where=n[:, None] > 0)
    pos = p0[:, None, :] + t[None, :, None] * steps[:, None, :]
    base = np.floor(pos)
    fr = pos - base
    frac = fr[..., 0] + fr[..., 1]  # the major coordinate is an integer
    hi = np.array(llmap.shape) - 1  # padding steps past the end read a clipped pixel, weight 0
    bi = np.minimum(base.astype(np.int64), hi)
    ni = np.minimum(bi + (fr > 0), hi)
    flat = llmap.ravel().astype(np.float64)
    valid = t[None, :] <= n[:, None]
    wa = (1.0 - frac) * valid
    wb = frac * valid
    va = np.minimum(wa, flat[bi[..., 0] * llmap.shape[1] + bi[..., 1]])
    vb = np.minimum(wb, flat[ni[..., 0] * llmap.shape[1] + ni[..., 1]])
    cnt = np.count_nonzero(wa > 0, axis=1) + np.count_nonzero(wb > 0, axis=1)
    # llmap (a cubic zoom) can be slightly negative: min() with a zero weight must count 0.
    va[wa <= 0] = 0.0
    vb[wb <= 0] = 0.0
    return (va.sum(1) + vb.sum(1)) / np.maximum(cnt, 1)
