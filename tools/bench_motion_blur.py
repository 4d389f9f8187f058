"""Benchmark of exposure-linked motion blur: render cost with blur on vs off, side by side.

Renders frames of the default drive where the car moves (4-5 m/s) under the night condition
(auto-exposure reaches the 30 ms cap), at the same spp with blur off and on, alternating
the order per frame, after one warm-up render of each kernel. Also records the auto-exposure
plan of those frames (metering pass cost, exposure, predicted blur), the error of the
constant-twist camera model against the planner's exact poses over every frame of the drive,
and the stratification of the sampler's time samples.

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

from plvo_bench.atomic import write_json
from plvo_bench.provenance import machine_info
from plvo_bench.render.camera_model import AutoExposureLoop
from plvo_bench.render.motion import Shutter, plan_frame, twist_model_error
from plvo_bench.render.renderer import ConditionRenderer, condition_spp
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


def _plan(renderer: ConditionRenderer, sc, cond, drive, frames: list[int]):
    """Meter every frame the auto-exposure loop needs, then plan each benchmarked frame."""
    loop = AutoExposureLoop(cond.auto_exposure_time_constant_s, 1.0 / sc.drive.fps)
    need = sorted({j for k in frames for j in loop.history(k)} | set(frames))
    readings, meter_s = {}, []
    for j in need:
        t0 = time.perf_counter()
        readings[j] = renderer.meter(float(drive.timestamps[j]), drive.T_world_left[j], frame_index=j)
        meter_s.append(time.perf_counter() - t0)
    plans = {
        k: plan_frame(
            k,
            float(drive.timestamps[k]),
            drive.pose_at,
            readings,
            loop,
            cond,
            readout_s=sc.camera.rolling_shutter_readout_s,
            width=sc.camera.width,
            height=sc.camera.height,
            blur_supported=renderer.supports_motion,
        )
        for k in frames
    }
    return plans, meter_s, len(need)


def _time_render(renderer, drive, k: int, shutter: Shutter | None) -> float:
    t0 = time.perf_counter()
    t = float(drive.timestamps[k])
    renderer.render(t, drive.T_world_left[k], frame_index=k, shutter=shutter, pose_at=drive.pose_at)
    return time.perf_counter() - t0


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


def run(args: argparse.Namespace) -> dict:
    t_start = time.perf_counter()
    variant = select_variant("auto")
    sc, world, drive = _drive(args.scenario, *args.size)
    cond = sc.conditions[args.condition]
    rig = sc.camera.rig()
    renderer = ConditionRenderer(
        world, rig, cond, sc.render, cache_dir=Path(args.cache), seed=derive_seed(sc.meta.seed, "render")
    )
    frames = list(args.frames)
    plans, meter_s, metered = _plan(renderer, sc, cond, drive, frames)
    blur = {k: Shutter(p.timestamp_s, p.exposure_s, p.readout_s) for k, p in plans.items()}
    # warm-up: compile both kernels (static and moving) before timing
    _time_render(renderer, drive, frames[0], None)
    _time_render(renderer, drive, frames[0], blur[frames[0]])
    rows = []
    for n, k in enumerate(frames * args.repeats):
        order = (None, blur[k]) if n % 2 == 0 else (blur[k], None)
        times = {("on" if sh is not None else "off"): _time_render(renderer, drive, k, sh) for sh in order}
        rows.append({"frame": k, "first": "off" if n % 2 == 0 else "on", "off_s": times["off"], "on_s": times["on"]})
    off, on = np.array([r["off_s"] for r in rows]), np.array([r["on_s"] for r in rows])
    ratio = float(on.sum() / off.sum())
    fx = rig.intrinsics.fx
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
        "stereo_pair_render_s": rows,
        "median_off_s": float(np.median(off)),
        "median_on_s": float(np.median(on)),
        "ratio_on_off": ratio,
        "median_frame_ratio_on_off": float(np.median(on / off)),
        "target_ratio": TARGET_RATIO,
        "target_ok": ratio <= TARGET_RATIO,
        "twist_model_error": [
            _twist_errors(drive, fx, 0.03, 0.0),
            _twist_errors(drive, fx, 0.03, 0.03),
        ],
        "time_stratification": _time_stratification(),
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
    p.add_argument("--repeats", type=int, default=2, help="timed passes over the frames")
    p.add_argument("--cache", default="out/.cache")
    p.add_argument("--out", default="results/bench_motion_blur.json")
    args = p.parse_args(argv)
    res = run(args)
    write_json(Path(args.out), res)
    print(json.dumps({k: res[k] for k in ("median_off_s", "median_on_s", "ratio_on_off", "target_ok")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
