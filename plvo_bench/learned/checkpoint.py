"""Weights files of the learned matchers: where the shipped ones live, reading a training
run's ``model.pt`` / ``last.pt`` without running code, and the config a matcher is built
with from a checkpoint.

Every load goes through :func:`load_torch_file` (``torch.load(weights_only=True)``): a
weights file made by someone else must not run their code.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch import nn

from .dense import FeatureError

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
SHIPPED = "shipped"  # weights= value meaning the package's own trained weights
_NET_OF = {"point_gnn": "points", "line_gnn": "lines", "lpoint_lighterglue": "lines-lg"}  # train-matcher --net
# Sinkhorn iterations when matching, fewer than the network default the weights were
# trained with (sinkhorn.SINKHORN_ITERS = 20). Measured on the held-out val pairs with the
# shipped weights: 10 iterations give the same precision / recall as 20 and 50 (points
# 0.495 / 0.397, L-points 0.384 / 0.400, all within 0.001) at 70 % of the time of 20 on
# points; 5 lose 0.005 point recall.
INFERENCE_SINKHORN_ITERS = 10

Net = TypeVar("Net", bound=nn.Module)


def inference_config(stored: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """Network config for matching: the checkpoint's, inference iterations, then overrides."""
    return {**stored, "sinkhorn_iters": INFERENCE_SINKHORN_ITERS, **overrides}


def shipped_weights(name: str) -> Path:
    """Path of the weights shipped in the package (``point_gnn`` | ``line_gnn``)."""
    p = WEIGHTS_DIR / f"{name}.pt"
    if not p.is_file():
        raise FeatureError(
            f"{p}: shipped weights missing; train them with 'plvo-bench train-matcher "
            f"--net {_NET_OF.get(name, name)} --install' or pass weights=PATH"
        )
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
    """``torch.load`` restricted to tensors and plain data (``weights_only=True``). Our
    checkpoints hold only state dicts, configs, curves and RNG states, which that allows."""
    try:
        st = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, OSError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise FeatureError(
            f"{path}: not a weights file loadable without running code (torch.load weights_only=True: {first})"
        ) from None
    if not isinstance(st, dict):
        raise FeatureError(f"{path}: expected a checkpoint dict, got {type(st).__name__}")
    return st


def load_weights(model: Net, state: dict[str, Any]) -> Net:
    """``state['model']`` into ``model`` (nothing for an empty state: untrained), eval mode."""
    if state:
        model.load_state_dict(state["model"])
    return model.eval()
