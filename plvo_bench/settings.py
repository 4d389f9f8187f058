"""The one ``--set`` grammar, the one TOML text parser and the one layer-merge rule.

Every command that takes settings on the command line (``run``, ``methods``, ``all``,
``leaderboard``, ``suite run``, ``nightly``, ``bench line-detect``) reads ``--set`` lines
here, so a value given with ``--set`` passes the same parser and the same limits as the
same value in a file, and the commands agree on what a line means.

Canonical form: a TOML dotted key of the command's settings schema and a TOML value::

    methods.NAME.conf.SECTION.KEY=VALUE      e.g. methods."orb+lsd-lbd".conf.point_feature.max_keypoints=500
    methods.NAME.FIELD=VALUE                 e.g. methods.orb.mode='"points"'
    suite.NAME.FIELD=VALUE / leaderboard.points.NAME=LABEL
    line_detector.NAME.KEY=VALUE             (bench line-detect)

Shorthand, accepted everywhere and expanded to the canonical line before anything else
(so it is validated identically): ``NAME:PATH=VALUE`` is ``<schema prefix of NAME>.PATH``,
i.e. ``orb+lsd-lbd:point_feature.max_keypoints=500`` is
``methods."orb+lsd-lbd".conf.point_feature.max_keypoints=500`` and the flat
``orbslam3:n_features=600`` is ``methods."orbslam3".conf.n_features=600``. NAME is one
exact name (no globs). A key without a name (``point_feature.max_keypoints=500``) is
refused: it would have to guess which methods it means.

VALUE is a TOML value: strings need quotes (``'"points"'`` in a shell), bare words are an
error. Limits (the same as a file's, plus a line length): at most :data:`MAX_SET_CHARS`
characters, integers within Python's 4300-digit conversion limit, arrays / inline tables
nested at most :data:`MAX_DEPTH` deep; then the value meets the range its key declares, as in a
file. Every failure is one line naming the ``--set``.

Layers (shipped files < ``--config`` < ``--set``) merge with :func:`deep_merge` (a nested
key replaces only itself, its siblings stay); the component that consumes the merged table
then checks it strictly (:func:`plvo_bench.registry.merge_config`).
"""

from __future__ import annotations

import copy
import json
import re
import tomllib
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError, _short

MAX_SET_CHARS = 4096  # a --set line; paths (PATH_MAX 4096) fit, a 100,000-digit number does not
MAX_DEPTH = 32  # arrays / inline tables inside one value; configs nest 3 deep
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,63}")  # method / component names
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


class SettingsError(ConfigError):
    pass


# ----------------------------------------------------------------------------- TOML text


def loads_toml(text: str) -> dict:
    """``tomllib.loads`` with every way hostile text fails as a :class:`SettingsError`
    whose message says what was expected (callers prefix the file or the ``--set``):
    bad syntax, nesting past Python's recursion limit or :data:`MAX_DEPTH`, an integer
    beyond Python's 4300-digit conversion limit."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SettingsError(f"valid TOML ({e})") from None
    except RecursionError:  # arrays / inline tables nested hundreds deep
        raise SettingsError(
            "TOML nested less deeply (arrays or inline tables nested hundreds of levels deep)"
        ) from None
    except ValueError as e:  # an integer literal beyond Python's 4300-digit conversion limit
        raise SettingsError(f"valid TOML values ({e})") from None
    _check_values(data, 0)
    return data


def _check_values(v: Any, depth: int) -> None:
    if depth > MAX_DEPTH:
        raise SettingsError(f"TOML nested at most {MAX_DEPTH} levels deep")
    items = v.values() if isinstance(v, dict) else v if isinstance(v, list) else ()
    for x in items:
        _check_values(x, depth + 1)


# ----------------------------------------------------------------------------- merge


def deep_merge(base: dict, over: dict) -> dict:
    """``over``'s keys over ``base``'s, tables merged key by key (a nested override keeps
    the sibling keys of the table it lands in); neither input is changed."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


# ----------------------------------------------------------------------------- --set


@dataclass(frozen=True)
class Schema:
    """What a command's ``--set`` keys may start with, and how ``NAME:PATH`` expands:
    ``shorthand`` is the canonical key in front of PATH, ``{name}`` standing for NAME."""

    sections: tuple[str, ...]
    shorthand: str
    example: str


METHODS_SCHEMA = Schema(
    ("methods", "suite", "leaderboard"), "methods.{name}.conf", "orb+lsd-lbd:point_feature.max_keypoints=500"
)
LINE_DETECT_SCHEMA = Schema(("line_detector",), "line_detector.{name}", "lsd:min_length=25")


@dataclass(frozen=True)
class SetLine:
    """One parsed ``--set``: as given, its canonical form, the key path and the data (a
    nested table holding the one value, ready to layer)."""

    given: str
    canonical: str
    path: tuple[str, ...]
    data: dict

    @property
    def value(self) -> Any:
        d: Any = self.data
        for k in self.path:
            d = d[k]
        return d


def parse_set(text: object, schema: Schema = METHODS_SCHEMA) -> SetLine:
    """``--set KEY=VALUE`` (canonical or shorthand, module doc) -> :class:`SetLine`."""
    if not isinstance(text, str):
        raise SettingsError(f"--set {_short(repr(text))}: expected a string KEY=VALUE")
    where = f"--set {_short(text)}"
    if len(text) > MAX_SET_CHARS:
        raise SettingsError(f"{where}: expected at most {MAX_SET_CHARS} characters, got {len(text)}")
    key, sep, value = text.partition("=")
    key, value = key.strip(), value.strip()
    if not sep or not key or not value or "\n" in text or "\r" in text:
        raise SettingsError(f"{where}: expected SECTION.NAME.KEY=VALUE on one line, e.g. {schema.example}")
    if _is_shorthand(key):
        key = _expand(key, schema, where)
    path = _key_path(key, schema, where)
    try:
        data = loads_toml(f"{key} = {value}")
    except SettingsError as e:
        hint = f" (a string needs quotes: {key}='\"{_short(value)}\"')" if str(e).startswith("valid TOML (") else ""
        raise SettingsError(f"{where}: value {_short(repr(value))}: expected {_first_line(e)}{hint}") from None
    return SetLine(text, f"{key}={value}", path, data)


def _is_shorthand(key: str) -> bool:
    """``NAME:PATH``: a ':' before any quote (a canonical key holds ':' only inside a quoted part)."""
    head, colon, _ = key.partition(":")
    return bool(colon) and '"' not in head and "'" not in head


def _expand(key: str, schema: Schema, where: str) -> str:
    """``NAME:PATH`` -> the canonical dotted key (NAME quoted: '+' is not a bare TOML key)."""
    name, _, path = key.partition(":")
    name, path = name.strip(), path.strip()
    if NAME_RE.fullmatch(name) is None:
        raise SettingsError(
            f"{where}: {_short(repr(name))}: expected one exact name before ':' (letters, digits, '.', '_', '+', "
            f"'-'; no globs), e.g. {schema.example}"
        )
    if not path:
        raise SettingsError(f"{where}: expected NAME:KEY=VALUE, e.g. {schema.example}")
    return f"{schema.shorthand.format(name=_quote(name))}.{path}"


def _quote(name: str) -> str:
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else f'"{name}"'


def _key_path(key: str, schema: Schema, where: str) -> tuple[str, ...]:
    """The parts of a TOML dotted key, refusing what is no key of the schema."""
    if _CONTROL.search(key):
        raise SettingsError(f"{where}: key {_short(repr(key))}: expected no control characters")
    try:
        probe: Any = tomllib.loads(f"{key} = 0")
    except (tomllib.TOMLDecodeError, RecursionError, ValueError):
        raise SettingsError(
            f"{where}: key {_short(repr(key))}: expected a TOML dotted key "
            f"(quote names with '+': methods.\"orb+lsd-lbd\".mode), or the shorthand NAME:KEY, e.g. {schema.example}"
        ) from None
    path = []
    while isinstance(probe, dict):
        (k, probe), *_ = probe.items()
        path.append(k)
    if path[0] not in schema.sections:
        raise SettingsError(
            f"{where}: key {_short(repr(key))}: expected a key starting with {' | '.join(schema.sections)}, or "
            f"NAME:KEY naming what it sets (a key without a name is refused), e.g. {schema.example}"
        )
    if len(path) < 3:  # methods.NAME.FIELD, suite.NAME.FIELD, leaderboard.KIND.NAME, line_detector.NAME.KEY
        raise SettingsError(
            f"{where}: key {_short(repr(key))}: expected SECTION.NAME.KEY ({path[0]}.NAME.KEY), e.g. {schema.example}"
        )
    return tuple(path)


def toml_string(text: str) -> str:
    """``text`` as a TOML basic string, for a program that writes a ``--set`` line (a path)."""
    return json.dumps(str(text), ensure_ascii=False)  # JSON's escapes are TOML's (no surrogates without ASCII)


def _first_line(e: Exception) -> str:
    return _short(str(e).splitlines()[0] if str(e) else type(e).__name__)
