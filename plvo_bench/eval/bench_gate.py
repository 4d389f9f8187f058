"""pytest-benchmark results in the nightly gate: speed as a ratio to a reference benchmark.

``benchmarks/`` holds the render, VO and matcher stages as ``benchmark`` fixtures; each
sets ``extra_info`` ``stage`` and (VO, matcher) ``method``. Run them with
``--benchmark-timer time.process_time --benchmark-json FILE --benchmark-save-data`` (CPU
time: on a shared machine wall time follows the other jobs' load -- measured here, the
reference VO's wall median halved between two sessions while the matchers' did not; the
per-round times are what makes a change testable) and pass FILE to
``plvo-bench nightly --benchmarks``. Every benchmark's median is divided by the median of
the reference benchmark *of the same JSON* (the VO stage of the gate's reference method),
so a slower or busier machine cancels out; the gate compares these ratios (metric
``bench_time_ratio``, lower is better) with the baseline's, using a bootstrap over rounds
of both sides for the CI of the change.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import PlvoError
from ..paths import project_path
from .gate import Gate, _flag, candidate, decide
from .stats import CI, bootstrap_p

METRIC = "bench_time_ratio"
MAX_ROUNDS = 500  # per benchmark kept in the record; enough for the bootstrap, bounded in size


def _item(b: dict) -> dict:
    stats, extra = b.get("stats") or {}, b.get("extra_info") or {}
    rounds = [float(x) for x in (stats.get("data") or [])][:MAX_ROUNDS]
    return {
        "group": b.get("group"),
        "stage": extra.get("stage", b.get("group")),
        "method": extra.get("method"),
        "median_s": float(stats["median"]),
        "rounds": rounds,
        "extra_info": extra,
    }


def _reference(items: dict[str, dict], reference: str, path: Path) -> str:
    named = [n for n, it in items.items() if it["stage"] == "vo" and it["method"] == reference]
    named = named or [n for n, it in items.items() if it["extra_info"].get("reference")]
    if not named:
        raise PlvoError(
            f"{path}: no reference benchmark (stage 'vo', method {reference!r}, or "
            "extra_info reference = true); speed ratios need one in the same JSON"
        )
    return sorted(named)[0]


def ingest_benchmarks(path: str | Path, reference: str) -> dict:
    """The pytest-benchmark JSON as a record section: per benchmark its median, rounds and
    ratio to the reference benchmark of the same file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        items = {b["name"]: _item(b) for b in data["benchmarks"]}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise PlvoError(f"{path}: not a pytest-benchmark JSON ({type(e).__name__}: {e})") from e
    ref = _reference(items, reference, path)
    for it in items.values():
        it["ratio"] = it["median_s"] / items[ref]["median_s"] if items[ref]["median_s"] > 0 else None
    info = data.get("machine_info") or {}
    return {
        "source": project_path(path),
        "datetime": data.get("datetime"),
        "reference": ref,
        "timer": (data.get("benchmarks") or [{}])[0].get("options", {}).get("timer"),
        "machine": {k: info.get(k) for k in ("node", "processor", "python_version", "cpu") if k in info},
        "items": items,
    }


def _boot_ratio(x: np.ndarray, ref: np.ndarray, rng: np.random.Generator, n_boot: int) -> np.ndarray:
    """Bootstrap distribution of median(x) / median(ref), rounds resampled independently."""
    mx = np.median(x[rng.integers(0, len(x), size=(n_boot, len(x)))], axis=1)
    mr = np.median(ref[rng.integers(0, len(ref), size=(n_boot, len(ref)))], axis=1)
    return mx / mr


def _bench_flag(gate: Gate, name: str, cur: dict, base: dict | None, seed: int) -> dict:
    it = cur["items"][name]
    cond = f"bench:{it['stage']}"
    rule = gate.rule(name, METRIC)
    if rule is None:  # callers pass only names with a rule (bench_flags); a direct call says so
        return _flag(name, cond, METRIC, "not comparable", value=it["ratio"], reason="no gate rule")
    if base is None or name not in base.get("items", {}):
        return _flag(name, cond, METRIC, "not comparable", value=it["ratio"], reason="not in the baseline")
    if cur.get("timer") != base.get("timer"):  # CPU seconds vs wall seconds are not one quantity
        return _flag(
            name,
            cond,
            METRIC,
            "not comparable",
            value=it["ratio"],
            reason=f"timer {cur.get('timer')} vs the baseline's {base.get('timer')}",
        )
    sides = [(s["items"][name]["rounds"], s["items"][s["reference"]]["rounds"]) for s in (cur, base)]
    if any(len(x) < 2 or len(r) < 2 for x, r in sides):
        return _flag(
            name,
            cond,
            METRIC,
            "not comparable",
            value=it["ratio"],
            reason="fewer than 2 rounds (run pytest with --benchmark-save-data)",
        )
    rng = np.random.default_rng(seed)
    c, b = (_boot_ratio(np.asarray(x), np.asarray(r), rng, gate.meta.n_boot) for x, r in sides)
    alpha = (1 - gate.meta.level) / 2
    lo, hi = np.quantile(c - b, [alpha, 1 - alpha])
    bv, cv = base["items"][name]["ratio"], it["ratio"]
    ci = CI(cv - bv, float(lo), float(hi), min(len(x) for x, _ in sides), gate.meta.level)
    # the p-value of the mark from the same replicates (rounds are many: the bootstrap is fair here);
    # the record-level adjustment (gate.finish) may still turn the mark to ok
    stats = {"candidate": candidate(rule, bv, cv), "p_value": bootstrap_p(c - b), "p_bootstrap": bootstrap_p(c - b)}
    return _flag(name, cond, METRIC, decide(rule, bv, cv, float(lo), float(hi)), bv, cv, ci, **stats)


def compare_benchmarks(cur: dict | None, base: dict | None, gate: Gate) -> list[dict]:
    """One flag per benchmark (but the reference) with a gate rule for ``bench_time_ratio``."""
    if not cur:
        return []
    names = [n for n in sorted(cur["items"]) if n != cur["reference"] and gate.rule(n, METRIC) is not None]
    return [_bench_flag(gate, n, cur, base, seed=i) for i, n in enumerate(names)]
