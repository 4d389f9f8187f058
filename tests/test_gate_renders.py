"""Renders identified by their bytes: a record on other renders than its baseline is 'not
comparable: other renders', never regressed or improved; the nightly says so in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from plvo_bench.dataset.identity import render_checksum
from plvo_bench.eval.gate import OTHER_RENDERS, Gate, GateMeta, MetricRule, compare, renders_note
from plvo_bench.eval.record import RECORD_KIND, RECORD_SCHEMA, validate_record

GATE = Gate(Path("g"), GateMeta(n_boot=200), [MetricRule(pattern="ate_rmse_m", threshold=0.10)])
N = 8


def _record(ate: np.ndarray, renders: list[str], isa: str = "AVX-512") -> dict:
    runs = [
        {
            "method": "m",
            "condition": cond,
            "sequence": f"d{d}",
            "key": f"k{d}",
            "renders": renders[d],
            "ok": True,
            "metrics": {"ate_rmse_m": float(ate[d]), "tracked_pct": 100.0},
        }
        for cond in ("clear", "fog")
        for d in range(N)
    ]
    return {
        "kind": RECORD_KIND,
        "schema": RECORD_SCHEMA,
        "suite": "s",
        "machine": {"id": "x", "isa": isa},
        "runs": runs,
    }


def test_other_renders_make_every_mark_of_the_cell_not_comparable():
    base_ate = np.linspace(0.10, 0.20, N)
    same = [f"r{d}" for d in range(N)]
    base = _record(base_ate, same)
    # a 3x worse ATE on the same renders regresses ...
    worse = compare(_record(3 * base_ate, same), base, GATE)
    assert {f["mark"] for f in worse if f["metric"] == "ate_rmse_m"} == {"regressed"}
    # ... and on other renders (one drive's bytes differ) it is never judged
    other = compare(_record(3 * base_ate, same[:-1] + ["other"], isa="AVX2"), base, GATE)
    cell = [f for f in other if f["method"] == "m" and f["metric"] in ("ate_rmse_m", "status")]
    assert cell and all(f["mark"] == "not comparable" for f in cell)
    for f in cell:  # each condition has 1 of 8 drives on other bytes; the pooled cell 2 of 16
        assert f["reason"].startswith(OTHER_RENDERS)
        assert ("2 of 16 drives" if f["condition"] == "all" else "1 of 8 drives") in f["reason"], f
    assert not any(f["mark"] in ("regressed", "improved") for f in other)
    note = renders_note(_record(base_ate, same[:-1] + ["other"], isa="AVX2"), base)
    assert note is not None and "2 of 16 sequences" in note and "baseline ISA AVX-512, this run AVX2" in note
    assert "\n" not in note and renders_note(_record(base_ate, same), base) is None


def test_unknown_checksums_are_compared_as_before():
    base_ate = np.linspace(0.10, 0.20, N)
    old = _record(base_ate, [""] * N)  # a baseline from before checksums were recorded
    flags = compare(_record(3 * base_ate, [f"r{d}" for d in range(N)]), old, GATE)
    assert {f["mark"] for f in flags if f["metric"] == "ate_rmse_m"} == {"regressed"}
    validate_record(old, "old.json")


def test_render_checksum_follows_the_manifest_file_table(tmp_path):
    def seq(files: dict) -> Path:
        d = tmp_path / str(len(list(tmp_path.iterdir())))
        d.mkdir()
        (d / "manifest.json").write_text(json.dumps({"files": files, "condition": "clear"}))
        return d

    a = render_checksum(seq({"left/000000.png": "aa", "right/000000.png": "bb"}))
    b = render_checksum(seq({"right/000000.png": "bb", "left/000000.png": "aa"}))
    c = render_checksum(seq({"left/000000.png": "ab", "right/000000.png": "bb"}))
    assert a == b != c and len(a) >= 32
    empty = tmp_path / "none"
    empty.mkdir()
    assert render_checksum(empty) == ""
