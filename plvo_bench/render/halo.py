"""One spot lamp in an unbounded homogeneous fog: the lamp-halo check of plvo_path.

The same scene twice, once for ``plvo_path`` (closed-form fog, equiangular single scattering
of the lamp) and once for Mitsuba's ``volpath`` (free-flight sampling of the same medium, a
brute-force reference), and the halo's radial profile: mean radiance in rings around the
lamp's image. Nothing else is in the scene (no surfaces, no other light), so single
scattering is the whole answer: volpath's ``max_depth = 2`` stops paths after their first
scattering vertex (depth 1 = camera segment, 2 = one medium vertex whose next-event estimate
reaches the delta lamp), exactly the integral plvo_path estimates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HaloSetup:
    width: int = 64
    height: int = 48
    fov_deg: float = 60.0
    visibility_m: float = 40.0  # sigma_t = 3.912 / V
    albedo: float = 0.9
    phase_g: float = 0.85
    lamp_cd: float = 1000.0  # peak intensity of the spot (render unit: 1 cd/m2 radiance)
    lamp_pos: tuple[float, float, float] = (-2.0, 3.0, 15.0)  # Mitsuba frame: camera at 0 looking +z, +y up
    lamp_aim: tuple[float, float, float] | None = None  # point the spot looks at (None: straight down)
    cutoff_deg: float = 60.0
    beam_deg: float = 45.0
    box_half_m: float = 400.0  # the volpath fog cube (exp(-sigma_t x 400) ~ 1e-17 at V = 40 m)

    @property
    def sigma_t(self) -> float:
        return 3.912 / self.visibility_m


def _sensor(s: HaloSetup, spp: int, seed: int, medium: bool, crop: tuple[int, int, int] | None) -> dict:
    import mitsuba as mi

    d = {
        "type": "perspective",
        "fov_axis": "x",
        "fov": s.fov_deg,
        "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, 1, 0]),
        "film": {
            "type": "hdrfilm",
            "width": s.width,
            "height": s.height,
            "rfilter": {"type": "box"},
            "pixel_format": "rgb",
        },
        "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)},
    }
    if crop is not None:  # (x0, y0, size): a square window of the image, same camera
        d["film"].update(crop_offset_x=crop[0], crop_offset_y=crop[1], crop_width=crop[2], crop_height=crop[2])
    if medium:
        d["medium"] = {"type": "ref", "id": "fog"}
    return d


def _lamp(s: HaloSetup) -> dict:
    import mitsuba as mi

    p = list(s.lamp_pos)
    aim = [p[0], p[1] - 1.0, p[2]] if s.lamp_aim is None else list(s.lamp_aim)
    up = [0, 0, 1] if s.lamp_aim is None else [0, 1, 0]
    return {
        "type": "spot",
        "to_world": mi.ScalarTransform4f().look_at(origin=p, target=aim, up=up),
        "intensity": {"type": "rgb", "value": [s.lamp_cd] * 3},
        "cutoff_angle": s.cutoff_deg,
        "beam_width": s.beam_deg,
    }


def plvo_scene(s: HaloSetup, spp: int, seed: int = 0, scatter: bool = True, samples: int = 1, crop=None) -> dict:
    """plvo_path: fog glow 0 (the halo alone), the lamp's single scattering on camera rays."""
    from .integrator import NAME, register

    register()
    return {
        "type": "scene",
        "integrator": {
            "type": NAME,
            "max_depth": 2,
            "aux": False,
            "fog_sigma_t": s.sigma_t,
            "fog_radiance": 0.0,
            "fog_sigma_s": s.sigma_t * s.albedo if scatter else 0.0,
            "fog_phase_g": s.phase_g,
            "fog_scatter_samples": samples,
        },
        "cam": _sensor(s, spp, seed, medium=False, crop=crop),
        "lamp": _lamp(s),
    }


def volpath_scene(s: HaloSetup, spp: int, seed: int = 0, crop=None) -> dict:
    """Mitsuba volpath, single scattering only (max_depth 2), same medium in a null-BSDF cube."""
    import mitsuba as mi

    h = s.box_half_m
    return {
        "type": "scene",
        "integrator": {"type": "volpath", "max_depth": 2},
        "fog": {
            "type": "homogeneous",
            "id": "fog",
            "sigma_t": s.sigma_t,
            "albedo": s.albedo,
            "phase": {"type": "hg", "g": s.phase_g},
        },
        "fog_box": {
            "type": "cube",
            "bsdf": {"type": "null"},
            "interior": {"type": "ref", "id": "fog"},
            "to_world": mi.ScalarTransform4f().scale([h, h, h]),
        },
        "cam": _sensor(s, spp, seed, medium=True, crop=crop),
        "lamp": _lamp(s),
    }


def render_luminance(scene_dict: dict) -> np.ndarray:
    """(H, W) luminance of the scene's one sensor."""
    import mitsuba as mi

    img = np.asarray(mi.render(mi.load_dict(scene_dict)), np.float64)
    return img[..., :3] @ np.array([0.2126, 0.7152, 0.0722])


def lamp_pixel(s: HaloSetup) -> tuple[float, float]:
    """(column, row) of the lamp's image, continuous pixel coordinates (pixel centres at +0.5)."""
    x, y, z = s.lamp_pos
    f = s.width / 2 / np.tan(np.radians(s.fov_deg) / 2)
    # Mitsuba's camera: +x is image left, +y image up
    return s.width / 2 - f * x / z, s.height / 2 - f * y / z


def crop_around(s: HaloSetup, centre: tuple[float, float], size: int) -> tuple[int, int, int]:
    """A ``size`` x ``size`` window of the image around ``centre``, inside the image."""
    x0 = int(np.clip(round(centre[0] - size / 2), 0, s.width - size))
    y0 = int(np.clip(round(centre[1] - size / 2), 0, s.height - size))
    return x0, y0, size


def radial_profile(img: np.ndarray, centre: tuple[float, float], edges_px: np.ndarray, offset=(0, 0)) -> np.ndarray:
    """Mean of ``img`` in the rings edges[i] <= r < edges[i+1] around ``centre`` (pixel centres;
    ``offset``: the image's (x, y) origin in the full image, for crops)."""
    h, w = img.shape
    yy, xx = np.mgrid[0:h, 0:w] + np.array(offset[::-1])[:, None, None]
    r = np.hypot(xx + 0.5 - centre[0], yy + 0.5 - centre[1])
    out = []
    for lo, hi in zip(edges_px[:-1], edges_px[1:]):
        m = (r >= lo) & (r < hi)
        out.append(float(img[m].mean()) if m.any() else float("nan"))
    return np.array(out)
