"""Named, stable seed derivation: every random choice flows from the scenario seed.

``derive_seed(42, "drive")`` is the same on every machine and Python version (it is a
hash, not Python's salted ``hash``), so a manifest only needs the scenario seed and the
names to reproduce any stream.
"""

from __future__ import annotations

import hashlib

import numpy as np


def derive_seed(seed: int, *names: object) -> int:
    key = ":".join([str(int(seed)), *map(str, names)]).encode()
    return int.from_bytes(hashlib.sha256(key).digest()[:8], "little") & 0x7FFF_FFFF_FFFF_FFFF


def rng(seed: int, *names: object) -> np.random.Generator:
    return np.random.default_rng(derive_seed(seed, *names))
