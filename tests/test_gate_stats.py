"""The gate's statistics and record-level rules: exact sign-flip and bootstrap p-values, Holm /
BH against independent computations, record-level false alarms under the null, the tracking
rule, the comparable-share floor and baselines validated when they are loaded."""

from __future__ import annotations

import copy
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from helpers.run_metrics import SAMPLE_RUN_METRICS
from scipy.stats import false_discovery_control

from plvo_bench.eval.gate import Gate, GateMeta, MetricRule, compare, gate_failed, load_gate
from plvo_bench.eval.ranking import better, rank
from plvo_bench.eval.record import RECORD_KIND, RECORD_SCHEMA, RecordError, read_record, validate_record
from plvo_bench.eval.stats import adjust_p, bootstrap_p, paired_test, sign_flip_min_p, sign_flip_p

ROOT = Path(__file__).resolve().parents[1]
GATE = load_gate(ROOT / "suites" / "gate.toml")


# ----------------------------------------------------------------------------- p-values


def test_sign_flip_p_is_the_exact_share_of_sign_patterns():
    rng = np.random.default_rng(3)
    for n in (1, 3, 6, 9):
        d = rng.normal(0.3, 1.0, n)
        obs = abs(d.sum())
        brute = np.mean([abs(np.dot(s, d)) >= obs - 1e-12 for s in itertools.product((-1, 1), repeat=n)])
        assert sign_flip_p(d) == pytest.approx(brute, abs=1e-15)
    assert sign_flip_p([1.0, 2.0, 3.0]) == pytest.approx(2 / 8)  # only +++ and --- reach |6|
    assert sign_flip_p([0.0, 0.0]) == 1.0 and np.isnan(sign_flip_p([]))
    assert sign_flip_min_p(6) == pytest.approx(1 / 32) and sign_flip_min_p(5) > 0.05
    # beyond the exact range: Monte Carlo, never 0
    big = np.full(30, 0.5)
    assert 0 < sign_flip_p(big) <= 1.0 / 20001 + 1e-12


def test_bootstrap_p_matches_its_ci_and_is_optimistic_with_few_drives():
    """The bootstrap p <= 1 - level exactly when the CI of the same replicates excludes 0. Under
    no change with 8 drives it gives p <= 0.01 several times too often; the sign flip does not
    (the reason the gate takes the larger of the two)."""
    rng = np.random.default_rng(0)
    t = paired_test(rng.normal(0.5, 1, 10), np.zeros(10), level=0.95, n_boot=4000)
    assert (t.p_bootstrap <= 0.05) == (t.ci.lo > 0 or t.ci.hi < 0)
    assert bootstrap_p(np.ones(99)) == pytest.approx(0.02)  # (0 + 1) / (99 + 1), two-sided
    boot, flip = [], []
    for k in range(400):
        x = rng.standard_normal(8)
        r = paired_test(x, np.zeros(8), n_boot=2000, seed=k)
        boot.append(r.p_bootstrap)
        flip.append(r.p_sign_flip)
    boot_rate, flip_rate = np.mean(np.array(boot) <= 0.01), np.mean(np.array(flip) <= 0.01)
    assert boot_rate > 0.025  # measured 0.052 in 2000 trials: 5x the nominal 0.01
    assert flip_rate <= 0.025  # exact: <= 0.01 in expectation (0.007 measured)


def test_holm_and_bh_match_independent_computations():
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 0.2, 25)
    p[[3, 7]] = [1e-4, 2e-3]
    m = len(p)
    # Holm by its definition: reject p_(1..k) while p_(i) <= alpha / (m - i + 1)
    for alpha in (0.01, 0.05, 0.1):
        order = np.argsort(p)
        reject = np.zeros(m, bool)
        for i, j in enumerate(order):
            if p[j] > alpha / (m - i):
                break
            reject[j] = True
        assert np.array_equal(adjust_p(p, "holm") <= alpha, reject)
    assert np.allclose(adjust_p(p, "bh"), false_discovery_control(p, method="bh"))
    with_nan = adjust_p([0.01, np.nan, 0.02], "holm")
    assert np.isnan(with_nan[1]) and with_nan[0] == pytest.approx(0.02)  # m = 2 finite p-values
    assert np.array_equal(adjust_p(p, "none"), p)


# ----------------------------------------------------------------------------- records


def _record(values: dict[tuple[str, str], np.ndarray], tracked: dict | None = None, machine="m") -> dict:
    """(method, metric) -> per-drive values, all in 'clear'."""
    runs = []
    methods = sorted({m for m, _ in values})
    n = len(next(iter(values.values())))
    for method in methods:
        for d in range(n):
            metrics = {k: float(v[d]) for (m, k), v in values.items() if m == method}
            metrics["tracked_pct"] = float((tracked or {}).get(method, np.full(n, 100.0))[d])
            runs.append(
                {
                    "method": method,
                    "condition": "clear",
                    "sequence": f"d{d}",
                    "key": f"k{d}",
                    "ok": True,
                    "metrics": metrics,
                }
            )
    return {"kind": RECORD_KIND, "schema": RECORD_SCHEMA, "suite": "s", "machine": {"id": machine}, "runs": runs}


METRICS = ("ate_rmse_m", "rpe_trans_pct", "seg_trans_pct", "drift_window_trans_pct")


def _null_pair(rng, n_methods: int, n: int, spread: float) -> tuple[dict, dict]:
    """Baseline and an unchanged rerun: every drive's metric moves by lognormal noise of
    ``spread`` on each side (what a harmless change does to a chaotic metric)."""
    truth = {(f"m{i}/both", k): rng.uniform(0.5, 2.0, n) for i in range(n_methods) for k in METRICS}
    noisy = lambda: {key: v * np.exp(spread * rng.standard_normal(n)) for key, v in truth.items()}  # noqa: E731
    return _record(noisy()), _record(noisy())


def test_record_level_false_alarms_controlled():
    """Unchanged reruns moving every metric by ~25 % per drive (past the 10 % threshold on
    most marks): the per-mark bootstrap rule flags something in most records of 40 marks,
    Holm over the record's marks in <= 5 % (+ sampling noise)."""
    rng = np.random.default_rng(11)
    rules = [MetricRule(pattern=k, threshold=0.10) for k in METRICS]
    holm = Gate(Path("g"), GateMeta(n_boot=400), rules)
    old = Gate(Path("g"), GateMeta(n_boot=400, p_value="bootstrap", multiplicity="none"), rules)
    trials = 60
    any_holm = any_old = 0
    for _ in range(trials):
        base, cur = _null_pair(rng, 5, 10, 0.25)
        marks_h = [f["mark"] for f in compare(cur, base, holm) if f["metric"] in METRICS]
        marks_o = [f["mark"] for f in compare(cur, base, old) if f["metric"] in METRICS]
        assert len(marks_h) == 5 * 4 * 2  # 5 methods x 4 metrics x (clear + all)
        any_holm += any(m in ("regressed", "improved") for m in marks_h)
        any_old += any(m in ("regressed", "improved") for m in marks_o)
    assert any_old / trials > 0.3
    assert any_holm / trials <= 0.10


def test_a_consistent_regression_survives_holm():
    """+30 % ATE of one method on every one of 14 drives, in a record of 50 marks: the sign
    flip's p (2^-13) is below Holm's alpha / 50. (10 drives could not: 2^-9 > 0.05 / 50.)"""
    rng = np.random.default_rng(5)
    base, _ = _null_pair(rng, 5, 14, 0.02)
    cur = json.loads(json.dumps(base))
    for r in cur["runs"]:
        if r["method"] == "m0/both":
            r["metrics"]["ate_rmse_m"] *= 1.3
    flags = compare(cur, base, GATE)
    f = next(f for f in flags if f["method"] == "m0/both" and f["metric"] == "ate_rmse_m" and f["condition"] == "clear")
    assert f["mark"] == "regressed" and f["p_adjusted"] <= GATE.meta.alpha and f["ci_low"] > 0
    assert f["multiplicity"].startswith("holm over")
    assert gate_failed(flags)


def test_few_drives_are_not_comparable_and_fail_the_floor():
    """5 drives: the sign flip's smallest p (1/16) exceeds alpha, so no mark can be flagged:
    every one is 'not comparable' and the comparison fails its floor, never passes."""
    rng = np.random.default_rng(2)
    base, cur = _null_pair(rng, 1, 5, 0.01)
    flags = compare(cur, base, GATE)
    metric = [f for f in flags if f["metric"] in METRICS]
    assert {f["mark"] for f in metric} == {"not comparable"} and "cannot reach" in metric[0]["reason"]
    assert [f["mark"] for f in flags if f["metric"] == "comparable_share"] == ["too little compared"]
    assert gate_failed(flags)


def test_metrics_new_since_the_baseline_do_not_count_against_the_floor():
    rng = np.random.default_rng(4)
    base, cur = _null_pair(rng, 2, 10, 0.01)
    for r in base["runs"]:
        del r["metrics"]["seg_trans_pct"], r["metrics"]["drift_window_trans_pct"]
    flags = compare(cur, base, GATE)
    new = [f for f in flags if f["metric"] == "seg_trans_pct"]
    assert new and all(f["mark"] == "not comparable" and f["planned"] is False for f in new)
    assert not any(f["metric"] == "comparable_share" for f in flags) and not gate_failed(flags)


# ----------------------------------------------------------------------------- tracking


def test_a_run_that_lost_track_never_scores_better():
    """The fog case of issue 23: 85 % tracked with ATE 0.315 m vs 100 % with 0.494 m. The
    ranking puts the complete run first; the gate does not mark the lower ATE 'improved'
    when the tracked share fell, on any drive."""
    assert better((0.494, 100.0), (0.315, 85.0)) and not better((0.315, 85.0), (0.494, 100.0))
    assert better((0.9, 85.0), (None, 100.0))  # a failed run (no ATE) ranks last
    runs = [{"ate": 0.315, "t": 85.0}, {"ate": 0.494, "t": 100.0}, {"ate": 0.2, "t": 60.0}]
    assert [r["t"] for r in rank(runs, lambda r: r["ate"], lambda r: r["t"])] == [100.0, 85.0, 60.0]
    n = 10
    ate = np.linspace(0.3, 0.6, n)
    base = _record({("m/both", "ate_rmse_m"): ate})
    lost = np.full(n, 100.0)
    lost[3] = 85.0  # one drive lost 15 % of its frames ...
    cur = _record({("m/both", "ate_rmse_m"): ate * 0.6}, tracked={"m/both": lost})  # ... and ATE is 40 % lower
    flags = compare(cur, base, GATE)
    ate_flags = [f for f in flags if f["metric"] == "ate_rmse_m"]
    assert {f["mark"] for f in ate_flags} == {"not comparable"}
    assert all(f["tracking_fell"] in (["d3"], ["clear/d3"]) and f["candidate"] == "improved" for f in ate_flags)
    assert "tracking fell" in ate_flags[0]["reason"] and not gate_failed(flags)  # judged: no floor flag
    kept = compare(_record({("m/both", "ate_rmse_m"): ate * 0.6}), base, GATE)  # tracking unchanged
    assert {f["mark"] for f in kept if f["metric"] == "ate_rmse_m"} == {"improved"}


# ----------------------------------------------------------------------------- baselines


def _write(tmp_path: Path, rec: dict, name: str = "b.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(rec))  # json writes NaN / Infinity as such: what a poisoned file holds
    return p


def _good() -> dict:
    return _record({("m/both", "ate_rmse_m"): np.linspace(0.1, 0.2, 6)})


@pytest.mark.parametrize(
    "poison, message",
    [
        (float("nan"), r"run 2 \(m/both / clear / d2\): metric 'ate_rmse_m': expected a finite number >= 0, got nan"),
        (float("inf"), r"metric 'ate_rmse_m': expected a finite number >= 0, got inf"),
        ("0.1", r"metric 'ate_rmse_m': expected a finite number >= 0, got '0.1'"),
        (-0.5, r"metric 'ate_rmse_m': expected a finite number >= 0, got -0.5"),
        (True, r"got True"),
    ],
)
def test_poisoned_baseline_metrics_are_refused_in_one_line(tmp_path, poison, message):
    rec = _good()
    rec["runs"][2]["metrics"]["ate_rmse_m"] = poison
    with pytest.raises(RecordError, match=message) as e:
        read_record(_write(tmp_path, rec))
    assert "\n" not in str(e.value) and str(tmp_path / "b.json") in str(e.value)


def test_baseline_shapes_and_ranges(tmp_path):
    good = _good()
    validate_record(good, "x")
    cases = [
        (lambda r: r.update(runs=None), r"x: runs: expected a list of runs, got None"),
        (lambda r: r.update(runs={"a": 1}), r"runs: expected a list"),
        (lambda r: r["runs"].__setitem__(0, 3), r"runs\[0\]: expected a run table"),
        (lambda r: r["runs"][0].pop("method"), r"runs\[0\].method: expected a non-empty string"),
        (lambda r: r["runs"][0].update(metrics=None), r"run 0 .*metrics: expected a table"),
        (lambda r: r["runs"][0].update(ok="yes"), r"ok: expected true or false"),
        (lambda r: r["runs"][0]["metrics"].update(tracked_pct=100.5), r"'tracked_pct': expected .* <= 100"),
        (lambda r: r["runs"][0]["metrics"].update(point_precision=1.2), r"'point_precision'"),
        (lambda r: r["runs"][0]["metrics"].update(cpu_ratio=0.0), r"'cpu_ratio': expected a finite number > 0"),
        (lambda r: r["runs"][0]["metrics"].update(bogus=1.0), r"'bogus': expected a known metric"),
        (lambda r: r["runs"][0].update(repeat_metrics=[{"ate_rmse_m": -1}]), r"rerun 0: metric 'ate_rmse_m'"),
        (lambda r: r.update(suite=None), r"suite: expected a suite name"),
    ]
    for poison, msg in cases:
        rec = json.loads(json.dumps(good))
        poison(rec)
        with pytest.raises(RecordError, match=msg):
            validate_record(rec, "x")


def test_shipped_baseline_and_every_run_metric_have_ranges():
    from plvo_bench.eval.record import metric_range, run_metrics

    read_record(ROOT / "results" / "baselines" / "tiny.json")
    m = copy.deepcopy(SAMPLE_RUN_METRICS)
    names = set(run_metrics(m, 2.0)) | {"fps_ratio", "cpu_ratio", "cpu_s_per_frame"}
    assert {"seg_trans_pct", "drift_window_trans_pct", "point_inlier_ratio", "line_inlier_ratio"} <= names
    assert all(metric_range(n) is not None for n in names)


def test_cli_refuses_a_poisoned_baseline_with_rc_2(tmp_path, capsys):
    from plvo_bench.cli import main

    rec = _good()
    record = _write(tmp_path, rec, "record.json")
    (tmp_path / "bl").mkdir()
    rec["runs"][0]["metrics"]["ate_rmse_m"] = float("nan")
    _write(tmp_path / "bl", rec, "s.json")
    assert main(["baseline", "compare", str(record), "--baselines", str(tmp_path / "bl")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "s.json: run 0 (m/both / clear / d0): metric 'ate_rmse_m'" in err[0]
