"""How much of an image is renderer noise, how much sensor noise, and does fog obey Koschmieder.

Pure numpy/OpenCV on images the caller renders (``plvo-bench bench noise`` does):

* **Render noise** is measured against a converged reference that is itself rendered
  twice with independent seeds (A, B): ``var(X - (A+B)/2) - var(A - B)/4`` removes the
  reference's own residual variance, so a reference of a few hundred spp is enough. All
  images are compared after the same exposure and tone curve with the sensor switched
  off, in 8-bit levels.
* **Feature stability**: ORB keypoint repeatability (share of keypoints within 2 px of one
  in the other image, both ways) and the count of LSD segments >= 20 px, each against the
  reference.
* **Koschmieder**: ``I = J t + A (1 - t)``, ``t = exp(-beta d)`` with ``d`` the distance
  along the pixel's ray, ``J`` the same view without the medium (same light), fitted over
  all non-sky static pixels for ``beta`` and the airlight ``A`` (pixels whose depth
  changes by more than 5 % to a neighbour excluded: :func:`smooth_depth_mask`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import minimize_scalar

ORB_FEATURES = 2000
REPEAT_PX = 2.0
LSD_MIN_LEN_PX = 20.0


def render_noise_sigma(x: np.ndarray, ref_a: np.ndarray, ref_b: np.ndarray) -> float:
    """Std of ``x``'s deviation from the converged image, reference noise removed."""
    x, a, b = (np.asarray(v, np.float64) for v in (x, ref_a, ref_b))
    var = float(np.var(x - (a + b) / 2) - np.var(a - b) / 4)
    return float(np.sqrt(max(var, 0.0)))


def reference_sigma(ref_a: np.ndarray, ref_b: np.ndarray) -> float:
    """Residual noise of one reference render (from the A/B difference)."""
    return float(np.std(np.asarray(ref_a, np.float64) - np.asarray(ref_b, np.float64)) / np.sqrt(2))


def psnr(x: np.ndarray, ref_a: np.ndarray, ref_b: np.ndarray, peak: float = 255.0) -> float:
    """PSNR vs the converged image (mean squared error with the reference noise removed)."""
    x, a, b = (np.asarray(v, np.float64) for v in (x, ref_a, ref_b))
    mse = max(float(np.mean((x - (a + b) / 2) ** 2) - np.var(a - b) / 4), 1e-12)
    return float(10.0 * np.log10(peak**2 / mse))


def to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def orb_keypoints(img_u8: np.ndarray, n: int = ORB_FEATURES) -> np.ndarray:
    kps = cv2.ORB_create(n).detect(img_u8, None)  # type: ignore[attr-defined]  # not in cv2 stubs
    return np.array([k.pt for k in kps], np.float64).reshape(-1, 2)


def repeatability(a: np.ndarray, b: np.ndarray, px: float = REPEAT_PX) -> float:
    """Share of keypoints ``a`` with a keypoint of ``b`` within ``px`` pixels."""
    if len(a) == 0:
        return float("nan")
    if len(b) == 0:
        return 0.0
    d2 = np.full(len(a), np.inf)
    for s in range(0, len(b), 512):  # chunked: 2000 x 2000 distances at most at a time
        d2 = np.minimum(d2, ((a[:, None, :] - b[None, s : s + 512, :]) ** 2).sum(-1).min(1))
    return float(np.mean(d2 <= px * px))


def lsd_long_count(img_u8: np.ndarray, min_len: float = LSD_MIN_LEN_PX) -> int:
    lines = cv2.createLineSegmentDetector().detect(img_u8)[0]
    if lines is None:
        return 0
    s = lines.reshape(-1, 4)
    return int((np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1]) >= min_len).sum())


@dataclass
class FeatureStability:
    orb: int
    orb_ref: int
    orb_repeat: float  # share of the image's keypoints repeated in the reference
    orb_repeat_ref: float  # share of the reference's keypoints repeated in the image
    lsd: int
    lsd_ref: int

    @property
    def lsd_ratio(self) -> float:
        return self.lsd / self.lsd_ref if self.lsd_ref else float("nan")

    def to_dict(self) -> dict:
        return {
            "orb": self.orb,
            "orb_ref": self.orb_ref,
            "orb_repeatability": round(self.orb_repeat, 4),
            "orb_repeatability_of_ref": round(self.orb_repeat_ref, 4),
            "lsd20": self.lsd,
            "lsd20_ref": self.lsd_ref,
            "lsd20_ratio": round(self.lsd_ratio, 4),
        }


def feature_stability(img_u8: np.ndarray, ref_u8: np.ndarray) -> FeatureStability:
    k, kr = orb_keypoints(img_u8), orb_keypoints(ref_u8)
    return FeatureStability(
        len(k), len(kr), repeatability(k, kr), repeatability(kr, k), lsd_long_count(img_u8), lsd_long_count(ref_u8)
    )


@dataclass
class KoschmiederFit:
    beta: float  # fitted extinction (1/m)
    airlight: float  # fitted A (radiance)
    residual: float  # RMS residual / mean radiance over the fitted pixels
    pixels: int

    def to_dict(self) -> dict:
        return {"beta": self.beta, "airlight": self.airlight, "relative_residual": self.residual, "pixels": self.pixels}


def smooth_depth_mask(distance: np.ndarray, tol: float = 0.05) -> np.ndarray:
    """Pixels whose 4 neighbours lie within ``tol`` relative distance.

    A colour pixel integrates light over its whole footprint, the depth is taken at its
    centre; where depth changes fast inside a pixel (object edges, road near the horizon)
    the mean of ``exp(-beta d)`` over the footprint is not ``exp(-beta d_centre)``, and
    such pixels would bias the fitted beta low.
    """
    d = np.asarray(distance, np.float64)
    ok = np.isfinite(d) & (d > 0)
    p = np.pad(d, 1, mode="edge")
    for nb in (p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, :-2], p[1:-1, 2:]):
        with np.errstate(invalid="ignore", divide="ignore"):
            ok &= np.abs(nb - d) <= tol * d
    return ok


def fit_koschmieder(
    fogged: np.ndarray, clear: np.ndarray, distance: np.ndarray, mask: np.ndarray, beta_max: float = 1.0
) -> KoschmiederFit:
    """Least-squares ``beta`` and ``A`` of ``I = J t + A (1 - t)`` over ``mask``.

    For a given beta the best A is linear (closed form); beta is a bounded 1-D search.
    """
    m = np.asarray(mask, bool) & np.isfinite(distance) & (distance > 0)
    i, j, d = (np.asarray(v, np.float64)[m] for v in (fogged, clear, distance))
    if i.size < 10:
        raise ValueError(f"Koschmieder fit needs at least 10 pixels, got {i.size}")

    def airlight(beta: float) -> tuple[float, np.ndarray]:
        t = np.exp(-beta * d)
        w = 1.0 - t
        a = float(np.dot(w, i - j * t) / max(np.dot(w, w), 1e-12))
        return a, i - (j * t + a * w)

    res = minimize_scalar(
        lambda b: float(np.mean(airlight(b)[1] ** 2)),
        bounds=(1e-6, beta_max),
        method="bounded",
        options={"xatol": 1e-7},
    )
    a, r = airlight(float(res.x))
    return KoschmiederFit(float(res.x), a, float(np.sqrt(np.mean(r**2)) / max(np.mean(i), 1e-12)), int(i.size))
