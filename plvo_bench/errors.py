"""Errors users see. Each names the file, the key and what was expected."""

from __future__ import annotations

import os


class PlvoError(Exception):
    """Base class: the CLI prints these as one clear line instead of a traceback."""


MAX_SHOWN = 200  # a hostile 1 MB value still gives a one-line, readable message


def _short(text: str) -> str:
    text = text.replace("\n", "\\n").replace("\r", "\\r")  # keys may hold newlines (quoted TOML keys)
    return text if len(text) <= MAX_SHOWN else f"{text[:MAX_SHOWN]}... ({len(text)} characters)"


class ScenarioError(PlvoError):
    def __init__(self, file: str, key: str, expected: str, got: object = None):
        self.file, self.key, self.expected, self.got = str(file), key, expected, got
        msg = f"{self.file}: key '{_short(key)}': expected {expected}"
        if got is not None:
            msg += f", got {_short(repr(got))}"
        super().__init__(msg)


class DatasetError(PlvoError):
    def __init__(self, path: str | os.PathLike[str], what: str):
        self.path, self.what = str(path), what
        super().__init__(f"{self.path}: {what}")


class ConfigError(PlvoError):
    """A component or VO section got an unknown key or a value of the wrong type."""
