"""ORB-SLAM3 peer method and the ORBvoc.txt-format vocabulary trainer.

The tracking tests drive ORB-SLAM3 (optional GPL extra ``pyorbslam3``) through an exactly
ray-cast synthetic stereo corridor with known poses (textured ground and walls).
"""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from plvo_bench.conventions import Intrinsics, StereoRig, look_at
from plvo_bench.errors import PlvoError
from plvo_bench.vo.orb_vocab import (
    VocabConfig,
    VocabularyError,
    orb_descriptors,
    parse_vocabulary,
    train_vocabulary,
    vocab_info,
)

# ----------------------------------------------------------------------------- synthetic drive


def _texture(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """Random grey rectangles: plenty of FAST corners at every pyramid level."""
    tex = np.full((size, size), 128, np.float32)
    for _ in range(1500):
        x, y = rng.integers(0, size, 2)
        w, h = rng.integers(3, 30, 2)
        tex[y : y + h, x : x + w] = rng.uniform(20, 235)
    return cv2.GaussianBlur(tex, (0, 0), 0.8)


def _render(K: Intrinsics, T_wc: np.ndarray, texs, half_width=4.0, wall_h=8.0, far=60.0, texel=0.05):
    """Exact ray cast of a corridor: ground z=0, walls x=+-half_width, end wall y=far, grey sky."""
    H, W = K.height, K.width
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1)
    d = rays.reshape(-1, 3) @ T_wc[:3, :3].T.astype(np.float32)
    o = T_wc[:3, 3].astype(np.float32)
    # (axis, plane value, texture axes, shade) of ground, left wall, right wall, end wall
    planes = [(2, 0.0, (0, 1), 0.8), (0, -half_width, (1, 2), 1.0), (0, half_width, (1, 2), 0.9), (1, far, (0, 2), 0.7)]
    ts = []
    for ax, val, _, _ in planes:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (val - o[ax]) / d[:, ax]
        p = o + t[:, None] * d
        inside = (
            (t > 1e-6)
            & (p[:, 2] >= -1e-4)
            & (p[:, 2] <= wall_h)
            & (np.abs(p[:, 0]) <= half_width + 1e-4)
            & (p[:, 1] <= far + 1e-4)
        )
        ts.append(np.where(inside, t, np.inf))
    ts = np.stack(ts)
    which = np.argmin(ts, 0)
    t = ts[which, np.arange(len(which))]
    img = np.full(len(d), 200.0, np.float32)  # sky
    for j, ((_, _, (a, b), shade), tex) in enumerate(zip(planes, texs)):
        sel = np.flatnonzero((which == j) & np.isfinite(t))
        p = o + t[sel, None] * d[sel]
        s = tex.shape[0]
        m = len(sel)
        rows = -(-m // 4096) if m else 0  # cv2.remap maps must stay below 32767 columns
        mx, my = (
            np.resize(np.mod(p[:, c] / texel, s).astype(np.float32), rows * 4096).reshape(rows, 4096) for c in (a, b)
        )
        if m:
            img[sel] = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).reshape(-1)[:m] * shade
    return np.clip(img, 0, 255).astype(np.uint8).reshape(H, W)


class SyntheticDrive:
    """Sequence-like: rig, timestamps, poses_left (T_world_left), frame(i).left/.right."""

    def __init__(self, n=40, width=320, height=240, seed=0, step=0.3, baseline=0.3):
        rng = np.random.default_rng(seed)
        self.texs = [_texture(rng) for _ in range(4)]
        self.rig = StereoRig(Intrinsics.from_fov(width, height, 70.0), baseline)
        self.timestamps = np.arange(n) * 0.1
        poses = []
        for i in range(n):  # forward along +y with a gentle weave and yaw
            eye = np.array([0.5 * np.sin(i / 10.0), 2.0 + step * i, 1.5])
            yaw = 0.15 * np.sin(i / 8.0)
            poses.append(look_at(eye, eye + np.array([np.sin(yaw), np.cos(yaw), -0.05])))
        self.poses_left = np.stack(poses)
        self.path = "<synthetic corridor>"
        self._frames: dict = {}

    def frame(self, i):
        if i not in self._frames:  # several tests read the same frames: render once
            T, K = self.poses_left[i], self.rig.intrinsics
            self._frames[i] = SimpleNamespace(
                left=_render(K, T, self.texs), right=_render(K, self.rig.right_pose(T), self.texs)
            )
        return self._frames[i]


@pytest.fixture(scope="module")
def drive():
    return SyntheticDrive()


@pytest.fixture(scope="module")
def vocab(drive, tmp_path_factory):
    d = tmp_path_factory.mktemp("vocab")
    imgs = [drive.frame(i).left for i in range(0, len(drive.timestamps), 5)]
    return train_vocabulary(imgs, k=10, levels=2, seed=0, cache_dir=d / "cache", out_path=d / "voc.txt")


# ----------------------------------------------------------------------------- vocabulary


def test_vocabulary_format_roundtrip(vocab, drive):
    text = vocab.read_text()
    assert not text.endswith("\n"), "ORB-SLAM's loader would read a bogus node"
    assert text.split("\n")[0].split() == ["10", "2", "0", "0"]
    v = parse_vocabulary(vocab)
    k, L = 10, 2
    assert len(v.parents) == sum(k**l for l in range(1, L + 1))  # full tree: 10 + 100 nodes
    depth = np.zeros(len(v.parents) + 1, int)
    for i, p in enumerate(v.parents, start=1):
        depth[i] = depth[p] + 1
    has_child = np.zeros(len(v.parents) + 1, bool)
    has_child[v.parents] = True
    np.testing.assert_array_equal(v.is_leaf, ~has_child[1:])  # leaf flag <=> no children
    assert np.all(depth[1:][v.is_leaf] == L) and v.n_words == k**L
    assert np.all(np.bincount(v.parents) == k)  # every inner node has exactly k children
    # smoothed idf: every word > 0 (ORB-SLAM drops features of weight-0 words), inner nodes 0
    assert np.all(v.weights[v.is_leaf] > 0) and np.all(v.weights[~v.is_leaf] == 0)
    n_img = len(range(0, len(drive.timestamps), 5))
    assert v.weights.max() <= np.log(n_img + 1) + 1e-12
    info = vocab_info(vocab)
    assert info["n_words"] == 100 and info["n_images"] == n_img and "NOT the stock" in info["note"]


def test_vocabulary_deterministic_and_cached(drive, tmp_path):
    imgs = [drive.frame(i).left for i in (0, 20)]
    a = train_vocabulary(imgs, k=4, levels=2, seed=3, cache_dir=tmp_path / "c1")
    b = train_vocabulary(imgs, k=4, levels=2, seed=3, cache_dir=tmp_path / "c2")
    assert a.read_text() == b.read_text()  # same seed -> identical file
    c = train_vocabulary(imgs, k=4, levels=2, seed=4, cache_dir=tmp_path / "c1")
    assert c != a and c.read_text() != a.read_text()  # seed is part of the key and the result
    mtime = a.stat().st_mtime_ns
    assert train_vocabulary(imgs, k=4, levels=2, seed=3, cache_dir=tmp_path / "c1") == a
    assert a.stat().st_mtime_ns == mtime  # cache hit: not rewritten
    v = parse_vocabulary(a)
    assert v.n_words == 16 and len(v.parents) == 20
    # words are real cluster centres: a training descriptor is much nearer its nearest word
    # than a typical word (measured 80 vs 125 bits; random centres would give ~equal)
    desc = np.concatenate([orb_descriptors(im, VocabConfig()) for im in imgs])
    bits = np.unpackbits(desc, axis=1).astype(np.int64)
    words = np.unpackbits(v.descriptors[v.is_leaf], axis=1).astype(np.int64)
    ham = (bits[:, None, :] != words[None, :, :]).sum(-1)
    assert ham.min(1).mean() < 0.8 * ham.mean()


def test_vocabulary_bad_input(tmp_path):
    with pytest.raises(VocabularyError, match=r"k: expected 2\.\.20"):
        train_vocabulary([np.zeros((48, 64), np.uint8)], k=30, cache_dir=tmp_path)
    with pytest.raises(VocabularyError, match="descriptors"):
        train_vocabulary([np.zeros((48, 64), np.uint8)], k=10, cache_dir=tmp_path)
    bad = tmp_path / "bad.txt"
    bad.write_text("10 2 0 0\n0 1 " + " ".join(["0"] * 32) + " 0.5\n")
    with pytest.raises(VocabularyError, match="newline"):
        parse_vocabulary(bad)


# ----------------------------------------------------------------------------- ORB-SLAM3


def test_orbslam3_tracks_synthetic_drive(drive, vocab, tmp_path):
    pytest.importorskip("pyorbslam3")
    from plvo_bench.vo.orbslam3 import run_orbslam3

    res = run_orbslam3(drive, vocab_path=vocab, out_dir=tmp_path, timeout_s=120)
    n = len(drive.timestamps)
    assert res.method == "orbslam3" and res.T_world_left.shape == (n, 4, 4)
    tracked = sum(r.tracked for r in res.records)
    assert tracked >= n - 2, [r.status for r in res.records]
    np.testing.assert_allclose(res.T_world_left[0], drive.poses_left[0], atol=1e-4)
    err = np.linalg.norm(res.T_world_left[:, :3, 3] - drive.poses_left[:, :3, 3], axis=1)
    ate = float(np.sqrt(np.mean(err**2)))
    assert ate < 0.15, f"ATE {ate:.3f} m over a {n * 0.3:.0f} m drive"  # measured ~0.07 m
    assert all(r.timings["track"] > 0 for r in res.records)
    assert np.median([r.n_point_inliers for r in res.records]) > 100
    assert "NOT the stock" in res.config["vocab"]["vocabulary"]


def test_orbslam3_bad_settings_clear_error(drive, vocab, tmp_path):
    pytest.importorskip("pyorbslam3")
    from plvo_bench.vo.orbslam3 import run_orbslam3

    short = SimpleNamespace(
        rig=drive.rig, timestamps=drive.timestamps[:3], poses_left=drive.poses_left[:3], frame=drive.frame
    )
    # ORB-SLAM3 ends the child process, not us; its own complaint is in the message
    with pytest.raises(PlvoError, match=r"exit code .*Camera\.fx parameter"):
        run_orbslam3(
            short,
            vocab_path=vocab,
            out_dir=tmp_path,
            timeout_s=60,
            config={"extra_settings": {"Camera.fx": "not-a-number"}},
        )


def test_orbslam3_bad_vocabulary_clear_error(drive, tmp_path):
    pytest.importorskip("pyorbslam3")
    from plvo_bench.vo.orbslam3 import run_orbslam3

    bad = tmp_path / "voc.txt"
    bad.write_text("99 2 0 0")  # k outside ORB-SLAM's accepted 0..20
    short = SimpleNamespace(
        rig=drive.rig, timestamps=drive.timestamps[:3], poses_left=drive.poses_left[:3], frame=drive.frame
    )
    with pytest.raises(PlvoError, match="exit code 255: Vocabulary loading failure") as e:
        run_orbslam3(short, vocab_path=bad, out_dir=tmp_path / "run", timeout_s=60)
    assert str(bad) in str(e.value)


# ----------------------------------------------------------------------------- harness


def _short(drive, n):
    return SimpleNamespace(
        rig=drive.rig, timestamps=drive.timestamps[:n], poses_left=drive.poses_left[:n], frame=drive.frame
    )


def test_method_trains_vocab_and_tracks(drive, tmp_path):
    pytest.importorskip("pyorbslam3")
    from plvo_bench.vo.orbslam3_runner import run_orbslam3_method

    res = run_orbslam3_method(
        _short(drive, 12), tmp_path / "raw", progress=False, vocab={"cache_dir": tmp_path / "cache", "stride": 4}
    )
    assert res.config["vocab"]["source"].startswith("trained from this sequence")
    assert res.config["vocab"]["params"]["n_images"] == 3  # frames 0, 4, 8
    assert sum(r.tracked for r in res.records) >= 11
    assert (tmp_path / "raw" / "orbslam3_settings.yaml").is_file()
    with pytest.raises(PlvoError, match="only mode 'points'"):
        run_orbslam3_method(_short(drive, 3), mode="both")
    with pytest.raises(PlvoError, match="unknown keys"):
        run_orbslam3_method(_short(drive, 3), config={"n_feature": 500})
    from plvo_bench.vo.orbslam3_runner import orbslam3_runner

    with pytest.raises(PlvoError, match="mode 'lines' does not exist"):
        orbslam3_runner(_short(drive, 3), "orbslam3", "lines")


def test_missing_extra_names_install(monkeypatch, drive):
    import importlib.util

    from plvo_bench.vo.orbslam3_runner import run_orbslam3_method

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "pyorbslam3" else real(name, *a))
    with pytest.raises(PlvoError, match=r"pip install 'plvo-bench\[orbslam3\]'"):
        run_orbslam3_method(_short(drive, 3))


def test_orb_vocab_cli_registers(tmp_path):
    import argparse

    from plvo_bench.harness.orbslam import register

    ap = argparse.ArgumentParser()
    register(ap.add_subparsers(dest="command"))
    a = ap.parse_args(
        ["orb-vocab", "seqA", "seqB", "--k", "8", "--levels", "3", "--seed", "7", "--out", str(tmp_path / "v.txt")]
    )
    assert (a.k, a.levels, a.seed, len(a.sequences)) == (8, 3, 7, 2) and callable(a.func)


def test_assemble_fallback_and_new_map_reanchor():
    from plvo_bench.conventions import invert, make_pose
    from plvo_bench.vo.orbslam3 import assemble_result

    n = 16  # constant-velocity GT (0.5 m/frame along x, slow yaw): prediction is exact
    gt = np.stack(
        [
            make_pose(cv2.Rodrigues(np.array([0.0, 0.02 * i, 0.0]))[0], [0.5 * i, 0, 0])
            @ make_pose(np.eye(3), [1.0, 2.0, 3.0])
            for i in range(n)
        ]
    )
    gt = np.stack([gt[0] @ np.linalg.matrix_power(invert(gt[0]) @ gt[1], i) for i in range(n)])
    rel = np.stack([invert(gt[0]) @ g for g in gt])  # ORB-SLAM3 world = first camera
    valid = np.ones(n, bool)
    valid[[6, 7]] = False  # lost for two frames ...
    rel[8:] = np.stack([invert(gt[8]) @ g for g in gt[8:]])  # ... then a new map at frame 8
    track = {
        "pose_valid": valid,
        "pose_wc": rel,
        "state": np.array(["LOST" if not v else "OK" for v in valid]),
        "num_tracked_points": np.full(n, 200),
        "t_track": np.full(n, 0.01),
        "kpts": np.zeros((0, 2), np.float32),
        "kpt_offsets": np.zeros(n + 1, np.int64),
    }
    res = assemble_result(track, np.arange(n) * 0.1, gt[0])
    status = [r.status for r in res.records]
    assert status[0] == "init" and status[6:9] == ["fallback"] * 3 and set(status[9:]) == {"ok"}
    assert res.config["n_reinit"] == 1
    np.testing.assert_allclose(res.T_world_left, gt, atol=1e-9)  # no jump back to the start


def test_long_loss_of_float32_poses_stays_rigid():
    """ORB-SLAM3 lost for 100 frames after two float32 poses (its output type): the
    constant-velocity fallback stays on SO(3) instead of overflowing (fog drives crashed)."""
    from plvo_bench.conventions import make_pose
    from plvo_bench.vo.orbslam3 import assemble_result

    n = 102
    rel = np.stack([np.eye(4)] * n)
    rel[1] = make_pose(cv2.Rodrigues(np.array([0.01, -0.02, 0.03]))[0], [0.1, 0.0, 1.4])
    rel = rel.astype(np.float32)  # ~1e-7 off SO(3), as ORB-SLAM3 hands them over
    valid = np.zeros(n, bool)
    valid[:2] = True
    track = {
        "pose_valid": valid,
        "pose_wc": rel,
        "state": np.array(["OK" if v else "LOST" for v in valid]),
        "num_tracked_points": np.full(n, 200),
        "t_track": np.full(n, 0.01),
        "kpts": np.zeros((0, 2), np.float32),
        "kpt_offsets": np.zeros(n + 1, np.int64),
    }
    T = assemble_result(track, np.arange(n) * 0.1, np.eye(4)).T_world_left
    assert np.all(np.isfinite(T))
    R = T[:, :3, :3]
    assert np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max() < 1e-6
    assert np.all(np.linalg.det(R) > 0.999)
    step = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    np.testing.assert_allclose(step, step[0], rtol=1e-4)  # still a constant velocity


def test_method_on_a_written_sequence_dir(drive, vocab, tmp_path):
    """The real path: the child process re-opens the sequence directory with the reader."""
    pytest.importorskip("pyorbslam3")
    from plvo_bench.dataset.writer import FrameData, SequenceWriter
    from plvo_bench.gt.lines2d import Lines2D
    from plvo_bench.vo.orbslam3_runner import run_orbslam3_method

    n = 10
    w = SequenceWriter(tmp_path / "data", "corridor", "clear")
    w.write_static(drive.rig, drive.timestamps[:n], drive.poses_left[:n])
    K = drive.rig.intrinsics
    for i in range(n):
        f = drive.frame(i)
        zero_d, zero_i = np.zeros((K.height, K.width), np.float32), np.zeros((K.height, K.width), np.uint16)
        w.write_frame(i, FrameData(f.left, f.right, zero_d, zero_d, zero_i, zero_i, Lines2D.empty(), Lines2D.empty()))
    w.finalize()
    seq_dir = tmp_path / "data" / "corridor" / "clear"
    res = run_orbslam3_method(seq_dir, tmp_path / "raw", vocab_path=vocab, progress=False)
    assert "orbslam3_left.npy" not in {p.name for p in (tmp_path / "raw").iterdir()}  # no spill
    assert sum(r.tracked for r in res.records) == n and res.config["vocab"]["source"] == "given"
    err = np.linalg.norm(res.T_world_left[:, :3, 3] - drive.poses_left[:n, :3, 3], axis=1)
    assert err.max() < 0.1


def test_too_many_pyramid_levels_for_tiny_images(drive, vocab, tmp_path):
    pytest.importorskip("pyorbslam3")
    from plvo_bench.vo.orbslam3 import OrbSlamConfig, max_pyramid_levels, pyramid_levels, run_orbslam3

    assert max_pyramid_levels(96, 72, 1.2) == 5  # measured: nLevels 6 aborts ORB-SLAM3 at 96x72
    # by default the level count is capped to what the image allows, 8 for normal sizes
    assert pyramid_levels(96, 72, OrbSlamConfig()) == 5
    assert pyramid_levels(640, 480, OrbSlamConfig()) == 8
    tiny = SimpleNamespace(
        rig=StereoRig(Intrinsics.from_fov(96, 72, 70.0), 0.3),
        timestamps=drive.timestamps[:3],
        poses_left=drive.poses_left[:3],
        frame=drive.frame,
    )
    with pytest.raises(PlvoError, match=r"nLevels: expected <= 5 for 96x72"):
        run_orbslam3(tiny, vocab_path=vocab, out_dir=tmp_path, timeout_s=30, config={"n_levels": 8})
