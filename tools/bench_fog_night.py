"""Render cost of fog_night (lamps and low beams scattering in fog) against fog, same spp.

Renders stereo pairs of the default drive under ``fog``, ``fog_night`` with the lamps'
single scattering (fog_scatter_lights; its default 1 and 2 samples per light),
``fog_night`` without it and ``night``, all at the same spp and
size, in a rotating order after one warm-up render of each kernel; reports the CPU time per
pair (all threads: the steadier measure on a shared machine) and the ratios, and the share of
the fog_night image's mean luminance that the in-scattering adds.

    PYTHONPATH=$PWD python tools/bench_fog_night.py [--size 320 240] [--frames 5 15 25] [--spp 4]
        [--out results/bench_fog_night.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from plvo_bench.provenance import machine_info, write_result
from plvo_bench.render.camera_model import luminance
from plvo_bench.render.renderer import ConditionRenderer
from plvo_bench.render.variant import select_variant
from plvo_bench.scenario import ConditionSpec, condition_defaults, load_scenario
from plvo_bench.seeding import derive_seed
from plvo_bench.world import build_world, plan_drive

CASES = {
    "fog": ("fog", {}),
    "fog_night": ("fog_night", {}),
    "fog_night_no_scatter": ("fog_night", {"fog_scatter_lights": False}),
    "fog_night_2_samples": ("fog_night", {"fog_scatter_samples": 2}),
    "night": ("night", {}),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="scenarios/default.toml")
    ap.add_argument("--size", type=int, nargs=2, default=(320, 240))
    ap.add_argument("--frames", type=int, nargs="+", default=[5, 15, 25])
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--out", type=Path, default=Path("results/bench_fog_night.json"))
    a = ap.parse_args(argv)
    choice = select_variant("auto")
    sc = load_scenario(a.scenario)
    sc = dataclasses.replace(sc, camera=dataclasses.replace(sc.camera, width=a.size[0], height=a.size[1]))
    world = build_world(sc.world, derive_seed(sc.meta.seed, "world"))
    drive = plan_drive(world, sc.drive, sc.camera, derive_seed(sc.meta.seed, "drive"))
    seed = derive_seed(sc.meta.seed, "render")
    cache = Path(tempfile.mkdtemp(prefix="plvo-fog-night-"))
    renderers = {}
    for name, (kind, kw) in CASES.items():
        cond = ConditionSpec(kind=kind, **{**condition_defaults(kind), **kw, "spp": a.spp})
        renderers[name] = ConditionRenderer(world, sc.camera.rig(), cond, sc.render, cache_dir=cache, seed=seed)
    cpu = {n: [] for n in CASES}
    mean_lum = {n: [] for n in CASES}
    k0 = a.frames[0]
    for r in renderers.values():  # warm-up: compile each kernel once
        r.render(float(drive.timestamps[k0]), drive.T_world_left[k0], frame_index=k0)
    names = list(CASES)
    for i, k in enumerate(a.frames):
        for n in names[i % len(names) :] + names[: i % len(names)]:  # rotate the order
            c0 = time.process_time()
            hdr = renderers[n].render(float(drive.timestamps[k]), drive.T_world_left[k], frame_index=k)
            cpu[n].append(time.process_time() - c0)
            mean_lum[n].append(float(luminance(hdr.left).mean()))
    per_pair = {n: float(np.median(v)) for n, v in cpu.items()}
    res = {
        "variant": choice.name,
        "machine": machine_info(),
        "size": list(a.size),
        "spp": a.spp,
        "frames": a.frames,
        "cpu_seconds_per_pair": per_pair,
        "cpu_seconds_all": cpu,
        "ratio_fog_night_vs_fog": per_pair["fog_night"] / per_pair["fog"],
        "ratio_scatter_on_vs_off": per_pair["fog_night"] / per_pair["fog_night_no_scatter"],
        "ratio_fog_night_vs_night": per_pair["fog_night"] / per_pair["night"],
        "mean_luminance": mean_lum,
        "scatter_share_of_mean_luminance": float(
            1.0 - np.mean(mean_lum["fog_night_no_scatter"]) / np.mean(mean_lum["fog_night"])
        ),
    }
    write_result(a.out, res, command=[sys.executable, *sys.argv])
    print({k: res[k] for k in ("cpu_seconds_per_pair", "ratio_fog_night_vs_fog", "ratio_scatter_on_vs_off")})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
