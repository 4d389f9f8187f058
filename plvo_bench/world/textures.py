"""Deterministic procedural textures (numpy only) and their PNG cache.

Every texture tiles seamlessly: noise is synthesised in the Fourier domain (periodic by
construction) and regular patterns (bricks, tiles) hold an integer number of repeats per
image. One image covers ``Material.texture_scale_m`` metres, so the pattern counts below
fix the physical sizes together with the recipe's tile size:

==========  =====================================  ==================================
kind        pattern per image                      recipe tile -> physical size
==========  =====================================  ==================================
brick       4 bricks x 12 courses, running bond    1.0 m -> 250 x 83 mm bricks
concrete    cloudy stains + fine grain, 2 joints   3.0 m -> 1.5 m panels
asphalt     fine aggregate speckle + cracks-free   4.0 m
tiles       4 x 4 square slabs with grout          2.0 m -> 0.5 m slabs
plaster     faint low-frequency mottling           (barely textured, few corners)
==========  =====================================  ==================================

Pixel values are **albedo**: ``texture_image`` returns linear albedo in [0, 1] (float32);
``texture_file`` writes it **sRGB-encoded** (8 bit) so a Mitsuba ``bitmap`` loads it with
its default ``raw=False`` and gets back the linear albedo. With ``tint`` the pattern's
luminance modulation (mean 1) multiplies the given linear RGB colour, which is how the
recipe's red and yellow brick share one pattern.
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path

import cv2
import numpy as np

KINDS = ("brick", "concrete", "asphalt", "tiles", "plaster")

# Default linear-RGB colours when no tint is given.
_DEFAULT_TINT = {
    "brick": (0.36, 0.12, 0.07),
    "concrete": (0.42, 0.41, 0.39),
    "asphalt": (0.09, 0.09, 0.095),
    "tiles": (0.45, 0.43, 0.40),
    "plaster": (0.60, 0.58, 0.54),
}


def _rng(kind: str, seed: int) -> np.random.Generator:
    # crc32 is stable across processes (unlike hash()).
    return np.random.default_rng([zlib.crc32(kind.encode()), int(seed)])


def periodic_noise(
    size: int, rng: np.random.Generator, beta: float = 2.0, fmin: float = 1.0, fmax: float | None = None
) -> np.ndarray:
    """Seamless 1/f^beta noise (size x size), zero mean, unit std."""
    fx = np.fft.fftfreq(size) * size
    f = np.sqrt(fx[None, :] ** 2 + fx[:, None] ** 2)
    amp = np.zeros_like(f)
    band = (f >= fmin) & ((f <= fmax) if fmax is not None else True)
    amp[band] = f[band] ** (-beta / 2.0)
    spec = (rng.standard_normal((size, size)) + 1j * rng.standard_normal((size, size))) * amp
    n = np.real(np.fft.ifft2(spec))
    return (n - n.mean()) / max(n.std(), 1e-12)


def _brick(size: int, rng: np.random.Generator) -> np.ndarray:
    cols, rows = 4, 12
    y, x = np.mgrid[0:size, 0:size] / size
    row = np.floor(y * rows).astype(int)
    xs = x * cols + 0.5 * (row % 2)  # running bond: odd courses shifted half a brick
    col = np.floor(xs).astype(int) % cols
    fx, fy = xs - np.floor(xs), y * rows - row
    mortar = (fx < 0.04) | (fx > 0.96) | (fy < 0.08) | (fy > 0.92)
    brick_shade = 1.0 + 0.18 * rng.standard_normal((rows, cols))
    m = brick_shade[row, col] * (1.0 + 0.10 * periodic_noise(size, rng, 1.0, 8.0))
    m = np.where(mortar, 1.7 + 0.1 * periodic_noise(size, rng, 1.0, 16.0), m)
    return m


def _concrete(size: int, rng: np.random.Generator) -> np.ndarray:
    m = 1.0 + 0.12 * periodic_noise(size, rng, 2.5, 1.0, size / 8) + 0.08 * periodic_noise(size, rng, 0.5, size / 8)
    # Panel joints at 0 and 1/2 of the tile, symmetric about the wrap so the tile is seamless.
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size
    fx, fy = (2 * x) % 1.0, (2 * y) % 1.0
    w = 1.0 / size
    joint = (np.minimum(fx, 1 - fx) < w) | (np.minimum(fy, 1 - fy) < w)
    return np.where(joint, 0.6, m)


def _asphalt(size: int, rng: np.random.Generator) -> np.ndarray:
    m = 1.0 + 0.10 * periodic_noise(size, rng, 1.5, 2.0) + 0.15 * periodic_noise(size, rng, 0.0, size / 6)
    speck = rng.random((size, size))
    m = np.where(speck > 0.985, 1.8, m)
    return np.where(speck < 0.01, 0.5, m)


def _tiles(size: int, rng: np.random.Generator) -> np.ndarray:
    n = 4
    y, x = np.mgrid[0:size, 0:size] / size
    i, j = np.floor(y * n).astype(int), np.floor(x * n).astype(int)
    fx, fy = x * n - j, y * n - i
    grout = (fx < 0.03) | (fx > 0.97) | (fy < 0.03) | (fy > 0.97)
    shade = 1.0 + 0.10 * rng.standard_normal((n, n))
    m = shade[i, j] * (1.0 + 0.12 * periodic_noise(size, rng, 1.0, 4.0))
    return np.where(grout, 0.55, m)


def _plaster(size: int, rng: np.random.Generator) -> np.ndarray:
    return 1.0 + 0.04 * periodic_noise(size, rng, 3.0, 1.0, 8.0)


_PATTERNS = {"brick": _brick, "concrete": _concrete, "asphalt": _asphalt, "tiles": _tiles, "plaster": _plaster}


def modulation(kind: str, size: int = 512, seed: int = 0) -> np.ndarray:
    """Luminance modulation (size x size) with mean 1 (float32)."""
    if kind not in _PATTERNS:
        raise KeyError(f"unknown texture kind {kind!r}; known: {', '.join(KINDS)}")
    m = _PATTERNS[kind](int(size), _rng(kind, seed))
    return (m / m.mean()).astype(np.float32)


def texture_image(
    kind: str, size: int = 512, seed: int = 0, tint: tuple[float, float, float] | None = None
) -> np.ndarray:
    """Linear albedo image (size, size, 3) float32 in [0, 1]."""
    rgb = np.asarray(tint if tint is not None else _DEFAULT_TINT[kind], dtype=np.float32)
    return np.clip(modulation(kind, size, seed)[..., None] * rgb[None, None, :], 0.0, 1.0)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0), 1 / 2.4) - 0.055)


def texture_file(
    kind: str, cache_dir: Path, size: int = 512, tint: tuple[float, float, float] | None = None, seed: int = 0
) -> Path:
    """Write the texture once as an sRGB PNG into ``cache_dir`` and return its path.

    The write is atomic (temporary file + ``os.replace``) so parallel renderers sharing a
    cache never read a half-written file.
    """
    cache_dir = Path(cache_dir)
    tag = "default" if tint is None else "-".join(f"{c:.4f}" for c in tint)
    key = zlib.crc32(f"{kind}|{size}|{seed}|{tag}".encode())
    path = cache_dir / f"{kind}_{size}_{key:08x}.png"
    if path.is_file():
        return path
    cache_dir.mkdir(parents=True, exist_ok=True)
    img = texture_image(kind, size, seed, tint)
    u8 = np.round(linear_to_srgb(img) * 255.0).astype(np.uint8)
    tmp = cache_dir / f".{path.stem}.{os.getpid()}.tmp.png"
    if not cv2.imwrite(str(tmp), u8[..., ::-1]):  # OpenCV writes BGR
        raise OSError(f"could not write texture {tmp}")
    os.replace(tmp, path)
    return path
