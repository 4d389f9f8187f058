"""One settings grammar, one merge rule, checked before any work (issue 21 items 2-3, issue 23
item 7, issue 24's --set tracebacks).

The same nested key -- ORB's ``max_keypoints`` inside method ``orb+lsd-lbd``'s conf -- is set
through every command that takes overrides, through the real CLI, in its canonical form and
in its shorthand, and must reach the run; a typo'd method and a typo'd key are refused by
each command in one line (rc 2) before any work; hostile values are one line too; and a
nested override keeps the sibling keys of the table it lands in.
"""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from plvo_bench.cli import main
from plvo_bench.errors import PlvoError
from plvo_bench.settings import SettingsError, deep_merge, loads_toml, parse_set
from plvo_bench.vo import StereoVO
from plvo_bench.vo.methods import MethodSpec, find_method, load_config

ROOT = Path(__file__).resolve().parents[1]
TINY_SCENARIO = ROOT / "scenarios" / "tiny.toml"
TINY_SUITE = ROOT / "suites" / "tiny.toml"
METHOD = "orb+lsd-lbd"
CANONICAL = 'methods."orb+lsd-lbd".conf.point_feature.max_keypoints=500'
SHORTHAND = "orb+lsd-lbd:point_feature.max_keypoints=500"
FORMS = pytest.mark.parametrize("form", [CANONICAL, SHORTHAND], ids=["canonical", "shorthand"])
TYPO_METHOD = ("orb+lsd-lbdd:point_feature.max_keypoints=10", "unknown VO method 'orb+lsd-lbdd'")
TYPO_KEY = ("orb+lsd-lbd:point_featur.max_keypoints=10", "unknown key 'point_featur'")
TYPO_LEAF = ("orb+lsd-lbd:point_feature.max_keypointz=10", "unknown key 'max_keypointz'")
NOT_RUN = ("orb:point_feature.max_keypoints=10", "method 'orb' is not run by this command")


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory) -> Path:
    """A 5-frame 160x120 synthetic canyon drive written as a real sequence folder."""
    from helpers.stereo_world import make_sequence

    from plvo_bench.dataset.writer import FrameData, SequenceWriter
    from plvo_bench.gt.lines2d import Lines2D

    src = make_sequence(n_frames=5, width=160, height=120, seed=0)
    root = tmp_path_factory.mktemp("canyon")
    w = SequenceWriter(root, "canyon", "clear")
    w.write_static(src.rig, src.timestamps, src.poses_left)
    K = src.rig.intrinsics
    zero_d, zero_i = np.zeros((K.height, K.width), np.float32), np.zeros((K.height, K.width), np.uint16)
    for i in range(len(src)):
        f = src.frame(i)
        data = FrameData(
            f.left, f.right, f.depth_left.astype(np.float32), zero_d, zero_i, zero_i, Lines2D.empty(), Lines2D.empty()
        )
        w.write_frame(i, data)
    w.finalize()
    return root / "canyon" / "clear"


def _orb_conf(spec: MethodSpec) -> dict:
    return spec.conf["point_feature"]


# ----------------------------------------------------------------------------- the grammar


def test_shorthand_is_the_canonical_line():
    short, canonical = parse_set(SHORTHAND), parse_set(CANONICAL)
    assert short.canonical == canonical.canonical == CANONICAL
    assert short.data == canonical.data == {"methods": {METHOD: {"conf": {"point_feature": {"max_keypoints": 500}}}}}
    assert short.path == ("methods", METHOD, "conf", "point_feature", "max_keypoints") and short.value == 500
    # a flat peer's key: the same rule, no section
    assert parse_set("orbslam3:n_features=600").canonical == "methods.orbslam3.conf.n_features=600"
    assert load_config(None, [SHORTHAND]).spec(METHOD) == load_config(None, [CANONICAL]).spec(METHOD)


@pytest.mark.parametrize(
    "text, match",
    [
        ("point_feature.max_keypoints=500", "a key without a name is refused"),
        ("*:point_feature.max_keypoints=500", "no globs"),
        ("orb+lsd-lbd:point_feature.max_keypoints", "expected SECTION.NAME.KEY=VALUE"),
        ("orb:point_feature.refine=standard", "a string needs quotes"),  # bare words are no strings
    ],
)
def test_malformed_lines_are_one_line(text, match):
    with pytest.raises(SettingsError, match=match) as e:
        parse_set(text)
    assert "\n" not in str(e.value) and str(e.value).startswith(f"--set {text}")


# ----------------------------------------------------------------------------- every command


@FORMS
def test_run_gets_the_key(seq_dir, tmp_path, form):
    out = tmp_path / "run"
    assert main(["run", METHOD, str(seq_dir), "--mode", "points", "--out", str(out), "--set", form]) == 0
    cfg = json.loads((out / "run.json").read_text())["config"]
    assert cfg["method"]["conf"] == {"point_feature": {"max_keypoints": 500}}
    orb = cfg["components"]["point_feature"]
    assert orb["max_keypoints"] == 500 and orb["scale_factor"] == 1.2  # the siblings keep their defaults


@FORMS
def test_leaderboard_gets_the_key(seq_dir, tmp_path, form):
    out = tmp_path / "lb"
    argv = ["leaderboard", str(seq_dir), "--out", str(out), "--methods", METHOD, "--no-progress", "--set", form]
    assert main(argv) == 0
    entries = json.loads((out / "leaderboard.json").read_text())["points"]["entries"]
    (row,) = [e for e in entries if e["method"] == METHOD]
    assert row["conf"]["point_feature"] == {"max_keypoints": 500}


@FORMS
def test_all_gets_the_key(tmp_path, monkeypatch, form):
    from plvo_bench.jobs import main as mj

    seen = {}

    def fake_run_suite(root, names, suite, *, force, verify, config):
        seen["spec"] = config.spec(METHOD)
        return [tmp_path / "run"], []

    monkeypatch.setattr(mj, "render_scenario", lambda *a, **k: None)
    monkeypatch.setattr(mj, "make_preview", lambda root, out, **k: out)
    monkeypatch.setattr(mj, "run_suite", fake_run_suite)
    monkeypatch.setattr(mj, "make_report", lambda runs, out, methods: out / "report.md")
    monkeypatch.setattr(mj, "_leaderboard_stage", lambda *a: [])
    monkeypatch.setattr(mj, "write_result", lambda *a: None)
    argv = ["all", str(TINY_SCENARIO), "--out", str(tmp_path / "o"), "--methods", METHOD, "--set", form]
    assert main(argv) == 0
    assert _orb_conf(seen["spec"]) == {"max_keypoints": 500}


def _planned(seq_dir: Path) -> list:
    entry = SimpleNamespace(complete=True, sequence_dir=seq_dir, key="k0", dir=seq_dir.parent)
    seq = SimpleNamespace(name="d0", scenario=SimpleNamespace(meta=SimpleNamespace(seed=0)))
    return [SimpleNamespace(seq=seq, condition="clear", entry=entry, label="d0/clear", frames=5)]


@FORMS
def test_suite_run_gets_the_key(seq_dir, tmp_path, monkeypatch, form):
    from plvo_bench.suites import units

    seen = {}
    monkeypatch.setattr(units, "plan", lambda *a: _planned(seq_dir))
    monkeypatch.setattr(units, "run_units", lambda fn, us, cfg, cb: seen.setdefault("units", us) and [])
    monkeypatch.setattr(units, "write_report", lambda *a, **k: {"markdown_path": "report.md", "failed": False})
    argv = ["suite", "run", str(TINY_SUITE), "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "o")]
    assert main([*argv, "--methods", METHOD, "--set", form]) == 0
    assert seen["units"] and all(_orb_conf(u.spec) == {"max_keypoints": 500} for u in seen["units"])
    pickle.loads(pickle.dumps(seen["units"]))  # what a worker process receives


@FORMS
def test_nightly_gets_the_key_and_records_it(seq_dir, tmp_path, monkeypatch, form):
    from plvo_bench.suites import nightly

    seen = {}
    monkeypatch.setattr(nightly, "_ensure_rendered", lambda *a: _planned(seq_dir))
    monkeypatch.setattr(nightly, "run_units", lambda fn, us, cfg, cb: seen.setdefault("units", us) and [])
    argv = ["nightly", str(TINY_SUITE), "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "o")]
    argv += ["--baselines", str(tmp_path / "bl"), "--no-history", "--methods", METHOD, "--set", form]
    assert main(argv) == 0
    units = seen["units"]
    assert units and all(_orb_conf(u.spec) == {"max_keypoints": 500} and u.config is None for u in units)
    pickle.loads(pickle.dumps(units))
    (rec,) = (tmp_path / "o" / "tiny").glob("*/record.json")
    record = json.loads(rec.read_text())
    assert record["overrides"] == [f"--set {CANONICAL}"]  # canonical whichever form was given
    assert main(["baseline", "accept", str(rec), "--baselines", str(tmp_path / "bl")]) == 2  # not a baseline


# ----------------------------------------------------------------------------- refused before any work


def _commands(tmp: Path) -> dict[str, list[str]]:
    nowhere = str(tmp / "no_such_sequence")
    suite = [str(TINY_SUITE), "--cache", str(tmp / "cache"), "--out", str(tmp / "o"), "--methods", METHOD]
    return {
        "run": ["run", METHOD, nowhere, "--out", str(tmp / "r")],
        "methods": ["methods"],
        "all": ["all", str(TINY_SCENARIO), "--out", str(tmp / "o"), "--methods", METHOD],
        "leaderboard": ["leaderboard", nowhere, "--out", str(tmp / "lb"), "--methods", METHOD],
        "suite run": ["suite", "run", *suite],
        "nightly": ["nightly", *suite, "--no-history", "--baselines", str(tmp / "bl")],
    }


@pytest.mark.parametrize("command", ["run", "methods", "all", "leaderboard", "suite run", "nightly"])
@pytest.mark.parametrize("typo", [TYPO_METHOD, TYPO_KEY, TYPO_LEAF, NOT_RUN], ids=["method", "key", "leaf", "not run"])
def test_typos_refused_in_one_line_before_any_work(tmp_path, monkeypatch, capsys, command, typo):
    from plvo_bench.jobs import main as mj
    from plvo_bench.suites import nightly, units

    def no_work(*a, **k):
        raise AssertionError("work started before the --set was checked")

    for module, name in ((mj, "render_scenario"), (units, "plan"), (nightly, "_ensure_rendered")):
        monkeypatch.setattr(module, name, no_work)
    text, match = typo
    if command == "methods" and typo is NOT_RUN:
        pytest.skip("'methods' lists every method: none is 'not run'")
    assert main([*_commands(tmp_path)[command], "--set", text]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--set {text}" in err[0] and match in err[0], err
    assert not (tmp_path / "cache").exists() and not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "sets, match",
    [
        (["lsdd:min_length=5"], "detector 'lsdd' is not in --detectors"),
        (["lsd:min_lenght=5"], "unknown key 'min_lenght'"),
        (["lsd:min_length=-5"], "expected a number in"),
        (["lsd.min_length=5"], "expected a key starting with line_detector"),
    ],
)
def test_bench_line_detect_uses_the_grammar(tmp_path, capsys, sets, match):
    argv = ["bench", "line-detect", str(tmp_path / "no_such_sequence"), "--json", str(tmp_path / "x.json")]
    assert main([*argv, *[a for s in sets for a in ("--set", s)], "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0], err


def test_suite_section_is_refused_where_it_is_not_read(tmp_path, capsys):
    assert main(["run", METHOD, str(tmp_path), "--set", 'suite."orb+lsd-lbd".modes=["points"]']) == 2
    assert "this command does not read [suite]" in capsys.readouterr().err


def test_a_mode_the_suite_cannot_run_is_refused_before_the_renders(tmp_path, capsys, monkeypatch):
    from plvo_bench.jobs import main as mj

    monkeypatch.setattr(mj, "render_scenario", lambda *a, **k: pytest.fail("rendered"))
    argv = ["all", str(TINY_SCENARIO), "--out", str(tmp_path / "o"), "--methods", "orb"]
    assert main([*argv, "--set", 'suite.orb.modes=["lines"]']) == 2
    assert "has no line detector/descriptor/matcher: mode 'lines' impossible" in capsys.readouterr().err


# ----------------------------------------------------------------------------- hostile values


HOSTILE = {
    "100,000-digit integer": "1" + "0" * 100_000,
    "5,000-deep brackets": "[" * 5000 + "]" * 5000,
    "1,500-deep brackets (within the line limit: Python's recursion limit)": "[" * 1500 + "]" * 1500,
    "4,000-digit integer (past the key's range; math.isfinite overflowed on it)": "9" * 4000,
    "40-deep brackets": "[" * 40 + "]" * 40,
}


@pytest.mark.parametrize("value", list(HOSTILE.values()), ids=list(HOSTILE))
def test_hostile_values_are_one_line(tmp_path, capsys, value):
    assert main(["run", METHOD, str(tmp_path), "--set", f"orb+lsd-lbd:point_feature.max_keypoints={value}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and len(err[0]) < 600, err


@pytest.mark.parametrize(
    "text, match",
    [
        ("a = 1" + "0" * 100_000, "valid TOML values"),  # Python's 4300-digit limit: ValueError
        ("a = " + "[" * 5000 + "]" * 5000, "nested less deeply"),  # RecursionError
        ("a = " + "[" * 40 + "]" * 40, "at most 32 levels"),
        ("a = " + "9" * 400, "expected a number in [1, 100000], got an integer of 400 digits"),
    ],
)
def test_the_same_values_in_a_file_are_one_line_too(tmp_path, capsys, text, match):
    if "digits" not in match:  # the parser's own limits (a 400-digit integer parses: its key's range refuses it)
        with pytest.raises(SettingsError, match=match):
            loads_toml(text)
    f = tmp_path / "m.toml"
    f.write_text(text.replace("a = ", "[methods.orb.conf.point_feature]\nmax_keypoints = "))
    assert main(["methods", "--config", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0] and len(err[0]) < 600, err
    short = main(["methods", "--set", f"orb+lsd-lbd:point_feature.max_keypoints={text[4:]}"])
    assert short == 2 and len(capsys.readouterr().err.strip().splitlines()) == 1  # and as a --set


# ----------------------------------------------------------------------------- one merge rule


def test_a_nested_override_keeps_its_siblings():
    """Method conf < run config, deep: LSD's denoise table keeps the method's mode and
    threshold when the run sets only max_sigma (a shallow merge replaced the whole table)."""
    from helpers.stereo_world import make_sequence

    rig = make_sequence(n_frames=2, width=160, height=120, seed=0).rig
    spec = MethodSpec(
        "lsd-test",
        line_detector="lsd",
        line_descriptor="lbd",
        line_matcher="lbd-nn",
        mode="lines",
        conf={"line_detector": {"min_length": 25.0, "denoise": {"mode": "off", "threshold": 20.0}}},
    )
    vo = StereoVO(rig, spec, config={"line_detector": {"denoise": {"max_sigma": 2.0}}, "tracking": {"threads": 1}})
    try:
        left = vo.config["components"]["line_detector"]
        assert left["min_length"] == 25.0
        assert left["denoise"] == {"mode": "off", "threshold": 20.0, "sigma_per_noise": 0.05, "max_sigma": 2.0}
        assert vo.ld_r.conf["denoise"] == left["denoise"]  # the right image's copy starts from the same
    finally:
        vo.close()
    # the method layers: --config then --set on one nested table
    assert deep_merge({"a": {"b": 1, "c": 2}}, {"a": {"c": 3}}) == {"a": {"b": 1, "c": 3}}


def test_set_over_config_keeps_the_config_siblings(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[methods."orb+lsd-lbd".conf.point_feature]\nscale_factor = 1.3\n')
    spec = load_config(f, [SHORTHAND]).spec(METHOD)
    assert spec.conf["point_feature"] == {"scale_factor": 1.3, "max_keypoints": 500}


# ----------------------------------------------------------------------------- no process-wide state


def test_config_travels_as_an_argument_and_pickles():
    new = ['methods.mine.point_feature="orb"', 'methods.mine.point_matcher="mnn"', 'methods.mine.mode="points"']
    cfg = load_config(None, [SHORTHAND, *new])
    assert pickle.loads(pickle.dumps(cfg)) == cfg
    assert cfg.spec("mine").point_feature == "orb" and "mine" in cfg.names()
    assert find_method(METHOD).conf == {}  # the registry never sees a command's --set
    with pytest.raises(PlvoError, match="unknown VO method 'mine'"):
        find_method("mine")


def test_classical_validation_imports_no_torch():
    code = (
        "import sys\nfrom plvo_bench.vo.methods import load_config\nfrom plvo_bench.vo.validate import check_config\n"
        f"check_config(load_config(None, [{SHORTHAND!r}]), {{{METHOD!r}: ('both',)}})\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr


def test_external_runner_is_a_registered_name(tmp_path, capsys):
    from plvo_bench.vo import orbslam3_runner
    from plvo_bench.vo.peers import EXTERNAL_RUNNERS, peer_of

    assert find_method("orbslam3").runner == "orbslam3"
    assert peer_of(find_method("orbslam3")) is EXTERNAL_RUNNERS.get("orbslam3")
    assert EXTERNAL_RUNNERS.get("orbslam3").run is orbslam3_runner.orbslam3_runner
    # the old code-by-string form is refused where it is read; an unknown name before any work
    f = tmp_path / "m.toml"
    f.write_text('[methods.p]\nrunner = "plvo_bench.vo.orbslam3_runner:orbslam3_runner"\n')
    assert main(["methods", "--config", str(f)]) == 2
    assert "expected the name of a registered external runner" in capsys.readouterr().err
    f.write_text('[methods.p]\nrunner = "orbslam4"\n')
    assert main(["run", "p", str(tmp_path), "--config", str(f)]) == 2
    assert "key 'runner': unknown external runner 'orbslam4'" in capsys.readouterr().err


def test_a_seeded_effect_set_on_the_command_line_is_checked_before_any_work(tmp_path, capsys):
    """vo/seeded.py's section is one more table of a method's conf: the same grammar, checked
    up front (a bias out of range would otherwise fail in every worker of a gate trial)."""
    effect = 'orb+lsd-lbd:seeded.effect="seeded-stereo-bias"'
    assert main(["run", METHOD, str(tmp_path / "none"), "--set", effect, "--set", "orb+lsd-lbd:seeded.bias_px=9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'bias_px': expected a number in [-5, 5], got 9" in err[0], err
    spec = load_config(None, [effect, "orb+lsd-lbd:seeded.bias_px=0.5"]).spec(METHOD)
    assert spec.conf["seeded"] == {"effect": "seeded-stereo-bias", "bias_px": 0.5}


def test_a_plug_in_method_is_changed_by_set_not_replaced(monkeypatch):
    """A method registered in Python (a plug-in) that no shipped file defines: --set changes
    its conf and keeps its components."""
    import dataclasses

    from plvo_bench.vo import methods as vm

    plug = dataclasses.replace(find_method("orb"), name="plug-orb", description="a plug-in")
    monkeypatch.setitem(vm._METHODS, "plug-orb", plug)
    spec = load_config(None, ["plug-orb:point_feature.max_keypoints=300"]).spec("plug-orb")
    assert spec == dataclasses.replace(plug, conf={"point_feature": {"max_keypoints": 300}})
