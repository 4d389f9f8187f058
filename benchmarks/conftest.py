"""Shared data of the speed benchmarks: one tiny rendered drive (3 frames, 96x72, clear).

Not collected by ``pytest tests``; run them with
``.venv/bin/python -m pytest benchmarks --benchmark-json out/bench.json --benchmark-save-data``
and pass the JSON to ``plvo-bench nightly --benchmarks`` (speed as ratios to the reference
method's VO benchmark of the same file).
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "scenarios" / "tiny.toml"


@pytest.fixture(scope="session")
def tiny_sequence(tmp_path_factory) -> Path:
    from plvo_bench.jobs.render import render_scenario

    root = tmp_path_factory.mktemp("bench_tiny")
    render_scenario(TINY, root, frames=3, conditions=["clear"], progress=False, cache_dir=root / ".cache")
    return root / "tiny" / "clear"
