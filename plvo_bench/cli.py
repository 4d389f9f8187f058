"""Thin command-line layer: every command is a library function under plvo_bench.harness.

Each harness module exposes ``register(subparsers)``; this file only collects them and
turns :class:`PlvoError` and OSError (output paths: full disk, read-only, not a folder)
into one clear line on stderr (exit code 2) instead of a traceback. Long jobs first check
that their output folder is writable and that no scenario-derived folder escapes --out.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import logging
import os
import re
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import NoReturn

from . import __version__
from .errors import PlvoError
from .paths import (
    ROOT_ENV,
    check_contained,
    check_sequence_dirs,
    check_writable_dir,
    check_writable_file,
    require_project_root,
)
from .scenario import load_scenario
from .viz.preview import check_image_path, default_out

# Modules whose defaults come from the project root (out/, cache/, results/, suites/) are
# imported by build_parser() only, after --root took effect (see main()).

# Order is the order shown by --help.
COMMAND_MODULES = (
    "plvo_bench.harness.render_job",  # render
    "plvo_bench.harness.preview",  # preview
    "plvo_bench.harness.main_job",  # all
    "plvo_bench.harness.bench",  # bench render|vo|matcher
    "plvo_bench.harness.run",  # run, eval, methods
    "plvo_bench.harness.report",  # report
    "plvo_bench.harness.leaderboard",  # leaderboard (matcher-only precision / recall)
    "plvo_bench.harness.dashboard",  # dashboard (static HTML: report, leaderboard, history)
    "plvo_bench.harness.orbslam",  # orb-vocab
    "plvo_bench.harness.train",  # train-matcher
    "plvo_bench.harness.train_detector",  # train-detector (learned line detector)
    "plvo_bench.harness.export",  # export-sold2 (= export --format sold2)
    "plvo_bench.harness.suite",  # suite render|run|list|bench-engine
    "plvo_bench.harness.nightly",  # nightly, baseline accept
    "plvo_bench.harness.ecosystem",  # export, view, score (formats VO tools read, rerun recording, external rows)
    "plvo_bench.harness.gate",  # gate null|power (noise floor, power analysis)
    "plvo_bench.harness.results_readme",  # results-readme (results/README.md from results/*.json)
    "plvo_bench.harness.release",  # release write|verify (frozen, checksummed dataset releases)
)


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help shows its default (as git and pip do), unless the text already
    says it or there is none (None, False, an empty list)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if "default" in text.lower() or d is None or d is False or d == [] or d is argparse.SUPPRESS:
            return text
        if not action.option_strings and action.nargs not in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return text
        return f"{text} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """argparse, with "did you mean" for a mistyped command, choice or option (as git and pip
    do) and defaults shown in every help; every subcommand's parser is one of these, so it
    reports its own errors."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        super().error(message + _suggestion(self, message))


def _suggestion(parser: argparse.ArgumentParser, message: str) -> str:
    m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
    if m:
        choices = re.findall(r"'([^']*)'", m.group(2))
        close = difflib.get_close_matches(m.group(1), choices, n=1)
        return f"; did you mean '{close[0]}'?" if close else ""
    m = re.search(r"unrecognized arguments: (.*)", message)
    if m:
        options = [o for a in parser._actions for o in a.option_strings]
        for word in m.group(1).split():
            close = difflib.get_close_matches(word.split("=")[0], options, n=1) if word.startswith("-") else []
            if close:
                return f"; did you mean '{close[0]}'?"
    return ""


def _leaf_parsers(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield parser
    for action in subs:
        for child in dict.fromkeys(action.choices.values()):  # aliases map to the same parser
            yield from _leaf_parsers(child)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="plvo-bench",
        description="Stereo point+line VO benchmark on Mitsuba-rendered drives under clear/fog/night/glare.",
    )
    parser.add_argument("--version", action="version", version=f"plvo-bench {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument(
        "--root",
        metavar="DIR",
        help=f"project root: where suites/ and scenarios/ are found and out/ and results/ go (as {ROOT_ENV}=DIR; "
        "default: the checkout this plvo-bench runs from; an install without one needs it)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:  # the optional module itself is absent; a broken import still raises
                continue
            raise
        module.register(sub)
    for leaf in _leaf_parsers(parser):  # an unknown option is reported by the parser it was meant for
        leaf.set_defaults(_parser=leaf)
    return parser


# Commands whose --out is a folder they write below (preview's and orb-vocab's are files).
_FOLDER_OUT = (
    "render",
    "all",
    "report",
    "leaderboard",
    "export-sold2",
    "run",
    "nightly",
    "baseline",
    "suite",
    "dashboard",
    "export",
    "score",
    "train-matcher",
    "train-detector",
)


def _preflight(args: argparse.Namespace) -> None:
    """Long jobs: a bad output path fails now, in one line, not after minutes of work."""
    cmd = args.command
    out = getattr(args, "out", None)
    if cmd in _FOLDER_OUT and out:
        check_contained(out)
    if cmd in ("render", "all"):
        check_writable_dir(args.out)
        _check_scenario_outputs(args)
    elif cmd in ("report", "leaderboard", "export-sold2", "export", "score") or (cmd == "train-matcher" and args.out):
        check_writable_dir(args.out)
    elif cmd == "run":
        check_writable_dir(args.out if args.out is not None else args.out_root)
    elif cmd == "preview":
        out = Path(args.out) if args.out else default_out(args.sequence)
        check_image_path(out)
        check_writable_file(out)


def _check_scenario_outputs(args: argparse.Namespace) -> None:
    """The sequence folders a render writes stay under --out (symlinks included)."""
    sc = load_scenario(args.scenario)
    names = [n for n in (args.conditions or sc.conditions) if n in sc.conditions]  # unknown: the job says so
    check_sequence_dirs(args.out, sc.name, names)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is, so it unwinds as Ctrl-C does: ``finally`` blocks
    run and atomic writes remove their temporaries (the default action kills the process
    on the spot, leaving them)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


_received: list[int] = []  # signals that arrived, for errors a library made out of them


def _on_signal(signum: int, frame: object) -> None:
    _received.append(signum)
    raise Terminated(signum) if signum == signal.SIGTERM else KeyboardInterrupt


def _install_signal_handlers() -> dict:
    """SIGINT and SIGTERM both unwind (see :class:`Terminated`); returns the handlers replaced.
    A signal the caller ignores (nohup, a background job) stays ignored."""
    if threading.current_thread() is not threading.main_thread():
        return {}  # only the main thread may set handlers; a caller's thread keeps Python's default
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        old = signal.getsignal(sig)
        if old is not signal.SIG_IGN:
            previous[sig] = old
            signal.signal(sig, _on_signal)
    return previous


def _interrupted(command: str, signum: int) -> int:
    what = "terminated" if signum == signal.SIGTERM else "interrupted"
    print(f"plvo-bench {command}: {what}; finished work is kept, rerun to resume", file=sys.stderr)
    return 128 + signum


def _os_error_line(e: OSError) -> str:
    """'PATH: reason' for an OSError, whichever of its fields are set."""
    where = " -> ".join(str(f) for f in (e.filename, e.filename2) if f is not None)
    reason = e.strerror or str(e) or type(e).__name__
    return f"{where}: {reason}" if where else reason


def _take_root(argv: list[str] | None) -> str | None:
    """``--root DIR`` before any module reads the project root: it sets ``PLVO_HOME`` for the
    command (the defaults of the modules build_parser() imports are resolved from it)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--root")
    known, _ = pre.parse_known_args(sys.argv[1:] if argv is None else argv)
    if known.root:
        os.environ[ROOT_ENV] = str(Path(known.root).absolute())
    return known.root


def main(argv: list[str] | None = None) -> int:
    _take_root(argv)
    parser = build_parser()
    args, extras = parser.parse_known_args(argv)
    if extras:
        getattr(args, "_parser", parser).error(f"unrecognized arguments: {' '.join(extras)}")
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    previous = _install_signal_handlers()
    try:
        require_project_root()  # an install without its checkout: --root / PLVO_HOME, said in one line
        _preflight(args)
        result = args.func(args)
    except KeyboardInterrupt as e:
        return _interrupted(args.command, e.signum if isinstance(e, Terminated) else signal.SIGINT)
    except RuntimeError:
        if _received:  # Dr.Jit turns an interrupt inside a kernel launch into a RuntimeError
            return _interrupted(args.command, _received[-1])
        raise
    except PlvoError as e:
        print(f"plvo-bench {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a full disk, a read-only or vanished output folder, /proc, /dev/null, ...
        print(f"plvo-bench {args.command}: error: {_os_error_line(e)}", file=sys.stderr)
        return 2
    finally:
        for sig, handler in previous.items():  # main() called from Python leaves no handler behind
            signal.signal(sig, handler)
        _received.clear()
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
