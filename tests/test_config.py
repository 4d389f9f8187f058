"""One strict config mechanism: unknown keys and wrong types fail at construction with
one line naming the component and the known keys; every shipped method still builds."""

from __future__ import annotations

import numpy as np
import pytest

from plvo_bench.conventions import Intrinsics, StereoRig
from plvo_bench.errors import ConfigError
from plvo_bench.features import LINE_DESCRIPTORS, LINE_DETECTORS, POINT_FEATURES
from plvo_bench.matching import LINE_MATCHERS, POINT_MATCHERS
from plvo_bench.registry import merge_config
from plvo_bench.vo import StereoVO, VOConfigError, get_method, list_methods

CASES = [
    (POINT_FEATURES, "orb", "max_keypoints"),
    (LINE_DETECTORS, "lsd", "min_length"),
    (LINE_DESCRIPTORS, "lbd", "width_of_band"),
    (POINT_MATCHERS, "mnn", "ratio"),
    (LINE_MATCHERS, "lbd-nn", "max_angle_deg"),
]


@pytest.mark.parametrize("registry,name,known", CASES)
def test_unknown_key_names_component_and_known_keys(registry, name, known):
    with pytest.raises(ConfigError, match=rf"{registry.kind} '{name}'.*unknown key 'nope'.*{known}") as e:
        registry.create(name, nope=1)
    assert "\n" not in str(e.value)


def test_the_issue_example_fails():
    with pytest.raises(ConfigError, match="unknown key 'max_keypoint'.*max_keypoints"):
        POINT_FEATURES.create("orb", max_keypoint=500)
    assert POINT_FEATURES.create("orb", max_keypoints=500).conf["max_keypoints"] == 500


def test_wrong_types_fail_and_int_is_a_float():
    with pytest.raises(ConfigError, match="'max_keypoints': expected int, got '500'"):
        POINT_FEATURES.create("orb", max_keypoints="500")
    with pytest.raises(ConfigError, match="'mutual': expected bool, got 1"):
        POINT_MATCHERS.create("mnn", mutual=1)
    with pytest.raises(ConfigError, match="'refine': expected string"):
        LINE_DETECTORS.create("lsd", refine=True)
    assert LINE_DETECTORS.create("lsd", min_length=25).conf["min_length"] == 25
    assert POINT_MATCHERS.create("mnn", max_distance=40).conf["max_distance"] == 40  # None: any


def test_nested_defaults_merge_recursively():
    with pytest.raises(ConfigError, match=r"unknown key 'denoise\.mod'.*mode"):
        LINE_DETECTORS.create("lsd", denoise={"mod": "off"})
    c = LINE_DETECTORS.create("lsd", denoise={"mode": "off"}).conf["denoise"]
    assert c["mode"] == "off" and c["threshold"] == 15.0
    d = {"a": {"b": 1.0}, "l": [1, 2]}
    assert merge_config("x", d, {"a": {"b": 2}, "l": (3,)}) == {"a": {"b": 2}, "l": (3,)}
    assert d == {"a": {"b": 1.0}, "l": [1, 2]}  # defaults untouched
    with pytest.raises(ConfigError, match="x: config key 'l': expected list, got 3"):
        merge_config("x", d, {"l": 3})


def _rig() -> StereoRig:
    return StereoRig(Intrinsics(320, 240, 400.0, 400.0, 160.0, 120.0), baseline=0.5)


def test_vo_sections_are_strict():
    with pytest.raises(VOConfigError, match=r"run_vo config: unknown key 'stereo\.row_tl'.*row_tol"):
        StereoVO(_rig(), "orb", config={"stereo": {"row_tl": 2.0}})
    with pytest.raises(VOConfigError, match="'tracking.threads': expected int"):
        StereoVO(_rig(), "orb", config={"tracking": {"threads": "2"}})
    with pytest.raises(ConfigError, match="point feature 'orb'.*unknown key 'nfeatures'"):
        StereoVO(_rig(), "orb", config={"point_feature": {"nfeatures": 10}})
    vo = StereoVO(_rig(), "orb", config={"stereo": {"row_tol": 2}})
    assert vo.stereo_conf["row_tol"] == 2 and vo.stereo_conf["d_max"] == 128.0


@pytest.mark.parametrize("name", sorted(n for n in list_methods() if not get_method(n).external))
def test_every_shipped_method_builds(name):
    """Every method the VO pipeline runs (external peers have their own runner)."""
    spec = get_method(name)
    vo = StereoVO(_rig(), spec, config={"tracking": {"threads": 1}})
    assert vo.config["method"]["name"] == name
    assert np.isfinite(vo.stereo_conf["d_max"])


def test_registry_refuses_a_name_clash_but_not_the_same_factory_again():
    from plvo_bench.registry import Registry

    reg: Registry = Registry("widget")

    def make(**kw):
        return kw

    def other(**kw):
        return kw

    reg.register("a")(make)
    reg.register("a")(make)  # a module imported twice registers the same code again
    with pytest.raises(ValueError, match="registered twice"):
        reg.register("a")(other)
    assert reg.create("a", x=1) == {"x": 1}
