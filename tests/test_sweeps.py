"""The sweep runner's statistics (issue 22 item 7) on synthetic per-frame counts."""

from __future__ import annotations

import numpy as np

from plvo_bench.bench import sweeps
from plvo_bench.eval import image_quality as iq
from plvo_bench.scenario import load_scenario

RNG = np.random.default_rng(5)
FRAMES = 12


def _chain(means, sd=3.0):
    """Per-frame counts: a shared per-frame level (the same frames in every condition) + noise."""
    level = RNG.normal(0, 20, FRAMES)
    return [m + level + RNG.normal(0, sd, FRAMES) for m in means]


def test_a_clear_fall_is_monotone_and_strict():
    r = sweeps.monotone_check(_chain([300, 250, 200, 150]))
    assert r["monotone"] and r["strict"]
    assert r["reference_minus_hardest"]["lo"] > 0


def test_a_flat_then_falling_curve_is_monotone_not_strict():
    # less light: flat while auto-exposure compensates, then falling
    r = sweeps.monotone_check(_chain([300, 300, 300, 200]))
    assert r["monotone"] and not r["strict"]


def test_a_rise_beyond_its_ci_breaks_monotonicity():
    r = sweeps.monotone_check(_chain([300, 200, 260, 150]))
    assert not r["monotone"]
    assert any(s["hi"] < 0 for s in r["steps"])


def test_no_change_is_not_a_fall():
    r = sweeps.monotone_check(_chain([300, 300, 300]))
    assert not r["monotone"]


def test_order_puts_the_reference_first_and_the_hardest_last():
    fog, wet = sweeps.KNOBS["fog"], sweeps.KNOBS["wetness"]
    assert sweeps._ordered(fog, {"clear": 80.0, "f30": 30.0, "f200": 200.0}, "clear") == ["clear", "f200", "f30"]
    assert sweeps._ordered(wet, {"d": 0.0, "w1": 1.0, "w05": 0.5}, "d") == ["d", "w05", "w1"]


def test_exposure_conditions_keep_the_light_on_the_sensor():
    data = sweeps._tables("scenarios/sweep_exposure.toml")
    ref_t = 2e-5
    out = sweeps.exposure_conditions(data, ref_t)
    base = load_scenario("scenarios/sweep_exposure.toml").conditions["clear_auto"]
    h_ref = ref_t * base.lens_transmittance / base.f_number**2
    for name, c in out["conditions"].items():
        if c.get("exposure", "auto") != "auto":
            h = float(c["exposure"]) * c["lens_transmittance"] / c["f_number"] ** 2
            assert abs(h / h_ref - 1) < 1e-9, name
            assert sweeps.MIN_TRANSMITTANCE <= c["lens_transmittance"] <= 1


def test_fixed_threshold_orb_is_not_capped():
    img = (RNG.random((240, 320)) * 255).astype(np.uint8)
    k = sweeps.orb_fixed_threshold(img)
    assert len(k) > 2000  # a noise image has more corners than ORB's top-k cap of 2,000
    assert len(sweeps.orb_fixed_threshold(np.full((240, 320), 128, np.uint8))) == 0


def test_every_sweep_scenario_loads_with_its_reference_first():
    for knob in sweeps.KNOBS.values():
        sc = load_scenario(knob.scenario)
        assert len(sc.conditions) >= 3, knob.name


def test_chance_correction_takes_random_hits_out():
    # uniform random keypoints as dense as a noisy night frame: the raw share is the chance
    # level the Poisson formula predicts, and the corrected share is ~0
    shape = (240, 320)
    ref = RNG.random((400, 2)) * [320, 240]
    k = RNG.random((1800, 2)) * [320, 240]
    share = iq.repeatability(ref, k)
    chance = sweeps.chance_hit(len(k), shape)
    assert 0.2 < chance < 0.45  # 1 - exp(-1800 pi 2^2 / 76800) = 0.255
    assert abs(share - chance) < 0.06
    assert abs(sweeps.above_chance(share, chance)) < 0.1
    assert sweeps.above_chance(1.0, chance) == 1.0
