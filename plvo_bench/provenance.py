"""Where a measurement was made: package versions, the machine, and for a result file the
commit, command and date that produced it (a leaf module).

Every benchmark and every dataset manifest records these; keeping them here, below all
layers, lets the benchmarks, the jobs, the learned layer and the dataset writer share them
without importing each other. :func:`write_result` is how a ``results/*.json`` is written:
it stamps :func:`provenance` into the file, so no commit has to be copied into prose by hand.
"""

from __future__ import annotations

import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Iterable, Sequence
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

from .atomic import write_json
from .paths import project_root


def __getattr__(name: str) -> Path:
    """``RESULTS``: where the benchmarks write their JSON by default, the project's results/
    (not the cwd's). Resolved when a module imports it, not when this one is imported: the
    CLI imports this module before ``--root`` has set the project root."""
    if name == "RESULTS":
        return project_root() / "results"
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


SOURCE_DIR = Path(__file__).resolve().parent  # plvo_bench's own source folder: git runs here, never in the cwd
PROVENANCE_SCHEMA = 1
# What a result file written before provenance was recorded says instead (issue 21): its
# commit is not known, and none may be filled in by hand.
UNKNOWN_PROVENANCE = "unknown: produced before provenance was recorded"
CONSOLE_SCRIPT = "plvo-bench"
_GIT_TIMEOUT_S = 10.0
# A caller's git environment (a hook, a test of another repository) would point `git -C` elsewhere.
_GIT_ENV_OVERRIDES = ("GIT_DIR", "GIT_WORK_TREE", "GIT_INDEX_FILE", "GIT_OBJECT_DIRECTORY", "GIT_COMMON_DIR")
PACKAGES = (
    "plvo-bench",
    "numpy",
    "scipy",
    "mitsuba",
    "drjit",
    "trimesh",
    "opencv-contrib-python-headless",
    "evo",
    "torch",
)


def package_versions(names: Iterable[str] = PACKAGES, *, installed_only: bool = False) -> dict[str, str | None]:
    """Installed version per distribution name, in the order given; a missing one maps to
    None, or is left out with ``installed_only`` (run metrics and the leaderboard list
    only what is there; manifests and cache keys record the absence too)."""
    out: dict[str, str | None] = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            if not installed_only:
                out[n] = None
    return out


def cpu_isa(cpuinfo: str | None = None) -> str:
    """The widest x86 vector ISA of this host ("AVX-512", "AVX2", "SSE4" or "other"): what
    OIDN and Embree dispatch on."""
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo") as f:
                cpuinfo = f.read()
        except OSError:
            return "other"
    flags = set()
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            break
    for isa, need in (("AVX-512", {"avx512f", "avx512vl", "avx512bw", "avx512dq"}), ("AVX2", {"avx2", "fma"})):
        if need <= flags:
            return isa
    return "SSE4" if "sse4_2" in flags else "other"


def machine_info() -> dict:
    return {
        "cpu_count": os.cpu_count(),
        "isa": cpu_isa(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "packages": package_versions(),
    }


# ----------------------------------------------------------------------------- result files


def _git(directory: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in _GIT_ENV_OVERRIDES}
    # --no-optional-locks: `status` must not take index.lock; two benchmarks may finish at once.
    return subprocess.run(
        ["git", "--no-optional-locks", "-C", str(directory), *args],
        capture_output=True,
        text=True,
        timeout=_GIT_TIMEOUT_S,
        env=env,
    )


def git_state(directory: Path | None = None) -> dict:
    """``{"commit", "dirty"}`` of the git checkout holding ``directory`` (default: this
    package's source folder, whatever the cwd). ``dirty``: a tracked file anywhere in the
    checkout differs from HEAD (staged or not; untracked files do not count, since scenarios,
    suites and configs outside the package shape results too). Outside a checkout, or when
    the folder is not tracked by the checkout around it (a non-editable install inside a
    project's ``.venv``), both are None and ``commit_reason`` says why."""
    d = Path(directory) if directory is not None else SOURCE_DIR
    try:
        head = _git(d, "rev-parse", "--verify", "HEAD")
        if head.returncode != 0:
            return _no_commit(f"{d} is not in a git checkout with a commit ({_first_line(head.stderr)})")
        tracked = _git(d, "ls-files", "--error-unmatch", "--", ".")
        if tracked.returncode != 0:
            return _no_commit(f"{d} is not tracked by the git checkout around it")
        status = _git(d, "status", "--porcelain", "--untracked-files=no")
    except FileNotFoundError:
        return _no_commit("git is not installed")
    except (OSError, subprocess.SubprocessError) as e:
        return _no_commit(f"git failed: {type(e).__name__}: {e}")
    if status.returncode != 0:
        return _no_commit(f"git status failed in {d} ({_first_line(status.stderr)})")
    return {"commit": head.stdout.strip(), "dirty": bool(status.stdout.strip())}


def _no_commit(reason: str) -> dict:
    return {"commit": None, "dirty": None, "commit_reason": reason}


def _first_line(text: str) -> str:
    return (text.strip().splitlines() or ["no message"])[0]


def command_line(argv: Sequence[str] | None = None) -> str:
    """``argv`` (default ``sys.argv``) as one shell-safe string; a first word that is the
    console script or this package's ``cli.py`` (``python -m plvo_bench.cli`` puts its path
    there) is written ``plvo-bench``, so the same command reads the same on every machine."""
    args = list(sys.argv if argv is None else argv)
    if args and _is_cli(args[0]):
        args[0] = CONSOLE_SCRIPT
    return shlex.join(args)


def _is_cli(arg0: str) -> bool:
    if Path(arg0).name == CONSOLE_SCRIPT:
        return True
    p = Path(arg0)
    return p.name in ("cli.py", "__main__.py") and p.exists() and p.resolve().parent == SOURCE_DIR


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the platform has none): with the
    core count it tells whether a timing was taken on a busy machine."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def provenance(command: list[str] | None = None) -> dict:
    """What produced a result: commit and dirty flag of this package's checkout, the exact
    command (``command`` as argv, default this process's), the machine (cores, usable cores,
    load average, platform, package versions) and the UTC date."""
    machine = machine_info()
    affinity = getattr(os, "sched_getaffinity", None)
    machine["usable_cpus"] = len(affinity(0)) if affinity else machine["cpu_count"]
    machine["load_avg"] = load_average()
    return {
        "schema": PROVENANCE_SCHEMA,
        **git_state(),
        "command": command_line(command),
        "machine": machine,
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def write_result(
    path: str | Path, data: dict, command: list[str] | None = None, *, sort_keys: bool = False, finite: bool = False
) -> None:
    """Stamp ``data["provenance"]`` (replacing any) and write ``data`` atomically as indented
    JSON (:func:`plvo_bench.atomic.write_json`; ``sort_keys`` / ``finite`` as there)."""
    data["provenance"] = provenance(command)
    write_json(path, data, sort_keys=sort_keys, finite=finite)
