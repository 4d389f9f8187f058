"""External matches files (format plvo-matches-1) scored with the leaderboard's GT rules: a file
written from a built-in matcher's own output scores exactly as that matcher, and enters the
leaderboard as an '[external]' row."""

from __future__ import annotations

import numpy as np
import pytest

from plvo_bench.dataset.reader import open_sequence
from plvo_bench.eval import external_matches as xm
from plvo_bench.eval.matcher_bench import BenchSequence, export_matches
from plvo_bench.jobs import leaderboard as lb
from plvo_bench.vo.methods import MethodSpec

LBD8 = MethodSpec(
    "test-xm-lsd8-lbd",
    line_detector="lsd",
    line_descriptor="lbd",
    line_matcher="lbd-nn",
    mode="lines",
    conf={"line_detector": {"min_length": 8.0}},
)


@pytest.fixture(scope="module")
def files(tiny_clear, tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("xm")
    s = BenchSequence("clear", tiny_clear, open_sequence(tiny_clear))
    return {
        "points": export_matches(s, "orb+lsd-lbd", "points", d / "orb_points.npz"),
        "lines": export_matches(s, LBD8, "lines", d / "lbd8_lines.npz"),
    }


def _untimed(cell: dict) -> dict:
    return {k: v for k, v in cell.items() if k != "time_ms_median"}


def test_a_builtin_matchers_file_scores_identically(files, tiny_clear, tmp_path):
    data = lb.leaderboard(
        [tiny_clear],
        tmp_path,
        point_entries=[("orb+lsd-lbd", "ORB")],
        line_entries=[(LBD8, "LBD8")],
        external_matches=[f"orb-file={files['points']}", f"lbd-file={files['lines']}"],
        progress=False,
    )
    for kind, builtin, ext in (("points", "ORB", "orb-file [external]"), ("lines", "LBD8", "lbd-file [external]")):
        a, b = data[kind]["results"][builtin]["clear"], data[kind]["results"][ext]["clear"]
        assert a["M"] > 0 and a["counts"]["evaluable"] > 0  # real matches, judged by GT
        assert _untimed(b) == _untimed(a)  # every count, ratio, CI and wrong-match kind
        assert b["time_ms_median"] is None and a["time_ms_median"] is not None
        (entry,) = [e for e in data[kind]["entries"] if e["label"] == ext]
        assert entry["external"] is True and entry["sources"][0]["sha256"]
    md = (tmp_path / "leaderboard.md").read_text()
    assert "orb-file [external]" in md and "lbd-file [external]" in md


def test_a_changed_match_changes_the_score(files, tiny_clear, tmp_path):
    f = xm.read_matches(files["points"])
    seq = open_sequence(tiny_clear)
    plan = sorted(f.pairs)
    base = xm.score_file(f, seq, plan).summary()
    rolled = [
        xm.PairMatches(p.i, p.j, p.f0, p.f1, np.stack([p.matches[:, 0], np.roll(p.matches[:, 1], 1)], 1))
        for p in f.pairs.values()
    ]
    bad = xm.score_file(xm.read_matches(xm.write_matches(tmp_path / "r.npz", "points", rolled)), seq, plan).summary()
    assert bad["M"] == base["M"] and bad["precision"] < base["precision"]


def test_bad_files_are_one_clear_line(files, tiny_clear, tmp_path):
    z = dict(np.load(files["points"]))
    bad = tmp_path / "bad.npz"
    np.savez(bad, **{**z, "matches_0": np.array([[0, 10**6]])})
    with pytest.raises(xm.ExternalMatchesError, match=r"bad.npz: key 'matches_0': index outside f0_0"):
        xm.read_matches(bad)
    np.savez(bad, **{k: v for k, v in z.items() if k != "f1_0"})
    with pytest.raises(xm.ExternalMatchesError, match=r"no key 'f1_0'"):
        xm.read_matches(bad)
    np.savez(bad, **{**z, "format": np.array("other")})
    with pytest.raises(xm.ExternalMatchesError, match=r"key 'format': expected 'plvo-matches-1'"):
        xm.read_matches(bad)
    f = xm.read_matches(files["points"])
    with pytest.raises(xm.ExternalMatchesError, match=r"no matches for pair \(0, 2\)"):
        xm.score_file(f, open_sequence(tiny_clear), [(0, 2)])
    with pytest.raises(xm.ExternalMatchesError, match="expected NAME=FILE.npz"):
        lb.external_rows(["no-equals-sign"])
