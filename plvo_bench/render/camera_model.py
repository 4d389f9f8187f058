"""Linear HDR radiance -> 8-bit camera image: exposure, veiling glare, noise, clip, tone.

Pipeline (all in "exposed" units where 1.0 is the full-well / saturation level):

1. exposure: ``auto`` maps the log-average luminance to ``auto_exposure_key``
   (Reinhard's key; robust to a tiny, very bright sun disk), optionally smoothed over
   frames through :class:`ExposureState` like a real auto-exposure loop; otherwise the
   fixed multiplier ``cond.exposure``;
2. veiling glare / bloom: energy above ``bloom_threshold`` is spread with a wide
   Gaussian (``bloom_radius_px``) and added with weight ``bloom_strength``. Blurred on a
   downsampled image because the kernel is wide (cost independent of the radius);
3. sensor noise in electrons: Poisson shot noise on ``x * full_well_e`` plus Gaussian
   read noise ``read_noise_e``; then the saturation clip at the full well;
4. tone curve ``v ** (1 / gamma)`` and 8-bit quantisation.

The primary output is a mono sensor (Rec. 709 luminance, noise drawn on it); RGB is
optional and draws its own per-channel noise.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..scenario import ConditionSpec

REC709 = np.array([0.2126, 0.7152, 0.0722], np.float32)
LOG_EPS = 1e-4  # keeps black pixels (and sky at night) out of the log-average


@dataclass
class ExposureState:
    """Carries the exposure between frames; ``adapt`` = 1 means no smoothing."""

    exposure: float | None = None
    adapt: float = 0.5


@dataclass
class CameraImage:
    gray_u8: np.ndarray  # (H, W) uint8
    rgb_u8: np.ndarray | None  # (H, W, 3) uint8 or None
    exposure: float  # multiplier applied to radiance (1.0 exposed = saturation)


def luminance(rgb: np.ndarray) -> np.ndarray:
    return np.asarray(rgb, np.float32)[..., :3] @ REC709


def auto_exposure(lum: np.ndarray, key: float) -> float:
    log_avg = float(np.exp(np.mean(np.log(LOG_EPS + np.maximum(lum, 0.0)))))
    return key / max(log_avg, 1e-12)


def choose_exposure(lum: np.ndarray, cond: ConditionSpec, state: ExposureState | None) -> float:
    if cond.exposure != "auto":
        return float(cond.exposure)
    target = min(auto_exposure(lum, cond.auto_exposure_key), cond.max_exposure)
    if state is None:
        return target
    if state.exposure is not None:
        # geometric smoothing: exposure steps are multiplicative
        target = float(np.exp((1 - state.adapt) * np.log(state.exposure) + state.adapt * np.log(target)))
    state.exposure = target
    return target


def bloom(x: np.ndarray, strength: float, radius_px: float, threshold: float) -> np.ndarray:
    """Add veiling glare: blurred energy above ``threshold`` (x in exposed units)."""
    if strength <= 0 or radius_px <= 0:
        return x
    bright = np.maximum(x - threshold, 0.0).astype(np.float32)
    if not bright.any():
        return x
    h, w = x.shape[:2]
    f = int(max(1, min(8, radius_px // 4)))  # keep >= 4 px of sigma after downsampling
    small = cv2.resize(bright, (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigmaX=radius_px / f, borderType=cv2.BORDER_REFLECT)
    glow = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    return x + strength * glow.reshape(x.shape)


def sensor(x: np.ndarray, cond: ConditionSpec, rng: np.random.Generator) -> np.ndarray:
    """Exposed signal -> noisy, clipped signal in [0, 1]."""
    fw = float(cond.full_well_e)
    electrons = rng.poisson(np.clip(x, 0.0, 4.0) * fw).astype(np.float32)  # > 4x full well clips anyway
    if cond.read_noise_e > 0:
        electrons += rng.normal(0.0, cond.read_noise_e, size=x.shape).astype(np.float32)
    return np.clip(electrons / fw, 0.0, 1.0)


def tone(v: np.ndarray, gamma: float) -> np.ndarray:
    return np.clip(np.rint(255.0 * np.power(v, 1.0 / gamma)), 0, 255).astype(np.uint8)


def apply_camera_model(hdr_rgb: np.ndarray, cond: ConditionSpec, rng: np.random.Generator,
                       exposure_state: ExposureState | None = None, *, rgb: bool = False) -> CameraImage:
    """Deterministic given ``rng``: the same HDR, condition and rng state give the same image."""
    hdr = np.asarray(hdr_rgb, np.float32)
    if hdr.ndim != 3 or hdr.shape[2] < 3:
        raise ValueError(f"apply_camera_model: expected an (H, W, 3) radiance image, got {hdr.shape}")
    hdr = np.nan_to_num(hdr[..., :3], nan=0.0, posinf=0.0, neginf=0.0)
    lum = luminance(hdr)
    e = choose_exposure(lum, cond, exposure_state)
    args = (cond.bloom_strength, cond.bloom_radius_px, cond.bloom_threshold)
    gray = tone(sensor(bloom(lum * e, *args), cond, rng), cond.gamma)
    colour = tone(sensor(bloom(hdr * e, *args), cond, rng), cond.gamma) if rgb else None
    return CameraImage(gray, colour, float(e))
