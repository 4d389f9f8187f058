"""Light in physical units: render units, the lights of a condition, a lux meter, the sensor.

Pure numpy (no Mitsuba): the scene builder turns what this module describes into Mitsuba
emitters, and the lux meter evaluates the *same* description in closed form, so the meter
reads what the renderer lights.

Render units
------------
The renderer is linear RGB with Rec. 709 primaries (:data:`plvo_bench.conventions.REC709_LUMA`
gives the luminance ``Y``). **One render radiance unit is 1/683 W/(m2 sr)** of 555-nm-equivalent
radiance (:data:`RENDER_UNIT_W_M2_SR`), so with the luminous efficacy 683 lm/W a render
radiance of luminance ``Y = 1`` is exactly **1 cd/m2**. Every emitter parameter of the scene is
therefore photometric: a directional light's ``irradiance`` is its normal illuminance in lux, a
constant environment's and an area emitter's ``radiance`` are luminances in cd/m2, a spot's
``intensity`` is a luminous intensity in cd, and a rendered pixel is a luminance in cd/m2.
Colours of emitters are normalised to ``Y = 1`` (:func:`unit_luminance_rgb`), so the
photometric value is carried by one scale.

Lights of a condition (:func:`condition_lights`)
------------------------------------------------
* **Street lamps**: a Mitsuba ``spot`` pointing down whose ``texture`` is a batwing
  distribution, ``I(theta) = I0 min(1 / cos^3 theta, LAMP_PEAK_RATIO)`` (the flat-field part
  gives a uniform pool under the lamp, the capped part spreads light along the street, as a
  road luminaire's batwing does), times Mitsuba's own linear fade from ``beam_width`` to
  ``cutoff_angle`` (a full cut-off: no light above ``cutoff``). ``I0`` follows from the lamp's
  luminous flux ``lamp_flux_lm``: ``Phi = I0 * Omega_eff`` with ``Omega_eff`` the profile's
  integral over the sphere (:func:`profile_solid_angle_sr`).
* **Headlights** (other cars' and the ego car's): a low-beam pattern with a sharp horizontal
  cut-off (:func:`low_beam_profile`): below the cut-off line 0.57 deg under the horizon (ECE's
  1 % line) a hot spot 1.5 deg down, Gaussian in both angles; above it only a residual of
  :data:`LOW_BEAM_GLARE_RATIO` of the peak; symmetric left/right (no 15 deg kink, so it is
  valid for either traffic side). ``headlight_intensity_cd`` is the peak intensity of one lamp.
  The pattern is aimed horizontally along the car's heading (the aim is in the pattern).
* **Sun** (directional, ``sun_illuminance_lux`` on a plane normal to it) and **sky** (constant
  environment of luminance ``sky_luminance_cd_m2``).

Lux meter (:class:`RoadMeter`)
------------------------------
Horizontal illuminance at points on the lane centre ahead of the camera (default 10 m),
computed from the lights, not from the image, per source:

* sun: ``E_n cos(incidence)``, **shadowed** (one ray to the sun against the world's meshes);
* sky: ``pi L_sky * V`` with ``V`` the cosine-weighted share of :data:`SKY_DIRECTIONS`
  stratified hemisphere directions that reach the sky unoccluded (``V = 1`` gives the textbook
  ``pi L`` of an open horizontal plane); fog: the same with the fog's own glow
  ``L_fog (1 - t)`` in front of an occluder at distance ``d`` (``t = exp(-sigma_t d)``);
* delta lights: ``I(direction) cos(incidence) / d^2`` with the exact spot profile Mitsuba
  evaluates (falloff and texture, bilinear, as in ``spot``), **shadowed** by a ray to the light.

Only direct light is counted: light reflected by facades and the road (the renderer's
indirect bounces) is not, so the meter reads a few per cent to ~20 % (narrow canyons) below
the total irradiance; in fog the glow of the fog in front of an occluder is counted, the
surface behind it is not.

Sensor (:data:`IMX250`, :func:`electron_rate`)
---------------------------------------------
A pixel of a sensor behind a photopic (V-lambda) filter collects ``QE * A_pixel *
PHOTONS_PER_LM_555`` electrons per lux-second of sensor-plane illuminance; the lens maps a
scene luminance ``L`` to ``E = pi T L / (4 N^2)`` on the sensor (camera equation, object at
infinity, on axis; the cos^4 fall-off towards the corners is ignored).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..conventions import REC709_LUMA
from ..scenario import FOG_KINDS

if TYPE_CHECKING:  # scenario imports nothing from render/; keep the import type-only
    from ..scenario import ConditionSpec
    from ..world.types import Light, World, WorldObject

# ----------------------------------------------------------------------------- units

LUMINOUS_EFFICACY_LM_W = 683.0  # lm/W at 555 nm (the SI definition of the candela)
RENDER_UNIT_W_M2_SR = 1.0 / LUMINOUS_EFFICACY_LM_W  # one render radiance unit, W/(m2 sr)
CD_M2_PER_RENDER_UNIT = LUMINOUS_EFFICACY_LM_W * RENDER_UNIT_W_M2_SR  # = 1 by construction
_LUMA = np.asarray(REC709_LUMA, np.float64)
# Photons per second in one lumen of 555 nm light: 1 / (683 lm/W * h c / 555 nm).
_PLANCK_J_S, _C_M_S = 6.62607015e-34, 299_792_458.0
PHOTONS_PER_LM_555 = 1.0 / (LUMINOUS_EFFICACY_LM_W * _PLANCK_J_S * _C_M_S / 555e-9)


def luminance_cd_m2(rgb: np.ndarray) -> np.ndarray:
    """Render radiance (..., 3) -> luminance in cd/m2 (also: render irradiance -> lux)."""
    return np.asarray(rgb, np.float64)[..., :3] @ _LUMA * CD_M2_PER_RENDER_UNIT


def radiance_w_m2_sr(rgb: np.ndarray) -> np.ndarray:
    """Render radiance (..., 3) -> 555-nm-equivalent radiance in W/(m2 sr) (luminance / 683)."""
    return luminance_cd_m2(rgb) / LUMINOUS_EFFICACY_LM_W


def unit_luminance_rgb(rgb) -> np.ndarray:
    """An emitter colour scaled to luminance Y = 1 (its photometric value is a separate scale)."""
    c = np.asarray(rgb, np.float64)
    y = float(c @ _LUMA)
    if not y > 0:
        raise ValueError(f"emitter colour {tuple(c)} has no luminance")
    return c / y


# ----------------------------------------------------------------------------- spot profiles


@dataclass(frozen=True, eq=False)
class SpotProfile:
    """Relative intensity of a Mitsuba ``spot`` (peak 1): texture x linear angular fade.

    Reproduces ``spot``'s evaluation in Mitsuba 3.9.1 (checked against it in
    tests/test_photometry.py): for a local direction ``d`` (spot axis +z),
    ``uv = 0.5 + 0.5 (d_x, d_y) / (d_z tan(cutoff))`` looks up ``texture`` (row 0 at v = 0,
    bilinear, clamped), times 1 inside ``beam_deg`` and ``(cutoff - theta) / (cutoff - beam)``
    up to ``cutoff_deg``, 0 beyond.
    """

    name: str
    cutoff_deg: float
    beam_deg: float
    texture: np.ndarray | None = None  # (H, W) float32 in [0, 1]; None = constant 1

    def relative(self, d_local: np.ndarray) -> np.ndarray:
        d = np.asarray(d_local, np.float64).reshape(-1, 3)
        d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        cos_t = d[:, 2]
        cut, beam = np.radians(self.cutoff_deg), np.radians(self.beam_deg)
        theta = np.arccos(np.clip(cos_t, -1.0, 1.0))
        fade = np.where(cos_t >= np.cos(beam), 1.0, (cut - theta) / (cut - beam))
        out = np.where(cos_t > np.cos(cut), fade, 0.0)
        if self.texture is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                k = 1.0 / (np.maximum(cos_t, 1e-12) * np.tan(cut))
                u, v = 0.5 + 0.5 * d[:, 0] * k, 0.5 + 0.5 * d[:, 1] * k
            tex = np.where(out > 0, _bilinear_clamped(self.texture, u, v), 0.0)
            out = out * tex
        return out


def _bilinear_clamped(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Mitsuba ``bitmap`` lookup: texel centres at (i + 0.5) / res, bilinear, clamp wrap."""
    h, w = tex.shape
    x = np.nan_to_num(u, nan=0.0) * w - 0.5
    y = np.nan_to_num(v, nan=0.0) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    xi0, yi0 = np.clip(x0, 0, w - 1).astype(np.int64), np.clip(y0, 0, h - 1).astype(np.int64)
    xi1, yi1 = np.clip(x0 + 1, 0, w - 1).astype(np.int64), np.clip(y0 + 1, 0, h - 1).astype(np.int64)
    t = np.asarray(tex, np.float64)
    return (
        t[yi0, xi0] * (1 - fx) * (1 - fy)
        + t[yi0, xi1] * fx * (1 - fy)
        + t[yi1, xi0] * (1 - fx) * fy
        + t[yi1, xi1] * fx * fy
    )


def _tan_grid(cutoff_deg: float, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel-centre directions (x/z, y/z) of a spot texture of the given size."""
    tc = np.tan(np.radians(cutoff_deg))
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    return np.meshgrid((2 * u - 1) * tc, (2 * v - 1) * tc)


@functools.lru_cache(maxsize=64)  # profiles are cached singletons (hashed by identity)
def profile_solid_angle_sr(profile: SpotProfile, n: int = 1024) -> float:
    """``Omega_eff = integral of relative(d) dOmega`` (sr): flux = peak intensity x this.

    Midpoint rule on the tan-plane square that holds the cutoff cone, where a direction
    ``(x, y, 1)`` covers ``dOmega = dx dy / (1 + x^2 + y^2)^(3/2)``.
    """
    tc = np.tan(np.radians(profile.cutoff_deg))
    s = (np.arange(n) + 0.5) / n * 2 * tc - tc
    x, y = np.meshgrid(s, s)
    d = np.stack([x, y, np.ones_like(x)], axis=-1).reshape(-1, 3)
    rel = profile.relative(d).reshape(n, n)
    dA = (2 * tc / n) ** 2
    return float(np.sum(rel * dA / (1 + x**2 + y**2) ** 1.5))


LAMP_PEAK_RATIO = 3.0  # batwing peak / nadir intensity, typical of road luminaires (2.5-4)
LAMP_FADE_DEG = 10.0  # width of the fade to zero below the cut-off angle
LAMP_TEXTURE_PX = 256


@functools.lru_cache(maxsize=16)
def street_lamp_profile(cutoff_deg: float) -> SpotProfile:
    """Batwing road-luminaire distribution (module docstring), peak normalised to 1."""
    x, y = _tan_grid(cutoff_deg, LAMP_TEXTURE_PX, LAMP_TEXTURE_PX)
    sec3 = (1 + x**2 + y**2) ** 1.5  # 1 / cos^3 theta of each texel's direction
    tex = (np.minimum(sec3, LAMP_PEAK_RATIO) / LAMP_PEAK_RATIO).astype(np.float32)
    tex.setflags(write=False)
    return SpotProfile("street_lamp", float(cutoff_deg), float(cutoff_deg) - LAMP_FADE_DEG, tex)


LOW_BEAM_CUTOFF_LINE_DEG = -0.57  # the cut-off line: 1 % (0.57 deg) below the horizon
LOW_BEAM_HOTSPOT_DEG = -1.5  # hot spot elevation
LOW_BEAM_SIGMA_UP_DEG = 0.6  # vertical spread between hot spot and cut-off line
LOW_BEAM_SIGMA_DOWN_DEG = 4.0  # vertical spread below the hot spot: lights the road from ~5 m
LOW_BEAM_SIGMA_H_DEG = (9.0, 25.0)  # horizontal spreads of the hot spot and the wide fill
LOW_BEAM_FILL = 0.25  # share of the wide fill in the horizontal profile
LOW_BEAM_EDGE_DEG = 0.1  # width of the cut-off's step (a sharp cut-off)
LOW_BEAM_GLARE_RATIO = 0.02  # residual above the cut-off (ECE: B50L <= ~1-3 % of the peak)
LOW_BEAM_HALF_WIDTH_DEG = 45.0  # the spot's cutoff_angle: the pattern spans +-45 deg
LOW_BEAM_TEXTURE_PX = (512, 2048)  # (width, height): fine rows resolve the cut-off step


@functools.lru_cache(maxsize=4)
def low_beam_profile() -> SpotProfile:
    """Low-beam pattern in the spot frame (local x = left, y = up, z = heading), peak 1."""
    w, h = LOW_BEAM_TEXTURE_PX
    x, y = _tan_grid(LOW_BEAM_HALF_WIDTH_DEG, w, h)
    hor = np.degrees(np.arctan(x))
    ver = np.degrees(np.arctan2(y, np.hypot(1.0, x)))
    (sh, sw), f = LOW_BEAM_SIGMA_H_DEG, LOW_BEAM_FILL
    horiz = (1 - f) * np.exp(-0.5 * (hor / sh) ** 2) + f * np.exp(-0.5 * (hor / sw) ** 2)
    dv = ver - LOW_BEAM_HOTSPOT_DEG
    vert = np.exp(-0.5 * (dv / np.where(dv > 0, LOW_BEAM_SIGMA_UP_DEG, LOW_BEAM_SIGMA_DOWN_DEG)) ** 2)
    step = 0.5 * (1.0 - np.tanh((ver - LOW_BEAM_CUTOFF_LINE_DEG) / (LOW_BEAM_EDGE_DEG / 2)))  # logistic
    pattern = horiz * (vert * step + LOW_BEAM_GLARE_RATIO * (1 - step))
    tex = (pattern / pattern.max()).astype(np.float32)
    tex.setflags(write=False)
    # beam = cutoff - 1 deg: Mitsuba's fade only trims the outermost degree of the +-45 deg field
    return SpotProfile("low_beam", LOW_BEAM_HALF_WIDTH_DEG, LOW_BEAM_HALF_WIDTH_DEG - 1.0, tex)


def low_beam_glare_intensity_cd(peak_cd: float) -> float:
    """Intensity towards an oncoming driver (1 deg above the horizon, straight ahead)."""
    up = np.radians(1.0)
    return float(peak_cd * low_beam_profile().relative(np.array([0.0, np.sin(up), np.cos(up)]))[0])


# ----------------------------------------------------------------------------- frames


def frame_with_z(direction: np.ndarray) -> np.ndarray:
    """A rotation whose +z column is ``direction`` (spot lights shine along local +z)."""
    z = np.asarray(direction, float) / np.linalg.norm(direction)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def ego_vehicle_pose(T_world_left: np.ndarray) -> np.ndarray:
    """Ego vehicle frame (+x heading, +z up) from the camera pose, as an actor's frame.

    Origin on the road (world z = 0, the ground plane) below the left camera. The heading is
    the camera's optical axis projected on the ground, so a camera pitch does not tilt the
    car's headlights.
    """
    T = np.asarray(T_world_left, float)
    fwd = T[:3, 2].copy()
    fwd[2] = 0.0
    n = np.linalg.norm(fwd)
    if n < 1e-9:
        raise ValueError("ego_vehicle_pose: the camera looks straight up or down")
    fwd /= n
    up = np.array([0.0, 0.0, 1.0])
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2] = fwd, np.cross(up, fwd), up
    out[:3, 3] = [T[0, 3], T[1, 3], 0.0]
    return out


# Ego low beams in the ego vehicle frame: 1.8 m ahead of the camera, 0.65 m above the road,
# 0.65 m either side of the car's centre line (the rig's centre, half a baseline right).
EGO_HEADLIGHT_AHEAD_M = 1.8
EGO_HEADLIGHT_HEIGHT_M = 0.65
EGO_HEADLIGHT_HALF_TRACK_M = 0.65
HEADLIGHT_COLOUR = (1.0, 0.95, 0.85)


# ----------------------------------------------------------------------------- lights


@dataclass(frozen=True, eq=False)
class PhysLight:
    """One delta light of a condition in photometric units.

    ``T_local`` places the light (its +z = spot axis) in its parent's frame: the world
    (``parent`` None), an actor (its name) or the ego vehicle (``"ego"``, see
    :func:`ego_vehicle_pose`). ``intensity_cd`` is the peak luminous intensity, the
    Mitsuba ``intensity`` scale; the direction-dependent intensity is
    ``intensity_cd * profile.relative(d_local)`` (point lights: no profile, isotropic).
    """

    key: str
    group: str  # street_lamp | headlight | ego_headlight
    kind: str  # spot | point
    T_local: np.ndarray
    parent: str | None
    intensity_cd: float
    colour: np.ndarray  # linear RGB with luminance 1
    profile: SpotProfile | None

    def intensity_rgb(self) -> list[float]:
        return (self.colour * self.intensity_cd).tolist()

    def flux_lm(self) -> float:
        if self.profile is None:
            return 4 * np.pi * self.intensity_cd
        return self.intensity_cd * profile_solid_angle_sr(self.profile)


def lamp_peak_intensity_cd(flux_lm: float, cutoff_deg: float) -> float:
    """Peak intensity of a street lamp of luminous flux ``flux_lm`` (batwing profile)."""
    return float(flux_lm) / profile_solid_angle_sr(street_lamp_profile(float(cutoff_deg)))


def _light_from_world(i: int, light: Light, cond: ConditionSpec) -> PhysLight | None:
    if light.kind not in ("spot", "point"):
        raise ValueError(f"light {i}: kind must be 'spot' or 'point', got {light.kind!r}")
    headlight = light.group == "headlight"
    if not (cond.headlights_on if headlight else cond.lamps_on):
        return None
    T = np.eye(4)
    T[:3, 3] = light.position
    if headlight:
        d = np.array([light.direction[0], light.direction[1], 0.0])  # the aim is in the pattern
        T[:3, :3] = frame_with_z(d)
        profile = low_beam_profile() if light.kind == "spot" else None
        peak = cond.headlight_intensity_cd
    else:
        T[:3, :3] = frame_with_z(light.direction) if light.kind == "spot" else np.eye(3)
        profile = street_lamp_profile(float(light.cutoff_deg)) if light.kind == "spot" else None
        if profile is None:
            peak = cond.lamp_flux_lm / (4 * np.pi)
        else:
            peak = lamp_peak_intensity_cd(cond.lamp_flux_lm, light.cutoff_deg)
    return PhysLight(
        f"light_{i}",
        light.group,
        light.kind,
        T,
        light.actor,
        float(peak * light.intensity),
        unit_luminance_rgb(light.color),
        profile,
    )


def ego_headlights(cond: ConditionSpec, baseline_m: float) -> list[PhysLight]:
    """The ego car's two low beams (parent ``"ego"``), or none when they are off."""
    if not cond.ego_headlights_on:
        return []
    out = []
    for k, side in enumerate((1.0, -1.0)):
        T = np.eye(4)
        T[:3, :3] = frame_with_z(np.array([1.0, 0.0, 0.0]))
        T[:3, 3] = [
            EGO_HEADLIGHT_AHEAD_M,
            -baseline_m / 2 + side * EGO_HEADLIGHT_HALF_TRACK_M,
            EGO_HEADLIGHT_HEIGHT_M,
        ]
        out.append(
            PhysLight(
                f"ego_light_{k}",
                "ego_headlight",
                "spot",
                T,
                "ego",
                float(cond.headlight_intensity_cd),
                unit_luminance_rgb(HEADLIGHT_COLOUR),
                low_beam_profile(),
            )
        )
    return out


def condition_lights(world: World, cond: ConditionSpec, *, baseline_m: float) -> list[PhysLight]:
    """Every delta light switched on in ``cond`` (street lamps, headlights, ego low beams)."""
    out = [pl for i, light in enumerate(world.lights) if (pl := _light_from_world(i, light, cond)) is not None]
    return out + ego_headlights(cond, baseline_m)


def light_world_transform(pl: PhysLight, poses: dict[str, np.ndarray], T_world_vehicle: np.ndarray) -> np.ndarray:
    """World transform of a light at the time ``poses`` (actor poses) and the ego pose refer to."""
    if pl.parent is None:
        return pl.T_local
    parent = T_world_vehicle if pl.parent == "ego" else poses[pl.parent]
    return parent @ pl.T_local


# ----------------------------------------------------------------------------- visible emitters

# With Mitsuba's own integrators (the scalar fallback) visible emitters light the scene as
# well, so there they carry at most this share of their paired delta light's flux.
FALLBACK_VISIBLE_FLUX_SHARE = 0.01


def facing_area_m2(vertices: np.ndarray, faces: np.ndarray, direction) -> float:
    """Area of the faces whose normal points along ``direction`` (cos > 0.5)."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area2 = np.linalg.norm(n, axis=1)
    cos = (n @ np.asarray(direction, float)) / np.maximum(area2, 1e-300)
    return float(area2[cos > 0.5].sum() / 2)


def lamp_head_luminance_cd_m2(flux_lm: float, emitting_area_m2: float) -> float:
    """A Lambertian lamp cover of area A emitting the lamp's flux: ``L = Phi / (pi A)``."""
    return float(flux_lm) / (np.pi * max(emitting_area_m2, 1e-9))


def headlight_lens_luminance_cd_m2(peak_cd: float, lens_area_m2: float) -> float:
    """A lens seen from an oncoming driver: glare intensity over the lens area."""
    return low_beam_glare_intensity_cd(peak_cd) / max(lens_area_m2, 1e-9)


# ----------------------------------------------------------------------------- lit windows


def window_groups(vertices: np.ndarray, faces: np.ndarray, tol_m: float = 1e-3) -> np.ndarray:
    """Per face, the id of its window: faces joined by a shared vertex position.

    Window panes are split at facade grid columns, so one window is several quads that touch;
    two windows never touch (the wall between them is >= 0.3 m wide).
    """
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    _, pos_id = np.unique(np.round(v / tol_m).astype(np.int64), axis=0, return_inverse=True)
    pos_id = pos_id.ravel()
    nf, npos = len(f), int(pos_id.max()) + 1
    rows = np.repeat(np.arange(nf), 3)
    inc = coo_matrix((np.ones(3 * nf), (rows, pos_id[f].ravel())), shape=(nf, npos)).tocsr()
    adj = inc @ inc.T
    return connected_components(adj, directed=False)[1]


def lit_window_faces(obj: WorldObject, share: float, seed: int) -> np.ndarray:
    """Boolean per face of a glass object: True where its window is lit (seeded choice)."""
    groups = window_groups(obj.vertices, obj.faces)
    n = int(groups.max()) + 1 if len(groups) else 0
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, obj.instance_id, 0x57494E]))
    lit = rng.random(n) < float(share)
    return lit[groups]


# ----------------------------------------------------------------------------- occlusion


class Occluder:
    """Segment tests against the world's triangles (static ones indexed in a 2D grid).

    Möller-Trumbore on the triangles of the grid cells a segment crosses; the segment is
    first clipped to the occluders' bounding box, so sky rays stay short.
    """

    def __init__(self, triangles: np.ndarray, cell_m: float = 4.0):
        tri = np.asarray(triangles, np.float64).reshape(-1, 3, 3)
        self.tri, self.cell = tri, float(cell_m)
        self.lo = tri.reshape(-1, 3).min(axis=0) - 1e-3 if len(tri) else np.zeros(3)
        self.hi = tri.reshape(-1, 3).max(axis=0) + 1e-3 if len(tri) else np.zeros(3)
        self.n = np.maximum(np.ceil((self.hi[:2] - self.lo[:2]) / self.cell).astype(np.int64), 1)
        tlo = np.floor((tri.min(axis=1)[:, :2] - self.lo[:2]) / self.cell).astype(np.int64)
        thi = np.floor((tri.max(axis=1)[:, :2] - self.lo[:2]) / self.cell).astype(np.int64)
        tlo, thi = np.clip(tlo, 0, self.n - 1), np.clip(thi, 0, self.n - 1)
        cells, owners = [], []
        for t in range(len(tri)):  # one-off index build: a few ms per thousand triangles
            xs = np.arange(tlo[t, 0], thi[t, 0] + 1)
            ys = np.arange(tlo[t, 1], thi[t, 1] + 1)
            c = (xs[:, None] * self.n[1] + ys[None, :]).ravel()
            cells.append(c)
            owners.append(np.full(len(c), t))
        cells_a = np.concatenate(cells) if cells else np.zeros(0, np.int64)
        owners_a = np.concatenate(owners) if owners else np.zeros(0, np.int64)
        order = np.argsort(cells_a, kind="stable")
        self._owners = owners_a[order]
        self._start = np.searchsorted(cells_a[order], np.arange(int(self.n[0] * self.n[1]) + 1))

    @classmethod
    def from_objects(cls, objects: list[tuple[np.ndarray, np.ndarray]], cell_m: float = 4.0) -> Occluder:
        tris = [np.asarray(v, float)[np.asarray(f, np.int64)] for v, f in objects if len(f)]
        return cls(np.concatenate(tris) if tris else np.zeros((0, 3, 3)), cell_m)

    def _clip(self, o: np.ndarray, d: np.ndarray, tmax: float) -> tuple[float, float]:
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (self.lo - o) / d, (self.hi - o) / d
        t1 = np.where(np.isnan(t1), -np.inf, t1)
        t2 = np.where(np.isnan(t2), np.inf, t2)
        return max(0.0, float(np.max(np.minimum(t1, t2)))), min(tmax, float(np.min(np.maximum(t1, t2))))

    def _candidates(self, o: np.ndarray, d: np.ndarray, t0: float, t1: float) -> np.ndarray:
        steps = max(2, int(np.ceil((t1 - t0) * np.hypot(d[0], d[1]) / (0.5 * self.cell))) + 1)
        p = o[:2] + np.linspace(t0, t1, steps)[:, None] * d[:2]
        ij = np.clip(np.floor((p - self.lo[:2]) / self.cell).astype(np.int64), 0, self.n - 1)
        cells = np.unique(ij[:, 0] * self.n[1] + ij[:, 1])
        parts = [self._owners[self._start[c] : self._start[c + 1]] for c in cells]
        return np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)

    def first_hit(self, origin, direction, tmax: float = np.inf) -> float:
        """Distance to the first triangle along the ray within ``tmax`` (inf: none)."""
        o, d = np.asarray(origin, float), np.asarray(direction, float)
        d = d / np.linalg.norm(d)
        if not len(self.tri):
            return np.inf
        t0, t1 = self._clip(o, d, tmax)
        if t1 <= t0:
            return np.inf
        cand = self._candidates(o, d, t0, t1)
        return _moller_trumbore(self.tri[cand], o, d, tmax) if len(cand) else np.inf

    def blocked(self, p, q, eps: float = 1e-3) -> bool:
        """True when a triangle lies on the segment p -> q (ends excluded by ``eps`` metres)."""
        p, q = np.asarray(p, float), np.asarray(q, float)
        dist = float(np.linalg.norm(q - p))
        return self.first_hit(p, (q - p) / dist, dist - eps) < dist - eps


def _moller_trumbore(tri: np.ndarray, o: np.ndarray, d: np.ndarray, tmax: float, eps: float = 1e-9) -> float:
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pv = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, pv)
    ok = np.abs(det) > eps
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = o - tri[:, 0]
    u = np.einsum("ij,ij->i", tv, pv) * inv
    qv = np.cross(tv, e1)
    v = (qv @ d) * inv
    t = np.einsum("ij,ij->i", e2, qv) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6) & (t < tmax)
    return float(t[hit].min()) if hit.any() else np.inf


# ----------------------------------------------------------------------------- lux meter

SKY_STRATA = (16, 16)  # cosine-weighted hemisphere directions: 16 x 16 = 256 strata
SKY_DIRECTIONS = SKY_STRATA[0] * SKY_STRATA[1]
METER_HEIGHT_M = 0.01  # meter points sit 1 cm above the asphalt (over the 5 mm markings)
SOURCES = ("sun", "sky", "fog", "street_lamp", "headlight", "ego_headlight")


def cosine_directions(normal) -> np.ndarray:
    """Deterministic stratified cosine-weighted directions about ``normal`` (each weight 1/N)."""
    nu, nv = SKY_STRATA
    a, b = np.meshgrid((np.arange(nu) + 0.5) / nu, (np.arange(nv) + 0.5) / nv)
    r, phi = np.sqrt(a.ravel()), 2 * np.pi * b.ravel()
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1 - r**2))], axis=1)
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    return local @ frame_with_z(n).T


def sun_direction_from(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Unit vector towards the sun (elevation above the horizon, azimuth CCW from +x)."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def delta_illuminance_lux(pl: PhysLight, T_world_light: np.ndarray, point: np.ndarray, normal: np.ndarray) -> float:
    """``I(direction) cos(incidence) / d^2`` of one delta light, unshadowed."""
    to_light = T_world_light[:3, 3] - point
    d2 = float(to_light @ to_light)
    w = to_light / np.sqrt(d2)
    cos_inc = float(w @ normal)
    if cos_inc <= 0:
        return 0.0
    rel = 1.0 if pl.profile is None else float(pl.profile.relative((-w) @ T_world_light[:3, :3])[0])
    return pl.intensity_cd * rel * cos_inc / d2


@dataclass
class Illuminance:
    """Illuminance in lux at one point, per source (``SOURCES``), with the sky view factor."""

    by_source: dict[str, float] = field(default_factory=lambda: {s: 0.0 for s in SOURCES})
    sky_view: float = 1.0

    @property
    def lux(self) -> float:
        return float(sum(self.by_source.values()))

    @property
    def outside_headlights_lux(self) -> float:
        """Everything but headlights: what a point outside every beam would receive."""
        return self.lux - self.by_source["headlight"] - self.by_source["ego_headlight"]

    def to_dict(self) -> dict:
        return {
            "lux": round(self.lux, 6),
            "outside_headlights_lux": round(self.outside_headlights_lux, 6),
            "sky_view": round(self.sky_view, 4),
            "by_source": {k: round(v, 6) for k, v in self.by_source.items()},
        }


class RoadMeter:
    """Lux meter of one world and rig: horizontal illuminance on the lane ahead, per frame.

    Build once per drive (it indexes the static meshes); :meth:`measure` takes a condition,
    the frame time and the left camera pose.
    """

    def __init__(self, world: World, *, baseline_m: float, shadows: bool = True):
        self.world, self.baseline_m = world, float(baseline_m)
        self.shadows = bool(shadows)
        static = [(o.vertices, o.faces) for o in world.objects if o.actor is None]
        self.static = Occluder.from_objects(static) if shadows else Occluder(np.zeros((0, 3, 3)))

    def occluder_at(self, t: float) -> _Occluders:
        if not self.shadows:
            return _Occluders([])
        poses = self.world.actor_poses(t)
        dyn = []
        for o in self.world.objects:
            if o.actor is not None:
                T = poses[o.actor]
                dyn.append((o.vertices @ T[:3, :3].T + T[:3, 3], o.faces))
        return _Occluders([self.static, Occluder.from_objects(dyn, cell_m=1e3)])

    def points_ahead(self, T_world_left: np.ndarray, distances=(10.0,)) -> np.ndarray:
        """Lane-centre points ``distances`` metres ahead of the camera.

        Along the world's lane route nearest to the camera (``world.routes``, the centre-lines
        the ego follows), in the direction of the heading, so a turn keeps the points on the
        lane; without routes, straight along the heading.
        """
        Tv = ego_vehicle_pose(T_world_left)
        routes = [np.asarray(r, float) for r in self.world.routes if len(r) >= 2]
        if routes:
            pts = lane_points_ahead(routes, Tv[:3, 3], Tv[:3, 0], distances)
        else:
            pts = np.array([Tv[:3, 3] + Tv[:3, 0] * float(d) for d in distances], float).reshape(-1, 3)
        pts[:, 2] = METER_HEIGHT_M
        return pts

    def measure_point(
        self, cond: ConditionSpec, t: float, T_world_left: np.ndarray, point, normal=(0.0, 0.0, 1.0), occ=None
    ) -> Illuminance:
        occ = self.occluder_at(t) if occ is None else occ
        p, n = np.asarray(point, float), np.asarray(normal, float) / np.linalg.norm(normal)
        out = Illuminance()
        fog = cond.kind in FOG_KINDS
        sigma = 3.912 / cond.visibility_m if fog else 0.0
        dirs = cosine_directions(n)
        hits = np.array([occ.first_hit(p, d) for d in dirs])
        out.sky_view = float(np.mean(~np.isfinite(hits)))
        if fog:  # the glow of the fog in front of each occluder, L_fog (1 - t)
            glow = np.where(np.isfinite(hits), 1.0 - np.exp(-sigma * np.where(np.isfinite(hits), hits, 0.0)), 1.0)
            out.by_source["fog"] = np.pi * cond.fog_luminance_cd_m2 * float(glow.mean())
        else:
            out.by_source["sky"] = np.pi * cond.sky_luminance_cd_m2 * out.sky_view
            out.by_source["sun"] = self._sun(cond, p, n, occ)
        poses = self.world.actor_poses(t)
        Tv = ego_vehicle_pose(T_world_left)
        for pl in condition_lights(self.world, cond, baseline_m=self.baseline_m):
            Tw = light_world_transform(pl, poses, Tv)
            e = delta_illuminance_lux(pl, Tw, p, n)
            if e > 0 and occ.blocked(p, Tw[:3, 3]):
                e = 0.0
            if e > 0 and fog:
                e *= float(np.exp(-sigma * np.linalg.norm(Tw[:3, 3] - p)))
            out.by_source[pl.group] += e
        return out

    def _sun(self, cond: ConditionSpec, p: np.ndarray, n: np.ndarray, occ: _Occluders) -> float:
        if cond.sun_illuminance_lux <= 0:
            return 0.0
        s = sun_direction_from(cond.sun_elevation_deg, cond.sun_azimuth_deg)
        cos = float(s @ n)
        if cos <= 0 or np.isfinite(occ.first_hit(p, s)):
            return 0.0
        return cond.sun_illuminance_lux * cos

    def measure(self, cond: ConditionSpec, t: float, T_world_left: np.ndarray, distances=(10.0,)) -> list[Illuminance]:
        """Horizontal illuminance at the lane points ``distances`` metres ahead."""
        occ = self.occluder_at(t)
        return [
            self.measure_point(cond, t, T_world_left, p, occ=occ) for p in self.points_ahead(T_world_left, distances)
        ]


def lane_points_ahead(routes: list[np.ndarray], position, heading, distances) -> np.ndarray:
    """Points ``distances`` metres along the route polyline nearest to ``position``.

    The walk starts at the foot of the perpendicular from ``position`` and follows the
    route's direction that agrees with ``heading``; a closed route (last point = first)
    wraps around, an open one stops at its end.
    """
    pos, hd = np.asarray(position, float)[:2], np.asarray(heading, float)[:2]
    best = None
    for r in routes:
        a, b = r[:-1, :2], r[1:, :2]
        ab = b - a
        ln = np.maximum(np.linalg.norm(ab, axis=1), 1e-12)
        u = np.clip(np.einsum("ij,ij->i", pos - a, ab) / ln**2, 0.0, 1.0)
        foot = a + u[:, None] * ab
        dist = np.linalg.norm(foot - pos, axis=1)
        k = int(np.argmin(dist))
        if best is None or dist[k] < best[0]:
            best = (float(dist[k]), r, k, float(u[k]))
    _, r, k, u = best
    P = r[:, :2]
    if (P[k + 1] - P[k]) @ hd < 0:  # walk the other way: reverse the polyline
        P = P[::-1].copy()
        k, u = len(P) - 2 - k, 1.0 - u
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s0, total = cum[k] + u * seg[k], float(cum[-1])
    closed = np.linalg.norm(P[0] - P[-1]) < 1e-6
    out = []
    for d in distances:
        s = s0 + float(d)
        s = s % total if closed else min(s, total)
        i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
        a = (s - cum[i]) / max(seg[i], 1e-12)
        xy = P[i] + a * (P[i + 1] - P[i])
        out.append([xy[0], xy[1], 0.0])
    return np.array(out, float)


class _Occluders:
    """Several occluders tested as one."""

    def __init__(self, parts: list[Occluder]):
        self.parts = parts

    def first_hit(self, origin, direction, tmax: float = np.inf) -> float:
        return min((o.first_hit(origin, direction, tmax) for o in self.parts), default=np.inf)

    def blocked(self, p, q, eps: float = 1e-3) -> bool:
        return any(o.blocked(p, q, eps) for o in self.parts)


def road_illuminance_lux(world: World, cond: ConditionSpec, t: float, T_world_left: np.ndarray, *, baseline_m: float):
    """One-call lux meter: horizontal illuminance 10 m ahead on the lane (see :class:`RoadMeter`)."""
    return RoadMeter(world, baseline_m=baseline_m).measure(cond, t, T_world_left)[0]


def beam_screen_lux(cond: ConditionSpec, distance_m: float = 25.0, *, baseline_m: float) -> float:
    """Peak illuminance of the ego low beams on a screen normal to the heading at ``distance_m``.

    Headlight photometry is specified this way (ECE test screen at 25 m); the road's
    horizontal illuminance at the same distance is far lower (grazing incidence).
    """
    lights = ego_headlights(cond, baseline_m)
    if not lights:
        return 0.0
    Tv = np.eye(4)  # vehicle frame = world: the screen is the plane x = distance
    ys = np.linspace(-4.0, 4.0, 81) - baseline_m / 2
    zs = np.linspace(-2.0, 0.5, 126) + EGO_HEADLIGHT_HEIGHT_M
    best = 0.0
    for z in zs:
        for y in ys:
            p = np.array([distance_m, y, z])
            e = sum(delta_illuminance_lux(pl, Tv @ pl.T_local, p, np.array([-1.0, 0.0, 0.0])) for pl in lights)
            best = max(best, e)
    return best


# ----------------------------------------------------------------------------- light cells

CELL_M = 8.0  # cell size of the per-cell light lists (plvo_path.set_light_cells), x and y
CELL_LAYER_M = 4.0  # cell height: small boxes keep the cone test tight
CELL_SLOTS = 16  # at most this many lights listed per cell, whatever the town's lamp count
CELL_MARGIN_M = 40.0  # the grid reaches this far beyond the world bounds
MIN_CELL_DIST_M = 0.1


@dataclass(frozen=True)
class LightGrid:
    """A 3D grid over the world; each cell lists the delta lights that can light it.

    *Membership* is conservative: a light is a candidate for a cell when its cone reaches the
    cell's box (the angle from the axis to the box centre, minus the box's angular radius
    seen from the light, is inside the cutoff). *Rank* estimates what the light gives the
    cell: its profile's intensity towards the box centre over the squared distance to the
    box (lights within two box radii: the peak intensity, so near lights always rank first).
    The ``slots`` best candidates are kept. :meth:`table` also returns the summed rank of
    the candidates that did not fit, the estimated light (lux, before the cosine at the
    surface) a point of that cell misses. Cells are ordered ``(ix * ny + iy) * nz + iz``.
    """

    x0: float
    y0: float
    z0: float
    cell_m: float
    layer_m: float
    nx: int
    ny: int
    nz: int
    slots: int = CELL_SLOTS

    @classmethod
    def over(cls, bounds: np.ndarray, cell_m: float = CELL_M, slots: int = CELL_SLOTS) -> LightGrid:
        b = np.asarray(bounds, float)
        lo, hi = b[0, :2] - CELL_MARGIN_M, b[1, :2] + CELL_MARGIN_M
        n = np.maximum(np.ceil((hi - lo) / cell_m).astype(int), 1)
        nz = max(int(np.ceil((b[1, 2] - b[0, 2]) / CELL_LAYER_M)), 1)
        return cls(float(lo[0]), float(lo[1]), float(b[0, 2]), cell_m, CELL_LAYER_M, int(n[0]), int(n[1]), nz, slots)

    def boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """(ncell, 3) lower and upper corners."""
        ix, iy, iz = np.meshgrid(np.arange(self.nx), np.arange(self.ny), np.arange(self.nz), indexing="ij")
        lo = np.stack(
            [
                self.x0 + ix.ravel() * self.cell_m,
                self.y0 + iy.ravel() * self.cell_m,
                self.z0 + iz.ravel() * self.layer_m,
            ],
            axis=1,
        )
        return lo, lo + [self.cell_m, self.cell_m, self.layer_m]

    def table(self, lights: list[PhysLight], transforms: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ncell, slots) light indices (-1: empty, best ranked first), their ranks, (ncell,) missed (lux).

        Each light is ranked only in the cells of its reach (:func:`_reach_m`), and the per-cell
        best ``slots`` are merged light by light, so time and memory grow with the cells each
        light reaches, not with cells x lights.
        """
        lo, hi = self.boxes()
        n_cells = len(lo)
        best_i = np.full((n_cells, self.slots), -1, np.int64)
        best_r = np.zeros((n_cells, self.slots))
        missed = np.zeros(n_cells)
        for j, (pl, T) in enumerate(zip(lights, transforms)):
            T = np.asarray(T, float)
            cells = self._cells_within(T[:3, 3], _reach_m(pl, T, self.z0))
            if not len(cells):
                continue
            c_lo, c_hi = lo[cells], hi[cells]
            r = _cell_rank(pl, T, c_lo, c_hi, (c_lo + c_hi) / 2, np.linalg.norm(c_hi - c_lo, axis=1) / 2)
            cells, r = cells[r > 0], r[r > 0]
            cand_i = np.hstack([best_i[cells], np.full((len(cells), 1), j)])
            cand_r = np.hstack([best_r[cells], r[:, None]])
            order = np.argsort(-cand_r, axis=1, kind="stable")
            cand_i, cand_r = np.take_along_axis(cand_i, order, 1), np.take_along_axis(cand_r, order, 1)
            best_i[cells], best_r[cells] = cand_i[:, : self.slots], cand_r[:, : self.slots]
            missed[cells] += cand_r[:, self.slots]
        return np.where(best_r > 0, best_i, -1), best_r, missed

    def _cells_within(self, p: np.ndarray, reach_m: float) -> np.ndarray:
        """Flat indices of the cells whose box lies (partly) within ``reach_m`` of ``p`` (box test)."""
        origin = np.array([self.x0, self.y0, self.z0])
        size = np.array([self.cell_m, self.cell_m, self.layer_m])
        n = np.array([self.nx, self.ny, self.nz])
        lo = np.clip(np.floor((p - reach_m - origin) / size).astype(int), 0, n - 1)
        hi = np.clip(np.floor((p + reach_m - origin) / size).astype(int), 0, n - 1)
        ix, iy, iz = np.meshgrid(*(np.arange(lo[a], hi[a] + 1) for a in range(3)), indexing="ij")
        return ((ix * self.ny + iy) * self.nz + iz).ravel()


RANK_FLOOR = 1e-9  # a candidate whose profile is 0 towards the box's samples still ranks > 0
RANK_MIN_LUX = 0.05  # lights are listed out to where I_peak / d^2 falls to this (headlights: ~390 m)


def _reach_m(pl: PhysLight, T: np.ndarray, z_ground: float) -> float:
    """How far a light can matter: a cone aimed below the horizon ends on the ground; any
    light ends where its peak intensity over the squared distance falls to RANK_MIN_LUX."""
    reach = float(np.sqrt(pl.intensity_cd / RANK_MIN_LUX))
    if pl.profile is not None:
        down = np.degrees(np.arccos(np.clip(-T[2, 2], -1.0, 1.0)))  # axis angle from the nadir
        edge = down + pl.profile.cutoff_deg
        height = T[2, 3] - z_ground
        if edge < 89.0 and height > 0:
            reach = min(reach, float(np.hypot(height * np.tan(np.radians(edge)), height)) + CELL_M)
    return reach


def _cell_rank(pl: PhysLight, T: np.ndarray, lo, hi, centre, radius) -> np.ndarray:
    """Rank of one light in the given cells (0: its cone cannot reach the cell).

    The profile is read towards the bottom, the centre and the top of the box's vertical
    axis (a low beam's cut-off runs horizontally through boxes near the road), and
    towards the 8 corners as well for boxes within two radii of the light.
    """
    p, R = T[:3, 3], T[:3, :3]
    v = centre - p
    dist = np.maximum(np.linalg.norm(v, axis=1), 1e-9)
    d_min = np.maximum(np.linalg.norm(np.clip(p, lo, hi) - p, axis=1), MIN_CELL_DIST_M)
    if pl.profile is None:
        return pl.intensity_cd / d_min**2
    ang = np.arccos(np.clip(v @ R[:, 2] / dist, -1.0, 1.0))
    spread = np.arcsin(np.clip(radius / dist, 0.0, 1.0))
    reach = (dist <= radius) | (ang - spread < np.radians(pl.profile.cutoff_deg))
    samples = [centre, np.column_stack([centre[:, :2], lo[:, 2]]), np.column_stack([centre[:, :2], hi[:, 2]])]
    rel = np.max([pl.profile.relative((q - p) @ R) for q in samples], axis=0)
    near = reach & (dist < 2 * radius)
    if near.any():
        corners = [np.where([(k >> a) & 1 for a in range(3)], hi[near], lo[near]) for k in range(8)]
        rel[near] = np.maximum(rel[near], np.max([pl.profile.relative((q - p) @ R) for q in corners], axis=0))
    return np.where(reach, pl.intensity_cd * np.maximum(rel, RANK_FLOOR) / d_min**2, 0.0)


def light_transforms(lights: list[PhysLight], poses: dict, T_world_vehicle: np.ndarray) -> list[np.ndarray]:
    """World transforms of lights at one instant (actor poses and ego pose of that instant)."""
    return [light_world_transform(pl, poses, T_world_vehicle) for pl in lights]


# ----------------------------------------------------------------------------- sensor


@dataclass(frozen=True)
class SensorDatasheet:
    """A sensor's pixel from its datasheet / EMVA 1288 data."""

    name: str
    pixel_pitch_um: float
    quantum_efficiency: float  # at 525-555 nm (EMVA 1288 reports 525 nm)
    full_well_e: float
    read_noise_e: float
    source: str

    @property
    def electrons_per_lux_s(self) -> float:
        """Electrons per lux-second of sensor-plane illuminance, per pixel (photopic response)."""
        return self.quantum_efficiency * (self.pixel_pitch_um * 1e-6) ** 2 * PHOTONS_PER_LM_555


IMX250 = SensorDatasheet(
    name="Sony IMX250 (Pregius, 3.45 um global shutter, mono), high-sensitivity (high conversion gain) mode",
    pixel_pitch_um=3.45,
    quantum_efficiency=0.70,
    full_well_e=2_750.0,
    read_noise_e=1.8,
    source=(
        "Teledyne DALSA Genie Nano M2450 (IMX250) manual: full well 2,750 e- in the factory-default "
        "high-sensitivity design (4x sensitivity to saturation), 10.7 ke- in the standard design whose "
        "75.46 dB dynamic range gives the read noise 10.7k / 10^(75.46/20) = 1.8 e- (kept for the "
        "high-gain mode: an upper bound, input-referred read noise falls with conversion gain); "
        "QE ~70 % at 525 nm: EMVA 1288 figures published by camera makers (not re-measured here)"
    ),
)


def sensor_illuminance_lux(luminance_cd_m2, f_number: float, transmittance: float):
    """Camera equation: sensor-plane illuminance ``pi T L / (4 N^2)`` (on axis, object at infinity)."""
    return np.pi * transmittance * np.asarray(luminance_cd_m2) / (4.0 * f_number**2)


def electron_rate(cond: ConditionSpec) -> float:
    """Photo-electrons per second per pixel at render radiance 1 (= 1 cd/m2)."""
    e_lux = sensor_illuminance_lux(CD_M2_PER_RENDER_UNIT, cond.f_number, cond.lens_transmittance)
    return float(cond.sensor_e_per_lux_s * e_lux)
