"""Shared fixtures: one tiny rendered drive (all four conditions) for the whole session."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "scenarios" / "tiny.toml"


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory) -> Path:
    """Dataset root holding scenarios/tiny.toml rendered (3 frames, every condition)."""
    from plvo_bench.jobs.render import render_scenario

    root = tmp_path_factory.mktemp("tiny_render")
    render_scenario(TINY, root, frames=3, progress=False, cache_dir=root / ".cache")
    return root


@pytest.fixture(scope="session")
def tiny_clear(tiny_root) -> Path:
    return tiny_root / "tiny" / "clear"
