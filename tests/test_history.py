"""SQLite history API (plvo_bench.eval.history): the round trip the dashboard relies on."""

from __future__ import annotations

import sqlite3

from plvo_bench.eval.history import add_record, latest_flags, metric_series, open_history


def _record(run_id: str, created: str, ate: float) -> dict:
    return {
        "run_id": run_id,
        "created": created,
        "git_commit": "abc",
        "machine": {"id": "m1"},
        "suite": "tiny",
        "baseline": "main",
        "runs": [
            {"method": "orb", "condition": "clear", "sequence": s, "metrics": {"ate_rmse_m": ate + i}}
            for i, s in enumerate(("a", "b"))
        ],
        "aggregate": [
            {
                "method": "orb",
                "condition": "clear",
                "metrics": {"ate_rmse_m": ate + 0.5, "match_precision": float("nan")},
            }
        ],
    }


def test_round_trip(tmp_path):
    path = tmp_path / "h" / "history.sqlite"
    conn = open_history(path)
    # Inserted out of time order: the series comes back sorted by created.
    add_record(conn, _record("r2", "2025-01-02T00:00:00Z", 2.0), [])
    flag = {
        "method": "orb",
        "condition": "clear",
        "metric": "ate_rmse_m",
        "mark": "regressed",
        "baseline_value": 1.5,
        "value": 2.5,
        "delta": 1.0,
        "ci_low": 0.5,
        "ci_high": 1.5,
    }
    rid = add_record(conn, _record("r1", "2025-01-03T00:00:00Z", 1.0), [flag])
    assert rid == "r1"
    conn.close()
    conn = open_history(path)  # reopening keeps the data, tables are not recreated
    assert metric_series(conn, "orb", "clear", "ate_rmse_m") == [
        ("2025-01-02T00:00:00Z", 2.5),
        ("2025-01-03T00:00:00Z", 1.5),
    ]
    assert metric_series(conn, "orb", "clear", "match_precision") == []  # NaN stored as NULL
    got = latest_flags(conn)
    assert len(got) == 1 and got[0]["mark"] == "regressed" and got[0]["delta"] == 1.0 and got[0]["run_id"] == "r1"
    seq = conn.execute(
        "SELECT sequence, value FROM metrics WHERE run_id = ? AND metric = ? ORDER BY sequence", ("r1", "ate_rmse_m")
    ).fetchall()
    assert seq == [("*", 1.5), ("a", 1.0), ("b", 2.0)]
    cols = [r[1] for r in conn.execute("PRAGMA table_info(records)")]
    assert cols == ["run_id", "created", "git_commit", "machine", "suite", "baseline", "record_json"] + [
        "git_dirty",
        "overrides",
        "outcome",
    ]


def test_same_run_id_replaced_and_empty():
    conn = open_history(":memory:")
    assert latest_flags(conn) == []
    add_record(conn, _record("r", "2025-01-01T00:00:00Z", 1.0), [])
    add_record(conn, _record("r", "2025-01-01T00:00:00Z", 3.0), [])
    assert metric_series(conn, "orb", "clear", "ate_rmse_m") == [("2025-01-01T00:00:00Z", 3.5)]
    assert isinstance(conn, sqlite3.Connection)
    assert add_record(conn, {"created": "2025-01-05T00:00:00Z"}, [])  # a run_id is made when absent
