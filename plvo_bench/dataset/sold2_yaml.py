"""The SOLD2 dataset config (``--dataset_config``) of an export, as YAML text.

Every key SOLD2's Wireframe dataset reads in train, test and paired_desc modes is set
(a missing one is a ``KeyError`` inside SOLD2, e.g. ``augmentation.random_scaling``).
``dataset_name`` must stay "wireframe": SOLD2's ``get_dataset`` dispatches on it, and the
filename cache it writes is ``DATASET_ROOT/wireframe/wireframe_{train,test}_cache.pkl``
(the export deletes those, so a re-export is never read through a stale cache). The
augmentation values are SOLD2's own defaults for Wireframe fine-tuning.
"""

from __future__ import annotations


def sold2_dataset_yaml(name: str, size: tuple[int, int], seed: int) -> str:
    h, w = size
    return f"""\
# SOLD2 dataset config for a plvo-bench export (cvg/SOLD2, unmodified code).
# DATASET_ROOT must be the export folder (the one holding wireframe/ and export_datasets/):
#   DATASET_ROOT=/path/to/export python -m sold2.experiment --mode train \\
#     --dataset_config /path/to/export/sold2_wireframe_{name}.yaml \\
#     --model_config sold2/config/train_detector.yaml --exp_name plvo_finetune
# SOLD2 caches its file list in DATASET_ROOT/wireframe/wireframe_{{train,test}}_cache.pkl and
# trusts it: delete both after moving or copying the export folder.
### General dataset parameters
dataset_name: "wireframe"   # SOLD2's Wireframe class reads DATASET_ROOT/wireframe/{{train,valid}}
add_augmentation_to_all_splits: False
gray_scale: True            # skimage rgb2gray: the exported PNGs have 3 channels (R = G = B)
# Exported labels, relative to DATASET_ROOT/export_datasets (train -> wireframe/train,
# test -> wireframe/valid); keyed by the padded index of each split's sorted image list.
gt_source_train: "{name}_train.h5"
gt_source_test: "{name}_valid.h5"
# single: detector only; paired_desc: detector + descriptor
return_type: "single"
random_seed: {int(seed)}

### Descriptor training parameters
max_num_samples: 10
max_pts: 1000
min_dist_pts: 10
jittering: 0

### Data preprocessing configuration
preprocessing:
    resize: [{h}, {w}]      # the exported frame: images and junctions are already this size
    blur_size: 11
augmentation:
    random_scaling:
        enable: True
        range: [0.7, 1.5]
    photometric:
        enable: True
        primitives: ['random_brightness', 'random_contrast',
                     'additive_speckle_noise', 'additive_gaussian_noise',
                     'additive_shade', 'motion_blur' ]
        params:
            random_brightness: {{brightness: 0.2}}
            random_contrast: {{contrast: [0.3, 1.5]}}
            additive_gaussian_noise: {{stddev_range: [0, 10]}}
            additive_speckle_noise: {{prob_range: [0, 0.0035]}}
            additive_shade:
                transparency_range: [-0.5, 0.5]
                kernel_size_range: [100, 150]
            motion_blur: {{max_kernel_size: 3}}
        random_order: True
    homographic:
        enable: True
        params:
            translation: true
            rotation: true
            scaling: true
            perspective: true
            scaling_amplitude: 0.2
            perspective_amplitude_x: 0.2
            perspective_amplitude_y: 0.2
            patch_ratio: 0.85
            max_angle: 1.57
            allow_artifacts: true
        valid_border_margin: 3

### Homography adaptation configuration (SOLD2's export mode)
homography_adaptation:
    num_iter: 100
    valid_border_margin: 3
    min_counts: 30
    homographies:
        translation: true
        rotation: true
        scaling: true
        perspective: true
        scaling_amplitude: 0.2
        perspective_amplitude_x: 0.2
        perspective_amplitude_y: 0.2
        allow_artifacts: true
        patch_ratio: 0.85
"""
