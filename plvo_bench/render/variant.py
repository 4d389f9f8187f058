"""Pick the Mitsuba variant once per process: cuda_ad_rgb -> llvm_ad_rgb -> scalar_rgb.

Why a subprocess probe: with an incompatible libLLVM (15) Dr.Jit *aborts the process*
on the first render ("LLVM ERROR: Cannot select ..."), which no Python ``try`` can
catch. So each JIT variant is tried by rendering a tiny scene in a child process;
only a variant whose child exited cleanly is selected here. The probe result is
cached for the process.

Precedence: the environment variable ``PLVO_MITSUBA_VARIANT`` overrides the
scenario's ``render.variant``; ``auto`` walks the order above.
"""

from __future__ import annotations

import functools
import logging
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass

from ..errors import PlvoError

log = logging.getLogger(__name__)

ENV_VAR = "PLVO_MITSUBA_VARIANT"
VARIANT_ORDER = ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")
KNOWN = ("auto",) + VARIANT_ORDER
PROBE_TIMEOUT_S = 180.0

# Renders 8x8 pixels of a lit rectangle; prints OK only if the values are finite.
_PROBE = r"""
import sys, numpy as np, mitsuba as mi
mi.set_variant(sys.argv[1])
s = mi.load_dict({'type': 'scene', 'integrator': {'type': 'path'},
    'sensor': {'type': 'perspective', 'fov': 60,
               'to_world': mi.ScalarTransform4f().translate([0, 0, -3]),
               'film': {'type': 'hdrfilm', 'width': 8, 'height': 8},
               'sampler': {'type': 'independent', 'sample_count': 2}},
    'sky': {'type': 'constant', 'radiance': 1.0}, 'r': {'type': 'rectangle'}})
img = np.asarray(mi.render(s))
print('OK' if np.isfinite(img).all() and img.max() > 0 else 'BAD')
"""


class RenderError(PlvoError):
    """Rendering set-up problems (variant, scene, textures) users can fix."""


@dataclass(frozen=True)
class VariantChoice:
    name: str
    reason: str

    def to_dict(self) -> dict:
        return {"name": self.name, "reason": self.reason}


_CHOSEN: VariantChoice | None = None


def resolve_request(requested: str = "auto", env: dict | None = None) -> tuple[str, str]:
    """(variant or 'auto', where it came from); the env var beats the config value."""
    env = os.environ if env is None else env
    source = "render.variant"
    value = requested
    if env.get(ENV_VAR):
        value, source = env[ENV_VAR].strip(), f"environment variable {ENV_VAR}"
    if value not in KNOWN:
        raise RenderError(f"{source}: expected one of {', '.join(KNOWN)}, got {value!r}")
    return value, source


def gpu_present() -> bool:
    return os.path.exists("/dev/nvidia0") or shutil.which("nvidia-smi") is not None


@functools.lru_cache(maxsize=None)
def probe_variant(name: str) -> tuple[bool, str]:
    """Render a tiny scene with ``name`` in a child process: (works, why not)."""
    if name == "cuda_ad_rgb" and not gpu_present():
        return False, "no GPU present"
    try:
        r = subprocess.run(
            [sys.executable, "-c", _PROBE, name],
            capture_output=True,
            text=True,
            timeout=PROBE_TIMEOUT_S,
            env=dict(os.environ),
        )
    except subprocess.TimeoutExpired:
        return False, f"probe timed out after {PROBE_TIMEOUT_S:.0f} s"
    if r.returncode == 0 and r.stdout.strip().endswith("OK"):
        return True, "probe render succeeded"
    tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or [f"exit code {r.returncode}"]
    return False, f"probe failed (exit {r.returncode}): {tail[0][:200]}"


def select_variant(requested: str = "auto") -> VariantChoice:
    """Choose, set (once per process) and log the Mitsuba variant; the caller records it."""
    global _CHOSEN
    import mitsuba as mi

    value, source = resolve_request(requested)
    if _CHOSEN is not None:
        if value not in ("auto", _CHOSEN.name):
            raise RenderError(
                f"{source}: variant {value!r} requested, but this process already "
                f"uses {_CHOSEN.name!r} (Mitsuba variants cannot be mixed)"
            )
        return _CHOSEN
    current = mi.variant()
    if current is not None and value in ("auto", current):
        _CHOSEN = VariantChoice(current, "already set in this process")
        log.info("Mitsuba variant %s (%s)", _CHOSEN.name, _CHOSEN.reason)
        return _CHOSEN
    if value != "auto":
        if value != "scalar_rgb":
            ok, why = probe_variant(value)
            if not ok:
                hint = " (set DRJIT_LIBLLVM_PATH to a libLLVM >= 16)" if value.startswith("llvm") else ""
                raise RenderError(f"{source}: variant {value!r} does not work here: {why}{hint}")
        choice = VariantChoice(value, f"requested by {source}")
    else:
        notes = []
        choice = None
        for name in VARIANT_ORDER[:-1]:
            ok, why = probe_variant(name)
            if ok:
                choice = VariantChoice(name, "auto: " + "; ".join(notes + [f"{name}: {why}"]))
                break
            notes.append(f"{name}: {why}")
        if choice is None:
            choice = VariantChoice("scalar_rgb", "auto: " + "; ".join(notes + ["scalar_rgb: fallback"]))
    if current is not None and current != choice.name:
        raise RenderError(
            f"Mitsuba variant {current!r} was set before plvo_bench chose "
            f"{choice.name!r}; set {ENV_VAR}={current} or avoid setting it elsewhere"
        )
    mi.set_variant(choice.name)
    _CHOSEN = choice
    log.info("Mitsuba variant %s (%s)", choice.name, choice.reason)
    return choice


def current_choice() -> VariantChoice | None:
    return _CHOSEN
