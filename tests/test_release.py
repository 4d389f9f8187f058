"""Frozen dataset releases: split by world, described, checksummed, read-only, and verifiable
after being copied elsewhere (a flipped byte, a lost or an added file each named on one line)."""

from __future__ import annotations

import json
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

from plvo_bench.dataset.release import (
    CARD,
    RELEASE_JSON,
    SUMS,
    ReleaseError,
    assign_splits,
    parse_fractions,
    verify_release,
    write_release,
)
from plvo_bench.provenance import git_state

ROOT = Path(__file__).resolve().parents[1]
WORLDS = (11, 12, 13)


@pytest.fixture(scope="module")
def renders(tmp_path_factory) -> Path:
    """scenarios/tiny.toml as three worlds (seeds 11-13), 2 frames; world 11 also in fog."""
    from plvo_bench.jobs.render import render_scenario

    root = tmp_path_factory.mktemp("release_src")
    text = (ROOT / "scenarios" / "tiny.toml").read_text()
    for seed in WORLDS:
        toml = root / f"tiny{seed}.toml"
        toml.write_text(text.replace('name = "tiny"', f'name = "tiny{seed}"').replace("seed = 11", f"seed = {seed}"))
        conds = ["clear", "fog"] if seed == 11 else ["clear"]
        render_scenario(toml, root / "out", conditions=conds, frames=2, progress=False, cache_dir=root / ".cache")
    return root / "out"


@pytest.fixture(scope="module")
def release(renders, tmp_path_factory) -> Path:
    return write_release([renders], tmp_path_factory.mktemp("rel") / "plvo-tiny", "1.0.0", seed=3)


def _json(rel: Path) -> dict:
    return json.loads((rel / RELEASE_JSON).read_text())


def test_release_splits_by_world_and_describes_itself(release, renders):
    r = _json(release)
    assert r["version"] == "1.0.0" and r["name"] == "plvo-tiny" and r["licence"] == "CC-BY-4.0"
    assert r["generated_by"]["commit"] == git_state()["commit"]  # the commit that wrote it
    # each of the 3 worlds in its own split (0.6/0.2/0.2 of 3 worlds, at least one per split)
    assert sorted(w["seed"] for w in r["worlds"]) == list(WORLDS)
    assert sorted(w["split"] for w in r["worlds"]) == ["test", "train", "val"]
    split_of = {w["seed"]: w["split"] for w in r["worlds"]}
    for s in r["sequences"]:  # every sequence lies in its world's split, frames as rendered
        assert s["split"] == split_of[s["world"]] and s["path"].startswith(f"data/{s['split']}/")
        man = json.loads((release / s["path"] / "manifest.json").read_text())
        assert man["frame_count"] == s["frames"] == 2 and man["condition"] == s["condition"]
        src = renders / s["drive"] / s["condition"] / "manifest.json"
        assert (release / s["path"] / "manifest.json").read_bytes() == src.read_bytes()
    assert {s["condition"] for s in r["sequences"] if s["world"] == 11} == {"clear", "fog"}
    assert r["conditions"]["clear"]["sequences"] == 3 and r["conditions"]["fog"]["frames"] == 2
    assert r["conditions"]["fog"]["params"]["visibility_m"] == 40.0
    assert sum(v["frames"] for v in r["splits"].values()) == 8
    classes = set()
    for s in r["sequences"]:
        inst = json.loads((release / s["path"] / "instances.json").read_text())
        classes |= {v["semantic"] for v in inst.values()}
    assert r["gt"]["classes"] == sorted(classes) and "road" in classes
    assert {"depth", "lines", "instance", "poses_left.tum"} <= set(r["gt"]["files"]) | set(r["formats"])
    card = (release / CARD).read_text()
    assert "plvo-tiny 1.0.0" in card and "CC-BY-4.0" in card and "| fog | 1 | 2 |" in card
    assert r["generated_by"]["commit"] in card


def test_release_is_read_only_and_sha256sum_checks_it(release):
    files = [p for p in release.rglob("*") if p.is_file()]
    assert files and all(p.stat().st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH) == 0 for p in files)
    listed = (release / SUMS).read_text().splitlines()
    assert len(listed) == len(files) - 1  # every file but SHA256SUMS itself
    if shutil.which("sha256sum"):  # the independent check a reader of the paper would run
        proc = subprocess.run(["sha256sum", "--quiet", "-c", SUMS], cwd=release, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr


def _copy(release: Path, dst: Path) -> Path:
    shutil.copytree(release, dst)
    for p in [dst, *dst.rglob("*")]:
        p.chmod(p.stat().st_mode | stat.S_IWUSR)  # the copy is ours to damage
    return dst


def test_a_copy_verifies_and_each_damage_is_named(release, tmp_path):
    copy = _copy(release, tmp_path / "elsewhere" / "plvo-tiny")
    ok = verify_release(copy)
    assert ok.ok and ok.checked == len((copy / SUMS).read_text().splitlines())
    png = sorted(copy.glob("data/*/*/clear/left/000001.png"))[0]
    data = bytearray(png.read_bytes())
    data[len(data) // 2] ^= 0x01  # one bit of one byte
    png.write_bytes(bytes(data))
    gone = sorted(copy.glob("data/*/*/fog/depth/left/000000.npz"))[0]
    gone.unlink()
    (copy / "notes.txt").write_text("added later\n")
    bad = verify_release(copy)
    assert not bad.ok
    assert bad.mismatched == [png.relative_to(copy).as_posix()]
    assert bad.missing == [gone.relative_to(copy).as_posix()] and bad.extra == ["notes.txt"]
    lines = bad.lines()
    assert f"{png}: checksum mismatch" in lines and f"{gone}: missing (listed in {SUMS})" in lines
    assert lines[-1].endswith("FAILED (3 problem(s))")


def test_cli_verify_exit_codes(release, tmp_path, capsys):
    import argparse

    from plvo_bench.harness.release import register  # the argparse layer itself

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["release", "verify", str(release)])
    assert args.func(args) == 0
    copy = _copy(release, tmp_path / "c")
    (copy / RELEASE_JSON).write_text((copy / RELEASE_JSON).read_text().replace("1.0.0", "1.0.1"))
    args = parser.parse_args(["release", "verify", str(copy)])
    assert args.func(args) == 2
    assert f"{copy / RELEASE_JSON}: checksum mismatch" in capsys.readouterr().out


def test_splits_rules():
    assert assign_splits([13, 11, 12], {"test": [11], "train": [12, 13]}) == {11: "test", 12: "train", 13: "train"}
    a = assign_splits(range(10), {"train": 0.6, "val": 0.2, "test": 0.2}, seed=1)
    assert sorted(a.values()).count("train") == 6 and list(a.values()).count("test") == 2
    assert a == assign_splits(range(10), parse_fractions(["train=0.6", "val=0.2", "test=0.2"]), seed=1)
    assert a != assign_splits(range(10), None, seed=2)  # the seed decides which worlds go where
    with pytest.raises(ReleaseError, match="cannot fill the splits"):
        assign_splits([11, 12], None)
    with pytest.raises(ReleaseError, match="sum to 0.9"):
        assign_splits([11, 12, 13], {"train": 0.7, "test": 0.2})
    with pytest.raises(ReleaseError, match=r"worlds \[13\] are in no split"):
        assign_splits([11, 12, 13], {"test": [11], "train": [12]})
    with pytest.raises(ReleaseError, match="expected keys among"):
        assign_splits([11], {"eval": 1.0})


def test_release_refuses_to_overwrite_and_bad_names(release, renders, tmp_path):
    with pytest.raises(ReleaseError, match="never overwritten"):
        write_release([renders], release, "1.0.0")
    with pytest.raises(ReleaseError, match="version: expected"):
        write_release([renders], tmp_path / "x", "1.0\n")
    assert not (tmp_path / "x").exists()
