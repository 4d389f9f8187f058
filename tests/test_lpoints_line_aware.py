"""Line-aware L-point descriptors (issue 13, item 3): side samples along the line normal,
line geometry, and the matcher's input projection that maps them to the network width."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from plvo_bench.learned import lpoints
from plvo_bench.learned.data import data_config
from plvo_bench.learned.dense import DenseFeatures
from plvo_bench.learned.glue_matcher import ConfigError, GlueMatcher
from plvo_bench.learned.line_gnn import LineGNN, line_gnn
from plvo_bench.learned.lpoints import canonical_directions, descriptor_dim, sample_lpoints
from plvo_bench.learned.train import build_net

W, H, D = 96, 64, 8
SIDE = {"side_offset_px": 4.0, "line_geometry": True, "min_per_line": 64, "max_per_line": 64}


def _feats(seed: int = 0) -> DenseFeatures:
    """Full-resolution maps (scale 1): a descriptor sample at a pixel reads that pixel."""
    g = torch.Generator().manual_seed(seed)
    return DenseFeatures(
        np.zeros((0, 2), np.float32),
        np.zeros(0, np.float32),
        np.zeros((0, D), np.float32),
        torch.randn(D, H, W, generator=g),
        torch.rand(H, W, generator=g),
        (W, H),
        (W, H),
        (1.0, 1.0),
        "bilinear",
    )


def test_descriptor_dim_follows_the_config():
    assert descriptor_dim(64) == 64
    assert descriptor_dim(64, {"side_offset_px": 3.0}) == 192
    assert descriptor_dim(64, {"line_geometry": True}) == 67
    assert descriptor_dim(64, {"side_offset_px": 3.0, "line_geometry": True}) == 195


def test_side_samples_sit_on_the_normal_of_the_canonical_direction():
    f = _feats()
    lines = np.array([[20.0, 10.0, 20.0, 50.0], [10.0, 30.0, 80.0, 30.0], [70.0, 10.0, 40.0, 40.0]])
    q = sample_lpoints(lines, f, **SIDE)
    assert q.descriptors.shape == (len(q), descriptor_dim(D, SIDE))
    u = canonical_directions(lines)[q.line_index]
    n = np.stack([-u[:, 1], u[:, 0]], 1)
    centre, plus, minus = (q.descriptors[:, k * D : (k + 1) * D] for k in range(3))
    assert np.allclose(centre, f.sample_descriptors(q.keypoints).numpy(), atol=1e-6)
    assert np.allclose(plus, f.sample_descriptors(q.keypoints + 4.0 * n).numpy(), atol=1e-5)
    assert np.allclose(minus, f.sample_descriptors(q.keypoints - 4.0 * n).numpy(), atol=1e-5)
    # the two sides read other pixels than the centre: the descriptor really changed
    assert np.abs(plus - centre).max() > 0.1 and np.abs(minus - centre).max() > 0.1


def test_swapped_endpoints_give_the_same_descriptors():
    """Detectors do not keep endpoint order across views: the side called '+' and the
    geometry must not depend on it (except on the (1, -1) diagonal seam)."""
    f = _feats(1)
    rng = np.random.default_rng(0)
    lines = rng.uniform([5, 5, 5, 5], [W - 5, H - 5, W - 5, H - 5], (30, 4))
    d = lines[:, 2:] - lines[:, :2]
    lines = lines[np.abs(d[:, 0] + d[:, 1]) > 1.0]  # off the seam
    swapped = lines[:, [2, 3, 0, 1]]
    a, b = sample_lpoints(lines, f, **SIDE), sample_lpoints(swapped, f, **SIDE)
    # the same points (t runs the other way), so compare per line, sorted by position
    for li in range(len(lines)):
        ka, kb = a.keypoints[a.line_index == li], b.keypoints[b.line_index == li]
        da, db = a.descriptors[a.line_index == li], b.descriptors[b.line_index == li]
        oa, ob = np.lexsort(ka.T[::-1]), np.lexsort(kb.T[::-1])
        assert np.allclose(ka[oa], kb[ob], atol=1e-4)
        assert np.allclose(da[oa], db[ob], atol=1e-4)


def test_geometry_channels():
    f = _feats()
    lines = np.array([[10.0, 20.0, 58.0, 20.0], [30.0, 5.0, 30.0, 53.0], [10.0, 10.0, 40.0, 40.0]])
    q = sample_lpoints(lines, f, line_geometry=True, min_per_line=64, max_per_line=64)
    geo = q.descriptors[:, D:]
    want = {0: (1.0, 0.0, 48 / W), 1: (-1.0, 0.0, 48 / W), 2: (0.0, 1.0, np.hypot(30, 30) / W)}
    for li, (c2, s2, length) in want.items():
        assert np.allclose(geo[q.line_index == li], [c2, s2, length], atol=1e-6)


def test_side_samples_past_the_border_read_the_border_not_zeros():
    f = _feats()
    q = sample_lpoints(np.array([[3.0, 10.0, 3.0, 50.0]]), f, side_offset_px=8.0, border_px=2.0)
    sides = q.descriptors[:, D:]
    assert np.allclose(np.linalg.norm(sides.reshape(len(q), 2, D), axis=-1), 1.0, atol=1e-5)


def test_lpoint_config_is_strict_and_ranged():
    with pytest.raises(ConfigError, match="side_offset_px"):
        sample_lpoints(np.zeros((0, 4)), _feats(), side_offset_px=100.0)
    with pytest.raises(ConfigError, match="line_geometry"):
        sample_lpoints(np.zeros((0, 4)), _feats(), line_geometry=1.0)
    # the training data config takes every L-point key (it is the one the weights store)
    assert data_config({"lpoints": {"side_offset_px": 3.0}})["lpoints"]["side_offset_px"] == 3.0
    with pytest.raises(ConfigError, match="lpoints.nope"):
        data_config({"lpoints": {"nope": 1}})
    with pytest.raises(ConfigError, match="lpoints.side_offset_px"):
        data_config({"lpoints": {"side_offset_px": -1.0}})


def _random_lines(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform([5, 5, 5, 5], [W - 5, H - 5, W - 5, H - 5], (n, 4))


MODEL = {"descriptor_dim": D, "encoder_hidden": [8], "heads": 2, "sinkhorn_iters": 10}


def test_untrained_line_aware_network_matches_like_the_plain_one():
    """The input projection starts as 'centre descriptor only' and the residual branches
    at zero: before training, the extra channels change no match."""
    f0, f1 = _feats(2), _feats(2)
    lines0 = _random_lines(12, 3)
    lines1 = lines0 + np.random.default_rng(4).normal(0, 0.3, lines0.shape)
    torch.manual_seed(0)
    plain = LineGNN(MODEL).eval()
    torch.manual_seed(1)
    aware = LineGNN(MODEL, SIDE).eval()
    assert aware.input_proj is not None and aware.conf["input_dim"] == descriptor_dim(D, SIDE)
    a = aware.match_lines(lines0, f0, lines1, f1)
    p = (
        LineGNN(MODEL, {**SIDE, "side_offset_px": 0.0, "line_geometry": False})
        .eval()
        .match_lines(lines0, f0, lines1, f1)
    )
    assert plain.input_proj is None
    assert len(a.lpoint_matches) > 0
    assert np.array_equal(a.lpoint_matches, p.lpoint_matches)
    assert np.array_equal(a.matches, p.matches)


def test_input_dim_conflicts_and_projection_is_trainable(tmp_path):
    with pytest.raises(ConfigError, match="input_dim 10 does not match"):
        LineGNN({**MODEL, "input_dim": 10}, SIDE)
    with pytest.raises(ConfigError, match="below descriptor_dim"):
        GlueMatcher({**MODEL, "input_dim": 4})
    net = build_net("lines", {"model": MODEL, "lpoints": SIDE})
    assert isinstance(net, LineGNN)
    Din = descriptor_dim(D, SIDE)
    g = torch.Generator().manual_seed(0)
    data = {
        f"{name}{k}": t
        for k in "01"
        for name, t in (
            ("keypoints", torch.rand(1, 20, 2, generator=g) * 60),
            ("scores", torch.rand(1, 20, generator=g)),
            ("descriptors", torch.nn.functional.normalize(torch.randn(1, 20, Din, generator=g), dim=-1)),
            ("image_size", torch.tensor([[W, H]], dtype=torch.float32)),
        )
    }
    net.train()
    net(data)["log_assignment"][0, :20, :20].diagonal().sum().backward()
    assert net.input_proj is not None and net.input_proj.weight.grad is not None
    # the side / geometry columns get a gradient: training can use them
    assert net.input_proj.weight.grad[:, D:].abs().sum() > 0
    with pytest.raises(ConfigError, match="descriptors0 have dim 8"):
        net.eval()({**data, "descriptors0": data["descriptors0"][..., :D]})
    # weights + their L-point config round-trip through the weights file
    path = tmp_path / "model.pt"
    torch.save({"net": "lines", "model": net.state_dict(), "model_config": net.conf, "lpoints": SIDE, "vote": {}}, path)
    back = line_gnn(weights=str(path))
    assert back.lpoint_conf["side_offset_px"] == 4.0 and back.conf["input_dim"] == Din
    assert torch.equal(back.input_proj.weight, net.input_proj.weight)
    assert descriptor_dim(D, lpoints.DEFAULT_CONF) == D  # off by default: shipped weights unchanged


def test_training_baselines_build_the_line_aware_architecture():
    """The record's 'untrained' baseline is the trained network's architecture: with
    line-aware L-points its input is wider than the dense map (a cpu-session run crashed at
    its very end building it with the default L-point config)."""
    from plvo_bench.jobs.train_matcher import baselines

    lp = {"side_offset_px": 2.0, "line_geometry": True}
    model = {"descriptor_dim": 64, "input_dim": 64 * 3 + 3}
    res = baselines("lines", model, [], lpoints=lp)
    assert set(res) == {"untrained", "mnn"}
