"""An interrupted render leaves a condition folder without a manifest: commands that expand a
dataset root (preview, leaderboard, the main job's stages) leave it out instead of failing on
its missing frames; asked for by name, it is one clear line."""

from __future__ import annotations

import shutil

import pytest

from plvo_bench import cli
from plvo_bench.dataset.layout import MANIFEST, is_unfinished
from plvo_bench.dataset.reader import find_sequences
from plvo_bench.viz.preview import condition_dirs, make_preview


@pytest.fixture
def interrupted(tiny_root, tmp_path):
    """tiny_root copied, its night render cut after frame 0 (no manifest, frames missing)."""
    root = tmp_path / "data"
    shutil.copytree(tiny_root / "tiny", root / "tiny")
    night = root / "tiny" / "night"
    (night / MANIFEST).unlink()
    for p in night.rglob("000001.*"):
        p.unlink()
    assert is_unfinished(night) and not is_unfinished(root / "tiny" / "clear")
    return root


def test_root_expansion_leaves_an_unfinished_render_out(interrupted):
    found = {p.name for p in find_sequences([interrupted / "tiny"])}
    assert found == {"clear", "fog", "night_unlit", "glare", "fog_night"}
    order = ["clear", "fog", "night_unlit", "glare", "fog_night"]  # viz.preview.CONDITION_ORDER
    assert [d.name for d in condition_dirs(interrupted / "tiny")] == order


def test_preview_of_the_other_conditions_works(interrupted, tmp_path):
    out = make_preview(interrupted / "tiny", tmp_path / "p.png", conditions=["clear", "fog"])
    assert out.is_file()
    assert cli.main(["preview", str(interrupted / "tiny"), "--out", str(tmp_path / "q.png")]) == 0


def test_preview_tiles_of_tiny_renders_are_upscaled(tiny_root, tmp_path):
    import cv2

    make_preview(tiny_root / "tiny", tmp_path / "p.png", conditions=["clear"])
    sheet = cv2.imread(str(tmp_path / "p.png"))
    assert sheet.shape[1] >= 2 * 480  # two tiles of at least 480 px from 96 px frames


def test_an_in_place_edit_keeping_size_mtime_and_inode_is_seen(tiny_root, tmp_path):
    """Issue 24: such an edit passed run / nightly; only a full checksum pass saw it."""
    import os

    from plvo_bench.dataset.reader import Sequence, verify_sequence
    from plvo_bench.errors import DatasetError

    seq_dir = tmp_path / "clear"
    shutil.copytree(tiny_root / "tiny" / "clear", seq_dir)
    assert verify_sequence(Sequence.open(seq_dir)) > 0  # hashes once, caches the stat key
    img = seq_dir / "left" / "000001.png"
    st = img.stat()
    data = bytearray(img.read_bytes())
    data[-20] ^= 0xFF  # same size
    with open(img, "r+b") as fh:  # same inode
        fh.write(data)
    os.utime(img, ns=(st.st_atime_ns, st.st_mtime_ns))  # same mtime
    assert (img.stat().st_size, img.stat().st_mtime_ns, img.stat().st_ino) == (st.st_size, st.st_mtime_ns, st.st_ino)
    with pytest.raises(DatasetError, match="000001.png"):
        verify_sequence(Sequence.open(seq_dir))
