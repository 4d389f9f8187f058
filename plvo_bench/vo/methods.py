"""Named methods, the main job's suite and the leaderboard's rows: TOML data, one loader.

A method is a composition of registered components (point feature, line detector, line
descriptor, point matcher, line matcher, each with optional config overrides) and its
default mode, or an external peer (ORB-SLAM3) run by its own ``runner``. They are data:

1. the files shipped in ``plvo_bench/methods/*.toml`` (read in name order);
2. ``--config FILE`` on ``run``, ``methods``, ``all``, ``leaderboard``, ``suite run`` and
   ``nightly`` (same schema);
3. ``--set KEY=VALUE`` (repeatable), the one grammar of :mod:`plvo_bench.settings`: a
   TOML dotted key of that schema and a TOML value, e.g.
   ``--set methods."orb+lsd-lbd".conf.point_feature.max_keypoints=500``, or its shorthand
   ``--set orb+lsd-lbd:point_feature.max_keypoints=500``.

Each layer adds to or replaces keys of the one below (tables merge key by key,
:func:`plvo_bench.settings.deep_merge`). Schema; an unknown section or key, or a wrong
type, is one line naming the file (or ``--set``), the method or entry and the key::

    [methods.NAME]            # a new method, or keys replacing those of method NAME
    description = "..."
    point_feature = "orb"     # registered component names ("" = none)
    point_matcher = "mnn"
    line_detector = "lsd"
    line_descriptor = "lbd"
    line_matcher = "lbd-nn"
    mode = "both"             # default mode: points | lines | both
    conf = {}                 # VO sections: stereo, pose, tracking, point_feature, ...
    modules = []              # imported before the components are built (they register them)
    runner = ""               # a registered external peer (vo.peers.EXTERNAL_RUNNERS) instead of the VO pipeline
    requires = []             # modules that must be installed for it to be available
    masks = ["none", "gt"]    # the masks it accepts
    stochastic = false        # not repeatable run to run: the nightly gate reruns it

    [suite.METHOD]            # the main job's suite, in this order
    modes = ["both"]          # [] = the method's own mode
    mask = "gt"               # "" = gt where the method accepts it, else its first mask

    [leaderboard.points]      # the leaderboard's default rows: METHOD = "label" (also .lines)
    "orb+lsd-lbd" = "ORB + MNN"

``modules`` is how heavy components register lazily: the learned methods name
``plvo_bench.learned.register`` (torch), imported by :func:`get_method` only when such a
method is about to run; listing methods (:func:`find_method`, :func:`list_methods`) never
imports it. Outside packages may still register methods in Python (:func:`register_method`,
the plug-in API of :mod:`plvo_bench.plugins`): the registry holds the shipped and plug-in
methods only. A command's ``--config`` / ``--set`` travel as a :class:`MethodsConfig`
argument (frozen, picklable for worker processes), resolved with :meth:`MethodsConfig.spec`.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError, PlvoError, _short
from ..plugins import load_entry_points, set_method_registrar
from ..registry import merge_config
from ..scenario import read_toml
from ..settings import METHODS_SCHEMA, NAME_RE, SetLine, deep_merge, parse_set

DATA_DIR = Path(__file__).resolve().parents[1] / "methods"
SECTIONS = ("methods", "suite", "leaderboard")
MODES = ("points", "lines", "both")
MASKS = ("none", "gt")
COMPONENTS = ("point_feature", "point_matcher", "line_detector", "line_descriptor", "line_matcher")
LEADERBOARD_KINDS = ("points", "lines")
# a method table's keys with their defaults, whose types merge_config checks ("" = unset)
METHOD_FIELDS: dict[str, Any] = {
    "description": "",
    **dict.fromkeys(COMPONENTS, ""),
    "mode": "both",
    "conf": {},
    "modules": [],
    "runner": "",
    "requires": [],
    "masks": list(MASKS),
    "stochastic": False,
}
SUITE_FIELDS: dict[str, Any] = {"modes": [], "mask": ""}
_MODULE_RE = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


class MethodError(ConfigError):
    pass


@dataclass(frozen=True)
class MethodSpec:
    name: str
    description: str = ""
    point_feature: str | None = None
    point_matcher: str | None = None
    line_detector: str | None = None
    line_descriptor: str | None = None
    line_matcher: str | None = None
    mode: str = "both"
    conf: dict = field(default_factory=dict)  # component -> overrides, e.g. {"point_feature": {...}}
    modules: tuple[str, ...] = ()
    runner: str | None = None  # a vo.peers.EXTERNAL_RUNNERS name
    requires: tuple[str, ...] = ()
    masks: tuple[str, ...] = MASKS
    # Not repeatable run to run (ORB-SLAM3's threads): the nightly gate reruns it and compares
    # medians (eval/gate.py).
    stochastic: bool = False

    @property
    def has_points(self) -> bool:
        return self.point_feature is not None and self.point_matcher is not None

    @property
    def has_lines(self) -> bool:
        return None not in (self.line_detector, self.line_descriptor, self.line_matcher)

    @property
    def external(self) -> bool:
        return self.runner is not None

    def available(self) -> bool:
        """Whether this install has what the method ``requires`` (looked up, not imported)."""
        try:
            return all(importlib.util.find_spec(m) is not None for m in self.requires)
        except (ImportError, ValueError):  # a parent package that is missing or odd
            return False

    def check_mode(self, mode: str) -> None:
        """Whether the VO pipeline can run this method in ``mode``."""
        if self.external:
            raise MethodError(
                f"method '{self.name}' is an external peer (runner {self.runner}): run it "
                "with 'plvo-bench run' (runs.runner.run_method), not the VO pipeline"
            )
        problem = self._mode_problem(mode)
        if problem:
            raise MethodError(f"method '{self.name}' {problem}")

    def _mode_problem(self, mode: str) -> str | None:
        if mode not in MODES:
            return f"key 'mode': expected one of {', '.join(MODES)}, got {_short(repr(mode))}"
        if mode in ("points", "both") and not self.has_points:
            return f"has no point feature/matcher: mode '{mode}' impossible"
        if mode in ("lines", "both") and not self.has_lines:
            return f"has no line detector/descriptor/matcher: mode '{mode}' impossible"
        return None

    def to_dict(self) -> dict:
        """What the method is, for run.json and the run fingerprint. How it is loaded
        (modules, requires) is not part of it; an external peer is its name (+ its conf),
        its run settings are recorded by its runner."""
        if self.external:
            return {"name": self.name, **({"conf": self.conf} if self.conf else {})}
        return {k: getattr(self, k) for k in ("name", "description", *COMPONENTS, "mode", "conf")}


_METHODS: dict[str, MethodSpec] = {}


# ----------------------------------------------------------------------------- one method table


def method_from_table(name: str, table: dict, source: str = "<methods>") -> MethodSpec:
    """A :class:`MethodSpec` from a table of :data:`METHOD_FIELDS` keys, checked strictly.
    ``None`` values (Python callers) mean unset."""
    _check_name(name, source)
    where = f"{source}: method '{name}'"
    if not isinstance(table, dict):
        raise MethodError(f"{where}: expected a table, got {_short(repr(table))}")
    t = merge_config(where, METHOD_FIELDS, {k: v for k, v in table.items() if v is not None}, MethodError)
    for key, rule in (("modules", _MODULE_RE), ("requires", _MODULE_RE), ("masks", None)):
        _check_strings(where, key, t[key], rule)
    spec = MethodSpec(
        name,
        t["description"],
        **{c: t[c] or None for c in COMPONENTS},
        mode=t["mode"],
        conf=t["conf"],
        modules=tuple(t["modules"]),
        runner=t["runner"] or None,
        requires=tuple(t["requires"]),
        masks=tuple(t["masks"]),
        stochastic=t["stochastic"],
    )
    _validate(spec, where)
    return spec


def _check_name(name: object, source: str) -> None:
    if not isinstance(name, str) or NAME_RE.fullmatch(name) is None:
        raise MethodError(
            f"{source}: method name {_short(repr(name))}: expected 1-64 characters of letters, "
            "digits, '.', '_', '+' or '-', starting with a letter or digit"
        )


def _check_strings(where: str, key: str, values: list, rule: re.Pattern | None) -> None:
    for v in values:
        if not isinstance(v, str) or (rule is not None and rule.fullmatch(v) is None):
            what = "module names like 'pkg.module'" if rule is not None else "strings"
            raise MethodError(f"{where}: key '{key}': expected a list of {what}, got {_short(repr(v))}")


def _validate(spec: MethodSpec, where: str) -> None:
    if spec.mode not in MODES:
        raise MethodError(f"{where}: {spec._mode_problem(spec.mode)}")
    if not spec.masks or not set(spec.masks) <= set(MASKS):
        raise MethodError(f"{where}: key 'masks': expected some of {', '.join(MASKS)}, got {list(spec.masks)}")
    if spec.runner is not None and NAME_RE.fullmatch(spec.runner) is None:
        raise MethodError(
            f"{where}: key 'runner': expected the name of a registered external runner (e.g. 'orbslam3'), "
            f"got {_short(repr(spec.runner))}"
        )
    if spec.external:
        comp = next((c for c in COMPONENTS if getattr(spec, c) is not None), None)
        if comp is not None:
            raise MethodError(f"{where}: key '{comp}': an external peer (key 'runner') has no components")
        return
    problem = spec._mode_problem(spec.mode)
    if problem:
        raise MethodError(f"{where} {problem}")


# ----------------------------------------------------------------------------- registry


def register_method(spec: MethodSpec) -> MethodSpec:
    if spec.name in _METHODS:
        raise MethodError(f"method '{spec.name}' registered twice")
    _validate(spec, f"method '{spec.name}'")
    _METHODS[spec.name] = spec
    return spec


def _register_table(name: str, table: dict, source: str) -> None:
    register_method(method_from_table(name, table, source))


# a plug-in's api.method() registers here; plvo_bench.plugins cannot import this module
set_method_registrar(_register_table)

_plugins_loaded = False


def _load_plugins() -> None:
    """Outside packages (entry point group plvo_bench.plugins), loaded when first asked for
    the list or an unknown name; a broken one is logged, not fatal."""
    global _plugins_loaded
    if not _plugins_loaded:
        _plugins_loaded = True
        load_entry_points()


def list_methods() -> dict[str, str]:
    _load_plugins()
    return {n: _METHODS[n].description for n in sorted(_METHODS)}


def find_method(name: str | MethodSpec) -> MethodSpec:
    """The registered method ``name``, without importing its ``modules``: for looking at it."""
    if isinstance(name, MethodSpec):
        return name
    if name not in _METHODS:
        _load_plugins()
    if name not in _METHODS:
        raise MethodError(f"unknown VO method '{name}': expected one of {', '.join(sorted(_METHODS))}")
    return _METHODS[name]


def is_stochastic(name: str | None) -> bool:
    """Whether ``name`` is a registered method marked ``stochastic`` (False for unknown names)."""
    try:
        return name is not None and find_method(name).stochastic
    except MethodError:
        return False


def is_external(name: str | None) -> bool:
    """Whether ``name`` is a registered external peer (False for unknown names)."""
    try:
        return name is not None and find_method(name).external
    except MethodError:
        return False


def get_method(name: str | MethodSpec) -> MethodSpec:
    """The method ready to build: its ``modules`` imported, so its components are registered."""
    spec = find_method(name)
    for module in spec.modules:
        try:
            importlib.import_module(module)
        except ImportError as e:  # a missing optional dependency: one line, not a traceback
            raise MethodError(f"method '{spec.name}': key 'modules': cannot import '{module}' ({e})") from e
    return spec


# ----------------------------------------------------------------------------- config layers

Layer = tuple[str, dict]  # (source named in errors, parsed TOML)


@dataclass(frozen=True)
class MethodsConfig:
    """The effective methods, suite and leaderboard rows of the layers it was built from:
    handed down as an argument (no process-wide state), picklable for worker processes."""

    methods: dict[str, MethodSpec]
    suite: tuple[tuple[str, tuple[str, ...], str], ...]  # (method, modes, mask); empties: its defaults
    point_entries: tuple[tuple[str, str], ...]  # (method, label)
    line_entries: tuple[tuple[str, str], ...]
    sources: tuple[str, ...] = ()  # the layers above the shipped files ("--config F", "--set K=V")
    sets: tuple[SetLine, ...] = ()  # the --set lines, parsed (canonical form included)

    def spec(self, name: str | MethodSpec) -> MethodSpec:
        """The method ``name``: this config's definition, else a registered (plug-in) one."""
        if isinstance(name, MethodSpec):
            return name
        if name in self.methods:
            return self.methods[name]
        try:
            return find_method(name)
        except MethodError:
            raise MethodError(f"unknown VO method '{name}': expected one of {', '.join(self.names())}") from None

    def names(self) -> dict[str, str]:
        """Name -> description of every method this config can run (its own + registered)."""
        registered = list_methods()
        return {
            n: self.methods[n].description if n in self.methods else registered[n]
            for n in sorted(set(registered) | set(self.methods))
        }

    def changed(self, name: str) -> bool:
        """Whether the layers above the shipped files define or change method ``name``."""
        return name in self.methods and _METHODS.get(name) != self.methods[name]

    @property
    def overrides(self) -> list[str]:
        """The layers above the shipped files, each --set in its canonical form (what a
        nightly record keeps: a baseline is made without them)."""
        return [s for s in self.sources if s.startswith("--config ")] + [f"--set {s.canonical}" for s in self.sets]


def load_config(path: str | Path | None = None, sets: Iterable[str] = ()) -> MethodsConfig:
    """Shipped files < ``path`` (``--config``) < ``sets`` (``--set``), checked strictly."""
    sets = list(sets)
    user: list[Layer] = []
    if path is not None:
        user.append((str(path), read_toml(path, "methods config", set(SECTIONS))))
    parsed = tuple(parse_set(s, METHODS_SCHEMA) for s in sets)
    _check_new_methods(parsed, [*_shipped_layers(), *user])
    user += [(f"--set {_short(p.given)}", p.data) for p in parsed]
    sources = ((f"--config {path}",) if path is not None else ()) + tuple(f"--set {s}" for s in sets)
    return _build([*_shipped_layers(), *_plugin_layers(user), *user], sources, parsed)


def _plugin_layers(user: list[Layer]) -> list[Layer]:
    """The registered methods no shipped file defines (plug-ins) that the user layers change:
    their tables first, so ``--set plug:tracking.threads=1`` changes the plug-in's method
    instead of starting a new, empty one."""
    shipped = {n for _, data in _shipped_layers() for n in data.get("methods", {})}
    named = {n for _, data in user if isinstance(data.get("methods"), dict) for n in data["methods"]}
    plugins = {n: _table_of(_METHODS[n]) for n in sorted(named - shipped) if n in list_methods()}
    return [("plug-in methods", {"methods": plugins})] if plugins else []


def _table_of(spec: MethodSpec) -> dict:
    """A registered method as a table of :data:`METHOD_FIELDS` (the inverse of method_from_table)."""
    return {
        "description": spec.description,
        **{c: getattr(spec, c) or "" for c in COMPONENTS},
        "mode": spec.mode,
        "conf": spec.conf,
        "modules": list(spec.modules),
        "runner": spec.runner or "",
        "requires": list(spec.requires),
        "masks": list(spec.masks),
        "stochastic": spec.stochastic,
    }


def _check_new_methods(sets: tuple[SetLine, ...], layers: list[Layer]) -> None:
    """A --set aimed at a method no layer nor plug-in defines is a typo unless the --set
    lines define it (name its components or runner): one line, not a half-built method."""
    known = set(list_methods()) | {
        n for _, data in layers if isinstance(data.get("methods"), dict) for n in data["methods"]
    }
    for s in sets:
        if s.path[0] != "methods" or s.path[1] in known:
            continue
        given = {t.path[2] for t in sets if t.path[0] == "methods" and t.path[1] == s.path[1]}
        if not given & {*COMPONENTS, "runner"}:
            raise MethodError(
                f"--set {_short(s.given)}: unknown VO method '{_short(s.path[1])}'; expected one of "
                f"{', '.join(sorted(known))} (a new method names its components or runner)"
            )


@functools.cache
def builtin_config() -> MethodsConfig:
    """The shipped files alone."""
    return _build(_shipped_layers(), ())


@functools.cache
def _shipped_layers() -> tuple[Layer, ...]:
    files = sorted(DATA_DIR.glob("*.toml"))
    if not files:
        raise PlvoError(f"{DATA_DIR}: no method files (*.toml); the installation is incomplete")
    return tuple((f"plvo_bench/methods/{f.name}", read_toml(f, "methods config", set(SECTIONS))) for f in files)


def _build(layers: Iterable[Layer], sources: tuple[str, ...], sets: tuple[SetLine, ...] = ()) -> MethodsConfig:
    methods: dict[str, tuple[dict, str]] = {}  # name -> (merged table, source of its last layer)
    suite: dict[str, dict] = {}
    rows: dict[str, dict[str, str]] = {k: {} for k in LEADERBOARD_KINDS}
    for source, data in layers:
        unknown = [k for k in data if k not in SECTIONS]
        if unknown:
            raise MethodError(
                f"{source}: unknown section '{_short(str(unknown[0]))}'; expected one of {', '.join(SECTIONS)}"
            )
        for name, table in _named_tables(data, "methods", source).items():
            _check_name(name, source)
            merge_config(f"{source}: method '{name}'", METHOD_FIELDS, table, MethodError)  # keys + types now
            methods[name] = (_layered(methods.get(name, ({}, ""))[0], table), source)
        for name, table in _named_tables(data, "suite", source).items():
            _check_suite_entry(name, table, source)
            suite[name] = {**suite.get(name, {}), **table}
        _add_rows(rows, data.get("leaderboard", {}), source)
    specs = {n: method_from_table(n, t, src) for n, (t, src) in methods.items()}
    return MethodsConfig(
        specs,
        tuple(_suite_entry(n, e) for n, e in suite.items()),
        tuple(rows["points"].items()),
        tuple(rows["lines"].items()),
        sources,
        sets,
    )


def _named_tables(data: dict, section: str, source: str) -> dict[str, dict]:
    tables = data.get(section, {})
    if not isinstance(tables, dict) or not all(isinstance(t, dict) for t in tables.values()):
        raise MethodError(
            f"{source}: section '{section}': expected tables [{section}.NAME], got {_short(repr(tables))}"
        )
    return tables


def _layered(old: dict, new: dict) -> dict:
    """``new``'s keys over ``old``'s, ``conf`` merged key by key (its sections are checked
    when the VO is built, or before any work by plvo_bench.vo.validate)."""
    return deep_merge(old, new)


def _check_suite_entry(name: str, table: dict, source: str) -> None:
    where = f"{source}: suite entry '{_short(str(name))}'"
    t = merge_config(where, SUITE_FIELDS, table, MethodError)
    if any(m not in MODES for m in t["modes"]) or len(set(t["modes"])) < len(t["modes"]):
        raise MethodError(
            f"{where}: key 'modes': expected distinct modes of {', '.join(MODES)}, got {_short(repr(t['modes']))}"
        )
    if t["mask"] not in ("", *MASKS):
        raise MethodError(f"{where}: key 'mask': expected one of {', '.join(MASKS)}, got {_short(repr(t['mask']))}")


def _suite_entry(name: str, e: dict) -> tuple[str, tuple[str, ...], str]:
    return name, tuple(e.get("modes", ())), e.get("mask", "")


def _add_rows(rows: dict[str, dict[str, str]], table: Any, source: str) -> None:
    merge_config(f"{source}: leaderboard", {k: {} for k in LEADERBOARD_KINDS}, table, MethodError)
    for kind, labels in table.items():
        for method, label in labels.items():
            if not isinstance(label, str) or not label.strip():
                raise MethodError(
                    f"{source}: leaderboard.{kind}: key '{_short(method)}': expected a row "
                    f"label (a non-empty string), got {_short(repr(label))}"
                )
            rows[kind][method] = label


def load_methods_toml(text: str, source: str = "<toml>") -> list[MethodSpec]:
    """Register the ``[methods.NAME]`` tables of a TOML text (the schema above)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise MethodError(f"{source}: not valid TOML ({e})") from None
    return [register_method(s) for s in _build([(source, data)], (source,)).methods.values()]


for _spec in builtin_config().methods.values():
    register_method(_spec)
