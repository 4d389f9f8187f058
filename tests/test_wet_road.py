"""Wet road (issue 22 item 5): the water changes the image, never the ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from plvo_bench.errors import ScenarioError
from plvo_bench.render import wet
from plvo_bench.scenario import load_scenario

_SCENARIO = """
[scenario]
name = "wet_gt"
seed = 11
[world]
blocks_x = 1
blocks_y = 1
block_size_m = 30.0
floors_min = 2
floors_max = 3
[drive]
frames = 2
turns = 0
stops = 0
[camera]
width = 96
height = 72
[render]
spp = 4
preview_spp = 2
"""
# Files of a sequence that are ground truth (or calibration): a function of the world and the
# drive only. The images, their contrast along GT lines, the manifest and the render key are not.
_NOT_GT = ("left", "right", "line_contrast", "manifest.json", "render_key.json")


def _render_alone(tmp: Path, name: str, table: str) -> Path:
    """Render one condition in its own root and cache, so no GT file can be shared by a link."""
    path = tmp / f"{name}.toml"
    path.write_text(_SCENARIO + f"[conditions.{name}]\n{table}")
    from plvo_bench.jobs.render import render_scenario

    render_scenario(path, tmp / name, progress=False, cache_dir=tmp / name / ".cache")
    return tmp / name / "wet_gt" / name


@pytest.fixture(scope="module")
def dry_and_wet(tmp_path_factory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("wet_gt")
    # the same lighting (kind clear) with and without water: only the road's BSDF differs
    return _render_alone(tmp, "clear", ""), _render_alone(tmp, "soaked", 'kind = "clear"\nroad_wetness = 1.0\n')


def _gt_files(seq: Path) -> list[Path]:
    return sorted(
        p.relative_to(seq) for p in seq.rglob("*") if p.is_file() and p.relative_to(seq).parts[0] not in _NOT_GT
    )


def test_wet_road_gt_files_are_byte_identical_to_clear(dry_and_wet):
    dry, soaked = dry_and_wet
    files = _gt_files(dry)
    assert {"depth", "instance", "lines", "lines3d.npz", "poses_left.tum"} <= {f.parts[0] for f in files}
    assert files == _gt_files(soaked)
    for f in files:
        assert (dry / f).read_bytes() == (soaked / f).read_bytes(), f"{f} differs between a dry and a wet road"


def test_wet_road_changes_the_road_pixels(dry_and_wet):
    import cv2

    dry, soaked = dry_and_wet
    inst = json.loads((dry / "instances.json").read_text())
    road = [int(k) for k, v in inst.items() if v["semantic"] == "road"]
    ids = cv2.imread(str(dry / "instance" / "left" / "000001.png"), cv2.IMREAD_UNCHANGED)
    on_road = np.isin(ids, road)
    assert on_road.mean() > 0.1, "the view must hold road"
    a, b = (cv2.imread(str(s / "left" / "000001.png"), cv2.IMREAD_GRAYSCALE).astype(float) for s in dry_and_wet)
    # wet asphalt is darker (light trapped under the film) and mirrors the bright sky at grazing
    # angles: the road changes by several levels, far more than the sensor noise between two renders
    road_change = np.abs(cv2.blur(a, (5, 5)) - cv2.blur(b, (5, 5)))[on_road].mean()
    assert road_change > 3.0
    man = json.loads((soaked / "manifest.json").read_text())
    assert man["condition_params"]["road_wetness"] == 1.0


def test_puddle_mask_is_deterministic_in_its_seed():
    a, b, c = wet.puddle_mask(7, 1.0, 128), wet.puddle_mask(7, 1.0, 128), wet.puddle_mask(8, 1.0, 128)
    assert np.array_equal(a, b)
    assert np.abs(a - c).mean() > 0.1, "another seed lays other puddles"


def test_puddle_mask_covers_its_share_and_tiles_without_a_seam():
    for w in (0.3, 0.7, 1.0):
        m = wet.puddle_mask(3, w, 256)
        assert abs(m.mean() - wet.puddle_share(w)) < 2e-3  # the rank-uniform noise makes a quantile a share
    assert not wet.puddle_mask(3, 0.0, 64).any()
    n = wet.puddle_noise(3, 256)
    # periodic: the step across the wrap is like any step between neighbouring pixels
    wrap = np.abs(n[0] - n[-1]).mean()
    inner = np.abs(np.diff(n, axis=0)).mean()
    assert wrap < 2 * inner


def test_road_wetness_is_range_checked(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(_SCENARIO + "[conditions.night]\nroad_wetness = 1.5\n")
    with pytest.raises(ScenarioError, match="road_wetness"):
        load_scenario(p)
    p.write_text(_SCENARIO + '[conditions.night_wet]\nkind = "night"\nroad_wetness = 0.5\n[conditions.wet]\n')
    s = load_scenario(p)
    assert s.conditions["night_wet"].lamps_on and s.conditions["night_wet"].road_wetness == 0.5
    assert s.conditions["wet"].road_wetness == 0.8 and s.conditions["wet"].sun_illuminance_lux > 0
