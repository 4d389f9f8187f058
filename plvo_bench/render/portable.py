"""Renders whose bytes do not depend on the host's SIMD width (``render.portable``, issue 23).

Measured on one machine by forcing Dr.Jit's LLVM vector width (PART1_FINDINGS.md): an AVX-512
host compiles 16-wide kernels, an AVX2 host 8-wide ones, and the two gave other images (16 % of
the 8-bit pixels of a 320x240 frame, up to 82 DN, and other GT depth). Two things in the JIT
cause it, and both can be fixed here:

* ``JitFlag.FastMath`` lets LLVM emit width-dependent code: off in portable mode;
* with it off, what remained was 1-2 ulp in pixels with more than 8 samples: one pixel's
  samples are contiguous lanes, and a 16-lane packet sums them in another order than two
  8-lane packets. The width is therefore fixed to :data:`PORTABLE_VECTOR_WIDTH` (the host CPU
  and its features are kept: only the packet width changes, which an AVX2 host already has),
  and a frame is rendered in passes of at most :data:`PORTABLE_PASS_SPP` samples averaged in
  numpy in pass order.

Not removable: Open Image Denoise and Embree pick their kernels by instruction set (CPUID) and
offer no override, so denoised renders can still differ between an AVX2 and an AVX-512 host;
:func:`host_isa` is recorded so a baseline can tell.
"""

from __future__ import annotations

import ctypes
import functools
import os
from dataclasses import dataclass

import numpy as np

from ..provenance import cpu_isa as host_isa
from .variant import RenderError

PORTABLE_VECTOR_WIDTH = 8
PORTABLE_PASS_SPP = 8

# C++ symbols of drjit-core 1.5 (jit.h declares them with C++ linkage; not bound in Python)
_SET_TARGET = "_Z19jit_llvm_set_targetPKcS0_j"
_TARGET_CPU = "_Z19jit_llvm_target_cpuv"
_TARGET_FEATURES = "_Z24jit_llvm_target_featuresv"
_VECTOR_WIDTH = "_Z21jit_llvm_vector_widthv"


@dataclass(frozen=True)
class JitTarget:
    """What the JIT compiles for in this process (recorded with the renders)."""

    portable: bool
    cpu: str
    vector_width: int
    fast_math: bool
    isa: str

    def to_dict(self) -> dict:
        return {
            "portable": self.portable,
            "cpu": self.cpu,
            "vector_width": self.vector_width,
            "fast_math": self.fast_math,
            "isa": self.isa,
        }


@functools.lru_cache(maxsize=1)
def _core() -> ctypes.CDLL:
    import drjit as dr

    lib = ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so"))
    for name in (_TARGET_CPU, _TARGET_FEATURES):
        getattr(lib, name).restype = ctypes.c_char_p
    getattr(lib, _VECTOR_WIDTH).restype = ctypes.c_uint32
    getattr(lib, _SET_TARGET).argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    return lib


@functools.lru_cache(maxsize=1)
def _host_target() -> tuple[bytes, bytes | None, int]:
    """The LLVM backend's own choice, read once before anything changes it."""
    import drjit as dr

    dr.eval(dr.llvm.Float(0.0) + 1.0)  # the backend sets its target on first use
    lib = _core()
    return getattr(lib, _TARGET_CPU)(), getattr(lib, _TARGET_FEATURES)(), int(getattr(lib, _VECTOR_WIDTH)())


def apply_jit_target(portable: bool, variant: str) -> JitTarget:
    """Set (process-wide) what the JIT compiles for; the kernel cache is keyed by the IR, which
    names the target, so switching never reuses a kernel of the other setting."""
    import drjit as dr

    if not variant.startswith("llvm"):
        # scalar: no JIT; CUDA: one warp width on every GPU, and FastMath off is costly there
        return JitTarget(False, variant, 0, bool(dr.flag(dr.JitFlag.FastMath)), host_isa())
    cpu, features, width = _host_target()
    if portable and width < PORTABLE_VECTOR_WIDTH:
        raise RenderError(
            f"render.portable = true needs an AVX2 (or wider) CPU; this one runs {width}-wide: "
            "set render.portable = false (its renders are then not comparable across machines)"
        )
    new_width = PORTABLE_VECTOR_WIDTH if portable else width
    dr.set_flag(dr.JitFlag.FastMath, not portable)
    getattr(_core(), _SET_TARGET)(cpu, features, new_width)
    return JitTarget(portable, cpu.decode(), new_width, not portable, host_isa())


def pass_sizes(spp: int, portable: bool) -> list[int]:
    """Samples per render pass: one pass, or passes of at most PORTABLE_PASS_SPP."""
    if not portable or spp <= PORTABLE_PASS_SPP:
        return [int(spp)]
    full, rest = divmod(int(spp), PORTABLE_PASS_SPP)
    return [PORTABLE_PASS_SPP] * full + ([rest] if rest else [])


def pass_seed(seed: int, k: int) -> int:
    """Seed of pass ``k`` (pass 0 keeps the frame's seed)."""
    return int(seed) if k == 0 else int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, k]).generate_state(1)[0])
