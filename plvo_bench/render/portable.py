"""Renders whose bytes do not depend on the x86-64 machine (``render.portable``, on by default).

What made two machines render other bytes from the same code and settings (measured on one
AMD Zen 5 host by forcing the other vector width; docs/performance.md, "Renders across machines"):

* **FastMath.** Dr.Jit's LLVM backend compiles with fast-math on by default, and the code
  LLVM emits then depends on the vector width: 16 lanes on an AVX-512 host, 8 on an AVX2
  host. Rendered at both widths, 16 % of the 8-bit pixels of a 320x240 frame differed (up to
  82 levels), and the GT depth differed too. Off, the widths agree except for the next point.
* **Sample order.** The samples of one pixel are contiguous in a wavefront, so with more than
  8 samples per pixel a 16-lane packet sums them in another order than two 8-lane packets
  (1-2 ulp, which the seeded Poisson draw of the sensor turns into whole levels in a few
  pixels). Rendering in passes of at most 8 spp, averaged here in a fixed order, removes it.
* **The vector width** itself is fixed to 8 lanes (the host's CPU and features are kept), so
  an AVX-512 host and an AVX2 host run the same width.

With all three, renders at width 8 and 16 were byte-identical (HDR, 8-bit images and GT) at a
cost within the noise of the machine. What cannot be forced: Intel Open Image Denoise picks its
kernels by instruction set (SSE4 / AVX2 / AVX-512) with no override, and Embree's kernels follow
the host ISA; so denoised conditions may still differ between an AVX2 and an AVX-512 host.
:func:`platform` records both in every manifest, and a baseline made on other renders is not
comparable (the gate compares the sequences' checksums).
"""

from __future__ import annotations

import ctypes
import logging
from functools import cache
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

PASS_SPP = 8  # samples per pixel of one pass in portable mode (<= 8: one 8-lane packet per pixel)
VECTOR_WIDTH = 8  # Dr.Jit LLVM lanes in portable mode: what an AVX2 host picks by itself

_HOST: dict | None = None  # the host's own JIT target, read before anything changes it
_APPLIED: tuple[bool, int | None] | None = None  # (portable, forced width) last configured


def passes(spp: int, portable: bool) -> list[int]:
    """The spp of each pass of one render call: one pass, or passes of <= PASS_SPP."""
    if not portable or spp <= PASS_SPP:
        return [int(spp)]
    n = -(-int(spp) // PASS_SPP)
    return [PASS_SPP] * (n - 1) + [int(spp) - PASS_SPP * (n - 1)]


def pass_seed(seed: int, k: int) -> int:
    """The sampler seed of pass k (pass 0 keeps the call's seed)."""
    if k == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x9A55, int(k)]).generate_state(1)[0])


def _core() -> ctypes.CDLL | None:
    """Dr.Jit's core library, for the LLVM target functions its Python API does not expose."""
    import drjit as dr

    path = Path(dr.__file__).parent / "libdrjit-core.so"
    if not path.is_file():
        return None
    core = ctypes.CDLL(str(path))
    try:
        core._Z19jit_llvm_target_cpuv.restype = ctypes.c_char_p
        core._Z24jit_llvm_target_featuresv.restype = ctypes.c_char_p
        core._Z21jit_llvm_vector_widthv.restype = ctypes.c_uint32
        core._Z19jit_llvm_set_targetPKcS0_j.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    except AttributeError:  # another Dr.Jit build: no such symbols
        return None
    return core


def _llvm_active() -> bool:
    import mitsuba as mi

    return bool(mi.variant() and mi.variant().startswith("llvm"))


def _target(core: ctypes.CDLL) -> dict:
    return {
        "cpu": (core._Z19jit_llvm_target_cpuv() or b"").decode(),
        "features": (core._Z24jit_llvm_target_featuresv() or b"").decode() or None,
        "vector_width": int(core._Z21jit_llvm_vector_widthv()),
    }


def configure(portable: bool, *, vector_width: int | None = None) -> None:
    """Set FastMath and the LLVM vector width for ``portable`` (after the variant is set and
    before the next kernel is compiled; Dr.Jit keys its kernel cache by the IR, which names the
    target, so switching within a process never reuses a kernel of the other setting).
    ``vector_width`` overrides the width (tests: what another host would pick)."""
    global _HOST, _APPLIED
    import drjit as dr

    want = (bool(portable), vector_width)
    if _APPLIED == want:
        return
    dr.set_flag(dr.JitFlag.FastMath, not portable)
    if _llvm_active():
        x = dr.llvm.Float(1.0) + 1.0  # the LLVM backend initialises on its first kernel
        dr.eval(x)
        core = _core()
        if core is None:
            log.warning("render.portable: this Dr.Jit exposes no LLVM target setter; vector width left to the host")
        else:
            if _HOST is None:
                _HOST = _target(core)
            width = vector_width or (VECTOR_WIDTH if portable else _HOST["vector_width"])
            feats = _HOST["features"]
            core._Z19jit_llvm_set_targetPKcS0_j(_HOST["cpu"].encode(), feats.encode() if feats else None, width)
    _APPLIED = want


@cache
def cpu_isa() -> str:
    """The instruction-set class OIDN and Embree pick on this host (from the CPU flags)."""
    try:
        flags = set()
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    except OSError:
        return "unknown"
    if "avx512f" in flags:
        return "AVX-512"
    if "avx2" in flags:
        return "AVX2"
    return "SSE4" if "sse4_2" in flags else "other"


def platform() -> dict:
    """What this process renders with, for the manifest: the JIT's target and flags and the
    ISA class the denoiser's and the ray tracer's kernels follow."""
    import drjit as dr

    out: dict = {
        "portable": None if _APPLIED is None else _APPLIED[0],
        "fast_math": bool(dr.flag(dr.JitFlag.FastMath)),
        "cpu_isa": cpu_isa(),
    }
    if _llvm_active():
        core = _core()
        if core is not None:
            t = _target(core)
            out.update(jit_cpu=t["cpu"], jit_vector_width=t["vector_width"])
    return out
