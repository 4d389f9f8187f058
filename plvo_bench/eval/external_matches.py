"""Matches written by outside systems, scored with the leaderboard's GT rules.

File format ``plvo-matches-1``: one ``.npz`` per (system, sequence, kind), with

- ``format``: the string ``"plvo-matches-1"``;
- ``kind``: ``"points"`` or ``"lines"``;
- ``pairs``: (P, 2) int, the frame indices ``(i, j)`` of each pair of **left** images;
- per pair ``k`` (0 .. P-1): ``f0_<k>`` / ``f1_<k>`` the features of image i / j, (N, 2) keypoints
  ``x y`` or (N, 4) segments ``x1 y1 x2 y2`` in pixels (pixel centres as in
  :mod:`plvo_bench.conventions`), and ``matches_<k>`` (M, 2) int indices ``(into f0, into f1)``;
  optional ``scores_<k>`` (M,) finite float, higher = more confident (ranks the matches for the
  PR curve and AP; a row whose files lack them gets AP '-');
- optional ``sequence``: the sequence's identity (:func:`plvo_bench.dataset.identity.sequence_identity`);
  when present the file is scored only on that sequence.

Scoring is the leaderboard's (:mod:`plvo_bench.eval.leaderboard`, rules of
:mod:`plvo_bench.eval.matching`): points against the GT reprojection (3 px; keypoints of moving
objects or without a valid reprojection are ignored), lines against GT line ids (3 px, 5 deg, 50 %
overlap) with the recall over visible lines. An external system gets no GT mask: where the
built-in rows drop detections on moving objects before matching, its features are scored as
given. It reports no timing (``time_ms_median`` null). :func:`write_matches` writes the format
(the leaderboard uses it to export a built-in row's matches).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_path
from ..dataset.writer import sha256_file
from ..errors import PlvoError
from ..gt.visibility import is_visible
from . import line_errors as le
from . import matching as mt
from .leaderboard import MatcherScores, pair_point_gt
from .pose_auc import relative_gt

FORMAT = "plvo-matches-1"
KINDS = ("points", "lines")
WIDTH = {"points": 2, "lines": 4}


class ExternalMatchesError(PlvoError):
    pass


@dataclass(frozen=True)
class PairMatches:
    i: int
    j: int
    f0: np.ndarray
    f1: np.ndarray
    matches: np.ndarray
    scores: np.ndarray | None = None  # (M,) per match, higher = more confident


@dataclass(frozen=True)
class MatchesFile:
    path: Path
    kind: str
    sequence: str | None
    pairs: dict[tuple[int, int], PairMatches]
    sha256: str

    def source(self) -> dict:
        return {"file": str(self.path.resolve()), "sha256": self.sha256, "sequence": self.sequence}


def write_matches(path: str | Path, kind: str, pairs: Sequence[PairMatches], sequence: str | None = None) -> Path:
    """Write ``pairs`` in the ``plvo-matches-1`` format (atomically)."""
    if kind not in KINDS:
        raise ExternalMatchesError(f"kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    arrays: dict[str, Any] = {"format": np.array(FORMAT), "kind": np.array(kind)}
    arrays["pairs"] = np.array([(p.i, p.j) for p in pairs], np.int64).reshape(-1, 2)
    if sequence is not None:
        arrays["sequence"] = np.array(sequence)
    for k, p in enumerate(pairs):
        arrays[f"f0_{k}"] = np.asarray(p.f0, np.float64).reshape(-1, WIDTH[kind])
        arrays[f"f1_{k}"] = np.asarray(p.f1, np.float64).reshape(-1, WIDTH[kind])
        arrays[f"matches_{k}"] = np.asarray(p.matches, np.int64).reshape(-1, 2)
        if p.scores is not None:
            arrays[f"scores_{k}"] = np.asarray(p.scores, np.float64).reshape(-1)
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return path


def _text(z: Any, key: str, path: Path) -> str:
    if key not in z or z[key].ndim != 0 or z[key].dtype.kind not in "US":
        raise ExternalMatchesError(f"{path}: key '{key}': expected a string")
    return str(z[key][()])


def _array(z: Any, key: str, path: Path, width: int, n: int | None = None) -> np.ndarray:
    if key not in z:
        raise ExternalMatchesError(f"{path}: no key '{key}' (format {FORMAT}: see plvo_bench/eval/external_matches.py)")
    a = np.asarray(z[key])
    if a.size == 0:
        a = a.reshape(0, width)
    if a.ndim != 2 or a.shape[1] != width or a.dtype.kind not in "iuf" or not np.all(np.isfinite(a)):
        raise ExternalMatchesError(
            f"{path}: key '{key}': expected a finite (N, {width}) array, got {a.shape} {a.dtype}"
        )
    return a


def _scores(z: Any, k: int, path: Path, n: int) -> np.ndarray | None:
    key = f"scores_{k}"
    if key not in z:
        return None
    a = np.asarray(z[key])
    if a.shape != (n,) or a.dtype.kind not in "iuf" or not np.all(np.isfinite(a)):
        raise ExternalMatchesError(
            f"{path}: key '{key}': expected {n} finite scores (one per match), got {a.shape} {a.dtype}"
        )
    return a.astype(np.float64)


def read_matches(path: str | Path) -> MatchesFile:
    """Read and validate one matches file (one clear line naming the file and key on error)."""
    path = Path(path)
    if not path.is_file():
        raise ExternalMatchesError(f"{path}: matches file not found")
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ExternalMatchesError(f"{path}: not an .npz file ({e})") from None
    with z:
        if _text(z, "format", path) != FORMAT:
            raise ExternalMatchesError(f"{path}: key 'format': expected {FORMAT!r}, got {_text(z, 'format', path)!r}")
        kind = _text(z, "kind", path)
        if kind not in KINDS:
            raise ExternalMatchesError(f"{path}: key 'kind': expected one of {', '.join(KINDS)}, got {kind!r}")
        seq = _text(z, "sequence", path) if "sequence" in z else None
        plan = _array(z, "pairs", path, 2).astype(np.int64)
        pairs: dict[tuple[int, int], PairMatches] = {}
        for k, (i, j) in enumerate(plan.tolist()):
            f0, f1 = (_array(z, f"f{c}_{k}", path, WIDTH[kind]).astype(np.float64) for c in (0, 1))
            m = _array(z, f"matches_{k}", path, 2)
            if m.dtype.kind == "f" and not np.all(m == np.round(m)):
                raise ExternalMatchesError(f"{path}: key 'matches_{k}': expected integer indices")
            m = m.astype(np.int64)
            if len(m) and (m.min() < 0 or m[:, 0].max() >= len(f0) or m[:, 1].max() >= len(f1)):
                raise ExternalMatchesError(
                    f"{path}: key 'matches_{k}': index outside f0_{k} ({len(f0)}) / f1_{k} ({len(f1)})"
                )
            if (i, j) in pairs:
                raise ExternalMatchesError(f"{path}: key 'pairs': pair ({i}, {j}) given twice")
            pairs[(i, j)] = PairMatches(i, j, f0, f1, m, _scores(z, k, path, len(m)))
    return MatchesFile(path, kind, seq, pairs, sha256_file(path))


def _point_stats(seq: Any, p: PairMatches, acc: MatcherScores) -> None:
    dyn = seq.dynamic_mask(seq.instance("left", p.i))
    gt = pair_point_gt(
        p.f0,
        seq.depth("left", p.i),
        seq.poses_left[p.i],
        dyn,
        seq.intrinsics,
        seq.depth("left", p.j),
        seq.poses_left[p.j],
    )
    pose = (seq.intrinsics.K, relative_gt(seq.poses_left[p.i], seq.poses_left[p.j]))  # pose AUC as built-in rows
    acc.add_points(p.f0, p.f1, p.matches, gt, None, scores=p.scores, pose=pose)


def _line_labels(seq: Any, i: int, segments: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, le.SegmentGT]:
    """(GT line id, visible or None, 3D GT) of each segment of left image ``i`` (as the leaderboard)."""
    gt_lines, gt_right = seq.lines(i)
    contrast = seq.line_contrast(i, (gt_lines, gt_right))
    sg = le.segment_gt(segments, gt_lines.segments, gt_lines.line_id, gt_lines.endpoints3d)
    ids = mt.segment_line_ids(sg.seg_idx, gt_lines.line_id)
    vis = None if contrast is None else mt.detection_visibility(sg.seg_idx, is_visible(contrast[0]))
    return ids, vis, sg


def score_file(f: MatchesFile, seq: Any, plan: Sequence[tuple[int, int]]) -> MatcherScores:
    """Scores of the file's matches on the pairs ``plan`` of ``seq`` (every one must be in the file)."""
    missing = [p for p in plan if tuple(p) not in f.pairs]
    if missing:
        raise ExternalMatchesError(
            f"{f.path}: no matches for pair {missing[0]} of the leaderboard's {len(plan)} pairs "
            f"({len(missing)} missing); write every pair (i, i + gap) it scores"
        )
    n = len(seq)
    acc = MatcherScores()
    for i, j in plan:
        p = f.pairs[(i, j)]
        if not (0 <= p.i < n and 0 <= p.j < n):
            raise ExternalMatchesError(f"{f.path}: pair ({p.i}, {p.j}) outside the sequence's {n} frames")
        if f.kind == "points":
            _point_stats(seq, p, acc)
            continue
        ids0, vis0, gt0 = _line_labels(seq, p.i, p.f0)
        ids1, vis1, gt1 = _line_labels(seq, p.j, p.f1)
        acc.add_lines(len(p.f0), len(p.f1), p.matches, ids0, ids1, vis0, vis1, None, gt0, gt1, scores=p.scores)
    return acc


@dataclass(frozen=True)
class ExternalRow:
    """One external leaderboard row: a system's matches files (one per sequence) of one kind."""

    label: str
    kind: str
    files: tuple[MatchesFile, ...]

    def file_for(self, identity: str, n_sequences: int) -> MatchesFile | None:
        """The file of the sequence ``identity``; a file naming no sequence fits a one-sequence board."""
        named = [f for f in self.files if f.sequence == identity]
        if named:
            return named[0]
        anonymous = [f for f in self.files if f.sequence is None]
        if anonymous and n_sequences > 1:
            raise ExternalMatchesError(
                f"{anonymous[0].path}: names no 'sequence' but the leaderboard has {n_sequences}; "
                "store the sequence's identity in the file"
            )
        return anonymous[0] if anonymous else None

    def entry(self) -> dict:
        return {"label": self.label, "method": None, "external": True, "sources": [f.source() for f in self.files]}


def load_external(label: str, paths: Sequence[str | Path]) -> ExternalRow:
    """Read ``paths`` (one file per sequence) as the row ``"<label> [external]"``; one kind per row."""
    if not isinstance(label, str) or not label.strip() or "\n" in label:
        raise ExternalMatchesError(f"external matches: expected the system's name on one line, got {label!r}")
    files = tuple(read_matches(p) for p in paths)
    if not files:
        raise ExternalMatchesError(f"external matches {label!r}: no file")
    kinds = {f.kind for f in files}
    if len(kinds) > 1:
        raise ExternalMatchesError(
            f"external matches {label!r}: files of both kinds; give points and lines as two rows"
        )
    return ExternalRow(f"{label} [external]", files[0].kind, files)


def parse_external_spec(spec: str) -> tuple[str, str]:
    """``"NAME=FILE"`` (the CLI's ``--external-matches``) -> (name, file)."""
    name, sep, path = spec.partition("=")
    if not sep or not name.strip() or not path:
        raise ExternalMatchesError(f"--external-matches: expected NAME=FILE.npz, got {spec!r}")
    return name.strip(), path
