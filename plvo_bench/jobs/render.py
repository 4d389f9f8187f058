"""Render a scenario into dataset sequences: world -> drive -> renderer -> writer.

Resumable by construction: every file is written atomically and a frame counts as done
when all its files exist, so a killed job loses nothing finished and a rerun skips it.
The condition-independent ground truth (depth, instances, 2D lines) of a frame is
rendered once per drive and hard-linked into the other conditions' folders.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..atomic import locked, write_json
from ..dataset.cache import key_inputs
from ..dataset.layout import GT_KINDS, RENDER_KEY, SequenceLayout, frame_name
from ..dataset.reader import read_lines_file
from ..dataset.writer import FrameData, SequenceWriter, instances_from_objects
from ..errors import ScenarioError
from ..fingerprint import fingerprint
from ..gt.lines2d import project_lines
from ..gt.visibility import frame_contrast
from ..render.camera_model import apply_camera_model
from ..render.denoise import denoise
from ..render.motion import ExposurePlanner, FrameExposure, row_poses
from ..render.photometry import RoadMeter
from ..render.renderer import ConditionRenderer, GeometryRenderer, condition_spp
from ..render.settings import RenderSettings, resolve_render_settings
from ..scenario import ConditionSpec, Scenario, load_scenario
from ..seeding import derive_seed
from ..world import build_world, plan_drive
from ..world.types import Drive, World

log = logging.getLogger(__name__)

DEFAULT_OUT = Path("out")


@dataclass
class RenderStats:
    """Timing of one condition's render, for the overhead benchmark."""

    condition: str
    frames_rendered: int = 0
    frames_skipped: int = 0
    wall_seconds: float = 0.0  # the whole per-frame pipeline (render + GT + camera model + writes)
    render_seconds: float = 0.0  # raw mi.render time of the colour frames
    gt_render_seconds: float = 0.0  # raw mi.render time of the AOV (ground-truth) frames
    denoise_seconds: float = 0.0  # OIDN on the colour frames (part of making the radiance)
    load_seconds: float = 0.0  # scene load (once per drive and condition)
    frame_seconds: list[float] = field(default_factory=list)

    @property
    def overhead_ratio(self) -> float | None:
        """Pipeline wall time / (mi.render of colour and GT + denoising): what the glue costs."""
        raw = self.render_seconds + self.gt_render_seconds + self.denoise_seconds
        return self.wall_seconds / raw if raw > 0 else None


@dataclass
class PreparedDrive:
    scenario: Scenario
    world: World
    drive: Drive
    seeds: dict[str, int]


def prepare(scenario: Scenario, frames: int | None = None) -> PreparedDrive:
    """Build the world and the ego drive of a scenario (deterministic in its seed)."""
    seeds = {
        "scenario": scenario.meta.seed,
        "world": derive_seed(scenario.meta.seed, "world"),
        "drive": derive_seed(scenario.meta.seed, "drive"),
        # pixels only: render.noise_seed re-draws them on the same world, drive and GT
        "render": derive_seed(scenario.render.noise_seed or scenario.meta.seed, "render"),
        "sensor_noise": derive_seed(scenario.render.noise_seed or scenario.meta.seed, "sensor_noise"),
    }
    try:
        world = build_world(scenario.world, seeds["world"])
        drive = plan_drive(world, scenario.drive, scenario.camera, seeds["drive"])
    except ScenarioError as e:
        if e.file.startswith("<"):  # the world layer does not know which file it came from
            raise ScenarioError(scenario.path, e.key, e.expected, e.got) from None
        raise
    if frames is not None:
        if frames < 2:
            raise ScenarioError(scenario.path, "--frames", "at least 2 frames", frames)
        n = min(frames, len(drive))
        drive = drive.head(n)  # keeps the exact continuous-time motion (motion blur needs it)
    return PreparedDrive(scenario, world, drive, seeds)


def resolve_condition(cond: ConditionSpec, drive: Drive) -> ConditionSpec:
    """Turn a drive-relative sun azimuth into the absolute one the renderer uses."""
    if not cond.sun_azimuth_relative:
        return cond
    fwd = drive.T_world_left[0][:3, 2]  # optical axis in the world (z up)
    heading = float(np.degrees(np.arctan2(fwd[1], fwd[0])))  # ccw from +x, like the renderer
    return dataclasses.replace(
        cond, sun_azimuth_deg=(heading + cond.sun_azimuth_deg) % 360.0, sun_azimuth_relative=False
    )


def select_conditions(scenario: Scenario, names: list[str] | None) -> list[str]:
    if not names:
        return list(scenario.conditions)
    unknown = [n for n in names if n not in scenario.conditions]
    if unknown:
        raise ScenarioError(
            scenario.path,
            f"conditions.{unknown[0]}",
            f"a condition defined in the scenario ({', '.join(scenario.conditions)})",
            unknown[0],
        )
    return names


RENDER_KEY_FILE = RENDER_KEY


def render_keys(sc: Scenario, condition: str, variant: str, quality: str) -> dict:
    """What a sequence folder was rendered from: ``key`` (pixels: the content-addressed
    cache key plus the quality) and ``gt_key`` (the condition-independent ground truth)."""
    inputs = key_inputs(sc, condition, variant)
    c = inputs["content"]
    gt = {k: c[k] for k in ("seed", "world", "drive", "camera", "recipe_sha256")}
    return {"key": fingerprint({**inputs, "quality": quality}), "gt_key": fingerprint({**gt, "code": inputs["code"]})}


def _stored_keys(lay: SequenceLayout) -> dict | None:
    p = lay.dir / RENDER_KEY_FILE
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None


def claim_sequence(lay: SequenceLayout, keys: dict, *, force: bool, file) -> None:
    """Resume only what was rendered from the same settings and code; ``force`` renders a
    stale folder anew instead of refusing it."""
    if lay.dir.is_dir() and any(lay.dir.iterdir()):
        old = _stored_keys(lay)
        if old is not None and old.get("key") == keys["key"]:
            return
        if not force:
            was = f"render key {str(old.get('key'))[:12]}" if old else f"no {RENDER_KEY_FILE}"
            raise ScenarioError(
                file,
                "<resume>",
                f"a fresh --out, or --force to render anew: {lay.dir} holds "
                f"frames rendered from other settings or code ({was}, now {keys['key'][:12]})",
            )
        log.warning("%s was rendered from other settings or code: rendering it anew (--force)", lay.dir)
        shutil.rmtree(lay.dir)
    lay.dir.mkdir(parents=True, exist_ok=True)
    write_json(lay.dir / RENDER_KEY_FILE, keys)


def _gt_source(root: Path, sequence: str, conditions: list[str], i: int, gt_key: str) -> SequenceLayout | None:
    """A condition folder of the same drive and code that already holds frame i's GT."""
    for c in conditions:
        lay = SequenceLayout.of(root, sequence, c)
        if all(p.is_file() for p in lay.frame_files(i, GT_KINDS)) and (_stored_keys(lay) or {}).get("gt_key") == gt_key:
            return lay
    return None


class _GroundTruth:
    """Lazily loaded geometry renderer + 2D line projection for one drive."""

    def __init__(self, prep: PreparedDrive):
        self.prep = prep
        self._renderer = None

    @property
    def render_seconds(self) -> float:
        return self._renderer.render_seconds if self._renderer else 0.0

    def frame(self, i: int) -> dict:
        sc, drive = self.prep.scenario, self.prep.drive
        rig = sc.camera.rig()
        if self._renderer is None:
            self._renderer = GeometryRenderer(self.prep.world, rig, with_position=False, variant=sc.render.variant)
        t, T_left = float(drive.timestamps[i]), drive.T_world_left[i]
        gt = self._renderer.render(t, T_left)
        lines = self.prep.world.lines_at(t)
        T_right = rig.right_pose(T_left)
        return {
            "depth_left": gt.left.depth,
            "depth_right": gt.right.depth,
            "instance_left": gt.left.instance,
            "instance_right": gt.right.instance,
            "lines_left": project_lines(lines, rig.intrinsics, T_left, gt.left.depth),
            "lines_right": project_lines(lines, rig.intrinsics, T_right, gt.right.depth),
        }


def render_scenario(
    scenario_path: str | Path,
    out: str | Path = DEFAULT_OUT,
    *,
    conditions: list[str] | None = None,
    frames: int | None = None,
    quality: str = "full",
    progress: bool = True,
    cache_dir: str | Path | None = None,
    frame_range: tuple[int, int] | None = None,
    force: bool = False,
) -> dict[str, RenderStats]:
    """Render every selected condition of a scenario; returns per-condition timing.

    A folder rendered from other settings or code (``render_key.json``) is refused, or with
    ``force`` rendered anew; one from the same settings is resumed.

    ``frame_range`` (start, stop) renders only those frames (a suite work unit; several
    units may share a folder, so stale temporaries are left to the caller) and writes the
    manifest only once every frame of the drive is done."""
    if quality not in ("preview", "full"):
        raise ScenarioError(scenario_path, "--quality", "preview or full", quality)
    sc = load_scenario(scenario_path)
    names = select_conditions(sc, conditions)
    settings = resolve_render_settings(sc.render)  # variant -> integrator -> denoiser, resolved once
    out = Path(out)
    cache = Path(cache_dir) if cache_dir else out / ".cache"
    t_prep = time.perf_counter()
    prep = prepare(sc, frames)
    log.info(
        "world: %d objects, %d 3D lines; drive: %d frames (%.1fs to build)",
        len(prep.world.objects),
        len(prep.world.lines),
        len(prep.drive),
        time.perf_counter() - t_prep,
    )
    drive = prep.drive
    gt = _GroundTruth(prep)
    actor_poses = {
        name: np.stack([a.pose_at(float(t)) for t in drive.timestamps]) for name, a in prep.world.actors.items()
    }
    job = _DriveJob(sc, prep, gt, actor_poses, out, cache, settings, names, quality, force, frame_range, progress)
    stats: dict[str, RenderStats] = {}
    for cname in names:
        # one render of a folder at a time: a second one waits, then finds the frames done;
        # suite units render disjoint frame ranges of one folder side by side (shared lock)
        lock = out / sc.name / f".{cname}.lock"
        with locked(lock, shared=frame_range is not None, what=f"{sc.name}/{cname}"):
            stats[cname] = _render_condition(job, cname)
    return stats


@dataclass
class _DriveJob:
    """What every condition of one drive's render shares (built once per drive)."""

    sc: Scenario
    prep: PreparedDrive
    gt: _GroundTruth
    actor_poses: dict
    out: Path
    cache: Path
    settings: RenderSettings
    names: list[str]
    quality: str
    force: bool
    frame_range: tuple[int, int] | None
    progress: bool
    road_meter: RoadMeter | None = None  # built once per drive, when a condition is finalized

    def meter(self) -> RoadMeter:
        if self.road_meter is None:
            self.road_meter = RoadMeter(self.prep.world, baseline_m=self.sc.camera.baseline_m)
        return self.road_meter


def _road_illuminance(meter: RoadMeter, cond: ConditionSpec, drive: Drive) -> dict:
    """Road illuminance in lux per frame, from the lights directly (not from the image), for
    the manifest; deterministic, so frames rendered by another run are measured alike."""
    rows = [meter.measure(cond, float(t), T)[0] for t, T in zip(drive.timestamps, drive.T_world_left)]
    return {
        "definition": "horizontal illuminance on the lane centre 10 m ahead (render.photometry.RoadMeter): "
        "direct light of the sun and of lamps / headlights (shadowed) and the sky (its visible share); "
        "no inter-reflections",
        "render_unit": "1 render radiance unit = 1/683 W/(m2 sr) = 1 cd/m2 at Rec. 709 Y = 1",
        "per_frame_lux": [round(r.lux, 5) for r in rows],
        "per_frame_outside_headlights_lux": [round(r.outside_headlights_lux, 6) for r in rows],
        "per_frame_by_source": [r.to_dict()["by_source"] for r in rows],
        "median_lux": float(np.median([r.lux for r in rows])),
    }


def _render_condition(job: _DriveJob, cname: str) -> RenderStats:
    """One condition of the drive: claim (or resume) its folder, render the frames it lacks,
    write the manifest once every frame is there."""
    sc, prep, gt, out, names, quality, frame_range = (
        job.sc,
        job.prep,
        job.gt,
        job.out,
        job.names,
        job.quality,
        job.frame_range,
    )
    settings = job.settings
    rig = sc.camera.rig()
    drive = prep.drive
    cond = resolve_condition(sc.conditions[cname], drive)
    cond = settings.condition(cond)
    keys = render_keys(sc, cname, settings.variant.name, quality)
    claim_sequence(SequenceLayout.of(out, sc.name, cname), keys, force=job.force, file=sc.path)
    writer = SequenceWriter(
        out,
        sc.name,
        cname,
        with_rgb=sc.render.write_rgb,
        with_hdr=sc.render.write_hdr,
        with_line_contrast=True,
        clean_tmp=frame_range is None,
    )
    writer.write_static(
        rig,
        drive.timestamps,
        drive.T_world_left,
        lines3d=prep.world.lines,
        instances=instances_from_objects(prep.world.objects),
        actor_poses=job.actor_poses,
    )
    lo, hi = _frame_range(sc, frame_range, len(drive))
    todo = [i for i in range(lo, hi) if not writer.frame_done(i)]
    st = RenderStats(cname, frames_skipped=hi - lo - len(todo))
    # the manifest is written once every frame of the drive is there (a suite unit may hold only some)
    finalize = frame_range is None or all(writer.frame_done(i) for i in range(len(drive)) if i not in todo)
    if not todo and (writer.layout.manifest.is_file() or not finalize):
        return st  # nothing to render and nothing new to record: no scene is loaded
    renderer = ConditionRenderer(
        prep.world,
        rig,
        cond,
        sc.render,
        preview=(quality == "preview"),
        cache_dir=job.cache,
        seed=prep.seeds["render"],
        settings=settings,
    )
    # exposure (and so blur) of a frame is planned before it renders, from the frames before it
    planner = ExposurePlanner(renderer, drive, cond, sc.camera, sc.drive.fps)
    exposures: dict[int, FrameExposure] = {}
    st.load_seconds = renderer.load_seconds
    gt_before = gt.render_seconds
    bar = tqdm(todo, desc=f"{sc.name}/{cname}", unit="frame", disable=not job.progress)
    for i in bar:
        t0 = time.perf_counter()
        exposures[i] = _plan(planner, i, sc, cname)
        # a hidden sidecar for the run or suite unit that finalizes (folded into the manifest then)
        write_json(_exposure_sidecar(writer, i), exposures[i].to_dict())
        st.denoise_seconds += _render_one(
            i, sc, prep, cond, renderer, writer, gt, out, names, keys["gt_key"], exposures[i]
        )
        st.frame_seconds.append(time.perf_counter() - t0)
        st.frames_rendered += 1
    st.wall_seconds = float(sum(st.frame_seconds))
    st.render_seconds = renderer.render_seconds
    st.gt_render_seconds = gt.render_seconds - gt_before
    if finalize:
        extra = _manifest_extra(sc, cname, cond, prep, settings, quality)
        extra["shutter"] = planner.manifest()
        extra["road_illuminance"] = _road_illuminance(job.meter(), cond, drive)
        extra["renderer"]["light_cells_missed_lux_max"] = max(renderer.light_cell_missed_lux, default=0.0)
        extra["exposures"] = [_exposure_record(planner, exposures, writer, i, sc, cname) for i in range(len(drive))]
        if sc.camera.rolling_shutter_readout_s > 0:  # the rolling-shutter GT: every row's exact pose
            plans = [exposures.get(i) or _plan(planner, i, sc, cname) for i in range(len(drive))]
            rows = np.stack([row_poses(drive.pose_at, p.shutter, sc.camera.height) for p in plans])
            np.savez_compressed(writer.layout.dir / ROW_POSES, T_world_left=rows.astype(np.float64))
        for i in range(len(drive)):  # folded into the manifest: not sequence files
            _exposure_sidecar(writer, i).unlink(missing_ok=True)
        writer.finalize(extra)
    return st


ROW_POSES = "row_poses.npz"  # (frames, H, 4, 4) T_world_left at each row's exposure centre


def _exposure_sidecar(writer: SequenceWriter, i: int) -> Path:
    return writer.layout.dir / f".{frame_name(i)}.exposure.json"


def _exposure_record(
    planner: ExposurePlanner, exposures: dict, writer: SequenceWriter, i: int, sc: Scenario, cname: str
) -> dict:
    """Frame i's exposure record: planned in this run, else its sidecar (another unit of the
    suite rendered it), else planned again (the plan is a pure function of the drive)."""
    if i in exposures:
        return exposures[i].to_dict()
    try:
        return json.loads(_exposure_sidecar(writer, i).read_text())
    except (OSError, ValueError):
        return _plan(planner, i, sc, cname).to_dict()


def _plan(planner: ExposurePlanner, i: int, sc: Scenario, cname: str) -> FrameExposure:
    try:
        return planner.plan(i)
    except ValueError as e:  # motion_blur = "on" with an integrator that cannot move rays
        raise ScenarioError(sc.path, f"conditions.{cname}.motion_blur", str(e)) from None


def _frame_range(sc: Scenario, frame_range: tuple[int, int] | None, n: int) -> tuple[int, int]:
    if frame_range is None:
        return 0, n
    lo, hi = frame_range
    if not 0 <= lo < hi <= n:
        raise ScenarioError(sc.path, "frame_range", f"0 <= start < stop <= {n} frames", frame_range)
    return lo, hi


def _render_one(i, sc, prep, cond, renderer, writer, gt, out, names, gt_key: str, plan: FrameExposure) -> float:
    """Render, denoise, expose and write frame i; returns the seconds spent denoising."""
    drive = prep.drive
    t = float(drive.timestamps[i])
    hdr = renderer.render(t, drive.T_world_left[i], frame_index=i, shutter=plan.shutter, pose_at=drive.pose_at)
    imgs, radiance = {}, {}
    # The exposure was planned before the render (the shutter time sets the blur), by the
    # auto-exposure loop from the metering passes of this and earlier frames, and is shared by
    # both cameras (a stereo rig syncs exposure). Each metering pass is a pure function of its
    # frame, so a frame re-rendered after an interruption is bit-identical to the original.
    shared, denoise_s = plan.exposure, 0.0
    for cam_idx, (cam, raw, aux) in enumerate((("left", hdr.left, hdr.aux_left), ("right", hdr.right, hdr.aux_right))):
        # the renderer's residual is removed from the radiance, never from the GT
        t_dn = time.perf_counter()
        radiance[cam] = denoise(raw, cond.denoiser, aux.albedo if aux else None, aux.normal if aux else None)
        denoise_s += time.perf_counter() - t_dn
        # Noise stream per (condition, frame, camera): reproducible and independent of resume order.
        noise = np.random.default_rng(derive_seed(prep.seeds["sensor_noise"], writer.condition, i, cam_idx))
        imgs[cam] = apply_camera_model(radiance[cam], cond, noise, shared, rgb=sc.render.write_rgb)
        # the noise-free image must carry signal: sensor noise alone would hide a black frame
        _check_frame(
            sc,
            writer.condition,
            cond,
            i,
            cam,
            raw,
            apply_camera_model(radiance[cam], cond, None, imgs[cam].exposure).gray_u8,
        )
    frame = FrameData(left=imgs["left"].gray_u8, right=imgs["right"].gray_u8)
    if sc.render.write_rgb:
        frame.rgb_left, frame.rgb_right = imgs["left"].rgb_u8, imgs["right"].rgb_u8
    if sc.render.write_hdr:
        frame.hdr_left, frame.hdr_right = radiance["left"], radiance["right"]  # as the camera saw it
    # GT already on disk (another condition, or this one before an interruption): link it.
    src = _gt_source(out, sc.name, names, i, gt_key)
    if src is None:
        for k, v in gt.frame(i).items():
            setattr(frame, k, v)
        lines = (frame.lines_left, frame.lines_right)
    else:
        lines = read_lines_file(src.lines(i))
    # Visibility of every GT segment in *this* condition, measured on the denoised radiance
    # (the raw estimate's noise would inflate the contrast of flat areas).
    frame.contrast_left, frame.contrast_right = frame_contrast(*lines, radiance["left"], radiance["right"])
    writer.write_frame(i, frame, gt_from=src)
    return denoise_s


# Keys most likely behind a frame with no information, per kind (checked in this order).
_SUSPECT_KEYS = {
    "clear": ("sun_illuminance_lux", "sky_luminance_cd_m2"),
    "glare": ("sun_illuminance_lux", "sky_luminance_cd_m2"),
    "fog": ("visibility_m", "fog_luminance_cd_m2"),
    "night": ("lamp_flux_lm", "headlight_intensity_cd"),
    "night_unlit": ("headlight_intensity_cd", "ego_headlights_on"),
    "fog_night": ("lamp_flux_lm", "visibility_m"),
    "wet": ("sun_illuminance_lux", "sky_luminance_cd_m2"),
}


def _check_frame(
    sc: Scenario, cname: str, cond: ConditionSpec, i: int, cam: str, raw: np.ndarray, img: np.ndarray
) -> None:
    """A frame that carries nothing (NaN radiance, a constant noise-free image) is an error."""
    where = f"{sc.path}: condition '{cname}', frame {i}, {cam} camera"
    if not np.isfinite(raw).all():
        raise ScenarioError(
            sc.path, f"conditions.{cname}", f"settings that render finite radiance ({where} has NaN/inf radiance)"
        )
    if img.min() == img.max():
        keys = ", ".join(f"conditions.{cname}.{k}" for k in _SUSPECT_KEYS[cond.kind])
        raise ScenarioError(
            sc.path,
            f"conditions.{cname}",
            f"an image with some contrast: {where} is "
            f"constant at {int(img.min())}; check {keys} and the camera keys (exposure, "
            "full_well_e, read_noise_e, bloom_*)",
        )


def _manifest_extra(
    sc: Scenario, cname: str, cond: ConditionSpec, prep: PreparedDrive, settings: RenderSettings, quality: str
) -> dict:
    return {
        "scenario": sc.to_dict(),
        "seeds": prep.seeds,
        "renderer": {
            "variant": settings.variant.to_dict(),
            # the JIT target and the host's ISA (OIDN / Embree dispatch on it): where bytes may differ
            "jit": settings.jit.to_dict() if settings.jit else None,
            "quality": quality,
            "integrator": settings.integrator,
            "spp": condition_spp(cond, sc.render, preview=quality == "preview"),
            "denoiser": cond.denoiser,
        },
        "condition_params": dataclasses.asdict(cond),  # as rendered (sun azimuth resolved)
        "world": {
            "objects": len(prep.world.objects),
            "lines3d": len(prep.world.lines),
            "triangles": int(sum(len(o.faces) for o in prep.world.objects)),
        },
    }


# ----------------------------------------------------------------------------- CLI
