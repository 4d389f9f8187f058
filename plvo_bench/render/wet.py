"""Wet asphalt: a thin water film over the road, and puddles from a seeded mask.

A wet road is a diffuse base (the asphalt albedo texture) under a smooth dielectric
interface (water, n = 1.333). Mitsuba's ``roughplastic`` is exactly that layer model: a
GGX-rough dielectric coating over a Lambertian base, with ``nonlinear = True`` for the
internal reflections in the film that darken wet asphalt (Lekner & Dorf 1988: light
trapped under the water surface is absorbed again by the dark base). Three BSDFs are mixed
with Mitsuba's ``blendbsdf``:

* dry: the asphalt's own BSDF (diffuse);
* film: the coated base with a rough interface (``FILM_ALPHA``, the film follows the
  asphalt's micro-texture), blended over dry with weight ``road_wetness``;
* puddle: the coated base with a near-mirror interface (``PUDDLE_ALPHA``) where the seeded
  mask exceeds the quantile that leaves ``puddle_share(road_wetness)`` of the road covered.

Both interfaces are *rough* on purpose: ``plvo_path`` reaches delta lights (lamps, low
beams, the sun) by BSDF evaluation, and a delta (perfectly smooth) lobe would evaluate to
zero for them, so a mirror puddle would reflect the sky and the facades but never a lamp.
At alpha 0.02 a lamp's reflection is a sharp highlight elongated along the view direction,
the streak of a real wet street. Emissive meshes (lamp heads, headlight lenses, lit
windows) count only on camera rays in ``plvo_path`` (their light is carried by the paired
delta lights), so their *shapes* are not mirrored; their light is.

Reflections are image content only: the ground truth (depth, poses, 2D/3D lines) comes
from the world geometry and the GT AOV pass, which never sees a BSDF (docs/ground-truth.md).
"""

from __future__ import annotations

import numpy as np

from ..seeding import rng

WATER_IOR = 1.333
AIR_IOR = 1.000277
FILM_ALPHA = 0.12  # GGX roughness of a water film on asphalt (its texture shows through)
PUDDLE_ALPHA = 0.02  # standing water: a near mirror (see the module docstring for why not 0)
PUDDLE_SHARE_MAX = 0.35  # share of the road under puddles at road_wetness = 1
MASK_TILE_M = 64.0  # the puddle mask repeats every 64 m (the asphalt texture every 4 m)
MASK_PIXELS = 512  # 12.5 cm per mask pixel
MASK_EDGE = 0.03  # quantile width of a puddle's soft edge (no aliased stair-step rims)
# noise octaves: (cells across the tile, weight); the coarsest sets the puddle size (~5-10 m)
OCTAVES = ((8, 1.0), (16, 0.5), (32, 0.25), (64, 0.125))


def puddle_share(road_wetness: float) -> float:
    """Share of the road under standing water: none while merely damp, growing as w^2."""
    return PUDDLE_SHARE_MAX * float(road_wetness) ** 2


def _periodic_upsample(grid: np.ndarray, n: int) -> np.ndarray:
    """Bilinear upsampling of a periodic grid to n x n (the tile wraps without a seam)."""
    g = grid.shape[0]
    x = np.arange(n) * g / n
    i0 = np.floor(x).astype(int)
    f = x - i0
    f = f * f * (3 - 2 * f)  # smoothstep: no creases at the grid lines
    i1 = (i0 + 1) % g
    rows = grid[i0] * (1 - f)[:, None] + grid[i1] * f[:, None]
    return rows[:, i0] * (1 - f)[None, :] + rows[:, i1] * f[None, :]


def puddle_noise(seed: int, n: int = MASK_PIXELS) -> np.ndarray:
    """Periodic fractal value noise in [0, 1], uniform by rank (so a quantile is a share)."""
    r = rng(seed, "puddles")
    noise = sum(w * _periodic_upsample(r.random((c, c)), n) for c, w in OCTAVES)
    ranks = np.argsort(np.argsort(noise, axis=None), kind="stable")
    return (ranks.reshape(n, n) / (n * n - 1)).astype(np.float32)


def puddle_mask(seed: int, road_wetness: float, n: int = MASK_PIXELS) -> np.ndarray:
    """Puddle weight in [0, 1] per mask pixel; its mean is ``puddle_share(road_wetness)``."""
    share = puddle_share(road_wetness)
    if share <= 0:
        return np.zeros((n, n), np.float32)
    u = puddle_noise(seed, n)
    lo = 1.0 - share - MASK_EDGE / 2  # a linear ramp centred on the quantile keeps the mean
    return np.clip((u - lo) / MASK_EDGE, 0.0, 1.0).astype(np.float32)


def _coated(base: dict, alpha: float) -> dict:
    return {
        "type": "roughplastic",
        "distribution": "ggx",
        "alpha": float(alpha),
        "int_ior": WATER_IOR,
        "ext_ior": AIR_IOR,
        "nonlinear": True,
        "diffuse_reflectance": base,
    }


def wet_road_bsdf(dry: dict, reflectance: dict, road_wetness: float, seed: int, texture_scale_m: float) -> dict:
    """The wet road's BSDF dict from the dry one and its albedo texture (both dicts).

    ``texture_scale_m``: metres per unit of the road's UVs (the asphalt tile), so the mask
    is laid out in metres whatever the asphalt texture's scale."""
    import mitsuba as mi

    w = float(road_wetness)
    film = {"type": "blendbsdf", "weight": w, "bsdf_0": dry, "bsdf_1": _coated(reflectance, FILM_ALPHA)}
    mask = puddle_mask(seed, w)
    if not mask.any():
        return film
    scale = float(texture_scale_m) / MASK_TILE_M
    weight = {
        "type": "bitmap",
        "bitmap": mi.Bitmap(np.ascontiguousarray(mask[..., None])),
        "filter_type": "bilinear",
        "wrap_mode": "repeat",
        "raw": True,
        "to_uv": mi.ScalarTransform4f().scale([scale, scale, 1.0]),
    }
    return {"type": "blendbsdf", "weight": weight, "bsdf_0": film, "bsdf_1": _coated(reflectance, PUDDLE_ALPHA)}
