"""The simulated IMU: analytic readings of a known motion, exact stillness at stops, and dead
reckoning of the noise-free samples back onto the frame poses (the export's target)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from plvo_bench.conventions import look_at
from plvo_bench.scenario import load_scenario
from plvo_bench.seeding import derive_seed
from plvo_bench.world import build_world, imu, plan_drive

ROOT = Path(__file__).resolve().parents[1]


def circle_poses(t: np.ndarray, r: float, v: float, pitch_deg: float = 5.0) -> np.ndarray:
    """A camera driving counter-clockwise on a circle at constant speed, looking along travel."""
    th = v / r * t
    p = np.radians(pitch_deg)
    out = []
    for a in th:
        eye = np.array([r * np.cos(a), r * np.sin(a), 1.6])
        fwd = np.array([-np.sin(a) * np.cos(p), np.cos(a) * np.cos(p), -np.sin(p)])
        out.append(look_at(eye, eye + fwd))
    return np.array(out)


def test_circle_readings_match_the_analytic_rate_and_centripetal_force():
    r, v, fps = 20.0, 5.0, 10.0
    t = np.arange(61) / fps
    traj = imu.SmoothTrajectory(t, circle_poses(t, r, v))
    mid = t[15:45]  # the drive's free ends assume zero jerk, which a circle has not
    w = traj.angular_velocity(mid)
    f = traj.specific_force(mid)
    R = traj.rotation(mid)
    # independent physics: yaw rate v/r about world z; acceleration v^2/r towards the centre
    w_world = np.einsum("nij,nj->ni", R, w)
    assert np.abs(w_world - [0.0, 0.0, v / r]).max() < 1e-6
    centre_dir = -traj.position(mid)[:, :2] / r
    a_world = np.einsum("nij,nj->ni", R, f) + imu.G_WORLD
    assert np.abs(a_world[:, :2] - v**2 / r * centre_dir).max() < 1e-5
    assert np.abs(a_world[:, 2]).max() < 1e-6


def test_an_imu_at_rest_reads_gravity_upwards_in_the_body_frame():
    t = np.arange(5) / 5.0
    P = np.repeat(look_at(np.array([0.0, 0.0, 1.6]), np.array([1.0, 0.0, 1.6]))[None], 5, axis=0)
    traj = imu.SmoothTrajectory(t, P)
    s = imu.ideal_imu(traj, 200.0)
    assert np.all(s.gyro == 0.0)
    # OpenCV camera looking horizontally: world up is body -y
    assert np.allclose(s.accel, [0.0, -imu.GRAVITY_MPS2, 0.0], atol=1e-12)


@pytest.fixture(scope="module")
def tiny_world():
    sc = load_scenario(ROOT / "scenarios" / "tiny.toml")
    return sc, build_world(sc.world, derive_seed(sc.meta.seed, "world"))


def _drive(sc, world, **kw):
    spec = dataclasses.replace(sc.drive, **kw)
    return plan_drive(world, spec, sc.camera, derive_seed(sc.meta.seed, "drive"))


@pytest.mark.parametrize("turns,stops,frames", [(0, 0, 4), (1, 1, 60)])
def test_noise_free_imu_dead_reckons_onto_the_tiny_drive(tiny_world, turns, stops, frames):
    sc, world = tiny_world
    d = _drive(sc, world, frames=frames, turns=turns, stops=stops, stop_duration_s=1.0)
    traj = imu.SmoothTrajectory(d.timestamps, d.T_world_left)
    assert traj.still.any() == bool(stops)
    res = imu.consistency(traj, imu.ideal_imu(traj, 200.0))
    assert res["max_position_error_m"] < 0.01 and res["max_rotation_error_deg"] < 0.01
    assert res["max_position_error_m"] < 1e-5  # measured 2e-7 m: RK4 at 200 Hz on a C2 model
    # the model never rolls backwards into or out of a stop
    assert imu.min_forward_speed(traj) > -1e-6
    # its speed at the frames is the drive's own speed profile within 0.15 m/s (the drive
    # interpolates linearly between 5 cm samples; the model interpolates the frames)
    speed = np.linalg.norm(traj.position(d.timestamps, 1), axis=1)
    assert np.abs(speed - d.speed_mps).max() < 0.15


def test_a_stop_reads_pure_gravity_and_no_rotation(tiny_world):
    sc, world = tiny_world
    d = _drive(sc, world, frames=60, turns=1, stops=1, stop_duration_s=1.0)
    traj = imu.SmoothTrajectory(d.timestamps, d.T_world_left)
    k = int(np.flatnonzero(traj.still)[0])
    tm = np.linspace(d.timestamps[k], d.timestamps[k + 1], 7)
    R = traj.rotation(tm)
    assert np.all(traj.angular_velocity(tm) == 0.0)
    assert np.allclose(np.einsum("nij,nj->ni", R, traj.specific_force(tm)), [0, 0, imu.GRAVITY_MPS2], atol=1e-12)


def test_a_wrong_reading_is_caught_by_the_dead_reckoning(tiny_world):
    """The check is not circular: a gyro in the world frame (a classic frame bug) fails it."""
    sc, world = tiny_world
    d = _drive(sc, world, frames=40, turns=1, stops=0)
    traj = imu.SmoothTrajectory(d.timestamps, d.T_world_left)
    s = imu.ideal_imu(traj, 200.0)
    bad = dataclasses.replace(s, gyro=np.einsum("nij,nj->ni", traj.rotation(s.t), s.gyro))
    assert imu.consistency(traj, bad)["max_position_error_m"] > 0.05


def test_noise_follows_its_stated_densities_and_seed():
    t = np.arange(201) / 10.0
    traj = imu.SmoothTrajectory(t, circle_poses(t, 30.0, 4.0))
    ideal = imu.ideal_imu(traj, 200.0)
    n = imu.ImuNoise()
    a, b = imu.add_noise(ideal, n, 5), imu.add_noise(ideal, n, 5)
    assert np.array_equal(a.gyro, b.gyro) and not np.array_equal(a.gyro, imu.add_noise(ideal, n, 6).gyro)
    white_g = a.gyro - ideal.gyro - a.bias_gyro
    white_a = a.accel - ideal.accel - a.bias_accel
    # 4001 x 3 draws: the sample std is within 3 % of density * sqrt(rate)
    assert np.std(white_g) == pytest.approx(n.gyroscope_noise_density * np.sqrt(200.0), rel=0.03)
    assert np.std(white_a) == pytest.approx(n.accelerometer_noise_density * np.sqrt(200.0), rel=0.03)
    # bias random walk: increments of std random_walk * sqrt(dt), starting at 0
    assert np.all(a.bias_accel[0] == 0.0)
    steps = np.diff(a.bias_accel, axis=0)
    assert np.std(steps) == pytest.approx(n.accelerometer_random_walk * np.sqrt(1 / 200.0), rel=0.03)


def test_rates_that_miss_the_frames_are_refused():
    with pytest.raises(imu.ImuError, match="even number"):
        imu.check_rate(np.arange(4) / 10.0, 150.0)
    with pytest.raises(imu.ImuError, match="rate_hz"):
        imu.check_rate(np.arange(4) / 10.0, 0.0)
    imu.check_rate(np.arange(4) / 10.0, 200.0)
