"""Exposure-linked motion blur, rolling shutter and the auto-exposure loop (render layer).

The edge scenes are a wall whose left half emits radiance ``E`` and whose right half is
black, with no other light: a pixel's value is then exactly ``E`` times the share of its
(position, time) samples that land on the bright half, so the blurred profile has a closed
form to compare with.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from helpers.render_world import EYE, view_pose, wall_x

from plvo_bench.conventions import Intrinsics, StereoRig
from plvo_bench.errors import ScenarioError
from plvo_bench.render import ConditionRenderer, select_variant
from plvo_bench.render.camera_model import AutoExposureLoop, log_average, meter, split_product, target_product
from plvo_bench.render.motion import (
    ExposurePlanner,
    FrameExposure,
    Shutter,
    decide_blur,
    interpolate_pose,
    plan_frame,
    predicted_image_motion,
    row_poses,
    se3_exp,
    se3_log,
    twist_model_error,
)
from plvo_bench.render.renderer import MeterReading
from plvo_bench.scenario import CameraSpec, ConditionSpec, RenderSpec, load_scenario
from plvo_bench.world.types import Actor, Drive, LineSet, Material, World, WorldObject

W, H = 160, 120
RIG = StereoRig(Intrinsics.from_fov(W, H, 90.0), 0.5)
K = RIG.intrinsics
WALL_Z = 4.0  # metres from the camera
E = 2.0  # radiance of the bright half
EXPOSURE = 0.03


def _edge_world() -> World:
    mats = {
        "lit": Material("lit", (0.0, 0.0, 0.0), emission=(E, E, E), emissive_in=("clear",)),
        "dark": Material("dark", (0.0, 0.0, 0.0)),
    }
    objs = []
    # world +y is the camera's left: the bright half fills the image left of the centre
    for i, (name, y0, y1) in enumerate((("lit", 0.0, 30.0), ("dark", -30.0, 0.0)), start=1):
        V, F, UV = wall_x(WALL_Z, y0, y1, -20.0, 20.0)
        objs.append(WorldObject(name, i, "building", V, F, name, UV))
    bounds = np.array([[-50.0, -50.0, -30.0], [50.0, 50.0, 30.0]])
    return World(0, mats, objs, LineSet.empty(), [], {}, bounds=bounds)


@pytest.fixture(scope="module")
def edge(tmp_path_factory):
    cond = ConditionSpec(kind="clear", sun_illuminance_lux=0.0, sky_luminance_cd_m2=0.0, spp=16, denoiser="off")
    return ConditionRenderer(
        _edge_world(), RIG, cond, RenderSpec(spp=16), cache_dir=tmp_path_factory.mktemp("c"), seed=5
    )


def sliding(v_mps: float):
    """Camera sliding to its left (world +y) at ``v_mps``: the scene moves right in the image."""
    return lambda t: view_pose(EYE + np.array([0.0, v_mps * t, 0.0]))


def turning(rate_rad_s: float):
    return lambda t: view_pose(EYE, yaw_deg=math.degrees(rate_rad_s * t))


def bright_share(img: np.ndarray) -> np.ndarray:
    """(W,) mean profile across the rows, in units of E."""
    return img[..., 0].mean(axis=0) / E


def blur_length(profile: np.ndarray) -> float:
    """Length of the box blur from the profile's slope: a step blurred by a box of ``L`` px and
    integrated over pixels twice (film box, then differencing) has slope variance L^2/12 + 1/6."""
    g = -np.diff(profile)
    x = np.arange(len(g)) + 0.5
    m = (g * x).sum() / g.sum()
    var = (g * (x - m) ** 2).sum() / g.sum()
    return float(np.sqrt(max(12.0 * (var - 1.0 / 6.0), 0.0)))


def analytic_ramp(edge_u: float, length: float) -> np.ndarray:
    """Pixel values (units of E) of a step at ``edge_u`` blurred by a centred box of ``length`` px."""
    x = np.arange(W)[:, None] - 0.5 + (np.arange(400)[None, :] + 0.5) / 400  # 400 points per pixel
    share = np.clip((edge_u + 0.5 * length - x) / max(length, 1e-9), 0.0, 1.0)
    return share.mean(axis=1)


# ----------------------------------------------------------------------------- blur


@pytest.mark.parametrize("motion", ["slide", "turn"])
def test_blurred_edge_matches_the_analytic_ramp(edge, motion):
    if motion == "slide":
        pose_at, v = sliding(20.0), 20.0
        expected = K.fx * v * EXPOSURE / WALL_Z  # 12 px
    else:
        rate = 5.0  # rad/s: the edge sits on the optical axis, u = cx + fx tan(yaw)
        pose_at = turning(rate)
        expected = 2.0 * K.fx * math.tan(0.5 * rate * EXPOSURE)  # 12.0 px
    sharp = edge.render(0.0, pose_at(0.0), frame_index=0)
    blurred = edge.render(0.0, pose_at(0.0), frame_index=0, shutter=Shutter(0.0, EXPOSURE), pose_at=pose_at)
    p_sharp, p_blur = bright_share(sharp.left), bright_share(blurred.left)
    # blur off: a hard step at the image centre (the boundary of columns 79 and 80)
    assert blur_length(p_sharp) == 0.0 and p_sharp[79] == 1.0 and p_sharp[80] == 0.0
    measured = blur_length(p_blur)
    assert abs(measured - expected) < 0.10 * expected, (measured, expected)
    assert abs(measured - expected) < 0.02 * expected  # measured: 0.4 % (slide), 0.3 % (turn)
    # the whole profile is the ramp, centred on the frame time's edge (exposure centred on t)
    ramp = analytic_ramp(K.cx, expected)
    assert np.abs(p_blur - ramp).max() < 0.02
    assert abs((p_blur.sum() - 0.5) - (p_sharp.sum() - 0.5)) < 0.05


def test_right_camera_is_blurred_by_its_own_motion(edge):
    """The right camera sees the edge 10 px left of the left camera's edge, blurred alike."""
    pose_at = sliding(20.0)
    hdr = edge.render(0.0, pose_at(0.0), frame_index=0, shutter=Shutter(0.0, EXPOSURE), pose_at=pose_at)
    pl, pr = bright_share(hdr.left), bright_share(hdr.right)
    disparity = K.fx * RIG.baseline / WALL_Z
    assert abs((pl.sum() - pr.sum()) - disparity) < 0.05
    # 0.15: in portable mode (the default) 16 spp are two passes of 8 samples, each stratified on
    # its own, so a pixel's time samples are less even than one 16-sample pattern
    assert abs(blur_length(pr) - blur_length(pl)) < 0.15


def _actor_world() -> World:
    """A dark wall at 8 m and, at 4 m, an emissive half-plane carried by an actor that moves
    to the camera's right (world -y) at 10 m/s; its leading edge is at y = 0.5 m at t = 0."""
    mats = {
        "panel": Material("panel", (0.0, 0.0, 0.0), emission=(E, E, E), emissive_in=("clear",)),
        "dark": Material("dark", (0.0, 0.0, 0.0)),
    }
    V, F, UV = wall_x(8.0, -30.0, 30.0, -20.0, 20.0)
    wall = WorldObject("wall", 1, "building", V, F, "dark", UV)
    # actor frame: +x forward (world -y), +y left (world +x: away from the camera), +z up
    P = np.array([[0.0, 0.0, -20.0], [0.0, 0.0, 20.0], [-30.0, 0.0, 20.0], [-30.0, 0.0, -20.0]])
    F2 = np.array([[0, 1, 2], [0, 2, 3]])
    n = np.cross(P[1] - P[0], P[2] - P[0])
    if n[1] > 0:  # must face the camera: actor -y
        F2 = F2[:, ::-1].copy()
    panel = WorldObject("panel", 2, "car", P, F2, "panel", np.zeros((4, 2)), actor="car")
    car = Actor("car", np.array([[4.0, 10.0, 0.0], [4.0, -10.0, 0.0]]), speed_mps=10.0, offset_m=9.5, loop=False)
    bounds = np.array([[-50.0, -50.0, -30.0], [50.0, 50.0, 30.0]])
    return World(0, mats, [wall, panel], LineSet.empty(), [], {"car": car}, bounds=bounds)


@pytest.mark.parametrize("steps", [1, 2, 4])
def test_moving_actor_is_blurred_by_sub_exposures(tmp_path, steps):
    cond = ConditionSpec(
        kind="clear", sun_illuminance_lux=0.0, sky_luminance_cd_m2=0.0, headlights_on=True, denoiser="off"
    )
    r = ConditionRenderer(
        _actor_world(), RIG, cond, RenderSpec(spp=16, actor_blur_steps=steps), cache_dir=tmp_path, seed=2
    )
    still = lambda t: view_pose()  # noqa: E731
    p = bright_share(r.render(0.0, view_pose(), frame_index=0, shutter=Shutter(0.0, EXPOSURE), pose_at=still).left)
    edge_u = K.cx - K.fx * 0.5 / 4.0  # 69.5: the edge at the frame timestamp
    assert abs((p.sum() - 0.5) - edge_u) < 0.05  # centred on the timestamp either way
    expected = K.fx * 10.0 * EXPOSURE / 4.0  # 6 px
    # sub-exposures only where an actor's own motion shows: not when it is out of view
    assert r.actor_sub_exposures(0.0, EXPOSURE, view_pose(yaw_deg=180.0)) == 1
    assert r.actor_sub_exposures(0.0, EXPOSURE, view_pose()) == steps
    assert r.actor_sub_exposures(0.0, 1e-4, view_pose()) == 1  # 0.02 px at 0.1 ms
    if steps == 1:
        assert blur_length(p) == 0.0  # actors stand at the timestamp
    else:
        # K equal slices: the variance of K points spread over L is L^2 / 12 (1 - 1 / K^2);
        # measured 5.29 px (K = 2, staircase 5.20), 5.83 px (K = 4, staircase 5.81)
        assert abs(blur_length(p) - expected * math.sqrt(1 - 1 / steps**2)) < 0.02 * expected
        if steps >= 4:
            assert abs(blur_length(p) - expected) < 0.10 * expected


def test_zero_exposure_or_zero_motion_is_the_static_render(edge):
    pose_at = sliding(20.0)
    T = pose_at(0.0)
    static = edge.render(0.0, T, frame_index=3)
    # zero exposure: no span, the renderer takes the static path: the same bytes
    zero = edge.render(0.0, T, frame_index=3, shutter=Shutter(0.0, 0.0), pose_at=pose_at)
    assert np.array_equal(zero.left, static.left) and np.array_equal(zero.right, static.right)
    # a standing camera through the moving path (time samples drawn, rays moved by a zero
    # twist): the same image up to float rounding of the ray transform
    still = edge.render(0.0, T, frame_index=3, shutter=Shutter(0.0, EXPOSURE), pose_at=lambda t: T)
    assert np.abs(still.left - static.left).max() < 1e-5


def test_blurred_render_is_deterministic_across_reruns_and_renderers(edge, tmp_path):
    pose_at = sliding(20.0)
    sh = Shutter(0.0, EXPOSURE, 0.004)
    a = edge.render(0.0, pose_at(0.0), frame_index=7, shutter=sh, pose_at=pose_at)
    b = edge.render(0.0, pose_at(0.0), frame_index=7, shutter=sh, pose_at=pose_at)
    fresh = ConditionRenderer(_edge_world(), RIG, edge.condition, RenderSpec(spp=16), cache_dir=tmp_path, seed=5)
    c = fresh.render(0.0, pose_at(0.0), frame_index=7, shutter=sh, pose_at=pose_at)
    for x in (b, c):
        assert x.left.tobytes() == a.left.tobytes() and x.right.tobytes() == a.right.tobytes()
    other = edge.render(0.0, pose_at(0.0), frame_index=8, shutter=sh, pose_at=pose_at)
    assert other.left.tobytes() != a.left.tobytes()  # the seed follows the frame
    # a metering pass does not depend on what the renderer did before (resume, work units)
    m_fresh = fresh.meter(0.1, pose_at(0.1), frame_index=1)
    m_after = edge.meter(0.1, pose_at(0.1), frame_index=1)
    assert m_fresh.log_average == m_after.log_average and m_fresh.depth.tobytes() == m_after.depth.tobytes()


def test_rolling_shutter_shifts_each_row_by_the_camera_motion(edge):
    v, readout = 20.0, 0.02
    pose_at = sliding(v)
    hdr = edge.render(0.0, pose_at(0.0), frame_index=0, shutter=Shutter(0.0, 0.0, readout), pose_at=pose_at)
    # per row: edge position = bright coverage from the left image border (no blur: exact)
    edge_u = hdr.left[..., 0].sum(axis=1) / E - 0.5
    times = Shutter(0.0, 0.0, readout).row_times(H)
    predicted = K.cx + K.fx * v * times / WALL_Z  # row r sees the camera at t_r
    # a pixel's coverage comes in steps of 1/16 (16 spp), each of the two portable passes of 8
    # stratified on its own: an edge lands within 1/8 px plus rounding
    assert np.abs(edge_u - predicted).max() < 0.13
    slope = np.polyfit(np.arange(H), edge_u, 1)[0]
    rows = row_poses(pose_at, Shutter(0.0, 0.0, readout), H)  # the per-row GT poses
    assert np.allclose(rows[:, 1, 3], v * times) and np.allclose(rows[H // 2 - 1 : H // 2 + 1, 1, 3].mean(), 0.0)
    assert abs(slope - K.fx * v * readout / (WALL_Z * H)) < 0.01 * K.fx * v * readout / (WALL_Z * H)


def test_meter_pass_reads_luminance_and_depth(edge):
    r = edge.meter(0.0, view_pose(), frame_index=0)
    assert r.depth is not None and r.depth.shape == (r.intrinsics.height, r.intrinsics.width)
    # the wall is fronto-parallel at 4 m; a pixel averages 4 samples' ray lengths, hence 1 %
    assert np.allclose(r.depth, WALL_Z, rtol=1e-2) and abs(r.depth.mean() - WALL_Z) < 1e-3
    # half the view at E, half black: log-average = sqrt(E * 1e-4) (camera_model.LOG_EPS)
    assert abs(np.log(r.log_average) - 0.5 * np.log((E + 1e-4) * 1e-4)) < 0.05


class _Sliding:
    """Continuous-time trajectory for a Drive (world.drive.DriveMotion's interface)."""

    def __init__(self, v: float, t_centre: float):
        self.pose_at = lambda t: sliding(v)(t - t_centre)  # the edge is centred at t_centre


def test_exposure_planner_exposes_from_the_meter_and_blurs_by_the_planned_exposure(edge):
    v, fps = 20.0, 100.0  # 100 fps: the edge stays in view over the frames the loop meters
    ts = np.arange(8) / fps
    motion = _Sliding(v, float(ts[5]))
    drive = Drive(ts, np.stack([motion.pose_at(t) for t in ts]), np.full(8, v), motion)
    camera = CameraSpec(width=W, height=H)
    planner = ExposurePlanner(edge, drive, edge.condition, camera, fps)
    plan = planner.plan(5)
    assert sorted(planner.readings) == [*planner.loop.history(5), 5] == [0, 1, 2, 3, 4, 5]
    logs = {j: r.log_average for j, r in planner.readings.items()}
    assert plan.exposure == planner.loop.exposure(5, logs, edge.condition)
    # frame 5 sees half the view at E (log-average sqrt(E * 1e-4)); earlier frames, further right, less
    assert logs[0] < logs[4] < logs[5] == pytest.approx(math.sqrt(E * 1e-4), rel=0.05)
    expected = K.fx * v * plan.exposure_s / WALL_Z  # 4.8 px at 12 ms
    assert plan.motion_blur and plan.predicted_blur_px == pytest.approx(expected, rel=0.02)
    # a work unit that starts at frame 5 plans it identically
    assert ExposurePlanner(edge, drive, edge.condition, camera, fps).plan(5) == plan
    t = float(ts[5])
    hdr = edge.render(t, drive.T_world_left[5], frame_index=5, shutter=plan.shutter, pose_at=drive.pose_at)
    assert abs(blur_length(bright_share(hdr.left)) - expected) < 0.10 * expected


# ----------------------------------------------------------------------------- motion model


def test_se3_log_exp_round_trip_and_screw_interpolation():
    rng = np.random.default_rng(0)
    for _ in range(5):
        omega, nu = rng.normal(size=3) * 0.3, rng.normal(size=3)
        T = se3_exp(omega, nu)
        w2, n2 = se3_log(T)
        assert np.allclose(w2, omega, atol=1e-9) and np.allclose(n2, nu, atol=1e-9)

    # a car on a circle of radius 10 m at 8 m/s: the constant twist is exact
    def on_circle(t):
        a = 0.8 * t
        return view_pose(np.array([10 * math.sin(a), 10 * (1 - math.cos(a)), 1.6]), yaw_deg=math.degrees(a))

    sh = Shutter(1.0, 0.03, 0.05)
    dp, dr = twist_model_error(on_circle, sh)
    assert dp < 1e-9 and dr < 1e-9
    T0, T1 = on_circle(sh.start_s), on_circle(sh.end_s)
    assert np.allclose(interpolate_pose(T0, T1, 0.0), T0) and np.allclose(interpolate_pose(T0, T1, 1.0), T1)


def test_predicted_image_motion_of_a_slide_and_of_the_sky():
    T0 = view_pose()
    T1 = view_pose(EYE + np.array([0.0, 0.6, 0.0]))
    depth = np.full((H, W), WALL_Z)
    m = predicted_image_motion(depth, K, T0, T0, T1)
    assert np.allclose(m, K.fx * 0.6 / WALL_Z)
    sky = predicted_image_motion(np.zeros((H, W)), K, T0, T0, T1)
    assert np.allclose(sky, 0.0)  # a translation does not move points at infinity
    turn = predicted_image_motion(np.zeros((H, W)), K, T0, T0, view_pose(yaw_deg=1.0))
    assert abs(turn[H // 2, W // 2] - K.fx * math.tan(math.radians(1.0))) < 0.05


def test_auto_blur_decision_threshold():
    assert decide_blur("auto", 0.25, np.full(10, 0.2)).enabled is False
    assert decide_blur("auto", 0.25, np.full(10, 0.3)).enabled is True
    assert decide_blur("auto", 0.25, None).enabled is False
    assert decide_blur("on", 0.25, np.zeros(3)).enabled is True
    assert decide_blur("off", 0.25, np.full(3, 9.0)).enabled is False
    with pytest.raises(ValueError):
        decide_blur("sometimes", 0.25, None)


def test_plan_frame_blurs_a_moving_night_frame_but_not_a_short_exposure_or_a_stop():
    def reading(L):
        Km = Intrinsics.from_fov(40, 30, 90.0)
        return MeterReading(L, np.full((30, 40), 10.0, np.float32), Km)

    cond = ConditionSpec(kind="clear")
    loop = AutoExposureLoop(cond.auto_exposure_time_constant_s, 0.1)
    kw = dict(width=W, height=H)
    moving, standing = sliding(8.0), (lambda t: view_pose())
    bright = {j: reading(5000.0) for j in range(3)}  # a sunny view, 5000 cd/m2: about 0.02 ms
    dark = {j: reading(1e-3) for j in range(3)}  # dark enough for the 30 ms cap (then gain 6.4)
    fast = plan_frame(2, 0.2, moving, bright, loop, cond, **kw)
    slow = plan_frame(2, 0.2, moving, dark, loop, cond, **kw)
    stop = plan_frame(2, 0.2, standing, dark, loop, cond, **kw)
    assert slow.exposure_s == cond.max_exposure_s and slow.motion_blur
    # 8 m/s x 30 ms at 10 m: fx * 0.24 / 10 = 1.92 px for every pixel (fronto-parallel depth)
    assert abs(slow.predicted_blur_px - K.fx * 8.0 * 0.03 / 10.0) < 1e-6
    assert fast.exposure_s < 0.001 and not fast.motion_blur  # 0.025 px: below 0.5 px
    assert not stop.motion_blur and stop.predicted_blur_px == 0.0
    assert slow.shutter == Shutter(0.2, 0.03, 0.0) and fast.shutter == Shutter(0.2, 0.0, 0.0)
    rolling = plan_frame(2, 0.2, moving, bright, loop, cond, readout_s=0.02, **kw)
    d = rolling.to_dict()
    assert len(d["row_start_s"]) == H and d["row_start_s"][0] < d["row_start_s"][-1]
    assert rolling.shutter.moving  # rolls even though the blur is below threshold
    forced = dataclasses.replace(cond, motion_blur="on")
    with pytest.raises(ValueError, match="plvo"):
        plan_frame(2, 0.2, moving, dark, loop, forced, blur_supported=False, **kw)


def test_frame_exposure_record_is_plain_json():
    rec = FrameExposure(3, 0.6, 0.03, 2.0, 0.0, True, 4.2, 0.01, height=H)
    d = rec.to_dict()
    assert d["exposure_start_s"] == pytest.approx(0.585) and "row_start_s" not in d
    assert rec.exposure.time_s == 0.03 and rec.exposure.gain == 2.0


# ----------------------------------------------------------------------------- auto-exposure loop


def test_auto_exposure_loop_follows_a_step_with_its_time_constant():
    cond = ConditionSpec(kind="clear", max_exposure_s=1.0, max_gain=1.0)  # H = t: no clipping
    dt, tau, step = 0.1, 0.3, 10
    loop = AutoExposureLoop(tau, dt)
    readings = {j: (0.5 if j < step else 0.05) for j in range(40)}  # the scene gets 10x darker
    logs = np.array([loop.log_product(k, readings, cond) for k in range(40)])
    lo, hi = np.log(target_product(0.5, cond)), np.log(target_product(0.05, cond))
    assert np.allclose(logs[: step + 1], lo)  # one frame of lag: frame `step` never saw its light
    gap = (hi - logs) / (hi - lo)
    n = np.arange(40) - step
    q, N = math.exp(-dt / tau), loop.window
    expected = (q**n - q**N) / (1 - q**N)  # exp(-n dt / tau), truncated at N frames
    assert np.allclose(gap[step + 1 : step + N], expected[step + 1 : step + N], atol=1e-12)
    assert abs(gap[step + 3] - math.exp(-1.0)) < 1e-3  # one time constant after the step
    assert np.allclose(gap[step + N :], 0.0)
    assert N == math.ceil(7.0 * tau / dt)
    # every exposure comes from the frames before it: its own and later readings don't matter
    changed = {**readings, 20: 1e-4, 21: 7.0}
    assert loop.log_product(20, changed, cond) == loop.log_product(20, readings, cond)
    with pytest.raises(KeyError, match="frames"):
        loop.log_product(20, {19: 0.5}, cond)


def test_auto_exposure_loop_limits_and_first_frame():
    cond = ConditionSpec(kind="clear")
    instant = AutoExposureLoop(0.0, 0.1)
    assert instant.window == 1 and instant.history(5) == [4] and instant.history(0) == [0]
    lum = np.full((4, 4), 0.2, np.float32)
    r = {0: log_average(lum), 4: 0.02}
    assert instant.exposure(5, r, cond) == split_product(target_product(0.02, cond), cond)
    # frame 0 is exposed from its own pre-pass, as single-image metering would
    assert instant.exposure(0, r, cond) == meter(lum, cond)
    fixed = dataclasses.replace(cond, exposure="0.004")
    assert instant.exposure(5, {}, fixed).time_s == 0.004


# ----------------------------------------------------------------------------- configuration


def test_new_keys_have_ranges_and_stay_strict(tmp_path):
    def scenario(extra: str):
        p = tmp_path / "s.toml"
        p.write_text("[scenario]\nname = 's'\n" + extra)
        return p

    s = load_scenario(scenario("[camera]\nrolling_shutter_readout_s = 0.02\n[conditions.night]\nmotion_blur = 'on'\n"))
    assert s.camera.rolling_shutter_readout_s == 0.02 and s.conditions["night"].motion_blur == "on"
    assert s.conditions["night"].motion_blur_threshold_px == 0.5
    bad = [
        ("[camera]\nrolling_shutter_readout_s = 0.2\n", "camera.rolling_shutter_readout_s"),
        ("[drive]\nfps = 20.0\n[camera]\nrolling_shutter_readout_s = 0.06\n", "frame interval"),
        ("[conditions.night]\nmotion_blur = 'maybe'\n", "conditions.night.motion_blur"),
        ("[conditions.night]\nmotion_blur_threshold_px = -1.0\n", "motion_blur_threshold_px"),
        ("[conditions.night]\nauto_exposure_time_constant_s = 11.0\n", "auto_exposure_time_constant_s"),
        ("[conditions.night]\nmotion_blurr = 'on'\n", "conditions.night.motion_blurr"),
    ]
    for text, key in bad:
        with pytest.raises(ScenarioError, match=key):
            load_scenario(scenario(text))


def test_sampler_stratifies_the_time_samples(tmp_path):
    """The colour sampler (multijitter) stratifies ray.time over a pixel's samples: the mean
    time of a pixel's 16 samples varies as 1/(12 N^3) (jittered strata), not 1/(12 N)."""
    import mitsuba as mi

    from plvo_bench.render.scene import COLOUR_SAMPLER

    select_variant("auto")

    class TimeProbe(mi.SamplingIntegrator):
        def sample(self, scene, sampler, ray, medium=None, active=True):
            return mi.Spectrum(ray.time), mi.Bool(True), []

    mi.register_integrator("plvo_time_probe", lambda p: TimeProbe(p))
    n = 16
    scene = mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "plvo_time_probe"},
            "sensor": {
                "type": "perspective",
                "shutter_open": 0.0,
                "shutter_close": 1.0,
                "film": {"type": "hdrfilm", "width": 64, "height": 48, "rfilter": {"type": "box"}},
                "sampler": {"type": COLOUR_SAMPLER, "sample_count": n},
            },
        }
    )
    t = np.asarray(mi.render(scene, seed=1))[..., 0]
    assert abs(t.mean() - 0.5) < 1e-3
    assert 0.5 / (12 * n**3) < t.var() < 2.0 / (12 * n**3)  # independent sampling: 1/(12 n) = 5e-3


def test_exposure_span_and_row_times():
    sh = Shutter(2.0, 0.03, 0.02)
    assert sh.start_s == pytest.approx(1.975) and sh.end_s == pytest.approx(2.025)
    rows = sh.row_times(4)
    assert np.allclose(rows, 2.0 + np.array([-0.375, -0.125, 0.125, 0.375]) * 0.02)
    assert np.isclose(rows.mean(), 2.0)  # the image as a whole is centred on the timestamp
