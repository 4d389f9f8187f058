"""Constant-velocity extrapolation while tracking is lost must stay a rigid motion
(plvo_bench.vo.geometry.nearest_pose): without it the rotation drifted off SO(3) by a
factor ~2.4 per lost frame until the poses overflowed and the run crashed (every fog run
of orb+lsd-lbd on suites/nightly.toml)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from plvo_bench.conventions import invert
from plvo_bench.vo.geometry import ORTHO_TOL, nearest_pose


def _ortho_err(T: np.ndarray) -> float:
    R = T[:3, :3]
    return float(np.abs(R.T @ R - np.eye(3)).max())


def _extrapolate(project: bool, n: int = 80) -> list[np.ndarray]:
    """The pipeline's fallback: T_new = T_last @ (T_prev^-1 @ T_last), n frames in a row."""
    T0 = np.eye(4)
    T1 = np.eye(4)
    T1[:3, :3] = Rotation.from_rotvec([0.01, -0.02, 0.03]).as_matrix()
    T1[:3, 3] = [0.1, 0.0, 1.4]
    poses = [T0, T1]
    for _ in range(n):
        T = poses[-1] @ (invert(poses[-2]) @ poses[-1])
        poses.append(nearest_pose(T) if project else T)
    return poses


def test_lost_tracking_extrapolation_stays_rigid():
    with np.errstate(over="ignore", invalid="ignore"):  # the unprojected chain overflows: that is the point
        raw = _extrapolate(project=False)
    assert _ortho_err(raw[-1]) > 1e-3 or not np.all(np.isfinite(raw[-1]))  # the failure it fixes
    fixed = _extrapolate(project=True)
    assert max(_ortho_err(T) for T in fixed) <= ORTHO_TOL
    assert all(abs(np.linalg.det(T[:3, :3]) - 1.0) < 1e-9 for T in fixed)
    # still constant velocity: equal steps (1.4 m forward per frame, up to the projection)
    steps = [np.linalg.norm(fixed[k + 1][:3, 3] - fixed[k][:3, 3]) for k in range(len(fixed) - 1)]
    assert np.allclose(steps, steps[0], rtol=1e-6)


def test_nearest_pose_leaves_rigid_poses_bit_for_bit_and_projects_drifted_ones():
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.3, 0.2, -0.1]).as_matrix()
    T[:3, 3] = [1.0, 2.0, 3.0]
    assert np.array_equal(nearest_pose(T), T)
    bad = T.copy()
    bad[:3, :3] *= 1.01  # 2 % off: |R^T R - I| = 0.02
    out = nearest_pose(bad)
    assert _ortho_err(out) < 1e-12 and np.allclose(out[:3, :3], T[:3, :3], atol=1e-9)
    assert np.array_equal(out[:3, 3], T[:3, 3]) and np.array_equal(out[3], [0, 0, 0, 1])
    refl = T.copy()
    refl[:3, 0] *= -1  # a reflection: the nearest rotation, det +1
    assert np.linalg.det(nearest_pose(refl)[:3, :3]) > 0
