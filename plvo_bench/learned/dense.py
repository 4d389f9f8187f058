"""Dense learned features: keypoints plus descriptor / confidence maps that can be
sampled at any pixel (needed for L-points sampled along lines).

The map-to-pixel mapping is a property of the network that produced the maps, so the
sampler is stored with the maps (``grid_size``, ``scale``) instead of being guessed by
the caller.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import PlvoError


class FeatureError(PlvoError):
    pass


def _as_uv_tensor(uv, device) -> torch.Tensor:
    uv = torch.as_tensor(
        np.asarray(uv, dtype=np.float32) if not torch.is_tensor(uv) else uv, dtype=torch.float32, device=device
    )
    if uv.ndim != 2 or uv.shape[-1] != 2:
        raise FeatureError(f"pixel positions: expected an (N, 2) array of (u, v), got shape {tuple(uv.shape)}")
    return uv


@dataclass
class DenseFeatures:
    """One image's features.

    keypoints (N, 2) float32 OpenCV pixels (u, v); scores (N,); descriptors (N, D)
    L2-normalised; ``desc_map`` (D, h, w) and ``score_map`` (H', W') dense maps in the
    network's input frame; ``grid_size`` = (W', H') of that frame and ``scale`` =
    (image W / W', image H / H'), so that pixel uv of the image is uv / scale there.
    """

    keypoints: np.ndarray
    scores: np.ndarray
    descriptors: np.ndarray
    desc_map: torch.Tensor
    score_map: torch.Tensor
    image_size: tuple[int, int]  # (W, H) of the original image
    grid_size: tuple[int, int]
    scale: tuple[float, float]
    sample_mode: str = "bilinear"

    def _grid(self, uv: torch.Tensor) -> torch.Tensor:
        # Same normalisation the network's own sparse sampler uses (XFeat: x / (W' - 1)
        # with align_corners=False on the coarse map): sampling at a keypoint must give
        # back exactly its sparse descriptor.
        s = torch.tensor(self.scale, dtype=uv.dtype, device=uv.device)
        wh = torch.tensor([self.grid_size[0] - 1, self.grid_size[1] - 1], dtype=uv.dtype, device=uv.device)
        return (2.0 * (uv / s) / wh - 1.0)[None, :, None, :]

    def sample_descriptors(self, uv, mode: str | None = None) -> torch.Tensor:
        """(N, D) L2-normalised descriptors at arbitrary pixels (u, v)."""
        uv = _as_uv_tensor(uv, self.desc_map.device)
        if len(uv) == 0:
            return torch.zeros((0, self.desc_map.shape[0]), dtype=self.desc_map.dtype)
        d = F.grid_sample(self.desc_map[None], self._grid(uv), mode=mode or self.sample_mode, align_corners=False)
        return F.normalize(d[0, :, :, 0].t(), dim=-1)

    def sample_scores(self, uv) -> torch.Tensor:
        """(N,) detector confidence at arbitrary pixels (bilinear on the full-res map)."""
        uv = _as_uv_tensor(uv, self.score_map.device)
        if len(uv) == 0:
            return torch.zeros(0)
        s = torch.tensor(self.scale, dtype=uv.dtype)
        Wp, Hp = self.score_map.shape[1], self.score_map.shape[0]
        # The score map is at full input resolution: pixel-centre mapping.
        g = (uv / s + 0.5) / torch.tensor([Wp, Hp], dtype=uv.dtype) * 2.0 - 1.0
        out = F.grid_sample(
            self.score_map[None, None], g[None, :, None, :], mode="bilinear", align_corners=False, padding_mode="border"
        )
        return out[0, 0, :, 0]

    @property
    def dim(self) -> int:
        return int(self.desc_map.shape[0])
