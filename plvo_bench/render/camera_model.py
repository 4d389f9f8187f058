"""Linear HDR radiance -> 8-bit camera image, with a sensor model in physical units.

The renderer hands (nearly) converged radiance ``L`` (scene units) to this model; the
difficulty of a dark or hazy scene comes from here, as it does in a real camera.

0. **Physical units.** The rendered radiance is a luminance in cd/m2
   (:mod:`plvo_bench.render.photometry`); the lens and the pixel turn it into a photo-electron
   rate :func:`plvo_bench.render.photometry.electron_rate` (camera equation ``pi T L / (4 N^2)``
   on the sensor times ``sensor_e_per_lux_s`` electrons per lux-second, a Sony IMX250 pixel by
   default), so a dark scene really collects fewer electrons.
1. **Auto-exposure.** The metered quantity is the log-average luminance ``L_avg``
   (Reinhard's key, robust to a tiny very bright sun disk). The camera needs an
   exposure-gain product ``H = t * g`` such that ``L_avg`` lands at ``auto_exposure_key``
   of full scale. Like a real auto-exposure loop it lengthens the exposure time ``t`` up
   to ``max_exposure_s`` first (longer is free of noise) and only then raises the
   analogue gain ``g`` up to ``max_gain``; past both limits the image stays dark (night
   away from the lamps). A fixed ``exposure`` (seconds, gain 1) is also possible.
2. **Veiling glare** (optical, before the sensor): energy above ``bloom_threshold`` of
   full scale is spread with a wide Gaussian (``bloom_radius_px``) and added with weight
   ``bloom_strength``.
3. **Sensor**, in electrons: a pixel collects ``electron_rate * L * t`` photo-electrons
   (electrons per second at 1 cd/m2: optics x pixel area x quantum efficiency) plus
   ``dark_current_e_s * t`` thermal electrons; the count is
   Poisson (shot noise), clipped at the full well ``full_well_e``; the read-out adds
   Gaussian read noise ``read_noise_e``; the dark level is subtracted (black-level
   calibration). The ADC maps ``full_well_e / g`` electrons to full scale, so at high gain
   fewer electrons fill the range and the relative shot and read noise grow — the night
   camera is noisy because it has few photons, not because the renderer is.
4. **Tone curve** ``v ** (1 / gamma)`` and 8-bit quantisation.

The primary output is a mono sensor (Rec. 709 luminance, noise drawn on it); RGB is
optional and draws its own per-channel noise. The same HDR, condition, exposure and rng
state give the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..conventions import REC709_LUMA
from ..scenario import ConditionSpec
from .photometry import electron_rate

REC709 = np.array(REC709_LUMA, np.float32)
LOG_EPS = 1e-4  # cd/m2: keeps black pixels (and sky at night) out of the log-average
MIN_EXPOSURE_S = 1e-6  # the shortest exposure an electronic shutter gives


@dataclass(frozen=True)
class Exposure:
    """Exposure time and analogue gain of one frame (shared by a synced stereo pair)."""

    time_s: float
    gain: float

    def scale(self, cond: ConditionSpec) -> float:
        """Rendered radiance -> fraction of full scale (before noise)."""
        return electron_rate(cond) * self.time_s * self.gain / cond.full_well_e


@dataclass
class CameraImage:
    gray_u8: np.ndarray  # (H, W) uint8
    rgb_u8: np.ndarray | None  # (H, W, 3) uint8 or None
    exposure: Exposure


def luminance(rgb: np.ndarray) -> np.ndarray:
    return np.asarray(rgb, np.float32)[..., :3] @ REC709


def log_average(lum: np.ndarray) -> float:
    return float(np.exp(np.mean(np.log(LOG_EPS + np.maximum(lum, 0.0)))))


def meter(lum: np.ndarray, cond: ConditionSpec) -> Exposure:
    """Auto-exposure: exposure time first, then gain (see module docstring)."""
    if cond.exposure != "auto":
        return Exposure(float(cond.exposure), 1.0)
    # fraction of full scale per unit radiance and unit H = t * g
    per_h = electron_rate(cond) / cond.full_well_e
    h = cond.auto_exposure_key / (per_h * max(log_average(lum), 1e-12))
    t = float(np.clip(h, MIN_EXPOSURE_S, cond.max_exposure_s))
    g = float(np.clip(h / t, 1.0, cond.max_gain))
    return Exposure(t, g)


def bloom(x: np.ndarray, strength: float, radius_px: float, threshold: float) -> np.ndarray:
    """Add veiling glare: blurred energy above ``threshold`` (x in fractions of full scale)."""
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


def sensor(x: np.ndarray, cond: ConditionSpec, exp: Exposure, rng: np.random.Generator | None) -> np.ndarray:
    """Fraction of full scale (noise-free) -> read-out in [0, 1]; ``rng=None``: no noise."""
    fw, g = float(cond.full_well_e), exp.gain
    signal_e = np.clip(x, 0.0, 4.0 * g) * (fw / g)  # > 4x full scale clips anyway
    dark_e = cond.dark_current_e_s * exp.time_s
    if rng is None:
        electrons = np.minimum(signal_e, fw)
    else:
        electrons = np.minimum(rng.poisson(signal_e + dark_e).astype(np.float32), fw) - dark_e
        if cond.read_noise_e > 0:
            electrons += rng.normal(0.0, cond.read_noise_e, size=x.shape).astype(np.float32)
    return np.clip(electrons * (g / fw), 0.0, 1.0).astype(np.float32)


def tone(v: np.ndarray, gamma: float) -> np.ndarray:
    return np.clip(np.rint(255.0 * np.power(v, 1.0 / gamma)), 0, 255).astype(np.uint8)


def tone_float(v: np.ndarray, gamma: float) -> np.ndarray:
    """The tone curve without quantisation (8-bit levels as floats), for noise metrics."""
    return 255.0 * np.power(np.clip(v, 0.0, 1.0), 1.0 / gamma)


def exposed(hdr_rgb: np.ndarray, cond: ConditionSpec, exp: Exposure) -> np.ndarray:
    """Radiance -> fraction of full scale with veiling glare, before the sensor."""
    return bloom(hdr_rgb * exp.scale(cond), cond.bloom_strength, cond.bloom_radius_px, cond.bloom_threshold)


def apply_camera_model(
    hdr_rgb: np.ndarray,
    cond: ConditionSpec,
    rng: np.random.Generator | None,
    exposure: Exposure | None = None,
    *,
    rgb: bool = False,
) -> CameraImage:
    """Radiance -> camera image; ``exposure=None`` meters it; ``rng=None`` switches noise off."""
    hdr = np.asarray(hdr_rgb, np.float32)
    if hdr.ndim != 3 or hdr.shape[2] < 3:
        raise ValueError(f"apply_camera_model: expected an (H, W, 3) radiance image, got {hdr.shape}")
    hdr = np.nan_to_num(hdr[..., :3], nan=0.0, posinf=0.0, neginf=0.0)
    lum = luminance(hdr)
    exp = meter(lum, cond) if exposure is None else exposure
    gray = tone(sensor(exposed(lum, cond, exp), cond, exp, rng), cond.gamma)
    colour = tone(sensor(exposed(hdr, cond, exp), cond, exp, rng), cond.gamma) if rgb else None
    return CameraImage(gray, colour, exp)
