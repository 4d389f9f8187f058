"""L-point network (paper's line matcher, Method 2): L-points sampled along lines are
matched by their own attentional GNN + optimal matching layer (separate weights and
loss from the P-point network), then lines are matched by L-point votes (constraint 3).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import line_vote, lpoints
from .checkpoint import SHIPPED, inference_config, load_weights, read_checkpoint
from .dense import DenseFeatures
from .glue_matcher import ConfigError, GlueMatcher, merge_config
from .lpoints import LPoints, sample_lpoints


@dataclass
class LineMatchResult:
    matches: np.ndarray  # (K, 2) int64 line indices
    votes: np.ndarray  # (K,) L-point matches supporting each line match
    ratio: np.ndarray  # (K,) share of l_a's matched L-points that land on l_b
    lpoints0: LPoints
    lpoints1: LPoints
    lpoint_matches: np.ndarray  # (P, 2) indices into lpoints0 / lpoints1
    lpoint_scores: np.ndarray


class LineGNN(GlueMatcher):
    default_conf: dict[str, Any] = {**GlueMatcher.default_conf}

    def __init__(
        self,
        config: dict[str, Any] | None = None,
        lpoint_config: dict[str, Any] | None = None,
        vote_config: dict[str, Any] | None = None,
    ):
        lp = merge_config("LineGNN lpoints", lpoints.DEFAULT_CONF, lpoint_config, ranges=lpoints.CONF_RANGES)
        super().__init__(_with_input_dim(config, lp))
        self.lpoint_conf = lp
        self.vote_conf = merge_config("LineGNN vote", line_vote.DEFAULT_CONF, vote_config, ranges=line_vote.CONF_RANGES)

    def lpoints(self, lines: np.ndarray, feats: DenseFeatures) -> LPoints:
        return sample_lpoints(lines, feats, **self.lpoint_conf)

    def match_lines(
        self,
        lines0: np.ndarray,
        f0: DenseFeatures,
        lines1: np.ndarray,
        f1: DenseFeatures,
        allowed: np.ndarray | None = None,
    ) -> LineMatchResult:
        """``allowed`` (L0, L1): admissible line pairs, applied to the votes (see
        :func:`line_vote.vote_line_matches`)."""
        lines0 = np.asarray(lines0, dtype=np.float64).reshape(-1, 4)
        lines1 = np.asarray(lines1, dtype=np.float64).reshape(-1, 4)
        q0, q1 = self.lpoints(lines0, f0), self.lpoints(lines1, f1)
        if len(q0) == 0 or len(q1) == 0:
            pm, ps = np.zeros((0, 2), np.int64), np.zeros(0, np.float32)
        else:
            pm, ps = self.match_arrays(
                q0.keypoints,
                q0.scores,
                q0.descriptors,
                f0.image_size,
                q1.keypoints,
                q1.scores,
                q1.descriptors,
                f1.image_size,
            )
        m, v, r = line_vote.vote_lpoints(q0, q1, pm, len(lines0), len(lines1), allowed, **self.vote_conf)
        return LineMatchResult(m, v, r, q0, q1, pm, ps)


def _with_input_dim(config: dict[str, Any] | None, lp: dict[str, Any]) -> dict[str, Any]:
    """The network config with ``input_dim`` set to the L-point descriptor length that the
    L-point config produces (line-aware descriptors, see :mod:`lpoints`); a conflicting
    explicit value is an error, not a silent mismatch found at the first pair."""
    config = dict(config or {})
    dense = config.get("descriptor_dim", GlueMatcher.default_conf["descriptor_dim"])
    want = lpoints.descriptor_dim(dense, lp)
    given = config.get("input_dim", 0)
    if given not in (0, want):
        raise ConfigError(
            f"LineGNN: input_dim {given} does not match the L-point descriptors ({want} = "
            f"descriptor_dim {dense} with side_offset_px {lp['side_offset_px']}, line_geometry {lp['line_geometry']})"
        )
    if want != dense:
        config["input_dim"] = want
    return config


def line_gnn(
    weights: str | None = SHIPPED,
    lpoints: dict[str, Any] | None = None,
    vote: dict[str, Any] | None = None,
    **config: Any,
) -> LineGNN:
    """Paper's L-point line matcher (GNN over L-points + voting) with the shipped weights by
    default (``weights=PATH``: a training run's ``model.pt``; ``None``: untrained). The
    L-point sampling config saved with the weights is used, so inference samples L-points
    the way the training data did; ``lpoints`` / ``vote`` override keys of it and of the
    vote (the names 'lpoint-lighterglue' takes too)."""
    st = read_checkpoint(weights, "line_gnn")
    return load_weights(
        LineGNN(
            inference_config(st.get("model_config", {}), config),
            {**st.get("lpoints", {}), **(lpoints or {})},
            {**st.get("vote", {}), **(vote or {})},
        ),
        st,
    )
