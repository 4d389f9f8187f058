"""P-point network: the attentional GNN + optimal matching layer over detected keypoints
(the paper's SuperGlue stage; own weights and loss)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .checkpoint import SHIPPED, inference_config, load_weights, read_checkpoint
from .dense import DenseFeatures
from .glue_matcher import GlueMatcher


class PointGNN(GlueMatcher):
    default_conf: dict[str, Any] = {**GlueMatcher.default_conf}

    def match_features(self, f0: DenseFeatures, f1: DenseFeatures) -> tuple[np.ndarray, np.ndarray]:
        """-> (matches (K, 2) int64 indices into f0/f1 keypoints, scores (K,))."""
        if len(f0.keypoints) == 0 or len(f1.keypoints) == 0:
            return np.zeros((0, 2), np.int64), np.zeros(0, np.float32)
        return self.match_arrays(
            f0.keypoints,
            f0.scores,
            f0.descriptors,
            f0.image_size,
            f1.keypoints,
            f1.scores,
            f1.descriptors,
            f1.image_size,
        )


def point_gnn(weights: str | Path | None = SHIPPED, **config: Any) -> PointGNN:
    """Paper's P-point matcher (attention GNN + Sinkhorn) with the shipped weights by
    default; ``weights=PATH`` loads a training run's ``model.pt``, ``weights=None`` gives
    an untrained network.

    The network config stored in the checkpoint is used; ``config`` may override only
    inference keys such as ``match_threshold`` or ``sinkhorn_iters``."""
    st = read_checkpoint(weights, "point_gnn")
    return load_weights(PointGNN(inference_config(st.get("model_config", {}), config)), st)
