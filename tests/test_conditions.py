"""Adverse conditions hard for the right reasons: converged radiance, honest fog, sensor noise.

Tiny renders (96x72) of the hand-made test world; each test checks a property that a
wrong integrator, denoiser or fog model would break.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers.render_world import make_test_world, texture_provider, view_pose

from plvo_bench.bench.noise import koschmieder_check
from plvo_bench.conventions import Intrinsics, StereoRig
from plvo_bench.eval import image_quality as iq
from plvo_bench.render import ConditionRenderer, GeometryRenderer, RenderError, apply_camera_model, select_variant
from plvo_bench.render.camera_model import exposed, luminance, meter, sensor, tone_float
from plvo_bench.render.denoise import denoise
from plvo_bench.render.scene import build_condition_scene
from plvo_bench.scenario import ConditionSpec, RenderSpec, condition_defaults

W, H = 96, 72
RIG = StereoRig(Intrinsics.from_fov(W, H, 90.0), 0.5)
T0 = view_pose()


def cond(kind: str, **kw) -> ConditionSpec:
    return ConditionSpec(kind=kind, **{**condition_defaults(kind), **kw})


def render(world, c, tmp_path, *, spp, frame=0, integrator="auto", max_depth=6):
    c = dataclasses.replace(c, spp=0)  # RenderSpec's spp, not the kind's default
    r = ConditionRenderer(
        world,
        RIG,
        c,
        RenderSpec(spp=spp, integrator=integrator, max_depth=max_depth),
        cache_dir=tmp_path,
        seed=3,
        texture_provider=texture_provider,
    )
    return r.render(0.0, T0, frame_index=frame)


@pytest.fixture(scope="module")
def world():
    return make_test_world(with_car=False)


def _pixel_centre_render(world, c, integrator: str, seed: int, tmp_path) -> np.ndarray:
    """Trace one ray through every pixel centre, so any variance left is light sampling."""
    import drjit as dr
    import mitsuba as mi

    select_variant("auto")  # as ConditionRenderer does before building a scene
    built = build_condition_scene(
        world,
        RIG,
        c,
        RenderSpec(max_depth=2),
        spp=1,
        cache_dir=tmp_path,
        integrator=integrator,
        texture_provider=texture_provider,
    )
    scene = mi.load_dict(built.scene_dict)
    K = RIG.intrinsics
    d_cam = K.unproject(K.pixel_grid().reshape(-1, 2), np.ones(W * H))
    d = d_cam @ T0[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.repeat(T0[:3, 3][None], len(d), axis=0)
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, W * H)
    L, _, _ = scene.integrator().sample(scene, sampler, ray, None, mi.Bool(True))
    dr.eval(L)
    return np.array(L).reshape(H, W, 3) if np.array(L).shape[0] == H * W else np.array(L).T.reshape(H, W, 3)


def test_night_direct_light_has_zero_variance_across_seeds(world, tmp_path):
    # delta lights only (no sky), direct light only: the exact evaluation of every lamp
    # leaves nothing random; Mitsuba's one-emitter-per-sample NEE is visibly random.
    c = cond("night", sky_luminance_cd_m2=0.0, headlights_on=False, ego_headlights_on=False)
    a = _pixel_centre_render(world, c, "plvo", 1, tmp_path)
    b = _pixel_centre_render(world, c, "plvo", 2, tmp_path)
    assert a.max() > 0.01  # the lamp lights something (cd/m2)
    np.testing.assert_array_equal(a, b)
    pa = _pixel_centre_render(world, c, "mitsuba", 1, tmp_path)
    pb = _pixel_centre_render(world, c, "mitsuba", 2, tmp_path)
    assert np.abs(pa - pb).max() > 1e-3
    # same expected radiance: on the lit ground both agree in the mean (the lamp head, a
    # visible emitter whose luminance differs between the integrators, left out)
    surface = luminance(a) < 0.5 * luminance(a).max()
    lit = surface & (luminance(a) > 0.2 * luminance(a)[surface].max())
    assert abs(luminance(pa + pb)[lit].mean() / 2 / luminance(a)[lit].mean() - 1) < 0.25


def test_denoiser_is_deterministic_and_removes_noise():
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:H, 0:W]
    clean = np.repeat(((x // 12 + y // 12) % 2 * 0.6 + 0.2)[..., None], 3, axis=2).astype(np.float32)
    noisy = (clean * rng.gamma(4.0, 0.25, clean.shape)).astype(np.float32)  # mean-1 MC-like noise
    a, b = denoise(noisy, "color"), denoise(noisy, "color")
    assert a.tobytes() == b.tobytes()
    assert np.abs(a - clean).mean() < 0.5 * np.abs(noisy - clean).mean()
    np.testing.assert_array_equal(denoise(noisy, "off"), noisy)
    with pytest.raises(RenderError, match="needs albedo and normal"):
        denoise(noisy, "aux")
    with pytest.raises(RenderError, match="denoiser must be one of"):
        denoise(noisy, "median")


def test_render_noise_below_sensor_noise_on_a_tiny_frame(world, tmp_path):
    # 96x72 gives the denoiser little context: 64 spp here (the full-size 640x480 frames
    # need fewer, `plvo-bench bench noise`); a 1024-spp pair is the converged reference
    c = cond("clear")
    ref_a = render(world, c, tmp_path, spp=1024, frame=101).left
    ref_b = render(world, c, tmp_path, spp=1024, frame=202).left
    ref = (ref_a + ref_b) / 2
    exp = meter(luminance(ref), c)

    def sigma(x):
        def levels(v):
            return tone_float(sensor(exposed(luminance(v), c, exp), c, exp, None), c.gamma)

        return iq.render_noise_sigma(levels(x), levels(ref_a), levels(ref_b))

    clean = apply_camera_model(ref, c, None, exp).gray_u8.astype(float)
    sensor_sigma = np.std(apply_camera_model(ref, c, np.random.default_rng(0), exp).gray_u8 - clean)
    hdr = render(world, c, tmp_path, spp=64)
    bench = denoise(hdr.left, "aux", hdr.aux_left.albedo, hdr.aux_left.normal)
    assert sigma(bench) <= sensor_sigma
    assert sigma(render(world, c, tmp_path, spp=4).left) > sensor_sigma  # raw 4 spp is not


def test_fog_follows_koschmieder_inside_the_scene(world, tmp_path):
    c = cond("fog", visibility_m=40.0)
    fog = render(world, c, tmp_path, spp=64).left
    r = ConditionRenderer(
        world,
        RIG,
        dataclasses.replace(c, spp=0),
        RenderSpec(spp=64),
        cache_dir=tmp_path,
        seed=3,
        texture_provider=texture_provider,
        fog_camera_rays=False,
    )
    surface = r.render(0.0, T0, frame_index=0).left
    gt = GeometryRenderer(world, RIG).render(0.0, T0).left
    k = koschmieder_check(fog, surface, gt.depth, gt.instance, world, RIG.intrinsics, c.visibility_m)
    assert k["beta_error"] < 0.05 and k["relative_residual"] < 0.10
    assert abs(k["airlight"] - c.fog_luminance_cd_m2) / c.fog_luminance_cd_m2 < 0.05  # one airlight at every height
    sky = gt.depth == 0
    np.testing.assert_allclose(luminance(fog)[sky], c.fog_luminance_cd_m2, rtol=1e-3)  # fog hides the sky
    # the fog lights the scene too: surfaces are brighter in it than under a plain sky
    # of the same radiance (in-scattered glow between a surface and what shades it)
    twin = dataclasses.replace(c, kind="clear", sky_luminance_cd_m2=c.fog_luminance_cd_m2, denoiser="off")
    under_sky = render(world, twin, tmp_path, spp=64).left
    near = (gt.depth > 0) & (gt.depth < 6)
    assert luminance(surface)[near].mean() > 1.05 * luminance(under_sky)[near].mean()


def test_legacy_mitsuba_integrator_still_renders_every_condition(world, tmp_path):
    for kind in ("fog", "night"):
        img = render(world, cond(kind), tmp_path, spp=2, integrator="mitsuba")
        assert img.aux_left is None and np.isfinite(img.left).all() and luminance(img.left).std() > 0


def test_condition_spp_overrides_the_scenario_spp(world, tmp_path):
    r = ConditionRenderer(
        world, RIG, cond("fog", spp=3), RenderSpec(spp=16), cache_dir=tmp_path, texture_provider=texture_provider
    )
    assert r.spp == 3
    r = ConditionRenderer(
        world,
        RIG,
        dataclasses.replace(cond("fog"), spp=0),
        RenderSpec(spp=5),
        cache_dir=tmp_path,
        texture_provider=texture_provider,
    )
    assert r.spp == 5


def test_image_quality_metrics_recover_known_values():
    rng = np.random.default_rng(1)
    truth = rng.uniform(50, 200, (200, 200))
    a, b = truth + rng.normal(0, 3, truth.shape), truth + rng.normal(0, 3, truth.shape)
    x = truth + rng.normal(0, 2, truth.shape)
    assert abs(iq.render_noise_sigma(x, a, b) - 2.0) < 0.1  # the references' own noise removed
    assert abs(iq.reference_sigma(a, b) - 3.0) < 0.1
    pts = rng.uniform(0, 100, (50, 2))
    assert iq.repeatability(pts, pts + 1.0) == 1.0 and iq.repeatability(pts, pts + 5.0) < 0.2
    d = rng.uniform(1, 100, 5000)
    j = rng.uniform(0.05, 1.0, 5000)
    t = np.exp(-0.05 * d)
    fit = iq.fit_koschmieder(j * t + 0.7 * (1 - t), j, d, np.ones(5000, bool))
    assert abs(fit.beta - 0.05) < 1e-4 and abs(fit.airlight - 0.7) < 1e-3 and fit.residual < 1e-3


def test_a_frame_without_signal_is_an_error_naming_the_likely_keys():
    from plvo_bench.errors import ScenarioError
    from plvo_bench.jobs.render import _check_frame
    from plvo_bench.scenario import load_scenario

    sc = load_scenario("scenarios/tiny.toml")
    ok = np.arange(12, dtype=np.uint8).reshape(3, 4)
    _check_frame(sc, "night", sc.conditions["night"], 0, "left", np.ones((3, 4, 3)), ok)
    with pytest.raises(ScenarioError, match=r"conditions\.night\.lamp_flux_lm.*headlight_intensity_cd"):
        _check_frame(sc, "night", sc.conditions["night"], 0, "left", np.ones((3, 4, 3)), np.zeros((3, 4), np.uint8))
    with pytest.raises(ScenarioError, match=r"conditions\.fog\.visibility_m"):
        _check_frame(sc, "fog", sc.conditions["fog"], 1, "right", np.ones((3, 4, 3)), np.full((3, 4), 255, np.uint8))
    with pytest.raises(ScenarioError, match="NaN/inf radiance"):
        _check_frame(sc, "clear", sc.conditions["clear"], 0, "left", np.full((3, 4, 3), np.nan), ok)


def test_resume_refuses_a_sequence_rendered_from_other_settings(tmp_path):
    from plvo_bench.errors import ScenarioError
    from plvo_bench.jobs.render import render_scenario

    text = open("scenarios/tiny.toml").read().replace("frames = 4", "frames = 2")
    a = tmp_path / "a.toml"
    a.write_text(text)
    out = tmp_path / "out"
    render_scenario(a, out, conditions=["clear"], progress=False)
    first = (out / "tiny" / "clear" / "left" / "000000.png").read_bytes()
    render_scenario(a, out, conditions=["clear"], progress=False)  # same settings: resumed, nothing redone
    a.write_text(text.replace("[conditions.clear]", "[conditions.clear]\nsun_elevation_deg = 20.0"))
    with pytest.raises(ScenarioError, match="rendered from other settings or code"):
        render_scenario(a, out, conditions=["clear"], progress=False)
    render_scenario(a, out, conditions=["clear"], progress=False, force=True)
    assert (out / "tiny" / "clear" / "left" / "000000.png").read_bytes() != first
    # a description is not a pixel: changing it keeps the folder
    a.write_text(a.read_text().replace('description = "', 'description = "edited: '))
    stats = render_scenario(a, out, conditions=["clear"], progress=False)
    assert stats["clear"].frames_rendered == 0 and stats["clear"].frames_skipped == 2


def test_scalar_fallback_integrator_gets_colour_denoising():
    from plvo_bench.render.denoise import effective_mode

    assert effective_mode("aux", "mitsuba") == "color"  # Mitsuba's integrators write no aux buffers
    assert effective_mode("aux", "plvo") == "aux" and effective_mode("off", "mitsuba") == "off"


@pytest.mark.parametrize(
    "kw, key",
    [
        ({"frame": 0}, "--frames"),
        ({"frame": 2, "ref_spp": 0}, "--ref-spp"),
        ({"frame": 2, "conditions": ["rain"]}, "conditions.rain"),
    ],
)
def test_bench_noise_rejects_bad_arguments_before_rendering(kw, key, tmp_path):
    from plvo_bench.bench.noise import bench_noise
    from plvo_bench.errors import ScenarioError

    with pytest.raises(ScenarioError, match=key):
        bench_noise("scenarios/tiny.toml", sweep=None, out_json=tmp_path / "n.json", progress=False, **kw)
    assert not (tmp_path / "n.json").exists()
