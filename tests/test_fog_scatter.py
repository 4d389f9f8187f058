"""Lamps in fog: plvo_path's single scattering of delta lights on camera rays (halos, beams)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.render_world import make_test_world, texture_provider, view_pose
from scipy.integrate import quad

from plvo_bench.conventions import Intrinsics, StereoRig, project_world
from plvo_bench.errors import ScenarioError
from plvo_bench.render.integrator import FOG_SCATTER_OPTICAL_DEPTH, equiangular, hg_phase

W, H = 96, 72
RIG = StereoRig(Intrinsics.from_fov(W, H, 90.0), 0.5)
T0 = view_pose()
SIGMA_T, ALBEDO, G = 3.912 / 40.0, 0.9, 0.85


@pytest.fixture(scope="module")
def mi_variant():
    from plvo_bench.render.variant import select_variant

    return select_variant("auto").name


def _scatter_integrand(t, light, origin, d, intensity):
    """sigma_s T(t) p(cos) I / dist^2 T(dist) of a point light, at ray parameter t (numpy)."""
    x = origin + np.outer(np.atleast_1d(t), d)
    v = light - x
    dist = np.linalg.norm(v, axis=1)
    cos = (v @ d) / dist
    return ALBEDO * SIGMA_T * np.exp(-SIGMA_T * (t + dist)) * hg_phase(cos, G) * intensity / dist**2


def _quadrature(light, origin, d, intensity, end):
    delta = float((light - origin) @ d)
    f = lambda t: float(_scatter_integrand(t, light, origin, d, intensity)[0])  # noqa: E731
    return quad(f, 0.0, end, points=[min(max(delta, 0.0), end)], limit=400, epsabs=0, epsrel=1e-9)[0]


def test_equiangular_estimator_matches_quadrature_numpy():
    light, origin, d = np.array([0.7, 1.5, 12.0]), np.zeros(3), np.array([0.0, 0.0, 1.0])
    end = 30.0
    ref = _quadrature(light, origin, d, 500.0, end)
    n = 4096
    u = (np.arange(n) + np.random.default_rng(3).random(n)) / n  # stratified, as in the kernel
    delta = float(light @ d)
    perp = float(np.linalg.norm(light - delta * d))
    t, inv_pdf = equiangular(u, delta, perp, 0.0, end)
    assert np.all((t >= -1e-9) & (t <= end + 1e-9))
    est = float(np.mean(_scatter_integrand(t, light, origin, d, 500.0) * inv_pdf))
    assert abs(est / ref - 1.0) < 0.01


def test_kernel_single_ray_matches_quadrature(mi_variant):
    """The Dr.Jit kernel (1 x 1 film, 0.01 deg field: one ray) against quadrature of the same
    integral, a point light 1.2 m off the ray, up to the integrator's optical-depth cap."""
    import mitsuba as mi

    from plvo_bench.render.integrator import NAME, register

    register()
    light = np.array([0.4, 1.2, 9.0])  # Mitsuba frame, camera at 0 looking +z
    scene = mi.load_dict(
        {
            "type": "scene",
            "integrator": {
                "type": NAME,
                "max_depth": 2,
                "aux": False,
                "fog_sigma_t": SIGMA_T,
                "fog_radiance": 0.0,
                "fog_sigma_s": SIGMA_T * ALBEDO,
                "fog_phase_g": G,
                "fog_scatter_samples": 2,
            },
            "cam": {
                "type": "perspective",
                "fov": 0.01,
                "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, 1, 0]),
                "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}},
                "sampler": {"type": "independent", "sample_count": 8192},
            },
            "lamp": {"type": "point", "position": light.tolist(), "intensity": {"type": "rgb", "value": [300.0] * 3}},
        }
    )
    got = float(np.asarray(mi.render(scene))[0, 0, 1])
    ref = _quadrature(light, np.zeros(3), np.array([0.0, 0.0, 1.0]), 300.0, FOG_SCATTER_OPTICAL_DEPTH / SIGMA_T)
    assert abs(got / ref - 1.0) < 0.01


def _halo_image(**kw):
    from plvo_bench.render import halo

    s = halo.HaloSetup(width=32, height=24, **{k: v for k, v in kw.items() if k in ("albedo",)})
    img = halo.render_luminance(halo.plvo_scene(s, 16, seed=kw.get("seed", 0), scatter=kw.get("scatter", True)))
    return s, img


def test_halo_in_empty_fog_and_albedo_zero(mi_variant):
    from plvo_bench.render import halo

    s, img = _halo_image()
    _, dark = _halo_image(scatter=False)
    _, a0 = _halo_image(albedo=0.0)
    ring = halo.radial_profile(img, halo.lamp_pixel(s), np.array([0.0, 3.0, 6.0, 12.0]))
    assert np.all(dark == 0.0) and np.all(a0 == 0.0)  # no glow, no scattering: nothing to see
    assert ring[0] > ring[1] > ring[2] > 0.0  # a halo, brightest at the lamp


def test_halo_deterministic(mi_variant):
    _, a = _halo_image(seed=5)
    _, b = _halo_image(seed=5)
    _, c = _halo_image(seed=6)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def _fog_night(tmp_path, **kw):
    from plvo_bench.render import ConditionRenderer
    from plvo_bench.render.camera_model import luminance
    from plvo_bench.scenario import ConditionSpec, RenderSpec, condition_defaults

    world = make_test_world()
    c = ConditionSpec(kind="fog_night", **{**condition_defaults("fog_night"), "headlights_on": False, **kw})
    r = ConditionRenderer(
        world, RIG, c, RenderSpec(spp=4), cache_dir=tmp_path, seed=0, texture_provider=texture_provider
    )
    return luminance(r.render(0.0, T0, frame_index=0).left)


def test_fog_night_lamp_halo_with_light_cells(tmp_path, mi_variant):
    """The town path (per-cell light lists): the air under the lamp glows only with scattering on."""
    lit = _fog_night(tmp_path)
    off = _fog_night(tmp_path, fog_scatter_lights=False)
    a0 = _fog_night(tmp_path, fog_albedo=0.0)
    again = _fog_night(tmp_path)
    assert np.array_equal(lit, again)  # deterministic
    assert np.array_equal(a0, off)  # albedo 0: no in-scattering at all (and no samples drawn)
    uv, _ = project_world(RIG.intrinsics, T0, np.array([[5.0, -1.8, 1.5], [5.0, -1.8, 3.5]]))
    (u0, v0), (u1, v1) = np.rint(uv).astype(int)
    cone = np.s_[min(v0, v1) : max(v0, v1) + 1, u0 - 1 : u0 + 2]  # air between the lamp head and the ground
    assert lit[cone].mean() > 2.0 * off[cone].mean()


def test_fog_night_keys_are_range_checked(tmp_path):
    from plvo_bench.scenario import load_scenario

    base = (tmp_path / "s.toml", '[scenario]\nname = "s"\n[conditions.fn]\nkind = "fog_night"\n')
    base[0].write_text(base[1])
    cond = load_scenario(base[0]).conditions["fn"]
    assert cond.fog_scatter_lights and cond.lamps_on and cond.fog_phase_g == 0.85
    base[0].write_text(base[1] + "fog_phase_g = 1.2\n")
    with pytest.raises(ScenarioError, match="fog_phase_g"):
        load_scenario(base[0])
