"""Static HTML dashboard and leaderboard page (plvo_bench.html.dashboard):
built from the shipped default report (trimmed to three figures), a tiny-render leaderboard and
a history file; checked as text here and in headless Chromium (DOM, sort, console, requests)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from chromium_cdp import Browser, chromium_binary, dump_dom

from plvo_bench.eval.history import add_record, open_history
from plvo_bench.html import HtmlError, write_leaderboard_page
from plvo_bench.html import dashboard as dash
from plvo_bench.jobs import leaderboard as lb
from plvo_bench.vo.methods import MethodSpec

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "results" / "default"
HOSTILE = '<script>alert("x")</script> & co'
CHROMIUM = chromium_binary()
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason="chromium not installed (Debian: apt-get install chromium; setup.sh does it where apt exists)",
)


def _report(tmp: Path) -> Path:
    """The shipped default report.json with its figure list cut to two match images and a plot."""
    rep = json.loads((SHIPPED / "report.json").read_text())
    keep = ["matches_clear_orb-lsd-lbd--gt-mask_000016.jpg", "matches_clear_orbslam3_000016.jpg", "ape_box.png"]
    d = tmp / "report"
    d.mkdir()
    for f in keep:
        shutil.copyfile(SHIPPED / f, d / f)
    rep["figures"] = keep + ["not_drawn.png"]  # a listed figure that is absent is skipped
    (d / "report.json").write_text(json.dumps(rep))
    return d


def _history(path: Path) -> Path:
    conn = open_history(path)
    for k, (day, ate) in enumerate([("01", 0.10), ("02", 0.12), ("03", 0.25)]):
        rec = {
            "run_id": f"r{k}",
            "created": f"2025-01-{day}T03:00:00Z",
            "git_commit": f"c{k}",
            "machine": {"id": "m"},
            "suite": "nightly",
            "baseline": "main",
            "runs": [],
            "aggregate": [
                {"method": m, "condition": c, "metrics": {"ate_rmse_m": ate * (i + 1), "tracked_pct": 99.0}}
                for i, m in enumerate(("orb+lsd-lbd", "method2"))
                for c in ("clear", "fog")
            ],
        }
        flags = (
            []
            if k < 2
            else [
                {
                    "method": "orb+lsd-lbd",
                    "condition": "clear",
                    "metric": "ate_rmse_m",
                    "mark": "regressed",
                    "baseline_value": 0.10,
                    "value": 0.25,
                    "delta": 0.15,
                    "ci_low": 0.1,
                    "ci_high": 0.2,
                },
                {
                    "method": "method2",
                    "condition": "fog",
                    "metric": "tracked_pct",
                    "mark": "improved",
                    "baseline_value": 90.0,
                    "value": 99.0,
                    "delta": 9.0,
                    "ci_low": 2.0,
                    "ci_high": 12.0,
                },
                {
                    "method": "method2",
                    "condition": "clear",
                    "metric": "ate_rmse_m",
                    "mark": "ok",
                    "baseline_value": 0.5,
                    "value": 0.5,
                    "delta": 0.0,
                    "ci_low": -0.1,
                    "ci_high": 0.1,
                },
            ]
        )
        add_record(conn, rec, flags)
    conn.close()
    return path


@pytest.fixture(scope="module")
def site(tiny_root, tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("dashboard")
    hostile = MethodSpec("test-hostile", point_feature="orb", point_matcher="mnn", mode="points")
    lb.leaderboard(
        [tiny_root / "tiny"],
        tmp / "board",
        point_entries=[("orb+lsd-lbd", "ORB + MNN"), (hostile, HOSTILE)],
        line_entries=[("orb+lsd-lbd", "LSD + LBD")],
        max_pairs=2,
        progress=False,
    )
    out = tmp / "site"
    dash.dashboard(out, report=_report(tmp), leaderboard=tmp / "board", history=_history(tmp / "h.sqlite"))
    return out


def _row(html: str, key: str) -> list[str]:
    m = re.search(rf'<tr data-row="{re.escape(key)}"[^>]*>(.*?)</tr>', html, re.S)
    assert m, f"row {key} missing"
    return [re.sub(r"<[^>]+>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", m.group(1), re.S)]


# ----------------------------------------------------------------------------- as text


def test_folder_is_self_contained(site):
    names = sorted(str(p.relative_to(site)) for p in site.rglob("*") if p.is_file())
    assert names == [
        "img/ape_box.png",
        "img/leaderboard.png",
        "img/matches_clear_orb-lsd-lbd--gt-mask_000016.jpg",
        "img/matches_clear_orbslam3_000016.jpg",
        "index.html",
        "leaderboard.html",
        "report.html",
    ]
    for page in ("index", "report", "leaderboard"):
        html = (site / f"{page}.html").read_text()
        assert not re.search(r"https?://|//cdn|<link\b|<script\s+src", html, re.I), page
        refs = re.findall(r'(?:src|href)="([^"#]+)"', html)
        assert all((site / r).is_file() for r in refs), (page, refs)  # every reference is a file of the folder


def test_orbslam3_match_columns_read_dash(site):
    html = (site / "report.html").read_text()
    # expected values from the shipped report itself (it is regenerated with the renders)
    shipped = json.loads((SHIPPED / "report.json").read_text())
    detections = shipped["table_matches"]["orbslam3"]["points"]["clear"]["detections"]
    ate = shipped["table_rmse"]["clear"]["orbslam3"]["points"]
    cells = _row(html, "orbslam3.points.clear")  # method, features, condition, D, M, M/D, P, R, R vis
    assert cells[3] == str(detections) and cells[4:] == ["-"] * 5
    orb = _row(html, "orb-lsd-lbd-gt-mask.points.clear")
    assert orb[4] != "-" and float(orb[7]) > 0
    clear = _row(html, "orbslam3.points")  # the per-condition table: ATE is there, matches are '-'
    assert clear[2] == f"{ate:.3f}" and clear[-6:] == ["-"] * 6


def test_leaderboard_page_escapes_labels_and_shows_cis(site):
    html = (site / "leaderboard.html").read_text()
    assert "<script>alert" not in html and "&lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt; &amp; co" in html
    data = json.loads((site.parent / "board" / "leaderboard.json").read_text())
    s = data["points"]["results"]["ORB + MNN"]["clear"]
    assert s["precision_ci"] is None or s["precision_ci"][0] <= s["precision"] <= s["precision_ci"][1]
    if s["precision_ci"]:
        assert f"{100 * s['precision']:.1f} [{100 * s['precision_ci'][0]:.1f}, " in html


def test_index_lists_regressions_and_history(site):
    html = (site / "index.html").read_text()
    flag = _row(html, "0.orb-lsd-lbd.ate_rmse_m")
    assert flag[3] == "regressed" and flag[6] == "+0.15"
    assert "flag-improved" in html and ">ok<" not in html  # 'ok' flags are not listed
    assert html.count('<svg class="chart"') == 4  # 2 metrics x 2 conditions
    assert "ate_rmse_m, clear" in html and "2025-01-03T03:00:00Z: 0.25" in html


def test_hostile_names_stay_in_their_folders(tmp_path):
    src = tmp_path / "report"
    src.mkdir()
    secret = tmp_path / "secret.png"
    secret.write_bytes(b"x")
    for name in ("../secret.png", str(secret), "a/b.png", ".."):
        with pytest.raises(dash.DashboardError, match="plain file name"):
            dash.copy_asset(src, name, tmp_path / "out", "report figure")
    (src / "link.png").symlink_to(secret)  # a link out of the report folder is refused too
    with pytest.raises(dash.PlvoError, match="outside"):
        dash.copy_asset(src, "link.png", tmp_path / "out", "report figure")
    assert not (tmp_path / "out" / "img").exists()


def test_inputs_are_checked(tmp_path, site):
    with pytest.raises(dash.DashboardError, match="nothing to show"):
        dash.dashboard(tmp_path / "o")
    missing = tmp_path / "no.sqlite"
    with pytest.raises(dash.DashboardError, match="no.sqlite: --history"):
        dash.dashboard(tmp_path / "o", history=missing)
    assert not missing.exists()  # not created by the attempt
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "report.json").write_text('{"runs": []}')
    with pytest.raises(dash.DashboardError, match="key 'table_trajectory'"):
        dash.dashboard(tmp_path / "o", report=tmp_path / "r")
    data = json.loads((site.parent / "board" / "leaderboard.json").read_text())
    with pytest.raises(HtmlError, match="remote URL"):
        write_leaderboard_page(data, tmp_path / "x.html", image="https://example.com/p.png")
    r = subprocess.run(
        [sys.executable, "-m", "plvo_bench.cli", "dashboard", "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and r.stderr.startswith("plvo-bench dashboard: error: dashboard: nothing to show")


def test_suite_report_with_cis(tmp_path):
    rep = {
        "suite": "tiny",
        "metrics": ["ate_rmse_m", "tracked_pct"],
        "table": {
            "clear": {
                "orb": {
                    "ate_rmse_m": {"mean": 0.2, "lo": 0.1, "hi": 0.3, "n": 2, "level": 0.95},
                    "tracked_pct": {"mean": 100.0, "lo": None, "hi": None, "n": 1, "level": 0.95},
                }
            }
        },
    }
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "report.json").write_text(json.dumps(rep))
    dash.dashboard(tmp_path / "o", report=tmp_path / "r")
    assert _row((tmp_path / "o" / "report.html").read_text(), "clear.orb") == [
        "clear",
        "orb",
        "0.200 [0.100, 0.300]",
        "100.000",
        "2",
    ]


# ----------------------------------------------------------------------------- in Chromium


@needs_chromium
def test_pages_load_clean_in_chromium(site):
    clear_runs = sum(r["condition"] == "clear" for r in json.loads((SHIPPED / "report.json").read_text())["runs"])
    with Browser(CHROMIUM) as b:
        for page, table, n_rows in (
            ("index", "flags", 2),
            ("report", "cond-clear", clear_runs),  # one row per run of the shipped report
            ("leaderboard", "points-summary", 2),
        ):
            log = b.open((site / f"{page}.html").as_uri())
            assert log.errors() == [], (page, log.errors())
            assert log.requests and log.remote_requests() == [], (page, log.requests)
            assert b.evaluate("document.documentElement.getAttribute('data-js-errors')") is None
            assert b.evaluate(f"document.querySelectorAll('#{table} tbody tr').length") == n_rows
        # clicking a header sorts ascending, clicking again descending ('-' always last)
        b.open((site / "leaderboard.html").as_uri())
        th = "document.querySelector('#points-detail th[data-key=M]')"
        b.evaluate(f"{th}.click()")
        m_asc = b.evaluate(
            "Array.from(document.querySelectorAll('#points-detail tbody tr td:nth-child(9)')).map(td => td.textContent)"
        )
        assert [int(x) for x in m_asc] == sorted(int(x) for x in m_asc)
        b.evaluate(f"{th}.click()")
        assert b.evaluate("document.getElementById('points-detail').dataset.sorted") == "M:desc"


@needs_chromium
def test_sort_from_the_url_in_dumped_dom(site):
    data = json.loads((site.parent / "board" / "leaderboard.json").read_text())
    res = data["points"]["results"]
    dom = dump_dom(CHROMIUM, (site / "leaderboard.html").as_uri() + "#sort=points-detail/M:desc")
    order = re.search(r'id="points-detail"[^>]*data-order="([^"]*)"|data-order="([^"]*)"[^>]*id="points-detail"', dom)
    got = (order.group(1) or order.group(2)).split("|")
    assert len(got) == 2 * len(data["conditions"])
    ms = {f"{dash.slug(label)}.{dash.slug(c)}": per[c]["M"] for label, per in res.items() for c in data["conditions"]}
    assert [ms[k] for k in got] == sorted(ms.values(), reverse=True)
    dom = dump_dom(CHROMIUM, (site / "index.html").as_uri() + "#sort=delta:desc")
    assert re.search(r'data-sorted="delta:desc"', dom)
    assert re.search(r'data-order="1\.method2\.tracked_pct\|0\.orb-lsd-lbd\.ate_rmse_m"', dom)


@pytest.mark.slow
@needs_chromium
def test_the_browser_checks_do_catch_errors_and_requests(tmp_path):
    """Negative control: a page that fetches from the network and throws is caught by both checks."""
    bad = tmp_path / "bad.html"
    bad.write_text('<html><body><img src="http://127.0.0.1:9/x.png"><script>noSuchFunction();</script></body></html>')
    with Browser(CHROMIUM) as b:
        log = b.open(bad.as_uri())
    assert log.remote_requests() == ["http://127.0.0.1:9/x.png"]
    assert any("noSuchFunction" in e for e in log.errors())


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium (setup.sh installs Debian's chromium)")
def test_csp_runs_the_pages_own_scripts_and_no_injected_one(site, tmp_path):
    """Escaping is the first guard; the policy is the second: an inline script that reached the
    page (say a label escaping missed) does not run, while the page's own sort script does."""
    page = (site / "leaderboard.html").read_text()
    policy = page.split('http-equiv="Content-Security-Policy" content="')[1].split('"')[0]
    script_src = next(d for d in policy.split(";") if d.strip().startswith("script-src"))
    assert "unsafe-inline" not in script_src and "'sha256-" in script_src
    hostile = tmp_path / "leaderboard.html"
    hostile.write_text(page.replace("</main>", '<script>document.title = "pwned";</script></main>'))
    with Browser(CHROMIUM) as b:
        log = b.open(hostile.as_uri())
        title = b.evaluate("document.title")
        sorted_ok = b.evaluate("document.documentElement.getAttribute('data-js-errors')")
    assert title != "pwned"
    assert any("Content Security Policy" in e for e in log.errors()), log.errors()
    assert sorted_ok is None  # the page's own scripts ran without an error
