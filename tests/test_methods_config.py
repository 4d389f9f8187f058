"""Methods, the main job's suite and the leaderboard rows as TOML data; --config / --set.

The headline check: a new matcher is one module (tests/example_matcher/greedy_nn.py, a
registry decorator) + one data entry (tests/example_matcher/methods.toml, passed with
--config) and runs through the real ``plvo-bench run`` on a sequence written to disk.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plvo_bench.cli import main
from plvo_bench.errors import PlvoError
from plvo_bench.eval.report import peer_notes
from plvo_bench.jobs import main as mj
from plvo_bench.jobs.leaderboard import entries_for_methods
from plvo_bench.runs.runner import external_runner
from plvo_bench.settings import SettingsError, parse_set
from plvo_bench.vo import methods as vm
from plvo_bench.vo import orbslam3_runner as orbslam
from plvo_bench.vo.methods import MethodError, find_method, load_config

EXAMPLE = Path(__file__).resolve().parent / "example_matcher"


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
    for i in range(len(src)):
        f = src.frame(i)
        zero_d, zero_i = np.zeros((K.height, K.width), np.float32), np.zeros((K.height, K.width), np.uint16)
        w.write_frame(
            i,
            FrameData(
                f.left,
                f.right,
                f.depth_left.astype(np.float32),
                zero_d,
                zero_i,
                zero_i,
                Lines2D.empty(),
                Lines2D.empty(),
            ),
        )
    w.finalize()
    return root / "canyon" / "clear"


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ----------------------------------------------------------------------------- a new matcher


def test_a_new_matcher_is_one_module_and_one_data_entry(seq_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(EXAMPLE))
    cfg = ["--config", str(EXAMPLE / "methods.toml")]
    assert main(["methods", *cfg]) == 0
    assert "orb+greedy-nn" in capsys.readouterr().out
    out = tmp_path / "run"
    assert main(["run", "orb+greedy-nn", str(seq_dir), "--mode", "points", "--out", str(out), *cfg]) == 0
    meta = json.loads((out / "run.json").read_text())
    assert meta["config"]["method"]["point_matcher"] == "greedy-nn"
    assert meta["config"]["components"]["point_matcher"] == {"max_distance": 64.0}
    m = json.loads((out / "metrics.json").read_text())
    p = m["matching"]["points"]
    assert m["method"] == "orb+greedy-nn" and p["matches"] > 50 and p["precision"] > 0.8
    assert m["trajectory"]["ate"]["rmse"] < 0.2
    # the same entry ranks on the leaderboard next to a built-in row
    lb = tmp_path / "lb"
    assert (
        main(
            [
                "leaderboard",
                str(seq_dir),
                "--out",
                str(lb),
                "--methods",
                "orb",
                "--matcher",
                "orb+greedy-nn",
                "--no-progress",
                *cfg,
            ]
        )
        == 0
    )
    rows = json.loads((lb / "leaderboard.json").read_text())["points"]["results"]
    assert list(rows) == ["orb", "orb+greedy-nn"] and rows["orb+greedy-nn"]["clear"]["precision"] > 0.8
    # --set changes the effective config: in run.json, in the fingerprint, so resume refuses it
    tighter = ["--set", 'methods."orb+greedy-nn".conf.point_matcher.max_distance=40']
    assert main(["run", "orb+greedy-nn", str(seq_dir), "--mode", "points", "--out", str(out), *cfg, *tighter]) == 2
    assert "another configuration" in capsys.readouterr().err
    assert (
        main(["run", "orb+greedy-nn", str(seq_dir), "--mode", "points", "--out", str(out), *cfg, *tighter, "--force"])
        == 0
    )
    meta = json.loads((out / "run.json").read_text())
    assert meta["config"]["components"]["point_matcher"] == {"max_distance": 40}
    with pytest.raises(MethodError, match="unknown VO method 'orb\\+greedy-nn'"):
        find_method("orb+greedy-nn")  # the command's config does not leak into the next one


def test_a_config_module_that_does_not_import_is_one_line(seq_dir, tmp_path, capsys):
    f = _write(
        tmp_path / "m.toml",
        '[methods.x]\nmodules = ["no_such_module_here"]\npoint_feature = "orb"\n'
        'point_matcher = "mnn"\nmode = "points"\n',
    )
    assert main(["run", "x", str(seq_dir), "--out", str(tmp_path / "r"), "--config", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert "method 'x': key 'modules': cannot import 'no_such_module_here'" in err and "\n" not in err


# ----------------------------------------------------------------------------- --set


@pytest.mark.parametrize(
    "text,expected",
    [
        ('methods.orb.mode="lines"', {"methods": {"orb": {"mode": "lines"}}}),
        ('methods."orb+lsd-lbd".conf.stereo.patch=7', {"methods": {"orb+lsd-lbd": {"conf": {"stereo": {"patch": 7}}}}}),
        ('suite.orb.modes=["points", "both"]', {"suite": {"orb": {"modes": ["points", "both"]}}}),
        (
            "methods.orb.conf.tracking.max_step_m = 2.5",
            {"methods": {"orb": {"conf": {"tracking": {"max_step_m": 2.5}}}}},
        ),
        ("methods.orb.conf.tracking.threads=1", {"methods": {"orb": {"conf": {"tracking": {"threads": 1}}}}}),
    ],
)
def test_set_is_a_toml_dotted_key_and_literal(text, expected):
    assert parse_set(text).data == expected


@pytest.mark.parametrize(
    "text,match",
    [
        ("methods.orb.mode", "expected SECTION.NAME.KEY=VALUE"),
        ("methods.orb.mode=", "expected SECTION.NAME.KEY=VALUE"),
        ("methods=1", "expected SECTION.NAME.KEY"),
        ("methods.orb+x.mode=1", "expected a TOML dotted key"),
        ("methods.orb.point_matcher=my-nn", "a string needs quotes"),
        ('methods.orb.mode="points"\nsuite.x.mask="gt"', "on one line"),
    ],
)
def test_bad_set_is_one_line_naming_it(text, match):
    with pytest.raises(SettingsError, match=match) as e:
        parse_set(text)
    assert "\n" not in str(e.value) and str(e.value).startswith("--set ")


def test_set_layers_over_config_over_shipped(tmp_path):
    f = _write(
        tmp_path / "c.toml",
        "[methods.orb.conf.point_feature]\nmax_keypoints = 500\n[methods.orb.conf.stereo]\npatch = 7\n",
    )
    cfg = load_config(f, ["methods.orb.conf.point_feature.max_keypoints=300", 'methods.orb.description="x"'])
    orb = cfg.methods["orb"]
    assert orb.conf == {"point_feature": {"max_keypoints": 300}, "stereo": {"patch": 7}}  # merged key by key
    assert (orb.description, orb.point_feature, orb.point_matcher, orb.mode) == ("x", "orb", "mnn", "points")
    assert cfg.sources == (
        f"--config {f}",
        "--set methods.orb.conf.point_feature.max_keypoints=300",
        '--set methods.orb.description="x"',
    )
    assert cfg.spec("orb").conf["stereo"] == {"patch": 7}  # the config travels as an argument
    assert find_method("orb").conf == {}  # the registry never sees it


# ----------------------------------------------------------------------------- strictness


@pytest.mark.parametrize(
    "text,match",
    [
        ("[method.orb]\nmode = 'points'\n", r"c.toml: key 'method': expected one of the sections \['leaderboard'"),
        (
            "[methods.orb]\npointmatcher = 'mnn'\n",
            r"c.toml: method 'orb': unknown key 'pointmatcher'; known keys: conf,",
        ),
        ("[methods.orb]\nmode = 3\n", r"c.toml: method 'orb': config key 'mode': expected string, got 3"),
        ("[methods.orb]\nmode = 'all'\n", r"c.toml: method 'orb': key 'mode': expected one of points, lines, both"),
        ("[methods.y]\npoint_feature = 'orb'\nmode = 'both'\n", "c.toml: method 'y' has no point feature/matcher"),
        ("[methods.y]\nrunner = 'x'\npoint_feature = 'orb'\n", "key 'point_feature': an external peer"),
        ("[methods.y]\nrunner = 'pkg.mod:fn'\n", "key 'runner': expected the name of a registered external runner"),
        ("[methods.y]\nmasks = ['segformer']\nrunner = 'a'\n", "key 'masks': expected some of none, gt"),
        ("[methods.'a/b']\nrunner = 'a'\n", "method name 'a/b'"),
        ("[methods.y]\nrunner = 'a'\nreport_note = 'm:f'\n", "unknown key 'report_note'"),
        ("[methods.orb]\nmodules = ['not a module']\n", "key 'modules': expected a list of module names"),
        ("[suite.orb]\nmodes = ['all']\n", "c.toml: suite entry 'orb': key 'modes'"),
        ("[suite.orb]\nmask = 'x'\n", "c.toml: suite entry 'orb': key 'mask'"),
        ("[suite.orb]\nmodess = []\n", "c.toml: suite entry 'orb': unknown key 'modess'"),
        ("[leaderboard.point]\norb = 'ORB'\n", "c.toml: leaderboard: unknown key 'point'; known keys: lines, points"),
        ("[leaderboard.points]\norb = 1\n", "c.toml: leaderboard.points: key 'orb': expected a row label"),
        ("methods = 1\n", "section 'methods': expected tables"),
    ],
)
def test_config_files_are_strict(tmp_path, text, match):
    f = _write(tmp_path / "c.toml", text)
    with pytest.raises(PlvoError, match=match) as e:
        load_config(f)
    assert "\n" not in str(e.value)


def test_cli_rejects_a_bad_config_in_one_line(tmp_path, capsys):
    f = _write(tmp_path / "c.toml", "[methods.orb]\nfoo = 1\n")
    for cmd in (
        ["run", "orb", str(tmp_path)],
        ["all", "scenarios/tiny.toml", "--out", str(tmp_path / "o")],
        ["leaderboard", str(tmp_path), "--out", str(tmp_path / "lb")],
        ["methods"],
    ):
        assert main([*cmd, "--config", str(f)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "method 'orb': unknown key 'foo'" in err[0], err


# ----------------------------------------------------------------------------- shipped data


def test_shipped_suite_and_rows_are_the_former_constants():
    assert mj.DEFAULT_SUITE == (
        ("orb+lsd-lbd", ("points", "lines", "both"), "gt"),
        ("sift+lsd-lbd", ("both",), "gt"),
        ("lsd-lbd-only", ("lines",), "gt"),
        ("method2", ("points", "lines", "both"), "gt"),
        ("method2-own", ("both",), "gt"),
        ("method1", ("both",), "gt"),
        ("xfeat+lighterglue", ("points",), "gt"),
        ("orbslam3", ("points",), "none"),
    )
    cfg = vm.builtin_config()
    assert cfg.point_entries == (
        ("orb+lsd-lbd", "ORB + MNN"),
        ("sift+lsd-lbd", "SIFT + MNN"),
        ("xfeat+mnn", "XFeat + MNN"),
        ("method2", "XFeat + LighterGlue (Method 2)"),
        ("method2-own", "XFeat + P-point GNN"),
    )
    assert cfg.line_entries == (
        ("orb+lsd-lbd", "LSD + LBD"),
        ("method1", "LSD + SOLD2-style NW"),
        ("method2", "LSD + L-points + LighterGlue + vote (Method 2)"),
        ("method2-own", "LSD + L-point GNN + vote"),
    )


def test_listing_learned_methods_imports_no_torch():
    code = (
        "import sys\nfrom plvo_bench.vo.methods import find_method, list_methods\n"
        "assert 'method2' in list_methods() and find_method('method1').modules\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr


def test_suite_and_rows_from_config(tmp_path, monkeypatch):
    cfg = load_config(
        None, ['suite.orb.modes=["points"]', 'suite."lsd-lbd-only".mask="none"', 'leaderboard.points.orb="ORB alone"']
    )
    suite = mj.available_suite(cfg.suite, config=cfg)
    pts, lns = entries_for_methods(None, cfg.point_entries, cfg.line_entries, cfg)
    assert ("orb", ("points",), "gt") == suite[-1] or ("orb", ("points",), "gt") in suite
    assert ("lsd-lbd-only", ("lines",), "none") in suite
    assert pts[-1] == ("orb", "ORB alone") and lns == list(cfg.line_entries)
    with pytest.raises(PlvoError, match="suite: unknown VO method 'nope'"):
        mj.available_suite(load_config(None, ["suite.nope.mask='gt'"]).suite)


# ----------------------------------------------------------------------------- external peers


def test_orbslam3_is_a_method_entry_like_any_other(monkeypatch):
    spec = find_method("orbslam3")
    assert spec.external and spec.masks == ("none",) and spec.to_dict() == {"name": "orbslam3"}
    assert external_runner("orbslam3") is orbslam.orbslam3_runner and external_runner("orb") is None
    assert mj.suite_entry("orbslam3") == ("orbslam3", ("points",), "none")
    assert mj.suite_entry("orb") == ("orb", ("points",), "gt")
    with pytest.raises(MethodError, match="external peer"):
        spec.check_mode("points")  # the VO pipeline refuses it in one line
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "pyorbslam3" else real(n, *a))
    assert "orbslam3" not in [s[0] for s in mj.available_suite()]
    with pytest.raises(PlvoError, match="unavailable method 'orbslam3'"):
        mj.available_suite(only=["orbslam3"])


def test_a_second_peer_entry_reuses_the_runner_with_its_conf(monkeypatch):
    seen = {}

    def fake(seq, out, *, mode, mask, config, progress):
        seen.update(config=config, mode=mode, mask=mask)
        from plvo_bench.vo.types import VOResult

        return VOResult("orbslam3", "points", mask, np.zeros(0), np.zeros((0, 4, 4)), [], {})

    monkeypatch.setattr(orbslam, "run_orbslam3_method", fake)
    cfg = load_config(
        None,
        [
            'methods.orbslam3-2k.runner="orbslam3"',
            'methods.orbslam3-2k.masks=["none"]',
            'methods.orbslam3-2k.mode="points"',
            "methods.orbslam3-2k.conf.n_features=2000",
        ],
    )
    spec = cfg.spec("orbslam3-2k")
    res = external_runner(spec)(None, spec, "both", "none", config={"fps": 10.0})
    notes = peer_notes(
        [
            {"method": "orbslam3-2k", "condition": "fog", "metrics": {"config": {"vocab": {"source": "s"}}}},
            {"method": "orb", "condition": "fog", "metrics": {}},
        ],
        cfg,
    )
    assert seen["config"] == {"n_features": 2000, "fps": 10.0} and res.method == "orbslam3-2k"
    assert len(notes) == 1 and notes[0].startswith("ORB-SLAM3 (fog): its bag-of-words vocabulary is NOT")
