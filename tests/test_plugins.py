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
    r = subprocess.run(
        CLI
        + [
            "leaderboard",
            str(tiny_root / "tiny"),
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
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()[-1]
    assert "--matcher 'no-such'" in err and "spatial-mnn" in err and "orb+lsd-lbd" in err
    assert "plvo_no_such_module" in err


# ----------------------------------------------------------------------------- in process


class _Twice:
    """Matches every keypoint of image 0 to keypoint 0 of image 1: not one-to-one."""

    def __init__(self, **conf):
        pass

    def __call__(self, kp0, kp1, allowed=None, **context):
        n = min(len(kp0), 2)
        return Matches(np.stack([np.arange(n), np.zeros(n, np.int64)], 1).astype(np.int64), np.ones(n, np.float32))


def register_bad(api) -> None:
    api.point_matcher("test-plugin-twice", _Twice, feature="orb", label="twice")


def test_plugin_output_is_checked(tiny_root, tmp_path):
    plugins.load_plugin("test_plugins:register_bad")
    assert plugins.load_plugin("test_plugins:register_bad").plugin == "test_plugins:register_bad"  # no-op twice
    with pytest.raises(plugins.PluginError, match=r"test_plugins:register_bad.*more than once"):
        lb.leaderboard(
            [tiny_root / "tiny" / "clear"],
            tmp_path,
            point_entries=[],
            line_entries=[],
            matchers=["test-plugin-twice"],
            progress=False,
        )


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
