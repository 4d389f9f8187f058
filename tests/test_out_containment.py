"""A link already inside --out never makes a command write outside it (issue 24: nightly and
export-sold2 followed one and wrote 123 and 30 files elsewhere)."""

from __future__ import annotations

from pathlib import Path

import pytest

from plvo_bench import cli
from plvo_bench.paths import OutputError, check_contained

ROOT = Path(__file__).resolve().parents[1]


def _trap(tmp_path: Path) -> tuple[Path, Path]:
    out, outside = tmp_path / "out", tmp_path / "outside"
    out.mkdir()
    outside.mkdir()
    (out / "nested").mkdir()
    (out / "nested" / "escape").symlink_to(outside, target_is_directory=True)
    return out, outside


def test_check_contained_names_the_link(tmp_path):
    out, outside = _trap(tmp_path)
    with pytest.raises(OutputError, match="nested/escape.*outside it"):
        check_contained(out)
    (out / "nested" / "escape").unlink()
    (out / "nested" / "inside").symlink_to(out / "nested")  # a link that stays inside is fine
    check_contained(out)


@pytest.mark.parametrize(
    "argv",
    [
        ["nightly", str(ROOT / "suites" / "tiny.toml"), "--cache", "{tmp}/cache", "--out", "{out}"],
        ["export-sold2", "{tmp}/nothing", "--out", "{out}"],
        ["leaderboard", "{tmp}/nothing", "--out", "{out}"],
        ["report", "{tmp}/nothing", "--out", "{out}"],
        ["dashboard", "--history", "{tmp}/h.sqlite", "--out", "{out}"],
        ["render", str(ROOT / "scenarios" / "tiny.toml"), "--out", "{out}"],
    ],
)
def test_commands_refuse_an_out_folder_with_a_link_out_of_it(tmp_path, capsys, argv):
    out, outside = _trap(tmp_path)
    rc = cli.main([a.format(tmp=tmp_path, out=out) for a in argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and "outside it" in err, err
    assert not any(outside.iterdir())


def test_a_failed_write_names_the_file_meant(tmp_path):
    """Issue 24: disk-full lines did not name the file (numpy and json writes raise an OSError
    without a file name, or with the temporary's)."""
    import errno

    from plvo_bench.atomic import atomic_path

    target = tmp_path / "report.json"
    with pytest.raises(OSError) as e, atomic_path(target) as tmp:
        raise OSError(errno.ENOSPC, "No space left on device")
    assert e.value.filename == str(target) and e.value.errno == errno.ENOSPC
    assert not list(tmp_path.iterdir())  # the temporary is gone
    assert "report.json: No space left on device" in cli._os_error_line(e.value)
    with pytest.raises(OSError) as e, atomic_path(target) as tmp:
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp))
    assert e.value.filename == str(target)
