"""Every number a user can set has both ends checked (issue 9): one-line errors, no NaN."""
from __future__ import annotations

import math

import pytest

from plvo_bench.errors import ConfigError
from plvo_bench.harness.train import TrainConfigError, load_config
from plvo_bench.learned import data as learned_data
from plvo_bench.learned import train as learned_train
from plvo_bench.registry import check_range, merge_config, unranged_keys

D = {"a": 1.0, "n": 4, "l": [1, 2], "t": {"b": 2.0}, "s": "x"}
R = {"a": (0.0, 10.0), "n": (1, 8), "l": (1, 5), "t.b": (0.0, 3.0)}


@pytest.mark.parametrize("over, msg", [
    ({"a": math.nan}, "key 'a': expected a finite number, got nan"),
    ({"a": math.inf}, "key 'a': expected a finite number"),
    ({"a": 1e300}, r"key 'a': expected a number in \[0, 10\]"),
    ({"n": 0}, r"key 'n': expected a number in \[1, 8\], got 0"),
    ({"l": [1, 9]}, r"key 'l': expected a number in \[1, 5\], got 9"),
    ({"t": {"b": -1}}, r"key 't.b': expected a number in \[0, 3\]"),
])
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


@pytest.mark.parametrize("defaults, ranges", [(learned_train.DEFAULT_CONF, learned_train.TRAIN_RANGES),
                                              (learned_data.DEFAULT_CONF, learned_data.DATA_RANGES)])
def test_training_numbers_all_have_ranges_that_hold_the_defaults(defaults, ranges):
    assert unranged_keys(defaults, ranges) == []
    merge_config("defaults", defaults, {k: v for k, v in defaults.items() if v is not None}, ranges=ranges)


@pytest.mark.parametrize("section, key, value", [("train", "lr", 30.0), ("train", "steps", 0),
                                                  ("train", "max_points", 10**9), ("data", "pos_px", math.nan),
                                                  ("data", "gaps", [0, 1])])
def test_training_config_file_values_are_range_checked(tmp_path, section, key, value):
    p = tmp_path / "t.toml"
    lit = "nan" if isinstance(value, float) and math.isnan(value) else repr(value)
    p.write_text(f"[{section}]\n{key} = {lit}\n")
    with pytest.raises(TrainConfigError, match=f"{p}: training config: config key '{section}.{key}'"):
        load_config(p)
