"""Scenario files: every shipped one validates; malformed ones give errors naming file and key."""

from pathlib import Path

import pytest

from plvo_bench.errors import ScenarioError
from plvo_bench.scenario import ALL_KINDS, CONDITION_KINDS, load_scenario

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "scenarios").glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_scenarios_validate(path):
    s = load_scenario(path)
    assert s.conditions, "every scenario renders at least one condition"
    assert all(c.kind in ALL_KINDS for c in s.conditions.values())


def test_required_scenarios_are_shipped():
    names = {p.stem for p in SHIPPED}
    assert {"tiny", "default", "canyon", "bridge"} <= names
    for name in ("tiny", "default", "canyon", "bridge"):
        kinds = {c.kind for c in load_scenario(ROOT / "scenarios" / f"{name}.toml").conditions.values()}
        # night_unlit (issue 22) is in tiny and default; canyon and bridge keep the nightly's four.
        # fog_night and wet (extra kinds, issue 22 items 4 and 5) are in default (every kind the
        # suite has) and fog_night in tiny.
        extra = {"tiny": {"fog_night"}, "default": {"fog_night", "wet"}}.get(name, set())
        later = {"tiny": set(), "default": set()}.get(name, {"night_unlit"})
        want = (set(CONDITION_KINDS) - later) | extra
        assert kinds == want, name


def _write(tmp_path, text):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "text, key, expected",
    [
        ("[camera]\nwidth = 'wide'\n", "camera.width", "an integer"),
        ("[camera]\nwidht = 640\n", "camera.widht", "one of the known keys"),
        ("[drive]\nframes = 1\n", "drive.frames", "at least 2"),
        ("[conditions.rain]\n", "conditions.rain.kind", "clear | fog | night | night_unlit | glare | fog_night | wet"),
        ("[conditions.fog]\nvisibility_m = -3\n", "conditions.fog.visibility_m", "a visibility in [1, 100000]"),
        ("[conditions.fog]\nvisibility_m = nan\n", "conditions.fog.visibility_m", "a visibility in [1, 100000]"),
        ("[conditions.night]\nexposure = 'bright'\n", "conditions.night.exposure", '"auto" or an exposure time'),
        ("[conditions.night]\nfull_well_e = 0\n", "conditions.night.full_well_e", "a full-well capacity"),
        ("[conditions.night]\nread_noise_e = inf\n", "conditions.night.read_noise_e", "a read noise in"),
        ("[conditions.glare]\nbloom_strength = inf\n", "conditions.glare.bloom_strength", "a bloom strength"),
        ("[conditions.clear]\ngamma = 0\n", "conditions.clear.gamma", "a gamma in"),
        ("[conditions.clear]\ndenoiser = 'magic'\n", "conditions.clear.denoiser", "off | color | aux"),
        ("[conditions.fog]\nfog_luminance_cd_m2 = 0\n", "conditions.fog.fog_luminance_cd_m2", "only light in fog"),
        ("[render]\nspp = 1000000000\n", "render.spp", "samples per pixel"),
        ("[render]\nspp = 4096\n[camera]\nwidth = 8192\nheight = 8192\n", "render.spp", "at most 2^31 samples"),
        ("[render]\nmax_depth = 0\n", "render.max_depth", "path depth"),
        ("[render]\nintegrator = 'pbrt'\n", "render.integrator", "auto | plvo | mitsuba"),
        ("[render]\nvariant = 'vulkan'\n", "render.variant", "llvm_ad_rgb"),
        ("[weather]\nrain = 1\n", "weather", "one of the sections"),
        ("[camera\nwidth = 3\n", "<syntax>", "valid TOML"),
    ],
)
def test_malformed_scenarios_name_file_and_key(tmp_path, text, key, expected):
    p = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert str(p) in msg and f"'{key}'" in msg and expected in msg


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="existing scenario"):
        load_scenario(tmp_path / "nope.toml")


def test_condition_kind_defaults_layer_under_file_values(tmp_path):
    p = _write(tmp_path, "[conditions.dusk]\nkind = 'night'\nlamp_flux_lm = 10000.0\n")
    c = load_scenario(p).conditions["dusk"]
    assert c.kind == "night" and c.lamps_on and c.lamp_flux_lm == 10000.0 and c.sun_illuminance_lux == 0.0
