"""World + condition + rig -> ONE Mitsuba scene, loaded once per drive.

Meshes are built in memory (``mi.Mesh`` + ``mi.traverse`` buffers): measured 0.33 s for
1000 meshes, no files to write or re-read. Per-frame motion never rebuilds the scene:
:mod:`plvo_bench.render.renderer` updates the ``to_world`` / ``vertex_positions``
parameters recorded here in :class:`BuiltScene`.

Sun direction convention (used by the drive planner for glare too): the sun sits at
elevation ``sun_elevation_deg`` above the horizon and azimuth ``sun_azimuth_deg``
measured counter-clockwise from world +x (east) towards +y (north).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from ..conventions import REC709_LUMA, Intrinsics, StereoRig, mitsuba_to_world
from ..scenario import FOG_KINDS, ConditionSpec, RenderSpec
from ..world.textures import texture_file
from ..world.types import Material, World, WorldObject
from . import photometry as ph
from .variant import RenderError
from .wet import wet_road_bsdf

TextureProvider = Callable[[str, Path], Path]

SENSOR_IDS = ("cam_left", "cam_right")
# The auto-exposure meter: a low-resolution view from the left camera (a real camera meters
# a binned read-out too), rendered at a few spp before each frame. See renderer.meter.
METER_SENSOR_ID = "cam_meter"
METER_DOWNSCALE = 4
METER_SPP = 16
NEAR_CLIP_M = 0.01  # camera rays start this far (in z-depth) in front of the sensor
SUN_DISK_ANGULAR_RADIUS_DEG = 0.8  # larger than the real 0.27 deg so it covers pixels
SUN_DISK_IRRADIANCE_SHARE = 0.1  # share of the sun's irradiance carried by the visible disk
FOG_MARGIN_M = 60.0  # fog box reaches this far beyond the world bounds (x, y)
FOG_TOP_MARGIN_M = 3.0  # and this far above the tallest object
# Multi-jittered (stratified in every dimension): at 16 spp + OIDN it cut the clear
# render noise from 2.36 to 1.48 levels against the independent sampler (bench noise).
COLOUR_SAMPLER = "multijitter"


@dataclass
class DynamicMesh:
    key: str  # traverse key of the vertex buffer
    vertices_obj: np.ndarray  # (V, 3) float64, object frame
    actor: str


@dataclass
class ActorLight:
    key: str  # traverse key of the emitter's to_world
    actor: str
    T_actor_light: np.ndarray  # (4, 4)


@dataclass
class SampledLight:
    """A delta light whose emitter-sampling weight is re-set per frame (see renderer)."""

    key: str  # traverse key prefix of the emitter
    power: float  # intensity scale (max of the RGB intensity)
    position: np.ndarray  # (3,) world position (static) or actor-frame position
    actor: str | None


@dataclass
class BuiltScene:
    scene_dict: dict
    dynamic: list[DynamicMesh] = field(default_factory=list)
    actor_lights: list[ActorLight] = field(default_factory=list)
    # the ego car's low beams: actor "ego", T_actor_light in photometry.ego_vehicle_pose's frame
    ego_lights: list[ActorLight] = field(default_factory=list)
    # every spot/point light in photometric terms (the renderer's per-cell light lists)
    phys_lights: list = field(default_factory=list)
    sampled_lights: list[SampledLight] = field(default_factory=list)
    fog_box: np.ndarray | None = None  # (2, 3) min/max corner when a medium is present
    spp: int = 1
    integrator: str = "mitsuba"  # "plvo" | "mitsuba" (see build_condition_scene)


# ----------------------------------------------------------------------------- helpers


def sun_direction(cond: ConditionSpec) -> np.ndarray:
    """Unit vector from the scene towards the sun (see module docstring)."""
    return ph.sun_direction_from(cond.sun_elevation_deg, cond.sun_azimuth_deg)


def check_rig(rig: StereoRig) -> None:
    K = rig.intrinsics
    if (
        abs(K.fx - K.fy) > 1e-6 * K.fx
        or abs(K.cx - (K.width / 2 - 0.5)) > 1e-6
        or abs(K.cy - (K.height / 2 - 0.5)) > 1e-6
    ):
        raise RenderError(
            f"camera intrinsics {K}: the renderer needs square pixels and a centred "
            "principal point (Intrinsics.from_fov)"
        )


def _load_texture(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RenderError(f"{path}: texture file could not be read as an image")
    img = img.astype(np.float32) / (65535.0 if img.dtype == np.uint16 else 255.0)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3][..., ::-1]  # BGR(A) -> RGB
    # PNG textures are sRGB-encoded; the renderer works in linear radiance.
    return np.where(img <= 0.04045, img / 12.92, ((img + 0.055) / 1.055) ** 2.4).astype(np.float32)


class MaterialFactory:
    """One Mitsuba BSDF per world material, shared by all meshes using it."""

    def __init__(self, materials: dict[str, Material], cache_dir: Path, texture_provider: TextureProvider | None):
        self.materials, self.cache_dir = materials, Path(cache_dir)
        self.texture_provider = texture_provider
        self._bsdfs: dict[str, object] = {}

    def reflectance(self, m: Material) -> dict:
        import mitsuba as mi

        color = np.clip(np.asarray(m.color, np.float32), 0.0, 1.0)
        if m.texture is None:
            return {"type": "rgb", "value": color.tolist()}
        try:
            tex = self._texture(m, color)
        except (KeyError, ValueError, OSError) as e:
            raise RenderError(f"material {m.name!r}: texture {m.texture!r} failed: {e}") from None
        tex = np.clip(tex, 0.0, 0.95).astype(np.float32)  # albedo 1 would never absorb
        return {
            "type": "bitmap",
            "bitmap": mi.Bitmap(np.ascontiguousarray(tex)),
            "filter_type": "bilinear",
            "wrap_mode": "repeat",
            "raw": True,
        }

    def _texture(self, m: Material, color: np.ndarray) -> np.ndarray:
        if self.texture_provider is None:
            # world.textures tints its own pattern (mean-1 modulation x colour): use as is
            path = texture_file(m.texture, self.cache_dir, tint=tuple(map(float, color)))
            tex = _load_texture(Path(path))
        else:
            # a plain (kind, cache_dir) provider: its luminance modulates the colour
            tex = _load_texture(Path(self.texture_provider(m.texture, self.cache_dir)))
            lum = tex @ np.array(REC709_LUMA, np.float32)
            tex = lum[..., None] / max(float(lum.mean()), 1e-6) * color
        return tex

    def _dry(self, name: str) -> tuple[Material, dict, dict]:
        """The material, its reflectance dict and its (dry) BSDF dict."""
        if name not in self.materials:
            raise RenderError(f"object material {name!r} is not in world.materials")
        m = self.materials[name]
        refl = self.reflectance(m)
        if m.roughness is None:
            return m, refl, {"type": "diffuse", "reflectance": refl}
        return (
            m,
            refl,
            {"type": "roughplastic", "diffuse_reflectance": refl, "alpha": float(np.clip(m.roughness, 0.01, 1.0))},
        )

    def bsdf(self, name: str):
        import mitsuba as mi

        if name not in self._bsdfs:
            self._bsdfs[name] = mi.load_dict(self._dry(name)[2])
        return self._bsdfs[name]

    def road_bsdf(self, name: str, road_wetness: float, seed: int):
        """The road's BSDF: the dry one at wetness 0, else water film and puddles (render.wet)."""
        import mitsuba as mi

        if road_wetness <= 0:
            return self.bsdf(name)
        key = f"{name}@wet{road_wetness!r}:{seed}"
        if key not in self._bsdfs:
            m, refl, dry = self._dry(name)
            self._bsdfs[key] = mi.load_dict(wet_road_bsdf(dry, refl, road_wetness, seed, m.texture_scale_m))
        return self._bsdfs[key]


def make_mesh(obj: WorldObject, vertices: np.ndarray, *, bsdf=None, emitter=None, with_uv: bool = True):
    """An in-memory ``mi.Mesh`` named after the object (its shape id)."""
    import mitsuba as mi

    props = mi.Properties()
    if bsdf is not None:
        props["bsdf"] = bsdf
    if emitter is not None:
        props["emitter"] = emitter
    uv = obj.uv if with_uv else None
    if len(obj.faces) == 0 or len(vertices) == 0:
        raise RenderError(f"world object {obj.name!r} has no faces or vertices")
    mesh = mi.Mesh(
        obj.name,
        len(vertices),
        len(obj.faces),
        props=props,
        has_vertex_normals=False,
        has_vertex_texcoords=uv is not None,
    )
    p = mi.traverse(mesh)
    p["vertex_positions"] = type(p["vertex_positions"])(np.asarray(vertices, np.float32).ravel())
    p["faces"] = type(p["faces"])(np.asarray(obj.faces, np.uint32).ravel())
    if uv is not None:
        p["vertex_texcoords"] = type(p["vertex_texcoords"])(np.asarray(uv, np.float32).ravel())
    p.update()
    return mesh


def object_vertices_at(world: World, obj: WorldObject, t: float) -> np.ndarray:
    if obj.actor is None:
        return obj.vertices
    T = world.actors[obj.actor].pose_at(t)
    return obj.vertices @ T[:3, :3].T + T[:3, 3]


def meter_rig(rig: StereoRig) -> StereoRig:
    """The metering pass's camera: the left camera's field of view at 1/METER_DOWNSCALE size."""
    K = rig.intrinsics
    w = max(16, K.width // METER_DOWNSCALE)
    h = max(16, int(round(K.height * w / K.width)))
    return StereoRig(Intrinsics.from_fov(w, h, K.hfov_deg), rig.baseline)


def _sensor(name: str, rig: StereoRig, *, spp: int, gt: bool, medium: bool) -> dict:
    import mitsuba as mi

    K = rig.intrinsics
    d = {
        "type": "perspective",
        "id": name,
        "fov_axis": "x",
        "fov": K.hfov_deg,
        "near_clip": NEAR_CLIP_M,
        "far_clip": 1.0e5,
        # Distinct initial poses matter: Mitsuba merges plugins with identical
        # properties, so two identical sensor dicts would become ONE sensor.
        "to_world": mi.ScalarTransform4f(
            mitsuba_to_world(np.eye(4) if name == SENSOR_IDS[0] else rig.T_left_right).tolist()
        ),
        # Box filter for colour too: a real pixel integrates light over its own area
        # (box), keeps edges/lines as sharp as the sensor would see them, and keeps
        # colour pixels aligned with the pixel-centre GT; a gaussian would blur
        # across neighbours.
        "film": {
            "type": "hdrfilm",
            "width": K.width,
            "height": K.height,
            "rfilter": {"type": "box"},
            "pixel_format": "rgb",
        },
        "sampler": (
            {"type": "stratified", "sample_count": 1, "jitter": False}
            if gt
            else {"type": COLOUR_SAMPLER, "sample_count": int(spp)}
        ),
    }
    if medium:
        d["medium"] = {"type": "ref", "id": "fog"}
    return d


def _fog_box(world: World) -> np.ndarray:
    """Fog slab: wide in x/y, but its top just above the tallest object.

    Why not a huge cube: sun and sky light would then cross ~100 m of fog before
    reaching the street (transmittance ~1e-3 at V = 80 m) and, with a bounded path
    depth, the scene goes black. A slab just covering the geometry keeps the scene
    lit by attenuated sun/sky while view rays still see Koschmieder-like airlight.
    """
    b = np.asarray(world.bounds, float)
    zs = np.concatenate([o.vertices[:, 2] for o in world.objects]) if world.objects else b[:, 2]
    lo = np.array([b[0, 0] - FOG_MARGIN_M, b[0, 1] - FOG_MARGIN_M, min(b[0, 2], zs.min()) - 1.0])
    hi = np.array([b[1, 0] + FOG_MARGIN_M, b[1, 1] + FOG_MARGIN_M, zs.max() + FOG_TOP_MARGIN_M])
    return np.stack([lo, hi])


# ----------------------------------------------------------------------------- scenes


def build_condition_scene(
    world: World,
    rig: StereoRig,
    cond: ConditionSpec,
    render: RenderSpec,
    *,
    spp: int,
    cache_dir: Path,
    integrator: str = "plvo",
    texture_provider: TextureProvider | None = None,
    fog_camera_rays: bool = True,
) -> BuiltScene:
    """The scene dict for the colour pass of one condition (not yet loaded).

    ``integrator``: ``"plvo"`` (our ``plvo_path``: exact direct light from delta lights,
    fog in closed form, see :mod:`plvo_bench.render.integrator`) or ``"mitsuba"``
    (Mitsuba's ``path`` / ``volpath`` with a fog slab: the fallback for scalar variants).
    ``fog_camera_rays=False`` (plvo only, a diagnostic for the Koschmieder check) keeps the
    fog off the camera rays while it still lights the scene.
    """
    import mitsuba as mi

    check_rig(rig)
    if integrator not in ("plvo", "mitsuba"):
        raise RenderError(f"integrator must be 'plvo' or 'mitsuba', got {integrator!r}")
    fog = cond.kind in FOG_KINDS
    ours = integrator == "plvo"
    out = BuiltScene(scene_dict={}, spp=int(spp), integrator=integrator)
    d: dict = {"type": "scene", "integrator": _integrator_dict(integrator, cond, render)}
    if not fog_camera_rays:
        if not ours:
            raise RenderError("fog_camera_rays=False needs the plvo integrator")
        d["integrator"]["fog_camera"] = False
    for name in SENSOR_IDS:
        d[name] = _sensor(name, rig, spp=spp, gt=False, medium=fog and not ours)
    d[METER_SENSOR_ID] = _sensor(METER_SENSOR_ID, meter_rig(rig), spp=METER_SPP, gt=False, medium=fog and not ours)
    mats = MaterialFactory(world.materials, cache_dir, texture_provider)
    for obj in world.objects:
        if obj.semantic == "window" and cond.lit_window_share > 0:
            _add_windows(d, world, obj, cond, mats, ours)
            continue
        m = world.materials.get(obj.material)
        emitter = None
        if m is not None and m.emission is not None and _emissive(m, cond) and _switched_on(obj, cond):
            emitter = _area_emitter(m.emission, _visible_luminance(world, obj, m, cond, ours))
        # the road's water film and puddles: image content only (the GT pass has no BSDFs)
        bsdf = (
            mats.road_bsdf(obj.material, cond.road_wetness, world.seed)
            if obj.semantic == "road"
            else mats.bsdf(obj.material)
        )
        d[obj.name] = make_mesh(obj, object_vertices_at(world, obj, 0.0), bsdf=bsdf, emitter=emitter)
        if obj.actor is not None:
            out.dynamic.append(DynamicMesh(f"{obj.name}.vertex_positions", obj.vertices, obj.actor))
    if not fog:
        _add_sky_and_sun(d, world, cond, visual_disk=ours)
    elif not ours:  # volpath fallback: the fog glow enters as a constant sky over the slab
        d["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": [cond.fog_luminance_cd_m2] * 3}}
    # (with plvo_path the fog glow is the only light in fog: integrator docstring)
    _add_lights(d, out, world, cond, rig)
    if fog and not ours:
        box = _fog_box(world)
        c, h = box.mean(axis=0), (box[1] - box[0]) / 2
        d["fog"] = {
            "type": "homogeneous",
            "id": "fog",
            "sigma_t": 3.912 / cond.visibility_m,
            "albedo": float(cond.fog_albedo),
        }
        d["fog_box"] = {
            "type": "cube",
            "bsdf": {"type": "null"},
            "interior": {"type": "ref", "id": "fog"},
            "to_world": mi.ScalarTransform4f().translate(c.tolist()).scale(h.tolist()),
        }
        out.fog_box = box
    out.scene_dict = d
    return out


def _emissive(m: Material, cond: ConditionSpec) -> bool:
    """Is the material's emission on? fog_night shows what a lit night shows."""
    return cond.kind in m.emissive_in or (cond.kind == "fog_night" and "night" in m.emissive_in)


def _integrator_dict(integrator: str, cond: ConditionSpec, render: RenderSpec) -> dict:
    fog = cond.kind in FOG_KINDS
    if integrator == "mitsuba":
        return {"type": "volpath" if fog else "path", "max_depth": int(render.max_depth)}
    from .integrator import NAME, register

    register()
    return {
        "type": NAME,
        "max_depth": int(render.max_depth),
        "aux": True,
        "fog_sigma_t": 3.912 / cond.visibility_m if fog else 0.0,
        "fog_radiance": float(cond.fog_luminance_cd_m2) if fog else 0.0,
        # sigma_s = albedo x sigma_t of the lamps' single scattering (0: no halos)
        "fog_sigma_s": 3.912 / cond.visibility_m * cond.fog_albedo if fog and cond.fog_scatter_lights else 0.0,
        "fog_phase_g": float(cond.fog_phase_g),
        "fog_scatter_samples": int(cond.fog_scatter_samples),
    }


# Emissive lamp heads/headlights are there to be *seen*; their spot lights do the lighting,
# so they get a small share of the emitter samples.
AREA_SAMPLING_WEIGHT = 0.2


def _switched_on(obj: WorldObject, cond: ConditionSpec) -> bool:
    """Emissive lamp heads follow ``lamps_on``, emissive parts of actors ``headlights_on``."""
    if obj.semantic == "lamp":
        return cond.lamps_on
    if obj.actor is not None:
        return cond.headlights_on
    return True


def _add_sky_and_sun(d: dict, world: World, cond: ConditionSpec, *, visual_disk: bool = False) -> None:
    """Constant sky and directional sun; in glare a visible sun disk.

    ``visual_disk``: the disk is only seen, never lights the scene (``plvo_path`` counts
    area emission on camera rays only), so the directional sun keeps all the irradiance.
    Otherwise the disk carries ``SUN_DISK_IRRADIANCE_SHARE`` of it.
    """
    import mitsuba as mi

    if cond.sky_luminance_cd_m2 > 0:
        d["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": [cond.sky_luminance_cd_m2] * 3}}
        if cond.lamps_on or cond.headlights_on or cond.ego_headlights_on:
            # At night the dim sky is a poor use of light samples: the lamps light the view.
            d["sky"]["sampling_weight"] = AREA_SAMPLING_WEIGHT
    if cond.sun_illuminance_lux <= 0:
        return
    s = sun_direction(cond)
    share = SUN_DISK_IRRADIANCE_SHARE if cond.sun_disk_visible else 0.0
    lit_share = 0.0 if visual_disk else share
    d["sun"] = {
        "type": "directional",
        "direction": (-s).tolist(),
        "irradiance": {"type": "rgb", "value": [cond.sun_illuminance_lux * (1 - lit_share)] * 3},
    }
    if cond.sun_disk_visible:
        # Delta lights are invisible to the camera: a far emissive disk is the visible
        # sun. Its radiance carries `share` of the irradiance so the total stays right.
        b = np.asarray(world.bounds, float)
        centre = b.mean(axis=0)
        dist = 20.0 * float(np.linalg.norm(b[1] - b[0])) + 1000.0
        theta = np.radians(SUN_DISK_ANGULAR_RADIUS_DEG)
        radius = dist * np.tan(theta)
        solid_angle = np.pi * theta**2
        radiance = cond.sun_illuminance_lux * share / solid_angle
        pos = centre + dist * s
        up = [0.0, 0.0, 1.0] if abs(s[2]) < 0.99 else [1.0, 0.0, 0.0]
        d["sun_disk"] = {
            "type": "disk",
            "to_world": mi.ScalarTransform4f()
            .look_at(origin=pos.tolist(), target=centre.tolist(), up=up)
            .scale([radius, radius, 1.0]),
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [radiance] * 3}},
        }


def _add_lights(d: dict, out: BuiltScene, world: World, cond: ConditionSpec, rig: StereoRig) -> None:
    """Every delta light of the condition (photometry.condition_lights), in candela."""
    import mitsuba as mi

    textures: dict[str, object] = {}
    for pl in ph.condition_lights(world, cond, baseline_m=rig.baseline):
        if pl.parent == "ego":
            T = pl.T_local  # the vehicle at the origin until the renderer sets each frame's pose
        elif pl.parent is not None:
            T = world.actors[pl.parent].pose_at(0.0) @ pl.T_local
        else:
            T = pl.T_local
        e = {
            "type": pl.kind,
            "id": pl.key,
            "to_world": mi.ScalarTransform4f(T.tolist()),
            "intensity": {"type": "rgb", "value": pl.intensity_rgb()},
        }
        if pl.profile is not None:
            e["cutoff_angle"] = float(pl.profile.cutoff_deg)
            e["beam_width"] = float(pl.profile.beam_deg)
            if pl.profile.texture is not None:
                e["texture"] = textures.get(pl.profile.name) or textures.setdefault(
                    pl.profile.name, _profile_texture(pl.profile)
                )
        d[pl.key] = e
        out.phys_lights.append(pl)
        if pl.parent == "ego":
            out.ego_lights.append(ActorLight(f"{pl.key}.to_world", "ego", pl.T_local))
            continue
        out.sampled_lights.append(
            SampledLight(pl.key, float(max(pl.intensity_rgb())), pl.T_local[:3, 3].copy(), pl.parent)
        )
        if pl.parent is not None:
            out.actor_lights.append(ActorLight(f"{pl.key}.to_world", pl.parent, pl.T_local))


def _profile_texture(profile: ph.SpotProfile):
    """The spot's intensity pattern as a Mitsuba bitmap (photometry.SpotProfile's lookup)."""
    import mitsuba as mi

    # one channel (Y): the spot multiplies it with its RGB intensity; a third of RGB's lookups
    tex = mi.Bitmap(np.array(profile.texture, np.float32)[..., None].copy(), mi.Bitmap.PixelFormat.Y)  # writable copy
    return mi.load_dict({"type": "bitmap", "bitmap": tex, "filter_type": "bilinear", "wrap_mode": "clamp", "raw": True})


def _area_emitter(colour, luminance_cd_m2: float):
    import mitsuba as mi

    rgb = ph.unit_luminance_rgb(colour) * float(luminance_cd_m2)
    return mi.load_dict(
        {"type": "area", "sampling_weight": AREA_SAMPLING_WEIGHT, "radiance": {"type": "rgb", "value": rgb.tolist()}}
    )


def _visible_luminance(world: World, obj: WorldObject, m: Material, cond: ConditionSpec, ours: bool) -> float:
    """Luminance of a visible emitter in cd/m2, derived from the light it shows.

    A lamp head emits the lamp's flux from its lower face (Lambertian, ``Phi / (pi A)``); a
    headlight lens shows the low beam's glare intensity over its frontal area. Any other
    emissive material keeps its ``emission`` luminance. With Mitsuba's integrators (scalar
    fallback) visible emitters light the scene too: there they carry at most
    ``FALLBACK_VISIBLE_FLUX_SHARE`` of the light's flux.
    """
    own = float(np.asarray(m.emission, float) @ np.asarray(REC709_LUMA))
    if obj.semantic == "lamp":
        area = ph.facing_area_m2(obj.vertices, obj.faces, (0.0, 0.0, -1.0))
        lum, flux = ph.lamp_head_luminance_cd_m2(cond.lamp_flux_lm, area), cond.lamp_flux_lm
    elif obj.actor is not None:
        n = sum(1 for li in world.lights if li.actor == obj.actor and li.group == "headlight")
        area = ph.facing_area_m2(obj.vertices, obj.faces, (1.0, 0.0, 0.0))
        if n == 0 or area <= 0:
            return own
        peak = cond.headlight_intensity_cd
        lum = ph.headlight_lens_luminance_cd_m2(peak, area / n)
        flux = n * peak * ph.profile_solid_angle_sr(ph.low_beam_profile())
    else:
        return own
    if not ours:
        lum = min(lum, ph.FALLBACK_VISIBLE_FLUX_SHARE * flux / (np.pi * max(area, 1e-9)))
    return lum


# Warm interior light seen through a window (~3000 K) in linear Rec. 709, before scaling to Y = 1.
WINDOW_LIGHT_RGB = (1.0, 0.78, 0.55)


def _add_windows(d: dict, world: World, obj: WorldObject, cond: ConditionSpec, mats: MaterialFactory, ours: bool):
    """A glass object split into its lit and dark windows (``lit_window_share``, seeded by the world).

    Lit windows are visible-only area emitters with plvo_path (their light does not reach the
    street); with Mitsuba's integrators they also light nearby surfaces.
    """
    lit = ph.lit_window_faces(obj, cond.lit_window_share, world.seed)
    bsdf = mats.bsdf(obj.material)
    for part, mask in (("", ~lit), ("__lit", lit)):
        if not mask.any():
            continue
        sub = dataclasses.replace(obj, name=obj.name + part, faces=obj.faces[mask])
        emitter = _area_emitter(WINDOW_LIGHT_RGB, cond.window_luminance_cd_m2) if part else None
        d[sub.name] = make_mesh(sub, obj.vertices, bsdf=bsdf, emitter=emitter)


def build_geometry_scene(world: World, rig: StereoRig) -> BuiltScene:
    """Geometry-only scene for the GT pass: position + shape-index AOVs at pixel centres."""
    check_rig(rig)
    out = BuiltScene(scene_dict={}, spp=1)
    d: dict = {"type": "scene", "integrator": {"type": "aov", "aovs": "p:position,si:shape_index"}}
    for name in SENSOR_IDS:
        d[name] = _sensor(name, rig, spp=1, gt=True, medium=False)
    for obj in world.objects:
        if obj.instance_id < 1 or obj.instance_id > 65535:
            raise RenderError(f"world object {obj.name!r}: instance_id must be in [1, 65535], got {obj.instance_id}")
        d[obj.name] = make_mesh(obj, object_vertices_at(world, obj, 0.0), with_uv=False)
        if obj.actor is not None:
            out.dynamic.append(DynamicMesh(f"{obj.name}.vertex_positions", obj.vertices, obj.actor))
    out.scene_dict = d
    return out


def shape_index_table(scene, instance_of: dict[str, int]) -> np.ndarray:
    """LUT: value of the ``shape_index`` AOV -> our instance id (0 = sky / unknown).

    Measured: JIT variants write the shape's registry id (global to the process, so it
    differs between scenes), scalar variants write position in ``scene.shapes()`` + 1.
    """
    import drjit as dr
    import mitsuba as mi

    shapes = list(scene.shapes())
    if mi.variant().startswith("scalar"):
        values = np.arange(1, len(shapes) + 1)
    else:
        values = np.asarray(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shapes)), np.int64)
    lut = np.zeros(int(values.max(initial=0)) + 1, np.uint16)
    for v, sh in zip(values, shapes):
        lut[v] = instance_of.get(sh.id(), 0)
    return lut
