"""Render, VO and matcher stages as pytest-benchmark ``benchmark`` fixtures (tiny data).

``extra_info`` names the stage and, for VO and matcher, the method: the nightly gate divides
every median by the VO median of its reference method (suites/gate.toml ``reference``) from
the same JSON, so only ratios measured on the same machine in the same session are compared.
"""

from __future__ import annotations

import itertools

import pytest
from conftest import TINY

VO_METHODS = [("orb+lsd-lbd", "points"), ("orb+lsd-lbd", "both"), ("orb+lsd-lbd", "lines"), ("sift", "points")]


def test_render_frame(benchmark, tmp_path):
    """Two 96x72 stereo frames (the fewest a drive has) of the tiny world, clear: scene build,
    render, sensor model, GT."""
    from plvo_bench.jobs.render import render_scenario

    count = itertools.count()

    def setup():
        return (tmp_path / f"r{next(count)}",), {}

    def render(out):
        render_scenario(TINY, out, frames=2, conditions=["clear"], progress=False, cache_dir=tmp_path / ".cache")

    benchmark.extra_info.update(stage="render", method="render/clear")
    benchmark.pedantic(render, setup=setup, rounds=3, iterations=1, warmup_rounds=0)


@pytest.mark.parametrize("method,mode", VO_METHODS, ids=[f"{m}/{d}" for m, d in VO_METHODS])
def test_vo(benchmark, tiny_sequence, method, mode):
    """The whole stereo VO over the 3 tiny frames (features, stereo, matching, pose)."""
    from plvo_bench.dataset.reader import open_sequence
    from plvo_bench.vo import run_vo

    seq = open_sequence(tiny_sequence)
    run_vo(seq, method, mode, progress=False)  # warm-up: lazy imports and OpenCV init are not the method
    benchmark.extra_info.update(stage="vo", method=f"{method}/{mode}")
    benchmark.pedantic(run_vo, args=(seq, method, mode), kwargs={"progress": False}, rounds=10, iterations=1)


def _features(seq, kind: str):
    from plvo_bench.features import LINE_DESCRIPTORS, LINE_DETECTORS, POINT_FEATURES

    f0, f1 = seq.frame(0), seq.frame(1)
    if kind == "points":
        orb = POINT_FEATURES.create("orb")
        return orb(f0.left), orb(f1.left)
    lsd, lbd = LINE_DETECTORS.create("lsd"), LINE_DESCRIPTORS.create("lbd")
    return lbd(f0.left, lsd(f0.left)), lbd(f1.left, lsd(f1.left))


@pytest.mark.parametrize("kind,name", [("points", "mnn"), ("lines", "lbd-nn")], ids=["orb-mnn", "lsd-lbd-nn"])
def test_matcher(benchmark, tiny_sequence, kind, name):
    """Matching frame 0 against frame 1 (detections made once, outside the timing)."""
    from plvo_bench.dataset.reader import open_sequence
    from plvo_bench.matching import LINE_MATCHERS, POINT_MATCHERS

    a, b = _features(open_sequence(tiny_sequence), kind)
    matcher = (POINT_MATCHERS if kind == "points" else LINE_MATCHERS).create(name)
    benchmark.extra_info.update(stage="matcher", method=f"{kind}/{name}")
    benchmark.pedantic(matcher, args=(a, b), rounds=50, iterations=5)
