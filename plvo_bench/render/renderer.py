"""Render a drive: one loaded scene per condition, per-frame updates via ``mi.traverse``.

ENVIRONMENT.md: repeated ``load_dict`` leaks memory and re-JITs kernels, so each
renderer loads its scene exactly once; frames only move sensors, dynamic meshes and
actor-attached lights through ``params.update()``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..conventions import Intrinsics, StereoRig, mitsuba_to_world
from ..scenario import ConditionSpec, RenderSpec
from ..world.types import World
from . import photometry as ph
from .camera_model import log_average, luminance
from .motion import PoseFn, RayMotion, Shutter
from .portable import pass_seed, pass_sizes
from .scene import (
    METER_SENSOR_ID,
    METER_SPP,
    NEAR_CLIP_M,
    SENSOR_IDS,
    BuiltScene,
    TextureProvider,
    build_condition_scene,
    build_geometry_scene,
    meter_rig,
    shape_index_table,
)
from .settings import RenderSettings, resolve_render_settings
from .variant import RenderError, VariantChoice, select_variant

log = logging.getLogger(__name__)

LIGHT_WEIGHT_MIN_DIST_M = 6.0  # lights closer than this are weighted as if this far
LIGHT_WEIGHT_FLOOR = 1e-3  # relative weight floor: keeps every light sampled (unbiased)
# plvo_path: per-cell light lists (bounded cost per shading point) instead of every lamp
USE_LIGHT_CELLS = True


@dataclass
class AuxBuffers:
    """First-hit albedo and normal of one camera (denoiser auxiliaries), (H, W, 3) each."""

    albedo: np.ndarray
    normal: np.ndarray


@dataclass
class MeterReading:
    """One metering pass (renderer.meter): what auto-exposure and the blur predictor see."""

    log_average: float  # log-average luminance of the pass, cd/m2 (render units, see render.photometry)
    depth: np.ndarray | None  # (h, w) z-depth in metres at the meter's size, 0 = sky; None: unknown
    intrinsics: Intrinsics  # of the metering pass (the left camera's view, downscaled)


@dataclass
class StereoHDR:
    left: np.ndarray  # (H, W, 3) float32 linear radiance
    right: np.ndarray
    aux_left: AuxBuffers | None = None  # written by plvo_path only
    aux_right: AuxBuffers | None = None


def condition_spp(cond: ConditionSpec, render: RenderSpec, *, preview: bool = False) -> int:
    """Samples per pixel of a condition: its own ``spp`` or the scenario's ``render.spp``."""
    if preview:
        return int(render.preview_spp)
    return int(cond.spp or render.spp)


@dataclass
class CameraGT:
    depth: np.ndarray  # (H, W) float32 z-depth in metres, 0 = no hit
    instance: np.ndarray  # (H, W) uint16 WorldObject.instance_id, 0 = sky
    position: np.ndarray | None = None  # (H, W, 3) float32 world xyz (0 where no hit)


@dataclass
class StereoGT:
    left: CameraGT
    right: CameraGT


def render_seed(seed: int, frame_index: int, camera: int, part: int | None = None) -> int:
    """Deterministic 32-bit Mitsuba seed from (scenario seed, frame, camera[, sub-exposure])."""
    key = [int(seed) & 0xFFFFFFFF, int(frame_index), int(camera)] + ([] if part is None else [1 + int(part)])
    return int(np.random.SeedSequence(key).generate_state(1)[0])


def frame_index_from_time(t: float) -> int:
    return int(round(float(t) * 1e6))


class _TraverseScene:
    """A loaded scene plus the handful of parameters that change per frame."""

    def __init__(self, world: World, built: BuiltScene, variant: VariantChoice, *, portable: bool = False):
        import mitsuba as mi

        self.world, self.built, self.variant, self.portable = world, built, variant, portable
        t0 = time.perf_counter()
        self.scene = mi.load_dict(built.scene_dict)
        self.params = mi.traverse(self.scene)
        self.load_seconds = time.perf_counter() - t0
        ids = [s.id() for s in self.scene.sensors()]
        self.sensor_index = {name: ids.index(name) for name in (*SENSOR_IDS, METER_SENSOR_ID) if name in ids}
        self._float = type(self.params[built.dynamic[0].key]) if built.dynamic else None
        self._last_t: float | None = None
        self._init_light_cells()

    def _set_pose(self, sensor: str, T_world_cam: np.ndarray) -> None:
        import mitsuba as mi

        R = np.asarray(T_world_cam)[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
            raise RenderError("camera pose must be a rigid transform (Mitsuba rejects scaled sensors)")
        self.params[f"{sensor}.to_world"] = mi.ScalarTransform4f(mitsuba_to_world(T_world_cam).tolist())

    def update(
        self, t: float, T_world_left: np.ndarray, rig: StereoRig, sensor_poses: dict[str, np.ndarray] | None = None
    ) -> None:
        """Actors at time ``t``; sensors at ``sensor_poses`` (default: the rig at ``T_world_left``)."""
        import mitsuba as mi

        poses_of = sensor_poses or {SENSOR_IDS[0]: T_world_left, SENSOR_IDS[1]: rig.right_pose(T_world_left)}
        if METER_SENSOR_ID in self.sensor_index:
            poses_of = {**poses_of, METER_SENSOR_ID: T_world_left}
        for sensor, T in poses_of.items():
            self._set_pose(sensor, T)
        weighted = bool(self.built.sampled_lights) and self.built.integrator != "plvo"
        needs_poses = self._last_t is None or t != self._last_t or weighted
        poses = self.world.actor_poses(t) if needs_poses else {}  # once per update
        if self._last_t is None or t != self._last_t:
            for dm in self.built.dynamic:
                T = poses[dm.actor]
                v = dm.vertices_obj @ T[:3, :3].T + T[:3, 3]
                self.params[dm.key] = self._float(v.astype(np.float32).ravel())
            for al in self.built.actor_lights:
                self.params[al.key] = mi.ScalarTransform4f((poses[al.actor] @ al.T_actor_light).tolist())
            self._last_t = t
        self._set_light_weights(T_world_left, poses)
        self._set_ego_lights(T_world_left)
        self._set_light_cells(t, T_world_left, poses)
        self.params.update()

    def _init_light_cells(self) -> None:
        """plvo_path evaluates per-cell light lists instead of every lamp (integrator.set_light_cells)."""
        self._grid, self.cell_dropped_lux = None, []
        if self.built.integrator != "plvo" or not self.built.phys_lights or not USE_LIGHT_CELLS:
            return
        emitters = list(self.scene.emitters())
        index = {e.id(): i for i, e in enumerate(emitters)}  # our lights' ids are unique
        self._n_emitters = len(emitters)
        self._cell_index = np.array([index[pl.key] for pl in self.built.phys_lights], np.int64)
        self._grid = ph.LightGrid.over(self.world.bounds)

    def _set_light_cells(self, t: float, T_world_left: np.ndarray, poses: dict) -> None:
        if getattr(self, "_grid", None) is None:
            return
        poses = poses or self.world.actor_poses(t)
        g, lights = self._grid, self.built.phys_lights
        Ts = ph.light_transforms(lights, poses, ph.ego_vehicle_pose(T_world_left))
        local, _, dropped = g.table(lights, Ts)
        table = np.where(local >= 0, self._cell_index[np.maximum(local, 0)], -1)
        n, at = self._n_emitters, self._cell_index
        pos, axis, cos_cut, peak = np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, -1.0), np.zeros(n)
        pos[at], axis[at] = [T[:3, 3] for T in Ts], [T[:3, 2] for T in Ts]
        cos_cut[at] = [-1.0 if pl.profile is None else np.cos(np.radians(pl.profile.cutoff_deg)) for pl in lights]
        peak[at] = [pl.intensity_cd for pl in lights]
        self.scene.integrator().set_light_cells(g, table, pos, axis, cos_cut, peak)
        self.cell_dropped_lux.append(float(dropped.max(initial=0.0)))  # bias bound, per frame

    def _set_ego_lights(self, T_world_left: np.ndarray) -> None:
        """The ego car's low beams follow the camera (photometry.ego_vehicle_pose)."""
        if not self.built.ego_lights:
            return
        import mitsuba as mi

        T_vehicle = ph.ego_vehicle_pose(T_world_left)
        for el in self.built.ego_lights:
            self.params[el.key] = mi.ScalarTransform4f((T_vehicle @ el.T_actor_light).tolist())

    def _set_light_weights(self, T_world_left: np.ndarray, poses: dict) -> None:
        """Importance-sample lights by their power over squared distance to the camera.

        Mitsuba picks an emitter in proportion to its ``sampling_weight`` (uniform by
        default); with dozens of street lamps most samples would go to lamps far out of
        view and night frames stay noisy at any affordable spp. Re-weighting per frame is
        unbiased (every weight stays > 0) and cut the error ~10x in a measured test.
        """
        if not self.built.sampled_lights or self.built.integrator == "plvo":
            return  # plvo_path evaluates every delta light itself, weights unused
        c = np.asarray(T_world_left)[:3, 3]
        w = []
        for sl in self.built.sampled_lights:
            p = sl.position if sl.actor is None else poses[sl.actor][:3, :3] @ sl.position + poses[sl.actor][:3, 3]
            w.append(sl.power / max(float(np.linalg.norm(p - c)), LIGHT_WEIGHT_MIN_DIST_M) ** 2)
        w = np.maximum(np.asarray(w) / max(max(w), 1e-12), LIGHT_WEIGHT_FLOOR)
        for sl, wi in zip(self.built.sampled_lights, w):
            self.params[f"{sl.key}.sampling_weight"] = float(wi)

    def check_inside_fog(self, T_world_left: np.ndarray, rig: StereoRig) -> None:
        box = self.built.fog_box
        if box is None:
            return
        for T in (T_world_left, rig.right_pose(T_world_left)):
            c = np.asarray(T)[:3, 3]
            if np.any(c <= box[0]) or np.any(c >= box[1]):
                raise RenderError(
                    f"camera at {c.round(2).tolist()} is outside the fog volume "
                    f"{box.round(1).tolist()}: enlarge world.bounds"
                )

    def set_shutter(self, sensor: str, open_time: float, opens: float = 0.0) -> None:
        """Shutter [opens, opens + open_time] of a sensor (0: every ray at time 0, the static render)."""
        changed = False
        for key, value in ((f"{sensor}.shutter_open", opens), (f"{sensor}.shutter_open_time", open_time)):
            if self.params[key] != value:
                self.params[key] = float(value)
                changed = True
        if changed:
            self.params.update()

    def render(self, sensor: str, seed: int, spp: int) -> tuple[np.ndarray, float]:
        import drjit as dr
        import mitsuba as mi

        t0 = time.perf_counter()
        passes = pass_sizes(spp, self.portable)
        arr = None
        for k, n in enumerate(passes):
            img = mi.render(self.scene, sensor=self.sensor_index[sensor], seed=pass_seed(seed, k), spp=n)
            dr.eval(img)
            part = np.array(img, dtype=np.float32)
            # weighted by its samples and summed in pass order: the same bytes on every host
            arr = part if len(passes) == 1 else (0 if arr is None else arr) + part * np.float32(n / spp)
        return arr, time.perf_counter() - t0


class ConditionRenderer:
    """Colour HDR stereo frames of one condition; the scene is loaded once."""

    def __init__(
        self,
        world: World,
        rig: StereoRig,
        condition: ConditionSpec,
        render_spec: RenderSpec,
        *,
        preview: bool = False,
        cache_dir: str | Path,
        seed: int = 0,
        texture_provider: TextureProvider | None = None,
        fog_camera_rays: bool = True,
        settings: RenderSettings | None = None,
    ):
        self.actor_steps = int(render_spec.actor_blur_steps)
        settings = settings or resolve_render_settings(render_spec)
        self.variant, self.integrator = settings.variant, settings.integrator
        self.rig, self.condition, self.seed = rig, condition, int(seed)
        self.spp = condition_spp(condition, render_spec, preview=preview)
        built = build_condition_scene(
            world,
            rig,
            condition,
            render_spec,
            spp=self.spp,
            cache_dir=Path(cache_dir),
            integrator=self.integrator,
            texture_provider=texture_provider,
            fog_camera_rays=fog_camera_rays,
        )
        self._scene = _TraverseScene(world, built, self.variant, portable=settings.portable)
        self._meter_K = meter_rig(rig).intrinsics
        self.load_seconds = self._scene.load_seconds
        self.render_seconds = 0.0  # sum of raw mi.render wall times (both cameras)
        self.frame_seconds: list[float] = []  # raw render time per stereo frame
        log.info(
            "loaded %s scene (%d objects, %d spp) in %.2f s on %s",
            condition.kind,
            len(world.objects),
            self.spp,
            self.load_seconds,
            self.variant.name,
        )

    @property
    def light_cell_missed_lux(self) -> list[float]:
        """Per rendered frame, the largest light (lux, LightGrid's estimate) a cell's full list
        had no room for: the bias bound of the per-cell light lists (empty: none used)."""
        return list(getattr(self._scene, "cell_dropped_lux", []))

    @property
    def supports_motion(self) -> bool:
        """Motion blur and rolling shutter live in ``plvo_path`` (integrator.set_motion)."""
        return self.integrator == "plvo"

    def _integrator(self):
        return self._scene.scene.integrator()

    def meter(self, t: float, T_world_left: np.ndarray, *, frame_index: int | None = None) -> MeterReading:
        """Metering pass of the left camera at time ``t``: a low-resolution, few-spp static render
        whose luminance feeds the auto-exposure loop and whose depth predicts the blur."""
        fi = frame_index_from_time(t) if frame_index is None else int(frame_index)
        self._scene.check_inside_fog(T_world_left, self.rig)
        self._scene.update(t, T_world_left, self.rig)
        if self.supports_motion:
            self._integrator().set_motion(None)
        arr, _ = self._scene.render(METER_SENSOR_ID, render_seed(self.seed, fi, 2), METER_SPP)
        depth = None
        if arr.shape[-1] >= 10:  # plvo_path's 'dist' AOV: ray length from the near plane -> z-depth
            K = self._meter_K
            uv = K.pixel_grid()
            norm = np.sqrt(1.0 + ((uv[..., 0] - K.cx) / K.fx) ** 2 + ((uv[..., 1] - K.cy) / K.fy) ** 2)
            dist = arr[..., 9]
            depth = np.where(dist > 0, dist / norm + NEAR_CLIP_M, 0.0).astype(np.float32)
        lum = luminance(np.nan_to_num(arr[..., :3], nan=0.0, posinf=0.0, neginf=0.0))
        return MeterReading(log_average(lum), depth, self._meter_K)

    def actor_sub_exposures(self, t: float, exposure_s: float, T_world_left: np.ndarray) -> int:
        """Sub-exposures for the actors: ``actor_blur_steps`` when an actor in view of the left
        camera (its vertices' image bounding box overlaps the image; occlusion ignored:
        conservative) moves a vertex by more than ``motion_blur_threshold_px`` by its own
        motion over the exposure, else 1 (no extra render calls)."""
        built = self._scene.built
        steps = min(self.actor_steps, self.spp)
        if steps <= 1 or not built.dynamic:
            return 1
        world, K = self._scene.world, self.rig.intrinsics
        T_cam_world = np.linalg.inv(np.asarray(T_world_left))
        ends = [world.actor_poses(t - 0.5 * exposure_s), world.actor_poses(t + 0.5 * exposure_s)]
        for dm in built.dynamic:
            uv, ok = [], np.ones(len(dm.vertices_obj), bool)
            for poses in ends:
                T = T_cam_world @ poses[dm.actor]
                p = dm.vertices_obj @ T[:3, :3].T + T[:3, 3]
                ok &= p[:, 2] > 0.1
                uv.append(K.project(p)[0])
            if not ok.any():
                continue
            box = np.concatenate([uv[0][ok], uv[1][ok]])
            lo, hi = box.min(axis=0), box.max(axis=0)
            in_view = hi[0] >= -0.5 and hi[1] >= -0.5 and lo[0] <= K.width - 0.5 and lo[1] <= K.height - 0.5
            moved = float(np.linalg.norm(uv[1][ok] - uv[0][ok], axis=1).max())
            if in_view and moved > self.condition.motion_blur_threshold_px:
                return steps
        return 1

    def _sensor_poses(self, T_world_left: np.ndarray, shutter: Shutter | None, pose_at: PoseFn | None):
        """Per camera: the sensor pose and its ray motion over the frame's span (None: static)."""
        rig = self.rig
        if shutter is None or not shutter.moving:
            return [(T_world_left, None), (rig.right_pose(T_world_left), None)]
        if not self.supports_motion:
            raise RenderError(
                "motion blur / rolling shutter need render.integrator = 'plvo' (our integrator moves the "
                f"camera rays); {self.integrator!r} renders every frame at one instant"
            )
        if pose_at is None:
            raise RenderError("a moving shutter needs the drive's continuous-time poses (pose_at)")
        T0, T1 = np.asarray(pose_at(shutter.start_s)), np.asarray(pose_at(shutter.end_s))
        K = rig.intrinsics
        return [
            (T0, RayMotion.between(T0, T1, shutter, K)),
            (rig.right_pose(T0), RayMotion.between(rig.right_pose(T0), rig.right_pose(T1), shutter, K)),
        ]

    def render(
        self,
        t: float,
        T_world_left: np.ndarray,
        *,
        frame_index: int | None = None,
        shutter: Shutter | None = None,
        pose_at: PoseFn | None = None,
    ) -> StereoHDR:
        """One stereo frame at time ``t``. ``shutter`` (motion.Shutter) with a positive span
        integrates the camera's motion over it, from ``pose_at`` (the drive's exact poses);
        None or a zero span renders the instant ``t`` at ``T_world_left``.

        Moving actors (their meshes and lights) cannot move per sample: a blurred frame in
        which an actor's own motion shows (:meth:`actor_sub_exposures`) is rendered as
        ``render.actor_blur_steps`` sub-exposures, each an equal slice of the shutter
        (``ray.time`` in [s/K, (s+1)/K]) with the actors at the slice's centre and its share of
        the samples (their blur is a K-step staircase; the camera's stays continuous). Under a
        rolling shutter the slice times are the middle row's."""
        fi = frame_index_from_time(t) if frame_index is None else int(frame_index)
        self._scene.check_inside_fog(T_world_left, self.rig)
        cams = self._sensor_poses(T_world_left, shutter, pose_at)
        sensor_poses = {s: c[0] for s, c in zip(SENSOR_IDS, cams)}
        blur = shutter is not None and shutter.exposure_s > 0 and cams[0][1] is not None
        steps = self.actor_sub_exposures(t, shutter.exposure_s, T_world_left) if blur else 1
        spp_of = [self.spp // steps + (1 if s < self.spp % steps else 0) for s in range(steps)]
        acc: list[np.ndarray | None] = [None, None]
        total = 0.0
        for part in range(steps):
            t_part = t if steps == 1 else t + ((part + 0.5) / steps - 0.5) * shutter.exposure_s
            self._scene.update(t_part, T_world_left, self.rig, sensor_poses)
            for cam, sensor in enumerate(SENSOR_IDS):
                # static frames keep the shutter shut: no time sample is drawn, so their bytes are
                # those of a renderer without motion support
                self._scene.set_shutter(sensor, 1.0 / steps if blur else 0.0, part / steps if blur else 0.0)
                if self.supports_motion:
                    self._integrator().set_motion(cams[cam][1])
                seed = render_seed(self.seed, fi, cam, None if steps == 1 else part)
                arr, dt = self._scene.render(sensor, seed, spp_of[part])
                total += dt
                w = spp_of[part] / self.spp
                acc[cam] = arr if steps == 1 else (arr * w if acc[cam] is None else acc[cam] + arr * w)
        out, aux = [], []
        for arr in acc:
            assert arr is not None
            out.append(np.ascontiguousarray(arr[..., :3]))
            # plvo_path appends its AOVs (integrator.AOV_NAMES) after the colour channels
            aux.append(
                AuxBuffers(np.ascontiguousarray(arr[..., 3:6]), np.ascontiguousarray(arr[..., 6:9]))
                if arr.shape[-1] >= 9
                else None
            )
        self.render_seconds += total
        self.frame_seconds.append(total)
        return StereoHDR(out[0], out[1], aux[0], aux[1])


class GeometryRenderer:
    """Per-pixel ground truth (z-depth, instance id, world position) at pixel centres."""

    def __init__(self, world: World, rig: StereoRig, *, with_position: bool = True, variant: str = "auto"):
        self.variant = select_variant(variant)
        self.rig, self.with_position = rig, with_position
        self._scene = _TraverseScene(world, build_geometry_scene(world, rig), self.variant)
        self._lut = shape_index_table(self._scene.scene, {o.name: o.instance_id for o in world.objects})
        self.render_seconds = 0.0

    def _camera_gt(self, aov: np.ndarray, T_world_cam: np.ndarray) -> CameraGT:
        p, si = aov[..., :3], np.rint(aov[..., 3]).astype(np.int64)
        hit = (si > 0) & (si < len(self._lut))
        instance = np.where(hit, self._lut[np.clip(si, 0, len(self._lut) - 1)], 0).astype(np.uint16)
        hit &= instance > 0
        R, c = np.asarray(T_world_cam)[:3, :3], np.asarray(T_world_cam)[:3, 3]
        z = (p.astype(np.float64) - c) @ R[:, 2]  # z-depth, not the AOV's ray length
        depth = np.where(hit & (z > 0), z, 0.0).astype(np.float32)
        pos = np.where(hit[..., None], p, 0.0).astype(np.float32) if self.with_position else None
        return CameraGT(depth, instance, pos)

    def render(self, t: float, T_world_left: np.ndarray) -> StereoGT:
        self._scene.update(t, T_world_left, self.rig)
        gts = []
        for sensor, T in zip(SENSOR_IDS, (T_world_left, self.rig.right_pose(T_world_left))):
            aov, dt = self._scene.render(sensor, 0, 1)
            self.render_seconds += dt
            gts.append(self._camera_gt(aov, T))
        return StereoGT(gts[0], gts[1])
