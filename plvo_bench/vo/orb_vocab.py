"""Train an ORB bag-of-words vocabulary in the ORB-SLAM ``ORBvoc.txt`` text format.

ORB-SLAM3 needs a DBoW2 vocabulary, none ships with ``pyorbslam3`` and the stock
``ORBvoc.txt`` cannot be downloaded offline. This module builds one from our own
rendered frames: ORB descriptors (OpenCV, ORB-SLAM's extractor settings) -> a
hierarchical k-majority tree (k-means with Hamming distance and bitwise-majority
centres, the DBoW2 way) -> idf word weights from the training images.

Text format (what ORB-SLAM's ``loadFromTextFile`` parses):

* line 1: ``k L scoring weighting`` (we write scoring 0 = L1 norm, weighting 0 = tf-idf,
  like the stock file);
* then one line per node except the root, node ids counting up from 1 in file order:
  ``parent_id is_leaf b0 b1 ... b31 weight`` (32 descriptor bytes as integers; weight is
  the (smoothed, > 0) idf for leaves (words) and 0 for inner nodes). A parent always precedes its
  children (we write breadth first).
* **no trailing newline**: the loader reads ``while(!eof) getline``, so a final newline
  would add one bogus node.

A vocabulary trained here is *not* the stock ORBvoc.txt; results must say so.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable

import cv2
import numpy as np

from ..atomic import write_text
from ..errors import PlvoError

FORMAT_VERSION = 2  # bump when the training algorithm changes: it is part of the cache key
DESC_BYTES = 32  # ORB descriptors are 256 bits
SCORING_L1, WEIGHTING_TF_IDF = 0, 0


class VocabularyError(PlvoError):
    pass


@dataclass(frozen=True)
class VocabConfig:
    k: int = 10  # branching factor
    levels: int = 2  # tree depth L: up to k**L words
    seed: int = 0
    max_features_per_image: int = 1000
    # ORB-SLAM's extractor settings (ORBextractor.* in its settings files)
    scale_factor: float = 1.2
    n_levels: int = 8
    fast_threshold: int = 20
    max_descriptors: int = 200_000  # seeded subsample above this, keeps k-means memory bounded
    max_iter: int = 20

    def validate(self) -> None:
        # ORB-SLAM's loader rejects k > 20 and L outside 1..10
        if not 2 <= self.k <= 20:
            raise VocabularyError(f"vocabulary k: expected 2..20 (ORB-SLAM's loader limit), got {self.k}")
        if not 1 <= self.levels <= 10:
            raise VocabularyError(f"vocabulary levels: expected 1..10, got {self.levels}")
        if self.max_features_per_image < 1:
            raise VocabularyError(
                f"vocabulary max_features_per_image: expected >= 1, got {self.max_features_per_image}"
            )


# ----------------------------------------------------------------------------- descriptors


def orb_descriptors(image: np.ndarray, cfg: VocabConfig) -> np.ndarray:
    """(M, 32) uint8 ORB descriptors of one grayscale uint8 image."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.dtype != np.uint8:
        raise VocabularyError(f"vocabulary training image: expected uint8, got {img.dtype}")
    orb = cv2.ORB_create(
        nfeatures=cfg.max_features_per_image,
        scaleFactor=cfg.scale_factor,
        nlevels=cfg.n_levels,
        fastThreshold=cfg.fast_threshold,
    )
    _, desc = orb.detectAndCompute(img, None)
    return np.zeros((0, DESC_BYTES), np.uint8) if desc is None else desc


def _bits(desc: np.ndarray) -> np.ndarray:
    return np.unpackbits(desc, axis=1).astype(np.float32)  # (N, 256) of 0/1


def _hamming(bits: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(N, K) Hamming distances between 0/1 bit rows: |a| + |c| - 2 a.c (exact in float32)."""
    return bits.sum(1, keepdims=True) + centres.sum(1)[None, :] - 2.0 * (bits @ centres.T)


# ----------------------------------------------------------------------------- k-majority


def _seed_centres(bits: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding under Hamming distance (as DBoW2 does)."""
    n = len(bits)
    idx = [int(rng.integers(n))]
    d2 = _hamming(bits, bits[idx[0]][None])[:, 0] ** 2
    for _ in range(1, k):
        total = d2.sum()
        if total <= 0:  # every remaining point equals a centre
            break
        nxt = int(rng.choice(n, p=d2 / total))
        idx.append(nxt)
        d2 = np.minimum(d2, _hamming(bits, bits[nxt][None])[:, 0] ** 2)
    return bits[idx].copy()


def _k_majority(bits: np.ndarray, k: int, rng: np.random.Generator, max_iter: int):
    """Cluster 0/1 rows into <= k groups: returns (centres (K, 256) 0/1, labels (N,))."""
    centres = _seed_centres(bits, k, rng)
    labels = None
    for _ in range(max_iter):
        new = np.argmin(_hamming(bits, centres), axis=1)
        if labels is not None and np.array_equal(new, labels):
            break
        labels = new
        # bitwise majority of the members; ties go to 0 like DBoW2's FORB::meanValue
        for c in range(len(centres)):
            members = bits[labels == c]
            if len(members):
                centres[c] = (members.mean(0) > 0.5).astype(np.float32)
    keep = np.unique(labels)  # drop clusters that ended up empty
    remap = np.full(len(centres), -1)
    remap[keep] = np.arange(len(keep))
    return centres[keep], remap[labels]


@dataclass
class Node:
    parent: int
    bits: np.ndarray  # (256,) 0/1
    children: list[int]
    weight: float = 0.0

    @property
    def is_leaf(self) -> bool:
        return not self.children


def build_tree(desc: np.ndarray, cfg: VocabConfig) -> list[Node]:
    """Hierarchical k-majority tree, nodes in breadth-first order (node 0 = root)."""
    rng = np.random.default_rng(cfg.seed)
    bits = _bits(desc)
    nodes = [Node(-1, np.zeros(DESC_BYTES * 8, np.float32), [])]
    queue = [(0, np.arange(len(bits)), 0)]  # (node id, member rows, depth)
    head = 0
    while head < len(queue):  # breadth first: a parent's id is always below its children's
        nid, rows, depth = queue[head]
        head += 1
        sub = bits[rows]
        if len(sub) <= cfg.k:  # too few to cluster: each descriptor becomes a child (DBoW2)
            centres, labels = sub.copy(), np.arange(len(sub))
        else:
            centres, labels = _k_majority(sub, cfg.k, rng, cfg.max_iter)
        for c in range(len(centres)):
            cid = len(nodes)
            nodes.append(Node(nid, centres[c], []))
            nodes[nid].children.append(cid)
            members = rows[labels == c]
            if depth + 1 < cfg.levels and len(members) > 1:
                queue.append((cid, members, depth + 1))
    return nodes


def descend(nodes: list[Node], bits: np.ndarray) -> np.ndarray:
    """Leaf node id of each descriptor, descending greedily like DBoW2's transform()."""
    out = np.zeros(len(bits), np.int64)
    stack = [(0, np.arange(len(bits)))]
    while stack:
        nid, rows = stack.pop()
        ch = nodes[nid].children
        if not ch:
            out[rows] = nid
            continue
        d = _hamming(bits[rows], np.stack([nodes[c].bits for c in ch]))
        best = np.argmin(d, axis=1)
        for j, c in enumerate(ch):
            sel = rows[best == j]
            if len(sel):
                stack.append((c, sel))
    return out


def set_idf_weights(nodes: list[Node], per_image_desc: list[np.ndarray]) -> None:
    """Smoothed idf: word weight = ln((N_images + 1) / max(N_images_with_word, 1)); inner nodes 0.

    Why smoothed: DBoW2's plain ln(N / N_i) is 0 for a word seen in every training image,
    and DBoW2's transform() drops features whose word weight is 0 from the feature vector.
    With a small vocabulary (100-1000 words) most words occur in every image, so ORB-SLAM's
    bag-of-words matching (TrackReferenceKeyFrame) then finds no matches and tracking is
    lost every other frame (measured). The +1 keeps every weight strictly positive.
    """
    n_docs = len(per_image_desc)
    counts: dict[int, int] = {}
    for desc in per_image_desc:
        if len(desc):
            for leaf in np.unique(descend(nodes, _bits(desc))):
                counts[int(leaf)] = counts.get(int(leaf), 0) + 1
    for i, node in enumerate(nodes):
        if node.is_leaf:
            node.weight = float(np.log((n_docs + 1) / max(counts.get(i, 0), 1)))


# ----------------------------------------------------------------------------- text format


def format_vocabulary(nodes: list[Node], cfg: VocabConfig) -> str:
    lines = [f"{cfg.k} {cfg.levels}  {SCORING_L1} {WEIGHTING_TF_IDF}"]
    for node in nodes[1:]:
        desc = np.packbits(node.bits.astype(np.uint8))
        lines.append(f"{node.parent} {int(node.is_leaf)} {' '.join(map(str, desc.tolist()))} {node.weight:.17g}")
    return "\n".join(lines)  # no trailing newline: see module docstring


@dataclass
class ParsedVocabulary:
    k: int
    levels: int
    scoring: int
    weighting: int
    parents: np.ndarray  # (n_nodes,) parent id of nodes 1..n (index 0 = node 1)
    is_leaf: np.ndarray  # (n_nodes,) bool
    descriptors: np.ndarray  # (n_nodes, 32) uint8
    weights: np.ndarray  # (n_nodes,)

    @property
    def n_words(self) -> int:
        return int(self.is_leaf.sum())


def parse_vocabulary(path: str | os.PathLike) -> ParsedVocabulary:
    """Read an ORBvoc.txt-format file with the same checks as ORB-SLAM's loader (and stricter)."""
    path = Path(path)
    text = path.read_text()
    if text.endswith("\n"):
        raise VocabularyError(f"{path}: ends with a newline (ORB-SLAM would read a bogus node)")
    rows = text.split("\n")
    head = rows[0].split()
    if len(head) != 4:
        raise VocabularyError(f"{path}: line 1: expected 'k L scoring weighting', got {rows[0]!r}")
    k, levels, scoring, weighting = map(int, head)
    if not (0 <= k <= 20 and 1 <= levels <= 10 and 0 <= scoring <= 5 and 0 <= weighting <= 3):
        raise VocabularyError(f"{path}: line 1: values outside ORB-SLAM's accepted ranges: {rows[0]!r}")
    parents, leaf, descs, weights = [], [], [], []
    for ln, row in enumerate(rows[1:], start=2):
        f = row.split()
        if len(f) != 3 + DESC_BYTES:
            raise VocabularyError(f"{path}: line {ln}: expected {3 + DESC_BYTES} fields, got {len(f)}")
        parent = int(f[0])
        if not 0 <= parent < ln - 1:  # the node on this line has id ln - 1
            raise VocabularyError(f"{path}: line {ln}: parent {parent} does not precede node {ln - 1}")
        if parent > 0 and leaf[parent - 1]:
            raise VocabularyError(f"{path}: line {ln}: parent {parent} is marked as a leaf")
        parents.append(parent)
        leaf.append(f[1] == "1")
        descs.append([int(x) for x in f[2 : 2 + DESC_BYTES]])
        weights.append(float(f[-1]))
    descriptors = np.asarray(descs, dtype=np.int64)
    if descriptors.size and (descriptors.min() < 0 or descriptors.max() > 255):
        raise VocabularyError(f"{path}: descriptor bytes outside 0..255")
    return ParsedVocabulary(
        k,
        levels,
        scoring,
        weighting,
        np.asarray(parents, np.int64),
        np.asarray(leaf, bool),
        descriptors.astype(np.uint8).reshape(-1, DESC_BYTES),
        np.asarray(weights, np.float64),
    )


# ----------------------------------------------------------------------------- public API


def default_cache_dir() -> Path:
    root = os.environ.get("PLVO_BENCH_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "plvo-bench"
    )
    return Path(root) / "orbvocab"


def vocab_info(path: str | os.PathLike) -> dict:
    """The sidecar JSON written next to a trained vocabulary (params, hash, timings)."""
    side = Path(path).with_suffix(".json")
    return json.loads(side.read_text()) if side.exists() else {}


def train_vocabulary(
    images: Iterable[np.ndarray],
    *,
    k: int = 10,
    levels: int = 2,
    seed: int = 0,
    max_features_per_image: int = 1000,
    out_path: str | os.PathLike | None = None,
    cache_dir: str | os.PathLike | None = None,
    progress=None,
) -> Path:
    """Train (or fetch from the cache) an ORBvoc.txt-format vocabulary; returns its path.

    The cache key is a SHA-256 over the settings and the bytes of every training image,
    so the same images and settings never train twice. With ``out_path`` the file is also
    written there (atomically); otherwise the cached file's path is returned.
    ``progress``: optional callable(n) called once per image consumed (e.g. tqdm.update).
    """
    cfg = VocabConfig(k=k, levels=levels, seed=seed, max_features_per_image=max_features_per_image)
    cfg.validate()
    h = hashlib.sha256(json.dumps({"v": FORMAT_VERSION, **asdict(cfg)}, sort_keys=True).encode())
    per_image = []
    t0 = time.perf_counter()
    for img in images:
        img = np.ascontiguousarray(img)
        h.update(str(img.shape).encode())
        h.update(img.tobytes())
        per_image.append(orb_descriptors(img, cfg))
        if progress is not None:
            progress(1)
    t_extract = time.perf_counter() - t0
    key = h.hexdigest()[:16]
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cached = cache / f"orbvoc_k{k}_L{levels}_{key}.txt"
    if not cached.exists():
        if not per_image:
            raise VocabularyError("vocabulary training: no images given")
        desc = np.concatenate(per_image)
        if len(desc) < k:
            raise VocabularyError(
                f"vocabulary training: only {len(desc)} ORB descriptors in {len(per_image)} images "
                f"(need >= k={k}); the images are too dark/flat"
            )
        if len(desc) > cfg.max_descriptors:
            sub = np.random.default_rng(cfg.seed).choice(len(desc), cfg.max_descriptors, replace=False)
            desc = desc[np.sort(sub)]
        t1 = time.perf_counter()
        nodes = build_tree(desc, cfg)
        set_idf_weights(nodes, per_image)
        text = format_vocabulary(nodes, cfg)
        info = {
            "key": key,
            "format_version": FORMAT_VERSION,
            **asdict(cfg),
            "n_images": len(per_image),
            "n_descriptors": int(len(desc)),
            "n_nodes": len(nodes) - 1,
            "n_words": sum(n.is_leaf for n in nodes),
            "sha256": hashlib.sha256(text.encode()).hexdigest(),
            "extract_s": round(t_extract, 3),
            "train_s": round(time.perf_counter() - t1, 3),
            "note": "trained by plvo-bench orb-vocab (NOT the stock ORBvoc.txt)",
        }
        write_text(cached.with_suffix(".json"), json.dumps(info, indent=1))
        write_text(cached, text)  # last: its existence marks a complete cache entry
    if out_path is None:
        return cached
    out = Path(out_path)
    write_text(out, cached.read_text())
    write_text(out.with_suffix(".json"), cached.with_suffix(".json").read_text())
    return out
