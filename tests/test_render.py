"""Render layer: variant choice, GT geometry, conditions, determinism, camera model."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.render_world import make_test_world, texture_provider, view_pose

from plvo_bench.conventions import Intrinsics, StereoRig, invert, project_world, transform
from plvo_bench.render import (
    ConditionRenderer,
    GeometryRenderer,
    RenderError,
    apply_camera_model,
    select_variant,
    sun_direction,
)
from plvo_bench.render.camera_model import Exposure, luminance
from plvo_bench.render.photometry import electron_rate
from plvo_bench.render.variant import ENV_VAR, VARIANT_ORDER, resolve_request
from plvo_bench.scenario import ConditionSpec, RenderSpec, condition_defaults

W, H = 96, 72
RIG = StereoRig(Intrinsics.from_fov(W, H, 90.0), 0.5)
K = RIG.intrinsics
T0 = view_pose()


def cond(kind: str, **kw) -> ConditionSpec:
    return ConditionSpec(kind=kind, **{**condition_defaults(kind), **kw})


def colour(world, c, tmp_path, spp=4, seed=0, t=0.0, T=T0, frame=0, provider=texture_provider):
    r = ConditionRenderer(world, RIG, c, RenderSpec(spp=spp), cache_dir=tmp_path, seed=seed, texture_provider=provider)
    return r, r.render(t, T, frame_index=frame)


def inst(world, name):
    return next(o.instance_id for o in world.objects if o.name == name)


@pytest.fixture(scope="module")
def world():
    return make_test_world()


@pytest.fixture(scope="module")
def geo(world):
    return GeometryRenderer(world, RIG)


# ----------------------------------------------------------------------------- variant


def test_variant_selection_returns_working_variant():
    choice = select_variant("auto")
    import mitsuba as mi

    assert choice.name in VARIANT_ORDER and mi.variant() == choice.name and choice.reason
    assert select_variant("auto") is choice  # set once per process


def test_env_override_and_invalid_value(monkeypatch):
    assert resolve_request("auto", env={ENV_VAR: "scalar_rgb"})[0] == "scalar_rgb"
    assert resolve_request("llvm_ad_rgb", env={})[0] == "llvm_ad_rgb"
    monkeypatch.setenv(ENV_VAR, "vulkan_rgb")
    with pytest.raises(RenderError, match=ENV_VAR):
        select_variant("auto")
    with pytest.raises(RenderError, match="render.variant"):
        resolve_request("bogus", env={})


def test_env_override_selects_variant_in_fresh_process():
    code = "from plvo_bench.render import select_variant; print(select_variant('llvm_ad_rgb').name)"
    env = {**os.environ, ENV_VAR: "scalar_rgb"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "scalar_rgb"


# ----------------------------------------------------------------------------- geometry GT


def test_zdepth_of_fronto_parallel_wall(world, geo):
    gt = geo.render(0.0, T0).left
    wall = gt.instance == inst(world, "wall")
    assert wall.sum() > 0.3 * W * H
    np.testing.assert_allclose(gt.depth[wall], 10.0, atol=2e-3)  # z-depth, not ray length


def test_sky_and_ground_depth(world, geo):
    T = view_pose(yaw_deg=180.0)  # looks away from every object: ground + sky only
    gt = geo.render(0.0, T).left
    v = np.arange(H)
    sky_rows = v < K.cy - 1
    assert (gt.instance[sky_rows] == 0).all() and (gt.depth[sky_rows] == 0).all()
    rows = v > K.cy + 2
    assert (gt.instance[rows] == inst(world, "ground")).all()
    # ground plane z = 0 seen from height h: z-depth = h * fy / (v - cy)
    expected = 1.6 * K.fy / (v[rows] - K.cy)
    np.testing.assert_allclose(gt.depth[rows], np.repeat(expected[:, None], W, 1), rtol=1e-4)
    assert gt.position is not None and np.abs(gt.position[rows][..., 2]).max() < 1e-4


def test_instance_map_labels_objects(world, geo):
    gt = geo.render(0.0, T0).left
    # front face centre of the box (centre (6, 3, 1), size 2) and a ground point
    for name, p, z in (("box", [5.0, 3.0, 1.0], 5.0), ("ground", [3.0, -1.0, 0.0], 3.0)):
        uv, _ = project_world(K, T0, np.array([p]))
        u, vv = np.rint(uv[0]).astype(int)
        assert gt.instance[vv, u] == inst(world, name)
        assert abs(gt.depth[vv, u] - z) < 0.05 * z


def test_left_right_reprojection_matches_disparity(world, geo):
    gt = geo.render(0.0, T0)
    uv = K.pixel_grid()
    m = gt.left.instance == inst(world, "wall")
    p_world = transform(T0, K.unproject(uv[m], gt.left.depth[m]))
    uv_r, z_r = project_world(K, RIG.right_pose(T0), p_world)
    disp = uv[m][:, 0] - uv_r[:, 0]
    np.testing.assert_allclose(disp, RIG.disparity_from_depth(gt.left.depth[m]), atol=1e-3)
    np.testing.assert_allclose(uv_r[:, 1], uv[m][:, 1], atol=1e-3)
    # the right GT agrees: depth at the reprojected pixel equals the point's right z
    ur, vr = np.rint(uv_r).astype(int).T
    ok = (ur >= 0) & (ur < W)
    ok[ok] &= gt.right.instance[vr[ok], ur[ok]] == inst(world, "wall")  # not occluded in the right view
    assert ok.mean() > 0.8
    np.testing.assert_allclose(gt.right.depth[vr[ok], ur[ok]], z_r[ok], atol=2e-3)


def test_moving_actor_changes_only_its_pixels(world, geo):
    a, b = geo.render(0.0, T0).left, geo.render(1.0, T0).left
    car = inst(world, "car0_body")
    assert (a.instance == car).sum() > 20 and (b.instance == car).sum() > 20
    car_px = lambda g: np.isin(g.instance, [o.instance_id for o in world.objects if o.actor])  # noqa: E731
    changed = car_px(a) ^ car_px(b)
    assert changed.sum() > 20  # the car moved 5 m across the view
    static = ~(car_px(a) | car_px(b))
    np.testing.assert_array_equal(a.instance[static], b.instance[static])
    np.testing.assert_array_equal(a.depth[static], b.depth[static])
    # and back at t = 0 everything is as before (updates are absolute, not incremental)
    np.testing.assert_array_equal(geo.render(0.0, T0).left.instance, a.instance)


# ----------------------------------------------------------------------------- conditions


def _contrast(lum, mask, bright):
    """Michelson contrast of cell means: averaging keeps Monte Carlo noise out of it."""
    hi, lo = lum[mask & bright].mean(), lum[mask & ~bright].mean()
    return (hi - lo) / (hi + lo)


def test_fog_lowers_contrast_with_distance(tmp_path):
    w = make_test_world(targets=True, with_car=False, with_lamp=False)
    gt = GeometryRenderer(w, RIG).render(0.0, T0).left
    near, far = gt.instance == inst(w, "near_target"), gt.instance == inst(w, "far_target")
    assert near.sum() > 200 and far.sum() > 200
    _, clear = colour(w, cond("clear"), tmp_path, spp=8)
    lum_c = luminance(clear.left)
    # white vs black checker cells, classified on the clear image
    bright = np.zeros_like(near)
    for m in (near, far):
        bright |= m & (lum_c > np.median(lum_c[m]))
    _, fog = colour(w, cond("fog", visibility_m=30.0), tmp_path, spp=8)
    lum_f = luminance(fog.left)
    c_near, c_far = _contrast(lum_c, near, bright), _contrast(lum_c, far, bright)
    assert c_near > 0.5 and c_far > 0.8 * c_near  # clear: same contrast near and far
    f_near, f_far = _contrast(lum_f, near, bright), _contrast(lum_f, far, bright)
    assert f_near < c_near  # fog: lower contrast everywhere ...
    assert f_far < 0.3 * f_near  # ... and much lower far away (transmittance 0.5% at 40 m)


def test_night_dark_but_bright_near_lamp(world, tmp_path):
    _, day = colour(world, cond("clear"), tmp_path)
    _, night = colour(world, cond("night", headlights_on=False, ego_headlights_on=False), tmp_path)
    lum_day, lum_night = luminance(day.left), luminance(night.left)
    assert np.median(lum_night) < 0.05 * np.median(lum_day)
    uv, _ = project_world(K, T0, np.array([[5.0, -1.8, 0.0], [5.0, -1.8, 4.85]]))
    (ug, vg), (uh, vh) = np.rint(uv).astype(int)
    pool = lum_night[vg - 3 : vg + 4, ug - 3 : ug + 4].mean()
    assert pool > 5 * np.median(lum_night)  # the lamp's light pool on the ground
    assert lum_night[vh, uh] > 5.0  # the emissive lamp head is visible
    _, lamps_off = colour(world, cond("night", lamps_on=False, headlights_on=False, ego_headlights_on=False), tmp_path)
    assert luminance(lamps_off.left)[vg - 3 : vg + 4, ug - 3 : ug + 4].mean() < 0.1 * pool


def test_glare_saturates_near_sun_and_headlights(tmp_path):
    # no wall, a car driving towards the camera along y = 2
    w = make_test_world(wall=False, with_lamp=False, car_path=np.array([[40.0, 2.0, 0.0], [-40.0, 2.0, 0.0]]))
    c = cond("glare")
    _, hdr = colour(w, c, tmp_path, t=4.0)  # car front at about x = 18
    rng = np.random.default_rng(0)
    img = apply_camera_model(hdr.left, c, rng).gray_u8
    uv_sun, z = K.project(invert(T0)[:3, :3] @ sun_direction(c))
    assert z > 0
    us, vs = np.rint(uv_sun).astype(int)
    assert img[vs, us] == 255
    uv_hl, _ = project_world(K, T0, np.array([[40.0 - 20.0 + 2.01, 2.0 - 0.6, 0.7]]))
    uh, vh = np.rint(uv_hl[0]).astype(int)
    # In photometric units a low beam seen from above its cut-off (~150 cd, ECE's glare
    # zone) is no brighter than the sunlit scene by day; at night the same lamps saturate.
    night = cond("night", ego_headlights_on=False)
    _, hdr_night = colour(w, night, tmp_path, t=4.0)
    img_night = apply_camera_model(hdr_night.left, night, np.random.default_rng(0)).gray_u8
    assert img_night[vh - 1 : vh + 2, uh - 1 : uh + 2].max() == 255
    assert img[vh - 1 : vh + 2, uh - 1 : uh + 2].max() > np.median(img)  # visible by day
    # bloom: the sun brightens its surroundings relative to no bloom
    no_bloom = apply_camera_model(hdr.left, cond("glare", bloom_strength=0.0), np.random.default_rng(0))
    ring = img[vs + 4 : vs + 8, us - 6 : us + 6].astype(float).mean()
    assert ring > no_bloom.gray_u8[vs + 4 : vs + 8, us - 6 : us + 6].astype(float).mean() + 5


def test_same_seed_same_image_and_traverse_update(world, tmp_path):
    c = cond("clear")
    r1, a = colour(world, c, tmp_path, seed=3)
    _, b = colour(world, c, tmp_path, seed=3)
    _, d = colour(world, c, tmp_path, seed=4)
    np.testing.assert_array_equal(a.left, b.left)
    np.testing.assert_array_equal(a.right, b.right)
    assert not np.array_equal(a.left, d.left)
    assert not np.array_equal(a.left, a.right)
    # same renderer, later time: the car's pixels change (vertex buffers were updated)
    moved = r1.render(1.0, T0, frame_index=0)
    gt0 = GeometryRenderer(world, RIG).render(0.0, T0).left
    car0 = gt0.instance == inst(world, "car0_body")
    diff = np.abs(luminance(moved.left) - luminance(a.left))
    assert diff[car0].mean() > 5 * np.median(diff[~car0]) + 1e-3
    assert len(r1.frame_seconds) == 2 and r1.render_seconds > 0


# ----------------------------------------------------------------------------- camera model


def test_camera_model_exposure_noise_and_determinism():
    # fixed exposure 1 ms, gain 1: a luminance giving 2000 photo-electrons of 8000
    c = cond(
        "clear",
        exposure="0.001",
        gamma=1.0,
        full_well_e=8000.0,
        read_noise_e=0.0,
        dark_current_e_s=0.0,
    )
    lum = 2000.0 / (electron_rate(c) * 1e-3)  # cd/m2 (~330 with the default IMX250 pixel at f/2)
    hdr = np.full((64, 64, 3), lum, np.float32)
    img = apply_camera_model(hdr, c, np.random.default_rng(1))
    assert img.exposure == Exposure(0.001, 1.0)
    assert abs(img.gray_u8.mean() - 0.25 * 255) < 1.0
    assert abs(img.gray_u8.astype(float).std() - 255 * np.sqrt(2000) / 8000) < 0.4  # shot noise
    again = apply_camera_model(hdr, c, np.random.default_rng(1))
    np.testing.assert_array_equal(img.gray_u8, again.gray_u8)
    assert not np.array_equal(img.gray_u8, apply_camera_model(hdr, c, np.random.default_rng(2)).gray_u8)
    assert apply_camera_model(hdr * 100, c, np.random.default_rng(1)).gray_u8.min() == 255  # clip
    clean = apply_camera_model(hdr, c, None).gray_u8  # rng=None: the noise-free image
    assert clean.std() == 0 and abs(int(clean[0, 0]) - 64) <= 1


def test_auto_exposure_prefers_time_then_gain_and_night_is_noisier():
    rng = np.random.default_rng(0)
    hdr = np.exp(rng.normal(0.0, 1.0, (64, 64, 1))).repeat(3, axis=2).astype(np.float32)
    c = cond("clear")
    # luminances in cd/m2: a sunlit street (~1,000), a lit night street (~0.4, 2,500x darker)
    day = apply_camera_model(hdr * 1000, c, rng, rgb=True)
    log_avg = np.exp(np.mean(np.log(1e-4 + luminance(hdr * 1000))))
    assert day.exposure.gain == 1.0 and day.exposure.time_s < c.max_exposure_s
    assert abs(day.exposure.scale(c) * log_avg - c.auto_exposure_key) < 1e-3
    assert day.rgb_u8 is not None and day.rgb_u8.shape == (64, 64, 3)
    # a 300x darker scene: the exposure time saturates first, then the gain rises
    dark = apply_camera_model(hdr * 0.4, c, rng)
    assert dark.exposure.time_s == c.max_exposure_s and 1.0 < dark.exposure.gain <= c.max_gain

    # same brightness after metering, but far fewer photons: more noise in 8-bit levels
    def noise(scale):
        a = apply_camera_model(hdr * scale, c, np.random.default_rng(3)).gray_u8.astype(float)
        return float(np.std(a - apply_camera_model(hdr * scale, c, None).gray_u8))

    assert noise(0.4) > 2.0 * noise(1000)  # ~sqrt(gain 6.8) more shot noise, plus read noise
    # beyond both limits the image stays dark instead of amplifying forever
    darker = apply_camera_model(hdr * 4e-4, c, None)
    assert darker.exposure.gain == c.max_gain and darker.gray_u8.mean() < 0.3 * day.gray_u8.mean()


def test_world_textures_by_default_and_bad_kind(tmp_path):
    from plvo_bench.render.scene import MaterialFactory
    from plvo_bench.world.textures import texture_image
    from plvo_bench.world.types import Material

    brick = Material("wall", (0.5, 0.3, 0.2), texture="brick")
    refl = MaterialFactory({"wall": brick}, tmp_path, None).reflectance(brick)
    got = np.asarray(refl["bitmap"])
    want = np.clip(texture_image("brick", got.shape[0], tint=brick.color), 0, 0.95)
    np.testing.assert_allclose(got, want, atol=0.01)  # sRGB PNG decoded back to linear albedo

    stds = {}
    for tex in (None, "brick"):
        w = make_test_world(with_car=False, with_lamp=False)
        w.materials["wall"] = Material("wall", (0.5, 0.3, 0.2), texture=tex)
        w.materials["ground"] = Material("ground", (0.3, 0.3, 0.3), texture="asphalt")
        lum = luminance(colour(w, cond("clear"), tmp_path, spp=8, provider=None)[1].left)
        wall = GeometryRenderer(w, RIG).render(0.0, T0).left.instance == inst(w, "wall")
        stds[tex] = lum[wall].std() / lum[wall].mean()
    assert stds["brick"] > 1.4 * stds[None]  # uv-mapped brick courses, not a flat colour

    w.materials["wall"] = Material("wall", (0.5, 0.3, 0.2), texture="no_such_kind")
    with pytest.raises(RenderError, match="material 'wall'"):
        ConditionRenderer(w, RIG, cond("clear"), RenderSpec(spp=1), cache_dir=tmp_path)


def test_noise_seed_redraws_the_pixels_on_the_same_world_drive_and_gt(tmp_path):
    """Issue 23's render null: render.noise_seed changes the sampler and sensor noise only."""
    import dataclasses

    from plvo_bench.jobs.render import render_scenario
    from plvo_bench.scenario import load_scenario

    root = Path(__file__).resolve().parents[1]
    text = (root / "scenarios" / "tiny.toml").read_text()
    seeded = tmp_path / "tiny_seeded.toml"
    seeded.write_text(text.replace("[render]", "[render]\nnoise_seed = 7", 1))
    assert load_scenario(seeded).render.noise_seed == 7
    plain = load_scenario(root / "scenarios" / "tiny.toml")
    assert dataclasses.asdict(load_scenario(seeded).world) == dataclasses.asdict(plain.world)
    a, b = tmp_path / "a", tmp_path / "b"
    render_scenario(root / "scenarios" / "tiny.toml", a, conditions=["clear"], frames=2, progress=False)
    render_scenario(seeded, b, conditions=["clear"], frames=2, progress=False)
    da, db = a / "tiny" / "clear", b / "tiny" / "clear"
    for gt in ("depth/left/000001.npz", "instance/left/000001.png", "lines/000001.npz", "poses_left.tum"):
        assert (da / gt).read_bytes() == (db / gt).read_bytes(), gt
    assert (da / "left" / "000001.png").read_bytes() != (db / "left" / "000001.png").read_bytes()
    sa = json.loads((da / "manifest.json").read_text())["seeds"]
    sb = json.loads((db / "manifest.json").read_text())["seeds"]
    assert sa["world"] == sb["world"] and sa["drive"] == sb["drive"] and sa["render"] != sb["render"]
