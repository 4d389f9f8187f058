"""History of nightly gate runs in one SQLite file (stdlib ``sqlite3``), read by the dashboard.

Public API (the dashboard is written against these names; keep them stable):

- :func:`open_history` ``(path) -> sqlite3.Connection`` creates the tables if missing;
- :func:`add_record` ``(conn, record, flags) -> run_id`` stores one nightly result record
  (:mod:`plvo_bench.eval.record`) and the gate's flags for it;
- :func:`metric_series` ``(conn, method, condition, metric)`` -> ``[(created, value)]``, the
  aggregate over drives in time order;
- :func:`latest_flags` ``(conn)`` -> the flags of the newest record, as dicts.

- :func:`metric_points` ``(conn, method, condition, metric)`` -> the same series with each
  point's run id, commit, dirty flag and whether the run had overrides (the dashboard's hover);
- :func:`outcome` ``(flags)`` -> the gate's verdict of one record, as stored.

Tables (schema :data:`SCHEMA_VERSION`, kept in ``PRAGMA user_version``)::

    records(run_id TEXT PRIMARY KEY, created TEXT, git_commit TEXT, machine TEXT, suite TEXT,
            baseline TEXT, record_json TEXT,
            git_dirty INTEGER,   -- 1 / 0 / NULL (unknown): provenance.git_state's dirty flag
            overrides TEXT,      -- JSON list of the run's --set / --config lines ('[]': none)
            outcome TEXT)        -- OUTCOMES: pass | regressed | failed | too little compared | unjudged
    metrics(run_id TEXT, method TEXT, condition TEXT, sequence TEXT, metric TEXT, value REAL,
            unit TEXT)           -- eval/record.py metric_unit; NULL where none is declared
            -- sequence = '*': the aggregate over drives
    flags(run_id TEXT, method TEXT, condition TEXT, metric TEXT, mark TEXT, baseline_value REAL,
          value REAL, delta REAL, ci_low REAL, ci_high REAL,
          reason TEXT)           -- why a mark is 'not comparable' (and other notes of the gate)

A file written before versions were kept (``user_version`` 0) is migrated in place when
opened: the new columns are added, and filled from each row's ``record_json`` (overrides,
dirty flag), its flags (outcome) and the metric names (units); the reasons of old flags were
never stored and stay NULL. A file of a newer version than this code is refused.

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
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from ..errors import PlvoError
from .gate import FLOOR_MARK
from .record import metric_unit

AGGREGATE = "*"
SCHEMA_VERSION = 1
OUTCOMES = ("pass", "regressed", "failed", "too little compared", "unjudged")

# Column order = what a migrated version-0 file has (ALTER TABLE appends), so both read alike.
SCHEMA = """
CREATE TABLE IF NOT EXISTS records(run_id TEXT PRIMARY KEY, created TEXT, git_commit TEXT, machine TEXT,
                                   suite TEXT, baseline TEXT, record_json TEXT,
                                   git_dirty INTEGER, overrides TEXT, outcome TEXT);
CREATE TABLE IF NOT EXISTS metrics(run_id TEXT, method TEXT, condition TEXT, sequence TEXT, metric TEXT,
                                   value REAL, unit TEXT);
CREATE TABLE IF NOT EXISTS flags(run_id TEXT, method TEXT, condition TEXT, metric TEXT, mark TEXT,
                                 baseline_value REAL, value REAL, delta REAL, ci_low REAL, ci_high REAL,
                                 reason TEXT);
CREATE INDEX IF NOT EXISTS metrics_series ON metrics(method, condition, metric, sequence);
CREATE INDEX IF NOT EXISTS flags_run ON flags(run_id);
"""
# version 0 -> 1: the columns added (table, column, type)
V1_COLUMNS = (
    ("records", "git_dirty", "INTEGER"),
    ("records", "overrides", "TEXT"),
    ("records", "outcome", "TEXT"),
    ("metrics", "unit", "TEXT"),
    ("flags", "reason", "TEXT"),
)

FLAG_COLUMNS = (
    "method",
    "condition",
    "metric",
    "mark",
    "baseline_value",
    "value",
    "delta",
    "ci_low",
    "ci_high",
    "reason",
)
_TEXT_FLAG_COLUMNS = ("method", "condition", "metric", "mark", "reason")


class HistoryError(PlvoError):
    """A history file this code cannot read (a newer schema)."""


def open_history(path: str | Path) -> sqlite3.Connection:
    """Connection to the history file: created with its tables if missing, migrated in place
    from version 0, refused when newer than :data:`SCHEMA_VERSION`."""
    path = Path(path)
    if str(path) != ":memory:":
        path.parent.mkdir(parents=True, exist_ok=True)
    conn = sqlite3.connect(str(path))
    try:
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise HistoryError(
                f"{path}: history schema version {version}; this plvo-bench reads up to {SCHEMA_VERSION} (update it)"
            )
        has_records = conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'records'").fetchone()
        if version == 0 and has_records:
            _migrate_v0(conn)
        conn.executescript(SCHEMA)
        conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        conn.commit()
    except BaseException:
        conn.close()
        raise
    return conn


def _columns(conn: sqlite3.Connection, table: str) -> set[str]:
    return {r[1] for r in conn.execute(f"PRAGMA table_info({table})")}


def _migrate_v0(conn: sqlite3.Connection) -> None:
    """Add version 1's columns to a version-0 file and fill them from what it holds, in one
    transaction (an interrupted migration leaves the file at version 0, to be redone)."""
    with conn:
        for table, column, typ in V1_COLUMNS:
            if column not in _columns(conn, table):
                conn.execute(f"ALTER TABLE {table} ADD COLUMN {column} {typ}")
        for run_id, raw in conn.execute("SELECT run_id, record_json FROM records").fetchall():
            try:
                rec = json.loads(raw) if raw else {}
            except ValueError:
                rec = {}
            rec = rec if isinstance(rec, dict) else {}
            marks = [m for (m,) in conn.execute("SELECT mark FROM flags WHERE run_id = ?", (run_id,))]
            conn.execute(
                "UPDATE records SET git_dirty = ?, overrides = ?, outcome = ? WHERE run_id = ?",
                (_dirty(rec), _overrides(rec), outcome([{"mark": m} for m in marks]), run_id),
            )
        for (name,) in conn.execute("SELECT DISTINCT metric FROM metrics").fetchall():
            conn.execute("UPDATE metrics SET unit = ? WHERE metric = ?", (metric_unit(str(name)), name))
        conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")


def outcome(flags: list[dict]) -> str:
    """The gate's verdict of one record: ``failed`` (a drive newly failed), ``regressed``,
    ``too little compared`` (the comparable floor), ``pass``; ``unjudged`` with no flags
    (no baseline compared)."""
    marks = {f.get("mark") for f in flags}
    if not flags:
        return "unjudged"
    if "new failure" in marks:
        return "failed"
    if "regressed" in marks:
        return "regressed"
    if FLOOR_MARK in marks:
        return "too little compared"
    return "pass"


def _dirty(record: dict) -> int | None:
    v = record.get("git_dirty")
    return None if v is None else int(bool(v))


def _overrides(record: dict) -> str:
    return json.dumps([str(o) for o in record.get("overrides") or []])


def _real(v: object) -> float | None:
    """SQLite REAL or NULL: NaN / inf / non-numbers are stored as NULL (no value)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def _machine_id(record: dict) -> str | None:
    m = record.get("machine")
    return m.get("id") if isinstance(m, dict) else m


def _metric_rows(record: dict) -> Iterator[tuple[str, str, str, str, float | None, str | None]]:
    for r in record.get("runs", []):
        for name, v in (r.get("metrics") or {}).items():
            yield r["method"], r["condition"], r["sequence"], name, _real(v), metric_unit(name)
    for a in record.get("aggregate", []):
        for name, v in (a.get("metrics") or {}).items():
            yield a["method"], a["condition"], AGGREGATE, name, _real(v), metric_unit(name)


def add_record(conn: sqlite3.Connection, record: dict, flags: list[dict]) -> str:
    """Store one record and its flags in one transaction; returns its run_id (the
    record's own, else a new one). A run_id already present is replaced, not duplicated."""
    run_id = str(record.get("run_id") or uuid.uuid4().hex)
    with conn:
        conn.execute("DELETE FROM metrics WHERE run_id = ?", (run_id,))
        conn.execute("DELETE FROM flags WHERE run_id = ?", (run_id,))
        conn.execute(
            "INSERT OR REPLACE INTO records(run_id, created, git_commit, machine, suite, baseline, record_json, "
            "git_dirty, overrides, outcome) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                run_id,
                record.get("created"),
                record.get("git_commit"),
                _machine_id(record),
                record.get("suite"),
                record.get("baseline"),
                json.dumps(record, default=str),
                _dirty(record),
                _overrides(record),
                outcome(flags),
            ),
        )
        conn.executemany(
            "INSERT INTO metrics(run_id, method, condition, sequence, metric, value, unit) "
            "VALUES (?, ?, ?, ?, ?, ?, ?)",
            [(run_id, *row) for row in _metric_rows(record)],
        )
        conn.executemany(
            f"INSERT INTO flags(run_id, {', '.join(FLAG_COLUMNS)}) VALUES ({', '.join('?' * (len(FLAG_COLUMNS) + 1))})",
            [(run_id, *(_flag_value(f, c) for c in FLAG_COLUMNS)) for f in flags],
        )
    return run_id


def _flag_value(flag: dict, column: str) -> object:
    v = flag.get(column)
    if column in _TEXT_FLAG_COLUMNS:
        return None if v is None else str(v)
    return _real(v)


def metric_series(conn: sqlite3.Connection, method: str, condition: str, metric: str) -> list[tuple[str, float]]:
    """(created, aggregate value over drives) of every record that has it, oldest first."""
    rows = conn.execute(
        "SELECT r.created, m.value FROM metrics m JOIN records r ON r.run_id = m.run_id "
        "WHERE m.method = ? AND m.condition = ? AND m.metric = ? AND m.sequence = ? AND m.value IS NOT NULL "
        "ORDER BY r.created, r.rowid",
        (method, condition, metric, AGGREGATE),
    ).fetchall()
    return [(str(c), float(v)) for c, v in rows]


@dataclass(frozen=True)
class Point:
    """One history point of a series: the dashboard's marker and hover."""

    created: str
    value: float
    run_id: str
    git_commit: str | None
    git_dirty: bool | None
    overrides: list[str]


def metric_points(conn: sqlite3.Connection, method: str, condition: str, metric: str) -> list[Point]:
    """:func:`metric_series` with each point's run id, commit, dirty flag and overrides."""
    rows = conn.execute(
        "SELECT r.created, m.value, r.run_id, r.git_commit, r.git_dirty, r.overrides FROM metrics m "
        "JOIN records r ON r.run_id = m.run_id "
        "WHERE m.method = ? AND m.condition = ? AND m.metric = ? AND m.sequence = ? AND m.value IS NOT NULL "
        "ORDER BY r.created, r.rowid",
        (method, condition, metric, AGGREGATE),
    ).fetchall()
    return [
        Point(str(c), float(v), str(rid), commit, None if dirty is None else bool(dirty), _override_list(ov))
        for c, v, rid, commit, dirty, ov in rows
    ]


def _override_list(raw: str | None) -> list[str]:
    try:
        v = json.loads(raw) if raw else []
    except ValueError:
        return []
    return [str(o) for o in v] if isinstance(v, list) else []


def metric_unit_of(conn: sqlite3.Connection, metric: str) -> str | None:
    """The unit stored with ``metric`` (None: none declared)."""
    row = conn.execute("SELECT unit FROM metrics WHERE metric = ? AND unit IS NOT NULL LIMIT 1", (metric,)).fetchone()
    return row[0] if row else None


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
