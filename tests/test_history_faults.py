"""A history that cannot be written costs the history row, never the record or the gate's exit
code (issue 24: a corrupt, locked or full SQLite file gave a traceback and rc 1 after all the
work); the row is queued and written by the next nightly."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest

from plvo_bench.eval.history import open_history
from plvo_bench.eval.record import RECORD_KIND, RECORD_SCHEMA
from plvo_bench.suites.nightly import store_history

ROOT = Path(__file__).resolve().parents[1]


def _record(tmp_path: Path, run_id: str) -> tuple[dict, Path]:
    rec = {
        "kind": RECORD_KIND,
        "schema": RECORD_SCHEMA,
        "run_id": run_id,
        "created": "2026-01-01T00:00:00.000000Z",
        "suite": "s",
        "machine": {"id": "m"},
        "runs": [
            {
                "method": "m/both",
                "condition": "clear",
                "sequence": "d0",
                "key": "k0",
                "ok": True,
                "metrics": {"ate_rmse_m": 1.0},
            }
        ],
    }
    f = tmp_path / run_id / "record.json"
    f.parent.mkdir(parents=True)
    f.write_text(json.dumps(rec))
    (f.parent / "flags.json").write_text("[]")
    return rec, f


def _run_ids(history: Path) -> list[str]:
    with sqlite3.connect(history) as conn:
        return sorted(r[0] for r in conn.execute("SELECT run_id FROM records"))


def test_a_corrupt_history_queues_the_record_and_a_repaired_one_takes_it(tmp_path):
    history = tmp_path / "h.sqlite"
    history.write_bytes(b"this is not a database" * 100)
    rec, f = _record(tmp_path, "r1")
    err = store_history(history, rec, [], f)
    assert err and "h.sqlite" in err
    pending = json.loads((tmp_path / "h.sqlite.pending.json").read_text())
    assert pending == [str(f.resolve())]
    history.unlink()  # the user repairs (here: removes) the history; the next nightly writes both
    rec2, f2 = _record(tmp_path, "r2")
    assert store_history(history, rec2, [], f2) is None
    assert _run_ids(history) == ["r1", "r2"]
    assert not (tmp_path / "h.sqlite.pending.json").exists()


def test_a_locked_history_is_one_message_not_a_traceback(tmp_path, monkeypatch):
    history = tmp_path / "h.sqlite"
    open_history(history).close()
    holder = sqlite3.connect(history)
    holder.execute("BEGIN EXCLUSIVE")
    import plvo_bench.eval.history as hist

    real_connect = sqlite3.connect
    monkeypatch.setattr(hist.sqlite3, "connect", lambda p, **k: real_connect(p, timeout=0.2))
    rec, f = _record(tmp_path, "r1")
    err = store_history(history, rec, [], f)
    holder.rollback()
    holder.close()
    assert err and "locked" in err
    assert store_history(history, rec, [], f) is None and _run_ids(history) == ["r1"]


@pytest.mark.slow
def test_nightly_keeps_its_exit_code_and_record_when_the_history_is_corrupt(tmp_path, capsys):
    from plvo_bench.cli import main

    history = tmp_path / "h.sqlite"
    history.write_bytes(b"garbage" * 500)
    argv = ["nightly", str(ROOT / "suites" / "tiny.toml"), "--cache", str(tmp_path / "cache"), "--out"]
    argv += [str(tmp_path / "out"), "--history", str(history), "--methods", "orb", "--workers", "1"]
    argv += ["--baselines", str(tmp_path / "bl")]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc in (0, 3) and "Traceback" not in err
    assert "history not updated" in err
    (rec,) = (tmp_path / "out" / "tiny").glob("*/record.json")
    assert json.loads(rec.read_text())["kind"] == RECORD_KIND
    assert not (tmp_path / "out" / "tiny" / "pending").exists()
