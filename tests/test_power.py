"""Power analysis of the gate (plvo_bench/eval/power.py): false alarms, the simulated and the
analytic minimum detectable effect against each other and against closed forms, and the
null-record helpers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from plvo_bench.eval import power as pw
from plvo_bench.eval.gate import Gate, GateMeta, MetricRule, load_gate
from plvo_bench.eval.record import RECORD_KIND, RECORD_SCHEMA

ROOT = Path(__file__).resolve().parents[1]
RULE = MetricRule(pattern="ate_rmse_m", threshold=0.10)


def _null(n_drives: int, reruns: int, sigma: float, seed: int = 0) -> np.ndarray:
    """Drives of different difficulty (means 0.5..2), each rerun moving by lognormal noise."""
    rng = np.random.default_rng(seed)
    mu = rng.uniform(0.5, 2.0, n_drives)[:, None]
    return mu * np.exp(sigma * rng.standard_normal((n_drives, reruns)))


def test_relative_se_matches_the_lognormal_closed_form():
    """var of mu exp(s e) is mu^2 (e^{s^2} - 1) e^{s^2}: the estimate from 40 reruns of 30
    drives lands within 10 % of the closed form."""
    s, x = 0.2, _null(30, 40, 0.2, seed=1)
    mu = x.mean(axis=1)  # the drive means the estimate itself sees
    exact = math.sqrt(2 * np.sum(mu**2 * (math.exp(s * s) - 1) * math.exp(s * s))) / 30 / x.mean()
    assert pw.relative_se(x) == pytest.approx(exact, rel=0.10)


def test_simulated_and_analytic_mde_agree_and_false_alarms_stay_low():
    """20 drives, 10 reruns, 10 % rerun noise, per-mark level 0.05: the threshold term decides
    (analytic 0.10 + 1.28 s), the simulation agrees within 0.03; null comparisons are flagged
    in <= alpha of the trials."""
    x = _null(20, 10, 0.10, seed=2)
    meta = GateMeta(alpha=0.05, n_boot=500)
    analytic = pw.mde_analytic(x, RULE, meta)
    s = pw.relative_se(x)
    assert analytic == pytest.approx(max(0.10 + 1.2816 * s, (1.96 + 1.2816) * s), rel=1e-3)
    sim = pw.mde_simulated(x, RULE, meta, effects=(0.0, 0.05, 0.1, 0.125, 0.15, 0.175, 0.2, 0.3), trials=120)
    assert abs(sim - analytic) < 0.03
    assert pw.false_alarm_rate(x, RULE, meta, trials=200) <= 0.05
    # more noise, larger MDE; the same seed, the same curve
    noisy = _null(20, 10, 0.30, seed=2)
    assert pw.mde_analytic(noisy, RULE, meta) > analytic
    c1 = pw.power_curve(x, RULE, meta, (0.0, 0.2), trials=30, seed=5)
    assert c1 == pw.power_curve(x, RULE, meta, (0.0, 0.2), trials=30, seed=5)


def test_too_few_drives_for_the_level_detect_nothing():
    """Holm over 300 marks tests one mark at 0.05 / 300: the sign flip needs 2^(1-n) below it,
    i.e. n >= 14 drives; with 8 (the nightly suite's clear drives) no effect is ever flagged."""
    a = pw.mark_alpha(0.05, 300)
    meta = GateMeta(alpha=a, n_boot=500)
    eight, fourteen = _null(8, 6, 0.05, seed=3), _null(14, 6, 0.05, seed=3)
    assert pw.mde_analytic(eight, RULE, meta) == math.inf
    assert pw.flag_rate(eight, RULE, meta, 1.0, trials=20) == 0.0
    assert math.isfinite(pw.mde_analytic(fourteen, RULE, meta))
    assert pw.flag_rate(fourteen, RULE, meta, 0.5, trials=20) == 1.0


def test_drives_needed_sizes_a_suite_that_reaches_the_target():
    """The design rule: drives like these (same per-drive rerun variance, same level), n of
    them, give an analytic MDE <= the target, and n - 1 of them do not; a threshold at or above
    the target can never be reached; Holm's level sets the sign-flip floor."""
    rule = MetricRule(pattern="seg_trans_pct", threshold=0.05)
    meta = GateMeta(alpha=pw.mark_alpha(0.05, 40), n_boot=500)
    rng = np.random.default_rng(4)
    x = 1.0 * np.exp(0.15 * rng.standard_normal((12, 8)))  # drives of one level: the model's assumption
    n = pw.drives_needed(x, rule, meta, 0.10)
    assert n is not None and n > 12  # 15 % rerun noise needs more than these 12 drives for 10 %

    def like(k: int) -> np.ndarray:  # k drives with exactly the pilot's mean variance and level
        v = float(np.mean(np.var(x, axis=1, ddof=1)))
        return float(np.mean(x)) + np.sqrt(v) * np.array([[1.0, -1.0]] * k) / np.sqrt(2.0)

    assert pw.mde_analytic(like(n), rule, meta) <= 0.10 + 1e-9
    assert pw.mde_analytic(like(n - 1), rule, meta) > 0.10
    assert pw.drives_needed(x, MetricRule(pattern="seg_trans_pct", threshold=0.10), meta, 0.10) is None
    # noiseless drives: only the sign-flip floor 2^(1-n) <= alpha / 40 remains (n = 11)
    assert pw.drives_needed(np.ones((5, 3)), rule, meta, 0.10) == 11


def test_mde_from_curve_interpolates():
    assert pw.mde_from_curve([(0.0, 0.0), (0.1, 0.5), (0.2, 1.0)]) == pytest.approx(0.18)
    assert pw.mde_from_curve([(0.0, 0.0), (0.2, 0.8)]) == math.inf
    assert pw.mde_from_curve([(0.0, 0.95)]) == 0.0


def test_calibrate_effect_and_detection_rate():
    base = np.array([1.0, 2.0, 4.0])
    cal = pw.calibrate_effect(base, base * 1.1)
    assert cal["relative_change"] == pytest.approx(0.1) and cal["ratio_of_means"] == pytest.approx(0.1)
    assert cal["ci"][0] == pytest.approx(0.1) and cal["n_drives"] == 3
    assert pw.detection_rate(["regressed", "ok", "regressed", "regressed"]) == 0.75
    with pytest.raises(pw.PowerError):
        pw.check_null(np.ones((5, 1)))


def _record(values: np.ndarray, key_of=lambda d: f"k{d}") -> dict:
    runs = [
        {
            "method": "m/both",
            "condition": "clear",
            "sequence": f"d{d:02d}",
            "key": key_of(d),
            "ok": True,
            "metrics": {"ate_rmse_m": float(v), "tracked_pct": 100.0},
        }
        for d, v in enumerate(values)
    ]
    return {"kind": RECORD_KIND, "schema": RECORD_SCHEMA, "suite": "s", "machine": {"id": "m"}, "runs": runs}


def test_null_records_to_matrix_summary_and_gate_power():
    x = _null(16, 5, 0.05, seed=4)
    recs = [_record(x[:, k]) for k in range(5)]
    drives, m = pw.null_matrix(recs, "m/both", "clear", "ate_rmse_m")
    assert len(drives) == 16 and np.allclose(m, x)
    recs[2]["runs"][0]["key"] = "other render"  # a drive re-rendered in one rerun: not one drive any more
    drives, m = pw.null_matrix(recs, "m/both", "clear", "ate_rmse_m")
    assert "d00" not in drives and m.shape == (15, 5)
    rows = {(r["condition"], r["metric"]): r for r in pw.null_summary(recs)}
    ate = rows[("clear", "ate_rmse_m")]
    assert ate["n_drives"] == 15 and ate["relative_se"] == pytest.approx(pw.relative_se(m))
    assert rows[("clear", "tracked_pct")]["max_rel_move"] == 0.0
    gate = load_gate(ROOT / "suites" / "gate.toml")
    assert pw.family_size(recs, gate) == 4  # ate + tracked, clear + all
    out = pw.gate_power(recs, gate, effects=(0.0, 0.1, 0.2, 0.4), trials=20)
    assert {(r["condition"], r["metric"]) for r in out} == {("clear", "ate_rmse_m"), ("all", "ate_rmse_m")}
    assert all(r["mark_alpha"] == pytest.approx(0.05 / 4) for r in out)
    assert Gate(Path("g"), GateMeta(), []).rule("m/both", "ate_rmse_m") is None


def test_render_nulls_pair_drives_by_name_across_dataset_keys():
    """A render null re-renders every drive with another noise seed: other keys, other checksums.
    Paired by key nothing is left; across renders every drive pairs, and the family is counted
    as on one set of renders (the 'other renders' rule would make every mark not comparable)."""
    x = _null(16, 3, 0.05, seed=6)
    recs = [_record(x[:, k], key_of=lambda d, k=k: f"k{d}-noise{k}") for k in range(3)]
    for k, r in enumerate(recs):
        for run in r["runs"]:
            run["renders"] = f"sha-{run['sequence']}-{k}"
    assert pw.null_matrix(recs, "m/both", "clear", "ate_rmse_m")[1].shape[0] == 0
    drives, m = pw.null_matrix(recs, "m/both", "clear", "ate_rmse_m", same_renders=False)
    assert len(drives) == 16 and np.allclose(m, x)
    gate = load_gate(ROOT / "suites" / "gate.toml")
    out = pw.gate_power(recs, gate, effects=(0.0, 0.2), trials=10, same_renders=False)
    assert out and all(r["family_size"] == 4 for r in out)


def test_gate_null_and_power_commands_write_json_and_png(tmp_path, capsys):
    """`plvo-bench gate null|power` on null-rerun records: per-metric spread, power rows, the
    headline metric per condition and the power-curve PNG, each file with provenance."""
    import json

    from plvo_bench import cli

    x = _null(16, 4, 0.05, seed=9)
    files = []
    for k in range(4):
        f = tmp_path / f"r{k}" / "record.json"
        f.parent.mkdir()
        f.write_text(json.dumps(_record(x[:, k])))
        files.append(str(f))
    assert cli.main(["gate", "null", *files, "--json", str(tmp_path / "null.json")]) == 0
    null = json.loads((tmp_path / "null.json").read_text())
    ate = next(r for r in null["spread"] if r["metric"] == "ate_rmse_m" and r["condition"] == "clear")
    assert ate["n_drives"] == 16 and ate["n_reruns"] == 4 and "provenance" in null
    argv = ["gate", "power", *files, "--trials", "20", "--json", str(tmp_path / "power.json")]
    assert cli.main(argv) == 0
    power = json.loads((tmp_path / "power.json").read_text())
    assert power["headline"]["clear"]["metric"] == "ate_rmse_m" and (tmp_path / "power.png").stat().st_size > 0
    assert "best metric" in capsys.readouterr().out
    assert cli.main(["gate", "power", files[0]]) == 2  # one record is no null distribution
