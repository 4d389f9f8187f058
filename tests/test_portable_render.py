"""render.portable: renders whose bytes do not depend on the host's SIMD width (issue 23)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from plvo_bench.render.portable import PORTABLE_PASS_SPP, host_isa, pass_seed, pass_sizes
from plvo_bench.scenario import RenderSpec

CHILD = Path(__file__).parent / "helpers" / "portable_child.py"


def test_pass_sizes_cover_spp_in_passes_of_at_most_eight():
    assert pass_sizes(16, False) == [16]
    assert pass_sizes(8, True) == [8]
    assert pass_sizes(16, True) == [8, 8]
    assert pass_sizes(20, True) == [8, 8, 4]
    for spp in range(1, 40):
        p = pass_sizes(spp, True)
        assert sum(p) == spp and max(p) <= PORTABLE_PASS_SPP


def test_pass_seeds_keep_the_frame_seed_first_and_differ_after():
    assert pass_seed(1234, 0) == 1234
    seeds = {pass_seed(1234, k) for k in range(5)}
    assert len(seeds) == 5 and all(0 <= s < 2**32 for s in seeds)
    assert pass_seed(1234, 3) == pass_seed(1234, 3)


def test_host_isa_reads_the_widest_vector_extension():
    base = "flags\t\t: fpu sse4_2 avx fma avx2"
    assert host_isa(base) == "AVX2"
    assert host_isa(base + " avx512f avx512dq avx512bw avx512vl") == "AVX-512"
    assert host_isa("flags\t\t: fpu sse4_2") == "SSE4"
    assert host_isa("no flags here") == "other"


def test_portable_is_the_default():
    assert RenderSpec().portable is True


def _child(portable: bool, host: str) -> tuple[int, str]:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH", "")]),
    }
    r = subprocess.run(
        [sys.executable, str(CHILD), str(int(portable)), host], capture_output=True, text=True, timeout=300, env=env
    )
    assert r.returncode == 0, r.stderr[-2000:]
    width, digest = r.stdout.strip().splitlines()[-1].split()
    return int(width), digest


@pytest.mark.skipif(host_isa() != "AVX-512", reason="needs an AVX-512 host to pretend to be an AVX2 one")
def test_portable_renders_match_between_avx512_and_avx2_jit_targets():
    """16 spp clear frame (two 8-spp passes when portable): the JIT of an AVX-512 host and the
    JIT of an AVX2 host (forced on this one) give the same radiance bytes only when portable."""
    native, avx2 = _child(True, "native"), _child(True, "avx2")
    assert native[0] == avx2[0] == 8
    assert native[1] == avx2[1]
    plain_native, plain_avx2 = _child(False, "native"), _child(False, "avx2")
    assert (plain_native[0], plain_avx2[0]) == (16, 8)
    assert plain_native[1] != plain_avx2[1]  # the difference portable mode removes
