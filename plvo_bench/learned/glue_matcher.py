"""Encoder + attentional GNN + optimal matching: the network shared by the P-point and
L-point matchers (each instantiates its own copy with its own weights and config).
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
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
        "descriptor_dim": 64,  # XFeat's descriptor dimension: the network's width
        # Length of the input descriptors when it differs from descriptor_dim (0 = the same):
        # line-aware L-point descriptors (lpoints.descriptor_dim) are mapped to the width by
        # a linear layer that starts as "keep the first descriptor_dim channels", so an
        # untrained network still matches on the plain centre descriptors.
        "input_dim": 0,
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
        # Sinkhorn without a gradient (matching) in the scaling form, ~4x faster than the
        # log domain, same result to float32 rounding (sinkhorn.scaling_sinkhorn); training
        # always runs the log domain. False = the log domain everywhere.
        "sinkhorn_scaling": True,
        # Matching (no gradient) keeps the state after the first layer of the last this
        # many keypoint sets when that layer is 'self' (it depends on one image's
        # keypoints alone): the VO matches a frame's keypoints left-right, then against
        # the next frame, so the second call reuses it (1/8 of a call's attention).
        # 0 = off. Keyed by content; the output is the same either way.
        "self_cache": 8,
    }
    # Both ends of every number (registry.check_range).
    conf_ranges: dict[str, tuple[float, float]] = {
        "descriptor_dim": (1, 4096),
        "input_dim": (0, 65536),
        "encoder_hidden": (1, 4096),
        "heads": (1, 64),
        "sinkhorn_iters": (1, 1000),
        "match_threshold": (0.0, 1.0),
        "dustbin_init": (-100.0, 100.0),
        "temperature_init": (1e-4, 100.0),
        "self_cache": (0, 1024),
    }

    def __init__(self, config: dict[str, Any] | None = None):
        super().__init__()
        self.conf = merge_config(type(self).__name__, self.default_conf, config, ranges=self.conf_ranges)
        c = self.conf
        self.encoder = KeypointEncoder(c["descriptor_dim"], list(c["encoder_hidden"]), c["identity_init"])
        self.input_proj = self._input_projection(c["input_dim"], c["descriptor_dim"])
        self.gnn = AttentionalGNN(c["descriptor_dim"], c["heads"], list(c["layers"]), c["identity_init"])
        self._self_cache: OrderedDict[tuple, torch.Tensor] = OrderedDict()
        self._cache_lock = threading.Lock()  # the VO matches from two threads
        self.matching = OptimalMatching(
            c["descriptor_dim"],
            c["sinkhorn_iters"],
            c["dustbin_init"],
            c["learn_temperature"],
            c["temperature_init"],
            c["sinkhorn_scaling"],
        )

    @staticmethod
    def _input_projection(input_dim: int, dim: int) -> nn.Linear | None:
        if input_dim in (0, dim):
            return None  # no layer: weights trained without one keep loading
        if input_dim < dim:
            raise ConfigError(f"GlueMatcher: input_dim {input_dim} is below descriptor_dim {dim}")
        proj = nn.Linear(input_dim, dim)
        with torch.no_grad():
            proj.weight.zero_()
            proj.weight[:, :dim] = torch.eye(dim)
            proj.bias.zero_()
        return proj

    @property
    def input_dim(self) -> int:
        return self.conf["input_dim"] or self.conf["descriptor_dim"]

    def forward(self, data: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """data: keypoints{0,1} (B, N, 2) px, scores{0,1} (B, N), descriptors{0,1} (B, N, D),
        image_size{0,1} (B, 2) as (W, H)."""
        cached = (
            self.conf["self_cache"] > 0
            and not self.training
            and not torch.is_grad_enabled()
            and data["descriptors0"].device.type == "cpu"  # keys hash the host bytes
            and bool(self.gnn.layer_types)
            and self.gnn.layer_types[0] == "self"
        )
        y = []
        for k in "01":
            d = data[f"descriptors{k}"]
            if d.shape[-1] != self.input_dim:
                raise ConfigError(
                    f"{type(self).__name__}: descriptors{k} have dim {d.shape[-1]}, the network expects "
                    f"{self.input_dim} (config descriptor_dim {self.conf['descriptor_dim']}, "
                    f"input_dim {self.conf['input_dim']})"
                )
            key = self._set_key(data, k) if cached else None
            x = self._cache_get(key)
            if x is None:
                kn = normalize_keypoints(data[f"keypoints{k}"], data[f"image_size{k}"])
                x = (d if self.input_proj is None else self.input_proj(d)) + self.encoder(kn, data[f"scores{k}"])
                if cached:
                    x = self.gnn.layers[0](x, x)
                    self._cache_put(key, x)
            y.append(x)
        h0, h1 = self.gnn(y[0], y[1], start=1 if cached else 0)
        log_p = self.matching(h0, h1)
        m0, m1, s0, s1 = mutual_matches(log_p, self.conf["match_threshold"])
        return {"log_assignment": log_p, "matches0": m0, "matches1": m1, "matching_scores0": s0, "matching_scores1": s1}

    # The cached states hold the weights' output: any change of mode or weights drops them
    # (training evaluates in eval mode between steps).
    def train(self, mode: bool = True):
        self._clear_cache()
        return super().train(mode)

    def load_state_dict(self, *args, **kwargs):
        self._clear_cache()
        return super().load_state_dict(*args, **kwargs)

    def _clear_cache(self) -> None:
        if hasattr(self, "_cache_lock"):  # nn.Module.__init__ calls train() before ours ran
            with self._cache_lock:
                self._self_cache.clear()

    @staticmethod
    def _set_key(data: dict[str, torch.Tensor], k: str) -> tuple:
        h = hashlib.blake2b(digest_size=16)
        for name in ("keypoints", "scores", "descriptors", "image_size"):
            t = data[f"{name}{k}"].contiguous()
            h.update(str((name, tuple(t.shape), t.dtype)).encode())
            h.update(t.numpy().tobytes())
        return (h.hexdigest(),)

    def _cache_get(self, key: tuple | None) -> torch.Tensor | None:
        if key is None:
            return None
        with self._cache_lock:
            x = self._self_cache.get(key)
            if x is not None:
                self._self_cache.move_to_end(key)
            return x

    def _cache_put(self, key: tuple | None, x: torch.Tensor) -> None:
        with self._cache_lock:
            self._self_cache[key] = x
            while len(self._self_cache) > self.conf["self_cache"]:
                self._self_cache.popitem(last=False)

    @torch.inference_mode()
    def match_arrays(self, kpts0, scores0, desc0, size0, kpts1, scores1, desc1, size1) -> tuple:
        """numpy in -> (matches (K, 2) int64, scores (K,) float32) for one pair."""
        return match_pair(self, kpts0, scores0, desc0, size0, kpts1, scores1, desc1, size1)


def match_pair(model: nn.Module, kpts0, scores0, desc0, size0, kpts1, scores1, desc1, size1) -> tuple:
    """One pair of numpy arrays through a matcher network's ``forward`` (the data dict of
    :meth:`GlueMatcher.forward`) -> (matches (K, 2) int64, scores (K,) float32)."""

    def t(a):
        return torch.as_tensor(np.asarray(a), dtype=torch.float32)[None]

    out = model(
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
    return np.stack([i, m0[i]], 1).astype(np.int64), out["matching_scores0"][0].numpy()[i].astype(np.float32)
