"""Where a measurement was made: package versions and the machine (a leaf module).

Every benchmark and every dataset manifest records these; keeping them here, below all
layers, lets the harness, the learned layer and the dataset writer share them without
importing each other.
"""

from __future__ import annotations

import os
import platform
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path

RESULTS = Path("results")  # where the benchmarks write their JSON by default
PACKAGES = (
    "plvo-bench",
    "numpy",
    "scipy",
    "mitsuba",
    "drjit",
    "trimesh",
    "opencv-contrib-python-headless",
    "evo",
    "torch",
)


def package_versions(names: Iterable[str] = PACKAGES, *, installed_only: bool = False) -> dict[str, str | None]:
    """Installed version per distribution name, in the order given; a missing one maps to
    None, or is left out with ``installed_only`` (run metrics and the leaderboard list
    only what is there; manifests and cache keys record the absence too)."""
    out: dict[str, str | None] = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            if not installed_only:
                out[n] = None
    return out


def machine_info() -> dict:
    return {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "packages": package_versions(),
    }
