"""Denoise rendered HDR radiance with Intel Open Image Denoise, before the camera model.

The renderer's Monte Carlo residual is not camera noise, so it is removed from the
*radiance*; the camera model then adds the sensor's own noise (shot, read, dark current)
on top. The ground-truth pass is never denoised.

Modes (``ConditionSpec.denoiser``):

* ``off``   — hand the raw estimate on;
* ``color`` — colour only;
* ``aux``   — colour plus the first-hit albedo and normal buffers that ``plvo_path``
  writes. They help where surface detail is lit directly, but they carry no fog: in fog
  they make OIDN restore texture that the fog hides (ENVIRONMENT.md), so fog uses
  ``color``.

OIDN's CPU filter is deterministic for the same input (tested: same bytes), so a frame
re-rendered after an interruption is byte-identical.
"""

from __future__ import annotations

import numpy as np

from .variant import RenderError

MODES = ("off", "color", "aux")


def effective_mode(mode: str, integrator: str) -> str:
    """``aux`` needs the buffers only ``plvo_path`` writes: Mitsuba's own integrators (the
    scalar fallback) get colour-only denoising instead of a render that stops."""
    return "color" if mode == "aux" and integrator != "plvo" else mode


def denoise(
    hdr: np.ndarray, mode: str, albedo: np.ndarray | None = None, normal: np.ndarray | None = None
) -> np.ndarray:
    """(H, W, 3) float32 linear radiance -> denoised radiance of the same shape."""
    if mode not in MODES:
        raise RenderError(f"denoiser must be one of {', '.join(MODES)}, got {mode!r}")
    x = np.ascontiguousarray(
        np.nan_to_num(np.asarray(hdr, np.float32)[..., :3], nan=0.0, posinf=0.0, neginf=0.0).clip(0.0, None)
    )
    if mode == "off":
        return x
    # pyoidn imports torch at its top (~1.4 s): loaded on the first denoised frame, not by
    # every command that can render (the CLI's --help imports them all)
    import pyoidn

    if mode == "aux":
        if albedo is None or normal is None:
            raise RenderError("denoiser 'aux' needs albedo and normal buffers: use render.integrator = 'plvo'")
        a = np.ascontiguousarray(np.clip(albedo, 0.0, 1.0).astype(np.float32))
        n = np.ascontiguousarray(np.clip(normal, -1.0, 1.0).astype(np.float32))
        return pyoidn.denoise(x, a, n, hdr=True, quality="high")
    return pyoidn.denoise(x, hdr=True, quality="high")
