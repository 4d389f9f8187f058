"""Benchmark of exposure-linked motion blur: render cost with blur on vs off, side by side.

Renders frames of the default drive where the car moves (4-5 m/s) under the night condition
(auto-exposure reaches the 30 ms cap), at the same spp with blur off, with camera blur only
and with camera blur plus the moving actors' sub-exposures, in a rotating order, after one
warm-up render of each kernel. Also records the auto-exposure
plan of those frames (metering pass cost, exposure, predicted blur), the error of the
constant-twist camera model against the planner's exact poses over every frame of the drive,
the stratification of the sampler's time samples, and the measured blur across GT line edges
of blurred vs sharp frames against the blur predicted from GT poses (edge_blur_check).

    PYTHONPATH=$PWD python tools/bench_motion_blur.py [--size 320 240] [--frames 19 20 21]
        [--condition night] [--out results/bench_motion_blur.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import map_coordinates

from plvo_bench.conventions import invert, transform
from plvo_bench.gt.lines2d import project_lines
from plvo_bench.provenance import machine_info, write_result
from plvo_bench.render.camera_model import luminance
from plvo_bench.render.motion import ExposurePlanner, Shutter, twist_model_error
from plvo_bench.render.renderer import ConditionRenderer, GeometryRenderer, condition_spp
from plvo_bench.render.scene import COLOUR_SAMPLER
from plvo_bench.render.variant import select_variant
from plvo_bench.scenario import load_scenario
from plvo_bench.seeding import derive_seed
from plvo_bench.world import build_world, plan_drive

TARGET_RATIO = 1.2


def _drive(scenario: str, width: int, height: int):
    sc = load_scenario(scenario)
    sc = dataclasses.replace(sc, camera=dataclasses.replace(sc.camera, width=width, height=height))
    world = build_world(sc.world, derive_seed(sc.meta.seed, "world"))
    drive = plan_drive(world, sc.drive, sc.camera, derive_seed(sc.meta.seed, "drive"))
    return sc, world, drive


def _renderer(sc, world, cond, cache) -> ConditionRenderer:
    seed = derive_seed(sc.meta.seed, "render")
    return ConditionRenderer(world, sc.camera.rig(), cond, sc.render, cache_dir=Path(cache), seed=seed)


def _plan(renderer: ConditionRenderer, sc, cond, drive, frames: list[int]):
    """Meter every frame the auto-exposure loop needs, then plan each benchmarked frame."""
    planner = ExposurePlanner(renderer, drive, cond, sc.camera, sc.drive.fps)
    need = sorted({j for k in frames for j in planner.loop.history(k)} | set(frames))
    meter_s = []
    for j in need:
        t0 = time.perf_counter()
        planner.reading(j)
        meter_s.append(time.perf_counter() - t0)
    return {k: planner.plan(k) for k in frames}, meter_s, len(need)


def _time_render(renderer, drive, k: int, shutter: Shutter | None) -> tuple[float, float]:
    """(wall, CPU) seconds of one stereo pair; CPU time (all of the process's threads) is the
    steadier measure of cost on a machine shared with other jobs."""
    t0, c0 = time.perf_counter(), time.process_time()
    t = float(drive.timestamps[k])
    renderer.render(t, drive.T_world_left[k], frame_index=k, shutter=shutter, pose_at=drive.pose_at)
    return time.perf_counter() - t0, time.process_time() - c0


def _timing(renderer: ConditionRenderer, drive, frames: list[int], blur: dict, repeats: int, steps: list[int]) -> dict:
    """Stereo-pair render times: static (``off``), camera blur with the actors at the timestamp
    (``camera``) and camera blur with K actor sub-exposures (``actorsK``), in a rotating order,
    after one warm-up of each."""
    default = renderer.actor_steps

    def one(k: int, variant: str) -> tuple[float, float]:
        renderer.actor_steps = int(variant[6:]) if variant.startswith("actors") else 1
        return _time_render(renderer, drive, k, None if variant == "off" else blur[k])

    variants = ["off", "camera", *[f"actors{n}" for n in steps]]
    for v in variants:  # compile every kernel before timing
        one(frames[0], v)
    rows = []
    for n, k in enumerate(frames * repeats):
        r = n % len(variants)
        order = variants[r:] + variants[:r]
        times = {v: one(k, v) for v in order}
        rows.append({"frame": k, "order": order, **{f"{v}_s": times[v][0] for v in variants}})
        rows[-1].update({f"{v}_cpu_s": times[v][1] for v in variants})
    renderer.actor_steps = default
    med = {f"median_{v}{c}_s": float(np.median([r[f"{v}{c}_s"] for r in rows])) for v in variants for c in ("", "_cpu")}
    # medians: the machine is shared, and a neighbour's burst hits one render, not the run
    out = {"default_actor_blur_steps": default, "stereo_pair_render_s": rows, **med}
    for v in variants[1:]:
        out[f"ratio_{v}_off"] = med[f"median_{v}_s"] / med["median_off_s"]
        out[f"ratio_{v}_off_cpu"] = med[f"median_{v}_cpu_s"] / med["median_off_cpu_s"]
    return out


def _ok(timing: dict, full: dict, variant: str) -> bool | None:
    """Both the wall and the CPU ratio of ``variant`` within the target, at every size timed."""
    ratios = [t[f"ratio_{variant}_off{c}"] for t in (timing, full) if f"ratio_{variant}_off" in t for c in ("", "_cpu")]
    return all(r <= TARGET_RATIO for r in ratios) if ratios else None


def _twist_errors(drive, fx: float, exposure_s: float, readout_s: float) -> dict:
    shutters = [Shutter(float(t), exposure_s, readout_s) for t in drive.timestamps]
    errs = np.array([twist_model_error(drive.pose_at, sh) for sh in shutters])
    dp, dr = errs.max(axis=0)
    return {
        "exposure_s": exposure_s,
        "readout_s": readout_s,
        "max_position_error_m": float(dp),
        "max_rotation_error_rad": float(dr),
        # image error of the worst frame: rotation x fx plus position x fx at 5 m
        "max_image_error_px_at_5m": float(dr * fx + dp * fx / 5.0),
    }


def _time_stratification(n: int = 16) -> dict:
    """Variance of a pixel's mean ray.time over n samples: 1/(12 n^3) stratified, 1/(12 n) not."""
    import mitsuba as mi

    class TimeProbe(mi.SamplingIntegrator):
        def sample(self, scene, sampler, ray, medium=None, active=True):
            return mi.Spectrum(ray.time), mi.Bool(True), []

    mi.register_integrator("plvo_time_probe", lambda p: TimeProbe(p))
    out = {}
    for sampler in (COLOUR_SAMPLER, "independent"):
        film = {"type": "hdrfilm", "width": 64, "height": 48, "rfilter": {"type": "box"}}
        sensor = {"type": "perspective", "shutter_open": 0.0, "shutter_close": 1.0, "film": film}
        sensor["sampler"] = {"type": sampler, "sample_count": n}
        scene = mi.load_dict({"type": "scene", "integrator": {"type": "plvo_time_probe"}, "sensor": sensor})
        t = np.asarray(mi.render(scene, seed=1))[..., 0]
        out[sampler] = {"spp": n, "var_of_pixel_mean_time": float(t.var())}
    out["stratified_expectation"] = 1.0 / (12 * n**3)
    out["independent_expectation"] = 1.0 / (12 * n)
    return out


# ----------------------------------------------------------------------------- edge blur on the drive

PROFILE_HALF_PX = 14.0  # a profile across an edge spans +-14 px
PROFILE_STEP_PX = 0.25
PIECE_PX = 12.0  # GT segments are cut into 12 px pieces, each measured on its own
FIT_HALF_PX = 6.0  # the box fit compares +-6 px around the edge
MIN_PREDICTED_PX = 2.0  # below this a box length is not measurable on a noisy profile
MIN_STEP_CONTRAST = 0.3  # |far right - far left| of the sharp profile / its mean


def _pieces(lines, T: np.ndarray, K, dynamic: set[int]):
    """(image point, unit direction, world point) of 12 px pieces of the static GT segments."""
    Tinv = invert(T)
    for s in range(len(lines)):
        if int(lines.instance_id[s]) in dynamic:  # actors move by themselves (not blurred)
            continue
        a2, b2 = lines.segments[s, :2].astype(float), lines.segments[s, 2:].astype(float)
        length = float(np.linalg.norm(b2 - a2))
        n = int(length // PIECE_PX)
        if n < 2:
            continue
        A3, B3 = lines.endpoints3d[s]
        za, zb = transform(Tinv, A3)[2], transform(Tinv, B3)[2]
        for q in range(n):
            f = (q + 0.5) / n
            s3 = f * za / ((1 - f) * zb + f * za)  # image-linear -> 3D parameter (perspective)
            yield a2 + f * (b2 - a2), (b2 - a2) / length, A3 + s3 * (B3 - A3)


def _profiles(sharp: np.ndarray, blurred: np.ndarray, p: np.ndarray, d: np.ndarray):
    """Mean profiles across the edge at ``p`` (9 rows along it), or None near the border."""
    n = np.array([-d[1], d[0]])
    ss = np.arange(-PROFILE_HALF_PX, PROFILE_HALF_PX + 1e-9, PROFILE_STEP_PX)
    pts = p[None, None] + ss[None, :, None] * n + np.arange(-4, 5)[:, None, None] * d
    h, w = sharp.shape
    if pts[..., 0].min() < 1 or pts[..., 0].max() > w - 2 or pts[..., 1].min() < 1 or pts[..., 1].max() > h - 2:
        return None
    coords = [pts[..., 1], pts[..., 0]]
    return map_coordinates(sharp, coords, order=1).mean(axis=0), map_coordinates(blurred, coords, order=1).mean(axis=0)


def _fit_box(sharp: np.ndarray, blurred: np.ndarray, max_px: float) -> float:
    """Box length (px) that best turns the sharp profile into the blurred one (least squares)."""
    c = int(round(PROFILE_HALF_PX / PROFILE_STEP_PX))
    win = slice(c - int(FIT_HALF_PX / PROFILE_STEP_PX), c + int(FIT_HALF_PX / PROFILE_STEP_PX) + 1)
    best_err, best_len = np.inf, 0.0
    for length in np.arange(0.0, max_px, 0.1):
        k = max(1, int(round(length / PROFILE_STEP_PX)))
        err = float(((np.convolve(sharp, np.ones(k) / k, mode="same")[win] - blurred[win]) ** 2).sum())
        if err < best_err:
            best_err, best_len = err, float(length)
    return best_len


def edge_blur_check(sc, world, drive, cond, renderer, frames: list[int]) -> dict:
    """Measured blur across GT line edges of blurred vs sharp frames, against the blur predicted
    from the GT lines' 3D points and the exact poses at exposure start and end.

    Each 12 px piece of a visible static GT segment gives a predicted blur across the edge,
    ``|m . n|`` (``m``: image motion of the piece's 3D point over the exposure, ``n``: the edge
    normal), and a measured one: the box length that best maps the sharp frame's profile across
    the edge onto the blurred frame's (same spp, left camera, luminance)."""
    rig = sc.camera.rig()
    K = rig.intrinsics
    geo = GeometryRenderer(world, rig, with_position=False)
    planner = ExposurePlanner(renderer, drive, cond, sc.camera, sc.drive.fps)
    dynamic = {o.instance_id for o in world.objects if o.actor is not None}
    rows, per_frame = [], {}
    for k in frames:
        t, T = float(drive.timestamps[k]), drive.T_world_left[k]
        plan = planner.plan(k)
        e = plan.exposure_s
        t0 = time.perf_counter()
        sharp = luminance(renderer.render(t, T, frame_index=k).left)
        t1 = time.perf_counter()
        blurred = luminance(renderer.render(t, T, frame_index=k, shutter=Shutter(t, e), pose_at=drive.pose_at).left)
        t2 = time.perf_counter()
        lines = project_lines(world.lines_at(t), K, T, geo.render(t, T).left.depth)
        T0, T1 = invert(drive.pose_at(t - 0.5 * e)), invert(drive.pose_at(t + 0.5 * e))
        n_before = len(rows)
        for p, d, X in _pieces(lines, T, K, dynamic):
            m = K.project(transform(T1, X)[None])[0][0] - K.project(transform(T0, X)[None])[0][0]
            predicted = abs(float(m @ np.array([-d[1], d[0]])))
            prof = _profiles(sharp, blurred, p, d) if predicted >= MIN_PREDICTED_PX else None
            if prof is None:
                continue
            ps, pb = prof
            q = int(3.0 / PROFILE_STEP_PX)
            if abs(ps[-q:].mean() - ps[:q].mean()) < MIN_STEP_CONTRAST * max(float(ps.mean()), 1e-12):
                continue
            measured = _fit_box(ps, pb, min(3.0 * predicted + 6.0, 2.0 * PROFILE_HALF_PX - 2.0 * FIT_HALF_PX))
            rows.append((k, predicted, measured))
        per_frame[str(k)] = {
            "exposure_s": e,
            "gain": plan.gain,
            "pieces": len(rows) - n_before,
            # one render each (the first of each kernel compiles it): not the timing benchmark
            "sharp_pair_s": t1 - t0,
            "blurred_pair_s": t2 - t1,
        }
    arr = np.array(rows)
    ratio = arr[:, 2] / arr[:, 1]
    bands = {}
    for lo, hi in ((2, 4), (4, 8), (8, 1000)):
        m = (arr[:, 1] >= lo) & (arr[:, 1] < hi)
        if m.any():
            bands[f"{lo}-{hi}px"] = {"pieces": int(m.sum()), "median_ratio": float(np.median(ratio[m]))}
    med = float(np.median(ratio))
    return {
        "condition": cond.kind,
        "exposure": cond.exposure,
        "resolution": [K.width, K.height],
        "spp": renderer.spp,
        "frames": per_frame,
        "pieces": len(rows),
        "median_predicted_px": float(np.median(arr[:, 1])),
        "median_measured_px": float(np.median(arr[:, 2])),
        "median_ratio_measured_predicted": med,
        "ratio_iqr": [float(x) for x in np.percentile(ratio, [25, 75])],
        "by_predicted_blur": bands,
        "target": "median within 15 %",
        "target_ok": abs(med - 1.0) <= 0.15,
    }


def auto_plan_of_the_drive(sc, world, drive, cache: Path) -> dict:
    """Every condition's auto-exposure and blur decision on every frame (metering passes only)."""
    out = {}
    for cname, cond in sc.conditions.items():
        r = _renderer(sc, world, cond, cache)
        plans, _, _ = _plan(r, sc, cond, drive, list(range(len(drive))))
        blurred = [k for k, p in plans.items() if p.motion_blur]
        med = np.array([p.predicted_blur_px for p in plans.values()])
        out[cname] = {
            "motion_blur": cond.motion_blur,
            "threshold_px": cond.motion_blur_threshold_px,
            "exposure_s_range": [min(p.exposure_s for p in plans.values()), max(p.exposure_s for p in plans.values())],
            "gain_range": [min(p.gain for p in plans.values()), max(p.gain for p in plans.values())],
            "max_predicted_blur_px": float(np.nanmax(med)),
            "blurred_frames": blurred,
            "predicted_blur_px": [round(float(x), 4) for x in med],
        }
    return out


def run(args: argparse.Namespace) -> dict:
    t_start = time.perf_counter()
    variant = select_variant("auto")
    sc, world, drive = _drive(args.scenario, *args.size)
    cond = sc.conditions[args.condition]
    rig = sc.camera.rig()
    renderer = _renderer(sc, world, cond, args.cache)
    frames = list(args.frames)
    plans, meter_s, metered = _plan(renderer, sc, cond, drive, frames)
    blur = {k: Shutter(p.timestamp_s, p.exposure_s, p.readout_s) for k, p in plans.items()}
    steps = sorted({renderer.actor_steps, 2, 4} - {1})
    timing = _timing(renderer, drive, frames, blur, args.repeats, steps)
    timing_full = {}
    if args.full_size_timing:
        fsc, fworld, fdrive = _drive(args.scenario, *args.edge_size)
        fr = _renderer(fsc, fworld, cond, args.cache)
        fplans, _, _ = _plan(fr, fsc, cond, fdrive, frames)
        fblur = {k: Shutter(p.timestamp_s, p.exposure_s, p.readout_s) for k, p in fplans.items()}
        timing_full = {"resolution": list(args.edge_size), **_timing(fr, fdrive, frames, fblur, 1, steps)}
    fx = rig.intrinsics.fx
    edges = []
    if args.edge_frames:
        esc, eworld, edrive = _drive(args.scenario, *args.edge_size)
        for cname, exposure in ((args.condition, None), ("clear", "0.03")):
            econd = esc.conditions[cname]
            if exposure is not None:  # the same geometry, lit by day, at the night's exposure
                econd = dataclasses.replace(econd, exposure=exposure)
            er = _renderer(esc, eworld, econd, args.cache)
            edges.append(edge_blur_check(esc, eworld, edrive, econd, er, list(args.edge_frames)))
    auto = {}
    if args.auto_plan:
        asc, aworld, adrive = _drive(args.scenario, *args.edge_size)
        auto = auto_plan_of_the_drive(asc, aworld, adrive, Path(args.cache))
    return {
        "benchmark": "motion_blur",
        "command": " ".join(shlex.quote(a) for a in [sys.executable, *sys.argv]),
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "scenario": args.scenario,
        "condition": args.condition,
        "resolution": list(args.size),
        "spp": condition_spp(cond, sc.render),
        "variant": variant.to_dict(),
        "integrator": renderer.integrator,
        "sampler": COLOUR_SAMPLER,
        "frames": frames,
        "plans": {str(k): p.to_dict() for k, p in plans.items()},
        "speed_mps": {str(k): float(drive.speed_mps[k]) for k in frames},
        "meter_pass": {"frames_metered": metered, "mean_s": float(np.mean(meter_s)), "max_s": float(np.max(meter_s))},
        "timing": timing,
        "target_ratio": TARGET_RATIO,
        "timing_full_size": timing_full,
        "target_ok_camera_blur": _ok(timing, timing_full, "camera"),
        "target_ok_with_actors_default_steps": _ok(timing, timing_full, f"actors{renderer.actor_steps}"),
        "twist_model_error": [
            _twist_errors(drive, fx, 0.03, 0.0),
            _twist_errors(drive, fx, 0.03, 0.03),
        ],
        "time_stratification": _time_stratification(),
        "edge_blur_on_the_drive": edges,
        "auto_plan_of_the_drive": {"resolution": list(args.edge_size), "conditions": auto},
        "load_average_at_end": list(os.getloadavg()),
        "machine": machine_info(),
        "total_wall_s": time.perf_counter() - t_start,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="scenarios/default.toml")
    p.add_argument("--condition", default="night")
    p.add_argument("--size", type=int, nargs=2, default=(320, 240), metavar=("W", "H"))
    p.add_argument("--frames", type=int, nargs="+", default=[19, 20, 21])
    p.add_argument("--repeats", type=int, default=4, help="timed passes over the frames")
    p.add_argument("--edge-size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    p.add_argument("--edge-frames", type=int, nargs="*", default=[20, 21], help="none: skip the edge check")
    p.add_argument("--no-auto-plan", dest="auto_plan", action="store_false", help="skip the per-condition plan")
    p.add_argument("--no-full-size-timing", dest="full_size_timing", action="store_false", help="time only at --size")
    p.add_argument("--cache", default="out/.cache")
    p.add_argument("--out", default="results/bench_motion_blur.json")
    args = p.parse_args(argv)
    res = run(args)
    write_result(Path(args.out), res)
    summary = {k: v for k, v in res["timing"].items() if k.startswith("ratio")}
    summary.update({f"full_{k}": v for k, v in res["timing_full_size"].items() if k.startswith("ratio")})
    summary["edges"] = [
        (e["condition"], e["pieces"], e["median_ratio_measured_predicted"]) for e in res["edge_blur_on_the_drive"]
    ]
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
