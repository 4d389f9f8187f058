"""Stereo point+line VO on a tiny exact synthetic world (tests/helpers/stereo_world.py).

Accuracy bound: ATE RMSE < 2 % of the path length for points and points+lines. The images
are exact ray casts with known poses, so the remaining error is feature localisation
(integer ORB positions at pyramid levels, sub-pixel disparity from a parabola fit) over 7
frame-to-frame steps; measured 0.7-1.2 %, so 2 % leaves margin yet fails on any
convention or scale error (a 1 % depth-scale bias alone costs ~1 %, a wrong sign tens of %).
"""

import numpy as np
import pytest
from helpers.stereo_world import make_sequence

from plvo_bench.conventions import invert
from plvo_bench.vo import MethodError, VOConfigError, get_method, list_methods, run_vo
from plvo_bench.vo.geometry import fit_line_3d, line_residuals, segment_lines
from plvo_bench.vo.stereo import refine_disparity

N = 8


@pytest.fixture(scope="module")
def textured():
    seq = make_sequence(N, seed=0)
    for i in range(N):
        seq.frame(i)
    return seq


@pytest.fixture(scope="module")
def stripes():
    return make_sequence(N, scene="stripes")


def ate(res, seq):
    e = np.linalg.norm(res.T_world_left[:, :3, 3] - seq.poses_left[:, :3, 3], axis=1)
    return float(np.sqrt(np.mean(e**2)))


def test_methods_are_listed_and_checked():
    ms = list_methods()
    assert {"orb", "sift", "orb+lsd-lbd", "sift+lsd-lbd", "lsd-lbd-only", "orb+edlines-lbd"} <= set(ms)
    assert all(ms.values())
    assert get_method("orb+lsd-lbd").mode == "both"
    with pytest.raises(MethodError, match="unknown VO method 'nope'.*orb"):
        get_method("nope")


def test_bad_arguments_give_clear_errors(textured):
    with pytest.raises(MethodError, match="no line detector"):
        run_vo(textured, "orb", mode="lines", progress=False)
    with pytest.raises(VOConfigError, match="'mode'"):
        run_vo(textured, "orb", mode="all", progress=False)
    with pytest.raises(VOConfigError, match="'mask'"):
        run_vo(textured, "orb", mask="segformer", progress=False)
    with pytest.raises(VOConfigError, match="unknown key"):
        run_vo(textured, "orb", config={"stero": {}}, progress=False)


@pytest.mark.parametrize("mode,bound", [("points", 0.02), ("lines", 0.02), ("both", 0.02)])
def test_vo_recovers_the_trajectory(textured, mode, bound):
    res = run_vo(textured, "orb+lsd-lbd", mode=mode, progress=False)
    assert res.T_world_left.shape == (N, 4, 4) and res.mode == mode
    np.testing.assert_allclose(res.T_world_left[0], textured.poses_left[0])
    assert [r.status for r in res.records] == ["init"] + ["ok"] * (N - 1)
    assert ate(res, textured) < bound * textured.path_length
    # relative rotation is recovered too (< 0.5 deg per step)
    for i in range(1, N):
        dT = invert(res.T_world_left[i - 1]) @ res.T_world_left[i]
        dG = invert(textured.poses_left[i - 1]) @ textured.poses_left[i]
        E = invert(dG) @ dT
        assert np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1))) < 0.5


def test_frame_records_are_filled(textured):
    res = run_vo(textured, "orb+lsd-lbd", progress=False)
    for r in res.records[1:]:
        assert r.ref_index == r.index - 1
        assert len(r.kpts_prev) and len(r.kpts_cur) and len(r.lines_prev) and len(r.lines_cur)
        assert r.point_matches[:, 0].max() < len(r.kpts_prev) and r.point_matches[:, 1].max() < len(r.kpts_cur)
        assert r.line_matches[:, 0].max() < len(r.lines_prev) and r.line_matches[:, 1].max() < len(r.lines_cur)
        assert 0 < r.n_point_inliers <= len(r.point_matches) and 0 < r.n_line_inliers <= len(r.line_matches)
        assert r.n_stereo_points > 0 and r.n_stereo_lines > 0
        assert {"detect", "describe", "stereo", "match", "pose", "total"} <= set(r.timings)
        # detect/describe/stereo are summed over the two threads; match and pose are serial
        assert r.timings["total"] >= r.timings["match"] + r.timings["pose"]
        # the stereo lines of the current frame, indexed into its segments
        assert len(r.lines3d_idx) == r.n_stereo_lines == len(r.lines3d_cur)
        assert r.lines3d_idx.max() < len(r.lines_cur) and np.all(np.isfinite(r.lines3d_cur))
        assert np.all(r.lines3d_cur[..., 2] > 0)
    assert res.config["method"]["point_feature"] == "orb"


def test_threads_change_nothing_but_speed(textured):
    """The left image's lines run in a worker thread; results must equal the serial run,
    and a serial run's stage times add up to no more than its wall time."""
    a = run_vo(textured, "orb+lsd-lbd", progress=False)
    b = run_vo(textured, "orb+lsd-lbd", progress=False, config={"tracking": {"threads": 1}})
    assert np.array_equal(a.T_world_left, b.T_world_left)
    for ra, rb in zip(a.records, b.records):
        assert np.array_equal(ra.line_matches, rb.line_matches) and np.array_equal(ra.lines3d_cur, rb.lines3d_cur)
        st = sum(v for k, v in rb.timings.items() if k != "total")
        assert st <= rb.timings["total"] + 1e-9


def test_worker_thread_only_for_components_that_declare_thread_safe(textured, monkeypatch):
    """The pipeline asks the components, not a list of names: one undeclared component in
    the worker's share (point feature, line detector, line descriptor) keeps it serial."""
    from plvo_bench.features import LBD, LSD, ORB
    from plvo_bench.vo.pipeline import StereoVO, thread_safe

    def threaded(mode: str) -> bool:
        vo = StereoVO(textured.rig, "orb+lsd-lbd", mode)
        try:
            return vo._pool is not None
        finally:
            vo.close()

    assert threaded("both") and threaded("lines") and not threaded("points")
    assert not thread_safe(object())  # undeclared: serial
    for cls in (ORB, LSD, LBD):
        with monkeypatch.context() as m:
            m.setattr(cls, "thread_safe", False)
            assert not threaded("both")
            assert threaded("lines") == (cls is ORB)  # lines mode never runs the point feature


@pytest.mark.parametrize("line_stereo", ["search", "match"])
def test_stereo_lines_are_accurate(textured, line_stereo):
    """Triangulated line endpoints against the exact synthetic depth: an endpoint lies on
    its segment's ray, so its z must equal the GT z-depth there (up to the pixel the depth
    is read at). A disparity bias of 1 px would show as ~10 % here."""
    from plvo_bench.features import LINE_DESCRIPTORS, LINE_DETECTORS
    from plvo_bench.matching import LINE_MATCHERS
    from plvo_bench.vo.stereo import DEFAULT_CONF, make_stereo

    conf = {**DEFAULT_CONF, "line_stereo": line_stereo}
    st = make_stereo(textured.rig, conf)
    ld, lde, lm = LINE_DETECTORS.create("lsd"), LINE_DESCRIPTORS.create("lbd"), LINE_MATCHERS.create("lbd-nn")
    f = textured.frame(2)
    ll = lde(f.left, ld(f.left))
    lr = lde(f.right, ld(f.right)) if st.needs_right_lines else None
    assert st.needs_right_lines == (line_stereo == "match")
    out = st.lines(f.left, f.right, ll, lr, lm)
    assert out.valid.sum() >= 15
    seg = ll.segments[out.valid]
    h, w = f.depth_left.shape
    rel = []
    for k, (u, v) in enumerate([(0, 1), (2, 3)]):
        x = np.clip(np.rint(seg[:, u]).astype(int), 0, w - 1)
        y = np.clip(np.rint(seg[:, v]).astype(int), 0, h - 1)
        z = f.depth_left[y, x]
        rel.append(np.abs(out.P[out.valid][:, k, 2] - z) / np.maximum(z, 1e-6))
    rel = np.concatenate(rel)
    # edges sit on depth discontinuities: a share of endpoints reads the other side's depth
    assert np.median(rel) < 0.03 and np.mean(rel < 0.1) > 0.7


def test_batched_line_fit_equals_one_line_fits():
    from plvo_bench.vo.geometry import fit_lines_3d

    rng = np.random.default_rng(5)
    P = np.zeros((30, 10, 3))
    tol = np.full((30, 10), 0.05)
    valid = rng.random((30, 10)) > 0.15
    true_d = rng.standard_normal((30, 3))
    true_d /= np.linalg.norm(true_d, axis=1, keepdims=True)
    for n in range(30):
        d = true_d[n]
        P[n] = rng.uniform(-2, 2, 3) + [0, 0, 10] + np.linspace(-2, 2, 10)[:, None] * d
        P[n] += rng.normal(0, 0.01, (10, 3))
        bad = rng.random(10) < 0.3
        P[n, bad] += rng.normal(0, 0.5, (bad.sum(), 3))
    c, dirn, keep, ok = fit_lines_3d(P, tol, valid, 5)
    assert ok.sum() >= 20 and np.all(np.abs((dirn * true_d).sum(1))[ok] > 0.995)
    for n in range(30):
        one = fit_line_3d(P[n][valid[n]], 0.05, 5)
        assert ok[n] == (one is not None)
        if one is not None:
            assert np.allclose(c[n], one[0]) and abs(abs(dirn[n] @ one[1]) - 1) < 1e-9
            assert np.array_equal(keep[n][valid[n]], one[2]) and not keep[n][~valid[n]].any()


def test_pose_jacobians_match_finite_differences(textured):
    from plvo_bench.vo.geometry import apply_increment, line_jacobian, point_jacobian, point_residuals

    K = textured.rig.intrinsics
    rng = np.random.default_rng(2)
    P = rng.uniform([-3, -2, 4], [3, 2, 12], (6, 3))
    uv = rng.uniform(0, 100, (6, 2))
    L = rng.uniform([-3, -2, 4], [3, 2, 12], (5, 2, 3))
    l2 = segment_lines(rng.uniform(0, 100, (5, 4)))
    T = apply_increment(np.array([0.02, -0.01, 0.03, 0.1, -0.2, 0.3]), np.eye(4))

    def num(f):
        cols = []
        for k in range(6):
            e = np.zeros(6)
            e[k] = 1e-6
            cols.append((f(apply_increment(e, T)) - f(apply_increment(-e, T))) / 2e-6)
        return np.stack(cols, 1)

    assert np.allclose(num(lambda X: point_residuals(X, K, P, uv).ravel()), point_jacobian(T, K, P), atol=1e-5)
    assert np.allclose(num(lambda X: line_residuals(X, K, L, l2).ravel()), line_jacobian(T, K, L, l2), atol=1e-5)


def test_lines_only_tracks_texture_poor_scene_where_points_fail(stripes):
    pts = run_vo(stripes, "orb+lsd-lbd", mode="points", progress=False)
    lin = run_vo(stripes, "orb+lsd-lbd", mode="lines", progress=False)
    assert sum(r.status == "fallback" for r in pts.records) >= N // 2
    assert [r.status for r in lin.records[1:]] == ["ok"] * (N - 1)
    # the lines-only bound is looser: two families of parallel lines constrain the pose less
    assert ate(lin, stripes) < 0.05 * stripes.path_length < ate(pts, stripes)


class _Blackout:
    """Wraps a source and blacks out some frames (a sensor dropout)."""

    def __init__(self, seq, black):
        self.seq, self.black = seq, set(black)
        self.rig, self.timestamps = seq.rig, seq.timestamps

    def __len__(self):
        return len(self.seq)

    def frame(self, i):
        f = self.seq.frame(i)
        if i not in self.black:
            return f
        from dataclasses import replace

        return replace(f, left=np.zeros_like(f.left), right=np.zeros_like(f.right))


def test_black_frame_is_survived_and_flagged(textured):
    res = run_vo(_Blackout(textured, [4]), "orb+lsd-lbd", progress=False)
    st = [r.status for r in res.records]
    assert st[4] == "fallback" and st.count("fallback") == 1
    assert res.records[5].ref_index == 3  # tracked against the last good frame
    assert ate(res, textured) < 0.03 * textured.path_length


def test_gt_mask_discards_dynamic_features():
    seq = make_sequence(5, dynamic_box=True)
    res = run_vo(seq, "orb+lsd-lbd", mask="gt", progress=False)
    for r in res.records:
        dyn = seq.frame(r.index).dynamic_mask_left
        uv = np.rint(r.kpts_cur).astype(int)
        assert dyn.any() and not dyn[uv[:, 1], uv[:, 0]].any()
    raw = run_vo(seq, "orb", progress=False)
    hits = [
        seq.frame(r.index).dynamic_mask_left[tuple(np.rint(r.kpts_cur[:, ::-1]).astype(int).T)].sum()
        for r in raw.records
    ]
    assert min(hits) > 5  # the box does carry features without the mask

    class NoMask:
        rig, timestamps = seq.rig, seq.timestamps
        __len__ = lambda self: 2  # noqa: E731

        def frame(self, i):
            f = seq.frame(i)
            return type("F", (), {"left": f.left, "right": f.right, "T_world_left": f.T_world_left})()

    with pytest.raises(VOConfigError, match="dynamic_mask_left"):
        run_vo(NoMask(), "orb", mask="gt", progress=False)


def test_line_residual_zero_for_exact_and_grows_with_perturbation(textured):
    K = textured.rig.intrinsics
    rng = np.random.default_rng(3)
    # 3D lines in the reference camera frame, observed in the current camera
    L_ref = np.stack([rng.uniform([-3, -2, 5], [3, 2, 15], (20, 3)), rng.uniform([-3, -2, 5], [3, 2, 15], (20, 3))], 1)
    T = invert(textured.poses_left[1]) @ textured.poses_left[0]  # T_cur_ref
    Pc = L_ref.reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
    uv, _ = K.project(Pc)
    seg = uv.reshape(20, 4)
    # observe a *different part* of each line: the residual is an infinite-line distance
    seg2 = np.concatenate([seg[:, :2] + 0.3 * (seg[:, 2:] - seg[:, :2]), seg[:, 2:]], 1)
    r0 = line_residuals(T, K, L_ref, segment_lines(seg2))
    assert np.abs(r0).max() < 1e-6
    prev = 0.0
    for eps in (1e-3, 1e-2, 5e-2):
        Tp = T.copy()
        Tp[:3, 3] += eps * np.array([1.0, 0.5, -0.2])
        r = np.sqrt(np.mean(line_residuals(Tp, K, L_ref, segment_lines(seg2)) ** 2))
        assert r > prev
        prev = r
    assert prev > 1.0


def test_fit_line_3d_rejects_outliers():
    d = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    P = np.array([0.0, 0, 10]) + np.linspace(-2, 2, 12)[:, None] * d
    P[3] += [0.5, -0.4, 0.8]  # a bad disparity
    c, dirn, keep = fit_line_3d(P, 0.05, 5)
    assert not keep[3] and keep.sum() == 11 and abs(abs(dirn @ d) - 1) < 1e-9


def test_subpixel_disparity_refinement():
    import cv2

    rng = np.random.default_rng(0)
    left = cv2.GaussianBlur((rng.random((60, 120)) * 255).astype(np.float32), (0, 0), 1.5)
    true_d = 7.3
    right = cv2.warpAffine(left, np.float32([[1, 0, -true_d], [0, 1, 0]]), (120, 60), flags=cv2.INTER_CUBIC)
    xy = np.array([[50.0, 30], [70, 20], [90, 40]])
    d = refine_disparity(left.astype(np.uint8), np.clip(right, 0, 255).astype(np.uint8), xy, np.full(3, 7.0), 5)
    assert np.all(np.abs(d - true_d) < 0.15)


def test_stereo_point_matcher_option(textured):
    """stereo.point_matcher = "mnn" swaps the left-right matcher only: for ORB (whose own
    matcher is mutual NN) the result is identical; an unknown value is refused by name."""
    a = run_vo(textured, "orb", progress=False)
    b = run_vo(textured, "orb", progress=False, config={"stereo": {"point_matcher": "mnn"}})
    assert np.array_equal(a.T_world_left, b.T_world_left)
    with pytest.raises(ValueError, match="stereo.point_matcher"):
        run_vo(textured, "orb", progress=False, config={"stereo": {"point_matcher": "gnn"}})


def test_method_stereo_config_and_torch_threads_are_applied_and_restored(textured):
    """A method's own conf["stereo"] reaches the stereo stage (run config overrides it), and
    the VO's torch thread setting is undone when the run ends."""
    import dataclasses

    torch = pytest.importorskip("torch")
    spec = dataclasses.replace(get_method("orb"), name="orb-test-stereo", conf={"stereo": {"patch": 7}})
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        r = run_vo(textured, spec, progress=False, config={"tracking": {"torch_threads": 1}})
        assert r.config["stereo"]["patch"] == 7
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    r = run_vo(textured, spec, progress=False, config={"stereo": {"patch": 3}})
    assert r.config["stereo"]["patch"] == 3


# ----------------------------------------------------------------------------- worker stereo


@pytest.mark.parametrize("where", ["none", "points", "lines", "both"])
def test_worker_stereo_changes_nothing_but_speed(textured, where):
    """tracking.worker_stereo moves the frame's left-right matching into the worker thread
    (the ORB + LBD matchers declare thread_safe): same trajectory, matches and 3D lines as
    the serial run, whichever thread ran which task."""
    from plvo_bench.vo.pipeline import StereoVO

    vo = StereoVO(textured.rig, "orb+lsd-lbd", config={"tracking": {"worker_stereo": where}})
    try:
        assert (vo._worker_points, vo._worker_lines) == (where in ("points", "both"), where in ("lines", "both"))
    finally:
        vo.close()
    a = run_vo(textured, "orb+lsd-lbd", progress=False, config={"tracking": {"worker_stereo": where}})
    b = run_vo(textured, "orb+lsd-lbd", progress=False, config={"tracking": {"threads": 1}})
    assert np.array_equal(a.T_world_left, b.T_world_left)
    for ra, rb in zip(a.records, b.records):
        assert np.array_equal(ra.point_matches, rb.point_matches) and np.array_equal(ra.line_matches, rb.line_matches)
        assert ra.n_stereo_points == rb.n_stereo_points and np.array_equal(ra.lines3d_cur, rb.lines3d_cur)


def test_worker_stereo_only_where_safe(textured, monkeypatch):
    """No stereo in the worker for SGBM (it caches a disparity map on its object), for a
    matcher that does not declare thread_safe, or without the worker; a bad value fails."""
    from plvo_bench.matching.points import MutualNN
    from plvo_bench.vo.pipeline import StereoVO

    def flags(config, mode="both"):
        vo = StereoVO(textured.rig, "orb+lsd-lbd", mode, config=config)
        try:
            return vo._worker_points, vo._worker_lines
        finally:
            vo.close()

    assert flags({"tracking": {"worker_stereo": "both"}}) == (True, True)
    assert flags({"tracking": {"worker_stereo": "both"}, "stereo": {"method": "sgbm"}}) == (False, False)
    assert flags({"tracking": {"worker_stereo": "both", "threads": 1}}) == (False, False)
    assert flags({"tracking": {"worker_stereo": "both"}}, "lines") == (False, True)
    with monkeypatch.context() as m:
        m.setattr(MutualNN, "thread_safe", False)
        assert flags({"tracking": {"worker_stereo": "both"}}) == (False, True)
    with pytest.raises(VOConfigError, match="tracking.worker_stereo"):
        StereoVO(textured.rig, "orb+lsd-lbd", config={"tracking": {"worker_stereo": "main"}})


def test_job_runs_each_task_once_waits_and_reraises():
    """_Job: a claimed task is not run again, get() waits for the thread that runs it and
    re-raises its error."""
    import threading

    from plvo_bench.vo.pipeline import _Job

    calls, gate = [], threading.Event()

    def slow():
        gate.wait(5)
        calls.append("slow")
        return 1

    def bad():
        raise RuntimeError("boom")

    job = _Job({"slow": slow, "fast": lambda: calls.append("fast") or 2, "bad": bad})
    t = threading.Thread(target=lambda: job.run("slow"))
    t.start()
    while "slow" not in job._claimed:
        pass
    assert job.run("slow") is False  # claimed by the other thread
    gate.set()
    assert job.get("slow") == 1 and job.get("fast") == 2 and job.run("fast") is False
    t.join()
    with pytest.raises(RuntimeError, match="boom"):
        job.run("bad")
    with pytest.raises(RuntimeError, match="boom"):
        job.get("bad")
    assert calls == ["slow", "fast"] and job.run("nope") is False


def test_dense_gate_equals_the_full_table():
    """The gate from candidate pairs equals the (N0, N1) float32 arithmetic it replaces,
    on integer and fractional coordinates and at the gate's exact edges."""
    from plvo_bench.vo.stereo import dense_gate

    rng = np.random.default_rng(5)
    for trial in range(60):
        n0, n1 = rng.integers(0, 80, 2)
        xy0 = rng.integers(0, 64, (n0, 2)).astype(np.float32)
        xy1 = rng.integers(0, 64, (n1, 2)).astype(np.float32)
        if trial % 2:
            xy0 += rng.random((n0, 2)).astype(np.float32) * 1.7
            xy1 += rng.random((n1, 2)).astype(np.float32) * 1.7
        for tol, dmin, dmax in ((1.0, 1.0, 32.0), (0.0, 0.0, 8.0), (2.5, 0.3, 20.7)):
            dv = np.abs(xy0[:, None, 1] - xy1[None, :, 1])
            du = xy0[:, None, 0] - xy1[None, :, 0]
            ref = (dv <= tol) & (du >= dmin) & (du <= dmax)
            assert np.array_equal(dense_gate(xy0, xy1, tol, dmin, dmax), ref)


def test_gated_subsets_match_only_features_with_a_partner():
    """stereo.*_gate_prune: the matcher sees only the features with a partner in the gate,
    with the gate restricted to them, and its indices come back in the full sets."""
    from plvo_bench.features.types import Lines
    from plvo_bench.matching.types import Matches
    from plvo_bench.vo.stereo import _gated_subsets

    allowed = np.zeros((5, 4), bool)
    allowed[1, 2] = allowed[3, 0] = allowed[3, 2] = True
    seen = {}

    def matcher(a, b, allowed, image0, image1):
        seen.update(n0=len(a), n1=len(b), allowed=allowed.copy())
        return Matches(np.array([[0, 1], [1, 0]]), np.array([0.9, 0.8], np.float32))  # (1, 2), (3, 0)

    l0, l1 = Lines(np.arange(20, dtype=np.float32).reshape(5, 4)), Lines(np.ones((4, 4), np.float32))
    m = _gated_subsets(matcher, l0, l1, allowed, None, None)
    assert (seen["n0"], seen["n1"]) == (2, 2) and seen["allowed"].tolist() == [[False, True], [True, True]]
    assert m.idx.tolist() == [[1, 2], [3, 0]] and m.scores.tolist() == pytest.approx([0.9, 0.8])
    assert len(_gated_subsets(matcher, l0, l1, np.zeros((5, 4), bool), None, None)) == 0


def test_gate_prune_and_mnn_ratio_options_reach_the_stereo(textured):
    from plvo_bench.vo.stereo import DEFAULT_CONF, make_stereo

    s = make_stereo(textured.rig, {**DEFAULT_CONF, "point_mnn_ratio": 0.5})
    assert s._mnn.conf["ratio"] == 0.5
    r = run_vo(textured, "orb+lsd-lbd", progress=False, config={"stereo": {"line_gate_prune": True}})
    b = run_vo(textured, "orb+lsd-lbd", progress=False)
    assert r.config["stereo"]["line_gate_prune"] is True
    # LBD nearest neighbours only ever compete inside the gate: pruning changes nothing for
    # them (it matters for a learned matcher, whose context it removes)
    assert np.array_equal(r.T_world_left, b.T_world_left)
    assert all(np.array_equal(x.lines3d_cur, y.lines3d_cur) for x, y in zip(r.records, b.records))
