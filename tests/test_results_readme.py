"""Provenance in result files and the generated ``results/README.md``.

The first test is the CI check of issue 21: the committed README is exactly what the
generator makes of the committed JSON. The others pin what provenance records (the package's
own commit, whatever the cwd, with an honest dirty flag), what ``write_result`` writes, that
every result file says where it came from (or that it does not know), and that the
unknown-provenance marker tool changes nothing but that key.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest

from plvo_bench import provenance as prov
from plvo_bench.bench import results_readme as rr

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
GIT_ID = ["-c", "user.name=plvo test", "-c", "user.email=test@plvo.invalid", "-c", "commit.gpgsign=false"]


def _head() -> str:
    """HEAD of this checkout; the provenance tests that compare with it skip outside a git checkout."""
    try:
        return _git(ROOT, "rev-parse", "HEAD")
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("the tests do not run from a git checkout")


def _git(repo: Path, *args: str) -> str:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}
    out = subprocess.run(["git", "-C", str(repo), *GIT_ID, *args], capture_output=True, text=True, env=env, check=True)
    return out.stdout.strip()


# ----------------------------------------------------------------------------- the committed README


def test_committed_results_readme_matches_the_json():
    diff = rr.check_results_readme(RESULTS)
    assert not diff, "results/README.md is stale; run: plvo-bench results-readme\n" + "\n".join(diff[:80])


def test_committed_readme_renders_every_result_file():
    text = (RESULTS / rr.README).read_text()
    assert rr.NOT_RENDERED not in text, "a known result file's tables could not be built"
    for p in rr.result_files(RESULTS):
        rel = p.relative_to(RESULTS).as_posix()
        assert f"[`{rel}`]({rel})" in text, f"{rel} is missing from results/README.md"


def test_every_result_json_carries_provenance():
    files = rr.result_files(RESULTS)
    assert len(files) >= 20, files  # the shipped results, baselines left out
    assert not any("baselines" in p.relative_to(RESULTS).parts for p in files)
    for p in files:
        data = json.loads(p.read_text())
        assert "provenance" in data, f"{p}: no provenance key (tools/mark_unknown_provenance.py marks old files)"
        v = data["provenance"]
        if isinstance(v, str):
            assert v == prov.UNKNOWN_PROVENANCE, f"{p}: {v!r}"
        else:
            assert re.fullmatch(r"[0-9a-f]{40}", v["commit"] or "") or v["commit_reason"], p
            assert {"command", "machine", "date", "dirty"} <= v.keys(), p


def test_pooled_leaderboard_agrees_with_the_hand_made_sweep_table():
    """results/vote_sweep_val/README.md was written by hand from the same JSON (pooled over the
    three worlds per condition); the generator's pooling must give the same numbers."""
    hand = _rows((RESULTS / "vote_sweep_val" / "README.md").read_text())
    generated = _rows(rr.render_results_readme(RESULTS))
    shared = hand.keys() & generated.keys()
    assert len(shared) >= 15, shared  # 13 vote rows + the epipolar rows
    assert {k: hand[k] for k in shared} == {k: generated[k] for k in shared}


def _rows(markdown: str) -> dict[str, list[str]]:
    """``| label | a / b | ... |`` rows of 4-condition tables, by label."""
    out = {}
    for line in markdown.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and all(re.fullmatch(r"\d+\.\d / \d+\.\d", c) for c in cells[1:]):
            out[cells[0]] = cells[1:]
    return out


# ----------------------------------------------------------------------------- provenance()


def test_provenance_names_this_checkouts_commit_from_any_cwd(tmp_path, monkeypatch):
    head = _head()
    dirty = bool(_git(ROOT, "status", "--porcelain", "--untracked-files=no"))
    other = tmp_path / "other"
    other.mkdir()
    _git(other, "init", "-q")
    _git(other, "commit", "-q", "--allow-empty", "-m", "another repository")
    monkeypatch.chdir(other)  # the cwd is another checkout: it must not be the one recorded
    monkeypatch.setenv("GIT_DIR", str(other / ".git"))  # nor the one a caller's git environment names
    p = prov.provenance(["plvo-bench", "bench", "vo"])
    assert p["commit"] == head
    assert p["dirty"] is dirty


def _package_repo(tmp_path: Path) -> tuple[Path, Path, str]:
    repo = tmp_path / "repo"
    pkg = repo / "plvo_bench"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("x = 1\n")
    (repo / "scenario.toml").write_text("a = 1\n")
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "first")
    return repo, pkg, _git(repo, "rev-parse", "HEAD")


def test_dirty_flag_counts_tracked_changes_only(tmp_path, monkeypatch):
    repo, pkg, head = _package_repo(tmp_path)
    monkeypatch.setattr(prov, "SOURCE_DIR", pkg)
    assert prov.git_state() == {"commit": head, "dirty": False}
    (pkg / "new_module.py").write_text("y = 2\n")  # untracked: not dirty
    assert prov.git_state() == {"commit": head, "dirty": False}
    (repo / "scenario.toml").write_text("a = 2\n")  # tracked, outside the package: dirty
    assert prov.git_state() == {"commit": head, "dirty": True}
    _git(repo, "add", "scenario.toml")  # staged but not committed: still dirty
    assert prov.git_state()["dirty"] is True
    _git(repo, "commit", "-q", "-m", "second")
    second = _git(repo, "rev-parse", "HEAD")
    assert second != head
    assert prov.git_state() == {"commit": second, "dirty": False}


def test_no_commit_outside_a_checkout_or_when_untracked(tmp_path, monkeypatch):
    loose = tmp_path / "site-packages" / "plvo_bench"
    loose.mkdir(parents=True)
    monkeypatch.setattr(prov, "SOURCE_DIR", loose)
    s = prov.git_state()
    assert s["commit"] is None and s["dirty"] is None and "not in a git checkout" in s["commit_reason"]
    # a non-editable install inside a project's ignored .venv: the project's commit is not ours
    repo, _, _ = _package_repo(tmp_path)
    (repo / ".gitignore").write_text(".venv/\n")
    venv_pkg = repo / ".venv" / "lib" / "plvo_bench"
    venv_pkg.mkdir(parents=True)
    (venv_pkg / "__init__.py").write_text("x = 1\n")
    monkeypatch.setattr(prov, "SOURCE_DIR", venv_pkg)
    s = prov.git_state()
    assert s["commit"] is None and "not tracked" in s["commit_reason"]
    p = prov.provenance(["plvo-bench", "x"])
    assert p["commit"] is None and p["commit_reason"] == s["commit_reason"]


def test_command_line_names_the_cli_plvo_bench_and_quotes_arguments():
    cli = str(prov.SOURCE_DIR / "cli.py")  # what sys.argv[0] is under `python -m plvo_bench.cli`
    assert prov.command_line([cli, "bench", "vo", "--json", "a b.json"]) == "plvo-bench bench vo --json 'a b.json'"
    assert prov.command_line(["/opt/venv/bin/plvo-bench", "run", "orb"]) == "plvo-bench run orb"
    assert prov.command_line(["tests/gate_check.py", "--suite", "s"]) == "tests/gate_check.py --suite s"
    assert prov.command_line(["/elsewhere/cli.py", "x"]) == "/elsewhere/cli.py x"  # another package's cli.py


def test_write_result_stamps_provenance_and_writes_atomically(tmp_path):
    out = tmp_path / "res" / "bench_x.json"
    before = datetime.now(timezone.utc).replace(microsecond=0)
    prov.write_result(out, {"benchmark": "x", "value": 1.5, "provenance": "stale"}, ["plvo-bench", "bench", "x"])
    data = json.loads(out.read_text())
    assert data["benchmark"] == "x" and data["value"] == 1.5
    p = data["provenance"]
    assert p["schema"] == prov.PROVENANCE_SCHEMA and p["command"] == "plvo-bench bench x"
    assert p["commit"] == _head()
    assert p["machine"]["cpu_count"] == os.cpu_count()
    assert len(p["machine"]["load_avg"]) == 3 and p["machine"]["usable_cpus"] >= 1
    date = datetime.fromisoformat(p["date"])
    assert date.utcoffset() == timedelta(0) and before <= date <= datetime.now(timezone.utc)
    assert sorted(q.name for q in out.parent.iterdir()) == ["bench_x.json"]  # no temporary left behind
    assert out.read_text().startswith('{\n  "benchmark"')  # write_json's indented format


def test_machine_info_unchanged_for_existing_callers():
    # the keys existing callers read, plus the ISA class the gate compares renders by
    assert set(prov.machine_info()) == {"cpu_count", "platform", "processor", "python", "packages", "isa"}


# ----------------------------------------------------------------------------- the generator


def _results(tmp_path: Path, files: dict[str, object]) -> Path:
    for rel, data in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(data if isinstance(data, str) else json.dumps(data))
    return tmp_path


def _fog(prov_value: object) -> dict:
    cond = {"visibility_m": 30.0, "orb_per_frame": 10.8, "lsd20_per_frame": 13.4, "orb_repeatability_vs_clear": 1.0}
    return {
        "scenario": "scenarios/fog_sweep.toml",
        "conditions": {"fog_30m": cond},
        "monotone": {"orb_per_frame": True},
        "provenance": prov_value,
    }


def test_generator_lists_unknown_files_and_flags_broken_ones(tmp_path):
    known = {
        "schema": 1,
        "commit": "0123456789abcdef0123456789abcdef01234567",
        "dirty": True,
        "command": "plvo-bench bench fog-sweep --json `x`.json",
        "machine": {"cpu_count": 16, "usable_cpus": 4, "load_avg": [1.5, 0.25, 3.0]},
        "date": "2027-01-02T03:04:05+00:00",
    }
    res = _results(
        tmp_path,
        {
            "bench_fog_sweep.json": _fog(known),
            "bench_fog_sweep_old.json": _fog(prov.UNKNOWN_PROVENANCE),
            "bench_vo.json": {"benchmark": "vo", "provenance": prov.UNKNOWN_PROVENANCE},  # structure changed
            "zz/new_kind.json": {"value": 1, "provenance": prov.UNKNOWN_PROVENANCE},
            "broken.json": "{not json",
            "baselines/nightly.json": {"suite": "nightly", "git_commit": "f" * 40, "created": "2027-01-01T00:00:00Z"},
        },
    )
    text = rr.write_results_readme(res)
    assert (res / "README.md").read_text() == text and rr.check_results_readme(res) == []
    assert "| fog_30m | 30 | 10.8 | 1.00 | 13.4 |" in text
    assert (
        "Provenance: commit `0123456789ab` (dirty: tracked files differed from it); command "
        "``plvo-bench bench fog-sweep --json `x`.json``; 16 cores (4 usable), load 1.50 / 0.25 / 3.00 "
        "(1 / 5 / 15 min); 2027-01-02T03:04:05+00:00." in text
    )
    section = text.split("[`bench_vo.json`]")[1].split("###")[0]
    assert rr.NOT_RENDERED in section and "KeyError" in section
    assert f"- [`zz/new_kind.json`](zz/new_kind.json): Provenance: {prov.UNKNOWN_PROVENANCE}." in text
    assert "- [`broken.json`](broken.json): not readable JSON" in text
    assert "commit `ffffffffffff`" in text  # the baseline, by its own fields
    assert text.index("bench_fog_sweep.json") < text.index("bench_fog_sweep_old.json")  # sorted
    (res / "bench_fog_sweep_old.json").write_text(json.dumps(_fog(known)))
    diff = rr.check_results_readme(res)
    assert any(d.startswith("-Provenance: unknown") for d in diff) and any(
        d.startswith("+Provenance: commit") for d in diff
    )
    code, msg = rr.results_readme_command(res, check=True)
    assert code == 1 and "stale" in msg
    assert rr.results_readme_command(res)[0] == 0 and rr.results_readme_command(res, check=True)[0] == 0


def test_unknown_provenance_quotes_what_the_file_itself_records():
    data = {
        "code": {"commit": "abcdef0123456789", "dirty": False},
        "command": "python tests/fuzz_cli.py",
        "date": "2026-12-15T05:33:02",
        "provenance": prov.UNKNOWN_PROVENANCE,
    }
    assert rr.provenance_line(data) == (
        f"Provenance: {prov.UNKNOWN_PROVENANCE}. The file itself records: commit `abcdef012345`, clean, "
        "command `python tests/fuzz_cli.py`, date 2026-12-15T05:33:02 (no time zone)."
    )


# ----------------------------------------------------------------------------- tools/mark_unknown_provenance.py


def _marker():
    spec = importlib.util.spec_from_file_location(
        "mark_unknown_provenance", ROOT / "tools" / "mark_unknown_provenance.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("indent, newline", [(2, True), (1, False), (None, True)])
def test_marker_adds_only_the_key_in_the_files_format(indent, newline):
    mark = _marker()
    data = {"a": [1, 2.5, None], "b": {"c": "d"}}
    text = json.dumps(data, indent=indent) + ("\n" if newline else "")
    new = mark.marked(text)
    assert new == json.dumps({**data, "provenance": prov.UNKNOWN_PROVENANCE}, indent=indent) + ("\n" if newline else "")
    assert mark.marked(new) is None  # already marked: left alone


def test_marker_refuses_what_it_cannot_reproduce_and_skips_baselines(tmp_path):
    mark = _marker()
    with pytest.raises(ValueError, match="change other bytes"):
        mark.marked('{"a":1,\n   "b": 2}\n')
    res = _results(tmp_path, {"r.json": {"a": 1}, "baselines/b.json": {"a": 1}, "odd.json": '{"a":1,\n   "b": 2}'})
    assert mark.main(["--results", str(res), "--check"]) == 1
    assert mark.main(["--results", str(res)]) == 1  # odd.json left alone, reported
    assert json.loads((res / "r.json").read_text())["provenance"] == prov.UNKNOWN_PROVENANCE
    assert "provenance" not in json.loads((res / "baselines" / "b.json").read_text())
    assert (res / "odd.json").read_text() == '{"a":1,\n   "b": 2}'
