"""Location-independent identities: a rendered folder (``render --out``) and a suite cache,
each copied elsewhere (the original deleted) and used from another working directory, keep
their manifests and fingerprints and are accepted without a re-render or a re-run; no file
in them names the machine's folders (neither where they were made nor the checkout)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from plvo_bench.dataset.identity import manifest_fingerprint
from plvo_bench.jobs.main import _finished
from plvo_bench.jobs.render import render_scenario
from plvo_bench.runs.runner import eval_run, read_json, run_method, sequence_dir_of

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "scenarios" / "tiny.toml"
TINY_SUITE = ROOT / "suites" / "smoke.toml"  # 2 worlds x 2 conditions x 3 frames: mechanics, fast
TEXT_SUFFIXES = {".json", ".toml", ".txt", ".csv", ".tum", ".kitti", ".md"}


def _leaks(tree: Path, places: list[Path]) -> list[str]:
    """Text files under ``tree`` that name one of ``places`` (the provenance stamp is left
    out: it echoes the command line as typed, by design)."""
    needles = {str(p) for p in places} | {str(p.resolve()) for p in places}
    found = []
    for f in sorted(tree.rglob("*")):
        if not f.is_file() or f.suffix not in TEXT_SUFFIXES or ".textures" in f.parts:
            continue
        text = f.read_text(errors="replace")
        if f.suffix == ".json":
            data = json.loads(text)
            if isinstance(data, dict):
                data.pop("provenance", None)
            text = json.dumps(data)
        found += [f"{f.relative_to(tree)} names {n}" for n in needles if n in text]
    return found


def _mtimes(tree: Path) -> dict[str, int]:
    return {p.relative_to(tree).as_posix(): p.stat().st_mtime_ns for p in sorted(tree.rglob("*.png"))}


def test_render_folder_moves_with_its_runs(tmp_path, monkeypatch):
    """Render into A from one cwd (scenario and --out given relative), run ORB on it, copy
    A to B, delete A; from another cwd (paths given absolute) the render of B skips every
    frame and rewrites the manifest byte for byte, the run in B is accepted as finished and
    re-evaluates against B's sequence, and a fresh run on B has A's fingerprint."""
    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir()
    second.mkdir()
    monkeypatch.chdir(first)
    render_scenario(os.path.relpath(TINY), "A", conditions=["clear"], frames=3, progress=False)
    run_a = run_method("orb", "A/tiny/clear", mode="points", out="A/runs/orb", progress=False)
    man_a = (first / "A/tiny/clear/manifest.json").read_bytes()
    fp_a = read_json(run_a / "run.json")["fingerprint"]

    b = tmp_path / "moved" / "B"
    shutil.copytree(first / "A", b)
    shutil.rmtree(first / "A")  # a path to A left anywhere now fails
    monkeypatch.chdir(second)
    before = _mtimes(b)
    stats = render_scenario(TINY, b, conditions=["clear"], frames=3, progress=False)

    assert (stats["clear"].frames_rendered, stats["clear"].frames_skipped) == (0, 3)
    assert _mtimes(b) == before  # no frame written again
    assert (b / "tiny/clear/manifest.json").read_bytes() == man_a
    assert _finished(b / "runs/orb", b / "tiny/clear", "orb", "points", "none")  # accepted, not re-run
    assert sequence_dir_of(b / "runs/orb", read_json(b / "runs/orb/run.json")).resolve() == (b / "tiny/clear")
    assert eval_run(b / "runs/orb", progress=False)["n_frames"] == 3  # opens B's sequence (A is gone)
    run_b = run_method("orb", b / "tiny/clear", mode="points", out=second / "orb", progress=False)
    assert read_json(run_b / "run.json")["fingerprint"] == fp_a
    assert _leaks(b, [tmp_path, ROOT]) == []


def test_old_manifests_keep_their_identity(tiny_clear):
    """A manifest written before identities were location-independent (an absolute
    ``scenario.path``, a suite entry's description naming it) has today's fingerprint;
    what the sequence is (its scenario content, its files) still changes it."""
    man = json.loads((tiny_clear / "manifest.json").read_text())
    assert "path" not in man["scenario"]
    old = json.loads(json.dumps(man))
    old["scenario"]["path"] = "/home/someone/plvo/suites/../scenarios/tiny.toml"
    old["scenario"]["scenario"]["description"] = "suite tiny: tiny/clear (/home/someone/plvo/scenarios/tiny.toml)"
    assert manifest_fingerprint(old) == manifest_fingerprint(man)
    other = json.loads(json.dumps(man))
    other["scenario"]["world"]["blocks_x"] += 1
    changed = json.loads(json.dumps(man))
    changed["files"]["left/000000.png"] = "0" * 64
    assert len({manifest_fingerprint(m) for m in (man, other, changed)}) == 3


def test_a_config_file_counts_by_content_not_location(tmp_path):
    """A file a method config names by a ``*_path`` key (a suite's ORB-SLAM3 vocabulary,
    passed to every run by absolute path) enters the run fingerprint by name and sha256:
    the same file under another root gives the same fingerprint, other bytes another."""
    from plvo_bench.runs.runner import _method_fingerprint

    a, b = tmp_path / "a" / "vocab_0123.txt", tmp_path / "b" / "vocab_0123.txt"
    a.parent.mkdir()
    a.write_text("words 1\n")
    shutil.copytree(a.parent, b.parent)
    fp = {p: _method_fingerprint("orbslam3", "points", "none", {"vocab_path": str(p)}) for p in (a, b)}
    assert fp[a] == fp[b]
    b.write_text("other words\n")  # another size too: the hash is cached by (path, size, mtime)
    assert _method_fingerprint("orbslam3", "points", "none", {"vocab_path": str(b)}) != fp[a]


@pytest.mark.slow
def test_suite_cache_moves_with_its_runs(tmp_path, monkeypatch):
    """``suite render`` of the shipped tiny suite (its scenarios resolved against the suite's
    folder, the suite given by absolute path) and ``suite run`` into one work folder; the
    folder copied, the original deleted; from another cwd (the suite given relative) the
    render renders nothing, the manifests are the same bytes, and every run is accepted as
    finished (no metrics.json rewritten); a cache rendered afresh from there is the same
    bytes, and the first cache's runs are accepted on it."""
    from plvo_bench.dataset.cache import cache_digest
    from plvo_bench.suites.engines import EngineConfig
    from plvo_bench.suites.units import render_suite, run_suite

    work, moved, other = tmp_path / "work", tmp_path / "moved", tmp_path / "other"
    work.mkdir()
    other.mkdir()
    monkeypatch.chdir(work)
    cfg = EngineConfig("local", workers=1)
    render_suite(TINY_SUITE, "cache", cfg, progress=False)
    run_suite(TINY_SUITE, "cache", "out", cfg, methods=["orb"], progress=False)
    manifests = {p.relative_to(work).as_posix(): p.read_bytes() for p in sorted(work.rglob("manifest.json"))}
    assert len(manifests) == 4  # 2 worlds x 2 conditions

    shutil.copytree(work, moved)
    shutil.rmtree(work)
    monkeypatch.chdir(other)
    suite_rel = os.path.relpath(TINY_SUITE)
    metrics = {p: p.stat().st_mtime_ns for p in moved.rglob("metrics.json")}
    assert len(metrics) == 4
    s = render_suite(suite_rel, moved / "cache", cfg, progress=False)
    rep = run_suite(suite_rel, moved / "cache", moved / "out", cfg, methods=["orb"], progress=False)

    assert s["frames_rendered"] == 0 and s["units"] == 0
    assert {p.relative_to(moved).as_posix(): p.read_bytes() for p in sorted(moved.rglob("manifest.json"))} == manifests
    assert {p: p.stat().st_mtime_ns for p in moved.rglob("metrics.json")} == metrics  # accepted, not re-run
    assert len(rep["rows"]) == 4 and all(r["ok"] for r in rep["rows"])
    assert _leaks(moved, [tmp_path, ROOT]) == []

    # Rendered afresh elsewhere (another cwd, the suite given another way): the same bytes,
    # and the runs made on the first cache are this cache's runs too.
    render_suite(suite_rel, other / "fresh", cfg, progress=False)
    assert cache_digest(other / "fresh") == cache_digest(moved / "cache")
    run_suite(suite_rel, other / "fresh", moved / "out", cfg, methods=["orb"], progress=False)
    assert {p: p.stat().st_mtime_ns for p in moved.rglob("metrics.json")} == metrics
