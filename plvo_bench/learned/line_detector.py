"""A small SOLD2-class line detector: a junction head and a line-heatmap head on a light
U-Net, with SOLD2-style extraction (:mod:`plvo_bench.learned.line_extraction`).

Network (:class:`HeatmapLineNet`, ~0.4 M parameters at the defaults)
    input: the grayscale image standardised per image (zero mean, unit variance), so the
    dark night frames and the bright clear ones reach the first layer at one scale;
    encoder: three stride-2 stages (3x3 conv + BatchNorm + ReLU, ``widths[0..2]``
    channels) down to 1/8 resolution, one conv more at 1/8 for a wider receptive field;
    junction head (SOLD2 / SuperPoint): 3x3 conv (``widths[3]``) + 1x1 conv to 65 logits
    per 8x8 cell, 64 positions and a dustbin ("no junction in this cell"), softmax;
    heatmap head: decoder back to 1/2 resolution with skip connections (``decoder``
    channels), then 1x1 conv to 4 logits per pixel pair and a pixel shuffle to one logit
    per pixel at full resolution (sigmoid). Inputs are padded to a multiple of 8.

Detector (:class:`Sold2Lite`, registered as line detector ``sold2-lite``)
    ``weights``: a ``model.pt`` written by ``plvo-bench train-detector`` (or ``shipped``,
    the package's ``weights/line_detector.pt``; ``untrained`` = seeded random weights,
    for tests and timing only). Loaded with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import ConfigError
from ..features.types import Lines, filter_segments
from ..registry import merge_config, prefixed
from . import line_extraction
from .checkpoint import SHIPPED, WEIGHTS_DIR, load_torch_file
from .dense import FeatureError

CELL = 8  # junction cell size in pixels (SOLD2 / SuperPoint)
KIND = "line_detector"  # checkpoint marker
SHIPPED_FILE = WEIGHTS_DIR / "line_detector.pt"
UNTRAINED = "untrained"
TRAIN_HINT = (
    "train them with 'plvo-bench train-detector --suite suites/train.toml --val-suite suites/train.toml "
    "--cache cache --install' or pass weights=PATH"
)

DEFAULT_CONF: dict[str, Any] = {
    "widths": [24, 48, 96, 128],  # encoder at 1/2, 1/4, 1/8; junction head
    "decoder": [48, 24],  # heatmap decoder at 1/4, 1/2
}
CONF_RANGES: dict[str, tuple[float, float]] = {"widths": (1, 1024), "decoder": (1, 1024)}


def model_config(conf: dict[str, Any] | None) -> dict[str, Any]:
    c = merge_config("line detector network", DEFAULT_CONF, conf, ranges=CONF_RANGES)
    for key, n in (("widths", 4), ("decoder", 2)):
        v = c[key]
        if len(v) != n or not all(isinstance(x, int) and not isinstance(x, bool) for x in v):
            raise ConfigError(f"line detector network: config key '{key}': expected {n} integers, got {v!r}")
    return c


def _conv(cin: int, cout: int, k: int = 3, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class HeatmapLineNet(nn.Module):
    def __init__(self, conf: dict[str, Any] | None = None):
        super().__init__()
        self.conf = model_config(conf)
        w0, w1, w2, w3 = self.conf["widths"]
        d0, d1 = self.conf["decoder"]
        self.enc2 = nn.Sequential(_conv(1, w0, stride=2), _conv(w0, w0))
        self.enc4 = nn.Sequential(_conv(w0, w1, stride=2), _conv(w1, w1))
        self.enc8 = nn.Sequential(_conv(w1, w2, stride=2), _conv(w2, w2), _conv(w2, w2))
        self.junction = nn.Sequential(_conv(w2, w3), nn.Conv2d(w3, CELL * CELL + 1, 1))
        self.dec4 = nn.Sequential(_conv(w2 + w1, d0, k=1), _conv(d0, d0))
        self.dec2 = nn.Sequential(_conv(d0 + w0, d1, k=1), _conv(d1, d1))
        self.heat = nn.Conv2d(d1, 4, 1)  # 2x2 sub-pixels of each 1/2-resolution pixel

    @staticmethod
    def normalise(x: torch.Tensor) -> torch.Tensor:
        """(B, 1, H, W) in [0, 1] -> zero mean, unit variance per image."""
        mean = x.mean(dim=(1, 2, 3), keepdim=True)
        std = x.std(dim=(1, 2, 3), keepdim=True)
        return (x - mean) / std.clamp_min(1e-3)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, 1, H, W) images in [0, 1], H and W multiples of 8 -> junction logits
        (B, 65, H/8, W/8) and heatmap logits (B, 1, H, W)."""
        f2 = self.enc2(self.normalise(x))
        f4 = self.enc4(f2)
        f8 = self.enc8(f4)
        up = F.interpolate(f8, size=f4.shape[-2:], mode="bilinear", align_corners=False)
        g4 = self.dec4(torch.cat([up, f4], 1))
        up = F.interpolate(g4, size=f2.shape[-2:], mode="bilinear", align_corners=False)
        g2 = self.dec2(torch.cat([up, f2], 1))
        return {"junction_logits": self.junction(f8), "heatmap_logits": F.pixel_shuffle(self.heat(g2), 2)}


def junction_probability(logits: torch.Tensor) -> torch.Tensor:
    """(B, 65, h, w) cell logits -> (B, h*8, w*8) per-pixel junction probability."""
    return F.pixel_shuffle(logits.softmax(1)[:, :-1], CELL)[:, 0]


def pad_to_cells(x: torch.Tensor) -> torch.Tensor:
    """Pad (B, C, H, W) at the bottom / right (edge values) to multiples of the cell."""
    h, w = x.shape[-2:]
    ph, pw = -h % CELL, -w % CELL
    return F.pad(x, (0, pw, 0, ph), mode="replicate") if ph or pw else x


def predict_maps(net: HeatmapLineNet, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Junction probability and line heatmap (H, W) float32 of a grayscale uint8 image."""
    h, w = image.shape
    dev = next(net.parameters()).device
    x = torch.from_numpy(np.ascontiguousarray(image, np.float32) / 255.0)[None, None].to(dev)
    with torch.inference_mode():
        out = net(pad_to_cells(x))
        prob = junction_probability(out["junction_logits"])[0, :h, :w]
        heat = torch.sigmoid(out["heatmap_logits"])[0, 0, :h, :w]
    return prob.cpu().numpy(), heat.cpu().numpy()


def read_detector_checkpoint(path: str | Path) -> dict[str, Any]:
    """A ``model.pt`` of ``plvo-bench train-detector`` (weights_only load), checked."""
    if str(path) == SHIPPED:
        path = SHIPPED_FILE
        if not path.is_file():
            raise FeatureError(f"{path}: no shipped line-detector weights; {TRAIN_HINT}")
    if not Path(path).is_file():
        raise FeatureError(f"{path}: line-detector weights file not found; {TRAIN_HINT}")
    st = load_torch_file(path)
    if st.get("kind") != KIND or "model" not in st:
        raise FeatureError(f"{path}: not a line-detector checkpoint (kind {st.get('kind')!r}, expected {KIND!r})")
    return st


def load_net(weights: str | Path) -> tuple[HeatmapLineNet, dict[str, Any]]:
    """The network in eval mode and its checkpoint dict ({} for ``untrained``)."""
    if str(weights) == UNTRAINED:
        torch.manual_seed(0)
        return HeatmapLineNet().eval(), {}
    st = read_detector_checkpoint(weights)
    net = HeatmapLineNet(st.get("model_config"))
    try:
        net.load_state_dict(st["model"])
    except RuntimeError as e:
        raise FeatureError(f"{weights}: weights do not fit the network: {str(e).splitlines()[0]}") from None
    return net.eval(), st


_EXTRACT_DEFAULT = {k: v for k, v in line_extraction.DEFAULT_CONF.items() if k not in ("min_length", "max_lines")}
_EXTRACT_RANGES = {k: v for k, v in line_extraction.CONF_RANGES.items() if k in _EXTRACT_DEFAULT}


class Sold2Lite:
    """Learned junction + line-heatmap detector (SOLD2-class, trained on our exact GT)."""

    default_conf: dict[str, Any] = {
        "weights": SHIPPED,
        "device": "cpu",
        "min_length": 20.0,
        "max_lines": 300,
        "extract": dict(_EXTRACT_DEFAULT),
    }
    conf_ranges: dict[str, tuple[float, float]] = {
        "min_length": (0.0, 10_000.0),
        "max_lines": (1, 100_000),
        **prefixed("extract", _EXTRACT_RANGES),
    }
    thread_safe = False  # one network per instance; the VO keeps it on its main thread

    def __init__(self, **conf: Any):
        self.conf = merge_config(type(self).__name__, self.default_conf, conf, ranges=self.conf_ranges)
        if self.conf["device"] not in ("cpu", "cuda"):
            raise ConfigError(f"Sold2Lite: config key 'device': expected 'cpu' or 'cuda', got {self.conf['device']!r}")
        self.net, ckpt = load_net(self.conf["weights"])
        self.net.to(self.conf["device"])
        seeds = ckpt.get("data_seeds") or {}
        # worlds whose frames trained the weights or picked the checkpoint: not held out
        self.seen_seeds = {int(s) for part in ("train", "val") for s in (seeds.get(part) or {}).values()}

    def maps(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return predict_maps(self.net, _check_image(image))

    def __call__(self, image: np.ndarray, mask: np.ndarray | None = None) -> Lines:
        return Lines(detect_lines(self.net, image, self.conf, mask))


def _check_image(image: np.ndarray) -> np.ndarray:
    if image.ndim != 2 or image.dtype != np.uint8:
        raise FeatureError(f"Sold2Lite: expected a grayscale uint8 (H, W) image, got {image.dtype} {image.shape}")
    return image


def detect_lines(
    net: HeatmapLineNet, image: np.ndarray, conf: dict[str, Any] | None = None, mask: np.ndarray | None = None
) -> np.ndarray:
    """(L, 4) float32 segments of a grayscale uint8 image, longest first, by the rule of
    :class:`Sold2Lite` with its config ``conf`` (merged: the defaults where left out)."""
    c = conf if conf is not None else merge_config("Sold2Lite", Sold2Lite.default_conf, {})
    prob, heat = predict_maps(net, _check_image(image))
    every = {**c["extract"], "min_length": c["min_length"], "max_lines": 100_000}  # cut after the mask
    segs = line_extraction.extract_lines(prob, heat, every)
    segs = filter_segments(segs, c["min_length"], mask)  # the OpenCV detectors' rule
    return segs[: c["max_lines"]]
