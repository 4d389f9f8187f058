"""The public API (plvo_bench.api): each command as a function with a result object, the
same files and numbers as the CLI writes."""

from __future__ import annotations

import json

from plvo_bench import api, cli


def test_run_returns_the_metrics_the_run_folder_holds(tiny_clear, tmp_path):
    r = api.run("orb", tiny_clear, mode="points", out=tmp_path / "run")
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert r.run_dir == tmp_path / "run" and r.metrics == on_disk
    assert r.ate_rmse_m == on_disk["trajectory"]["ate"]["rmse"] >= 0
    assert 0 <= r.tracked_pct <= 100
    again = api.evaluate(tmp_path / "run")
    assert again.ate_rmse_m == r.ate_rmse_m  # a re-evaluation of the same records


def test_api_and_cli_write_the_same_run(tiny_clear, tmp_path):
    a = api.run("orb", tiny_clear, mode="points", out=tmp_path / "api")
    assert cli.main(["run", "orb", str(tiny_clear), "--mode", "points", "--out", str(tmp_path / "cli")]) == 0
    b = api.RunResult.of(tmp_path / "cli")
    drop = ("vo_wall_s", "timing")  # measured times
    assert {k: v for k, v in a.metrics.items() if k not in drop} == {
        k: v for k, v in b.metrics.items() if k not in drop
    }


def test_methods_config_layers_a_set_line():
    cfg = api.methods_config(sets=['methods.orb.description="mine"'])
    assert api.methods(cfg)["orb"] == "mine"
    assert api.methods()["orb"] != "mine"  # a config does not leak into the next call


def test_every_public_name_exists():
    missing = [n for n in api.__all__ if not hasattr(api, n)]
    assert not missing
