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
   The shutter time must be known *before* a frame is rendered (it sets the motion blur),
   so the drive's exposures come from :class:`AutoExposureLoop`, a real camera's AE loop:
   frame ``k`` is exposed from the metered luminance of the frames before it, smoothed in
   log exposure with a time constant; :func:`meter` (same-frame metering) remains for
   single images.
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


def target_product(log_avg: float, cond: ConditionSpec) -> float:
    """The exposure-gain product ``H = t * g`` that puts a log-average luminance at the key."""
    # fraction of full scale per unit radiance and unit H = t * g
    per_h = electron_rate(cond) / cond.full_well_e
    return cond.auto_exposure_key / (per_h * max(float(log_avg), 1e-12))


def split_product(h: float, cond: ConditionSpec) -> Exposure:
    """``H = t * g`` -> exposure time first (up to ``max_exposure_s``), then gain."""
    t = float(np.clip(h, MIN_EXPOSURE_S, cond.max_exposure_s))
    g = float(np.clip(h / t, 1.0, cond.max_gain))
    return Exposure(t, g)


def meter(lum: np.ndarray, cond: ConditionSpec) -> Exposure:
    """Auto-exposure from this very image: exposure time first, then gain (module docstring)."""
    if cond.exposure != "auto":
        return Exposure(float(cond.exposure), 1.0)
    return split_product(target_product(log_average(lum), cond), cond)


# The loop's weights beyond this many time constants hold under e^-7 = 0.09 % of the total:
# truncating there makes frame k's exposure depend on a bounded history (a work unit that
# starts mid-drive meters only that window) at no visible cost.
AE_WINDOW_TAUS = 7.0


@dataclass(frozen=True)
class AutoExposureLoop:
    """A camera's auto-exposure loop: exposure of frame ``k`` from the frames before it.

    ``log H_k = sum_i w_i log H*(m_{k-i})``, ``i = 1..N``: ``H*(m)`` is the product that
    puts metered log-average luminance ``m`` at the key (:func:`target_product`), ``w_i`` the
    weights of a first-order low-pass of time constant ``tau`` sampled at the frame interval
    ``dt``: ``w_i ~ alpha (1 - alpha)^(i-1)`` with ``alpha = 1 - exp(-dt / tau)``, truncated at
    ``N = ceil(AE_WINDOW_TAUS * tau / dt)`` frames and renormalised. So after a step in scene
    brightness the log exposure closes ``1 - exp(-n dt / tau)`` of the gap ``n`` frames later
    (one frame of lag: frame k never sees its own light); ``tau = 0`` exposes each frame for
    the one before it. Frames before the first count as the first frame (the camera was
    already looking at it), whose reading is a metering pre-pass of frame 0 itself. Pure and
    stateless: the same readings give the same exposures, in any order or work unit.
    """

    time_constant_s: float
    frame_interval_s: float

    @property
    def alpha(self) -> float:
        if self.time_constant_s <= 0:
            return 1.0
        return float(1.0 - np.exp(-self.frame_interval_s / self.time_constant_s))

    @property
    def window(self) -> int:
        if self.alpha >= 1.0:
            return 1
        return max(1, int(np.ceil(AE_WINDOW_TAUS * self.time_constant_s / self.frame_interval_s)))

    def weights(self) -> np.ndarray:
        """(N,) weights of frames k-1, k-2, ..., k-N (sum 1)."""
        w = self.alpha * (1.0 - self.alpha) ** np.arange(self.window)
        return w / w.sum()

    def history(self, k: int) -> list[int]:
        """Frames whose metering reading frame ``k``'s exposure needs."""
        if k <= 0:
            return [0]
        return list(range(max(0, k - self.window), k))

    def log_product(self, k: int, readings: dict[int, float], cond: ConditionSpec) -> float:
        """``log H_k`` from metered log-average luminances ``readings[j]`` (frames of history)."""
        missing = [j for j in self.history(k) if j not in readings]
        if missing:
            raise KeyError(f"auto-exposure of frame {k} needs the metering readings of frames {missing}")
        if k <= 0:
            return float(np.log(target_product(readings[0], cond)))
        idx = [max(0, k - i) for i in range(1, self.window + 1)]
        logs = np.array([np.log(target_product(readings[j], cond)) for j in idx])
        return float(self.weights() @ logs)

    def exposure(self, k: int, readings: dict[int, float], cond: ConditionSpec) -> Exposure:
        """Frame ``k``'s exposure (a fixed ``cond.exposure`` needs no readings)."""
        if cond.exposure != "auto":
            return Exposure(float(cond.exposure), 1.0)
        return split_product(float(np.exp(self.log_product(k, readings, cond))), cond)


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
