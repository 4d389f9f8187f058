"""Seeded regressions (plvo_bench/vo/seeded.py) on the exact synthetic stereo world: each
effect has the size it says, checked against GT depth or a closed form, and moves the VO
the way it should."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.stereo_world import make_sequence

from plvo_bench.conventions import invert, rotation_angle_deg
from plvo_bench.errors import ConfigError, PlvoError
from plvo_bench.vo import StereoVO, run_vo
from plvo_bench.vo.seeded import (
    SEEDED_EFFECTS,
    bias_lines,
    biased_depth_factor,
    drop_keypoints,
    random_motion,
    seeded_spec,
)
from plvo_bench.vo.stereo import StereoLines

SERIAL = {"tracking": {"threads": 1}}


def _bias(px: float) -> dict:
    return {"effect": "seeded-stereo-bias", "bias_px": px}


@pytest.fixture(scope="module")
def seq():
    return make_sequence(10, width=320, height=240, seed=0)


def _stereo_points(vo: StereoVO, frame):
    (kl, _, _), (kr, _, _) = vo._points(frame.left), vo._points(frame.right)
    return kl, vo.stereo.points(frame.left, frame.right, kl, kr, vo.pm)


def test_stereo_bias_shifts_every_disparity_by_its_size(seq):
    """With bias b every valid point's disparity f B / Z is the clean one + b (to 1e-9), and
    against the GT depth of the exact synthetic world the median disparity error moves from
    ~0 to b (measured: 0.017 px clean, so within 0.05 px of b)."""
    f = seq.frame(0)
    fb = seq.rig.intrinsics.fx * seq.rig.baseline
    clean = StereoVO(seq.rig, "orb+lsd-lbd", "points", config=SERIAL)
    biased = StereoVO(
        seq.rig, "orb+lsd-lbd", "points", config={**SERIAL, "seeded": {"effect": "seeded-stereo-bias", "bias_px": 0.5}}
    )
    kl, P0 = _stereo_points(clean, f)
    _, P1 = _stereo_points(biased, f)
    assert P1.valid.sum() == P0.valid.sum() > 100
    d0, d1 = fb / P0.P[P0.valid, 2], fb / P1.P[P1.valid, 2]
    assert np.allclose(d1 - d0, 0.5, atol=1e-9)
    # pixels unchanged: the point stays on its ray
    K = seq.rig.intrinsics
    u1 = K.fx * P1.P[P1.valid, 0] / P1.P[P1.valid, 2] + K.cx
    assert np.allclose(u1, kl.xy[P0.valid, 0], atol=1e-6)
    xy = np.round(kl.xy[P0.valid]).astype(int)
    z_gt = f.depth_left[xy[:, 1], xy[:, 0]]
    hit = z_gt > 0  # a keypoint rounded onto the sky has no GT depth
    d_gt = fb / z_gt[hit]
    assert abs(np.median(d0[hit] - d_gt)) < 0.05 and abs(np.median(d1[hit] - d_gt) - 0.5) < 0.05
    assert biased.config["seeded"] == {"effect": "seeded-stereo-bias", "bias_px": 0.5}


def test_stereo_bias_keeps_3d_lines_lines():
    """The bias is a projective map of space: a point of a 3D segment moved by its own depth
    factor lies on the line through the moved endpoints (independently: distance < 1e-9 m)."""
    rng = np.random.default_rng(0)
    ends = rng.uniform([-3, -2, 4], [3, 2, 30], size=(20, 2, 3))
    out = bias_lines(StereoLines(ends.copy(), np.ones(20, bool)), 120.0, 0.8)
    mid = ends.mean(axis=1)
    mid_moved = mid * biased_depth_factor(mid, 120.0, 0.8)[:, None]
    a, b = out.P[:, 0], out.P[:, 1]
    dist = np.linalg.norm(np.cross(mid_moved - a, b - a), axis=1) / np.linalg.norm(b - a, axis=1)
    assert out.valid.all() and dist.max() < 1e-9
    neg = bias_lines(StereoLines(ends.copy(), np.ones(20, bool)), 120.0, -100.0)  # d + b <= 0: dropped
    assert not neg.valid.any() and np.isnan(neg.P).all()


def test_stereo_bias_shortens_the_vo_path_as_the_depths_predict(seq):
    """Depths shrink by d / (d + b): the VO's translations shrink too, by a factor inside the
    range of the frame's points' factors and growing about linearly with b."""

    def path(res):
        return float(np.linalg.norm(np.diff(res.T_world_left[:, :3, 3], axis=0), axis=1).sum())

    clean = run_vo(seq, "orb+lsd-lbd", "points", config=SERIAL, progress=False)
    runs = {
        b: run_vo(
            seq,
            "orb+lsd-lbd",
            "points",
            config={**SERIAL, "seeded": {"effect": "seeded-stereo-bias", "bias_px": b}},
            progress=False,
        )
        for b in (0.25, 0.5)
    }
    assert all(r.status in ("init", "ok") for r in clean.records + runs[0.5].records)
    shrink = {b: 1.0 - path(r) / path(clean) for b, r in runs.items()}
    fb = seq.rig.intrinsics.fx * seq.rig.baseline
    _, P = _stereo_points(StereoVO(seq.rig, "orb+lsd-lbd", "points", config=SERIAL), seq.frame(0))
    d = fb / P.P[P.valid, 2]
    factors = d / (d + 0.5)
    assert factors.min() < 1.0 - shrink[0.5] < factors.max()  # measured 0.958 in [0.79, 0.99]
    assert 0.01 < shrink[0.25] < shrink[0.5] and shrink[0.5] / shrink[0.25] == pytest.approx(2.0, rel=0.2)


def test_keypoint_drop_removes_its_share_reproducibly(seq):
    f = seq.frame(0)
    clean = StereoVO(seq.rig, "orb+lsd-lbd", "points", config=SERIAL)
    conf = {**SERIAL, "seeded": {"effect": "seeded-keypoint-drop", "fraction": 0.3, "seed": 1}}
    kp0 = clean._points(f.left)[0]
    kp1 = StereoVO(seq.rig, "orb+lsd-lbd", "points", config=conf)._points(f.left)[0]
    again = StereoVO(seq.rig, "orb+lsd-lbd", "points", config=conf)._points(f.left)[0]
    assert len(kp1) == len(kp0) - round(0.3 * len(kp0))
    assert np.array_equal(kp1.xy, again.xy)  # the same keypoints in every run
    kept = {tuple(p) for p in kp0.xy.tolist()}
    assert all(tuple(p) in kept for p in kp1.xy.tolist())  # a subset, descriptors with them
    other = drop_keypoints(kp0, f.left, 0.3, seed=2)
    assert not np.array_equal(other.xy, kp1.xy)
    res = run_vo(seq, "orb+lsd-lbd", "points", config=conf, progress=False)  # the VO sees the thinned points
    ref = run_vo(seq, "orb+lsd-lbd", "points", config=SERIAL, progress=False)
    for a, b in zip(res.records, ref.records):
        assert len(a.kpts_cur) == len(b.kpts_cur) - round(0.3 * len(b.kpts_cur))


def test_pose_noise_has_its_size(seq):
    """Each perturbation is a rotation of exactly rot_deg and a translation of trans_m; in the
    VO the per-frame relative pose error grows to about rot_deg (the clean solver's is ~0.05)."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = random_motion(rng, 0.3, 0.02)
        assert rotation_angle_deg(T[:3, :3]) == pytest.approx(0.3, abs=1e-9)
        assert np.linalg.norm(T[:3, 3]) == pytest.approx(0.02, abs=1e-12)

    def rpe_rot(res):
        G = seq.poses_left
        E = res.T_world_left
        return np.array(
            [
                rotation_angle_deg((invert(invert(G[i]) @ G[i + 1]) @ invert(E[i]) @ E[i + 1])[:3, :3])
                for i in range(len(G) - 1)
            ]
        )

    conf = {**SERIAL, "seeded": {"effect": "seeded-pose-noise", "rot_deg": 0.5, "trans_m": 0.0, "seed": 3}}
    noisy = rpe_rot(run_vo(seq, "orb+lsd-lbd", "points", config=conf, progress=False))
    clean = rpe_rot(run_vo(seq, "orb+lsd-lbd", "points", config=SERIAL, progress=False))
    assert clean.mean() < 0.1 and 0.4 < np.median(noisy) < 0.6


def test_effects_are_checked_and_named(seq):
    assert set(SEEDED_EFFECTS.names()) == {"seeded-stereo-bias", "seeded-keypoint-drop", "seeded-pose-noise"}
    with pytest.raises(ConfigError, match="bias_px"):
        StereoVO(seq.rig, "orb+lsd-lbd", "points", config={"seeded": {"effect": "seeded-stereo-bias", "bias_px": 50.0}})
    with pytest.raises(ConfigError, match="unknown key 'fraktion'"):
        StereoVO(
            seq.rig, "orb+lsd-lbd", "points", config={"seeded": {"effect": "seeded-keypoint-drop", "fraktion": 0.1}}
        )
    with pytest.raises(PlvoError, match="unknown seeded effect 'nope'"):
        StereoVO(seq.rig, "orb+lsd-lbd", "points", config={"seeded": {"effect": "nope"}})
    spec = seeded_spec("orb+lsd-lbd", "seeded-stereo-bias", bias_px=0.25)
    assert spec.name == "orb+lsd-lbd+seeded-stereo-bias-0.25" and spec.conf["seeded"]["bias_px"] == 0.25
    vo = StereoVO(seq.rig, spec, "points", config=SERIAL)  # the wrapped method carries its effect
    assert vo.config["seeded"]["bias_px"] == 0.25
    with pytest.raises(ConfigError, match="external peer"):
        seeded_spec("orbslam3", "seeded-stereo-bias", bias_px=0.25)
