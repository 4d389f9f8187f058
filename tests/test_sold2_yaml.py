"""The SOLD2 dataset yaml against the rules SOLD2's own code enforces when it reads it.

Found by loading an export through SOLD2's unmodified Wireframe dataset (tools/sold2_check.py,
record in results/sold2_check.json): a missing key is a KeyError deep inside SOLD2, an
unknown augmentation parameter a TypeError (SOLD2 passes them as ``**kwargs``), and a
``preprocessing.resize`` other than the exported frame silently mislabels every image
(SOLD2 then resizes the image but not the exported junctions). The names below are facts
read from cvg/SOLD2 (commit b2e49f2): WireframeDataset's ``self.config[...]`` accesses,
``sample_homography``'s keywords, ``photometric_transforms.available_augmentations`` and
their constructors' keywords.
"""

from __future__ import annotations

import pytest
import yaml

from plvo_bench.dataset.sold2_yaml import sold2_dataset_yaml

# every path WireframeDataset indexes with [] (no default) in train, test and paired_desc
REQUIRED = (
    "dataset_name",
    "add_augmentation_to_all_splits",
    "gray_scale",
    "max_num_samples",
    "max_pts",
    "min_dist_pts",
    "preprocessing.resize",
    "augmentation.random_scaling.enable",
    "augmentation.random_scaling.range",
    "augmentation.photometric.enable",
    "augmentation.photometric.primitives",
    "augmentation.photometric.params",
    "augmentation.homographic.enable",
    "augmentation.homographic.params",
)
HOMOGRAPHY_KWARGS = {
    "perspective",
    "scaling",
    "rotation",
    "translation",
    "n_scales",
    "n_angles",
    "scaling_amplitude",
    "perspective_amplitude_x",
    "perspective_amplitude_y",
    "patch_ratio",
    "max_angle",
    "allow_artifacts",
    "translation_overflow",
}
PHOTOMETRIC_KWARGS = {
    "additive_gaussian_noise": {"stddev_range"},
    "additive_speckle_noise": {"prob_range"},
    "random_brightness": {"brightness"},
    "random_contrast": {"contrast"},
    "additive_shade": {"nb_ellipses", "transparency_range", "kernel_size_range"},
    "motion_blur": {"max_kernel_size"},
}


def _get(cfg: dict, path: str) -> object:
    for part in path.split("."):
        cfg = cfg[part]
    return cfg


@pytest.fixture(scope="module")
def cfg() -> dict:
    return yaml.safe_load(sold2_dataset_yaml("plvo", (128, 160), 3))  # what SOLD2's load_config does


@pytest.mark.parametrize("path", REQUIRED)
def test_every_key_sold2_indexes_is_there(cfg, path):
    _get(cfg, path)


def test_values_sold2_dispatches_on(cfg):
    assert cfg["dataset_name"] == "wireframe"  # get_dataset knows no other name for this layout
    assert cfg["gray_scale"] is True  # rgb2gray: needs the exported 3-channel PNGs
    assert cfg["return_type"] == "single" and cfg["random_seed"] == 3
    # relative to DATASET_ROOT/export_datasets; train -> wireframe/train, test -> wireframe/valid
    assert (cfg["gt_source_train"], cfg["gt_source_test"]) == ("plvo_train.h5", "plvo_valid.h5")
    assert cfg["add_augmentation_to_all_splits"] is False  # test mode stays un-augmented


def test_resize_is_the_exported_frame_as_a_list(cfg):
    """SOLD2 compares ``list(image.shape[:2]) == resize``: a tuple or another size would send
    every image through cv2.resize while the exported junctions stay put."""
    resize = cfg["preprocessing"]["resize"]
    assert type(resize) is list and resize == [128, 160] and all(type(v) is int for v in resize)


def test_augmentation_parameters_are_sold2_keywords(cfg):
    aug = cfg["augmentation"]
    assert set(aug["homographic"]["params"]) <= HOMOGRAPHY_KWARGS
    photo = aug["photometric"]
    assert set(photo["primitives"]) <= set(PHOTOMETRIC_KWARGS)
    for name, params in photo["params"].items():
        assert name in PHOTOMETRIC_KWARGS and set(params) <= PHOTOMETRIC_KWARGS[name], name
    lo, hi = aug["random_scaling"]["range"]
    assert 0 < lo < 1 < hi  # SOLD2's random_scaling crops when > 1 and pads when < 1
