"""The CLI behaves as git and pip do: --version, "did you mean" for a mistyped command, choice
or option, and an option typo reported by the subcommand's own parser (issue 25)."""

from __future__ import annotations

import pytest

from plvo_bench import __version__, cli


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
