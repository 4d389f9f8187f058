"""``gate null`` and ``gate power``: how far harmless changes move each metric, and what the
gate can see, from the records of null reruns (nightly records of one suite whose runs differ
only by perturbations that do not change what a method is)."""

from __future__ import annotations

from pathlib import Path

from ..eval.gate import load_gate
from ..eval.power import DEFAULT_TRIALS, PowerError, gate_power, null_summary
from ..eval.record import read_record
from ..provenance import RESULTS, write_result


def _records(paths: list[str | Path]) -> list[dict]:
    if len(paths) < 2:
        raise PowerError(f"gate: expected at least 2 null-rerun records, got {len(paths)}")
    return [read_record(p) for p in paths]


def gate_null(records: list[str | Path], out_json: str | Path | None = None, *, across_renders: bool = False) -> dict:
    """The per (method, condition, metric) spread of the null reruns -> ``out_json``.
    ``across_renders``: render nulls (the same drives rendered with other noise seeds), paired
    by drive name although their dataset keys differ."""
    spread = null_summary(_records(records), same_renders=not across_renders)
    result = {"records": [Path(p).name for p in records], "across_renders": across_renders, "spread": spread}
    write_result(Path(out_json) if out_json else RESULTS / "gate_null.json", result)
    return result


def gate_power_analysis(
    records: list[str | Path],
    gate_path: str | Path,
    out_json: str | Path | None = None,
    *,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    across_renders: bool = False,
) -> dict:
    """False-alarm rate, power curve and MDE of every gated relative metric -> JSON + PNG."""
    from ..viz.power import power_figure  # matplotlib: only when a figure is drawn

    recs = _records(records)
    rows = gate_power(recs, load_gate(gate_path), trials=trials, seed=seed, same_renders=not across_renders)
    if not rows:
        raise PowerError("gate power: no gated relative metric has null reruns in these records")
    out = Path(out_json) if out_json else RESULTS / "gate_power.json"
    png = power_figure(rows, out.with_suffix(".png"))
    headline = {}
    for cond in sorted({r["condition"] for r in rows}):
        per = [r for r in rows if r["condition"] == cond]
        best = min(per, key=lambda r: (r["mde_simulated"] is None, r["mde_simulated"] or 0.0))
        headline[cond] = {
            "method": best["method"],
            "metric": best["metric"],
            "mde_simulated": best["mde_simulated"],
            # the suite design: drives per cell that would bring this metric's MDE to each target
            "drives_for_mde": best.get("drives_for_mde", {}),
        }
    result = {
        "records": [Path(p).name for p in records],
        "gate": Path(gate_path).name,
        "trials": trials,
        "seed": seed,
        "across_renders": across_renders,
        "headline": headline,
        "rows": rows,
        "figure": png.name,
    }
    write_result(out, result)
    return result
