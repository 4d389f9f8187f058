"""SIGINT and SIGTERM end a command alike: one line, rc 128 + signal, no temporary left, and
a rerun finishes the work (issue 24: SIGTERM killed on the spot, Ctrl-C in a render gave a
Dr.Jit traceback)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _render(out: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "plvo_bench.cli", "render", str(ROOT / "scenarios" / "tiny.toml"), "--out", str(out)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signalled_render_ends_in_one_line_and_resumes(tmp_path, sig):
    p = _render(tmp_path)
    first = tmp_path / "tiny" / "clear" / "left" / "000000.png"
    deadline = time.monotonic() + 240
    while not first.exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert p.poll() is None, "the render ended before it could be signalled"
    p.send_signal(sig)
    _, err = p.communicate(timeout=240)
    assert p.returncode == 128 + sig, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("plvo-bench render: ") and "rerun to resume" in last
    assert "Traceback" not in err
    assert not [q for q in tmp_path.rglob("*") if ".tmp" in q.name]
    q = _render(tmp_path)
    _, err = q.communicate(timeout=600)
    assert q.returncode == 0, err
    assert all(
        (tmp_path / "tiny" / c / "manifest.json").is_file()
        for c in ("clear", "fog", "night", "night_unlit", "glare", "fog_night")
    )


@pytest.mark.slow
def test_two_renders_of_one_folder_do_the_work_once(tmp_path):
    """Issue 24: two renders into one folder both redid every frame; now one waits for the
    other's per-condition lock and then finds those frames done: each frame is rendered once."""
    a, b = _render(tmp_path), _render(tmp_path)
    outs = [p.communicate(timeout=600) for p in (a, b)]
    assert a.returncode == 0 and b.returncode == 0, outs
    rendered: dict[str, int] = {}
    for out, _ in outs:
        for ln in out.splitlines():  # "clear: rendered 4, skipped 0 (already done), ..."
            if ": rendered " in ln:
                cond, rest = ln.split(": rendered ")
                rendered[cond] = rendered.get(cond, 0) + int(rest.split(",")[0])
    assert rendered == {"clear": 4, "fog": 4, "night": 4, "night_unlit": 4, "glare": 4, "fog_night": 4}, outs
    assert any("waiting: another process is writing tiny/" in err for _, err in outs)
