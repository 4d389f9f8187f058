"""End-to-end render pipeline on the tiny scenario: exact GT, resume, determinism, CLI errors."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from plvo_bench.cli import main as cli_main
from plvo_bench.conventions import project_world, transform
from plvo_bench.dataset.reader import Sequence
from plvo_bench.jobs.render import render_scenario

TINY = Path(__file__).resolve().parents[1] / "scenarios" / "tiny.toml"

CONDITIONS = ("clear", "fog", "night", "night_unlit", "glare", "fog_night")


def test_every_condition_renders_and_reads_back(tiny_root):
    for c in CONDITIONS:
        seq = Sequence.open(tiny_root / "tiny" / c)
        assert len(seq) == 3
        assert seq.verify_checksums() > 0
        f = seq.frame(1)
        assert f.left.shape == (72, 96) and f.left.dtype == np.uint8
        assert (f.depth_left > 0).mean() > 0.3, "most of the view hits geometry"
        man = json.loads((tiny_root / "tiny" / c / "manifest.json").read_text())
        assert man["condition_params"]["kind"] == c
        assert man["renderer"]["variant"]["name"] in ("llvm_ad_rgb", "scalar_rgb", "cuda_ad_rgb")
        assert set(man["seeds"]) >= {"scenario", "world", "drive", "render", "sensor_noise"}


def test_gt_is_shared_across_conditions_by_hard_links(tiny_root):
    a = tiny_root / "tiny" / "clear" / "depth" / "left" / "000001.npz"
    b = tiny_root / "tiny" / "night" / "depth" / "left" / "000001.npz"
    assert os.path.samefile(a, b)


def test_conditions_differ_as_expected(tiny_root):
    import cv2

    imgs = {c: Sequence.open(tiny_root / "tiny" / c).frame(1).left.astype(np.float32) for c in CONDITIONS}
    assert imgs["night"].mean() < 0.7 * imgs["clear"].mean()
    # Structure contrast, not per-pixel noise: std of the blurred image.
    contrast = {c: cv2.GaussianBlur(im, (0, 0), 2.0).std() for c, im in imgs.items()}
    assert contrast["fog"] < contrast["clear"], "fog lowers contrast"
    assert (imgs["glare"] >= 250).mean() > (imgs["clear"] >= 250).mean(), "glare saturates"


def test_gt_lines_are_projections_of_the_3d_lines(tiny_clear):
    seq = Sequence.open(tiny_clear)
    f = seq.frame(2)
    lines3d = seq.lines3d_at(2)
    ep = {int(i): e for i, e in zip(lines3d.line_id, lines3d.endpoints)}
    checked = 0
    for seg, lid, e3, tr in zip(
        f.lines_left.segments, f.lines_left.line_id, f.lines_left.endpoints3d, f.lines_left.t_range
    ):
        # 3D endpoints of the piece lie on the GT 3D line at the recorded parameters...
        a, b = ep[int(lid)]
        np.testing.assert_allclose(e3, [a + tr[0] * (b - a), a + tr[1] * (b - a)], atol=1e-6)
        # ...and project exactly onto the 2D segment endpoints.
        uv, z = project_world(seq.intrinsics, f.T_world_left, e3)
        np.testing.assert_allclose(uv.ravel(), seg, atol=1e-3)
        checked += 1
    assert checked > 10


def test_left_depth_reprojects_into_right_with_disparity(tiny_clear):
    seq = Sequence.open(tiny_clear)
    f = seq.frame(1)
    K, rig = seq.intrinsics, seq.rig
    v, u = np.nonzero(f.depth_left > 0)
    z = f.depth_left[v, u].astype(np.float64)
    p_world = transform(f.T_world_left, K.unproject(np.stack([u, v], -1).astype(float), z))
    uv_r, z_r = project_world(K, f.T_world_right, p_world)
    np.testing.assert_allclose(u - uv_r[:, 0], rig.disparity_from_depth(z), atol=1e-6)
    np.testing.assert_allclose(uv_r[:, 1], v, atol=1e-6)
    # The right camera's own depth agrees where the point is visible there (same surface).
    ur, vr = np.rint(uv_r[:, 0]).astype(int), np.rint(uv_r[:, 1]).astype(int)
    ok = (ur >= 0) & (ur < K.width)
    zr = f.depth_right[vr[ok], ur[ok]]
    agree = np.abs(zr - z_r[ok]) < 0.02 * z_r[ok] + 0.05
    assert agree.mean() > 0.85


def test_gt_lines_lie_on_image_edges_in_clear(tmp_path):
    """Gradient magnitude along GT lines is far above that along random segments."""
    import cv2

    render_scenario(TINY, tmp_path, conditions=["clear"], frames=2, progress=False)
    f = Sequence.open(tmp_path / "tiny" / "clear").frame(1)
    img = cv2.GaussianBlur(f.left.astype(np.float32), (3, 3), 0)
    g = np.hypot(cv2.Sobel(img, cv2.CV_32F, 1, 0), cv2.Sobel(img, cv2.CV_32F, 0, 1))

    def mean_grad(segs):
        vals = []
        for x1, y1, x2, y2 in segs:
            t = np.linspace(0.1, 0.9, 20)
            xs, ys = x1 + t * (x2 - x1), y1 + t * (y2 - y1)
            # max over a 3x3 window: a GT edge sits between two pixel rows
            xi = np.clip(np.rint(xs).astype(int), 1, g.shape[1] - 2)
            yi = np.clip(np.rint(ys).astype(int), 1, g.shape[0] - 2)
            win = np.max([g[yi + dy, xi + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)
            vals.append(win.mean())
        return float(np.mean(vals))

    segs = f.lines_left.segments
    rng = np.random.default_rng(0)
    rand = np.column_stack(
        [
            rng.uniform(0, 95, len(segs)),
            rng.uniform(0, 71, len(segs)),
            rng.uniform(0, 95, len(segs)),
            rng.uniform(0, 71, len(segs)),
        ]
    )
    assert mean_grad(segs) > 2.0 * mean_grad(rand)


def test_resume_skips_finished_frames_and_is_deterministic(tmp_path, tiny_root):
    out = tmp_path / "r"
    shutil.copytree(tiny_root / "tiny" / "clear", out / "tiny" / "clear")
    d = out / "tiny" / "clear"
    before = json.loads((d / "manifest.json").read_text())["files"]
    # Simulate a kill in the middle of frame 2: its image is gone, a temp file is left over.
    (d / "left" / "000002.png").unlink()
    (d / "left" / ".000002.png.abc.tmp.png").write_bytes(b"half")
    stats = render_scenario(TINY, out, conditions=["clear"], frames=3, progress=False, cache_dir=tiny_root / ".cache")
    assert stats["clear"].frames_rendered == 1 and stats["clear"].frames_skipped == 2
    assert not list(d.rglob("*.tmp*")), "stale temporary files are cleaned"
    after = json.loads((d / "manifest.json").read_text())["files"]
    assert after == before, "re-rendering a frame reproduces it bit for bit"


def test_cli_reports_bad_scenario_clearly(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nwidth = 'x'\n")
    assert cli_main(["render", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "camera.width" in err and "Traceback" not in err
    assert cli_main(["render", str(TINY), "--conditions", "rain", "--out", str(tmp_path)]) == 2
    assert "conditions.rain" in capsys.readouterr().err


def test_preview_png(tiny_root, tmp_path):
    import cv2

    from plvo_bench.viz.preview import MIN_TILE_WIDTH, make_preview

    p = make_preview(tiny_root / "tiny", tmp_path / "p.png")
    img = cv2.imread(str(p))
    k = -(-MIN_TILE_WIDTH // 96)  # tiles upscaled by a whole factor to be readable
    assert img.shape[0] == 72 * k * (len(CONDITIONS) + 1) and img.shape[1] == 96 * k * 2  # conditions + depth row


@pytest.mark.slow
def test_main_job_end_to_end_on_tiny(tmp_path, tiny_root):
    """README's main command on the tiny scenario: render (resumed), preview, runs, report."""
    from plvo_bench.jobs.main import main_job

    shutil.copytree(tiny_root / "tiny", tmp_path / "tiny")
    report, failed = main_job(TINY, tmp_path, frames=3, methods=["orb+lsd-lbd"], results=tmp_path / "res")
    assert failed == []
    text = report.read_text()
    for c in CONDITIONS:
        assert c in text
    assert "Table I" in text and "Table II" in text
    assert (tmp_path / "tiny" / "preview.png").is_file()
    assert (tmp_path / "res" / "report.md").is_file()
    runs = sorted((tmp_path / "tiny" / "runs" / "clear").iterdir())
    assert [r.name for r in runs] == [
        "orb-lsd-lbd__both__mask-gt",
        "orb-lsd-lbd__lines__mask-gt",
        "orb-lsd-lbd__points__mask-gt",
    ]
    m = json.loads((runs[0] / "metrics.json").read_text())
    assert m["method"] == "orb+lsd-lbd" and m["condition"] == "clear"


def test_gt_correspondences_are_photometrically_consistent(tiny_clear):
    """Exact GT correspondences between consecutive clear frames link pixels of the same
    texture: their intensities correlate far better than shuffled correspondences."""
    import cv2

    from plvo_bench.gt.correspondences import gt_point_matches

    seq = Sequence.open(tiny_clear)
    a, b = seq.frame(1), seq.frame(2)
    grid = seq.intrinsics.pixel_grid().reshape(-1, 2)
    uv_b, valid = gt_point_matches(
        grid,
        a.depth_left,
        a.T_world_left,
        seq.intrinsics,
        b.depth_left,
        b.T_world_left,
        ignore_mask_a=a.dynamic_mask_left,
    )
    assert valid.mean() > 0.3
    ia = cv2.GaussianBlur(a.left.astype(np.float32), (0, 0), 0.7)
    ib = cv2.GaussianBlur(b.left.astype(np.float32), (0, 0), 0.7)
    src = grid[valid]
    va = ia[src[:, 1].astype(int), src[:, 0].astype(int)]

    def corr(shift):
        dst = (uv_b[valid] + shift).astype(np.float32)
        vb = cv2.remap(ib, dst[:, 0].reshape(-1, 1), dst[:, 1].reshape(-1, 1), cv2.INTER_LINEAR).ravel()
        return np.corrcoef(va, vb)[0, 1]

    good = corr((0.0, 0.0))
    assert good > 0.9
    # Sub-pixel exactness: the GT beats the same correspondences moved by one pixel.
    for shift in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)):
        assert good > corr(shift) + 0.03, shift


def test_mitsuba_camera_matches_our_conventions():
    """The world position Mitsuba hits at each pixel projects back onto that pixel's centre
    under conventions.Intrinsics/T_world_cam: one conversion, checked end to end."""
    from plvo_bench.jobs.render import prepare
    from plvo_bench.render.renderer import GeometryRenderer
    from plvo_bench.scenario import load_scenario

    sc = load_scenario(TINY)
    prep = prepare(sc, frames=2)
    rig = sc.camera.rig()
    geo = GeometryRenderer(prep.world, rig, with_position=True)
    T = prep.drive.T_world_left[1]
    gt = geo.render(float(prep.drive.timestamps[1]), T)
    for cam, pose in ((gt.left, T), (gt.right, rig.right_pose(T))):
        hit = cam.depth > 0
        uv, z = project_world(rig.intrinsics, pose, cam.position[hit].astype(np.float64))
        grid = rig.intrinsics.pixel_grid()[hit]
        assert np.abs(uv - grid).max() < 2e-3  # float32 positions at tens of metres
        np.testing.assert_allclose(z, cam.depth[hit], rtol=1e-5, atol=1e-4)


def test_main_job_records_a_failing_run_and_goes_on(tmp_path, tiny_root, monkeypatch):
    from plvo_bench.errors import PlvoError
    from plvo_bench.jobs import main as mj
    from plvo_bench.runs import runner as run_mod

    shutil.copytree(tiny_root / "tiny", tmp_path / "tiny")
    real = run_mod.run_method

    def flaky(method, seq_dir, **kw):
        if Path(seq_dir).name == "fog":
            raise PlvoError("simulated failure")
        return real(method, seq_dir, **kw)

    monkeypatch.setattr(run_mod, "run_method", flaky)
    report, failed = mj.main_job(TINY, tmp_path, frames=3, conditions=["clear", "fog"], methods=["orb"])
    assert [(f["condition"], f["method"]) for f in failed] == [("fog", "orb")]
    job = json.loads((report.parent / "job.json").read_text())
    assert job["failed_runs"][0]["error"] == "simulated failure" and len(job["runs"]) == 1
