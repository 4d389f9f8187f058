"""Child process of test_portable_render: render one clear frame (16 spp) and print its sha256.

argv: portable (0/1), host ("native" or "avx2": pretend an AVX2 host by setting the JIT's target,
before plvo_bench reads it, to this CPU with every AVX-512 feature off and 8-wide kernels).
The JIT target is process-wide, hence one process per setting.
"""

from __future__ import annotations

import hashlib
import re
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

from helpers.render_world import make_test_world, texture_provider, view_pose  # noqa: E402
from plvo_bench.conventions import Intrinsics, StereoRig  # noqa: E402
from plvo_bench.render import ConditionRenderer  # noqa: E402
from plvo_bench.render import portable as P  # noqa: E402
from plvo_bench.scenario import ConditionSpec, RenderSpec, condition_defaults  # noqa: E402


def main() -> None:
    portable, host = bool(int(sys.argv[1])), sys.argv[2]
    mi.set_variant("llvm_ad_rgb")
    dr.eval(dr.llvm.Float(0.0) + 1.0)
    lib = P._core()
    if host == "avx2":
        cpu, feats = getattr(lib, P._TARGET_CPU)(), getattr(lib, P._TARGET_FEATURES)().decode()
        feats = re.sub(r"\+(avx512[a-z0-9]*|evex512|avx10[^,]*)", r"-\1", feats)
        getattr(lib, P._SET_TARGET)(cpu, feats.encode(), 8)
    rig = StereoRig(Intrinsics.from_fov(96, 72, 90.0), 0.5)
    cond = ConditionSpec(kind="clear", **{**condition_defaults("clear"), "spp": 16})
    with tempfile.TemporaryDirectory() as tmp:
        r = ConditionRenderer(
            make_test_world(),
            rig,
            cond,
            RenderSpec(spp=16, portable=portable),
            cache_dir=tmp,
            texture_provider=texture_provider,
        )
        hdr = r.render(0.0, view_pose(), frame_index=0)
    width = int(getattr(lib, P._VECTOR_WIDTH)())
    print(width, hashlib.sha256(hdr.left.tobytes() + hdr.right.tobytes()).hexdigest())


if __name__ == "__main__":
    main()
