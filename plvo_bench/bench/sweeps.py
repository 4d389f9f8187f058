"""``plvo-bench bench sweep KNOB``: one physical knob swept, features and VO along it.

A sweep scenario is an ordinary scenario whose conditions differ in one knob; its *first*
condition is the reference (clear for fog, dry for wetness, the shortest exposure, the
brightest night). For each of ``drives`` drives (the scenario's seed, seed + 1, ...: other
towns and drives) every condition is rendered through the real pipeline, then

* per frame: ORB keypoints at a **fixed FAST threshold** (no top-k cap, so the count can
  fall), the share of the reference's keypoints found again within 2 px (GT-repeatable:
  the same drive, so the same pixel is the same 3D point), and LSD segments >= 20 px;
* the monotonicity check: conditions ordered from the reference to the hardest; every step's
  paired per-frame difference gets a bootstrap CI. A metric *falls beyond its CI* when no step
  rises beyond its CI and the reference-to-hardest difference is positive beyond its CI;
  ``strict`` says whether every single step falls beyond its CI;
* the robustness curve (``vo=True``): each method's ATE, segment drift (``seg_trans_pct``)
  and tracked share per condition, mean and bootstrap CI over the drives, against the knob
  in physical units (results/robustness_<knob>.png, :mod:`plvo_bench.viz.robustness`).

Knobs: ``fog`` (visibility in m, day), ``fog-night`` (visibility at night), ``exposure``
(a fixed exposure in ms with motion blur on; an ND filter and the aperture keep the light on
the sensor equal to the reference's, so only the blur changes), ``lux`` (street lamps and
low beams scaled together; x is the RoadMeter's median lux from the manifest), ``wetness``
(``road_wetness``).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from ..dataset.cache import _toml_table
from ..dataset.reader import Sequence
from ..eval import image_quality as iq
from ..eval.record import drift_metrics
from ..eval.stats import bootstrap_ci, paired_bootstrap
from ..jobs.render import render_scenario
from ..paths import project_path
from ..provenance import RESULTS, machine_info, write_result
from ..runs.runner import read_json, run_method
from ..scenario import ConditionSpec, load_scenario

FAST_THRESHOLD = 20  # ORB's own default FAST threshold (and the VO's point_feature.fast_threshold)
ORB_UNCAPPED = 1_000_000  # so many that only the threshold limits the count
BOOT = 2000
SEED = 22  # bootstrap resampling seed (recorded in the result)
METRICS = ("orb_per_frame", "ref_orb_repeated", "ref_orb_above_chance", "lsd20_per_frame")
# The target: fewer repeatable keypoints, corrected for chance. A fixed-threshold
# detector in a noisy night image fires ~1,800 times in 320x240, so a reference keypoint finds
# *some* keypoint within 2 px 25 % of the time by chance alone; the raw share then rises with
# noise corners. Chance-corrected like Cohen's kappa: (share - chance) / (1 - chance).
TARGET_METRIC = "ref_orb_above_chance"
# the classical methods of the robustness curves: (method, mode)
METHODS = (("orb+lsd-lbd", "points"), ("orb+lsd-lbd", "both"), ("lsd-lbd-only", "lines"))
MIN_TRANSMITTANCE = 0.02  # the ND filter's darkest step; beyond it the aperture closes
# The reference rendered a second time under another name: its sensor noise (seeded by the
# condition name) is drawn anew, so its repeatability against the reference is the floor a
# condition reaches without any change of the knob; the monotonicity chain starts from it.
RENOISED = "{}-renoised"


@dataclass(frozen=True)
class Knob:
    name: str
    label: str  # axis label, physical unit
    scenario: str
    harder: str  # "up": larger x is harder; "down": smaller x is harder
    log_x: bool
    ref_on_axis: bool  # False: the reference has no x (clear has no visibility); drawn as a band
    value: Callable[[ConditionSpec, dict], float]  # x from the condition and its manifest


def _exposure_ms(c: ConditionSpec, man: dict) -> float:
    return float(np.median([e["exposure_s"] for e in man["exposures"]])) * 1e3


KNOBS: dict[str, Knob] = {
    k.name: k
    for k in (
        Knob("fog", "visibility (m)", "scenarios/fog_sweep.toml", "down", True, False, lambda c, m: c.visibility_m),
        Knob(
            "fog-night", "visibility at night (m)", "scenarios/sweep_fog_night.toml", "down", True, False,
            lambda c, m: c.visibility_m,
        ),
        Knob("exposure", "exposure time (ms), motion blur on", "scenarios/sweep_exposure.toml", "up", True, True,
             _exposure_ms),
        Knob(
            "lux", "road illuminance, lane centre 10 m ahead (lux)", "scenarios/sweep_lux.toml", "down", True, True,
            lambda c, m: float(m["road_illuminance"]["median_lux"]),
        ),
        Knob("wetness", "road wetness (0 dry .. 1 soaked)", "scenarios/sweep_wetness.toml", "up", False, True,
             lambda c, m: c.road_wetness),
    )
}  # fmt: skip


# ----------------------------------------------------------------------------- features


def orb_fixed_threshold(img_u8: np.ndarray, fast_threshold: int = FAST_THRESHOLD) -> np.ndarray:
    """ORB keypoints (N, 2) at a fixed FAST threshold and no count cap: fewer corners, fewer points."""
    orb = cv2.ORB_create(nfeatures=ORB_UNCAPPED, fastThreshold=int(fast_threshold))  # type: ignore[attr-defined]
    return np.array([k.pt for k in orb.detect(img_u8, None)], np.float64).reshape(-1, 2)


def chance_hit(n_keypoints: int, shape: tuple[int, ...], px: float = iq.REPEAT_PX) -> float:
    """Chance that a fixed point has one of ``n_keypoints`` uniform random keypoints within ``px``
    (Poisson: 1 - exp(-density x pi px^2))."""
    return 1.0 - math.exp(-n_keypoints * math.pi * px * px / (shape[0] * shape[1]))


def above_chance(share: float, chance: float) -> float:
    """A repeated share with the chance hits taken out: 0 for random keypoints, 1 for all repeated."""
    return (share - chance) / (1.0 - chance) if chance < 1.0 else float("nan")


def frame_features(seqs: dict[str, Sequence], ref: str) -> dict[str, dict[str, list[float]]]:
    """Per condition, per frame: fixed-threshold ORB count, reference keypoints repeated, LSD >= 20 px."""
    out: dict[str, dict[str, list[float]]] = {n: {m: [] for m in METRICS} for n in seqs}
    for i in range(len(seqs[ref])):
        k_ref = orb_fixed_threshold(seqs[ref].image("left", i))
        for name, seq in seqs.items():
            img = seq.image("left", i)
            k = orb_fixed_threshold(img)
            out[name]["orb_per_frame"].append(float(len(k)))
            share = iq.repeatability(k_ref, k)
            out[name]["ref_orb_repeated"].append(share)
            out[name]["ref_orb_above_chance"].append(above_chance(share, chance_hit(len(k), img.shape)))
            out[name]["lsd20_per_frame"].append(float(iq.lsd_long_count(img)))
    return out


# ----------------------------------------------------------------------------- monotonicity


def monotone_check(chain: list[np.ndarray], seed: int = SEED, n_boot: int = BOOT) -> dict:
    """``chain``: per-frame values of one metric, reference first, each harder than the last.

    Each step's paired difference (easier - harder) gets a bootstrap CI over frames. The metric
    falls the right way beyond its CI when no step *rises* beyond its CI and the reference
    minus the hardest is positive beyond its CI (flat stretches allowed: e.g. while auto-
    exposure compensates); ``strict``: every step falls beyond its CI."""
    steps = [paired_bootstrap(a, b, n_boot=n_boot, seed=seed) for a, b in zip(chain, chain[1:])]
    end = paired_bootstrap(chain[0], chain[-1], n_boot=n_boot, seed=seed)
    rises = any(s.hi < 0 for s in steps)
    return {
        "monotone": bool(not rises and end.lo > 0),
        "strict": bool(all(s.lo > 0 for s in steps)),
        "steps": [s.to_dict() for s in steps],
        "reference_minus_hardest": end.to_dict(),
    }


# ----------------------------------------------------------------------------- scenarios


def _tables(path: str | Path) -> dict:
    with open(path, "rb") as f:
        return tomllib.load(f)


def _write_toml(data: dict, path: Path) -> Path:
    parts = []
    for section, table in data.items():
        if section == "conditions":
            parts += [_toml_table(f"conditions.{n}", t) for n, t in table.items()]
        else:
            parts.append(_toml_table(section, table))
    path.write_text("\n".join(parts))
    return path


def _nd_and_aperture(cond: dict, attenuation: float) -> dict:
    """Lens transmittance first (an ND filter), then the f-number, to dim by ``attenuation``."""
    base = ConditionSpec()
    t0, n0 = float(cond.get("lens_transmittance", base.lens_transmittance)), float(cond.get("f_number", base.f_number))
    t = max(MIN_TRANSMITTANCE, t0 * attenuation)
    return {**cond, "lens_transmittance": t, "f_number": n0 / math.sqrt(t0 * attenuation / t)}


def exposure_conditions(data: dict, ref_exposure_s: float) -> dict:
    """Every fixed-exposure condition dimmed so that exposure x transmittance / N^2 is the reference's."""
    conds = {}
    for name, c in data["conditions"].items():
        if c.get("exposure", "auto") == "auto":
            conds[name] = c
        else:
            conds[name] = _nd_and_aperture(c, ref_exposure_s / float(c["exposure"]))
    return {**data, "conditions": conds}


def _render(data: dict, work: Path, cache: Path, frames: int | None, progress: bool) -> dict[str, Path]:
    path = _write_toml(data, work / "sweep.toml")
    render_scenario(path, work, frames=frames, progress=progress, cache_dir=cache)
    sc = load_scenario(path)
    return {n: work / sc.name / n for n in sc.conditions}


def render_drive(
    knob: Knob, scenario: str | Path, seed_offset: int, work: Path, cache: Path, frames: int | None, progress: bool
) -> dict[str, Path]:
    """One drive of the sweep rendered; the condition folders by name (reference first, then
    its re-noised copy)."""
    data = _tables(scenario)
    data["scenario"] = {**data["scenario"], "seed": int(data["scenario"]["seed"]) + seed_offset}
    ref, *rest = data["conditions"]
    conds = data["conditions"]
    twin = {"kind": conds[ref].get("kind", ref), **conds[ref]}  # a table without a kind takes its name's
    data["conditions"] = {ref: conds[ref], RENOISED.format(ref): twin, **{n: conds[n] for n in rest}}
    if knob.name == "exposure":
        first = {**data, "conditions": {ref: data["conditions"][ref]}}
        man = read_json(_render(first, work, cache, frames, progress)[ref] / "manifest.json")
        data = exposure_conditions(data, float(np.median([e["exposure_s"] for e in man["exposures"]])))
    return _render(data, work, cache, frames, progress)


# ----------------------------------------------------------------------------- VO


def vo_metrics(seq_dir: Path, work: Path, methods: tuple[tuple[str, str], ...] = METHODS) -> dict[str, dict]:
    """ATE, segment drift and tracked share of each method on one sequence."""
    out = {}
    for method, mode in methods:
        run_dir = work / "runs" / seq_dir.name / f"{method}__{mode}"
        run_method(method, seq_dir, mode=mode, mask="gt", out=run_dir, progress=False, force=True)
        m = read_json(run_dir / "metrics.json")
        t = m["trajectory"]
        out[f"{method}/{mode}"] = {
            "ate_rmse_m": float(t["ate"]["rmse"]),
            "seg_trans_pct": drift_metrics(t).get("seg_trans_pct", float("nan")),
            "tracked_pct": float(m["tracking"]["frames_tracked_pct"]),
        }
    return out


# ----------------------------------------------------------------------------- the sweep


def _ordered(knob: Knob, xs: dict[str, float], ref: str) -> list[str]:
    rest = sorted((n for n in xs if n != ref), key=lambda n: xs[n], reverse=knob.harder == "down")
    return [ref, *rest]


def _ci(values) -> dict:
    return bootstrap_ci(values, n_boot=BOOT, seed=SEED).to_dict()


def sweep(
    knob_name: str,
    scenario: str | Path | None = None,
    *,
    drives: int = 1,
    frames: int | None = None,
    vo: bool = True,
    progress: bool = True,
) -> dict:
    """Render ``drives`` drives of the knob's sweep; features, monotonicity and VO per condition."""
    knob = KNOBS[knob_name]
    scenario = scenario or knob.scenario
    ref = next(iter(_tables(scenario)["conditions"]))
    per_frame: dict[str, dict[str, list[float]]] = {}
    xs: dict[str, list[float]] = {}
    vo_rows: dict[str, list[dict]] = {}
    camera: dict[str, list[dict]] = {}
    cache = Path(tempfile.mkdtemp(prefix="plvo-bench-sweep-cache-"))
    try:
        for d in range(drives):
            work = Path(tempfile.mkdtemp(prefix=f"plvo-bench-sweep-{knob.name}-"))
            try:
                dirs = render_drive(knob, scenario, d, work, cache, frames, progress)
                seqs = {n: Sequence.open(p) for n, p in dirs.items()}
                sc = load_scenario(work / "sweep.toml")
                for name, feats in frame_features(seqs, ref).items():
                    row = per_frame.setdefault(name, {m: [] for m in METRICS})
                    for m in METRICS:
                        row[m] += feats[m]
                    if name == RENOISED.format(ref):
                        continue  # features only: the floor of the repeatability
                    man = read_json(dirs[name] / "manifest.json")
                    xs.setdefault(name, []).append(knob.value(sc.conditions[name], man))
                    camera.setdefault(name, []).append(camera_record(man))
                    if vo:
                        vo_rows.setdefault(name, []).append(vo_metrics(dirs[name], work))
            finally:
                shutil.rmtree(work, ignore_errors=True)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    res = summarize(knob, scenario, ref, per_frame, xs, vo_rows, drives)
    for name, rows in camera.items():
        res["conditions"][name]["camera_per_drive"] = rows
    return res


def camera_record(man: dict) -> dict:
    """What the camera did in one drive (from its manifest): exposure, gain, blur, road lux."""
    exp = man["exposures"]
    return {
        "exposure_ms_median": float(np.median([e["exposure_s"] for e in exp])) * 1e3,
        "gain_median": float(np.median([e["gain"] for e in exp])),
        "motion_blur_frames": int(sum(bool(e["motion_blur"]) for e in exp)),
        "predicted_blur_px_median": float(np.median([e["predicted_blur_px"] for e in exp])),
        "road_median_lux": float(man["road_illuminance"]["median_lux"]),
    }


def summarize(knob: Knob, scenario, ref: str, per_frame: dict, xs: dict, vo_rows: dict, drives: int) -> dict:
    x = {n: float(np.mean(v)) for n, v in xs.items()}
    order = _ordered(knob, x, ref)
    conditions = {}
    for n in order:
        conditions[n] = {
            # a reference off the axis (clear in a fog sweep) has no x: its visibility_m is unused
            "x": x[n] if knob.ref_on_axis or n != ref else None,
            "x_per_drive": xs[n],
            **{m: _ci(per_frame[n][m]) for m in METRICS},
            "per_frame": per_frame[n],
        }
        if vo_rows:
            conditions[n]["vo"] = {
                meth: {k: _ci([r[meth][k] for r in vo_rows[n]]) | {"per_drive": [r[meth][k] for r in vo_rows[n]]}
                       for k in ("ate_rmse_m", "seg_trans_pct", "tracked_pct")}
                for meth in vo_rows[n][0]
            }  # fmt: skip
    floor = RENOISED.format(ref)
    # chain from the re-noised reference: every step then differs in the knob only (the
    # reference's own repeatability is 1 by construction, a drop no sensor could avoid)
    chain = [floor, *order[1:]]
    checks = {m: monotone_check([np.asarray(per_frame[n][m]) for n in chain]) for m in METRICS}
    return {
        "knob": knob.name,
        "x_label": knob.label,
        "harder": knob.harder,
        "log_x": knob.log_x,
        "reference_on_axis": knob.ref_on_axis,
        "scenario": project_path(scenario),
        "reference": ref,
        "order": order,
        "drives": drives,
        "detector": {"orb_fast_threshold": FAST_THRESHOLD, "orb_cap": None, "repeat_px": iq.REPEAT_PX,
                     "lsd_min_len_px": iq.LSD_MIN_LEN_PX},
        "bootstrap": {"n_boot": BOOT, "seed": SEED, "level": 0.95, "over": "frames (features), drives (VO)"},
        "conditions": conditions,
        "noise_floor": {
            "condition": floor,
            **{m: _ci(per_frame[floor][m]) for m in METRICS},
            "per_frame": per_frame[floor],
        },
        "monotone_chain": chain,
        "monotone": checks,
        "target": {"metric": TARGET_METRIC, "met": checks[TARGET_METRIC]["monotone"]},
    }  # fmt: skip


def bench_sweep(
    knob: str,
    scenario: str | Path | None = None,
    *,
    drives: int = 1,
    frames: int | None = None,
    vo: bool = True,
    out_json: str | Path | None = None,
    png: str | Path | None = None,
    progress: bool = True,
) -> dict:
    """The sweep into results/bench_sweep_<knob>.json and its robustness curve PNG."""
    t0 = time.perf_counter()
    res = sweep(knob, scenario, drives=drives, frames=frames, vo=vo, progress=progress)
    result = {
        "benchmark": f"sweep_{knob}",
        **res,
        "wall_s": round(time.perf_counter() - t0, 1),
        "machine": machine_info(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    write_result(Path(out_json) if out_json else RESULTS / f"bench_sweep_{knob}.json", result)
    if vo:
        from ..viz.robustness import robustness_curve

        robustness_curve(result, Path(png) if png else RESULTS / f"robustness_{knob}.png")
    return result


def print_sweep(r: dict) -> None:
    for n in r["order"]:
        c = r["conditions"][n]
        x = "-" if c["x"] is None else format(c["x"], ".4g")
        print(
            f"{n:>12}: x {x}  ORB {c['orb_per_frame']['mean']:.0f}  ref kept "
            f"{c['ref_orb_repeated']['mean']:.3f} (above chance {c['ref_orb_above_chance']['mean']:.3f})  "
            f"LSD20 {c['lsd20_per_frame']['mean']:.0f}"
        )
    f = r["noise_floor"]
    print(
        f"{f['condition']:>12}: ref kept {f['ref_orb_repeated']['mean']:.3f} "
        f"(above chance {f['ref_orb_above_chance']['mean']:.3f}; sensor-noise floor, chain start)"
    )
    for m, v in r["monotone"].items():
        e = v["reference_minus_hardest"]
        print(
            f"{m}: monotone {v['monotone']} (strict {v['strict']}), "
            f"ref - hardest {e['mean']:.3g} [{e['lo']:.3g}, {e['hi']:.3g}]"
        )
