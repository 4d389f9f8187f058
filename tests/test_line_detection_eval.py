"""Line-detection precision / recall against exact GT (plvo_bench/eval/line_detection.py)
and the `plvo-bench bench line-detect` command, on drawn rectangles (no renderer)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers.drawn_lines import rect_edges, write_drawn_sequence

from plvo_bench.bench.line_detect import bench_line_detect, parse_sets
from plvo_bench.cli import main
from plvo_bench.dataset.reader import Sequence
from plvo_bench.errors import PlvoError
from plvo_bench.eval.line_detection import (
    DetectionCounts,
    DetectionRule,
    EvalSequence,
    compare_to_reference,
    evaluate_detectors,
    score_image,
)

GT = np.concatenate([rect_edges(10, 10, 110, 70), [[150.0, 20.0, 150.0, 28.0]]])  # 4 long edges + one 8 px


def _rotate(s: np.ndarray, deg: float) -> np.ndarray:
    c = (s[:, :2] + s[:, 2:]) / 2
    a = np.radians(deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    p, q = (s[:, :2] - c) @ R.T + c, (s[:, 2:] - c) @ R.T + c
    return np.concatenate([p, q], 1)


def test_the_gt_itself_scores_one_and_the_short_segment_is_ignored():
    c = score_image(GT, GT)
    assert (c.detections, c.ignored, c.tp, c.gt) == (5, 1, 4, 4)
    assert c.precision == c.recall == c.f1 == 1.0
    assert c.length_precision == pytest.approx(1.0) and c.length_recall == pytest.approx(1.0)
    assert c.recall_visible is None  # no visibility given


@pytest.mark.parametrize(
    "move, at_most",
    [
        (lambda s: s + [0, 5, 0, 5], 0.5),  # 5 px down: the two horizontal edges leave the 3 px band
        (lambda s: s + [5, 5, 5, 5], 0.0),  # off every edge
        (lambda s: _rotate(s, 10.0), 0.0),  # 10 deg off each edge's direction
    ],
)
def test_shifted_or_rotated_detections_score_lower(move, at_most):
    c = score_image(move(GT[:4].astype(np.float64)), GT)
    assert c.precision is not None and c.precision <= at_most and c.recall <= at_most
    assert c.length_recall is not None and c.length_recall < 1.0


def test_a_shift_inside_the_tolerance_still_counts():
    c = score_image(GT[:4] + np.array([2.0, 2.0, 2.0, 2.0]), GT)
    assert c.precision == 1.0 and c.recall == 1.0


def test_fragments_and_duplicates_cost_precision_not_length_precision():
    top = GT[0]  # (9.5, 9.5) -> (109.5, 9.5)
    thirds = np.array([[9.5 + 100 * k / 3, 9.5, 9.5 + 100 * (k + 1) / 3, 9.5] for k in range(3)])
    c = score_image(thirds, GT)
    assert (c.tp, c.detections) == (1, 3) and c.precision == pytest.approx(1 / 3)
    assert c.length_precision == pytest.approx(1.0)
    assert c.length_recall == pytest.approx(100 / 320)  # the top edge of 100 + 60 + 100 + 60 px
    dup = score_image(np.stack([top, top]), GT)
    assert (dup.tp, dup.precision) == (1, 0.5)


def test_one_to_one_prefers_the_longer_overlap():
    # a short and a long detection on the same GT edge: the long one is the true positive
    det = np.array([[9.5, 9.5, 30.0, 9.5], [9.5, 10.0, 109.5, 10.0]])
    c = score_image(det, GT[:1])
    assert c.tp == 1 and c.detections == 2
    from plvo_bench.eval.line_detection import one_to_one

    assert list(one_to_one(det, GT[:1].astype(np.float64), DetectionRule())) == [-1, 0]


def test_visible_recall_counts_only_visible_gt_and_sums_keep_it():
    vis = np.array([True, True, False, False, True])
    c = score_image(GT[:2], GT, vis)
    assert (c.gt_visible, c.tp_visible, c.recall_visible) == (2, 2, 1.0) and c.recall == 0.5
    total = DetectionCounts()
    total.add(c)
    total.add(c)
    assert (total.images, total.gt_visible, total.tp) == (2, 4, 4)
    total.add(score_image(GT[:2], GT))  # an image without visibility data: the sum has none
    assert total.recall_visible is None and total.recall == 0.5
    with pytest.raises(Exception, match="one flag per GT segment"):
        score_image(GT, GT, vis[:2])


def test_empty_inputs_give_undefined_not_zero_division():
    c = score_image(np.zeros((0, 4)), np.zeros((0, 4)))
    assert c.precision is None and c.recall is None and c.f1 is None and c.length_precision is None
    c = score_image(GT, np.zeros((0, 4)))
    assert c.precision == 0.0 and c.recall is None


# ----------------------------------------------------------------------------- sequences


@pytest.fixture(scope="module")
def drawn(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("drawn")
    write_drawn_sequence(root, "boxes", seed=31, frames=4, w=96, h=72)
    write_drawn_sequence(root, "boxes", seed=31, frames=4, w=96, h=72, condition="fog")
    return root / "boxes"


def _oracle(seq: Sequence, shift: float = 0.0):
    """A detector that returns the GT of the frame whose image it is given."""
    table = {seq.image("left", i).tobytes(): seq.lines(i)[0].segments + shift for i in range(len(seq))}
    return lambda image: table[image.tobytes()]


def test_evaluate_detectors_aligns_frames_and_conditions(drawn):
    seqs = [EvalSequence(Sequence.open(drawn / c), c) for c in ("clear", "fog")]
    dets = {"oracle": _oracle(seqs[0].sequence), "off": _oracle(seqs[0].sequence, 6.0)}
    scores, shown = evaluate_detectors(seqs, dets, stride=2, progress=False, previews=1)
    o = scores["oracle"]
    assert set(o.conditions) == {"clear", "fog"} and o.overall.images == 4  # frames 0 and 2, two conditions
    assert o.overall.precision == 1.0 and o.overall.recall == 1.0
    assert scores["off"].overall.f1 == 0.0
    assert len(shown) == 2 and {p.label.split()[0] for p in shown} == {"clear", "fog"}
    cmp = compare_to_reference(scores, "oracle")["off"]
    assert not cmp["beats_reference"] and cmp["rows"]["clear"]["reference_f1"] == 1.0


def test_bench_writes_json_markdown_and_figure(drawn, tmp_path):
    out = tmp_path / "res" / "ld.json"
    r = bench_line_detect([drawn], ["lsd", "fld"], stride=1, out_json=out, progress=False)
    js = json.loads(out.read_text())
    assert js["benchmark"] == "line_detect" and js["rule"]["px"] == 3.0 and len(js["sequences"]) == 2
    lsd = js["detectors"]["lsd"]
    assert set(lsd["conditions"]) == {"clear", "fog"} and lsd["overall"]["images"] == 8
    assert 0.5 < lsd["overall"]["recall"] <= 1.0 and lsd["overall"]["length_recall"] > 0.8  # clean drawn edges
    assert "fld" in js["comparison"] and r["comparison"]["fld"]["reference"] == "lsd"
    assert "| lsd | clear |" in out.with_suffix(".md").read_text()
    import cv2

    fig = cv2.imread(str(out.with_suffix(".png")))
    assert fig is not None and fig.shape[1] == 800  # two detector columns of 400 px


def test_parse_sets():
    """The one --set grammar (plvo_bench.settings): line_detector.NAME.KEY or NAME:KEY, TOML
    values (strings quoted), layered key by key."""
    assert parse_sets(
        ["lsd:min_length=25", 'line_detector.lsd.denoise.mode="off"', 'sold2-lite:weights="a/b.pt"'],
        ["lsd", "sold2-lite"],
    ) == {
        "lsd": {"min_length": 25, "denoise": {"mode": "off"}},
        "sold2-lite": {"weights": "a/b.pt"},
    }
    with pytest.raises(PlvoError, match="a string needs quotes"):
        parse_sets(["sold2-lite:weights=a/b.pt"], ["sold2-lite"])  # bare words are no strings


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["/no/such/folder"], "folder not found"),
        (["{seq}", "--detectors", "hough"], "unknown line detector 'hough'"),
        (["{seq}", "--stride", "0"], "--stride: expected an integer >= 1"),
        (["{seq}", "--set", "fld:min_length=5"], "not in --detectors"),
        (["{seq}", "--set", "lsd:bogus=1"], "unknown key 'bogus'"),
        (["{seq}", "--set", "lsd.bogus=1"], "expected a key starting with line_detector"),
        (["{seq}", "--conditions", "night"], "none of the sequences"),
        ([], "no sequences"),
        (["{seq}", "--detectors", "sold2-lite", "--set", 'sold2-lite:weights="/no/such.pt"'], "train-detector"),
        (["{seq}", "--detectors", "sold2-lite", "--weights", "/no/such.pt"], "train-detector"),
    ],
)
def test_bench_cli_bad_input_is_one_line(drawn, tmp_path, capsys, argv, msg):
    argv = [a.replace("{seq}", str(drawn)) for a in argv]
    assert main(["bench", "line-detect", *argv, "--json", str(tmp_path / "x.json"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and "\n" not in err, err


def test_other_benches_refuse_sequence_arguments(capsys):
    with pytest.raises(SystemExit) as e:  # each benchmark's own parser knows no SEQUENCE argument
        main(["bench", "render", "some/folder"])
    assert e.value.code == 2
    assert "plvo-bench bench render: error: unrecognized arguments: some/folder" in capsys.readouterr().err
