"""History of nightly gate runs in one SQLite file (stdlib ``sqlite3``), read by the dashboard.

Public API (the dashboard is written against these names; keep them stable):

- :func:`open_history` ``(path) -> sqlite3.Connection`` creates the tables if missing;
- :func:`add_record` ``(conn, record, flags) -> run_id`` stores one nightly result record
  (:mod:`plvo_bench.eval.record`) and the gate's flags for it;
- :func:`metric_series` ``(conn, method, condition, metric)`` -> ``[(created, value)]``, the
  aggregate over drives in time order;
- :func:`latest_flags` ``(conn)`` -> the flags of the newest record, as dicts.

Tables::

    records(run_id TEXT PRIMARY KEY, created TEXT, git_commit TEXT, machine TEXT, suite TEXT,
            baseline TEXT, record_json TEXT)
    metrics(run_id TEXT, method TEXT, condition TEXT, sequence TEXT, metric TEXT, value REAL)
            -- sequence = '*': the aggregate over drives
    flags(run_id TEXT, method TEXT, condition TEXT, metric TEXT, mark TEXT, baseline_value REAL,
          value REAL, delta REAL, ci_low REAL, ci_high REAL)

A record carries its per-sequence numbers in ``record["runs"]`` (``method``, ``condition``,
``sequence``, ``metrics``: name -> value) and the aggregates in ``record["aggregate"]``
(``method``, ``condition``, ``metrics``); both become ``metrics`` rows. ``created`` is an
ISO-8601 UTC timestamp, so text order is time order.
"""

from __future__ import annotations

import json
import math
import sqlite3
import uuid
from pathlib import Path
from typing import Iterator

AGGREGATE = "*"

SCHEMA = """
CREATE TABLE IF NOT EXISTS records(run_id TEXT PRIMARY KEY, created TEXT, git_commit TEXT, machine TEXT,
                                   suite TEXT, baseline TEXT, record_json TEXT);
CREATE TABLE IF NOT EXISTS metrics(run_id TEXT, method TEXT, condition TEXT, sequence TEXT, metric TEXT,
                                   value REAL);
CREATE TABLE IF NOT EXISTS flags(run_id TEXT, method TEXT, condition TEXT, metric TEXT, mark TEXT,
                                 baseline_value REAL, value REAL, delta REAL, ci_low REAL, ci_high REAL);
CREATE INDEX IF NOT EXISTS metrics_series ON metrics(method, condition, metric, sequence);
CREATE INDEX IF NOT EXISTS flags_run ON flags(run_id);
"""

FLAG_COLUMNS = ("method", "condition", "metric", "mark", "baseline_value", "value", "delta", "ci_low", "ci_high")


def open_history(path: str | Path) -> sqlite3.Connection:
    """Connection to the history file (created with its tables if missing)."""
    path = Path(path)
    if str(path) != ":memory:":
        path.parent.mkdir(parents=True, exist_ok=True)
    conn = sqlite3.connect(str(path))
    conn.executescript(SCHEMA)
    conn.commit()
    return conn


def _real(v: object) -> float | None:
    """SQLite REAL or NULL: NaN / inf / non-numbers are stored as NULL (no value)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def _machine_id(record: dict) -> str | None:
    m = record.get("machine")
    return m.get("id") if isinstance(m, dict) else m


def _metric_rows(record: dict) -> Iterator[tuple[str, str, str, str, float | None]]:
    for r in record.get("runs", []):
        for name, v in (r.get("metrics") or {}).items():
            yield r["method"], r["condition"], r["sequence"], name, _real(v)
    for a in record.get("aggregate", []):
        for name, v in (a.get("metrics") or {}).items():
            yield a["method"], a["condition"], AGGREGATE, name, _real(v)


def add_record(conn: sqlite3.Connection, record: dict, flags: list[dict]) -> str:
    """Store one record and its flags in one transaction; returns its run_id (the
    record's own, else a new one). A run_id already present is replaced, not duplicated."""
    run_id = str(record.get("run_id") or uuid.uuid4().hex)
    with conn:
        conn.execute("DELETE FROM metrics WHERE run_id = ?", (run_id,))
        conn.execute("DELETE FROM flags WHERE run_id = ?", (run_id,))
        conn.execute(
            "INSERT OR REPLACE INTO records VALUES (?, ?, ?, ?, ?, ?, ?)",
            (
                run_id,
                record.get("created"),
                record.get("git_commit"),
                _machine_id(record),
                record.get("suite"),
                record.get("baseline"),
                json.dumps(record, default=str),
            ),
        )
        conn.executemany(
            "INSERT INTO metrics VALUES (?, ?, ?, ?, ?, ?)", [(run_id, *row) for row in _metric_rows(record)]
        )
        conn.executemany(
            "INSERT INTO flags VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            [(run_id, *(_flag_value(f, c) for c in FLAG_COLUMNS)) for f in flags],
        )
    return run_id


def _flag_value(flag: dict, column: str) -> object:
    v = flag.get(column)
    return v if column in ("method", "condition", "metric", "mark") else _real(v)


def metric_series(conn: sqlite3.Connection, method: str, condition: str, metric: str) -> list[tuple[str, float]]:
    """(created, aggregate value over drives) of every record that has it, oldest first."""
    rows = conn.execute(
        "SELECT r.created, m.value FROM metrics m JOIN records r ON r.run_id = m.run_id "
        "WHERE m.method = ? AND m.condition = ? AND m.metric = ? AND m.sequence = ? AND m.value IS NOT NULL "
        "ORDER BY r.created, r.rowid",
        (method, condition, metric, AGGREGATE),
    ).fetchall()
    return [(str(c), float(v)) for c, v in rows]


def latest_run_id(conn: sqlite3.Connection) -> str | None:
    row = conn.execute("SELECT run_id FROM records ORDER BY created DESC, rowid DESC LIMIT 1").fetchone()
    return row[0] if row else None


def latest_flags(conn: sqlite3.Connection) -> list[dict]:
    """The flags of the newest record (by ``created``), one dict per flag with the table's columns."""
    run_id = latest_run_id(conn)
    if run_id is None:
        return []
    cur = conn.execute(
        f"SELECT run_id, {', '.join(FLAG_COLUMNS)} FROM flags WHERE run_id = ? ORDER BY rowid", (run_id,)
    )
    names = [d[0] for d in cur.description]
    return [dict(zip(names, row)) for row in cur.fetchall()]
