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

from ..conventions import StereoRig, mitsuba_to_world
from ..scenario import ConditionSpec, RenderSpec
from ..world.types import World
from . import photometry as ph
from .scene import (
    SENSOR_IDS,
    BuiltScene,
    TextureProvider,
    build_condition_scene,
    build_geometry_scene,
    shape_index_table,
)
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


def resolve_integrator(requested: str, variant: VariantChoice) -> str:
    """``auto`` -> ``plvo`` on JIT variants, ``mitsuba`` on scalar ones (see integrator.py)."""
    if requested == "auto":
        return "mitsuba" if variant.name.startswith("scalar") else "plvo"
    if requested == "plvo" and variant.name.startswith("scalar"):
        raise RenderError(
            "render.integrator = 'plvo' needs a JIT variant (llvm_ad_rgb or cuda_ad_rgb); "
            f"{variant.name} is active: use 'mitsuba' or install libLLVM >= 16"
        )
    return requested


@dataclass
class CameraGT:
    depth: np.ndarray  # (H, W) float32 z-depth in metres, 0 = no hit
    instance: np.ndarray  # (H, W) uint16 WorldObject.instance_id, 0 = sky
    position: np.ndarray | None = None  # (H, W, 3) float32 world xyz (0 where no hit)


@dataclass
class StereoGT:
    left: CameraGT
    right: CameraGT


def render_seed(seed: int, frame_index: int, camera: int) -> int:
    """Deterministic 32-bit Mitsuba seed from (scenario seed, frame, camera)."""
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(frame_index), int(camera)]).generate_state(1)[0])


def frame_index_from_time(t: float) -> int:
    return int(round(float(t) * 1e6))


class _TraverseScene:
    """A loaded scene plus the handful of parameters that change per frame."""

    def __init__(self, world: World, built: BuiltScene, variant: VariantChoice):
        import mitsuba as mi

        self.world, self.built, self.variant = world, built, variant
        t0 = time.perf_counter()
        self.scene = mi.load_dict(built.scene_dict)
        self.params = mi.traverse(self.scene)
        self.load_seconds = time.perf_counter() - t0
        ids = [s.id() for s in self.scene.sensors()]
        self.sensor_index = {name: ids.index(name) for name in SENSOR_IDS}
        self._float = type(self.params[built.dynamic[0].key]) if built.dynamic else None
        self._last_t: float | None = None
        self._init_light_cells()

    def _set_pose(self, sensor: str, T_world_cam: np.ndarray) -> None:
        import mitsuba as mi

        R = np.asarray(T_world_cam)[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
            raise RenderError("camera pose must be a rigid transform (Mitsuba rejects scaled sensors)")
        self.params[f"{sensor}.to_world"] = mi.ScalarTransform4f(mitsuba_to_world(T_world_cam).tolist())

    def update(self, t: float, T_world_left: np.ndarray, rig: StereoRig) -> None:
        import mitsuba as mi

        self._set_pose(SENSOR_IDS[0], T_world_left)
        self._set_pose(SENSOR_IDS[1], rig.right_pose(T_world_left))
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

    def render(self, sensor: str, seed: int, spp: int) -> tuple[np.ndarray, float]:
        import drjit as dr
        import mitsuba as mi

        t0 = time.perf_counter()
        img = mi.render(self.scene, sensor=self.sensor_index[sensor], seed=seed, spp=spp)
        dr.eval(img)
        arr = np.array(img, dtype=np.float32)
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
    ):
        self.variant = select_variant(render_spec.variant)
        self.rig, self.condition, self.seed = rig, condition, int(seed)
        self.spp = condition_spp(condition, render_spec, preview=preview)
        self.integrator = resolve_integrator(render_spec.integrator, self.variant)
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
        self._scene = _TraverseScene(world, built, self.variant)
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

    def render(self, t: float, T_world_left: np.ndarray, *, frame_index: int | None = None) -> StereoHDR:
        fi = frame_index_from_time(t) if frame_index is None else int(frame_index)
        self._scene.check_inside_fog(T_world_left, self.rig)
        self._scene.update(t, T_world_left, self.rig)
        out, aux, total = [], [], 0.0
        for cam, sensor in enumerate(SENSOR_IDS):
            arr, dt = self._scene.render(sensor, render_seed(self.seed, fi, cam), self.spp)
            out.append(np.ascontiguousarray(arr[..., :3]))
            # plvo_path appends its AOVs (integrator.AOV_NAMES) after the colour channels
            aux.append(
                AuxBuffers(np.ascontiguousarray(arr[..., 3:6]), np.ascontiguousarray(arr[..., 6:9]))
                if arr.shape[-1] >= 9
                else None
            )
            total += dt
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
