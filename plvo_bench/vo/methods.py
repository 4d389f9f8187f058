"""Named VO methods: a composition of registered components, defined in TOML.

A method names its point feature, line detector, line descriptor, point matcher, line
matcher (each with optional config overrides) and its default mode. Learned methods
(another module) call :func:`register_method` with the same fields.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field

from ..errors import PlvoError

METHODS_TOML = """
[orb]
description = "ORB points only, mutual-NN Hamming matching"
point_feature = "orb"
point_matcher = "mnn"
mode = "points"

[sift]
description = "SIFT (RootSIFT) points only, mutual-NN L2 matching"
point_feature = "sift"
point_matcher = "mnn"
mode = "points"

["orb+lsd-lbd"]
description = "ORB points + LSD lines with LBD descriptors (classical point+line baseline)"
point_feature = "orb"
point_matcher = "mnn"
line_detector = "lsd"
line_descriptor = "lbd"
line_matcher = "lbd-nn"
mode = "both"

["sift+lsd-lbd"]
description = "SIFT points + LSD lines with LBD descriptors"
point_feature = "sift"
point_matcher = "mnn"
line_detector = "lsd"
line_descriptor = "lbd"
line_matcher = "lbd-nn"
mode = "both"

["orb+edlines-lbd"]
description = "ORB points + EDLines (EdgeDrawing) lines with LBD descriptors"
point_feature = "orb"
point_matcher = "mnn"
line_detector = "edlines"
line_descriptor = "lbd"
line_matcher = "lbd-nn"
mode = "both"

["orb+fld-lbd"]
description = "ORB points + Fast Line Detector lines with LBD descriptors"
point_feature = "orb"
point_matcher = "mnn"
line_detector = "fld"
line_descriptor = "lbd"
line_matcher = "lbd-nn"
mode = "both"

["lsd-lbd-only"]
description = "LSD lines with LBD descriptors only (no points)"
line_detector = "lsd"
line_descriptor = "lbd"
line_matcher = "lbd-nn"
mode = "lines"
"""

MODES = ("points", "lines", "both")


class MethodError(PlvoError):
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

    @property
    def has_points(self) -> bool:
        return self.point_feature is not None and self.point_matcher is not None

    @property
    def has_lines(self) -> bool:
        return None not in (self.line_detector, self.line_descriptor, self.line_matcher)

    def check_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise MethodError(f"method '{self.name}': key 'mode': expected one of {MODES}, got {mode!r}")
        if mode in ("points", "both") and not self.has_points:
            raise MethodError(f"method '{self.name}' has no point feature/matcher: mode '{mode}' impossible")
        if mode in ("lines", "both") and not self.has_lines:
            raise MethodError(f"method '{self.name}' has no line detector/descriptor/matcher: mode '{mode}' impossible")

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("name", "description", "point_feature", "point_matcher",
                                             "line_detector", "line_descriptor", "line_matcher", "mode", "conf")}


_FIELDS = {"description", "point_feature", "point_matcher", "line_detector", "line_descriptor", "line_matcher",
           "mode", "conf"}
_METHODS: dict[str, MethodSpec] = {}


def method_from_table(name: str, table: dict, source: str = "<methods>") -> MethodSpec:
    unknown = set(table) - _FIELDS
    if unknown:
        raise MethodError(f"{source}: method '{name}': unknown key(s) {sorted(unknown)}; expected {sorted(_FIELDS)}")
    spec = MethodSpec(name=name, **table)
    spec.check_mode(spec.mode)
    return spec


def register_method(spec: MethodSpec) -> MethodSpec:
    if spec.name in _METHODS:
        raise MethodError(f"method '{spec.name}' registered twice")
    spec.check_mode(spec.mode)
    _METHODS[spec.name] = spec
    return spec


def load_methods_toml(text: str, source: str = "<toml>") -> list[MethodSpec]:
    return [register_method(method_from_table(n, t, source)) for n, t in tomllib.loads(text).items()]


# Modules that register more methods when first asked for the list (torch-based learned
# matchers are imported only then, so classical runs never pay for importing torch).
PLUGIN_MODULES = ("plvo_bench.learned.methods",)
_plugins_loaded = False


def _load_plugins() -> None:
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    import importlib

    for name in PLUGIN_MODULES:
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name != name:  # a missing dependency inside the plugin is a real error
                raise
    # outside packages (entry point group plvo_bench.plugins); a broken one is logged, not fatal
    from ..plugins import load_entry_points

    load_entry_points()


def list_methods() -> dict[str, str]:
    _load_plugins()
    return {n: _METHODS[n].description for n in sorted(_METHODS)}


def get_method(name: str | MethodSpec) -> MethodSpec:
    if isinstance(name, MethodSpec):
        return name
    if name not in _METHODS:
        _load_plugins()
    if name not in _METHODS:
        raise MethodError(f"unknown VO method '{name}': expected one of {', '.join(sorted(_METHODS))}")
    return _METHODS[name]


load_methods_toml(METHODS_TOML, "plvo_bench/vo/methods.py")
