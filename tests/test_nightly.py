"""Nightly regression gate: marks from constructed records (no rendering), JUnit, config,
benchmark ratios, and one end-to-end run through the CLI on the tiny suite."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from plvo_bench.errors import PlvoError, ScenarioError
from plvo_bench.eval.bench_gate import compare_benchmarks, ingest_benchmarks
from plvo_bench.eval.gate import compare, gate_failed, load_gate
from plvo_bench.eval.history import metric_series, open_history
from plvo_bench.eval.junit import junit_xml
from plvo_bench.eval.record import add_speed_ratios, merge_repeats
from plvo_bench.settings import parse_set

ROOT = Path(__file__).resolve().parents[1]
GATE = load_gate(ROOT / "suites" / "gate.toml")
# 10 drives: the sign-flip test's smallest two-sided p is 2^(1-n) = 0.002, small enough for Holm
# over the few marks of these records (6 drives could never reject: 0.031 > 0.05 / 4)
N = 10
DRIVES = [f"d{i}" for i in range(N)]
BASE_ATE = np.array([1.0, 1.2, 0.8, 1.5, 0.9, 1.1, 1.3, 0.7, 1.0, 1.25])
BASE_TRACKED = np.array([90.0, 85.0, 95.0, 80.0, 88.0, 92.0, 86.0, 91.0, 89.0, 84.0])


def _record(ate=BASE_ATE, tracked=BASE_TRACKED, failed=(), keys=None, method="m/both") -> dict:
    runs = [
        {
            "method": method,
            "condition": "clear",
            "sequence": d,
            "key": (keys or {}).get(d, f"k{d}"),
            "ok": d not in failed,
            "metrics": {} if d in failed else {"ate_rmse_m": float(a), "tracked_pct": float(t), "fps": 10.0},
        }
        for d, a, t in zip(DRIVES, ate, tracked)
    ]
    return {"suite": "s", "created": "2025-01-01T00:00:00Z", "machine": {"id": "m"}, "runs": runs}


def _marks(flags, metric, cond="clear") -> list[str]:
    return [f["mark"] for f in flags if f["metric"] == metric and f["condition"] == cond]


def test_seeded_regression_flagged():
    flags = compare(_record(ate=BASE_ATE * 1.5), _record(), GATE)
    assert _marks(flags, "ate_rmse_m") == ["regressed"] and _marks(flags, "ate_rmse_m", "all") == ["regressed"]
    f = next(f for f in flags if f["metric"] == "ate_rmse_m" and f["condition"] == "clear")
    assert f["delta"] == pytest.approx(BASE_ATE.mean() * 0.5) and 0 < f["ci_low"] <= f["ci_high"]
    assert gate_failed(flags)


def test_unchanged_reruns_not_flagged():
    rng = np.random.default_rng(7)
    for _ in range(3):  # run-to-run noise of 1 %: below every threshold
        cur = _record(
            ate=BASE_ATE * (1 + 0.01 * rng.standard_normal(N)), tracked=BASE_TRACKED + 0.2 * rng.standard_normal(N)
        )
        flags = compare(cur, _record(), GATE)
        assert {f["mark"] for f in flags} == {"ok"} and not gate_failed(flags)


def test_direction():
    worse_tracking = compare(_record(tracked=BASE_TRACKED - 10), _record(), GATE)
    assert _marks(worse_tracking, "tracked_pct") == ["regressed"]
    better = compare(_record(ate=BASE_ATE * 0.5, tracked=BASE_TRACKED + 5), _record(), GATE)
    assert _marks(better, "ate_rmse_m") == ["improved"] and _marks(better, "tracked_pct") == ["improved"]
    assert not gate_failed(better)


def test_threshold_without_significance_not_flagged():
    # Mean change +20 % (past the 10 % threshold) but drives disagree in sign: CI holds 0.
    noisy = BASE_ATE + np.array([1.5, -0.9, 1.2, -0.8, 1.0, -0.7, 1.1, -0.6, 0.9, -0.8])
    assert (noisy.mean() - BASE_ATE.mean()) / BASE_ATE.mean() > 0.10
    assert _marks(compare(_record(ate=noisy), _record(), GATE), "ate_rmse_m") == ["ok"]
    # Consistent but small (+3 %): significant, below the threshold.
    assert _marks(compare(_record(ate=BASE_ATE * 1.03), _record(), GATE), "ate_rmse_m") == ["ok"]


def test_new_failure_and_fixed():
    flags = compare(_record(failed=("d2",)), _record(), GATE)
    assert _marks(flags, "status") == ["new failure"] and gate_failed(flags)
    fixed = compare(_record(), _record(failed=("d2",)), GATE)
    assert _marks(fixed, "status") == ["fixed"] and not gate_failed(fixed)


def test_not_comparable():
    # Every drive's data changed (another dataset key): nothing to pair.
    # Never a regression; but a gate that compared nothing fails on its floor, never passes.
    flags = compare(_record(ate=BASE_ATE * 2, keys={d: "other" for d in DRIVES}), _record(), GATE)
    assert set(_marks(flags, "ate_rmse_m")) == {"not comparable"} and "regressed" not in {f["mark"] for f in flags}
    assert [f["mark"] for f in flags if f["metric"] == "comparable_share"] == ["too little compared"]
    assert gate_failed(flags)
    other = compare(_record(method="new/both"), _record(), GATE)
    assert {f["mark"] for f in other} == {"not comparable", "too little compared"}


def test_stochastic_median_and_speed_ratios():
    rs = [
        {
            "method": "p/points",
            "condition": "c",
            "sequence": "d",
            "key": "k",
            "ok": True,
            "metrics": {"ate_rmse_m": v, "cpu_s": 2.0, "n_frames": 4.0, "fps": 5.0},
        }
        for v in (1.0, 9.0, 2.0)
    ]
    rs.append(
        {
            "method": "ref/points",
            "condition": "c",
            "sequence": "d",
            "key": "k",
            "ok": True,
            "metrics": {"ate_rmse_m": 1.0, "cpu_s": 1.0, "n_frames": 4.0, "fps": 10.0},
        }
    )
    runs = merge_repeats(rs)
    peer = next(r for r in runs if r["method"] == "p/points")
    assert peer["metrics"]["ate_rmse_m"] == 2.0 and peer["repeats"] == 3  # median, not mean (4.0)
    add_speed_ratios(runs, "ref/points", min_timed_s=0.5)
    assert peer["metrics"]["fps_ratio"] == 0.5 and peer["metrics"]["cpu_ratio"] == 2.0
    assert peer["metrics"]["cpu_s_per_frame"] == 0.5
    again = merge_repeats(rs)
    add_speed_ratios(again, "ref/points", min_timed_s=1.5)  # the reference ran too briefly to time
    assert "fps_ratio" not in again[0]["metrics"] and "cpu_s_per_frame" in again[0]["metrics"]


def _peer_record(reps: list[list[float]]) -> dict:
    """A stochastic peer's record: per drive the ATE of each rerun, merged as nightly does."""
    rs = [
        {
            "method": "p/points",
            "condition": "clear",
            "sequence": d,
            "key": f"k{d}",
            "ok": True,
            "metrics": {"ate_rmse_m": v},
        }
        for d, vals in zip(DRIVES, reps)
        for v in vals
    ]
    return {"suite": "s", "created": "2025-01-01T00:00:00Z", "machine": {"id": "m"}, "runs": merge_repeats(rs)}


def test_stochastic_peer_ci_resamples_its_reruns():
    """A stochastic peer's medians of 3 reruns differ by +16 % on every drive, but the reruns
    of both sides overlap widely: resampling the drives alone would call that significant
    (every drive's difference is the same), the nested CI over drives x reruns does not. A
    shift well past the reruns' spread is still flagged."""
    base = [[1.0, 1.4, 1.9]] * N
    noise = [[1.05, 1.62, 2.0]] * N
    flags = compare(_peer_record(noise), _peer_record(base), GATE)
    f = next(f for f in flags if f["metric"] == "ate_rmse_m" and f["condition"] == "clear")
    assert f["mark"] == "ok" and f["ci_over"] == "drives x reruns" and f["ci_low"] < 0 < f["ci_high"]
    assert f["delta"] == pytest.approx(0.22)  # the medians' difference, as before
    medians_only = compare(_record(ate=np.full(N, 1.62)), _record(ate=np.full(N, 1.4)), GATE)
    assert _marks(medians_only, "ate_rmse_m") == ["regressed"]  # what the drives-only CI said
    worse = compare(_peer_record([[3.0, 3.5, 4.1]] * N), _peer_record(base), GATE)
    assert _marks(worse, "ate_rmse_m") == ["regressed"]


def test_junit_failures():
    rec = _record(ate=BASE_ATE * 1.5, failed=("d0",))
    flags = compare(rec, _record(), GATE)
    root = ET.fromstring(junit_xml(rec, flags))
    cases = root.findall(".//testcase")
    assert len(cases) == len(flags) and root.get("tests") == str(len(flags))
    failed = {(c.get("classname"), c.get("name")) for c in cases if c.find("failure") is not None}
    assert failed == {("s.m/both.clear", "ate_rmse_m"), ("s.m/both.all", "ate_rmse_m"), ("s.m/both.clear", "status")}
    assert root.get("failures") == "3"
    unjudged = ET.fromstring(
        junit_xml({**rec, "aggregate": [{"method": "m", "condition": "c", "metrics": {"ate_rmse_m": 1.0}}]}, [])
    )
    assert unjudged.find(".//testcase/skipped") is not None


def test_gate_config_strict(tmp_path):
    bad = tmp_path / "g.toml"
    bad.write_text('[gate]\nrepeats = 3\nbogus = 1\n[[metrics]]\npattern = "x"\n')
    with pytest.raises(ScenarioError, match=r"g.toml: key 'gate.bogus': expected one of the known keys"):
        load_gate(bad)
    bad.write_text('[[metrics]]\npattern = "x"\ndirection = "up"\n')
    with pytest.raises(ScenarioError, match=r"key 'metrics\[0\].direction': expected lower \| higher"):
        load_gate(bad)


def test_overrides_are_the_one_set_grammar():
    """nightly's --set is every command's (plvo_bench.settings): METHOD:KEY is the shorthand
    of methods.METHOD.conf.KEY, a flat peer's key included; no globs, no key without a method."""
    short = parse_set("orb+lsd-lbd:point_feature.max_keypoints=500")
    canonical = parse_set('methods."orb+lsd-lbd".conf.point_feature.max_keypoints=500')
    assert (
        short.data
        == canonical.data
        == {"methods": {"orb+lsd-lbd": {"conf": {"point_feature": {"max_keypoints": 500}}}}}
    )
    assert short.canonical == canonical.canonical == canonical.given
    assert parse_set("orbslam3:n_features=600").data == {"methods": {"orbslam3": {"conf": {"n_features": 600}}}}
    with pytest.raises(PlvoError, match="a key without a name is refused"):
        parse_set("point_feature.max_keypoints=5")
    with pytest.raises(PlvoError, match="no globs"):
        parse_set("*:n_features=600")
    with pytest.raises(PlvoError, match="a string needs quotes"):
        parse_set("orb:point_feature.mode=fast")  # bare words are no strings


def _bench_json(path: Path, slow: float, seed: int) -> Path:
    rng = np.random.default_rng(seed)

    def item(name, stage, method, t):
        data = (t * (1 + 0.02 * rng.standard_normal(20))).tolist()
        return {
            "name": name,
            "group": None,
            "extra_info": {"stage": stage, "method": method},
            "stats": {"median": float(np.median(data)), "data": data},
        }

    path.write_text(
        json.dumps(
            {
                "benchmarks": [
                    item("vo_ref", "vo", "orb+lsd-lbd/points", 0.05),
                    item("vo_x", "vo", "x/both", 0.08 * slow),
                    item("match", "matcher", "points/mnn", 0.001),
                ]
            }
        )
    )
    return path


def test_benchmark_ratios(tmp_path):
    base = ingest_benchmarks(_bench_json(tmp_path / "b.json", 1.0, 0), GATE.meta.reference)
    assert base["reference"] == "vo_ref" and base["items"]["vo_x"]["ratio"] == pytest.approx(1.6, rel=0.05)
    same = ingest_benchmarks(_bench_json(tmp_path / "c.json", 1.0, 1), GATE.meta.reference)
    assert {f["mark"] for f in compare_benchmarks(same, base, GATE)} == {"ok"}
    slow = ingest_benchmarks(_bench_json(tmp_path / "d.json", 2.0, 2), GATE.meta.reference)
    flags = {f["method"]: f["mark"] for f in compare_benchmarks(slow, base, GATE)}
    assert flags == {"vo_x": "regressed", "match": "ok"}


@pytest.mark.slow
def test_end_to_end_tiny_suite(tmp_path):
    """render -> nightly (no baseline) -> accept -> 3 unchanged reruns (exit 0) -> seeded
    regression (ORB capped at 10 keypoints, about half what the smallest tiny drive finds) -> exit 3."""
    from plvo_bench.cli import main

    # Under the suite's own shipped rules (suites/tiny.toml names gate_tiny.toml: Holm over its
    # marks, the sign flip over 12 drives), not a test-local gate.
    common = [
        "--cache",
        str(tmp_path / "cache"),
        "--out",
        str(tmp_path / "out"),
        "--baselines",
        str(tmp_path / "bl"),
        "--history",
        str(tmp_path / "h.sqlite"),
        "--methods",
        "orb",
        "--workers",
        "1",
    ]
    assert main(["nightly", str(ROOT / "suites" / "tiny.toml"), *common]) == 0
    (rec,) = (tmp_path / "out" / "tiny").glob("*/record.json")
    assert main(["baseline", "accept", str(rec), "--baselines", str(tmp_path / "bl")]) == 0
    assert (tmp_path / "bl" / "tiny.json").is_file()
    for _ in range(3):
        assert main(["nightly", str(ROOT / "suites" / "tiny.toml"), *common, "--baseline", "tiny"]) == 0
    assert (
        main(
            [
                "nightly",
                str(ROOT / "suites" / "tiny.toml"),
                *common,
                "--baseline",
                "tiny",
                "--set",
                "orb:point_feature.max_keypoints=10",
            ]
        )
        == 3
    )
    newest = max((tmp_path / "out" / "tiny").glob("*/junit.xml"), key=lambda p: p.parent.name)
    failures = ET.parse(newest).getroot().findall(".//failure")
    assert any("point_detections_per_pair" in f.get("message", "") or f.get("type") == "regressed" for f in failures)
    conn = open_history(tmp_path / "h.sqlite")
    assert len(metric_series(conn, "orb/points", "clear", "ate_rmse_m")) == 5
    # `baseline compare` re-gates a stored record without rerunning: the seeded one still fails,
    # the accepted one against itself passes, and the flags land in --out, not beside the record
    seeded = newest.parent / "record.json"
    bl = ["--baselines", str(tmp_path / "bl")]  # the rules the record was gated by
    assert main(["baseline", "compare", str(seeded), *bl, "--out", str(tmp_path / "cmp")]) == 3
    again = json.loads((tmp_path / "cmp" / "flags.json").read_text())
    assert again == json.loads((newest.parent / "flags.json").read_text())
    assert main(["baseline", "compare", str(rec), *bl]) == 0
    assert main(["baseline", "compare", str(rec), *bl, "--baseline", "nope"]) == 2  # a clear error, no traceback
    rec_json = json.loads(rec.read_text())
    assert rec_json["gate_file"] == "suites/gate_tiny.toml"
    # the tiny drives are real VO, not start poses held (the old 3-frame drives tracked 33 %)
    tracked = sorted(r["metrics"]["tracked_pct"] for r in rec_json["runs"] if r["ok"])
    assert len(tracked) == 12 and tracked[len(tracked) // 2] == 100.0  # most drives track every frame


def test_stochastic_peers_come_from_method_data(tmp_path):
    from plvo_bench.eval.gate import Gate, GateMeta
    from plvo_bench.vo.methods import find_method

    assert find_method("orbslam3").stochastic and not find_method("orb").stochastic
    gate = Gate(tmp_path / "g.toml", GateMeta(repeats=3), [])
    assert gate.repeats_for("orbslam3/points") == 3 and gate.repeats_for("orb+lsd-lbd/both") == 1
    gate = Gate(tmp_path / "g.toml", GateMeta(repeats=4, stochastic=["orb+*"]), [])
    assert gate.repeats_for("orb+lsd-lbd/both") == 4 and gate.repeats_for("sift/points") == 1
