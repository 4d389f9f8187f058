"""Encoder + attentional GNN + optimal matching: the network shared by the P-point and
L-point matchers (each instantiates its own copy with its own weights and config).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from ..errors import ConfigError
from ..registry import merge_config
from .attention_gnn import AttentionalGNN
from .encoder import KeypointEncoder, normalize_keypoints
from .sinkhorn import SINKHORN_ITERS, OptimalMatching, mutual_matches

__all__ = ["ConfigError", "GlueMatcher", "merge_config"]  # the learned modules' config tools


class GlueMatcher(nn.Module):
    default_conf: dict[str, Any] = {
        "descriptor_dim": 64,  # XFeat's descriptor dimension: no input projection needed
        "encoder_hidden": [32, 64],
        "layers": ["self", "cross"] * 2,
        "heads": 4,
        "sinkhorn_iters": SINKHORN_ITERS,
        "match_threshold": 0.2,
        "dustbin_init": 1.0,
        "learn_temperature": True,
        # SuperGlue's sqrt(d) suits large unnormalised descriptors; XFeat's are L2-normalised
        # (|h| ~ 1), for which sqrt(d) = 8 squeezes every affinity into [-0.13, 0.13] and the
        # first hundreds of steps only learn the scale. 0.05 starts at affinities of +-20.
        # None = sqrt(d).
        "temperature_init": 0.05,
        # Zero-initialised residual branches (encoder output, GNN updates) and an identity
        # final projection: the untrained network equals Sinkhorn on the raw descriptors and
        # training refines it, instead of first having to undo random updates that swamp the
        # unit-norm descriptors (with random init, 150 CPU steps left precision at 0).
        "identity_init": True,
    }
    # Both ends of every number (registry.check_range).
    conf_ranges: dict[str, tuple[float, float]] = {
        "descriptor_dim": (1, 4096),
        "encoder_hidden": (1, 4096),
        "heads": (1, 64),
        "sinkhorn_iters": (1, 1000),
        "match_threshold": (0.0, 1.0),
        "dustbin_init": (-100.0, 100.0),
        "temperature_init": (1e-4, 100.0),
    }

    def __init__(self, config: dict[str, Any] | None = None):
        super().__init__()
        self.conf = merge_config(type(self).__name__, self.default_conf, config, ranges=self.conf_ranges)
        c = self.conf
        self.encoder = KeypointEncoder(c["descriptor_dim"], list(c["encoder_hidden"]), c["identity_init"])
        self.gnn = AttentionalGNN(c["descriptor_dim"], c["heads"], list(c["layers"]), c["identity_init"])
        self.matching = OptimalMatching(
            c["descriptor_dim"], c["sinkhorn_iters"], c["dustbin_init"], c["learn_temperature"], c["temperature_init"]
        )

    def forward(self, data: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """data: keypoints{0,1} (B, N, 2) px, scores{0,1} (B, N), descriptors{0,1} (B, N, D),
        image_size{0,1} (B, 2) as (W, H)."""
        y = []
        for k in "01":
            d = data[f"descriptors{k}"]
            if d.shape[-1] != self.conf["descriptor_dim"]:
                raise ConfigError(
                    f"{type(self).__name__}: descriptors{k} have dim {d.shape[-1]}, "
                    f"config descriptor_dim is {self.conf['descriptor_dim']}"
                )
            kn = normalize_keypoints(data[f"keypoints{k}"], data[f"image_size{k}"])
            y.append(d + self.encoder(kn, data[f"scores{k}"]))
        h0, h1 = self.gnn(y[0], y[1])
        log_p = self.matching(h0, h1)
        m0, m1, s0, s1 = mutual_matches(log_p, self.conf["match_threshold"])
        return {"log_assignment": log_p, "matches0": m0, "matches1": m1, "matching_scores0": s0, "matching_scores1": s1}

    @torch.inference_mode()
    def match_arrays(self, kpts0, scores0, desc0, size0, kpts1, scores1, desc1, size1) -> tuple:
        """numpy in -> (matches (K, 2) int64, scores (K,) float32) for one pair."""

        def t(a, dtype=torch.float32):
            return torch.as_tensor(np.asarray(a), dtype=dtype)[None]

        out = self.forward(
            {
                "keypoints0": t(kpts0),
                "scores0": t(scores0),
                "descriptors0": t(desc0),
                "image_size0": t(size0),
                "keypoints1": t(kpts1),
                "scores1": t(scores1),
                "descriptors1": t(desc1),
                "image_size1": t(size1),
            }
        )
        m0 = out["matches0"][0].numpy()
        i = np.flatnonzero(m0 >= 0)
        return (np.stack([i, m0[i]], 1).astype(np.int64), out["matching_scores0"][0].numpy()[i].astype(np.float32))
