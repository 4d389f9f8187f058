"""Lint, format and type checks as tests, so README's one test command runs them in CI.

ruff (rules and format in pyproject.toml) over the package and the tests; mypy over the
modules the other layers build on (``[tool.mypy] files``). Both are pinned in the ``dev``
extra so that a new release cannot turn CI red without a change here."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    try:
        return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError as e:  # pragma: no cover - the interpreter itself vanished
        pytest.fail(f"cannot run {args[0]}: {e}")


def _require(module: str) -> None:
    r = _run(module, "--version", timeout=60)
    if r.returncode != 0:
        pytest.fail(f"{module} is not installed: pip install -e '.[dev]' (it is in the dev extra)\n{r.stderr}")


def test_ruff_lint_is_clean():
    _require("ruff")
    r = _run("ruff", "check", "--no-cache", "plvo_bench", "tests", "tools", "benchmarks")
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


def test_ruff_format_is_applied():
    _require("ruff")
    r = _run("ruff", "format", "--no-cache", "--check", "plvo_bench", "tests", "tools", "benchmarks")
    assert r.returncode == 0, (
        "run 'ruff format plvo_bench tests tools benchmarks':\n" + r.stdout[-4000:] + r.stderr[-2000:]
    )


def test_mypy_is_clean_on_the_core_modules():
    _require("mypy")
    r = _run("mypy", "--no-incremental")
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
