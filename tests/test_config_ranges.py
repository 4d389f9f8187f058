"""Every number a user can set has both ends checked (issue 9): one-line errors, no NaN."""

from __future__ import annotations

import math

import pytest

from plvo_bench.errors import ConfigError
from plvo_bench.jobs.train_matcher import TrainConfigError, load_config
from plvo_bench.learned import data as learned_data
from plvo_bench.learned import homography_data as learned_homography
from plvo_bench.learned import train as learned_train
from plvo_bench.registry import check_range, merge_config, unranged_keys

D = {"a": 1.0, "n": 4, "l": [1, 2], "t": {"b": 2.0}, "s": "x"}
R = {"a": (0.0, 10.0), "n": (1, 8), "l": (1, 5), "t.b": (0.0, 3.0)}


@pytest.mark.parametrize(
    "over, msg",
    [
        ({"a": math.nan}, "key 'a': expected a finite number, got nan"),
        ({"a": math.inf}, "key 'a': expected a finite number"),
        ({"a": 1e300}, r"key 'a': expected a number in \[0, 10\]"),
        ({"n": 0}, r"key 'n': expected a number in \[1, 8\], got 0"),
        ({"l": [1, 9]}, r"key 'l': expected a number in \[1, 5\], got 9"),
        ({"t": {"b": -1}}, r"key 't.b': expected a number in \[0, 3\]"),
    ],
)
def test_out_of_range_values_fail_in_one_line(over, msg):
    with pytest.raises(ConfigError, match=msg):
        merge_config("comp", D, over, ranges=R)


def test_in_range_values_and_ends_pass():
    c = merge_config("comp", D, {"a": 10, "n": 1, "l": [5], "t": {"b": 0.0}}, ranges=R)
    assert c["a"] == 10 and c["n"] == 1 and c["l"] == [5] and c["t"]["b"] == 0.0


def test_undeclared_numbers_must_still_be_finite():
    with pytest.raises(ConfigError, match="finite"):
        merge_config("comp", {"x": 1.0}, {"x": -math.inf})
    check_range("comp", "x", "not a number", None)  # strings are the type check's business


def test_unranged_keys_finds_missing_and_stray_ranges():
    assert unranged_keys(D, R) == []
    assert unranged_keys(D, {"a": (0, 1)}) == ["n", "l", "t.b"]
    assert unranged_keys({"a": 1}, {"a": (0, 1), "zz": (0, 1)}) == ["zz (no such key)"]


@pytest.mark.parametrize(
    "defaults, ranges",
    [
        (learned_train.DEFAULT_CONF, learned_train.CONF_RANGES),
        (learned_data.DEFAULT_CONF, learned_data.CONF_RANGES),
        (learned_homography.DEFAULT_CONF, learned_homography.CONF_RANGES),
        (learned_train.STAGE_DEFAULT, learned_train.STAGE_RANGES),
    ],
)
def test_training_numbers_all_have_ranges_that_hold_the_defaults(defaults, ranges):
    assert unranged_keys(defaults, ranges) == []
    merge_config("defaults", defaults, {k: v for k, v in defaults.items() if v is not None}, ranges=ranges)


@pytest.mark.parametrize(
    "section, key, value",
    [
        ("train", "lr", 30.0),
        ("train", "steps", 0),
        ("train", "max_points", 10**9),
        ("data", "pos_px", math.nan),
        ("data", "gaps", [0, 1]),
        ("homography", "min_scale", 0.0),
        ("homography", "perspective", 0.9),
        ("homography", "noise_std", math.nan),
    ],
)
def test_training_config_file_values_are_range_checked(tmp_path, section, key, value):
    p = tmp_path / "t.toml"
    lit = "nan" if isinstance(value, float) and math.isnan(value) else repr(value)
    p.write_text(f"[{section}]\n{key} = {lit}\n")
    with pytest.raises(TrainConfigError, match=f"{p}: training config: config key '{section}.{key}'"):
        load_config(p)


# ----------------------------------------------------------------------------- components


def _components() -> list[tuple[str, dict, dict]]:
    """(name, default config, declared ranges) of every registered component with its own
    defaults, the models the learned adapters delegate to, and the VO / module sections."""
    import plvo_bench.learned.register  # noqa: F401  (registers the learned components)
    from plvo_bench.features import LINE_DESCRIPTORS, LINE_DETECTORS, POINT_FEATURES, denoise
    from plvo_bench.learned import line_vote, lpoints
    from plvo_bench.learned.glue_matcher import GlueMatcher
    from plvo_bench.learned.lighterglue import LighterGlueMatcher
    from plvo_bench.learned.sold2_matcher import Sold2LineMatcher
    from plvo_bench.learned.xfeat_features import XFeatDense
    from plvo_bench.matching import LINE_MATCHERS, POINT_MATCHERS
    from plvo_bench.vo import pipeline

    out = []
    for reg in (POINT_FEATURES, LINE_DETECTORS, LINE_DESCRIPTORS, POINT_MATCHERS, LINE_MATCHERS):
        for name in reg.names():
            f = reg._factories[name]
            if getattr(f, "default_conf", None):
                out.append((f"{reg.kind} {name}", f.default_conf, f.conf_ranges))
    for cls in (GlueMatcher, LighterGlueMatcher, Sold2LineMatcher, XFeatDense):
        out.append((cls.__name__, cls.default_conf, cls.conf_ranges))
    vo = {k: v for k, v in pipeline.DEFAULT_CONF.items() if k in pipeline.VO_SECTIONS}
    out += [
        ("vo sections", vo, pipeline.CONF_RANGES),
        ("lpoints", lpoints.DEFAULT_CONF, lpoints.CONF_RANGES),
        ("line_vote", line_vote.DEFAULT_CONF, line_vote.CONF_RANGES),
        ("denoise", denoise.DEFAULT_CONF, denoise.CONF_RANGES),
    ]
    return out


def test_every_component_number_has_a_range_holding_its_default():
    comps = _components()
    assert len(comps) >= 18
    missing = {name: unranged_keys(d, r) for name, d, r in comps if unranged_keys(d, r)}
    assert not missing
    for name, d, r in comps:
        merge_config(name, d, d, ranges=r)  # the shipped defaults are inside their ranges


@pytest.mark.parametrize(
    "create, msg",
    [
        (
            lambda: __import__("plvo_bench.features", fromlist=["x"]).POINT_FEATURES.create("orb", max_keypoints=0),
            r"point feature 'orb': ORB: config key 'max_keypoints': expected a number in \[1, 100000\], got 0",
        ),
        (
            lambda: __import__("plvo_bench.features", fromlist=["x"]).LINE_DETECTORS.create(
                "lsd", denoise={"max_sigma": math.inf}
            ),
            "key 'denoise.max_sigma': expected a finite number",
        ),
        (
            lambda: __import__("plvo_bench.matching", fromlist=["x"]).POINT_MATCHERS.create("mnn", ratio=1.5),
            r"key 'ratio': expected a number in \[0, 1\]",
        ),
    ],
)
def test_out_of_range_component_values_fail_at_construction(create, msg):
    with pytest.raises(ConfigError, match=msg):
        create()


def test_vo_sections_check_ranges_in_method_and_run_configs():
    from plvo_bench.conventions import Intrinsics, StereoRig
    from plvo_bench.vo import StereoVO, VOConfigError

    rig = StereoRig(Intrinsics(320, 240, 400.0, 400.0, 160.0, 120.0), baseline=0.5)
    with pytest.raises(VOConfigError, match=r"key 'pose.pnp_confidence': expected a number in \[0, 1\]"):
        StereoVO(rig, "orb", config={"pose": {"pnp_confidence": 2.0}})
    with pytest.raises(VOConfigError, match="key 'stereo.d_max': expected a finite number"):
        StereoVO(rig, "orb", config={"stereo": {"d_max": math.nan}})
    with pytest.raises(VOConfigError, match=r"key 'tracking.threads': expected a number in \[1, 1024\]"):
        StereoVO(rig, "orb", config={"tracking": {"threads": 0}})
