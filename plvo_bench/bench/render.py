"""Benchmarks that write JSON into results/ (speed targets are checked here, not in tests).

``plvo-bench bench render``: stereo pairs/s with ground truth per condition and the
pipeline overhead ratio = pipeline wall time / (sum of raw ``mi.render`` times for the
same frames, colour + ground-truth passes, + the OIDN denoising of the colour frames).
Target <= 1.2.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from ..jobs.render import render_scenario
from ..paths import project_path
from ..provenance import RESULTS, machine_info, write_result
from ..render.variant import select_variant
from ..scenario import load_scenario


def bench_render(
    scenario: str | Path = "scenarios/default.toml",
    *,
    frames: int = 6,
    conditions: list[str] | None = None,
    quality: str = "full",
    out_json: str | Path | None = None,
    keep: str | Path | None = None,
) -> dict:
    """Render the first ``frames`` frames of each condition into a fresh folder and time it.

    The first frame of each condition includes scene JIT warm-up; it is reported
    separately and excluded from the steady-state numbers.
    """
    sc = load_scenario(scenario)
    work = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="plvo-bench-render-"))
    try:
        t0 = time.perf_counter()
        stats = render_scenario(
            scenario,
            work,
            conditions=conditions,
            frames=frames,
            quality=quality,
            progress=True,
            cache_dir=work / ".cache",
        )
        total = time.perf_counter() - t0
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)
    per_cond = {}
    for name, st in stats.items():
        steady = st.frame_seconds[1:] or st.frame_seconds
        per_cond[name] = {
            "frames": st.frames_rendered,
            "first_frame_s": round(st.frame_seconds[0], 4) if st.frame_seconds else None,
            "steady_frame_s": round(sum(steady) / len(steady), 4) if steady else None,
            "stereo_pairs_per_s": round(len(steady) / sum(steady), 4) if steady else None,
            "scene_load_s": round(st.load_seconds, 3),
            "raw_render_s": round(st.render_seconds, 3),
            "raw_gt_render_s": round(st.gt_render_seconds, 3),
            "denoise_s": round(st.denoise_seconds, 3),
            "pipeline_wall_s": round(st.wall_seconds, 3),
            "overhead_ratio": round(st.overhead_ratio, 4) if st.overhead_ratio else None,
        }
    result = {
        "benchmark": "render",
        "scenario": project_path(scenario),
        "resolution": [sc.camera.width, sc.camera.height],
        "spp": sc.render.preview_spp if quality == "preview" else sc.render.spp,
        "quality": quality,
        "frames_per_condition": frames,
        "variant": select_variant(sc.render.variant).to_dict(),
        "conditions": per_cond,
        "overhead_target": 1.2,
        "overhead_ok": all((c["overhead_ratio"] or 99) <= 1.2 for c in per_cond.values()),
        "total_wall_s": round(total, 2),
        "machine": machine_info(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    out_json = Path(out_json) if out_json else RESULTS / "bench_render.json"
    write_result(out_json, result)
    return result
