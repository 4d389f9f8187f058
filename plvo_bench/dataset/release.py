"""Frozen dataset releases: a versioned, checksummed copy of rendered sequences that a paper can cite.

:func:`write_release` copies every sequence found under the given roots (render roots, suite
caches or sequence folders; each verified against its manifest first) into one new folder::

    <out>/
      data/<split>/<drive>_w<world>/<condition>/...   the sequences as rendered (dataset/layout.py)
      release.json                                    what the release holds (below)
      DATASET_CARD.md                                 the same for a reader (templates/dataset_card.md.j2)
      SHA256SUMS                                      "<sha256>  <path>" per file (``sha256sum -c``)

Splits are by **world** (the scenario seed): every sequence of a world, whatever its condition,
lies in one split, so no test image shares a town with a training image. The worlds are
shuffled with a recorded seed and cut by fractions, or named per split.

``release.json`` records the name, version, licence of the generated data, the commit that
wrote the release (:func:`plvo_bench.provenance.provenance`) and whether the renders came from
that commit's generator code (suite cache entries store the hash of the code that rendered
them, :func:`plvo_bench.dataset.cache.code_hash`), the conditions with their parameters, the
worlds and their split, per split and per sequence the frame counts, the GT classes (semantic
labels of ``instances.json``) and GT files present, and the file formats.

The folder is written under a temporary name and renamed when complete (an interrupted write
leaves no release), never over an existing folder, and is left read-only. :func:`verify_release`
recomputes every checksum of a release wherever it was copied to and reports each mismatched,
missing or extra file on one line.
"""

from __future__ import annotations

import os
import shutil
import stat
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jinja2  # a declared dependency (the HTML pages use it too)

from ..atomic import write_json, write_text
from ..errors import PlvoError
from ..provenance import provenance
from ..scenario import ALL_KINDS
from ..seeding import rng
from .cache import KEY_FILE, SEQUENCE_DIR, code_hash
from .export_sold2 import _drive_of  # the (identity, drive name, world, condition) rule of the SOLD2 export
from .formats import read_json
from .identity import sequence_identity
from .layout import MANIFEST
from .reader import find_sequences, open_sequence, verify_sequence
from .writer import sha256_file

FORMAT = "plvo-release-1"
SUMS = "SHA256SUMS"
RELEASE_JSON = "release.json"
CARD = "DATASET_CARD.md"
DATA = "data"
SPLITS = ("train", "val", "test")
DEFAULT_SPLITS = {"train": 0.6, "val": 0.2, "test": 0.2}
DEFAULT_LICENCE = "CC-BY-4.0"
TEMPLATE = Path(__file__).resolve().parent / "templates" / "dataset_card.md.j2"

# File kinds of a sequence (dataset/layout.py), by first path part: listed in release.json when present
FORMATS = {
    "left": "8-bit grayscale PNG, the VO input (left camera)",
    "right": "8-bit grayscale PNG (right camera)",
    "rgb": "8-bit sRGB PNG per camera",
    "hdr": "linear HDR radiance, float32 RGB OpenEXR per camera",
    "depth": "npz key 'depth': float32 z-depth in metres per camera, 0 = sky",
    "instance": "uint16 PNG instance ids per camera, 0 = sky (classes in instances.json)",
    "lines": "npz: 2D GT line segments of both cameras (x1 y1 x2 y2), line ids, 3D endpoints",
    "line_contrast": "npz: Michelson contrast of each GT segment in this condition, NaN = not measurable",
    "lines3d.npz": "npz: 3D GT lines (world frame; dynamic objects in their object frame)",
    "actors.npz": "npz: T_world_obj per frame of every moving actor",
    "poses_left.tum": "TUM: 't tx ty tz qx qy qz qw' of T_world_cam per frame",
    "poses_left.kitti": "KITTI: row-major 3x4 T_world_cam per frame",
    "calib.txt": "KITTI-style P0 / P1 projection matrices",
    "calib.json": "intrinsics, baseline, T_left_right",
    "times.txt": "one timestamp (s) per frame",
    "instances.json": "instance id -> name, semantic class, dynamic, actor",
    "manifest.json": "render settings, seeds, condition parameters, sha256 of every file",
}


# the GT among them (the rest are images and bookkeeping)
GT_FILES = (
    "depth",
    "instance",
    "instances.json",
    "lines",
    "line_contrast",
    "lines3d.npz",
    "actors.npz",
    "poses_left.tum",
    "poses_left.kitti",
    "calib.json",
)


class ReleaseError(PlvoError):
    pass


@dataclass(frozen=True)
class _Source:
    path: Path
    drive: str
    world: int
    condition: str
    manifest: dict

    @property
    def folder(self) -> str:
        return f"{self.drive}_w{self.world}"


# ----------------------------------------------------------------------------- splits


def assign_splits(worlds: Sequence[int], splits: Mapping[str, Any] | None = None, seed: int = 0) -> dict[int, str]:
    """World seed -> split. ``splits``: fractions ``{"train": 0.6, "val": 0.2, "test": 0.2}``
    (summing to 1; the worlds shuffled with ``seed``, every split of a fraction > 0 gets at least
    one world) or the worlds of each split ``{"test": [11], "train": [12, 13]}`` (all of them)."""
    worlds = sorted(set(int(w) for w in worlds))
    splits = dict(DEFAULT_SPLITS if splits is None else splits)
    bad = [k for k in splits if k not in SPLITS]
    if bad or not splits:
        raise ReleaseError(f"splits: expected keys among {', '.join(SPLITS)}, got {sorted(splits) or 'none'}")
    if all(isinstance(v, (list, tuple)) for v in splits.values()):
        return _named_splits(worlds, splits)
    return _fraction_splits(worlds, splits, seed)


def _named_splits(worlds: list[int], splits: Mapping[str, Sequence[int]]) -> dict[int, str]:
    out: dict[int, str] = {}
    for name, ws in splits.items():
        for w in ws:
            if not isinstance(w, int) or w not in worlds:
                raise ReleaseError(f"splits: key '{name}': unknown world {w!r} (worlds: {worlds})")
            if w in out:
                raise ReleaseError(f"splits: world {w} is in both '{out[w]}' and '{name}'")
            out[w] = name
    left = [w for w in worlds if w not in out]
    if left:
        raise ReleaseError(f"splits: worlds {left} are in no split (name every world, or give fractions)")
    return out


def _fraction_splits(worlds: list[int], splits: Mapping[str, Any], seed: int) -> dict[int, str]:
    for k, v in splits.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
            raise ReleaseError(f"splits: key '{k}': expected a fraction in [0, 1], got {v!r}")
    if abs(sum(splits.values()) - 1.0) > 1e-9:
        raise ReleaseError(f"splits: fractions sum to {sum(splits.values()):g}, expected 1")
    used = [k for k in SPLITS if splits.get(k, 0) > 0]
    n = len(worlds)
    if n < len(used):
        raise ReleaseError(f"splits: {n} world(s) {worlds} cannot fill the splits {', '.join(used)} (one world each)")
    # largest remainder, then at least one world per used split, taken from the largest
    counts = {k: int(splits[k] * n) for k in used}
    for k in sorted(used, key=lambda k: -(splits[k] * n - counts[k]))[: n - sum(counts.values())]:
        counts[k] += 1
    for k in used:
        while counts[k] == 0:
            donor = max(used, key=lambda d: counts[d])
            counts[donor] -= 1
            counts[k] += 1
    order = [worlds[i] for i in rng(seed, "release-world-split").permutation(n)]
    out, start = {}, 0
    for k in used:
        out.update({w: k for w in order[start : start + counts[k]]})
        start += counts[k]
    return out


# ----------------------------------------------------------------------------- sources


def _collect(roots: Iterable[str | Path], verify: bool) -> list[_Source]:
    found: dict[tuple[str, str], _Source] = {}
    for path in find_sequences(roots):
        _, drive, world, cond = _drive_of(path)
        if verify:
            verify_sequence(open_sequence(path))  # a release never freezes a corrupted render
        src = _Source(path, drive, world, cond, read_json(path / MANIFEST))
        key = (src.folder, cond)
        if key in found:
            raise ReleaseError(f"{path}: a second '{cond}' render of drive {drive!r} world {world} ({found[key].path})")
        found[key] = src
    rank = {c: i for i, c in enumerate(ALL_KINDS)}
    return sorted(found.values(), key=lambda s: (s.world, s.drive, rank.get(s.condition, len(rank)), s.condition))


def _render_code(sources: list[_Source]) -> dict:
    """The generator code that rendered the sequences, where a suite cache entry recorded it."""
    hashes = set()
    for s in sources:
        key = s.path.parent.parent / KEY_FILE
        if s.path.parent.name == SEQUENCE_DIR and key.is_file():
            code = read_json(key).get("inputs", {}).get("code", {})
            if isinstance(code, dict) and code.get("sources_sha256"):
                hashes.add(code["sources_sha256"])
    known = sorted(hashes)
    return {
        "sources_sha256": known,
        "release_commit_sources_sha256": code_hash(),
        # True: the commit in generated_by rendered them; None: not recorded (not a suite cache)
        "rendered_by_release_commit": (known == [code_hash()]) if known else None,
        "plvo_bench_versions": sorted({str(s.manifest.get("package_versions", {}).get("plvo-bench")) for s in sources}),
    }


# ----------------------------------------------------------------------------- release.json


def _sequence_files(src: _Source) -> list[str]:
    return sorted([*src.manifest.get("files", {}), MANIFEST])


def _classes(src: _Source) -> set[str]:
    f = src.path / "instances.json"
    if not f.is_file():
        return set()
    return {str(v.get("semantic")) for v in read_json(f).values() if isinstance(v, dict) and v.get("semantic")}


def _conditions(sources: list[_Source]) -> dict:
    out: dict[str, dict] = {}
    for s in sources:
        first = {"sequences": 0, "frames": 0, "params": s.manifest.get("condition_params"), "params_vary": False}
        c = out.setdefault(s.condition, first)
        c["sequences"] += 1
        c["frames"] += int(s.manifest.get("frame_count", 0))
        if s.manifest.get("condition_params") != c["params"]:
            c["params_vary"] = True  # the first sequence's parameters are shown; others differ
    return out


def _release_json(name: str, version: str, licence: str, sources: list[_Source], split: dict[int, str]) -> dict:
    rows = [
        {
            "path": f"{DATA}/{split[s.world]}/{s.folder}/{s.condition}",
            "drive": s.drive,
            "world": s.world,
            "condition": s.condition,
            "split": split[s.world],
            "frames": int(s.manifest.get("frame_count", 0)),
            "image_size": s.manifest.get("image_size"),
            "identity": sequence_identity(s.path),
        }
        for s in sources
    ]
    splits = {
        k: {
            "worlds": sorted(w for w, v in split.items() if v == k),
            "sequences": sum(r["split"] == k for r in rows),
            "frames": sum(r["frames"] for r in rows if r["split"] == k),
        }
        for k in SPLITS
        if k in split.values()
    }
    parts = {f.split("/")[0] for s in sources for f in _sequence_files(s)}
    return {
        "format": FORMAT,
        "name": name,
        "version": version,
        "licence": licence,
        "generated_by": provenance(),
        "render_code": _render_code(sources),
        "conditions": _conditions(sources),
        "worlds": [
            {"seed": w, "split": split[w], "drives": sorted({s.drive for s in sources if s.world == w})}
            for w in sorted(split)
        ],
        "splits": splits,
        "sequences": rows,
        "gt": {"classes": sorted(set().union(*map(_classes, sources))), "files": [f for f in GT_FILES if f in parts]},
        "formats": {k: v for k, v in FORMATS.items() if k in parts},
        "checksums": f"{SUMS}: '<sha256>  <path>' per file, sha256sum -c compatible",
    }


def render_card(release: dict) -> str:
    env = jinja2.Environment(undefined=jinja2.StrictUndefined, keep_trailing_newline=True, autoescape=False)
    return env.from_string(TEMPLATE.read_text(encoding="utf-8")).render(r=release, SUMS=SUMS)


# ----------------------------------------------------------------------------- writing


def _check_args(name: str, version: str, licence: str) -> None:
    for key, v in (("name", name), ("version", version), ("licence", licence)):
        if not isinstance(v, str) or not v.strip() or v != v.strip() or any(c in v for c in "\n\r/\\"):
            raise ReleaseError(f"{key}: expected a non-empty one-line value without slashes, got {v!r}")


def _make_read_only(root: Path) -> None:
    for dirpath, _, filenames in os.walk(root, topdown=False):
        for f in filenames:
            os.chmod(Path(dirpath) / f, stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
        os.chmod(dirpath, stat.S_IRUSR | stat.S_IXUSR | stat.S_IRGRP | stat.S_IXGRP | stat.S_IROTH | stat.S_IXOTH)


def _write_sums(root: Path) -> int:
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file() and p.name != SUMS)
    write_text(root / SUMS, "".join(f"{sha256_file(root / f)}  {f}\n" for f in files))
    return len(files)


def write_release(
    roots: Iterable[str | Path],
    out: str | Path,
    version: str,
    *,
    name: str | None = None,
    splits: Mapping[str, Any] | None = None,
    seed: int = 0,
    licence: str = DEFAULT_LICENCE,
    verify: bool = True,
) -> Path:
    """Write the release ``out`` (a new folder) of every sequence under ``roots`` (see the module
    docstring); ``splits`` / ``seed`` as :func:`assign_splits`; ``name`` defaults to the folder's.
    Returns ``out``."""
    out = Path(out)
    name = name or out.name
    _check_args(name, version, licence)
    if out.exists():
        raise ReleaseError(f"{out}: already exists; a release is never overwritten (choose another --out)")
    sources = _collect(roots, verify)
    split = assign_splits([s.world for s in sources], splits, seed)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        for s in sources:
            dst = tmp / DATA / split[s.world] / s.folder / s.condition
            for rel in _sequence_files(s):
                (dst / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(s.path / rel, dst / rel)  # a copy, never a link into the cache
        release = _release_json(name, version, licence, sources, split)
        write_json(tmp / RELEASE_JSON, release, finite=True)
        write_text(tmp / CARD, render_card(release))
        _write_sums(tmp)
        _make_read_only(tmp)
        os.replace(tmp, out)
    except BaseException:
        _writable(tmp)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _writable(root: Path) -> None:
    for dirpath, _, _ in os.walk(root):
        os.chmod(dirpath, stat.S_IRWXU)


# ----------------------------------------------------------------------------- verifying


@dataclass
class ReleaseCheck:
    """What :func:`verify_release` found; ``lines()`` says it one line per problem."""

    root: Path
    checked: int = 0
    mismatched: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    extra: list[str] = field(default_factory=list)
    malformed: list[str] = field(default_factory=list)  # SHA256SUMS lines that are not '<hex>  <path>'

    @property
    def ok(self) -> bool:
        return not (self.mismatched or self.missing or self.extra or self.malformed)

    def lines(self) -> list[str]:
        out = [f"{self.root / SUMS}: {m}" for m in self.malformed]
        out += [f"{self.root / p}: checksum mismatch" for p in self.mismatched]
        out += [f"{self.root / p}: missing (listed in {SUMS})" for p in self.missing]
        out += [f"{self.root / p}: extra file (not in {SUMS})" for p in self.extra]
        verdict = "OK" if self.ok else f"FAILED ({len(out)} problem(s))"
        return [*out, f"{self.root}: {self.checked} files checked, {verdict}"]


def _read_sums(root: Path, check: ReleaseCheck) -> dict[str, str]:
    sums: dict[str, str] = {}
    for k, line in enumerate((root / SUMS).read_text(encoding="utf-8").splitlines(), 1):
        digest, sep, rel = line.partition("  ")
        ok = sep and len(digest) == 64 and all(c in "0123456789abcdef" for c in digest)
        if not ok or not rel or rel.startswith("/") or ".." in Path(rel).parts:
            check.malformed.append(f"line {k}: expected '<64 hex digits>  <relative path>', got {line[:80]!r}")
            continue
        sums[rel.removeprefix("*")] = digest  # '*' marks binary mode in sha256sum's format
    return sums


def verify_release(root: str | Path) -> ReleaseCheck:
    """Recompute every checksum of the release at ``root`` (its original or any copy)."""
    root = Path(root)
    if not (root / SUMS).is_file():
        raise ReleaseError(f"{root}: no {SUMS} (not a plvo-bench release, or an incomplete copy)")
    check = ReleaseCheck(root)
    sums = _read_sums(root, check)
    for rel, digest in sums.items():
        p = root / rel
        if not p.is_file():
            check.missing.append(rel)
            continue
        check.checked += 1
        if sha256_file(p) != digest:
            check.mismatched.append(rel)
    on_disk = {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file() and p.name != SUMS}
    check.extra = sorted(on_disk - set(sums))
    return check


def parse_fractions(items: Sequence[str]) -> dict[str, float]:
    """``["train=0.6", "val=0.2", "test=0.2"]`` -> fractions for :func:`assign_splits`."""
    out: dict[str, float] = {}
    for item in items:
        k, sep, v = item.partition("=")
        try:
            out[k] = float(v)
        except ValueError:
            raise ReleaseError(f"splits: expected SPLIT=FRACTION (e.g. test=0.2), got {item!r}") from None
        if not sep:
            raise ReleaseError(f"splits: expected SPLIT=FRACTION (e.g. test=0.2), got {item!r}")
    return out
