"""What a rendered sequence *is*, whatever folder it lies in: the identity behind run
fingerprints and the keys of the training-data caches.

A sequence folder may be copied to another disk, cache root or machine (a Ray worker's
cache and a local one of the same suite): its identity must not change. It is the
manifest's scenario content, condition, condition parameters and the sha256 of every
file, nothing that names a place and nothing that names the software that wrote it
(``package_versions``: the files' checksums already say whether the bytes differ).

Manifests written before identities became location-independent hold two traces of
where their scenario file lay: ``scenario.path`` (the file, absolute when a suite
resolved ``../scenarios/x.toml`` against its own folder) and, in a suite cache entry, that
path inside ``scenario.scenario.description``. Both are left out here, so such a
manifest has the same identity as one written today and its cache stays valid.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from ..errors import DatasetError
from ..fingerprint import fingerprint
from .formats import read_json
from .layout import MANIFEST

IDENTITY_KEYS = ("scenario", "condition", "condition_params", "files")
# Files that say which drive a sequence without a manifest holds (an external dataset).
STATIC_IDENTITY_FILES = ("calib.json", "times.txt", "poses_left.tum")


def _scenario_content(sc: Any) -> Any:
    """The manifest's scenario entry without its file path and its prose description."""
    if not isinstance(sc, dict):
        return sc
    out = {k: v for k, v in sc.items() if k != "path"}
    meta = out.get("scenario")
    if isinstance(meta, dict):
        out["scenario"] = {k: v for k, v in meta.items() if k != "description"}
    return out


def manifest_identity(manifest: dict) -> dict:
    """The part of a manifest that says what the sequence is (see the module doc)."""
    ident = {k: manifest.get(k) for k in IDENTITY_KEYS}
    ident["scenario"] = _scenario_content(ident["scenario"])
    return ident


def manifest_fingerprint(manifest: dict) -> str:
    return fingerprint(manifest_identity(manifest))


def sequence_identity(seq_dir: str | Path) -> str:
    """Identity of the sequence folder ``seq_dir``: its manifest's fingerprint, or for a
    folder without a manifest the sha256 of its calibration, timestamps and GT poses."""
    d = Path(seq_dir)
    man = d / MANIFEST
    if man.is_file():
        data = read_json(man)
        if not isinstance(data, dict):
            raise DatasetError(man, f"expected a JSON object, got {type(data).__name__}")
        return manifest_fingerprint(data)
    h = hashlib.sha256()
    for name in STATIC_IDENTITY_FILES:
        p = d / name
        h.update(name.encode() + b"\0" + (p.read_bytes() if p.is_file() else b"<missing>") + b"\0")
    return h.hexdigest()


def render_checksum(seq_dir: str | Path) -> str:
    """Digest of a sequence's bytes (images and GT): the fingerprint of its manifest's per-file
    sha256 table, which the writer already computed, so nothing is hashed again. Two machines
    with the same settings and code can render other bytes (docs/conditions.md, "Same bytes on
    other machines"); the gate compares metrics only between equal checksums. "" without a manifest."""
    man = Path(seq_dir) / MANIFEST
    if not man.is_file():
        return ""
    data = read_json(man)
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, dict):
        raise DatasetError(man, "expected a 'files' table of per-file sha256")
    return fingerprint(files)
