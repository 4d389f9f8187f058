"""Hostile and broken input (issue 9): one-line PlvoErrors instead of tracebacks, no writes
outside --out, no silent runs on corrupt data, no code run from a weights file."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plvo_bench import cli, paths
from plvo_bench.dataset.reader import VERIFY_CACHE, Sequence, verify_sequence
from plvo_bench.errors import DatasetError, PlvoError, ScenarioError
from plvo_bench.fingerprint import fingerprint
from plvo_bench.runs import runner as hr
from plvo_bench.scenario import load_scenario
from plvo_bench.vo.records import save_record
from plvo_bench.vo.types import FrameRecord, VOResult

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "scenarios" / "tiny.toml"


def _scenario(tmp_path: Path, body: bytes | str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_bytes(body if isinstance(body, bytes) else body.encode())
    return p


def _error(path: Path) -> ScenarioError:
    with pytest.raises(ScenarioError) as ei:
        load_scenario(path)
    msg = str(ei.value)
    assert str(path) in msg and "\n" not in msg and len(msg) < 600
    return ei.value


# ----------------------------------------------------------------------------- TOML reading


@pytest.mark.parametrize(
    "body, key",
    [
        (b'[scenario]\nname = "caf\xe9"\n', "<encoding>"),  # Latin-1 byte: not UTF-8
        (b"\xff", "<encoding>"),
        ("[scenario]\nx = " + "[" * 600 + "]" * 600 + "\n", "<syntax>"),
        ("[scenario]\nx = " + "{a = " * 600 + "1" + "}" * 600 + "\n", "<syntax>"),
        ("[scenario]\nseed = " + "9" * 5000 + "\n", "<syntax>"),
    ],
)
def test_unreadable_toml_is_one_scenario_error(tmp_path, body, key):
    assert _error(_scenario(tmp_path, body)).key == key


def test_oversized_toml_is_refused(tmp_path):
    e = _error(_scenario(tmp_path, "# pad\n" * 200_000))
    assert e.key == "<file>" and "at most" in e.expected


def test_recipe_loader_shares_the_guarded_reader(tmp_path):
    from plvo_bench.world.assets import load_recipe

    with pytest.raises(ScenarioError, match="<encoding>"):
        load_recipe(_scenario(tmp_path, b"[materials.x]\ncolor = \xfe\n", "r.toml"))


def test_error_message_stays_one_short_line(tmp_path):
    e = _error(_scenario(tmp_path, '[scenario]\nname = "' + "a" * 100_000 + '"\n'))
    assert e.key == "scenario.name" and "100002 characters" in str(e)


# ----------------------------------------------------------------------------- ranges


@pytest.mark.parametrize(
    "body, key",
    [
        ("[world]\nblock_size_m = nan\n", "world.block_size_m"),
        ("[world]\nblock_size_m = 1e9\n", "world.block_size_m"),
        ("[world]\nblocks_x = 8192\n", "world.blocks_x"),
        ("[world]\nblocks_y = 100000\n", "world.blocks_y"),
        ("[world]\nfloors_max = 1000000000\n", "world.floors_max"),
        ("[world]\nlamp_spacing_m = 0\n", "world.lamp_spacing_m"),
        ("[world]\nlamp_spacing_m = inf\n", "world.lamp_spacing_m"),
        ("[world]\nwindow_facade_ratio = -0.1\n", "world.window_facade_ratio"),
        ("[world]\nparked_cars = -1\n", "world.parked_cars"),
        # each value in range, the town too big together
        ("[world]\nblocks_x = 16\nblocks_y = 16\nblock_size_m = 300.0\n", "world.blocks_x"),
        (
            "[world]\nblocks_x = 16\nblocks_y = 16\nblock_size_m = 10.0\nlamp_spacing_m = 5.0\nfloors_max = 2\n",
            "world.lamp_spacing_m",
        ),
        ("[drive]\nfps = inf\n", "drive.fps"),
        ("[drive]\nfps = nan\n", "drive.fps"),
        ("[drive]\nframes = 10000000\n", "drive.frames"),
        ("[drive]\nframes = 36000\nfps = 1.0\n", "drive.frames"),  # a 10-hour drive
        ("[drive]\nstop_duration_s = -1.0\n", "drive.stop_duration_s"),
        ("[drive]\nstart_frame = -5\n", "drive.start_frame"),
        ("[camera]\nmount_height_m = -1.0\n", "camera.mount_height_m"),
        ("[camera]\npitch_deg = nan\n", "camera.pitch_deg"),
        ("[camera]\nhfov_deg = nan\n", "camera.hfov_deg"),
        ("[scenario]\nseed = -1\n", "scenario.seed"),
        ("[scenario]\nseed = 9223372036854775808\n", "scenario.seed"),
    ],
)
def test_out_of_range_values_name_their_key(tmp_path, body, key):
    assert _error(_scenario(tmp_path, body)).key == key


def test_range_edges_are_accepted(tmp_path):
    s = load_scenario(
        _scenario(
            tmp_path,
            "[world]\nblocks_x = 1\nsidewalk_width_m = 0.0\nlamp_spacing_m = 500.0\n"
            "[drive]\nframes = 2\nfps = 120.0\n[camera]\npitch_deg = -60.0\n",
        )
    )
    assert (s.world.blocks_x, s.drive.fps, s.camera.pitch_deg) == (1, 120.0, -60.0)


# ----------------------------------------------------------------------------- names and paths


@pytest.mark.parametrize(
    "name", ["../escaped_by_name", "/tmp/abs", "a/b", ".", "..", "", "x y", "caf\u00e9", "a\\b", "n" * 129]
)
def test_scenario_names_that_are_not_one_path_component_are_refused(tmp_path, name):
    e = _error(_scenario(tmp_path, f"[scenario]\nname = {json.dumps(name)}\n"))
    assert e.key == "scenario.name" and "letters, digits" in e.expected


@pytest.mark.parametrize("cond", ["../up", "a/b", "..", "/abs"])
def test_condition_names_that_are_paths_are_refused(tmp_path, cond):
    e = _error(_scenario(tmp_path, f'[conditions.{json.dumps(cond)}]\nkind = "clear"\n'))
    assert e.key == f"conditions.{cond}"


def test_safe_names_pass():
    assert all(paths.is_safe_name(n) for n in ("tiny", "train_a", "v1.2-b", "..a", "a.."))


def test_ensure_under_follows_symlinks(tmp_path):
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    assert paths.ensure_under(out, out / "tiny" / "clear") == (out / "tiny" / "clear").resolve()
    (out / "tiny").symlink_to(elsewhere)
    with pytest.raises(paths.OutputError, match="outside the output folder"):
        paths.ensure_under(out, out / "tiny" / "clear")
    with pytest.raises(paths.OutputError):
        paths.ensure_under(out, out / ".." / "x")


def test_render_refuses_a_symlinked_sequence_folder_before_work(tmp_path, capsys):
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    (out / "tiny").symlink_to(elsewhere)
    assert cli.main(["render", str(TINY), "--out", str(out), "--frames", "2"]) == 2
    assert "outside" in capsys.readouterr().err  # the shared check (paths.check_contained) names the link
    assert list(elsewhere.iterdir()) == []


@pytest.mark.parametrize("make", ["file", "devnull", "proc"])
def test_unwritable_out_fails_in_one_line_before_work(tmp_path, capsys, make):
    out = {"file": tmp_path / "f", "devnull": Path("/dev/null"), "proc": Path("/proc/plvo/out")}[make]
    if make == "file":
        out.write_text("x")
    for argv in (
        ["render", str(TINY), "--out", str(out)],
        ["leaderboard", str(tmp_path), "--out", str(out)],
        ["report", str(tmp_path), "--out", str(out)],
        ["run", "orb", str(tmp_path), "--out", str(out)],
        ["export-sold2", str(tmp_path), "--out", str(out)],
        ["preview", str(tmp_path), "--out", str(out)],
    ):
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"plvo-bench {argv[0]}: error:") and "\n" not in err, err
    assert not (tmp_path / "tiny").exists()


def test_os_error_inside_a_command_is_one_line(monkeypatch, capsys):
    def boom(*_):
        raise PermissionError(13, "Permission denied", "/root/out/x.json")

    from plvo_bench.harness import run as run_cli

    monkeypatch.setattr(run_cli, "_methods_text", boom)
    assert cli.main(["methods"]) == 2
    assert capsys.readouterr().err.strip() == "plvo-bench methods: error: /root/out/x.json: Permission denied"


def test_preview_unknown_suffix_is_refused(tmp_path, capsys):
    assert cli.main(["preview", str(tmp_path), "--out", str(tmp_path / "p.xyz")]) == 2
    assert "unknown image type" in capsys.readouterr().err


# ----------------------------------------------------------------------------- weights


class _Evil:
    def __reduce__(self):
        return (os.system, ("touch PWNED",))


def test_weights_load_without_running_code(tmp_path, monkeypatch):
    torch = pytest.importorskip("torch")
    from plvo_bench.learned.checkpoint import SHIPPED, load_torch_file, read_checkpoint
    from plvo_bench.learned.dense import FeatureError

    monkeypatch.chdir(tmp_path)
    bad = tmp_path / "evil.pt"
    torch.save({"model": {}, "x": _Evil()}, bad)
    with pytest.raises(FeatureError, match="weights_only"):
        read_checkpoint(bad)
    assert not (tmp_path / "PWNED").exists()
    with open(tmp_path / "plain.pt", "wb") as fh:
        pickle.dump([1, 2], fh, protocol=2)
    with pytest.raises(FeatureError):
        load_torch_file(tmp_path / "plain.pt")
    for name in ("point_gnn", "line_gnn"):
        st = read_checkpoint(SHIPPED, name)
        assert st["net"] and all(isinstance(v, torch.Tensor) for v in st["model"].values())


# ----------------------------------------------------------------------------- datasets


@pytest.fixture()
def seq_dir(tmp_path) -> Path:
    from test_dataset import _write

    return _write(tmp_path / "data").layout.dir


def _corrupt_json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj))


def test_manifest_and_instances_that_are_not_objects(seq_dir):
    _corrupt_json(seq_dir / "manifest.json", [1, 2])
    with pytest.raises(DatasetError, match="manifest.json.*JSON object"):
        Sequence.open(seq_dir).verify_checksums()
    _corrupt_json(seq_dir / "instances.json", [1, 2])
    with pytest.raises(DatasetError, match="instances.json"):
        Sequence.open(seq_dir)


def test_non_utf8_poses(seq_dir):
    p = seq_dir / "poses_left.tum"
    p.write_bytes(p.read_bytes() + b"\xff\n")
    with pytest.raises(DatasetError, match="poses_left.tum.*UTF-8"):
        Sequence.open(seq_dir)


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("fx", float("nan"), "NaN"),
        ("cy", float("inf"), "infinite"),
        ("width", 96.7, "whole number"),
        ("height", "24", "whole number"),
        ("width", 0, "whole number"),
        ("cx", 1e6, "principal point"),
    ],
)
def test_calib_sanity(seq_dir, field, value, match):
    p = seq_dir / "calib.json"
    d = json.loads(p.read_text())
    d["intrinsics"][field] = value
    p.write_text(json.dumps(d))
    with pytest.raises(DatasetError, match=match):
        Sequence.open(seq_dir)


def test_verify_is_cached_by_file_stats(seq_dir, monkeypatch):
    seq = Sequence.open(seq_dir)
    n = verify_sequence(seq)
    assert n > 10 and (seq_dir / VERIFY_CACHE).is_file()
    assert seq.verify_checksums() == n  # the cache is not a file the manifest should list
    calls = []
    monkeypatch.setattr(Sequence, "verify_checksums", lambda self: calls.append(1) or 0)
    assert verify_sequence(Sequence.open(seq_dir)) == n and calls == []  # cache hit: no hashing
    monkeypatch.undo()
    img = seq_dir / "left" / "000001.png"
    img.write_bytes((seq_dir / "left" / "000002.png").read_bytes())  # swapped content, same size
    with pytest.raises(DatasetError, match="000001.png.*sha256"):
        verify_sequence(Sequence.open(seq_dir))


# ----------------------------------------------------------------------------- run / eval


def _gt_runner(calls: list | None = None):
    def run(seq, method, mode, mask, config=None, progress=True):
        if calls is not None:
            calls.append(method)
        recs = [FrameRecord(i, float(t), "ok") for i, t in enumerate(seq.timestamps)]
        return VOResult(method, mode, mask, np.asarray(seq.timestamps), np.asarray(seq.poses_left), recs)

    return run


def test_run_verifies_before_the_vo_and_no_verify_skips(seq_dir, tmp_path):
    calls: list = []
    (seq_dir / "depth" / "left" / "000000.npz").write_bytes(b"\0" * 64)  # all-zero depth file
    with pytest.raises(DatasetError, match="000000.npz"):
        hr.run_method("m", seq_dir, out=tmp_path / "r", runner=_gt_runner(calls), progress=False)
    assert calls == [] and not (tmp_path / "r").exists()
    _corrupt_json(seq_dir / "manifest.json", "garbage")
    with pytest.raises(DatasetError, match="manifest.json"):
        hr.run_method("m", seq_dir, out=tmp_path / "r", runner=_gt_runner(calls), progress=False)
    assert calls == []


def test_garbage_manifest_without_verify_does_not_crash_after_the_vo(seq_dir, tmp_path):
    (seq_dir / "manifest.json").write_bytes(b"\xff\xfe garbage")
    rd = hr.run_method("m", seq_dir, out=tmp_path / "r", runner=_gt_runner(), progress=False, verify=False)
    assert json.loads((rd / "run.json").read_text())["condition"] == "clear"


def test_zero_frame_sequence_is_a_clear_error(seq_dir, tmp_path):
    for name in ("times.txt", "poses_left.tum", "poses_right.tum"):
        (seq_dir / name).write_text("")
    with pytest.raises(PlvoError, match="0 frame"):
        hr.run_method("m", seq_dir, out=tmp_path / "r", runner=_gt_runner(), progress=False, verify=False)
    with pytest.raises(DatasetError, match="0 frames"):
        verify_sequence(Sequence.open(seq_dir))


def test_eval_on_a_shorter_sequence_and_a_changed_one(seq_dir, tmp_path):
    rd = hr.run_method("m", seq_dir, out=tmp_path / "r", runner=_gt_runner(), progress=False)
    run_json = json.loads((rd / "run.json").read_text())
    metrics = json.loads((rd / "metrics.json").read_text())
    assert len(run_json["fingerprint"]["value"]) == 64 and metrics["fingerprint"] == run_json["fingerprint"]
    assert hr.eval_run(rd, progress=False)["trajectory"]["ate"]["rmse"] == pytest.approx(0.0, abs=1e-9)
    # the same files, re-rendered under another scenario: the run no longer describes it
    man = json.loads((seq_dir / "manifest.json").read_text())
    man["scenario"] = {"name": "other"}
    (seq_dir / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(PlvoError, match="changed since this run"):
        hr.eval_run(rd, progress=False)
    hr.eval_run(rd, progress=False, force=True)
    # a record beyond the sequence's end
    FrameRecord(5, 0.5, "ok")
    save_record(rd / "matches" / "000005.npz", FrameRecord(5, 0.5, "ok"))
    with pytest.raises(PlvoError, match="frames up to 5 but its sequence has only 3"):
        hr.eval_run(rd, progress=False, force=True)


def test_resume_refuses_another_configuration_unless_forced(seq_dir, tmp_path):
    rd = hr.run_method("m", seq_dir, out=tmp_path / "r", runner=_gt_runner(), progress=False)
    hr.run_method("m", seq_dir, out=rd, runner=_gt_runner(), progress=False)  # same config: fine
    with pytest.raises(PlvoError, match="another configuration.*method changed.*--force"):
        hr.run_method("m", seq_dir, out=rd, runner=_gt_runner(), progress=False, config={"n": 2})
    hr.run_method("m", seq_dir, out=rd, runner=_gt_runner(), progress=False, config={"n": 2}, force=True)
    meta = json.loads((rd / "run.json").read_text())
    del meta["fingerprint"]  # a run dir from before fingerprints
    (rd / "run.json").write_text(json.dumps(meta))
    with pytest.raises(PlvoError, match="no config fingerprint"):
        hr.run_method("m", seq_dir, out=rd, runner=_gt_runner(), progress=False)


def test_main_job_suite_refuses_a_stale_run(seq_dir, tmp_path, monkeypatch):
    from plvo_bench.jobs import main as mj

    root = seq_dir.parent
    rd = mj._run_dir(root, "clear", "m", "both", "none")
    hr.run_method("m", seq_dir, out=rd, runner=_gt_runner(), progress=False, config={"old": 1})
    with pytest.raises(PlvoError, match="another configuration"):
        mj.run_suite(root, ["clear"], [("m", ("both",), "none")])
    hr.run_method("m", seq_dir, out=rd, runner=_gt_runner(), progress=False, force=True)
    runs, failed = mj.run_suite(root, ["clear"], [("m", ("both",), "none")])
    assert runs == [rd] and failed == []  # same configuration: resumed (skipped), not rerun


# ----------------------------------------------------------------------------- fingerprint


def test_fingerprint_is_canonical():
    a = fingerprint({"x": [1, 2.5, (3, "a")], "y": {"b": None, "a": np.float64(1.0)}, "p": Path("/q")})
    b = fingerprint({"p": "/q", "y": {"a": 1.0, "b": None}, "x": [1, 2.5, [3, "a"]]})
    assert a == b and len(a) == 64
    assert fingerprint({"x": 1}) != fingerprint({"x": 2}) != fingerprint({"x": float("nan")})
    assert fingerprint({"x": float("inf")}) != fingerprint({"x": float("-inf")})
    with pytest.raises(TypeError):
        fingerprint({"x": object()})


def test_fingerprint_is_stable_across_processes():
    code = "from plvo_bench.fingerprint import fingerprint; print(fingerprint({'b': [1, 2], 'a': 'x'}))"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHONHASHSEED": "123"},
    ).stdout.strip()
    assert out == fingerprint({"a": "x", "b": [1, 2]})


@pytest.mark.parametrize(
    "body, key",
    [
        ("[building]\nlot_width_min_m = 0.0\n", "building.lot_width_min_m"),  # looped forever
        ("[road]\ndash_m = nan\n", "road.dash_m"),
        ("[road]\ncurb_width_m = -0.2\n", "road.curb_width_m"),
        ("[car]\nspeed_mps_min = 20.0\nspeed_mps_max = 5.0\n", "car.speed_mps_min"),
        ("[lamp]\nhead_size_m = [0.6, inf, 0.1]\n", "lamp.head_size_m"),
        ("[bridge]\nbay_m = 1e9\n", "bridge.bay_m"),
    ],
)
def test_recipe_style_numbers_have_ranges(tmp_path, body, key):
    from plvo_bench.world.assets import load_recipe

    p = _scenario(tmp_path, _with_overrides((ROOT / "scenes" / "urban.toml").read_text(), body), "r.toml")
    with pytest.raises(ScenarioError) as ei:
        load_recipe(p)
    assert ei.value.key == key and str(p) in str(ei.value)


def _with_overrides(recipe: str, body: str) -> str:
    """The shipped recipe with the keys of ``body`` replaced in their section."""
    import tomllib

    data, extra = tomllib.loads(recipe), tomllib.loads(body)
    for s, t in extra.items():
        data.setdefault(s, {}).update(t)
    from fuzz_cli import to_toml

    return to_toml(data)
