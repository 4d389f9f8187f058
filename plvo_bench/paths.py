"""Output paths from untrusted names: validation, containment under ``--out``, writability;
paths recorded relative to the folder that records them.

Scenario and condition names become folder names (``<out>/<scenario>/<condition>``). A
scenario file may come from someone else (a leaderboard submission, a shared suite), so a
name must be one plain path component and every derived path must resolve to a place
under the output root: a name like ``../x`` or a symlink inside ``--out`` must never make
a job write elsewhere.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

from .errors import PlvoError

NAME_RE = re.compile(r"[A-Za-z0-9._-]+")
NAME_RULE = "a name of letters, digits, '.', '_' or '-' (not '.' or '..')"
MAX_NAME_LEN = 128  # well below every file system's 255-byte component limit
CHECKOUT = Path(__file__).resolve().parents[1]  # the folder holding plvo_bench/ (a git checkout or site-packages)


ROOT_ENV = "PLVO_HOME"  # what ``plvo-bench --root DIR`` sets for the command


def has_checkout() -> bool:
    """Whether this package runs from the project's checkout (editable install or source tree)."""
    return (CHECKOUT / "suites").is_dir()


def project_root() -> Path:
    """Where the project's own defaults live (suites/, results/, out/): ``PLVO_HOME`` (or
    ``--root``) when set, else the checkout this package runs from, else the cwd (an installed
    package without one; the CLI refuses that case, :func:`require_project_root`). A command
    run from another folder still finds the shipped gate and writes its history, baselines,
    benchmark results and default outputs into the project, not wherever one stands."""
    home = os.environ.get(ROOT_ENV)
    if home:
        return Path(home)
    return CHECKOUT if has_checkout() else Path.cwd()


def require_project_root() -> Path:
    """:func:`project_root`, or one line saying what is needed when there is none (an
    install without its checkout, no ``PLVO_HOME``, no ``--root``)."""
    if os.environ.get(ROOT_ENV) or has_checkout():
        return project_root()
    raise OutputError(
        f"no project root: this plvo-bench is installed without its checkout ({CHECKOUT} has no suites/); "
        f"pass --root DIR or set {ROOT_ENV}=DIR (the folder whose suites/, scenarios/, out/ and results/ to use)"
    )


def project_out(*parts: str) -> Path:
    """A default output folder: ``out/...`` under the project root, never the cwd."""
    return project_root().joinpath("out", *parts)


def project_file(path: str | Path) -> Path:
    """An input path as given, or, when it is relative and absent here, the project's file of
    that name (``suites/nightly.toml`` from any folder); an absent one stays as given, so the
    error names what the user typed."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    q = project_root() / p
    return q if q.exists() else p


class OutputError(PlvoError):
    """An output path that cannot or must not be written."""


def is_safe_name(name: object) -> bool:
    """One plain path component: ``[A-Za-z0-9._-]+``, not ``.``/``..``, at most 128 chars."""
    return (
        isinstance(name, str)
        and 0 < len(name) <= MAX_NAME_LEN
        and NAME_RE.fullmatch(name) is not None
        and name not in (".", "..")
    )


def ensure_under(root: str | Path, path: str | Path, what: str = "output path") -> Path:
    """``path`` resolved (symlinks followed); raises unless it lies under ``root`` resolved."""
    base = Path(root).resolve()
    target = Path(path).resolve()
    if target != base and base not in target.parents:
        raise OutputError(
            f"{path}: {what} resolves to {target}, outside the output folder {base}; refusing to write there"
        )
    return target


def relative_path(path: str | Path, start: str | Path) -> str:
    """``path`` relative to the folder ``start`` (POSIX, with ``..`` where needed), both with
    symlinks followed: what a file in ``start`` records instead of an absolute path, so the
    record stays true when the tree holding both is moved or copied elsewhere."""
    return Path(os.path.relpath(Path(path).resolve(), Path(start).resolve())).as_posix()


def recorded_path(recorded: str | Path, start: str | Path) -> Path:
    """The path a file in ``start`` recorded with :func:`relative_path`; an absolute one
    (written by an older plvo-bench) is taken as it is."""
    return Path(start) / recorded


def project_path(path: str | Path) -> str:
    """An input file (scenario, suite, gate file) as a result file records it: relative to
    the checkout holding this package (``suites/tiny.toml``) when it lies there, else by its
    name alone: where a file outside the project lay is no part of what a result says."""
    p = Path(path).resolve()
    return p.relative_to(CHECKOUT).as_posix() if p.is_relative_to(CHECKOUT) else p.name


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_writable_dir(path: str | Path, what: str = "--out") -> None:
    """Raise :class:`OutputError` unless the folder ``path`` exists writable or can be made.

    Probes by creating (and removing) a temporary file in the folder, or in its nearest
    existing ancestor when the folder does not exist yet, without creating the folder
    itself: a job that fails validation afterwards leaves nothing behind."""
    p = Path(path)
    base = _nearest_existing(p)
    if not base.is_dir():
        kind = "a file" if base.is_file() else "not a folder"
        raise OutputError(f"{p}: {what} cannot be a folder: {base} is {kind}")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".plvo-write-probe.", suffix=".tmp", dir=base)
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise OutputError(f"{p}: {what} is not writable: cannot create a file in {base} ({e.strerror or e})") from None


def check_writable_file(path: str | Path, what: str = "--out") -> None:
    """The file ``path`` can be written: not a folder, and its folder is writable."""
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{p}: {what} is a folder, expected a file path")
    if p.exists() and not p.is_file():
        raise OutputError(f"{p}: {what} is not a regular file")
    check_writable_dir(p.parent, what)


def check_sequence_dirs(out: str | Path, scenario: str, conditions: list[str]) -> None:
    """Every ``<out>/<scenario>/<condition>`` folder a render writes resolves under ``out``
    (names are validated by the scenario loader; this also catches symlinks)."""
    for cond in conditions:
        ensure_under(out, Path(out) / scenario / cond, f"folder of scenario '{scenario}' condition '{cond}'")


MAX_CONTAINMENT_SCAN = 1_000_000  # entries (a few seconds of os.walk); a nightly records folder grows ~600 a night


def check_contained(root: str | Path, what: str = "--out") -> None:
    """No symlink below an existing output folder leads out of it: a command writing under
    ``root`` would follow it and write elsewhere (``render`` checks its own folders the same
    way, :func:`check_sequence_dirs`). Raises :class:`OutputError` naming the link."""
    base = Path(root)
    if base.is_symlink() or not base.is_dir():
        return  # --out itself may be a link the user chose, or not exist yet
    resolved = base.resolve()
    seen = 0
    for folder, dirs, files in os.walk(base):
        for name in dirs + files:
            seen += 1
            p = Path(folder) / name
            if p.is_symlink():
                target = p.resolve()
                if target != resolved and resolved not in target.parents:
                    raise OutputError(
                        f"{p}: a link inside {what} {base} leads to {target}, outside it; refusing to write"
                    )
        if seen > MAX_CONTAINMENT_SCAN:
            raise OutputError(
                f"{base}: {what} holds more than {MAX_CONTAINMENT_SCAN} entries, too many to check for links "
                "leading out of it; use a fresh folder (or move old results away)"
            )
