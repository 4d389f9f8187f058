"""Dataset format: round trip, evo compatibility, checksums, clear errors, atomic resume."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plvo_bench.conventions import Intrinsics, StereoRig, look_at
from plvo_bench.dataset import FrameData, Sequence, SequenceLayout, SequenceWriter, formats, link_or_copy
from plvo_bench.dataset.layout import is_tmp
from plvo_bench.errors import DatasetError
from plvo_bench.gt import Lines2D
from plvo_bench.world.types import LineSet

W, H, N = 32, 24, 3
RIG = StereoRig(Intrinsics.from_fov(W, H, 80.0), 0.54)


def _poses(n=N, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        eye = np.array([i * 0.8, 0.1 * i, 1.5]) + rng.normal(0, 0.01, 3)
        out.append(look_at(eye, eye + [1.0, rng.normal(0, 0.2), rng.normal(0, 0.05)]))
    return np.array(out)


def _lines(rng, n):
    return Lines2D(
        rng.uniform(0, W, (n, 4)).astype(np.float32),
        rng.integers(0, 100, n),
        rng.integers(1, 5, n),
        rng.normal(size=(n, 2, 3)),
        rng.uniform(0, 1, (n, 2)),
    )


def _frame(i):
    rng = np.random.default_rng(100 + i)
    inst = rng.integers(0, 5, (H, W)).astype(np.uint16)
    inst[0, 0] = 40000  # beyond int16: the PNG must really be 16 bit
    depth = rng.uniform(1, 50, (H, W)).astype(np.float32)
    depth[inst == 0] = 0
    return FrameData(
        left=rng.integers(0, 256, (H, W), dtype=np.uint8),
        right=rng.integers(0, 256, (H, W), dtype=np.uint8),
        depth_left=depth,
        depth_right=depth[:, ::-1].copy(),
        instance_left=inst,
        instance_right=inst[::-1].copy(),
        lines_left=_lines(rng, 7),
        lines_right=_lines(rng, 0),
        rgb_left=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        rgb_right=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
    )


INSTANCES = {
    1: {"name": "road", "semantic": "road", "dynamic": False, "actor": None},
    3: {"name": "car0", "semantic": "car", "dynamic": True, "actor": "car0"},
    40000: {"name": "ped", "semantic": "pedestrian", "dynamic": True, "actor": "ped0"},
}


def _lines3d():
    rng = np.random.default_rng(7)
    return LineSet(np.arange(5), rng.normal(size=(5, 2, 3)), rng.normal(size=(5, 2, 3)), np.array([1, 1, 3, 3, 40000]))


def _actor_poses():
    P = {name: np.tile(np.eye(4), (N, 1, 1)) for name in ("car0", "ped0")}
    P["car0"][:, 0, 3] = np.arange(N) * 2.0
    return P


def _write(root, condition="clear", frames=range(N), with_rgb=True, finalize=True):
    w = SequenceWriter(root, "seq", condition, with_rgb=with_rgb)
    w.write_static(
        RIG, np.arange(N) * 0.1, _poses(), lines3d=_lines3d(), instances=INSTANCES, actor_poses=_actor_poses()
    )
    for i in frames:
        w.write_frame(i, _frame(i))
    if finalize:
        w.finalize({"scenario": {"name": "t"}, "seeds": {"world": np.int64(3)}, "mitsuba_variant": "llvm_ad_rgb"})
    return w


def test_round_trip_is_bit_exact(tmp_path):
    w = _write(tmp_path)
    seq = Sequence.open(w.layout.dir)
    assert len(seq) == N and seq.intrinsics == RIG.intrinsics and seq.rig.baseline == 0.54
    np.testing.assert_allclose(seq.poses_left, _poses(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(seq.poses_right, _poses() @ RIG.T_left_right, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(seq.timestamps, np.arange(N) * 0.1)
    for i in range(N):
        f, src = seq.frame(i), _frame(i)
        for name in ("left", "right", "depth_left", "depth_right", "instance_left", "instance_right"):
            a, b = getattr(f, name), getattr(src, name)
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(a, b)
        for name in ("lines_left", "lines_right"):
            for fld in Lines2D.FIELDS:
                np.testing.assert_array_equal(getattr(getattr(f, name), fld), getattr(getattr(src, name), fld))
        np.testing.assert_array_equal(seq.rgb("left", i), src.rgb_left)
        np.testing.assert_array_equal(f.dynamic_mask_left, np.isin(src.instance_left, [3, 40000]))
        assert f.timestamp == pytest.approx(0.1 * i)
    ls = seq.lines3d
    np.testing.assert_array_equal(ls.endpoints, _lines3d().endpoints)
    # Dynamic lines are stored in object frame and moved by the actor poses.
    at2 = seq.lines3d_at(2)
    np.testing.assert_array_equal(at2.endpoints[:2], ls.endpoints[:2])
    np.testing.assert_allclose(at2.endpoints[2:4], ls.endpoints[2:4] + [4.0, 0, 0])
    assert seq.instances[40000]["semantic"] == "pedestrian"
    m = seq.manifest
    assert m["frame_count"] == N and m["seeds"] == {"world": 3} and m["format_version"] == 1
    assert m["package_versions"]["numpy"] == np.__version__
    assert "left/000002.png" in m["files"] and "rgb/right/000000.png" in m["files"]
    assert seq.verify_checksums() == len(m["files"])


def test_hdr_exr_round_trip(tmp_path):
    img = np.random.default_rng(0).uniform(0, 40, (H, W, 3)).astype(np.float32)
    p = tmp_path / "x.exr"
    formats.write_exr(p, img)
    np.testing.assert_array_equal(formats.read_exr(p), img)
    assert [q.name for q in tmp_path.iterdir()] == ["x.exr"]


def test_evo_reads_our_tum_and_kitti(tmp_path):
    from evo.tools import file_interface

    w = _write(tmp_path, finalize=False, frames=[])
    L = w.layout
    traj = file_interface.read_tum_trajectory_file(str(L.poses_tum("left")))
    np.testing.assert_allclose(np.array(traj.poses_se3), _poses(), atol=1e-9)
    np.testing.assert_allclose(traj.timestamps, np.arange(N) * 0.1, atol=1e-12)
    path = file_interface.read_kitti_poses_file(str(L.poses_kitti("right")))
    np.testing.assert_allclose(np.array(path.poses_se3), _poses() @ RIG.T_left_right, atol=1e-12)
    # And our readers agree with evo's.
    _, P = formats.read_tum(L.poses_tum("right"))
    np.testing.assert_allclose(P, np.array(path.poses_se3), atol=1e-9)
    # calib.txt: P1 has -fx * b in its 4th column.
    calib = formats.read_calib_txt(L.calib_txt)
    np.testing.assert_allclose(calib["P1"][0, 3], -RIG.intrinsics.fx * 0.54)
    np.testing.assert_allclose(calib["P0"][:, :3], RIG.intrinsics.K)


def test_checksum_catches_a_modified_file(tmp_path):
    w = _write(tmp_path)
    seq = Sequence.open(w.layout.dir)
    target = w.layout.depth("right", 1)
    data = bytearray(target.read_bytes())
    data[-10] ^= 0xFF
    target.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="sha256 mismatch") as e:
        seq.verify_checksums()
    assert e.value.path == str(target)


def test_reader_errors_name_the_file(tmp_path):
    w = _write(tmp_path)
    L = w.layout
    seq = Sequence.open(L.dir)
    # Truncated PNG.
    img = L.image("left", 0)
    img.write_bytes(img.read_bytes()[:40])
    with pytest.raises(DatasetError, match="cannot decode PNG") as e:
        seq.frame(0)
    assert e.value.path == str(img)
    # Missing file.
    L.instance("right", 1).unlink()
    with pytest.raises(DatasetError, match="missing file") as e:
        seq.frame(1)
    assert e.value.path == str(L.instance("right", 1))
    # NaN depth.
    d = _frame(2).depth_left
    d[3, 4] = np.nan
    formats.write_npz(L.depth("left", 2), depth=d)
    with pytest.raises(DatasetError, match="NaN depth") as e:
        seq.depth("left", 2)
    assert e.value.path == str(L.depth("left", 2))
    # Truncated npz.
    p = L.lines(2)
    p.write_bytes(p.read_bytes()[:30])
    with pytest.raises(DatasetError, match="cannot read npz") as e:
        seq.lines(2)
    assert e.value.path == str(p)
    # Wrong shape.
    formats.write_npz(L.depth("right", 2), depth=np.ones((H, W + 1), np.float32))
    with pytest.raises(DatasetError, match="expected float32") as e:
        seq.depth("right", 2)
    # Missing static file on open.
    L.poses_tum("right").unlink()
    with pytest.raises(DatasetError, match="missing file") as e:
        Sequence.open(L.dir)
    assert e.value.path == str(L.poses_tum("right"))


def test_interrupted_write_leaves_no_visible_file(tmp_path):
    w = _write(tmp_path, frames=[0, 1], finalize=False)
    assert w.frame_done(0) and w.frame_done(1) and not w.frame_done(2)
    L = w.layout
    # Simulate a crash inside an atomic write: the temporary exists, the replace never ran.
    target = L.image("left", 2)
    with pytest.raises(KeyboardInterrupt):
        with formats.atomic_path(target) as tmp:
            tmp.write_bytes(formats.encode_png(_frame(2).left)[:50])
            raise KeyboardInterrupt
    assert not target.exists() and not list(target.parent.glob(".*"))
    # A hard kill in the middle of a write (no cleanup runs) leaves only a hidden temporary.
    code = (
        "import os, sys; from plvo_bench.dataset import formats\n"
        "with formats.atomic_path(sys.argv[1]) as tmp:\n"
        "    tmp.write_bytes(b'half a png')\n"
        "    os._exit(9)\n"
    )
    rc = subprocess.run([sys.executable, "-c", code, str(target)]).returncode
    assert rc == 9
    (tmp,) = target.parent.glob(".*")
    assert is_tmp(tmp) and not target.exists() and not w.frame_done(2)
    with pytest.raises(DatasetError, match="frame 000002 incomplete"):
        w.finalize()
    # Resume: a new writer removes the stale temporary and completes the frame.
    w2 = SequenceWriter(tmp_path, "seq", "clear", with_rgb=True)
    assert not tmp.exists()
    for i in range(N):
        if not w2.frame_done(i):
            w2.write_frame(i, _frame(i))
    w2.finalize()
    assert Sequence.open(L.dir).verify_checksums() > 0


def test_gt_written_once_and_hard_linked(tmp_path):
    clear = _write(tmp_path, "clear", finalize=False)
    fog = SequenceWriter(tmp_path, "seq", "fog")
    fog.write_static(RIG, np.arange(N) * 0.1, _poses(), instances=INSTANCES, actor_poses=_actor_poses())
    for i in range(N):
        f = _frame(i)
        fog.write_frame(i, FrameData(left=255 - f.left, right=255 - f.right), gt_from=clear.layout)
    fog.finalize()
    a, b = clear.layout.depth("left", 1), fog.layout.depth("left", 1)
    assert os.path.samefile(a, b)
    seq = Sequence.open(fog.layout.dir)
    np.testing.assert_array_equal(seq.frame(1).depth_left, _frame(1).depth_left)
    np.testing.assert_array_equal(seq.frame(1).left, 255 - _frame(1).left)
    # Missing GT without a source is an error, not a silent half frame.
    with pytest.raises(ValueError, match="GT for 'left' missing"):
        fog.write_frame(0, FrameData(left=_frame(0).left, right=_frame(0).right))


def test_link_or_copy_falls_back_to_copy(tmp_path, monkeypatch):
    src = tmp_path / "a.bin"
    src.write_bytes(b"abc")

    def no_link(*_):
        raise OSError("cross-device link")

    monkeypatch.setattr(os, "link", no_link)
    link_or_copy(src, tmp_path / "sub" / "b.bin")
    dst = tmp_path / "sub" / "b.bin"
    assert dst.read_bytes() == b"abc" and not os.path.samefile(src, dst)


def test_writer_rejects_bad_frames(tmp_path):
    w = SequenceWriter(tmp_path, "seq", "clear")
    w.write_static(RIG, np.arange(N) * 0.1, _poses())
    f = _frame(0)
    f.depth_left = f.depth_left.astype(np.float64)
    with pytest.raises(ValueError, match="depth_left"):
        w.write_frame(0, f)
    f = _frame(0)
    f.left = f.left[:, :-1]
    with pytest.raises(ValueError, match="'left'"):
        w.write_frame(0, f)
    assert not w.frame_done(0)


def test_layout_paths():
    L = SequenceLayout.of("/r", "town", "fog")
    assert L.image("left", 7) == Path("/r/town/fog/left/000007.png")
    assert L.depth("right", 12) == Path("/r/town/fog/depth/right/000012.npz")
    assert L.lines(3) == Path("/r/town/fog/lines/000003.npz")
    assert len(L.frame_files(0)) == 7


def test_atomic_writes_give_normal_file_permissions(tmp_path):
    import os
    import stat

    from plvo_bench.atomic import write_text

    write_text(tmp_path / "a.txt", "x")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o666 & ~mask


def test_line_contrast_round_trip_per_condition(tmp_path):
    """Contrast is written per condition next to linked GT, read back aligned, checksummed."""
    clear = SequenceWriter(tmp_path, "seq", "clear", with_line_contrast=True)
    fog = SequenceWriter(tmp_path, "seq", "fog", with_line_contrast=True)
    for w in (clear, fog):
        w.write_static(RIG, np.arange(N) * 0.1, _poses(), instances=INSTANCES, actor_poses=_actor_poses())
    for i in range(N):
        f = _frame(i)
        f.contrast_left = np.linspace(0, 0.9, 7, dtype=np.float32)
        f.contrast_left[3] = np.nan  # not measurable
        f.contrast_right = np.zeros(0, np.float32)
        clear.write_frame(i, f)
        fog.write_frame(
            i,
            FrameData(left=f.left, right=f.right, contrast_left=f.contrast_left * 0.5, contrast_right=f.contrast_right),
            gt_from=clear.layout,
        )
    assert not fog.frame_done(N)
    m = fog.finalize()
    assert "line_contrast/000001.npz" in m["files"] and "line_contrast" in m["optional_outputs"]
    assert not os.path.samefile(clear.layout.line_contrast(1), fog.layout.line_contrast(1))
    seq = Sequence.open(fog.layout.dir)
    cl, cr = seq.line_contrast(1)
    assert cl.dtype == np.float32 and cl.shape == (7,) and cr.shape == (0,)
    expect = np.linspace(0, 0.9, 7, dtype=np.float32) * 0.5
    expect[3] = np.nan  # NaN kept where it was
    np.testing.assert_array_equal(cl, expect)
    np.testing.assert_array_equal(seq.frame(2).contrast_left, cl)
    assert seq.verify_checksums() == len(m["files"])


def test_line_contrast_absent_or_misaligned(tmp_path):
    w = _write(tmp_path)
    seq = Sequence.open(w.layout.dir)
    assert seq.line_contrast(0) is None and seq.frame(0).contrast_left is None
    formats.write_npz(w.layout.line_contrast(0), left=np.zeros(6, np.float32), right=np.zeros(0, np.float32))
    with pytest.raises(DatasetError, match=r"line_contrast/000000.npz.*'left'.*\(7,\)"):
        seq.line_contrast(0)
    f = _frame(0)
    f.contrast_left, f.contrast_right = np.zeros(7, np.float32), np.zeros(1, np.float32)
    with pytest.raises(ValueError, match="contrast_right"):
        w.write_frame(0, f)
    bad = SequenceWriter(tmp_path, "seq", "night", with_line_contrast=True)
    bad.write_static(RIG, np.arange(N) * 0.1, _poses())
    with pytest.raises(ValueError, match="expects contrast_left"):
        bad.write_frame(0, _frame(0))
