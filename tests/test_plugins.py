"""Plug-ins (plvo_bench.plugins): the example package under tests/plugin_example installed into
a temporary folder and found through its entry point, ranked by the real CLI; interface checks,
names, weights."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plvo_bench import plugins
from plvo_bench.features.types import Keypoints, Lines
from plvo_bench.jobs import leaderboard as lb
from plvo_bench.matching.types import Matches

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "tests" / "plugin_example"
CLI = [sys.executable, "-m", "plvo_bench.cli"]
BROKEN_DIST = "plvo_broken_plugin-0.1.dist-info"


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The example package pip-installed (its own pyproject.toml, a real dist-info with
    entry_points.txt) into a folder that only the subprocesses put on sys.path: the venv
    stays as it was. Built from a copy so the source tree gets no build/ or egg-info."""
    tmp = tmp_path_factory.mktemp("plugin")
    src, target = tmp / "src", tmp / "site"
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "--target",
            str(target),
            str(src),
        ],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
    )
    # a second, broken distribution beside it: its entry point names a module that is not there
    broken = target / BROKEN_DIST
    broken.mkdir()
    (broken / "METADATA").write_text("Metadata-Version: 2.1\nName: plvo-broken-plugin\nVersion: 0.1\n")
    (broken / "entry_points.txt").write_text("[plvo_bench.plugins]\nbroken = plvo_no_such_module:register\n")
    return target


def _env(site: Path) -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)])}


def test_the_readme_install_keeps_the_venv_pins(tmp_path):
    """README / docs/plugins.md: `pip freeze --exclude-editable > constraints.txt; pip install -c
    constraints.txt PLUGIN` installs the plug-in and nothing else into this venv (dry run)."""
    pip = [sys.executable, "-m", "pip"]
    frozen = subprocess.run(pip + ["freeze", "--exclude-editable"], capture_output=True, text=True, check=True)
    constraints = tmp_path / "constraints.txt"
    constraints.write_text(frozen.stdout)
    assert "numpy==" in frozen.stdout
    src = tmp_path / "src"
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    report = tmp_path / "report.json"
    cmd = ["install", "--dry-run", "--no-index", "--no-build-isolation", "-q", "-c", str(constraints), str(src)]
    subprocess.run(pip + cmd + ["--report", str(report)], capture_output=True, text=True, check=True, timeout=300)
    installs = [i["metadata"]["name"] for i in json.loads(report.read_text())["install"]]
    assert installs == ["plvo-example-plugin"]  # numpy (its dependency) stays the venv's
    # a plug-in asking for another numpy is refused, not given one in place of the venv's
    toml = src / "pyproject.toml"
    toml.write_text(toml.read_text().replace('dependencies = ["numpy"]', 'dependencies = ["numpy<2"]'))
    r = subprocess.run(pip + cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0 and "conflict" in r.stderr.lower(), r.stderr


def test_example_is_not_importable_without_the_install():
    """The plug-in is outside the package and the venv: only the install makes it visible."""
    r = subprocess.run([sys.executable, "-c", "import plvo_example_plugin"], capture_output=True, cwd="/")
    assert r.returncode != 0


def test_example_plugin_ranks_on_the_leaderboard(installed, tiny_root, tmp_path):
    out = tmp_path / "board"
    before = _files(tiny_root)
    r = subprocess.run(
        CLI
        + [
            "leaderboard",
            str(tiny_root / "tiny"),
            "--methods",
            "orb+lsd-lbd",
            "--matcher",
            "spatial-mnn",
            "--matcher",
            "geom-nn",
            "--out",
            str(out),
            "--max-pairs",
            "2",
            "--no-progress",
        ],
        env=_env(installed),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "plvo_no_such_module" in r.stderr  # the broken plug-in is reported, not fatal
    data = json.loads((out / "leaderboard.json").read_text())
    pts = {e["label"]: e for e in data["points"]["entries"]}
    lns = {e["label"]: e for e in data["lines"]["entries"]}
    p_label, l_label = "ORB + spatial MNN (plug-in)", "LSD + geometric NN (plug-in)"
    assert set(pts) == {"ORB + MNN", p_label} and set(lns) == {"LSD + LBD", l_label}
    prov = pts[p_label]["plugin"][0]
    assert prov["distribution"] == "plvo-example-plugin" and prov["role"] == "point_matcher"
    assert "plugin" not in pts["ORB + MNN"]
    res = data["points"]["results"]
    for c in data["conditions"]:
        # same detections, same GT denominators as the built-in row; its own matches
        a, b = res["ORB + MNN"][c], res[p_label][c]
        assert a["D"] == b["D"] and a["counts"]["gt_pairs"] == b["counts"]["gt_pairs"]
        assert b["M"] == b["counts"]["matches"] and (b["precision"] is None or 0 <= b["precision"] <= 1)
    assert sum(res[p_label][c]["M"] for c in data["conditions"]) > 0
    # built-in numbers are those of a run without any plug-in
    ref = lb.leaderboard(
        [tiny_root / "tiny"],
        tmp_path / "ref",
        point_entries=[("orb+lsd-lbd", "ORB + MNN")],
        line_entries=[],
        max_pairs=2,
        progress=False,
    )
    assert {c: v["counts"] for c, v in ref["points"]["results"]["ORB + MNN"].items()} == {
        c: v["counts"] for c, v in res["ORB + MNN"].items()
    }
    html = (out / "leaderboard.html").read_text()
    assert 'class="plugin"' in html and "ORB + spatial MNN (plug-in)" in html
    assert _files(out) == {"leaderboard.json", "leaderboard.md", "leaderboard.png", "leaderboard.html"}
    assert _files(tiny_root) == before  # nothing written beside the data


def test_example_method_runs_as_a_vo_method(installed, tiny_clear, tmp_path):
    env = _env(installed)
    r = subprocess.run(CLI + ["methods"], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "orb+geom" in r.stdout, r.stderr
    run = tmp_path / "run"
    r = subprocess.run(
        CLI + ["run", "orb+geom", str(tiny_clear), "--mask", "gt", "--out", str(run), "--no-verify"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    m = json.loads((run / "metrics.json").read_text())
    assert m["method"] == "orb+geom" and m["matching"]["points"]["matches"] > 0


def test_unknown_matcher_names_the_choices_and_the_broken_plugin(installed, tiny_root, tmp_path):
    """With a plug-in that failed to load, an unknown --matcher may be that plug-in's: a failed
    row naming the choices and the broken plug-in; the other rows are still ranked."""
    r = subprocess.run(
        CLI
        + [
            "leaderboard",
            str(tiny_root / "tiny" / "clear"),
            "--methods",
            "orb+lsd-lbd",
            "--max-pairs",
            "1",
            "--matcher",
            "no-such",
            "--out",
            str(tmp_path / "o"),
            "--no-progress",
        ],
        env=_env(installed),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    data = json.loads((tmp_path / "o" / "leaderboard.json").read_text())
    (f,) = data["failed"]
    assert f["label"] == "no-such" and f["kind"] is None
    assert "--matcher 'no-such'" in f["reason"] and "spatial-mnn" in f["reason"] and "orb+lsd-lbd" in f["reason"]
    assert "plvo_no_such_module" in f["reason"]
    assert "ORB + MNN" in data["points"]["results"]


def test_unknown_matcher_without_a_broken_plugin_is_a_usage_error():
    with pytest.raises(plugins.PluginError, match="--matcher 'no-such-matcher'"):
        lb.plugin_rows(["no-such-matcher"], unregistered=None)


# ----------------------------------------------------------------------------- in process


class _Twice:
    """Matches every keypoint of image 0 to keypoint 0 of image 1: not one-to-one."""

    def __init__(self, **conf):
        pass

    def __call__(self, kp0, kp1, allowed=None, **context):
        n = min(len(kp0), 2)
        return Matches(np.stack([np.arange(n), np.zeros(n, np.int64)], 1).astype(np.int64), np.ones(n, np.float32))


class _Int32:
    """Correct one-to-one matches, but int32 indices (the interface says int64)."""

    def __init__(self, **conf):
        pass

    def __call__(self, kp0, kp1, allowed=None, **context):
        n = min(len(kp0), len(kp1), 3)
        return Matches(np.stack([np.arange(n), np.arange(n)], 1).astype(np.int32), np.ones(n, np.float32))


class _Raises:
    def __init__(self, **conf):
        pass

    def __call__(self, kp0, kp1, allowed=None, **context):
        raise ZeroDivisionError("matcher bug")


def _bad_factory(**conf):
    raise ValueError("factory refuses its config")


class _FeatureRaises:
    def detect_and_describe(self, image, mask):
        raise RuntimeError("detector bug")


def register_bad(api) -> None:
    api.point_matcher("test-plugin-twice", _Twice, feature="orb", label="twice")
    api.point_matcher("test-plugin-int32", _Int32, feature="orb", label="int32")
    api.point_matcher("test-plugin-raises", _Raises, feature="orb", label="raises")
    api.point_matcher("test-plugin-factory", _bad_factory, feature="orb", label="factory")
    api.point_feature("test-plugin-feat", _FeatureRaises)
    api.point_matcher("test-plugin-on-feat", _Int32, feature="test-plugin-feat", label="on bad feature")


def register_raising(api) -> None:
    """Registers one matcher, then raises: what it registered must not be ranked."""
    api.point_matcher("test-plugin-partial", _Int32, feature="orb", label="partial")
    raise KeyError("register bug")


BAD_ROWS = {
    "twice": "more than once",
    "int32": "expected int64",
    "raises": "ZeroDivisionError: matcher bug",
    "factory": "ValueError: factory refuses its config",
    "on bad feature": "RuntimeError: detector bug",
    "partial": "KeyError",
    "test-plugin-gone": "plvo_no_such_module",  # its plug-in failed to import
}
BAD_MATCHERS = [
    "test-plugin-twice",
    "test-plugin-int32",
    "test-plugin-raises",
    "test-plugin-factory",
    "test-plugin-on-feat",
    "test-plugin-partial",
    "test-plugin-gone",
]
BAD_SPECS = ["test_plugins:register_bad", "test_plugins:register_raising", "plvo_no_such_module:register"]


def test_each_failing_plugin_fails_its_row_alone(tiny_clear, tmp_path):
    """Issue 25: a plug-in that raises (register, factory, call, feature), returns int32 or
    many-to-one matches, or does not import, cost the whole leaderboard. Now each is its own
    row's 'failed: reason' in the JSON, Markdown and HTML, the built-in row is ranked exactly
    as without them, and the exit status says a row failed."""
    kw = dict(point_entries=[("orb+lsd-lbd", "ORB + MNN")], line_entries=[], max_pairs=1, progress=False)
    data = lb.leaderboard([tiny_clear], tmp_path / "bad", matchers=BAD_MATCHERS, plugin_specs=BAD_SPECS, **kw)
    failed = {f["label"]: f for f in data["failed"]}
    assert set(failed) == set(BAD_ROWS)
    for label, why in BAD_ROWS.items():
        assert why in failed[label]["reason"], (label, failed[label]["reason"])
    assert failed["raises"]["plugin"][0]["plugin"] == "test_plugins:register_bad"
    assert list(data["points"]["results"]) == ["ORB + MNN"]
    assert [e["label"] for e in data["points"]["entries"]] == ["ORB + MNN"]
    assert lb.exit_status(data) == 1
    ref = lb.leaderboard([tiny_clear], tmp_path / "ref", **kw)
    assert lb.exit_status(ref) == 0 and ref["failed"] == []
    assert (
        data["points"]["results"]["ORB + MNN"]["clear"]["counts"]
        == ref["points"]["results"]["ORB + MNN"]["clear"]["counts"]
    )
    on_disk = json.loads((tmp_path / "bad" / "leaderboard.json").read_text())
    assert on_disk["failed"] == data["failed"]
    md = (tmp_path / "bad" / "leaderboard.md").read_text()
    html = (tmp_path / "bad" / "leaderboard.html").read_text()
    for label in BAD_ROWS:
        assert f"| {label} |" in md
    assert md.count("| failed: ") == len(BAD_ROWS) and html.count("<td>failed: ") == len(BAD_ROWS)
    assert "ZeroDivisionError: matcher bug" in html


def test_a_failing_plugin_on_the_cli_exits_1_without_a_traceback(tiny_clear, tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), str(ROOT)])}
    args = ["leaderboard", str(tiny_clear), "--methods", "orb+lsd-lbd", "--max-pairs", "1", "--no-progress"]
    args += ["--out", str(tmp_path / "o"), "--plugin", "test_plugins:register_bad", "--matcher", "test-plugin-raises"]
    r = subprocess.run(CLI + args, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and "ZeroDivisionError: matcher bug" in r.stderr
    data = json.loads((tmp_path / "o" / "leaderboard.json").read_text())
    assert [f["label"] for f in data["failed"]] == ["raises"] and "ORB + MNN" in data["points"]["results"]


def test_check_functions_name_what_was_expected():
    kp = Keypoints(np.zeros((3, 2), np.float32), np.zeros(3, np.float32), np.zeros((3, 32), np.uint8), "binary")
    plugins.check_keypoints(kp, "p")
    with pytest.raises(plugins.PluginError, match=r"Keypoints.desc: expected \(3, D\)"):
        plugins.check_keypoints(Keypoints(kp.xy, kp.scores, np.zeros((2, 32), np.uint8), "binary"), "p")
    with pytest.raises(plugins.PluginError, match="uint8"):
        plugins.check_keypoints(Keypoints(kp.xy, kp.scores, np.zeros((3, 32), np.float32), "binary"), "p")
    with pytest.raises(plugins.PluginError, match=r"\(L, 4\)"):
        plugins.check_lines(Lines(np.zeros((2, 3), np.float32)), "p", described=False)
    with pytest.raises(plugins.PluginError, match="outside"):
        plugins.check_matches(Matches(np.array([[0, 5]]), np.ones(1, np.float32)), 3, 3, "p")
    with pytest.raises(plugins.PluginError, match="expected Matches"):
        plugins.check_matches([[0, 0]], 3, 3, "p")
    with pytest.raises(plugins.PluginError, match="expected int64"):
        plugins.check_matches(Matches(np.array([[0, 1]], np.int32), np.ones(1, np.float32)), 3, 3, "p")


def test_names_labels_and_specs_are_checked():
    api = plugins.PluginAPI(plugins.Provenance("hostile", "hostile:register"))
    for bad in ("../evil", "a/b", "", ".hidden", "x" * 65):
        with pytest.raises(plugins.PluginError, match="letters, digits"):
            api.point_matcher(bad, _Twice)
    with pytest.raises(plugins.PluginError, match="label"):
        api.point_matcher("test-plugin-label", _Twice, label="two\nlines")
    with pytest.raises(plugins.PluginError, match="already registered .built in."):
        api.point_matcher("mnn", _Twice)
    with pytest.raises(plugins.PluginError, match="callable factory"):
        api.line_matcher("test-plugin-notcallable", 3)
    with pytest.raises(plugins.PluginError, match="unknown key"):
        api.method("test-plugin-method", point_feature="orb", point_matcher="mnn", mode="points", weights="x")
    for spec, msg in (
        ("nocolon", "expected 'module:object'"),
        ("plvo_no_such_mod:x", "cannot import"),
        ("plvo_bench:no_such_object", "has no attribute"),
        ("plvo_bench:__version__", "callable"),
    ):
        with pytest.raises(plugins.PluginError, match=msg):
            plugins.load_plugin(spec)


class _Payload:
    """Unpickling this runs code (writes a file): what a hostile weights file would do."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (Path(self.marker), "pwned"))


def test_weights_load_without_running_code(tmp_path):
    torch = pytest.importorskip("torch")
    marker = tmp_path / "marker"
    evil = tmp_path / "evil.pt"
    torch.save({"model": _Payload(str(marker))}, evil)
    with pytest.raises(plugins.PlvoError, match="weights_only=True"):
        plugins.load_weights(evil)
    assert not marker.exists()
    good = tmp_path / "good.pt"
    torch.save({"model": {"w": torch.ones(2)}, "config": {"radius_px": 40.0}}, good)
    assert plugins.load_weights(good)["config"] == {"radius_px": 40.0}


def test_example_matchers_on_synthetic_motion():
    """The example's matchers recover a known 3 px shift (the plug-in is real, not a stub)."""
    sys.path.insert(0, str(EXAMPLE))
    try:
        import plvo_example_plugin as ex
    finally:
        sys.path.remove(str(EXAMPLE))
    rng = np.random.default_rng(0)
    seg = rng.uniform(0, 300, (40, 4)).astype(np.float32)
    seg = seg[np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) > 30]
    perm = rng.permutation(len(seg))
    moved = (seg + np.float32(3.0))[perm]
    m = ex.GeometricLineNN()(Lines(seg), Lines(moved))
    assert len(m) >= 0.9 * len(seg) and np.all(perm[m.idx[:, 1]] == m.idx[:, 0])
    xy = rng.uniform(0, 200, (60, 2)).astype(np.float32)
    desc = rng.integers(0, 256, (60, 32), dtype=np.uint8)
    p = rng.permutation(60)
    k0 = Keypoints(xy, np.ones(60, np.float32), desc, "binary")
    k1 = Keypoints(xy[p] + np.float32(2.0), np.ones(60, np.float32), desc[p], "binary")
    m = ex.SpatialMNN()(k0, k1)
    plugins.check_matches(m, 60, 60, "example")
    assert len(m) == 60 and np.all(p[m.idx[:, 1]] == m.idx[:, 0])
    far = Keypoints(xy + np.float32(100.0), k1.scores, desc, "binary")  # true partners beyond the radius
    m = ex.SpatialMNN(radius_px=40.0)(k0, far)
    assert not np.any(m.idx[:, 0] == m.idx[:, 1])
