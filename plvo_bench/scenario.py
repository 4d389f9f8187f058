"""Scenario files (TOML): what to build, how to drive, how to render, under which conditions.

A scenario is plain data. Each section maps onto one dataclass below; unknown keys,
wrong types and out-of-range values raise :class:`ScenarioError` naming the file, the
key and what was expected. Defaults live in the dataclasses, so a scenario file only
states what differs.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .conventions import Intrinsics, StereoRig
from .errors import ScenarioError
from .paths import NAME_RULE, is_safe_name
from .settings import SettingsError, loads_toml

CONDITION_KINDS = ("clear", "fog", "night", "night_unlit", "glare")
# Kinds a scenario may name beyond the five every shipped suite renders (a scenario with no
# [conditions] table still gets CONDITION_KINDS, so adding a kind here changes no suite).
EXTRA_KINDS = ("fog_night", "wet")
ALL_KINDS = CONDITION_KINDS + EXTRA_KINDS
# Kinds rendered with a fog medium (fog_night: the lit night street inside a fog bank).
FOG_KINDS = ("fog", "fog_night")


@dataclass
class ScenarioMeta:
    name: str = "unnamed"
    seed: int = 0
    description: str = ""


@dataclass
class WorldSpec:
    """Parameters of the procedural town (see plvo_bench.world.town)."""

    layout: str = "grid"  # grid | corridor
    blocks_x: int = 2
    blocks_y: int = 2
    block_size_m: float = 50.0
    road_width_m: float = 10.0
    sidewalk_width_m: float = 3.0
    floors_min: int = 2
    floors_max: int = 8
    floor_height_m: float = 3.2
    window_facade_ratio: float = 0.7  # share of buildings with window grids
    plain_wall_ratio: float = 0.2  # share of texture-poor walls
    bridge: bool = False
    parked_cars: int = 6
    moving_cars: int = 2
    pedestrians: int = 3
    # street lamps on both sides of every street (opposite), EN 13201 spacing 25-40 m
    lamp_spacing_m: float = 30.0
    signs: int = 4
    crosswalks: bool = True
    # Scene recipe (materials, asset sizes): an absolute .toml path or a name under scenes/.
    recipe: str = "urban"


@dataclass
class DriveSpec:
    frames: int = 60
    fps: float = 10.0
    speed_mps: float = 8.0
    turns: int = 1
    stops: int = 1
    stop_duration_s: float = 1.5
    start_frame: int = 0


@dataclass
class CameraSpec:
    width: int = 640
    height: int = 480
    hfov_deg: float = 90.0
    baseline_m: float = 0.5
    mount_height_m: float = 1.6
    pitch_deg: float = 0.0
    # Rolling shutter: seconds between reading the first and the last row (0 = global
    # shutter). Rows are centred on the frame timestamp (plvo_bench.render.motion).
    rolling_shutter_readout_s: float = 0.0

    def rig(self) -> StereoRig:
        return StereoRig(Intrinsics.from_fov(self.width, self.height, self.hfov_deg), self.baseline_m)


@dataclass
class RenderSpec:
    variant: str = "auto"  # auto | cuda_ad_rgb | llvm_ad_rgb | scalar_rgb
    spp: int = 16
    preview_spp: int = 4
    max_depth: int = 6
    # plvo (our integrator: exact delta lights, closed-form fog) | mitsuba (path/volpath) |
    # auto (plvo on JIT variants; mitsuba on scalar_rgb, where a Python integrator is slow)
    integrator: str = "auto"
    write_rgb: bool = False
    write_hdr: bool = False
    # A motion-blurred frame with moving actors is rendered as this many sub-exposures, the
    # actors at each one's centre (Mitsuba 3.9.1 cannot move meshes per sample; see
    # renderer.ConditionRenderer.render). 1: actors stand still at the frame timestamp.
    # Each step is one more render call per camera (~0.2 s of tracing and launch at night) and
    # is taken only when a moving actor is in view: measured CPU time of a blurred night pair
    # over the static one, 8 spp (results/bench_motion_blur.json): 640x480 0.99x with 1 step,
    # 1.17x with 2, 1.34x with 4; 320x240 0.99x, 1.23x, 1.65x.
    actor_blur_steps: int = 2
    # 0: the sampler and sensor-noise seeds derive from the scenario seed. Any other value draws
    # them from this one instead, so the same world, drive and GT are rendered with other noise:
    # a "render null" of the gate's noise floor (plvo-bench gate null). Recorded in the manifest.
    noise_seed: int = 0
    # true: renders independent of the host's SIMD width (JIT FastMath off, 8-wide kernels, at most
    # 8 samples per pass; plvo_bench.render.portable, PART1_FINDINGS.md). OIDN and Embree still
    # pick kernels by instruction set, so AVX2 and AVX-512 hosts may still differ when denoising.
    portable: bool = True


@dataclass
class ConditionSpec:
    """Lighting, medium and camera-model parameters of one condition.

    ``kind`` picks the lighting set-up; the other fields are shared knobs whose
    defaults are adjusted per kind in :func:`condition_defaults`.
    """

    kind: str = "clear"
    # Light in physical units (plvo_bench.render.photometry: one render radiance unit is
    # 1/683 W/(m2 sr), i.e. luminance 1 cd/m2; the lux meter reads these lights).
    # sun and sky
    sun_elevation_deg: float = 45.0
    sun_azimuth_deg: float = 135.0
    # direct normal illuminance of the sun (on a plane facing it): clear sky at 45 deg
    # elevation ~70,000-90,000 lux, a low sun (5-10 deg) ~20,000-40,000 lux
    sun_illuminance_lux: float = 80_000.0
    # luminance of the (constant) sky: open horizontal illuminance pi x this; clear day
    # ~3,000-8,000 cd/m2, city night sky glow ~0.001-0.01, moonless rural ~0.0003
    sky_luminance_cd_m2: float = 5_000.0
    sun_disk_visible: bool = False
    # true: sun_azimuth_deg is measured from the ego's heading at the first frame
    # (0 = dead ahead, positive = to the left), so glare stays in view on any drive.
    sun_azimuth_relative: bool = False
    # fog (participating medium)
    visibility_m: float = 80.0  # meteorological visibility: sigma_t = 3.912 / V
    # single-scattering albedo sigma_s / sigma_t: Mitsuba's volpath slab, and with plvo_path the
    # lamps' in-scattering (fog_scatter_lights); water-droplet fog scatters ~all it removes
    fog_albedo: float = 0.9
    # plvo_path: single scattering of the street lamps and headlights on camera rays (halos,
    # beams; render.integrator docstring), Henyey-Greenstein phase of asymmetry fog_phase_g
    # (fog droplets of a few um: g ~ 0.85), fog_scatter_samples equiangular samples per light
    # per camera ray (1: the mean luminance is that of 2 within 0.5 %, and a fog_night pair
    # costs 2.2 s instead of 2.8 s, 320x240 at 4 spp, results/bench_fog_night.json)
    fog_scatter_lights: bool = False
    fog_phase_g: float = 0.85
    fog_scatter_samples: int = 1
    # Luminance of the fog's own glow (the diffused daylight inside a deep fog bank): the
    # airlight Koschmieder's law tends to and, with plvo_path, the only light in fog.
    fog_luminance_cd_m2: float = 3_800.0
    # artificial lights
    lamps_on: bool = False
    # luminous flux of one street lamp (4,000-20,000 lm in practice). 6,000 lm on the default
    # town's lamps (8.1 m high, 30 m apart on both sides) gives a lane-centre mean of ~24 lux,
    # U0 ~0.8: EN 13201-2 class C2 (mean >= 20 lux, U0 >= 0.4; conflict areas such as
    # streets with crossings), measured with photometry.RoadMeter over the default drive.
    lamp_flux_lm: float = 6_000.0
    headlights_on: bool = False  # other cars' low beams
    ego_headlights_on: bool = False  # the ego car's low beams
    # peak luminous intensity of one low-beam lamp: 7,500 cd gives the pair ~28 lux on a
    # screen 25 m ahead (photometry.beam_screen_lux), the "20-30 lux at 20-30 m" of a low beam
    headlight_intensity_cd: float = 7_500.0
    # lit windows: the share of windows lit from inside (seeded per world), their luminance
    lit_window_share: float = 0.0
    window_luminance_cd_m2: float = 30.0
    # wet road (plvo_bench.render.wet): 0 = dry asphalt (the BSDF is untouched, so dry
    # conditions keep their cache keys), 1 = a water film over all asphalt with the most
    # puddles. Allowed with every kind (e.g. `night` + road_wetness). Puddles come from a
    # noise mask seeded by the world seed, so one drive has the same puddles in every condition.
    road_wetness: float = 0.0
    # rendering of this condition: samples per pixel (0 = render.spp; each kind has its own
    # default in condition_defaults) and the denoiser
    # applied to the HDR radiance before the camera model (off | color | aux, see
    # plvo_bench.render.denoise); per-kind values chosen by `plvo-bench bench noise`
    spp: int = 0
    denoiser: str = "aux"
    # camera model in physical units (plvo_bench.render.camera_model). Sensor defaults:
    # a Sony IMX250 pixel in its high-sensitivity mode (photometry.IMX250: 3.45 um, QE 0.70,
    # full well 2,750 e-, read noise 1.8 e-) behind an f/2.0 lens of transmittance 0.9.
    exposure: str = "auto"  # "auto" or a fixed exposure time in seconds (gain 1), e.g. "0.004"
    auto_exposure_key: float = 0.18  # log-average luminance -> this fraction of full scale
    # Auto-exposure loop (camera_model.AutoExposureLoop): frame k is exposed from the frames
    # before it, smoothed in log exposure with this time constant (0: the previous frame).
    auto_exposure_time_constant_s: float = 0.2
    # Exposure-linked motion blur of the camera's own motion (plvo_bench.render.motion):
    # "auto" blurs a frame whose predicted median image motion over its exposure exceeds
    # motion_blur_threshold_px (frames below render as an instant, bit-identical to "off").
    # 0.5 px: a box blur that long lowers contrast at the Nyquist frequency by 10 %
    # (sinc(0.25) = 0.90) and widens the pixel's own footprint (std) by 12 %; the default
    # drive's clear frames (1.1-1.4 ms, at most 0.40 px in the turn) stay below it.
    motion_blur: str = "auto"
    motion_blur_threshold_px: float = 0.5
    max_exposure_s: float = 0.03  # longest exposure auto-exposure may use (motion blur cap)
    max_gain: float = 16.0  # highest analogue gain (24 dB), used after the longest exposure
    # photo-electrons per lux-second of sensor-plane illuminance, per pixel
    # (= photometry.IMX250.electrons_per_lux_s: QE x pixel area x photons per lm at 555 nm)
    sensor_e_per_lux_s: float = 34_080.0
    f_number: float = 2.0
    lens_transmittance: float = 0.9
    full_well_e: float = 2_750.0
    read_noise_e: float = 1.8
    dark_current_e_s: float = 30.0
    gamma: float = 2.2
    bloom_strength: float = 0.0
    bloom_radius_px: float = 12.0
    bloom_threshold: float = 1.0


# Both night kinds: a darker metering key, veiling glare around the (physically bright) lamp
# heads and lenses, and the night spp.
_NIGHT_CAMERA = {"bloom_strength": 0.005, "auto_exposure_key": 0.06, "spp": 8}


def condition_defaults(kind: str) -> dict[str, Any]:
    """Per-kind defaults layered under the scenario's own values."""
    # spp / denoiser per kind: the cheapest setting whose render noise stays below the
    # sensor noise in `plvo-bench bench noise` (README, results/bench_noise.json)
    if kind == "clear":
        return {"spp": 16}
    if kind == "fog":
        return {
            "visibility_m": 80.0,
            "sun_illuminance_lux": 0.0,
            "sky_luminance_cd_m2": 0.0,
            "spp": 4,
            "denoiser": "color",
        }
    if kind == "night":  # a lit street: EN 13201 lamps, lit windows, low beams, city sky glow
        return {
            "sun_illuminance_lux": 0.0,
            "sky_luminance_cd_m2": 0.005,
            "lamps_on": True,
            "headlights_on": True,
            "ego_headlights_on": True,
            "lit_window_share": 0.3,
            **_NIGHT_CAMERA,
        }
    if kind == "night_unlit":  # the paper's CARLA night: no street lights, low beams only
        return {
            "sun_illuminance_lux": 0.0,
            "sky_luminance_cd_m2": 0.0008,  # moonless sky with faint glow: pi x this = 0.0025 lux
            "lamps_on": False,
            "headlights_on": True,
            "ego_headlights_on": True,
            **_NIGHT_CAMERA,
        }
    if kind == "fog_night":  # the lit night street in a fog bank: lamps and low beams make halos
        return {
            **condition_defaults("night"),
            "visibility_m": 80.0,
            "sky_luminance_cd_m2": 0.0,
            # the fog's ambient glow: city sky glow held by the fog (pi x this = 0.03 lux)
            "fog_luminance_cd_m2": 0.01,
            "fog_scatter_lights": True,
            "denoiser": "color",
        }
    if kind == "wet":  # after rain, thin overcast: soft sun, bright sky mirrored in a wet road
        return {
            # horizontal illuminance ~15,000 x sin 45 + pi x 3,000 = 20,000 lux (overcast day 10-30 klx)
            "sun_illuminance_lux": 15_000.0,
            "sky_luminance_cd_m2": 3_000.0,
            "road_wetness": 0.8,
            "spp": 16,
        }
    if kind == "glare":
        return {
            "sun_elevation_deg": 6.0,
            "sun_azimuth_deg": 10.0,
            "sun_azimuth_relative": True,
            "sun_illuminance_lux": 40_000.0,  # a clear sky's direct normal light at 6 deg
            "sky_luminance_cd_m2": 3_500.0,
            "sun_disk_visible": True,
            "headlights_on": True,
            "bloom_strength": 0.12,
            "spp": 16,
            "bloom_radius_px": 18.0,
        }
    raise KeyError(kind)


@dataclass
class Scenario:
    path: Path
    meta: ScenarioMeta
    world: WorldSpec
    drive: DriveSpec
    camera: CameraSpec
    render: RenderSpec
    conditions: dict[str, ConditionSpec] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.meta.name

    def to_dict(self) -> dict:
        """The scenario's content; not ``path``: where the file lay is no part of what it says
        (manifests and fingerprints hold it, and must not change when a folder moves)."""
        return {
            "scenario": dataclasses.asdict(self.meta),
            "world": dataclasses.asdict(self.world),
            "drive": dataclasses.asdict(self.drive),
            "camera": dataclasses.asdict(self.camera),
            "render": dataclasses.asdict(self.render),
            "conditions": {k: dataclasses.asdict(v) for k, v in self.conditions.items()},
        }


# ----------------------------------------------------------------------------- validation


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, file: str, key: str) -> Any:
    """Check a TOML value against a dataclass field type (int -> float is allowed)."""
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(file, key, "a number", value)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(file, key, "an integer", value)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(file, key, "true or false", value)
        return value
    if tp is str:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)
        if not isinstance(value, str):
            raise ScenarioError(file, key, "a string", value)
        return value
    origin = typing.get_origin(tp)
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise ScenarioError(file, key, f"a list ({_type_name(tp)})", value)
        (item_tp, *_) = typing.get_args(tp) or (Any,)
        return [_coerce(v, item_tp, file, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin in (typing.Union, types.UnionType):
        for sub in typing.get_args(tp):
            try:
                return _coerce(value, sub, file, key)
            except ScenarioError:
                continue
        raise ScenarioError(file, key, _type_name(tp), value)
    return value


def from_table(cls: type, table: Any, file: str, section: str, base: dict | None = None):
    """Build dataclass ``cls`` from a TOML table; errors name file and dotted key."""
    if not isinstance(table, dict):
        raise ScenarioError(file, section, "a table", table)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    values = dict(base or {})
    for key, value in table.items():
        if key not in names:
            raise ScenarioError(file, f"{section}.{key}", f"one of the known keys ({', '.join(sorted(names))})", key)
        values[key] = _coerce(value, hints[key], file, f"{section}.{key}")
    return cls(**values)


def _check_ranges(s: Scenario, file: str) -> None:
    def need(cond: bool, key: str, expected: str, got: Any) -> None:
        if not cond:
            raise ScenarioError(file, key, expected, got)

    c, d, r, w = s.camera, s.drive, s.render, s.world
    need(16 <= c.width <= 8192, "camera.width", "an integer in [16, 8192]", c.width)
    need(16 <= c.height <= 8192, "camera.height", "an integer in [16, 8192]", c.height)
    need(10.0 <= c.hfov_deg <= 150.0, "camera.hfov_deg", "a field of view in [10, 150] degrees", c.hfov_deg)
    need(0.0 < c.baseline_m <= 5.0, "camera.baseline_m", "a baseline in (0, 5] metres", c.baseline_m)
    need(d.frames >= 2, "drive.frames", "at least 2 frames", d.frames)
    need(d.fps > 0, "drive.fps", "a positive frame rate", d.fps)
    need(0.0 < d.speed_mps <= 40.0, "drive.speed_mps", "a speed in (0, 40] m/s", d.speed_mps)
    need(d.stops >= 0, "drive.stops", "a non-negative number of stops", d.stops)
    need(
        r.variant in ("auto", "cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb"),
        "render.variant",
        "auto, cuda_ad_rgb, llvm_ad_rgb or scalar_rgb",
        r.variant,
    )
    _check_render_ranges(s, file)
    need(w.layout in ("grid", "corridor"), "world.layout", "grid or corridor", w.layout)
    need(w.blocks_x >= 1 and w.blocks_y >= 1, "world.blocks_x", "at least one block each way", (w.blocks_x, w.blocks_y))
    need(
        1 <= w.floors_min <= w.floors_max,
        "world.floors_min",
        "1 <= floors_min <= floors_max",
        (w.floors_min, w.floors_max),
    )
    for name, cond in s.conditions.items():
        _check_condition_ranges(name, cond, file)


# ----------------------------------------------------------------------------- ranges of
# [render] and [conditions.*] (both ends; NaN fails `lo <= x <= hi` too)

MAX_SPP = 4096
MAX_SAMPLES_PER_IMAGE = 2**31  # Mitsuba's wavefront holds at most 2^32 samples; keep margin
_RENDER_RANGES: dict[str, tuple[float, float, str]] = {
    "spp": (1, MAX_SPP, f"an integer in [1, {MAX_SPP}] samples per pixel"),
    "preview_spp": (1, MAX_SPP, f"an integer in [1, {MAX_SPP}] samples per pixel"),
    "max_depth": (1, 64, "an integer path depth in [1, 64]"),
    "actor_blur_steps": (1, 64, "an integer number of sub-exposures in [1, 64]"),
    "noise_seed": (0, 2**63 - 1, "0 (derived from the scenario seed) or a seed in [1, 2^63 - 1]"),
}
_CONDITION_RANGES: dict[str, tuple[float, float, str]] = {
    "sun_elevation_deg": (-90.0, 90.0, "an elevation in [-90, 90] degrees"),
    "sun_azimuth_deg": (-360.0, 360.0, "an azimuth in [-360, 360] degrees"),
    # the extraterrestrial sun is ~128,000 lux; the brightest overcast/clear sky ~10,000 cd/m2
    "sun_illuminance_lux": (0.0, 150_000.0, "a direct normal illuminance in [0, 150000] lux"),
    "sky_luminance_cd_m2": (0.0, 50_000.0, "a sky luminance in [0, 50000] cd/m2"),
    "visibility_m": (1.0, 1e5, "a visibility in [1, 100000] metres"),
    "fog_albedo": (0.0, 1.0, "an albedo in [0, 1]"),
    "fog_phase_g": (-0.99, 0.99, "a Henyey-Greenstein asymmetry in [-0.99, 0.99]"),
    "fog_scatter_samples": (1, 64, "an integer in [1, 64] equiangular samples per light"),
    "fog_luminance_cd_m2": (0.0, 50_000.0, "a fog luminance in [0, 50000] cd/m2"),
    "lamp_flux_lm": (0.0, 100_000.0, "a luminous flux in [0, 100000] lumens per lamp"),
    # ECE allows high beams up to ~215,000 cd per vehicle; low beams peak at 10,000-30,000
    "headlight_intensity_cd": (0.0, 200_000.0, "a peak luminous intensity in [0, 200000] cd per lamp"),
    "lit_window_share": (0.0, 1.0, "a share of lit windows in [0, 1]"),
    "window_luminance_cd_m2": (0.0, 10_000.0, "a window luminance in [0, 10000] cd/m2"),
    "road_wetness": (0.0, 1.0, "a road wetness in [0, 1] (0 dry, 1 a water film with the most puddles)"),
    "spp": (0, MAX_SPP, f"an integer in [0, {MAX_SPP}] samples per pixel (0: render.spp)"),
    "auto_exposure_key": (0.01, 0.9, "a key in [0.01, 0.9] of full scale"),
    "auto_exposure_time_constant_s": (0.0, 10.0, "a time constant in [0, 10] seconds"),
    "motion_blur_threshold_px": (0.0, 100.0, "an image motion in [0, 100] pixels"),
    "max_exposure_s": (1e-5, 1.0, "an exposure time in [1e-5, 1] seconds"),
    "max_gain": (1.0, 1024.0, "an analogue gain in [1, 1024]"),
    "sensor_e_per_lux_s": (1.0, 1e7, "a sensitivity in [1, 1e7] electrons per lux-second per pixel"),
    "f_number": (0.5, 64.0, "an f-number in [0.5, 64]"),
    "lens_transmittance": (0.01, 1.0, "a lens transmittance in [0.01, 1]"),
    "full_well_e": (100.0, 1e7, "a full-well capacity in [100, 1e7] electrons"),
    "read_noise_e": (0.0, 1e3, "a read noise in [0, 1000] electrons"),
    "dark_current_e_s": (0.0, 1e6, "a dark current in [0, 1e6] electrons per second"),
    "gamma": (0.2, 5.0, "a gamma in [0.2, 5]"),
    "bloom_strength": (0.0, 10.0, "a bloom strength in [0, 10]"),
    "bloom_radius_px": (0.0, 500.0, "a bloom radius in [0, 500] pixels"),
    "bloom_threshold": (0.01, 100.0, "a bloom threshold in [0.01, 100] of full scale"),
}
DENOISERS = ("off", "color", "aux")  # plvo_bench.render.denoise.MODES
MOTION_BLUR_MODES = ("auto", "on", "off")  # plvo_bench.render.motion.BLUR_MODES
INTEGRATORS = ("auto", "plvo", "mitsuba")


def _check_render_ranges(s: Scenario, file: str) -> None:
    r = s.render
    _check_table_ranges(r, "render", _RENDER_RANGES, file)
    if r.integrator not in INTEGRATORS:
        raise ScenarioError(file, "render.integrator", " | ".join(INTEGRATORS), r.integrator)
    pixels = s.camera.width * s.camera.height
    spps = [("render.spp", r.spp)] + [(f"conditions.{n}.spp", c.spp) for n, c in s.conditions.items()]
    for key, spp in spps:
        if pixels * spp > MAX_SAMPLES_PER_IMAGE:
            raise ScenarioError(
                file,
                key,
                f"at most 2^31 samples per image (width x height x spp; "
                f"{s.camera.width}x{s.camera.height} allows {MAX_SAMPLES_PER_IMAGE // pixels})",
                spp,
            )


def _check_condition_ranges(name: str, cond: ConditionSpec, file: str) -> None:
    section = f"conditions.{name}"
    if cond.kind not in ALL_KINDS:
        raise ScenarioError(file, f"{section}.kind", " | ".join(ALL_KINDS), cond.kind)
    _check_table_ranges(cond, section, _CONDITION_RANGES, file)
    if cond.denoiser not in DENOISERS:
        raise ScenarioError(file, f"{section}.denoiser", " | ".join(DENOISERS), cond.denoiser)
    if cond.motion_blur not in MOTION_BLUR_MODES:
        raise ScenarioError(file, f"{section}.motion_blur", " | ".join(MOTION_BLUR_MODES), cond.motion_blur)
    if cond.exposure != "auto":
        try:
            seconds = float(cond.exposure)
        except ValueError:
            seconds = float("nan")
        if not 1e-6 <= seconds <= 1.0:
            raise ScenarioError(
                file, f"{section}.exposure", '"auto" or an exposure time in [1e-6, 1] seconds', cond.exposure
            )
    if cond.kind in FOG_KINDS and cond.fog_luminance_cd_m2 <= 0:
        raise ScenarioError(
            file,
            f"{section}.fog_luminance_cd_m2",
            "a positive luminance: the fog glow is the only light in fog",
            cond.fog_luminance_cd_m2,
        )


# ----------------------------------------------------------------------------- ranges of
# [scenario], [world], [drive], [camera] (both ends). Upper ends keep a world build and a
# drive plan to seconds and bounded memory; lower ends are where the geometry degenerates.
# `lo <= x <= hi` is False for NaN, so NaN and +-inf are rejected by the same test.

_META_RANGES: dict[str, tuple[float, float, str]] = {
    "seed": (0, 2**63 - 1, "an integer seed in [0, 2^63 - 1]"),
}
_WORLD_RANGES: dict[str, tuple[float, float, str]] = {
    "blocks_x": (1, 16, "an integer in [1, 16] blocks"),
    "blocks_y": (1, 16, "an integer in [1, 16] blocks"),
    "block_size_m": (10.0, 300.0, "a block size in [10, 300] metres"),
    "road_width_m": (4.0, 40.0, "a road width in [4, 40] metres"),
    "sidewalk_width_m": (0.0, 10.0, "a sidewalk width in [0, 10] metres"),
    "floors_min": (1, 60, "an integer in [1, 60] floors"),
    "floors_max": (1, 60, "an integer in [1, 60] floors"),
    "floor_height_m": (2.0, 6.0, "a floor height in [2, 6] metres"),
    "window_facade_ratio": (0.0, 1.0, "a share in [0, 1]"),
    "plain_wall_ratio": (0.0, 1.0, "a share in [0, 1]"),
    "parked_cars": (0, 200, "an integer in [0, 200]"),
    "moving_cars": (0, 50, "an integer in [0, 50]"),
    "pedestrians": (0, 200, "an integer in [0, 200]"),
    "lamp_spacing_m": (5.0, 500.0, "a lamp spacing in [5, 500] metres"),
    "signs": (0, 200, "an integer in [0, 200]"),
}
_DRIVE_RANGES: dict[str, tuple[float, float, str]] = {
    "frames": (2, 36000, "an integer in [2, 36000] frames"),
    "fps": (0.5, 120.0, "a frame rate in [0.5, 120] fps"),
    "speed_mps": (0.1, 40.0, "a speed in [0.1, 40] m/s"),
    "turns": (0, 20, "an integer in [0, 20] turns"),
    "stops": (0, 20, "an integer in [0, 20] stops"),
    "stop_duration_s": (0.0, 120.0, "a stop duration in [0, 120] seconds"),
    "start_frame": (0, 36000, "an integer in [0, 36000] frames"),
}
_CAMERA_RANGES: dict[str, tuple[float, float, str]] = {
    "mount_height_m": (0.2, 10.0, "a mount height in [0.2, 10] metres"),
    "pitch_deg": (-60.0, 60.0, "a pitch in [-60, 60] degrees"),
    "rolling_shutter_readout_s": (0.0, 0.1, "a readout time in [0, 0.1] seconds (0: global shutter)"),
}
MAX_DRIVE_S = 1800.0  # the drive planner's path grows with duration x speed
# World build time and memory grow with the facade area (windows, lots) and the lamp count:
# 400k m2 (20x the default town) builds in about 20 s on 2 busy cores.
MAX_FACADE_M2 = 400_000.0
MAX_LAMPS = 1000
MAX_DESCRIPTION_CHARS = 4096


def _check_table_ranges(obj: Any, section: str, ranges: dict[str, tuple[float, float, str]], file: str) -> None:
    for key, (lo, hi, expected) in ranges.items():
        value = getattr(obj, key)
        if not lo <= value <= hi:
            raise ScenarioError(file, f"{section}.{key}", expected, value)


def _check_names(s: Scenario, file: str) -> None:
    """Scenario and condition names become folder names under --out: one safe component."""
    if not is_safe_name(s.meta.name):
        raise ScenarioError(file, "scenario.name", NAME_RULE, s.meta.name)
    for name in s.conditions:
        if not is_safe_name(name):
            raise ScenarioError(file, f"conditions.{name}", f"a condition {NAME_RULE}", name)


def world_budget(w: WorldSpec) -> tuple[float, int]:
    """Upper estimates of (facade area in m2, street lamps) of the town build_world makes."""
    storey = w.floors_max * w.floor_height_m
    pitch = w.block_size_m + w.road_width_m
    if w.layout == "corridor":
        length = max(1, w.blocks_x) * pitch * 2  # as plvo_bench.world.town._corridor
        return 2 * length * storey, int(2 * (length / w.lamp_spacing_m + 1))
    blocks = w.blocks_x * w.blocks_y
    return blocks * 4 * w.block_size_m * storey, int(blocks * 4 * (w.block_size_m / w.lamp_spacing_m + 1))


def _check_world_budget(w: WorldSpec, file: str) -> None:
    facade, lamps = world_budget(w)
    if facade > MAX_FACADE_M2:
        raise ScenarioError(
            file,
            "world.blocks_x",
            f"a town with at most {MAX_FACADE_M2:.0f} m2 of facade "
            "(blocks_x x blocks_y x 4 x block_size_m x floors_max x floor_height_m)",
            f"{facade:.0f} m2",
        )
    if lamps > MAX_LAMPS:
        raise ScenarioError(
            file, "world.lamp_spacing_m", f"at most {MAX_LAMPS} street lamps in the town", f"about {lamps} lamps"
        )


def _check_spec_ranges(s: Scenario, file: str) -> None:
    """Both ends of every [scenario], [world], [drive] and [camera] number."""
    _check_table_ranges(s.meta, "scenario", _META_RANGES, file)
    if len(s.meta.description) > MAX_DESCRIPTION_CHARS:
        raise ScenarioError(
            file,
            "scenario.description",
            f"at most {MAX_DESCRIPTION_CHARS} characters",
            f"{len(s.meta.description)} characters",
        )
    _check_table_ranges(s.world, "world", _WORLD_RANGES, file)
    _check_world_budget(s.world, file)
    _check_table_ranges(s.drive, "drive", _DRIVE_RANGES, file)
    _check_table_ranges(s.camera, "camera", _CAMERA_RANGES, file)
    d = s.drive
    if s.camera.rolling_shutter_readout_s >= 1.0 / d.fps:
        raise ScenarioError(
            file,
            "camera.rolling_shutter_readout_s",
            f"a readout shorter than the frame interval (1 / drive.fps = {1.0 / d.fps:g} s)",
            s.camera.rolling_shutter_readout_s,
        )
    duration = (d.start_frame + d.frames - 1) / d.fps
    if duration > MAX_DRIVE_S:
        raise ScenarioError(
            file,
            "drive.frames",
            f"(start_frame + frames - 1) / fps of at most {MAX_DRIVE_S:.0f} seconds",
            f"{duration:.1f} s",
        )


MAX_TOML_BYTES = 1 << 20  # scenario/recipe files are a few kB; a bigger one is not a config


def _parse_toml(path: Path, file: str) -> dict:
    """The file's TOML (:func:`plvo_bench.settings.loads_toml`, the parser ``--set`` uses too),
    with every way hostile bytes can fail turned into a ScenarioError."""
    try:
        if path.stat().st_size > MAX_TOML_BYTES:
            raise ScenarioError(file, "<file>", f"a TOML file of at most {MAX_TOML_BYTES} bytes", path.stat().st_size)
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(file, "<encoding>", f"UTF-8 text (byte {e.start}: {e.reason})") from None
    except OSError as e:
        raise ScenarioError(file, "<file>", f"a readable file ({e.strerror or e})") from None
    try:
        return loads_toml(text)
    except SettingsError as e:  # syntax, nesting past the recursion limit, integers past 64 bits
        raise ScenarioError(file, "<syntax>", str(e)) from None


def read_toml(path: str | Path, what: str, sections: set[str]) -> dict:
    """Parse a TOML file whose top level may only hold ``sections``; clear errors otherwise."""
    path = Path(path)
    file = str(path)
    if not path.is_file():
        raise ScenarioError(file, "<file>", f"an existing {what} .toml file", "missing")
    data = _parse_toml(path, file)
    for key in data:
        if key not in sections:
            raise ScenarioError(file, key, f"one of the sections {sorted(sections)}", key)
    return data


# Condition keys of the free-scale light model, replaced by physical units (issue 22): an old
# file gets told what to write instead of only "unknown key".
RENAMED_CONDITION_KEYS = {
    "sun_irradiance": "sun_illuminance_lux (direct normal illuminance in lux)",
    "sky_radiance": "sky_luminance_cd_m2 (sky luminance in cd/m2)",
    "fog_radiance": "fog_luminance_cd_m2 (fog glow luminance in cd/m2)",
    "lamp_intensity": "lamp_flux_lm (luminous flux per street lamp in lumens)",
    "headlight_intensity": "headlight_intensity_cd (peak intensity per low-beam lamp in cd)",
    "light_level": "nothing: the lights are in physical units (delete the key)",
    "sensitivity_e": "sensor_e_per_lux_s, f_number and lens_transmittance",
}


def _refuse_renamed(table: dict, file: str, section: str) -> None:
    for key in table:
        if key in RENAMED_CONDITION_KEYS:
            raise ScenarioError(file, f"{section}.{key}", f"the renamed key {RENAMED_CONDITION_KEYS[key]}", key)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file."""
    path = Path(path)
    file = str(path)
    data = read_toml(path, "scenario", {"scenario", "world", "drive", "camera", "render", "conditions"})
    meta = from_table(ScenarioMeta, data.get("scenario", {}), file, "scenario")
    conditions: dict[str, ConditionSpec] = {}
    cond_tables = data.get("conditions", {n: {} for n in CONDITION_KINDS})
    if not isinstance(cond_tables, dict) or not cond_tables:
        raise ScenarioError(file, "conditions", "a table of named conditions, e.g. [conditions.fog]", cond_tables)
    for name, table in cond_tables.items():
        if not isinstance(table, dict):
            raise ScenarioError(file, f"conditions.{name}", "a table", table)
        kind = table.get("kind", name)
        if kind not in ALL_KINDS:
            raise ScenarioError(file, f"conditions.{name}.kind", " | ".join(ALL_KINDS), kind)
        _refuse_renamed(table, file, f"conditions.{name}")
        base = {"kind": kind, **condition_defaults(kind)}
        conditions[name] = from_table(ConditionSpec, table, file, f"conditions.{name}", base)
    s = Scenario(
        path=path,
        meta=meta,
        world=from_table(WorldSpec, data.get("world", {}), file, "world"),
        drive=from_table(DriveSpec, data.get("drive", {}), file, "drive"),
        camera=from_table(CameraSpec, data.get("camera", {}), file, "camera"),
        render=from_table(RenderSpec, data.get("render", {}), file, "render"),
        conditions=conditions,
    )
    _check_names(s, file)
    _check_ranges(s, file)
    _check_spec_ranges(s, file)
    return s
