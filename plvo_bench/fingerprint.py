"""Config fingerprints: one stable hash of what produced an output (scenario, method
config, package version), stored with the output so a resume can tell stale from fresh.

``fingerprint(obj)`` is the sha256 of the canonical JSON of ``obj`` (sorted keys, no
whitespace, tuples as lists, paths as strings, numpy scalars/arrays as numbers/lists),
so two equal configs hash the same on every machine and Python version. Leaf module: it
imports nothing from the project, so any layer (render, run) can use it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from importlib import metadata
from pathlib import PurePath
from typing import Any


def _canonical(o: Any) -> Any:
    """Plain JSON types only; floats that JSON cannot hold become tagged strings."""
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return _canonical(dataclasses.asdict(o))
    if isinstance(o, dict):
        return {str(k): _canonical(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_canonical(v) for v in o]
    if isinstance(o, PurePath):
        return str(o)
    if hasattr(o, "tolist") and callable(o.tolist):  # numpy scalars and arrays, without importing numpy
        return _canonical(o.tolist())
    if isinstance(o, float) and not math.isfinite(o):
        return f"<float {o!r}>"  # JSON has no NaN/inf; still distinct from every finite value
    if o is None or isinstance(o, (bool, int, float, str)):
        return o
    raise TypeError(f"fingerprint: cannot hash a {type(o).__name__} (use plain data)")


def canonical_json(obj: Any) -> str:
    return json.dumps(_canonical(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def fingerprint(obj: Any) -> str:
    """sha256 hex digest of the canonical JSON of ``obj``."""
    return hashlib.sha256(canonical_json(obj).encode("ascii")).hexdigest()


def package_version() -> str:
    """The installed plvo-bench version ("unknown" when run from a bare source tree)."""
    try:
        return metadata.version("plvo-bench")
    except metadata.PackageNotFoundError:
        return "unknown"
