"""Light in physical units: the lux meter against closed forms and against the renderer.

Fast: the closed-form checks are pure numpy; the renderer check traces one ray per meter
point through ``plvo_path`` on a four-object world.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from pathlib import Path

import numpy as np
import pytest
from helpers.render_world import box_mesh, quad_mesh

from plvo_bench.conventions import Intrinsics, StereoRig, look_at
from plvo_bench.errors import ScenarioError
from plvo_bench.render import photometry as ph
from plvo_bench.scenario import _CONDITION_RANGES, ConditionSpec, condition_defaults, load_scenario
from plvo_bench.world.types import Light, LineSet, Material, World, WorldObject

ROOT = Path(__file__).resolve().parents[1]


def cond(kind: str, **kw) -> ConditionSpec:
    return ConditionSpec(kind=kind, **{**condition_defaults(kind), **kw})


def dark(**kw) -> ConditionSpec:
    """A night with nothing on: each test switches on the one source it checks."""
    base = dict(sky_luminance_cd_m2=0.0, headlights_on=False, ego_headlights_on=False, lamps_on=False)
    return cond("night", **{**base, **kw})


def make_world(lights=(), extra=(), albedo=0.5) -> World:
    mats = {"ground": Material("ground", (albedo,) * 3), "box": Material("box", (0.3, 0.3, 0.3))}
    V, F, UV = quad_mesh([[-300, -300, 0], [300, -300, 0], [300, 300, 0], [-300, 300, 0]])
    objs = [WorldObject("ground", 1, "ground", V, F, "ground", UV)]
    for k, (V, F, UV) in enumerate(extra):
        objs.append(WorldObject(f"box{k}", k + 2, "building", V, F, "box", UV))
    return World(0, mats, objs, LineSet.empty(), list(lights), {})


def lamp(pos, kind="spot", cutoff=70.0) -> Light:
    return Light(kind, np.asarray(pos, float), np.array([0.0, 0.0, -1.0]), 1.0, cutoff_deg=cutoff)


T_CAM = look_at([0.0, 0.0, 1.6], [10.0, 0.0, 1.6])  # ego vehicle frame = world frame


def at(meter: ph.RoadMeter, c: ConditionSpec, p) -> ph.Illuminance:
    return meter.measure_point(c, 0.0, T_CAM, p)


# ----------------------------------------------------------------------------- units


def test_render_units_are_photometric():
    assert ph.RENDER_UNIT_W_M2_SR == pytest.approx(1 / 683)
    assert ph.CD_M2_PER_RENDER_UNIT == pytest.approx(1.0)
    assert ph.luminance_cd_m2([1.0, 1.0, 1.0]) == pytest.approx(1.0)  # white of Y = 1
    assert ph.luminance_cd_m2([0.0, 1.0, 0.0]) == pytest.approx(0.7152)
    assert ph.radiance_w_m2_sr([683.0] * 3) == pytest.approx(1.0)
    # 555 nm photons per lumen-second, from h, c and the candela's 683 lm/W: 4.0906e15
    e_photon = 6.62607015e-34 * 299_792_458.0 / 555e-9
    assert ph.PHOTONS_PER_LM_555 == pytest.approx(1.0 / 683.0 / e_photon, rel=1e-12)
    assert ph.PHOTONS_PER_LM_555 == pytest.approx(4.0906e15, rel=1e-4)
    c = ph.unit_luminance_rgb((4.0, 3.4, 2.6))
    assert float(c @ np.array([0.2126, 0.7152, 0.0722])) == pytest.approx(1.0)


def test_sensor_sensitivity_from_the_datasheet():
    s = ph.IMX250
    # 0.70 x (3.45 um)^2 x 4.09e15 photons / (lm s) = 34,080 e- / (lux s)
    assert s.electrons_per_lux_s == pytest.approx(0.70 * 3.45e-6**2 * 4.0906e15, rel=1e-4)
    c = ConditionSpec()
    assert c.sensor_e_per_lux_s == pytest.approx(s.electrons_per_lux_s, rel=1e-3)  # the default is the datasheet
    assert (c.full_well_e, c.read_noise_e) == (s.full_well_e, s.read_noise_e)
    # camera equation: 1 cd/m2 at f/2, T = 0.9 -> pi 0.9 / 16 = 0.1767 lux on the sensor
    assert ph.sensor_illuminance_lux(1.0, 2.0, 0.9) == pytest.approx(0.17671, rel=1e-4)
    assert ph.electron_rate(c) == pytest.approx(c.sensor_e_per_lux_s * 0.17671, rel=1e-4)
    assert ph.electron_rate(dataclasses.replace(c, f_number=4.0)) == pytest.approx(ph.electron_rate(c) / 4)
    # the standard design's 10.7 ke- at 75.46 dB dynamic range: read noise 1.8 e-
    assert 10_700.0 / 10 ** (75.46 / 20) == pytest.approx(s.read_noise_e, abs=0.01)


def test_camera_collects_photometric_electrons():
    from plvo_bench.render.camera_model import Exposure, apply_camera_model

    # 10 cd/m2 for 1 ms at gain 1, f/2, T 0.9: 10 x 0.1767 lux x 1e-3 s x 34,080 = 60.2 e-
    c = cond("clear", exposure="0.001", gamma=1.0, read_noise_e=0.0, dark_current_e_s=0.0, full_well_e=1000.0)
    e = 10.0 * ph.sensor_illuminance_lux(1.0, 2.0, 0.9) * 1e-3 * c.sensor_e_per_lux_s
    assert Exposure(1e-3, 1.0).scale(c) * c.full_well_e * 10.0 == pytest.approx(e, rel=1e-6)
    img = apply_camera_model(np.full((200, 200, 3), 10.0, np.float32), c, np.random.default_rng(0))
    signal = img.gray_u8.astype(float) / 255 * c.full_well_e
    assert signal.mean() == pytest.approx(e, rel=0.02)
    assert signal.std() == pytest.approx(math.sqrt(e), rel=0.1)  # shot noise of 60 electrons (+ quantisation)


# ----------------------------------------------------------------------------- spot profiles


def test_untextured_spot_flux_matches_the_closed_form():
    # Mitsuba's spot: 1 inside beam, linear in angle to 0 at cutoff.
    # Phi / I0 = 2 pi [1 + (sin b - sin c) / (c - b)]
    for cut, beam in ((60.0, 45.0), (30.0, 10.0), (80.0, 79.0)):
        p = ph.SpotProfile("plain", cut, beam)
        b, c = np.radians(beam), np.radians(cut)
        exact = 2 * np.pi * (1 + (np.sin(b) - np.sin(c)) / (c - b))
        assert ph.profile_solid_angle_sr(p) == pytest.approx(exact, rel=2e-3)


def test_lamp_profile_is_the_stated_batwing_and_its_flux_is_its_integral():
    p = ph.street_lamp_profile(70.0)
    th = np.radians(np.arange(0.5, 70.0, 0.5))
    d = np.stack([np.sin(th), np.zeros_like(th), np.cos(th)], axis=1)
    want = np.minimum(1 / np.cos(th) ** 3, ph.LAMP_PEAK_RATIO) / ph.LAMP_PEAK_RATIO
    fade = np.clip((70.0 - np.degrees(th)) / ph.LAMP_FADE_DEG, 0, 1)
    np.testing.assert_allclose(p.relative(d), want * fade, atol=0.01)  # bilinear texture within 1 %
    # flux: a 1D radial quadrature of the analytic profile, independent of the texture lookup
    t = np.linspace(0, np.radians(70.0), 20001)
    rel = np.minimum(1 / np.cos(t) ** 3, ph.LAMP_PEAK_RATIO) / ph.LAMP_PEAK_RATIO
    rel *= np.clip((70.0 - np.degrees(t)) / ph.LAMP_FADE_DEG, 0, 1)
    omega = 2 * np.pi * np.trapezoid(rel * np.sin(t), t)
    assert ph.profile_solid_angle_sr(p) == pytest.approx(omega, rel=5e-3)
    assert ph.lamp_peak_intensity_cd(6000.0, 70.0) == pytest.approx(6000.0 / ph.profile_solid_angle_sr(p))


def test_low_beam_has_a_sharp_cut_off_and_the_stated_screen_illuminance():
    p = ph.low_beam_profile()

    def rel(h_deg, v_deg):
        h, v = np.radians(h_deg), np.radians(v_deg)
        return float(p.relative(np.array([[np.sin(h) * np.cos(v), np.sin(v), np.cos(h) * np.cos(v)]]))[0])

    assert rel(0, ph.LOW_BEAM_HOTSPOT_DEG) == pytest.approx(1.0, abs=0.01)
    cut = ph.LOW_BEAM_CUTOFF_LINE_DEG
    assert rel(0, cut - 0.3) > 10 * rel(0, cut + 0.3)  # a factor > 10 across 0.6 deg
    assert rel(0, 1.0) <= 1.01 * ph.LOW_BEAM_GLARE_RATIO  # glare towards an oncoming driver
    assert rel(-20, -1.5) == pytest.approx(rel(20, -1.5), rel=1e-3)  # symmetric left / right
    # default pair: 20-30 lux on a screen 25 m ahead of the camera (ECE-style photometry)
    lux = ph.beam_screen_lux(cond("night_unlit"), 25.0, baseline_m=0.5)
    assert 20.0 <= lux <= 30.0
    # two lamps of I_peak at 25 - 1.8 m: 2 I / d^2
    assert lux == pytest.approx(2 * 7500.0 / (25.0 - ph.EGO_HEADLIGHT_AHEAD_M) ** 2, rel=0.03)


def test_profile_lookup_matches_mitsubas_spot():
    import mitsuba as mi

    from plvo_bench.render import select_variant
    from plvo_bench.render.scene import _profile_texture

    select_variant("auto")
    rng = np.random.default_rng(3)
    for p in (ph.street_lamp_profile(70.0), ph.low_beam_profile()):
        e = mi.load_dict(
            {
                "type": "spot",
                "intensity": {"type": "rgb", "value": [2.0, 2.0, 2.0]},
                "cutoff_angle": p.cutoff_deg,
                "beam_width": p.beam_deg,
                "texture": _profile_texture(p),
            }
        )
        d = rng.normal(size=(2000, 3)) * [0.4, 0.4, 0.0] + [0.0, 0.0, 1.0]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        it = dr_interaction(mi, 10.0 * d)
        _, w = e.sample_direction(it, mi.Point2f(0.5, 0.5))
        got = np.array(w)[0] * 100.0 / 2.0  # weight = I / dist^2 at 10 m, intensity 2
        want = p.relative(d)
        assert np.abs(got - want).max() < 2e-4 * max(1.0, want.max()), p.name


def dr_interaction(mi, points: np.ndarray):
    it = mi.Interaction3f()
    it.p = mi.Point3f(*np.asarray(points, np.float32).T)
    return it


# ----------------------------------------------------------------------------- lux meter


def test_point_lamp_follows_the_inverse_square_and_cosine_laws():
    h, intensity = 8.0, 1000.0
    w = make_world([lamp([0.0, 0.0, h], kind="point")])
    m = ph.RoadMeter(w, baseline_m=0.5)
    c = dark(lamps_on=True, lamp_flux_lm=4 * np.pi * intensity)  # isotropic: I = flux / 4 pi
    for r in (0.0, 3.0, 8.0, 20.0):
        p = np.array([r, 0.0, ph.METER_HEIGHT_M])
        d = h - ph.METER_HEIGHT_M
        want = intensity * d / (r**2 + d**2) ** 1.5  # I cos(theta) / dist^2
        got = at(m, c, p)
        assert got.by_source["street_lamp"] == pytest.approx(want, rel=1e-9)
        assert got.lux == pytest.approx(want, rel=1e-9)


def test_spot_lamp_reads_its_profile_and_is_shadowed():
    h = 8.0
    box = box_mesh([4.0, 0.0, 2.0], [1.0, 1.0, 4.0])  # between the lamp and a point at x = 6
    w = make_world([lamp([0.0, 0.0, h])], extra=[box])
    m = ph.RoadMeter(w, baseline_m=0.5)
    c = dark(lamps_on=True, lamp_flux_lm=6000.0)
    i0 = ph.lamp_peak_intensity_cd(6000.0, 70.0)
    d = h - ph.METER_HEIGHT_M
    for y in (0.0, 5.0, 12.0):  # off the box's shadow
        th = np.arctan2(y, d)
        rel = min(1 / np.cos(th) ** 3, ph.LAMP_PEAK_RATIO) / ph.LAMP_PEAK_RATIO
        want = i0 * rel * np.cos(th) ** 3 / d**2
        assert at(m, c, [0.0, y, ph.METER_HEIGHT_M]).lux == pytest.approx(want, rel=0.01)
    assert at(m, c, [6.0, 0.0, ph.METER_HEIGHT_M]).lux == 0.0  # the box's shadow
    unshadowed = ph.RoadMeter(w, baseline_m=0.5, shadows=False)
    assert at(unshadowed, c, [6.0, 0.0, ph.METER_HEIGHT_M]).lux > 0.0


def test_sun_and_sky_match_the_closed_forms():
    w = make_world()
    m = ph.RoadMeter(w, baseline_m=0.5)
    c = cond("clear", sun_elevation_deg=30.0, sun_illuminance_lux=80_000.0, sky_luminance_cd_m2=4000.0)
    got = at(m, c, [0.0, 0.0, ph.METER_HEIGHT_M])
    assert got.by_source["sun"] == pytest.approx(80_000.0 * np.sin(np.radians(30.0)), rel=1e-9)
    assert got.sky_view == 1.0
    assert got.by_source["sky"] == pytest.approx(np.pi * 4000.0, rel=1e-9)  # E = pi L, open plane
    # a long wall (2 km) of height H at distance D blocks elevations below beta:
    # sky view factor of a horizontal element (2D): (1 + cos beta) / 2
    H, D = 12.0, 6.0
    wall = box_mesh([D + 0.5, 0.0, H / 2], [1.0, 2000.0, H])
    m2 = ph.RoadMeter(make_world(extra=[wall]), baseline_m=0.5)
    got2 = at(m2, c, [0.0, 0.0, ph.METER_HEIGHT_M])
    beta = np.arctan2(H - ph.METER_HEIGHT_M, D)
    assert got2.sky_view == pytest.approx((1 + np.cos(beta)) / 2, abs=0.01)
    # the sun at azimuth 135 deg (behind-left of the point, away from the wall): unshadowed
    assert got2.by_source["sun"] == pytest.approx(got.by_source["sun"])
    low_east = dataclasses.replace(c, sun_azimuth_deg=0.0, sun_elevation_deg=20.0)  # behind the wall
    assert at(m2, low_east, [0.0, 0.0, ph.METER_HEIGHT_M]).by_source["sun"] == 0.0


def test_fog_glow_is_pi_l_on_an_open_plane():
    c = cond("fog", visibility_m=50.0)
    got = at(ph.RoadMeter(make_world(), baseline_m=0.5), c, [0.0, 0.0, ph.METER_HEIGHT_M])
    assert got.by_source["fog"] == pytest.approx(np.pi * c.fog_luminance_cd_m2, rel=1e-9)
    assert got.by_source["sun"] == got.by_source["sky"] == 0.0


def test_meter_reads_what_the_renderer_lights():
    """plvo_path's first-hit direct light is exact: on a Lambertian ground of albedo rho the
    rendered radiance is rho E / pi. Trace one ray to each meter point and compare."""
    import drjit as dr
    import mitsuba as mi

    from plvo_bench.render import select_variant
    from plvo_bench.render.scene import build_condition_scene
    from plvo_bench.scenario import RenderSpec

    select_variant("auto")
    rho = 0.5
    box = box_mesh([14.0, 3.0, 2.0], [3.0, 2.0, 4.0])  # shadows (16, 5) from the lamp and the sun
    w = make_world([lamp([12.0, -4.0, 8.0])], extra=[box], albedo=rho)
    pts = np.array([[x, y, 0.0] for x in (4.0, 8.0, 12.0, 16.0, 24.0) for y in (-4.0, -1.0, 2.0, 5.0)])
    rig = StereoRig(Intrinsics.from_fov(16, 12, 90.0), 0.5)
    conds = {
        "lamp": dark(lamps_on=True),
        "ego": dark(ego_headlights_on=True),
        "sun": cond("clear", sky_luminance_cd_m2=0.0, sun_elevation_deg=35.0, sun_azimuth_deg=200.0),
    }
    meter = ph.RoadMeter(w, baseline_m=rig.baseline)
    for name, c in conds.items():
        built = build_condition_scene(w, rig, c, RenderSpec(max_depth=2), spp=1, cache_dir=Path("."))
        scene = mi.load_dict(built.scene_dict)  # ego lights at T_local: the vehicle frame is the world's (T_CAM)
        o = pts + [0.0, 0.0, 30.0]  # straight down onto each point: nothing in the way
        d = np.repeat([[0.0, 0.0, -1.0]], len(pts), axis=0)
        ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(0, len(pts))
        L, _, _ = scene.integrator().sample(scene, sampler, ray, None, mi.Bool(True))
        dr.eval(L)
        e_render = np.pi / rho * ph.luminance_cd_m2(np.array(L).T.reshape(len(pts), 3))
        e_meter = np.array([meter.measure_point(c, 0.0, T_CAM, p + [0, 0, 1e-4]).lux for p in pts])
        assert e_meter.max() > 0 and (e_meter == 0).sum() < len(pts) - 3, name  # lit, and not trivially
        if name != "ego":
            assert e_meter[(pts[:, 0] == 16.0) & (pts[:, 1] == 5.0)] == 0.0  # in the box's shadow
        np.testing.assert_allclose(e_render, e_meter, rtol=2e-3, atol=1e-3 * e_meter.max(), err_msg=name)


# ----------------------------------------------------------------------------- keys and calibration


NEW_KEYS = {
    "sun_illuminance_lux": (-1.0, 200_000.0),
    "sky_luminance_cd_m2": (-1.0, 1e6),
    "fog_luminance_cd_m2": (-1.0, 1e6),
    "lamp_flux_lm": (-1.0, 1e6),
    "headlight_intensity_cd": (-1.0, 1e7),
    "lit_window_share": (-0.1, 1.5),
    "window_luminance_cd_m2": (-1.0, 1e6),
    "sensor_e_per_lux_s": (0.0, 1e9),
    "f_number": (0.1, 100.0),
    "lens_transmittance": (0.0, 1.5),
}


@pytest.mark.parametrize("key", sorted(NEW_KEYS))
def test_new_keys_are_range_checked_naming_the_key(tmp_path, key):
    for bad in (*NEW_KEYS[key], "nan"):
        p = tmp_path / "s.toml"
        p.write_text(f"[conditions.night]\n{key} = {bad}\n")
        with pytest.raises(ScenarioError, match=rf"conditions\.night\.{key}'"):
            load_scenario(p)
    lo, hi, _ = _CONDITION_RANGES[key]
    for ok in (lo, hi):
        p.write_text(f"[conditions.night]\n{key} = {ok}\n")
        assert getattr(load_scenario(p).conditions["night"], key) == ok


def test_every_condition_number_has_a_range():
    hints = typing.get_type_hints(ConditionSpec)
    numeric = {f.name for f in dataclasses.fields(ConditionSpec) if hints[f.name] in (int, float)}
    assert numeric == set(_CONDITION_RANGES)


@pytest.mark.parametrize("old, new", [("sun_irradiance", "sun_illuminance_lux"), ("light_level", "delete the key")])
def test_renamed_keys_say_what_to_write(tmp_path, old, new):
    p = tmp_path / "s.toml"
    p.write_text(f"[conditions.night]\n{old} = 1.0\n")
    with pytest.raises(ScenarioError, match=rf"conditions\.night\.{old}'.*{new}"):
        load_scenario(p)
    p.write_text("[conditions.night]\nlux = 1.0\n")
    with pytest.raises(ScenarioError, match="one of the known keys"):
        load_scenario(p)


def test_night_kinds():
    lit, unlit = cond("night"), cond("night_unlit")
    assert lit.lamps_on and lit.lit_window_share > 0 and lit.ego_headlights_on and lit.headlights_on
    assert not unlit.lamps_on and unlit.lit_window_share == 0 and unlit.ego_headlights_on
    # moonless sky: 0.001-0.01 lux on an open plane
    assert 0.001 <= np.pi * unlit.sky_luminance_cd_m2 <= 0.01


def test_default_scenario_first_frame_in_the_target_ranges():
    from plvo_bench.seeding import derive_seed
    from plvo_bench.world import build_world, plan_drive

    sc = load_scenario(ROOT / "scenarios" / "default.toml")
    world = build_world(sc.world, derive_seed(sc.meta.seed, "world"))  # as the render job does
    drive = plan_drive(world, sc.drive, sc.camera, derive_seed(sc.meta.seed, "drive"))
    m = ph.RoadMeter(world, baseline_m=sc.camera.baseline_m)
    t, T = float(drive.timestamps[0]), drive.T_world_left[0]

    def lux(kind):
        c = sc.conditions.get(kind) or cond(kind)
        if c.sun_azimuth_relative:  # glare: the azimuth is relative to the first heading
            heading = np.degrees(np.arctan2(T[1, 2], T[0, 2]))
            c = dataclasses.replace(c, sun_azimuth_deg=heading + c.sun_azimuth_deg, sun_azimuth_relative=False)
        return m.measure(c, t, T)[0]

    assert 10_000 <= lux("clear").lux <= 100_000
    assert 10_000 <= lux("glare").lux <= 100_000
    lit = lux("night")
    assert 5 <= lit.by_source["street_lamp"] <= 50 and 5 <= lit.lux <= 50
    unlit = lux("night_unlit")
    assert unlit.outside_headlights_lux < 1.0 and unlit.by_source["street_lamp"] == 0.0
    assert unlit.by_source["ego_headlight"] > 1.0  # 10 m ahead lies in the ego beam


def test_lit_windows_are_seeded_whole_windows():
    # three windows, the middle one split into two panes that share an edge
    q = [quad_mesh([[0, 0, z], [1, 0, z], [1, 0, z + 1], [0, 0, z + 1]]) for z in (0.0, 3.0)]
    q += [quad_mesh([[x, 0, 6], [x + 0.5, 0, 6], [x + 0.5, 0, 7], [x, 0, 7]]) for x in (0.0, 0.5)]
    V = np.concatenate([m[0] for m in q])
    F = np.concatenate([m[1] + 4 * k for k, m in enumerate(q)])
    groups = ph.window_groups(V, F)
    assert len(np.unique(groups)) == 3 and groups[4] == groups[6]
    obj = WorldObject("glass", 7, "window", V, F, "glass")
    a, b = ph.lit_window_faces(obj, 0.5, 11), ph.lit_window_faces(obj, 0.5, 11)
    np.testing.assert_array_equal(a, b)
    assert a[4] == a[5] == a[6] == a[7]
    assert not ph.lit_window_faces(obj, 0.0, 11).any() and ph.lit_window_faces(obj, 1.0, 11).all()


# ----------------------------------------------------------------------------- light cells (item 8)


def test_light_grid_lists_every_light_that_reaches_a_cell():
    rng = np.random.default_rng(5)
    lights = []
    for k in range(30):  # street lamps (down) and headlights (horizontal, random headings)
        T = np.eye(4)
        if k % 3:
            T[:3, :3] = ph.frame_with_z(np.array([0.0, 0.0, -1.0]))
            T[:3, 3] = [rng.uniform(0, 120), rng.uniform(0, 120), 8.1]
            lights.append(
                ph.PhysLight(f"l{k}", "street_lamp", "spot", T, None, 2000.0, np.ones(3), ph.street_lamp_profile(70.0))
            )
        else:
            a = rng.uniform(0, 2 * np.pi)
            T[:3, :3] = ph.frame_with_z(np.array([np.cos(a), np.sin(a), 0.0]))
            T[:3, 3] = [rng.uniform(0, 120), rng.uniform(0, 120), 0.65]
            lights.append(
                ph.PhysLight(f"h{k}", "headlight", "spot", T, None, 7500.0, np.ones(3), ph.low_beam_profile())
            )
    g = ph.LightGrid.over(np.array([[0.0, 0.0, 0.0], [120.0, 120.0, 24.0]]))
    idx, rank, missed = g.table(lights, [pl.T_local for pl in lights])
    assert np.all(np.diff(rank, axis=1) <= 0)  # best ranked first
    assert ((idx >= 0) == (rank > 0)).all()
    pts = np.column_stack([rng.uniform(0, 120, 4000), rng.uniform(0, 120, 4000), rng.uniform(0, 24, 4000)])
    cell = (
        (np.floor((pts[:, 0] - g.x0) / g.cell_m) * g.ny + np.floor((pts[:, 1] - g.y0) / g.cell_m)) * g.nz
        + np.floor((pts[:, 2] - g.z0) / g.layer_m)
    ).astype(int)
    checked = 0
    for j, pl in enumerate(lights):
        d = (pts - pl.T_local[:3, 3]) @ pl.T_local[:3, :3]
        lit = pl.profile.relative(d) > 0
        full = missed[cell] > 0  # a full list may leave a light out: that is the stated bias
        for i in np.flatnonzero(lit & ~full):
            assert j in idx[cell[i]], (pl.key, pts[i])
            checked += 1
    assert checked > 1000
    assert (missed == 0).mean() > 0.95  # 16 slots hold every reaching light almost everywhere


def test_light_cells_render_what_every_light_renders():
    """At a camera ray's hit the cells evaluate every listed light exactly: with nothing
    dropped, the direct light equals the per-light loop's (same rays, same seed)."""
    import plvo_bench.render.renderer as R
    from plvo_bench.render import ConditionRenderer
    from plvo_bench.scenario import RenderSpec

    lamps = [lamp([x, y, 8.1]) for x in (0.0, 30.0, 60.0) for y in (-6.0, 6.0)]
    w = make_world(lamps, extra=[box_mesh([20.0, 0.0, 2.0], [3.0, 3.0, 4.0])])
    rig = StereoRig(Intrinsics.from_fov(48, 36, 90.0), 0.5)
    c = dark(lamps_on=True, ego_headlights_on=True, denoiser="off", spp=0)
    out = {}
    try:
        for cells in (False, True):
            R.USE_LIGHT_CELLS = cells
            r = ConditionRenderer(w, rig, c, RenderSpec(spp=1, max_depth=2), cache_dir=Path("."), seed=2)
            out[cells] = r.render(0.0, T_CAM, frame_index=0).left
            if cells:
                assert r._scene._grid is not None and max(r._scene.cell_dropped_lux) == 0.0
    finally:
        R.USE_LIGHT_CELLS = True
    assert out[False].max() > 0
    np.testing.assert_allclose(out[True], out[False], rtol=1e-4, atol=1e-6 * out[False].max())
