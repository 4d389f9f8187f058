"""The CLI behaves as git and pip do: --version, "did you mean" for a mistyped command, choice
or option, and an option typo reported by the subcommand's own parser (issue 25)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from plvo_bench import __version__, cli

ROOT = Path(__file__).resolve().parents[1]


def _fails(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2
    return capsys.readouterr().err


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"plvo-bench {__version__}"


def test_a_mistyped_command_gets_a_suggestion(capsys):
    assert "did you mean 'render'?" in _fails(["rendr", "x"], capsys)


def test_a_mistyped_choice_gets_a_suggestion(capsys):
    assert "did you mean 'points'?" in _fails(["run", "orb", "x", "--mode", "pionts"], capsys)


@pytest.mark.parametrize(
    ("argv", "parser", "hint"),
    [
        (["run", "orb", "x", "--moed", "points"], "plvo-bench run", "--mode"),
        (["suite", "list", "suites/tiny.toml", "--cahce", "c"], "plvo-bench suite list", "--cache"),
    ],
)
def test_an_option_typo_is_reported_by_its_subcommand(capsys, argv, parser, hint):
    err = _fails(argv, capsys)
    assert f"usage: {parser} " in err and f"{parser}: error: unrecognized arguments" in err
    assert f"did you mean '{hint}'?" in err


@pytest.mark.parametrize(
    ("bench", "own", "foreign"),
    [("render", "--quality", "--ref-spp"), ("noise", "--ref-spp", "--methods"), ("vo", "--methods", "--stride")],
)
def test_each_benchmark_has_its_own_help(capsys, bench, own, foreign):
    with pytest.raises(SystemExit):
        cli.main(["bench", bench, "--help"])
    text = capsys.readouterr().out
    assert f"usage: plvo-bench bench {bench}" in text and own in text and foreign not in text


def test_project_defaults_do_not_depend_on_the_cwd(tmp_path, monkeypatch):
    """Issue 25: nightly outside the checkout failed on suites/gate.toml; history, baselines and
    benchmark results appeared wherever one stood."""
    from plvo_bench.eval.record import DEFAULT_BASELINES
    from plvo_bench.paths import CHECKOUT, project_root
    from plvo_bench.provenance import RESULTS
    from plvo_bench.suites.nightly import DEFAULT_GATE, DEFAULT_HISTORY

    monkeypatch.chdir(tmp_path)
    assert DEFAULT_GATE.is_file() and DEFAULT_GATE.is_absolute()
    for p in (DEFAULT_HISTORY, DEFAULT_BASELINES, RESULTS):
        assert p.is_absolute() and p.is_relative_to(CHECKOUT)
    monkeypatch.setenv("PLVO_HOME", str(tmp_path / "home"))
    assert project_root() == tmp_path / "home"


def _actions(parser: argparse.ArgumentParser, path: str):
    """(command path, parser, action) of every option and positional of every (sub)command."""
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, child in a.choices.items():
                yield from _actions(child, f"{path} {name}")
        elif not isinstance(a, (argparse._HelpAction, argparse._VersionAction)):
            yield path, parser, a


def test_every_option_has_help_and_shows_its_default():
    """Issue 25: `run`'s method, sequence, --mode, --mask, --out, --align, `render --quality`,
    `report --out`, `nightly --engine`, `export-sold2 --no-progress`... had no help, and
    defaults were not shown."""
    missing, hidden = [], []
    seen = 0
    for path, parser, a in _actions(cli.build_parser(), "plvo-bench"):
        seen += 1
        name = "/".join(a.option_strings) or a.dest
        if not (a.help or "").strip() or a.help == argparse.SUPPRESS:
            missing.append(f"{path} {name}")
            continue
        shown = parser._get_formatter()._expand_help(a)  # what --help prints for it
        if a.default not in (None, False, [], argparse.SUPPRESS) and "default" not in shown.lower():
            hidden.append(f"{path} {name} (default {a.default!r})")
    assert seen > 250  # every subcommand was walked (258 options and positionals today)
    assert missing == [] and hidden == []


def test_shown_defaults_are_the_project_roots(tmp_path, monkeypatch, capsys):
    """--mode's default is printed, and an out/ default is the project root's, not the cwd's."""
    from plvo_bench.paths import project_root

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "400")  # argparse breaks long paths at '-'
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: both)" in text and f"default: {project_root() / 'out' / 'runs'}" in text


def test_root_option_and_plvo_home_set_every_default(tmp_path):
    """`--root DIR` (as PLVO_HOME=DIR) moves out/, cache/, results/ there, from any cwd."""
    root = tmp_path / "proj"
    env = {k: v for k, v in os.environ.items() if k != "PLVO_HOME"} | {"PYTHONPATH": str(ROOT), "COLUMNS": "400"}
    for argv, want in (
        (["run", "--help"], [root / "out" / "runs"]),
        (["nightly", "--help"], [root / "out" / "nightly", root / "results" / "history.sqlite", root / "cache"]),
    ):
        r = subprocess.run(
            [sys.executable, "-m", "plvo_bench.cli", "--root", str(root), *argv],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        for path in want:
            assert f"default: {path}" in r.stdout, (argv, path)


def test_without_a_checkout_the_command_says_what_it_needs(tmp_path, monkeypatch, capsys):
    from plvo_bench import paths

    monkeypatch.setattr(paths, "CHECKOUT", tmp_path / "site-packages")  # an install: no suites/ beside it
    monkeypatch.delenv("PLVO_HOME", raising=False)
    assert cli.main(["methods"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--root DIR" in err and "PLVO_HOME=DIR" in err
    monkeypatch.setenv("PLVO_HOME", str(tmp_path))
    assert cli.main(["methods"]) == 0


def test_a_project_file_is_found_from_any_cwd(tmp_path, monkeypatch):
    """The nightly quick start's `suites/nightly.toml` from outside the checkout."""
    from plvo_bench.paths import project_file, project_root

    monkeypatch.chdir(tmp_path)
    assert project_file("suites/nightly.toml") == project_root() / "suites" / "nightly.toml"
    (tmp_path / "suites").mkdir()
    (tmp_path / "suites" / "nightly.toml").write_text("")
    assert project_file("suites/nightly.toml") == Path("suites/nightly.toml")  # one in the cwd wins
    assert project_file("suites/none.toml") == Path("suites/none.toml")  # the error names what was typed


TINY = "suites/tiny.toml"


@pytest.mark.parametrize(
    "argv, dest, shipped",
    [
        (["release", "write", "--suite", "suites/tiny.toml", "--out", "r", "--version", "1"], "suite", TINY),
        (["leaderboard", "--suite", "suites/tiny.toml"], "suite", "suites/tiny.toml"),
        (["bench", "render"], "scenario", "scenarios/default.toml"),
        (["bench", "noise"], "sweep", "scenarios/fog_sweep.toml"),
        (["bench", "engine"], "suite", "suites/tiny.toml"),
        (["gate", "power", "a.json", "b.json"], "gate", "suites/gate.toml"),
        (["nightly", "suites/tiny.toml", "--gate", "suites/gate_tiny.toml"], "gate", "suites/gate_tiny.toml"),
    ],
)
def test_every_input_path_and_default_resolves_from_the_project_root(tmp_path, monkeypatch, argv, dest, shipped):
    """`release write --suite suites/tiny.toml` from another folder failed ('expected an existing
    suite .toml file'): every project input given relative, or defaulted, is found from any cwd."""
    from plvo_bench.paths import project_root

    monkeypatch.chdir(tmp_path)
    args = cli.build_parser().parse_args(argv)
    assert Path(getattr(args, dest)) == project_root() / shipped


def test_run_out_refuses_a_folder_that_is_not_this_run(tiny_clear, tmp_path, capsys):
    """Issue 25: `run --out ~/Documents` wrote a run among someone's files."""
    foreign = tmp_path / "docs"
    foreign.mkdir()
    (foreign / "letter.txt").write_text("dear")
    base = ["run", "orb", str(tiny_clear), "--mode", "points", "--no-verify", "--out"]
    assert cli.main(base + [str(foreign), "--force"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "holds other files, not a run" in err
    assert sorted(p.name for p in foreign.iterdir()) == ["letter.txt"]
    other = tmp_path / "sift_run"
    other.mkdir()
    (other / "run.json").write_text(json.dumps({"method": "sift", "fingerprint": {}}))
    assert cli.main(base + [str(other), "--force"]) == 2
    assert "holds a run of method 'sift'" in capsys.readouterr().err


def test_cli_export_format_sold2_is_export_sold2(tiny_clear, tmp_path, capsys, monkeypatch):
    """`export --format sold2` runs the SOLD2 export with the same arguments as `export-sold2`;
    the other formats refuse its options."""
    from plvo_bench.errors import PlvoError
    from plvo_bench.harness import export as harness_export

    calls = []

    def fake(roots, out, config, *, overwrite, progress):
        calls.append((roots, out.name, config, overwrite, progress))
        raise PlvoError("stop here")

    monkeypatch.setattr(harness_export, "export_sold2", fake)
    opts = [
        "--out",
        str(tmp_path / "x"),
        "--conditions",
        "clear",
        "--size",
        "72",
        "96",
        "--nms",
        "cell",
        "--no-progress",
    ]
    assert cli.main(["export-sold2", str(tiny_clear), *opts]) == 2
    assert cli.main(["export", str(tiny_clear), "--format", "sold2", *opts]) == 2
    assert len(calls) == 2 and calls[0] == calls[1]
    assert calls[0][2].size == (72, 96) and calls[0][2].nms == "cell" and calls[0][4] is False
    capsys.readouterr()
    kitti = ["export", str(tiny_clear), "--format", "kitti", "--out", str(tmp_path / "k")]
    assert cli.main([*kitti, "--size", "8", "8"]) == 2
    assert "--size is an option of --format sold2" in capsys.readouterr().err
    assert cli.main([*kitti[:1], str(tiny_clear), *kitti[1:]]) == 2
    assert "expected one SEQUENCE|RUN folder, got 2" in capsys.readouterr().err
