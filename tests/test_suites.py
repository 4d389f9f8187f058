"""Suites: strict loader, held-out check, cache keys, stale folders, bootstrap statistics."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from plvo_bench.cli import main as cli_main
from plvo_bench.dataset.cache import CacheError, check_entry, entry_for, sequence_key
from plvo_bench.errors import ScenarioError
from plvo_bench.eval.stats import bootstrap_ci, paired_bootstrap
from plvo_bench.scenario import load_scenario
from plvo_bench.suites.spec import check_suites_disjoint, load_suite

ROOT = Path(__file__).resolve().parents[1]
TINY_SCENARIO = ROOT / "scenarios" / "tiny.toml"


def _suite(tmp_path: Path, body: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(f'[suite]\nname = "t"\n\n[[sequences]]\nscenario = "{TINY_SCENARIO}"\n{body}')
    return p


# ----------------------------------------------------------------------------- loader


def test_small_suites_expand_to_concrete_scenarios():
    s = load_suite(ROOT / "suites" / "smoke.toml")
    assert [q.name for q in s.sequences] == ["tiny_s11", "tiny_s12"]
    assert [q.scenario.meta.seed for q in s.sequences] == [11, 12]
    assert all(q.scenario.drive.frames == 3 and q.conditions == ["clear", "fog"] for q in s.sequences)
    assert s.sequences[0].scenario.world.blocks_x == 1  # the scenario's own values stay
    t = load_suite(ROOT / "suites" / "tiny.toml")  # the CI gate's suite: 12 drives its gate can judge
    assert [q.scenario.meta.seed for q in t.sequences] == list(range(11, 23))
    assert all(q.scenario.drive.frames == 6 and q.scenario.camera.width == 128 for q in t.sequences)
    assert t.gate_path == ROOT / "suites" / "gate_tiny.toml"


def test_shipped_suites_are_sized_as_documented():
    """The nightly design of docs/suites-and-gate.md ("Design"): 16 short drives per condition,
    every kind of the default scenario, enough drives that Holm over ~600 marks can flag a mark
    (the sign flip's 2^(1-n) <= 0.05 / 600 needs n >= 15)."""
    from plvo_bench.scenario import ALL_KINDS

    nightly = load_suite(ROOT / "suites" / "nightly.toml")
    seqs = nightly.sequences
    assert len(seqs) == 16 and len({q.scenario.meta.seed for q in seqs}) == 16
    for q in seqs:
        assert {q.scenario.conditions[c].kind for c in q.conditions} == set(ALL_KINDS)
        d, cam = q.scenario.drive, q.scenario.camera
        assert (d.frames, d.fps, cam.width, cam.height) == (32, 10.0, 320, 240)
    assert 2.0 ** (1 - len(seqs)) <= 0.05 / 600
    full = load_suite(ROOT / "suites" / "full.toml")
    assert len(full.sequences) >= 20 and full.meta.min_drive_m >= 500
    assert len({q.scenario.meta.seed for q in full.sequences}) == len(full.sequences)


@pytest.mark.parametrize(
    "body, key",
    [
        ("colour = 1\n", "sequences[0].colour"),
        ("[sequences.drive]\nframez = 3\n", "sequences[0].drive.framez"),
        ("[sequences.drive]\nframes = 'many'\n", "sequences[0].drive.frames"),
        ("[sequences.drive]\nframes = 1\n", "sequences[0].drive.frames"),
        ("[sequences.camera]\nwidth = 99999\n", "sequences[0].camera.width"),
        ("conditions = ['rain']\n", "sequences[0].conditions"),
        ("seed = 1\nseeds = [2, 3]\n", "sequences[0].seeds"),
        ("split = 'test'\n", "sequences[0].split"),
    ],
)
def test_loader_errors_name_file_and_key(tmp_path, body, key):
    p = _suite(tmp_path, body)
    with pytest.raises(ScenarioError) as e:
        load_suite(p)
    assert e.value.file == str(p) and e.value.key == key


def test_unknown_suite_and_top_level_keys(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text('[suite]\nnme = "x"\n[[sequences]]\nscenario = "x.toml"\n')
    with pytest.raises(ScenarioError, match="suite.nme"):
        load_suite(p)
    p.write_text('[suites]\nname = "x"\n')
    with pytest.raises(ScenarioError, match="one of the sections"):
        load_suite(p)
    p.write_text('[suite]\nname = "x"\n[defaults.lights]\na = 1\n[[sequences]]\nscenario = "x.toml"\n')
    with pytest.raises(ScenarioError, match="defaults.lights"):
        load_suite(p)


def test_cli_prints_one_line(tmp_path, capsys):
    p = _suite(tmp_path, "[sequences.drive]\nframez = 3\n")
    assert cli_main(["suite", "list", str(p), "--cache", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(p) in err and "sequences[0].drive.framez" in err


# ----------------------------------------------------------------------------- held-out worlds


def test_eval_world_may_not_reuse_a_training_seed(tmp_path):
    train = ROOT / "scenarios" / "train_a.toml"  # seed 1101
    p = tmp_path / "s.toml"
    p.write_text(
        f'[suite]\nname = "t"\ntraining = ["{train}"]\n[[sequences]]\nscenario = "{TINY_SCENARIO}"\nseeds = [5, 1101]\n'
    )
    with pytest.raises(ScenarioError, match="seed 1101 is also train_a"):
        load_suite(p)
    # train and eval splits inside one suite
    p.write_text(
        f'[suite]\nname = "t"\n[[sequences]]\nscenario = "{TINY_SCENARIO}"\nname = "a"\nsplit = "train"\n'
        f'seeds = [7, 8]\n[[sequences]]\nscenario = "{TINY_SCENARIO}"\nname = "b"\nseed = 8\n'
    )
    with pytest.raises(ScenarioError, match="seed 8 is also a_s8"):
        load_suite(p)


def test_suites_disjoint(tmp_path):
    a = load_suite(_suite(tmp_path, "seeds = [21, 22]\nsplit = 'train'\n", "a.toml"))
    ok = load_suite(_suite(tmp_path, "seeds = [31, 32]\n", "b.toml"))
    bad = load_suite(_suite(tmp_path, "seeds = [22, 33]\n", "c.toml"))
    check_suites_disjoint(a, ok)
    with pytest.raises(ScenarioError, match="seed 22"):
        check_suites_disjoint(a, bad)


# ----------------------------------------------------------------------------- cache keys


def _variant(tmp_path: Path, text: str):
    p = tmp_path / "v.toml"
    p.write_text(text)
    return load_scenario(p)


def test_key_follows_pixels_not_names_or_comments(tmp_path):
    text = TINY_SCENARIO.read_text()
    base = sequence_key(load_scenario(TINY_SCENARIO), "fog", "llvm_ad_rgb")
    cosmetic = _variant(
        tmp_path,
        "# another comment\n"
        + text.replace('name = "tiny"', 'name = "renamed"').replace("One block, low buildings", "Another description"),
    )
    assert sequence_key(cosmetic, "fog", "llvm_ad_rgb") == base
    for old, new in (
        ("blocks_x = 1", "blocks_x = 2"),
        ("visibility_m = 40.0", "visibility_m = 41.0"),
        ("seed = 11", "seed = 12"),
        ("spp = 4", "spp = 5"),
        ("width = 96", "width = 98"),
    ):
        assert old in text
        assert sequence_key(_variant(tmp_path, text.replace(old, new)), "fog", "llvm_ad_rgb") != base, new
    assert sequence_key(load_scenario(TINY_SCENARIO), "fog", "scalar_rgb") != base
    assert sequence_key(load_scenario(TINY_SCENARIO), "clear", "llvm_ad_rgb") != base


def test_stale_folder_is_refused(tmp_path):
    key = sequence_key(load_scenario(TINY_SCENARIO), "clear", "llvm_ad_rgb")
    entry = entry_for(tmp_path, key, "clear")
    check_entry(entry)  # absent: fine, it will be rendered
    entry.dir.mkdir()
    with pytest.raises(CacheError, match="stale cache folder"):
        check_entry(entry)  # a folder without key.json is nobody's render
    (entry.dir / "key.json").write_text(json.dumps({"key": "0" * 64}))
    with pytest.raises(CacheError, match="never reused"):
        check_entry(entry)
    (entry.dir / "key.json").write_text(json.dumps({"key": key}))
    check_entry(entry)


# ----------------------------------------------------------------------------- statistics


def test_bootstrap_ci_covers_the_true_mean():
    rng = np.random.default_rng(1)
    hits = sum(
        bool((ci := bootstrap_ci(rng.normal(2.0, 1.0, 20), n_boot=2000, seed=i)).lo <= 2.0 <= ci.hi) for i in range(300)
    )
    assert 0.88 <= hits / 300 <= 0.99  # nominal 0.95; the percentile bootstrap runs slightly narrow


def test_bootstrap_is_seeded_and_skips_failed_drives():
    x = [0.3, 0.5, np.nan, 0.4, 0.9]
    a, b = bootstrap_ci(x, seed=3), bootstrap_ci(x, seed=3)
    assert a == b and a.n == 4 and a.mean == pytest.approx(0.525)
    y = np.random.default_rng(0).normal(0.0, 1.0, 15)  # continuous values: other resamples, other ends
    assert bootstrap_ci(y, seed=4, n_boot=500) != bootstrap_ci(y, seed=3, n_boot=500)
    one = bootstrap_ci([0.2])
    assert one.n == 1 and np.isnan(one.lo)


def test_paired_bootstrap_sees_a_shift_hidden_by_drive_spread():
    rng = np.random.default_rng(0)
    drives = rng.uniform(0.1, 5.0, 12)  # very different drives
    a, b = drives * 1.2, drives  # method a is 20 % worse on every drive
    assert bootstrap_ci(a).lo < bootstrap_ci(b).hi  # unpaired CIs overlap
    d = paired_bootstrap(a, b)
    assert d.lo > 0 and d.mean == pytest.approx(float(np.mean(a - b)))
    with pytest.raises(ValueError):
        paired_bootstrap([1, 2], [1])


def test_stochastic_methods_run_repeats_times_and_report_the_median(tmp_path):
    from plvo_bench.eval.record import median_of_repeats
    from plvo_bench.suites.units import _run_units, plan

    suite = load_suite(ROOT / "suites" / "tiny.toml")
    planned = plan(suite, tmp_path / "cache")
    units, ids, done = _run_units(
        planned, [("orbslam3", ("points",), "none"), ("orb+lsd-lbd", ("both",), "gt")], tmp_path / "o", False, 3
    )
    assert not done and len(units) == len(planned) * (3 + 1)
    first = str(planned[0].entry.sequence_dir)
    reps = sorted(Path(u.run_dir).name for u in units if u.method == "orbslam3" and u.sequence_dir == first)
    assert reps == [f"orbslam3__points__mask-none__r{k}" for k in range(3)]
    base = {"sequence": "s", "condition": "clear", "method": "orbslam3/points", "unit": "u"}
    rows = [
        {**base, "ok": True, "repeat": k, "ate_rmse_m": a, "tracked_pct": 100.0} for k, a in enumerate((0.3, 0.1, 0.6))
    ]
    rows += [{**base, "method": "orb+lsd-lbd/both", "ok": True, "repeat": 0, "ate_rmse_m": 0.2, "tracked_pct": 99.0}]
    out = {r["method"]: r for r in median_of_repeats(rows)}
    peer = out["orbslam3/points"]
    assert peer["ate_rmse_m"] == 0.3 and peer["spread"]["ate_rmse_m"] == [0.1, 0.6] and peer["repeats_ok"] == 3
    assert out["orb+lsd-lbd/both"]["ate_rmse_m"] == 0.2 and "repeats" not in out["orb+lsd-lbd/both"]
    failed = [{**base, "ok": False, "repeat": k, "error": "boom"} for k in range(3)]
    (row,) = median_of_repeats(failed)
    assert not row["ok"] and row["repeats_ok"] == 0 and row["error"] == "boom"


# ----------------------------------------------------------------------------- ORB-SLAM3 vocabulary


@pytest.mark.parametrize(
    "body, key",
    [
        ("[suite.orb_vocab]\nsource = 'stock'\n", "suite.orb_vocab.source"),
        ("[suite.orb_vocab]\nk = 1\n", "suite.orb_vocab.k"),
        ("[suite.orb_vocab]\nlevels = 9\n", "suite.orb_vocab.levels"),
        ("[suite.orb_vocab]\nstride = 0\n", "suite.orb_vocab.stride"),
        ("[suite.orb_vocab]\nwords = 10\n", "suite.orb_vocab.words"),
        ("[suite.orb_vocab]\nsource = 'training'\n", "suite.orb_vocab.source"),  # no training worlds
    ],
)
def test_orb_vocab_table_is_strict(tmp_path, body, key):
    p = tmp_path / "s.toml"
    p.write_text(f'[suite]\nname = "t"\n{body}\n[[sequences]]\nscenario = "{TINY_SCENARIO}"\n')
    with pytest.raises(ScenarioError) as e:
        s = load_suite(p)
        from plvo_bench.suites.spec import vocab_sequences

        vocab_sequences(s)
    assert e.value.file == str(p) and e.value.key == key


def _vocab_suite(tmp_path: Path, source: str = "training") -> Path:
    """The tiny suite (seed 11, clear) plus a one-condition tiny training world (seed 77)."""
    train = tmp_path / "train_tiny.toml"
    text = TINY_SCENARIO.read_text().replace("seed = 11", "seed = 77").replace('name = "tiny"', 'name = "train_tiny"')
    train.write_text(text.split("[conditions.clear]")[0] + "[conditions.clear]\n")
    p = tmp_path / "v.toml"
    p.write_text(
        f'[suite]\nname = "v"\nconditions = ["clear"]\nmethods = ["orbslam3"]\ntraining = ["{train}"]\n'
        f'[suite.orb_vocab]\nsource = "{source}"\nk = 3\nlevels = 2\nstride = 2\n'
        f'[[sequences]]\nscenario = "{TINY_SCENARIO}"\n[sequences.drive]\nframes = 3\n'
    )
    return p


def test_vocab_training_worlds_are_planned_listed_and_given_to_orbslam3_only(tmp_path):
    from plvo_bench.suites.cache import vocab_plan, with_vocab
    from plvo_bench.suites.units import _run_units, list_suite, plan
    from plvo_bench.vo.orbslam3_runner import with_vocab_config

    suite = load_suite(_vocab_suite(tmp_path))
    planned, vocab = plan(suite, tmp_path / "c"), vocab_plan(suite, tmp_path / "c")
    assert [p.label for p in vocab] == ["train_tiny/clear"] and vocab[0].frames == 4
    assert [p.label for p in with_vocab(planned, vocab)] == ["tiny/clear", "train_tiny/clear"]
    assert with_vocab(planned, planned) == planned  # a suite's own train drives are not planned twice
    rows = list_suite(suite.path, tmp_path / "c")
    assert [(r["sequence"], r["split"]) for r in rows] == [("tiny", "eval"), ("train_tiny", "vocab")]
    voc = tmp_path / "voc.txt"
    units, _, _ = _run_units(
        planned, [("orbslam3", ("points",), "none"), ("orb+lsd-lbd", ("both",), "gt")], tmp_path / "o", False, 1, voc
    )
    assert {u.method: u.config for u in units} == {"orbslam3": {"vocab_path": str(voc)}, "orb+lsd-lbd": None}
    assert with_vocab_config("orbslam3", {"vocab_path": "mine.txt"}, voc) == {"vocab_path": "mine.txt"}
    assert with_vocab_config("orbslam3", None, None) is None
    (tmp_path / "x").mkdir()
    assert vocab_plan(load_suite(_vocab_suite(tmp_path / "x", "sequence")), tmp_path / "c") == []


@pytest.mark.slow
def test_suite_vocabulary_trains_once_on_the_rendered_training_worlds(tmp_path):
    from plvo_bench.suites.cache import vocab_plan
    from plvo_bench.suites.engines import EngineConfig
    from plvo_bench.suites.units import render_suite
    from plvo_bench.vo.orb_vocab import parse_vocabulary, vocab_info
    from plvo_bench.vo.orbslam3_runner import suite_vocabulary

    path = _vocab_suite(tmp_path)
    suite, cache = load_suite(path), tmp_path / "c"
    with pytest.raises(Exception, match="not in the cache"):
        suite_vocabulary(suite, vocab_plan(suite, cache), cache, progress=False)
    s = render_suite(path, cache, EngineConfig("local", workers=1), progress=False)
    assert s["entries"] == 2 and s["frames_rendered"] == 3 + 4  # the eval drive and the training world
    voc = suite_vocabulary(suite, vocab_plan(suite, cache), cache, progress=False)
    assert voc.is_absolute() and voc.parent == (cache / "orbvocab").resolve()
    info = vocab_info(voc)
    assert info["n_images"] == 2 and info["k"] == 3 and info["levels"] == 2  # frames 0 and 2 of 4 (stride 2)
    assert parse_vocabulary(voc).k == 3
    mtime = voc.stat().st_mtime_ns
    assert suite_vocabulary(suite, vocab_plan(suite, cache), cache, progress=False) == voc
    assert voc.stat().st_mtime_ns == mtime  # same images and settings: read from the cache, not retrained


@pytest.mark.slow
def test_nightly_waits_for_vocabulary_worlds_only_when_orbslam3_runs(tmp_path, monkeypatch):
    """A nightly without ORB-SLAM3 must not render (or wait for) the vocabulary's training
    worlds: with them missing it used to start a second renderer on the same cache."""
    from plvo_bench.suites import nightly as nightly
    from plvo_bench.suites.engines import EngineConfig
    from plvo_bench.suites.units import plan, render_suite

    path = _vocab_suite(tmp_path)
    suite, cache = load_suite(path), tmp_path / "c"
    # only the eval drive: render with a suite copy that has no vocabulary table
    text = path.read_text()
    bare = tmp_path / "bare.toml"
    bare.write_text(text.split("[suite.orb_vocab]")[0] + "[[sequences]]" + text.split("[[sequences]]")[1])
    render_suite(bare, cache, EngineConfig("local", workers=1), progress=False)
    assert all(p.entry.complete for p in plan(suite, cache))
    calls = []
    monkeypatch.setattr(nightly, "render_suite", lambda *a, **k: calls.append(a))
    nightly._ensure_rendered(suite, cache, EngineConfig("local", workers=1), None, False, vocab=False)
    assert calls == []
    nightly._ensure_rendered(suite, cache, EngineConfig("local", workers=1), None, False, vocab=True)
    assert len(calls) == 1  # the training world is missing: rendered first


def test_a_suite_with_too_many_drives_is_refused_before_any_work(tmp_path, monkeypatch):
    """Issue 24: 115k seeds kept `suite list` busy for minutes; the cap is checked first."""
    from plvo_bench.suites import spec
    from plvo_bench.suites.spec import MAX_SUITE_DRIVES

    def no_scenario_loads(path):
        raise AssertionError("a scenario was loaded before the drive count was checked")

    monkeypatch.setattr(spec, "load_scenario", no_scenario_loads)

    seeds = ", ".join(str(i) for i in range(100_000))
    f = tmp_path / "huge.toml"
    f.write_text(
        f'[suite]\nname = "huge"\n[[sequences]]\nscenario = "{ROOT / "scenarios" / "tiny.toml"}"\nseeds = [{seeds}]\n'
    )
    with pytest.raises(ScenarioError, match=f"at most {MAX_SUITE_DRIVES} drives"):
        load_suite(f)
