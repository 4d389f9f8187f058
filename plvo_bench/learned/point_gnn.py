"""P-point network: the attentional GNN + optimal matching layer over detected keypoints
(the paper's SuperGlue stage; own weights and loss)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from .dense import DenseFeatures, FeatureError
from .glue_matcher import GlueMatcher


class PointGNN(GlueMatcher):
    default_conf: dict[str, Any] = {**GlueMatcher.default_conf}

    def match_features(self, f0: DenseFeatures, f1: DenseFeatures) -> tuple[np.ndarray, np.ndarray]:
        """-> (matches (K, 2) int64 indices into f0/f1 keypoints, scores (K,))."""
        if len(f0.keypoints) == 0 or len(f1.keypoints) == 0:
            return np.zeros((0, 2), np.int64), np.zeros(0, np.float32)
        return self.match_arrays(f0.keypoints, f0.scores, f0.descriptors, f0.image_size,
                                 f1.keypoints, f1.scores, f1.descriptors, f1.image_size)


WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
SHIPPED = "shipped"  # weights= value meaning the package's own trained weights
# Sinkhorn iterations when matching (training keeps its own, 20). Measured on the held-out
# val pairs with the shipped weights: 10 iterations give the same precision / recall as 20
# and 50 (points 0.495 / 0.397, L-points 0.384 / 0.400, all within 0.001) at 70 % of the
# time of 20 on points; 5 lose 0.005 point recall.
INFERENCE_SINKHORN_ITERS = 10


def inference_config(stored: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """Network config for matching: the checkpoint's, inference iterations, then overrides."""
    return {**stored, "sinkhorn_iters": INFERENCE_SINKHORN_ITERS, **overrides}


def shipped_weights(name: str) -> Path:
    """Path of the weights shipped in the package (``point_gnn`` | ``line_gnn``)."""
    p = WEIGHTS_DIR / f"{name}.pt"
    if not p.is_file():
        raise FeatureError(f"{p}: shipped weights missing; train them with 'plvo-bench train-matcher "
                           f"--net {'points' if name == 'point_gnn' else 'lines'} --install' or pass weights=PATH")
    return p


def read_checkpoint(path: str | Path | None, name: str = "point_gnn") -> dict[str, Any]:
    """``model.pt`` / ``last.pt`` of :func:`plvo_bench.learned.train.train_matcher` ({} if no
    path; ``SHIPPED`` = the package's weights for ``name``)."""
    if path is None:
        return {}
    if path == SHIPPED:
        path = shipped_weights(name)
    if not Path(path).is_file():
        raise FeatureError(f"{path}: weights file not found")
    return load_torch_file(path)


def load_torch_file(path: str | Path) -> dict[str, Any]:
    """``torch.load`` restricted to tensors and plain data (``weights_only=True``): loading
    a weights file made by someone else must not run their code. Our checkpoints hold only
    state dicts, configs, curves and RNG states, which that allows."""
    import pickle

    try:
        st = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, OSError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise FeatureError(f"{path}: not a weights file loadable without running code "
                           f"(torch.load weights_only=True: {first})") from None
    if not isinstance(st, dict):
        raise FeatureError(f"{path}: expected a checkpoint dict, got {type(st).__name__}")
    return st


def load_weights(model: GlueMatcher, state: dict[str, Any]) -> GlueMatcher:
    if state:
        model.load_state_dict(state["model"])
    return model.eval()


def point_gnn(weights: str | Path | None = SHIPPED, **config: Any) -> PointGNN:
    """Paper's P-point matcher (attention GNN + Sinkhorn) with the shipped weights by
    default; ``weights=PATH`` loads a training run's ``model.pt``, ``weights=None`` gives
    an untrained network.

    The network config stored in the checkpoint is used; ``config`` may override only
    inference keys such as ``match_threshold`` or ``sinkhorn_iters``."""
    st = read_checkpoint(weights, "point_gnn")
    return load_weights(PointGNN(inference_config(st.get("model_config", {}), config)), st)
