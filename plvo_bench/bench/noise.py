"""``plvo-bench bench noise``: are the adverse conditions hard for the right reasons?

For a few frames of a scenario and each condition this renders the frame at the
benchmark's own settings (integrator, spp, denoiser) and at a converged reference
(``--ref-spp``, twice with independent seeds, never denoised), then reports in
``results/bench_noise.json`` (metrics: :mod:`plvo_bench.eval.image_quality`):

* render-noise sigma (sensor off) vs the camera model's sensor-noise sigma, 8-bit levels;
* PSNR vs the reference; ORB repeatability both ways and the LSD >= 20 px count ratio;
* seconds per stereo pair with ground truth, beside the legacy setting (Mitsuba's
  ``path``/``volpath``, 16 spp, no denoiser) timed in the same run;
* for fog: a Koschmieder fit over all non-sky static pixels of the reference, ``J`` from
  the same render with the fog kept off the camera rays (it still lights the scene);
* ``--sweep``: the fog sweep scenario rendered through the real pipeline; per visibility
  the ORB count, the share of clear keypoints still found, the share of its keypoints
  found in clear, and the LSD count (all but the third must fall with the visibility;
  the third stays high when fog only removes keypoints and adds no noise keypoints).
  ``plvo-bench bench fog-sweep`` runs the sweep alone.

A PNG of crops (raw estimate, denoised, reference, camera output) sits beside the JSON.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..dataset.reader import Sequence
from ..errors import ScenarioError
from ..eval import image_quality as iq
from ..jobs.render import PreparedDrive, prepare, render_scenario, resolve_condition, select_conditions
from ..paths import project_path
from ..provenance import RESULTS, machine_info, write_result
from ..render.camera_model import apply_camera_model, exposed, luminance, meter, sensor, tone_float
from ..render.denoise import denoise
from ..render.renderer import ConditionRenderer, GeometryRenderer, condition_spp
from ..render.settings import resolve_render_settings
from ..scenario import MAX_SPP, ConditionSpec, load_scenario

LEGACY = {"integrator": "mitsuba", "spp": 16, "denoiser": "off"}  # the setting before issue 8
TARGETS = {
    "render_sigma_le_sensor_sigma": True,
    "orb_repeatability_min": 0.80,
    "lsd20_ratio_tolerance": 0.15,
    "koschmieder_beta_tolerance": 0.05,
    "koschmieder_residual_max": 0.10,
    "time_ratio_max": 1.5,
}
REF_SEEDS = (1_000_003, 2_000_003)  # frame indices that seed the two reference renders


def _tone(lin: np.ndarray, cond: ConditionSpec, exp) -> np.ndarray:
    """Radiance -> 8-bit levels (float) with the sensor off."""
    return tone_float(sensor(exposed(luminance(lin), cond, exp), cond, exp, None), cond.gamma)


def _timed_pair(renderer: ConditionRenderer, cond: ConditionSpec, t: float, T: np.ndarray, fi: int):
    t0 = time.perf_counter()
    hdr = renderer.render(t, T, frame_index=fi)
    out = [
        denoise(raw, cond.denoiser, aux.albedo if aux else None, aux.normal if aux else None)
        for raw, aux in ((hdr.left, hdr.aux_left), (hdr.right, hdr.aux_right))
    ]
    return hdr, out, time.perf_counter() - t0


def _renderer(
    prep: PreparedDrive, cond: ConditionSpec, spp: int, integrator: str, cache: Path, fog_camera_rays: bool = True
):
    spec = dataclasses.replace(prep.scenario.render, spp=spp, integrator=integrator)
    return ConditionRenderer(
        prep.world,
        prep.scenario.camera.rig(),
        dataclasses.replace(cond, spp=0),
        spec,
        cache_dir=cache,
        seed=prep.seeds["render"],
        fog_camera_rays=fog_camera_rays,
    )


def koschmieder_check(
    fogged: np.ndarray, surface: np.ndarray, depth: np.ndarray, instance: np.ndarray, world, intr, visibility_m: float
) -> dict:
    """Fit ``I = J t + A (1 - t)`` over the non-sky static pixels (see image_quality)."""
    dist = np.linalg.norm(intr.unproject(intr.pixel_grid(), depth), axis=-1)
    dynamic = [o.instance_id for o in world.objects if o.actor is not None]
    mask = (depth > 0) & ~np.isin(instance, dynamic) & iq.smooth_depth_mask(dist)
    fit = iq.fit_koschmieder(luminance(fogged), luminance(surface), dist, mask)
    want = 3.912 / visibility_m
    return {**fit.to_dict(), "beta_configured": want, "beta_error": abs(fit.beta - want) / want}


def _koschmieder(
    prep: PreparedDrive,
    cond: ConditionSpec,
    ref_lin: np.ndarray,
    gt,
    integrator: str,
    ref_spp: int,
    t: float,
    T: np.ndarray,
    cache: Path,
) -> dict:
    # J: the same fog-lit scene seen through a camera ray that the fog leaves alone
    surface = _renderer(prep, cond, ref_spp, integrator, cache, fog_camera_rays=False)
    j = surface.render(t, T, frame_index=REF_SEEDS[0]).left
    return koschmieder_check(
        ref_lin,
        j,
        gt.left.depth,
        gt.left.instance,
        prep.world,
        prep.scenario.camera.rig().intrinsics,
        cond.visibility_m,
    )


def _condition(prep: PreparedDrive, name: str, frame: int, ref_spp: int, cache: Path, gt_renderer) -> tuple[dict, dict]:
    sc = prep.scenario
    settings = resolve_render_settings(sc.render)
    integrator = settings.integrator
    cond = settings.condition(resolve_condition(sc.conditions[name], prep.drive))
    t, T = float(prep.drive.timestamps[frame]), prep.drive.T_world_left[frame]
    tw, Tw = float(prep.drive.timestamps[frame - 1]), prep.drive.T_world_left[frame - 1]
    gt_renderer.render(tw, Tw)  # warm-up
    t0 = time.perf_counter()
    gt = gt_renderer.render(t, T)
    gt_s = time.perf_counter() - t0

    bench = _renderer(prep, cond, condition_spp(cond, sc.render), integrator, cache)
    _timed_pair(bench, cond, tw, Tw, frame - 1)  # warm-up: JIT compile
    hdr, den, bench_s = _timed_pair(bench, cond, t, T, frame)
    legacy_cond = dataclasses.replace(cond, denoiser=LEGACY["denoiser"])
    legacy = _renderer(prep, legacy_cond, LEGACY["spp"], LEGACY["integrator"], cache)
    _timed_pair(legacy, legacy_cond, tw, Tw, frame - 1)
    legacy_s = _timed_pair(legacy, legacy_cond, t, T, frame)[2]

    ref = _renderer(prep, cond, ref_spp, integrator, cache)
    ref_a = ref.render(t, T, frame_index=REF_SEEDS[0]).left
    ref_b = ref.render(t, T, frame_index=REF_SEEDS[1]).left
    ref_lin = (ref_a + ref_b) / 2
    exp = meter(luminance(ref_lin), cond)
    xa, xb, xd, xr = (_tone(v, cond, exp) for v in (ref_a, ref_b, den[0], hdr.left))
    clean = apply_camera_model(ref_lin, cond, None, exp).gray_u8.astype(np.float64)
    noisy = apply_camera_model(ref_lin, cond, np.random.default_rng(frame), exp).gray_u8
    noisy_bench = apply_camera_model(den[0], cond, np.random.default_rng(frame + 1), exp).gray_u8
    ref_u8 = iq.to_u8((xa + xb) / 2)
    out = {
        "integrator": integrator,
        "spp": condition_spp(cond, sc.render),
        "denoiser": cond.denoiser,
        "exposure_s": exp.time_s,
        "gain": exp.gain,
        "render_sigma": iq.render_noise_sigma(xd, xa, xb),
        "render_sigma_raw": iq.render_noise_sigma(xr, xa, xb),
        "reference_sigma": iq.reference_sigma(xa, xb),
        "sensor_sigma": float(np.std(noisy.astype(np.float64) - clean)),
        "psnr_db": iq.psnr(xd, xa, xb),
        "psnr_raw_db": iq.psnr(xr, xa, xb),
        "features": iq.feature_stability(iq.to_u8(xd), ref_u8).to_dict(),
        "features_raw": iq.feature_stability(iq.to_u8(xr), ref_u8).to_dict(),
        # the camera's output vs the reference through the same camera: what a VO sees
        "features_with_sensor": iq.feature_stability(noisy_bench, noisy).to_dict(),
        "s_per_stereo_pair": bench_s + gt_s,
        "legacy_s_per_stereo_pair": legacy_s + gt_s,
        "gt_s_per_stereo_pair": gt_s,
    }
    if cond.kind == "fog":
        out["koschmieder"] = _koschmieder(prep, cond, ref_lin, gt, integrator, ref_spp, t, T, cache)
    crops = {"raw": iq.to_u8(xr), "denoised": iq.to_u8(xd), "reference": ref_u8, "camera": noisy_bench}
    return out, crops


def _verdict(c: dict) -> dict:
    f = c["features"]
    v = {
        "render_sigma_le_sensor_sigma": c["render_sigma"] <= c["sensor_sigma"],
        "orb_repeatability": min(f["orb_repeatability"], f["orb_repeatability_of_ref"])
        >= TARGETS["orb_repeatability_min"],
        "lsd20_ratio": abs(f["lsd20_ratio"] - 1.0) <= TARGETS["lsd20_ratio_tolerance"],
        "time_ratio": c["s_per_stereo_pair"] <= TARGETS["time_ratio_max"] * c["legacy_s_per_stereo_pair"],
    }
    if "koschmieder" in c:
        k = c["koschmieder"]
        v["koschmieder"] = (
            k["beta_error"] <= TARGETS["koschmieder_beta_tolerance"]
            and k["relative_residual"] <= TARGETS["koschmieder_residual_max"]
        )
    return v


def fog_sweep(scenario: str | Path, cache: Path, progress: bool = True) -> dict:
    """Render the sweep through the real pipeline; ORB/LSD statistics per visibility."""
    sc = load_scenario(scenario)
    work = Path(tempfile.mkdtemp(prefix="plvo-bench-sweep-"))
    try:
        render_scenario(scenario, work, progress=progress, cache_dir=cache)
        seqs = {n: Sequence.open(work / sc.name / n) for n in sc.conditions}
        clear = next((n for n, c in sc.conditions.items() if c.kind == "clear"), None)
        rows = {}
        for name, seq in seqs.items():
            orb, rep, kept, lsd = [], [], [], []
            for i in range(len(seq)):
                img = seq.image("left", i)
                k = iq.orb_keypoints(img)
                orb.append(len(k))
                lsd.append(iq.lsd_long_count(img))
                if clear is not None:
                    kc = iq.orb_keypoints(seqs[clear].image("left", i))
                    rep.append(iq.repeatability(k, kc))
                    kept.append(iq.repeatability(kc, k))
            rows[name] = {
                "visibility_m": sc.conditions[name].visibility_m if sc.conditions[name].kind == "fog" else None,
                "orb_per_frame": float(np.mean(orb)),
                "lsd20_per_frame": float(np.mean(lsd)),
                # share of this condition's keypoints found in clear (noise keypoints lower it)
                "orb_repeatability_vs_clear": float(np.nanmean(rep)) if rep else None,
                # share of the clear keypoints still found here (what fog takes away)
                "clear_orb_repeated": float(np.nanmean(kept)) if kept else None,
            }
    finally:
        shutil.rmtree(work, ignore_errors=True)
    fogs = sorted((r for r in rows.values() if r["visibility_m"]), key=lambda r: -r["visibility_m"])
    chain = ([rows[clear]] if clear else []) + fogs

    def falls(key: str) -> bool:
        vals = [r[key] for r in chain if r[key] is not None]
        return all(a > b for a, b in zip(vals, vals[1:]))

    return {
        "scenario": project_path(scenario),
        "conditions": rows,
        "monotone": {
            k: falls(k)
            for k in ("orb_per_frame", "lsd20_per_frame", "clear_orb_repeated", "orb_repeatability_vs_clear")
        },
    }


def bench_fog_sweep(
    scenario: str | Path = "scenarios/fog_sweep.toml", out_json: str | Path | None = None, progress: bool = True
) -> dict:
    """The fog sweep alone (``plvo-bench bench fog-sweep``), into results/bench_fog_sweep.json."""
    cache = Path(tempfile.mkdtemp(prefix="plvo-bench-sweep-cache-"))
    try:
        res = fog_sweep(scenario, cache, progress)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    result = {"benchmark": "fog_sweep", **res, "machine": machine_info(), "date": time.strftime("%Y-%m-%dT%H:%M:%S")}
    write_result(Path(out_json) if out_json else RESULTS / "bench_fog_sweep.json", result)
    return result


def print_sweep(sweep: dict) -> None:
    for name, row in sweep["conditions"].items():
        print(
            f"  sweep {name:>9}: ORB {row['orb_per_frame']:.0f}, clear keypoints repeated "
            f"{row['clear_orb_repeated']}, keypoints repeated in clear {row['orb_repeatability_vs_clear']}, "
            f"LSD20 {row['lsd20_per_frame']:.1f}"
        )
    print(f"  sweep falls with visibility: {sweep['monotone']}")


def _write_png(path: Path, crops: dict[str, dict[str, np.ndarray]]) -> None:
    tiles = []
    for name, c in crops.items():
        row = []
        for label, img in c.items():
            h, w = img.shape
            y0, x0 = h // 4, w // 4
            tile = cv2.cvtColor(img[y0 : y0 + h // 2, x0 : x0 + w // 2], cv2.COLOR_GRAY2BGR)
            cv2.putText(tile, f"{name}: {label}", (5, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 255, 255), 1)
            row.append(tile)
        tiles.append(np.concatenate(row, axis=1))
    width = max(t.shape[1] for t in tiles)
    tiles = [np.pad(t, ((0, 0), (0, width - t.shape[1]), (0, 0))) for t in tiles]
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", np.concatenate(tiles, axis=0))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.tobytes())
    tmp.replace(path)


def bench_noise(
    scenario: str | Path = "scenarios/default.toml",
    *,
    frame: int = 16,
    ref_spp: int = 256,
    conditions: list[str] | None = None,
    sweep: str | Path | None = "scenarios/fog_sweep.toml",
    out_json: str | Path | None = None,
    progress: bool = True,
) -> dict:
    sc = load_scenario(scenario)
    prep = prepare(sc)
    if not 1 <= frame < len(prep.drive):
        raise ScenarioError(
            scenario,
            "--frames",
            f"a frame index in [1, {len(prep.drive) - 1}] (the frame before it warms the renderer up)",
            frame,
        )
    if not 1 <= ref_spp <= MAX_SPP:
        raise ScenarioError(scenario, "--ref-spp", f"an integer in [1, {MAX_SPP}]", ref_spp)
    names = select_conditions(sc, conditions)
    cache = Path(tempfile.mkdtemp(prefix="plvo-bench-noise-"))
    t_start = time.perf_counter()
    try:
        gt_renderer = GeometryRenderer(
            prep.world, sc.camera.rig(), with_position=False, variant=sc.render.variant, portable=sc.render.portable
        )
        per, crops = {}, {}
        for name in tqdm(names, desc="bench noise", unit="condition", disable=not progress):
            per[name], crops[name] = _condition(prep, name, frame, ref_spp, cache, gt_renderer)
            per[name]["targets_met"] = _verdict(per[name])
        sweep_res = fog_sweep(sweep, cache, progress) if sweep else None
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    out_json = Path(out_json) if out_json else RESULTS / "bench_noise.json"
    png = out_json.with_suffix(".png")
    _write_png(png, crops)
    result = {
        "benchmark": "noise",
        "scenario": project_path(scenario),
        "frame": frame,
        "camera": "left",
        "reference_spp": ref_spp,
        "legacy_setting": LEGACY,
        "targets": TARGETS,
        "resolution": [sc.camera.width, sc.camera.height],
        "conditions": per,
        "fog_sweep": sweep_res,
        "crops_png": png.name,  # beside the JSON
        "total_wall_s": round(time.perf_counter() - t_start, 1),
        "machine": machine_info(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    write_result(out_json, result)
    return result


def print_summary(r: dict) -> None:
    for name, c in r["conditions"].items():
        f = c["features"]
        print(
            f"{name:>8}: render sigma {c['render_sigma']:.2f} (raw {c['render_sigma_raw']:.2f}) vs sensor "
            f"{c['sensor_sigma']:.2f} | PSNR {c['psnr_db']:.1f} dB | ORB rep {f['orb_repeatability']:.2f}/"
            f"{f['orb_repeatability_of_ref']:.2f} | LSD ratio {f['lsd20_ratio']:.2f} | "
            f"{c['s_per_stereo_pair']:.2f} s/pair (legacy {c['legacy_s_per_stereo_pair']:.2f})"
            + (
                f" | Koschmieder beta {c['koschmieder']['beta']:.4f} vs {c['koschmieder']['beta_configured']:.4f},"
                f" residual {c['koschmieder']['relative_residual']:.3f}"
                if "koschmieder" in c
                else ""
            )
        )
        failed = [k for k, ok in c["targets_met"].items() if not ok]
        print(f"{'':>10}targets missed: {', '.join(failed) or 'none'}")
    if r.get("fog_sweep"):
        print_sweep(r["fog_sweep"])
