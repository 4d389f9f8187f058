"""pose.ransac_seed: the pose solver's RANSAC sampling seed (a method-null perturbation for
``plvo-bench gate null``): other seeds give other but valid trajectories, one seed one set of bytes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers.stereo_world import make_sequence

from plvo_bench.conventions import Intrinsics, invert
from plvo_bench.errors import PlvoError
from plvo_bench.vo import run_vo
from plvo_bench.vo.pose import DEFAULT_CONF, pnp_ransac

SERIAL = {"tracking": {"threads": 1}}


@pytest.fixture(scope="module")
def seq():
    return make_sequence(10, width=320, height=240, seed=0)


def _run(seq, seed: int | None) -> np.ndarray:
    conf = dict(SERIAL) if seed is None else {**SERIAL, "pose": {"ransac_seed": seed}}
    return run_vo(seq, "orb+lsd-lbd", "points", config=conf, progress=False).T_world_left


def _max_position_error_m(seq, T: np.ndarray) -> float:
    G = seq.poses_left
    return max(
        float(np.linalg.norm((invert(G[0]) @ G[i])[:3, 3] - (invert(T[0]) @ T[i])[:3, 3])) for i in range(len(T))
    )


def test_seed_zero_is_todays_solver_and_a_seed_repeats_its_bytes(seq):
    default = _run(seq, None)
    assert _run(seq, 0).tobytes() == default.tobytes()
    assert _run(seq, 7).tobytes() == _run(seq, 7).tobytes()


def test_other_seeds_give_other_but_valid_trajectories(seq):
    default, a, b = _run(seq, None), _run(seq, 1), _run(seq, 2)
    assert a.tobytes() != b.tobytes() and a.tobytes() != default.tobytes()
    err = [_max_position_error_m(seq, T) for T in (default, a, b)]
    # the synthetic drive is exact: every seed tracks it to within a few centimetres
    assert max(err) < 0.05, err


def test_pnp_seed_changes_the_minimal_sets_not_the_answer():
    """With 30 % gross outliers, OpenCV's own RNG seed does not reach solvePnPRansac (why the
    seed permutes the correspondences); two seeds draw other sets and both find the pose."""
    rng = np.random.default_rng(0)
    K = Intrinsics(320, 240, 300.0, 300.0, 160.0, 120.0)
    P = rng.uniform([-5, -5, 5], [5, 5, 20], (200, 3))
    uv = P @ K.K.T
    uv = uv[:, :2] / uv[:, 2:] + rng.normal(0.0, 0.3, (200, 2))
    uv[:60] += rng.uniform(-40.0, 40.0, (60, 2))
    out = {}
    for s in (0, 1, 2):
        cv2.setRNGSeed(1000 + s)  # no effect on the result (checked by seed 0 below)
        T = pnp_ransac(K, P, uv, np.eye(4), {**DEFAULT_CONF, "ransac_seed": s})
        assert T is not None
        assert np.linalg.norm(T[:3, 3]) < 0.05 and np.abs(T[:3, :3] - np.eye(3)).max() < 5e-3
        out[s] = T
    assert not np.array_equal(out[1], out[2]) and not np.array_equal(out[0], out[1])
    cv2.setRNGSeed(1)
    assert np.array_equal(pnp_ransac(K, P, uv, np.eye(4), {**DEFAULT_CONF, "ransac_seed": 0}), out[0])


def test_seed_out_of_range_is_refused(seq):
    with pytest.raises(PlvoError, match="ransac_seed"):
        run_vo(seq, "orb+lsd-lbd", "points", config={**SERIAL, "pose": {"ransac_seed": -1}}, progress=False)
