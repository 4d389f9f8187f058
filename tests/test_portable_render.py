"""Renders that do not depend on the host's vector width (``render.portable``, render/portable.py).

One machine cannot be another, but it can compile for another host's vector width: an AVX2
host's Dr.Jit runs 8 lanes, an AVX-512 host 16. Portable renders (FastMath off, passes of
<= 8 spp) at both widths must be byte-identical, radiance and GT depth; the control shows the
test can see a difference (no pass split at 16 spp: the lanes sum the samples in another order).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers.render_world import make_test_world, texture_provider, view_pose

from plvo_bench.conventions import Intrinsics, StereoRig
from plvo_bench.render import ConditionRenderer, GeometryRenderer, select_variant
from plvo_bench.render import portable as pj
from plvo_bench.scenario import ConditionSpec, RenderSpec, condition_defaults

W, H = 96, 72
RIG = StereoRig(Intrinsics.from_fov(W, H, 90.0), 0.5)
T0 = view_pose()


@pytest.fixture(scope="module")
def world():
    return make_test_world(with_car=False)


@pytest.fixture(autouse=True)
def _restore_jit():
    yield
    pj.configure(True)  # the project default, for the tests that run after these


def _llvm_or_skip() -> None:
    if not select_variant("auto").name.startswith("llvm"):
        pytest.skip("vector widths are a Dr.Jit LLVM matter")


def _render(world, tmp_path, *, spp: int = 16) -> np.ndarray:
    c = ConditionSpec(kind="clear", **{**condition_defaults("clear"), "spp": 0})
    r = ConditionRenderer(
        world, RIG, c, RenderSpec(spp=spp, portable=True), cache_dir=tmp_path, seed=3, texture_provider=texture_provider
    )
    return r.render(0.0, T0, frame_index=0).left


def test_passes_split_samples_exactly():
    assert pj.passes(16, True) == [8, 8] and pj.passes(20, True) == [8, 8, 4] and pj.passes(8, True) == [8]
    assert pj.passes(16, False) == [16]
    assert pj.pass_seed(123, 0) == 123 and len({pj.pass_seed(123, k) for k in range(5)}) == 5


def test_portable_renders_do_not_depend_on_the_vector_width(world, tmp_path, monkeypatch):
    _llvm_or_skip()
    # the renderer re-applies the project setting on each call: pin the width the test forces
    widths: list[int] = []
    orig = pj.configure

    def forced(portable: bool, *, vector_width: int | None = None) -> None:
        orig(portable, vector_width=vector_width or widths[-1])

    monkeypatch.setattr(pj, "configure", forced)
    out = {}
    for w in (16, 8):
        widths.append(w)
        out[w] = _render(world, tmp_path)
    assert np.array_equal(out[16], out[8]), "portable radiance differs between 16 and 8 lanes"
    gts = []
    for w in (16, 8):
        widths.append(w)
        g = GeometryRenderer(world, RIG, with_position=False, portable=True).render(0.0, T0)
        gts.append(g.left.depth)
    assert np.array_equal(gts[0], gts[1]), "GT depth differs between 16 and 8 lanes"
    # control: without the pass split, 16 samples per pixel are summed in another order
    monkeypatch.setattr(pj, "PASS_SPP", 64)
    ctrl = {}
    for w in (16, 8):
        widths.append(w)
        ctrl[w] = _render(world, tmp_path)
    assert not np.array_equal(ctrl[16], ctrl[8]), "the control saw no difference: the test cannot see one"
