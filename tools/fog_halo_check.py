"""Lamp halo in fog: plvo_path's equiangular single scattering against Mitsuba's volpath.

One spot lamp (no other light, no surfaces) in an unbounded homogeneous fog
(plvo_bench.render.halo): plvo_path at --spp-plvo, volpath with max_depth 2 (single
scattering only) at --spp-ref. The radial profile (mean luminance in rings around the lamp's
image) of both is written to results/fog_halo_check.json with the per-ring ratio, and a PNG
of both profiles. Several reference seeds give the reference's own Monte Carlo spread per ring.

    PYTHONPATH=$PWD python tools/fog_halo_check.py [--spp-plvo 1024] [--spp-ref 16384]
        [--out results/fog_halo_check.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from plvo_bench.provenance import write_result
from plvo_bench.render.variant import select_variant

TARGET = 0.10  # issue 22, item 4: within 10 % of the brute-force reference's radial profile
RING_EDGES_PX = np.array([0.0, 2.0, 4.0, 6.0, 9.0, 12.0, 16.0, 20.0, 26.0, 32.0])
# The rings within INNER_PX of the lamp hold few pixels and the steepest part of the halo:
# both renderers do them again on a crop at CROP_SPP_FACTOR x the spp (same camera, same seeds).
INNER_PX = 6.0
CROP_SPP_FACTOR = 64


def _ring_profiles(render, setup, centre, spp: int, seeds: int, crop) -> np.ndarray:
    """(seeds, rings) profiles: the outer rings from full images at ``spp``, the inner ones
    (r < INNER_PX) from a crop around the lamp at CROP_SPP_FACTOR x spp."""
    from plvo_bench.render import halo

    inner = RING_EDGES_PX[1:] <= INNER_PX
    out = []
    for seed in range(seeds):
        full = halo.radial_profile(halo.render_luminance(render(setup, spp, seed=seed)), centre, RING_EDGES_PX)
        img = halo.render_luminance(render(setup, spp * CROP_SPP_FACTOR, seed=seed, crop=crop))
        near = halo.radial_profile(img, centre, RING_EDGES_PX, offset=crop[:2])
        out.append(np.where(inner, near, full))
    return np.array(out)


def _profiles(setup, spp_plvo: int, spp_ref: int, seeds: int) -> dict:
    from plvo_bench.render import halo

    centre = halo.lamp_pixel(setup)
    crop = halo.crop_around(setup, centre, 2 * int(INNER_PX) + 2)
    t = time.perf_counter()
    ours = _ring_profiles(halo.plvo_scene, setup, centre, spp_plvo, seeds, crop)
    t_ours = time.perf_counter() - t
    off = halo.render_luminance(halo.plvo_scene(setup, 16, seed=1, scatter=False))
    t = time.perf_counter()
    refs = _ring_profiles(halo.volpath_scene, setup, centre, spp_ref, seeds, crop)
    t_ref = time.perf_counter() - t
    ref, prof = refs.mean(axis=0), ours.mean(axis=0)
    err = prof / ref - 1.0
    return {
        "setup": {**dataclasses.asdict(setup), "sigma_t": setup.sigma_t, "sigma_s": setup.sigma_t * setup.albedo},
        "lamp_pixel": [float(c) for c in centre],
        "ring_edges_px": RING_EDGES_PX.tolist(),
        "inner_crop": list(crop),
        "plvo_profile": prof.tolist(),
        "plvo_standard_error": (ours.std(axis=0, ddof=1) / np.sqrt(seeds)).tolist(),
        "reference_profile": ref.tolist(),
        "reference_standard_error": (refs.std(axis=0, ddof=1) / np.sqrt(seeds)).tolist(),
        "relative_error": err.tolist(),
        "max_abs_relative_error": float(np.max(np.abs(err))),
        "within_target": bool(np.max(np.abs(err)) <= TARGET),
        "no_scatter_max": float(off.max()),
        "seconds": {"plvo": t_ours, "reference": t_ref},
    }


def _plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = np.array(res["ring_edges_px"])
    r = 0.5 * (e[1:] + e[:-1])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.errorbar(
        r, res["reference_profile"], yerr=res["reference_standard_error"], fmt="o-", label="volpath (max_depth 2)"
    )
    ax.errorbar(r, res["plvo_profile"], yerr=res["plvo_standard_error"], fmt="s--", label="plvo_path equiangular")
    ax.set_yscale("log")
    ax.set_xlabel("distance from the lamp's image (px)")
    ax.set_ylabel("mean luminance in ring (cd/m2)")
    ax.set_title(f"lamp halo, max |rel. error| {100 * res['max_abs_relative_error']:.1f} %")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp-plvo", type=int, default=1024)
    ap.add_argument("--spp-ref", type=int, default=16384)
    ap.add_argument("--seeds", type=int, default=4, help="independent renders per side (spread per ring)")
    ap.add_argument("--out", type=Path, default=Path("results/fog_halo_check.json"))
    a = ap.parse_args(argv)
    choice = select_variant("auto")
    from plvo_bench.render.halo import HaloSetup

    res = {"variant": choice.name, "target": TARGET, "cases": {}}
    # the default case, and a lamp aimed at the camera (the forward peak of the phase function)
    for name, setup in {
        "side_lamp": HaloSetup(),
        "lamp_facing_camera": HaloSetup(
            lamp_pos=(1.5, 0.5, 12.0), lamp_aim=(0.0, 0.0, 0.0), lamp_cd=200.0, cutoff_deg=30.0, beam_deg=20.0
        ),
    }.items():
        res["cases"][name] = _profiles(setup, a.spp_plvo, a.spp_ref, a.seeds)
        print(name, f"max |rel err| {100 * res['cases'][name]['max_abs_relative_error']:.2f} %", flush=True)
    res["max_abs_relative_error"] = max(c["max_abs_relative_error"] for c in res["cases"].values())
    res["within_target"] = res["max_abs_relative_error"] <= TARGET
    a.out.parent.mkdir(parents=True, exist_ok=True)
    write_result(a.out, res, command=[sys.executable, *sys.argv], finite=False)
    _plot(res["cases"]["side_lamp"], a.out.with_suffix(".png"))
    return 0 if res["within_target"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
