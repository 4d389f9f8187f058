"""Plug-in matchers, features and VO methods from outside packages (no edit of plvo-bench).

Discovery
---------
* **Entry points**: an installed distribution declares, in its ``pyproject.toml``::

      [project.entry-points."plvo_bench.plugins"]
      my-matchers = "my_package.plvo:register"

  :func:`load_entry_points` (called by ``plvo-bench leaderboard``, ``methods`` and ``run``
  when they meet an unknown name) loads every entry point of the group
  ``plvo_bench.plugins`` through :func:`importlib.metadata.entry_points`.
* **Explicitly**: ``plvo-bench leaderboard ... --plugin my_package.plvo:register`` (the
  module must be importable, e.g. on ``PYTHONPATH``), or :func:`load_plugin` in Python.

The object named is a callable ``register(api: PluginAPI) -> None``. It registers
components by calling the :class:`PluginAPI` methods below; each registration is recorded
with the plug-in's provenance (distribution, version, entry point), which the leaderboard
writes next to the row. Loading the same plug-in twice is a no-op.

Interface (the same one the built-in components implement)
----------------------------------------------------------
Images are grayscale ``uint8`` arrays ``(H, W)``; pixel coordinates are OpenCV pixels
(x right, y down, integer = pixel centre, :mod:`plvo_bench.conventions`); ``mask`` is a
``bool (H, W)`` array, True where a feature may be (static scene; moving objects are
False). A factory is called with the component's keyword configuration (``factory(**conf)``)
and returns the component object.

``api.point_feature(name, factory)``
    object with ``detect_and_describe(image, mask) -> Keypoints`` or with
    ``detect(image, mask) -> Keypoints`` and ``describe(image, kp) -> Keypoints``.
    :class:`~plvo_bench.features.types.Keypoints`: ``xy`` float32 ``(N, 2)`` pixels,
    ``scores`` float32 ``(N,)``, ``desc`` ``(N, D)`` (uint8 bytes with
    ``desc_kind="binary"``, Hamming; float32 with ``desc_kind="float"``, L2).
``api.line_detector(name, factory)``
    ``detector(image, mask) -> Lines``; ``segments`` float32 ``(L, 4)`` = ``(x1, y1, x2, y2)``
    pixels.
``api.line_descriptor(name, factory)``
    ``descriptor(image, lines) -> Lines`` with the same segments in the same order and
    ``desc`` ``(L, D)`` + ``desc_kind``.
``api.point_matcher(name, factory, feature="orb")`` / ``api.line_matcher(name, factory,
detector="lsd", descriptor="lbd")``
    ``matcher(a, b, allowed=None, **context) -> Matches`` where ``a``, ``b`` are the two
    images' Keypoints (described Lines), ``allowed`` an optional bool ``(Na, Nb)`` gate
    (the VO's stereo stage passes its epipolar gate; a match outside it must not be
    returned), and ``context`` holds ``image0`` / ``image1`` (the two images).
    :class:`~plvo_bench.matching.types.Matches`: ``idx`` int64 ``(M, 2)`` = (index in
    ``a``, index in ``b``), each index at most once per side; ``scores`` float32 ``(M,)``
    in ``[0, 1]``. ``feature`` / ``detector`` + ``descriptor`` (+ ``*_conf``) name the
    registered components whose output the leaderboard feeds the matcher: rows that share
    them see exactly the same detections as the built-in rows.
``api.method(name, description=..., point_feature=..., point_matcher=..., line_detector=...,
line_descriptor=..., line_matcher=..., mode="both", conf={...})``
    a whole VO method: a composition of registered components (the plug-in's or the
    built-ins'), run by ``plvo-bench run NAME SEQUENCE`` and rankable by
    ``plvo-bench leaderboard --matcher NAME`` (its point and line matchers).
``api.load_weights(path) -> dict``
    weights of a submission: ``torch.load(weights_only=True)`` (tensors and plain data
    only; a file that would run code is refused, :func:`plvo_bench.learned.checkpoint.load_torch_file`).

Scoring: ``plvo-bench leaderboard SEQ --matcher NAME`` adds the plug-in's rows to the
built-in ones (``--methods`` narrows those) and scores all of them with the same pairs,
masks and GT rules (:mod:`plvo_bench.eval.matcher_bench`). Plug-in output is checked
(shapes, dtypes -- ``Matches.idx`` must be int64, int32 is refused --, index ranges,
one-to-one); a violation is a :class:`PluginError` naming the plug-in and what was expected.
Plug-ins fail alone: a plug-in that does not import or whose ``register`` raises is logged
and kept in :func:`load_errors`; on the leaderboard, any failure of one (load, factory,
call, output) is its rows' ``failed: REASON`` and the other rows are ranked (exit status 1).

Untrusted submissions: names must be ``[A-Za-z0-9._+-]+`` (no path separators; they never
become file names without :func:`plvo_bench.paths.ensure_under`), labels are escaped in
every HTML page, weights load without running code, and every output goes under the
command's ``--out``. A plug-in's *code* runs with your rights, like any Python package you
install: read it before installing it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .errors import ConfigError, PlvoError
from .features import LINE_DESCRIPTORS, LINE_DETECTORS, POINT_FEATURES
from .features.types import Keypoints, Lines
from .matching import LINE_MATCHERS, POINT_MATCHERS
from .matching.types import Matches
from .registry import import_object
from .settings import NAME_RE  # one name rule for methods, matchers and --set shorthands

log = logging.getLogger(__name__)

GROUP = "plvo_bench.plugins"
MAX_LABEL = 80


class PluginError(PlvoError):
    pass


@dataclass(frozen=True)
class Provenance:
    """Where a registration came from (written into the leaderboard JSON)."""

    plugin: str  # entry point name, or the 'module:object' given
    value: str  # 'module:object'
    distribution: str | None = None
    version: str | None = None

    def to_dict(self) -> dict:
        return {"plugin": self.plugin, "object": self.value, "distribution": self.distribution, "version": self.version}


@dataclass(frozen=True)
class MatcherEntry:
    """A leaderboard row a plug-in matcher asks for: its matcher on these components."""

    kind: str  # "points" | "lines"
    name: str
    label: str
    components: dict  # feature names (+ confs) feeding the matcher


@dataclass
class _State:
    loaded: dict[str, Provenance] = field(default_factory=dict)  # value -> provenance
    components: dict[tuple[str, str], Provenance] = field(default_factory=dict)  # (kind, name)
    entries: dict[str, MatcherEntry] = field(default_factory=dict)  # matcher name -> row
    errors: dict[str, str] = field(default_factory=dict)  # entry point -> why it failed
    scanned: bool = False


_STATE = _State()

# Whole VO methods go to the method registry, plvo_bench.vo.methods. That module sits above
# this one (it loads the entry points when asked for an unknown method name), so it hands
# its registration function in when it is imported instead of being imported here:
# fn(name, table, source) registers a method table or raises ConfigError.
MethodRegistrar = Callable[[str, dict, str], None]
_method_registrar: MethodRegistrar | None = None


def set_method_registrar(fn: MethodRegistrar) -> None:
    """Called once, by :mod:`plvo_bench.vo.methods` when it is imported."""
    global _method_registrar
    _method_registrar = fn


def _check_name(name: object, who: str, what: str) -> str:
    if not isinstance(name, str) or NAME_RE.fullmatch(name) is None:
        raise PluginError(
            f"plugin '{who}': {what} name {name!r}: expected 1-64 characters of "
            "letters, digits, '.', '_', '+' or '-', starting with a letter or digit"
        )
    return name


def _check_label(label: object, who: str) -> str:
    if not isinstance(label, str) or not label.strip() or len(label) > MAX_LABEL or not label.isprintable():
        raise PluginError(f"plugin '{who}': label {label!r}: expected a printable string of 1-{MAX_LABEL} characters")
    return label


class PluginAPI:
    """What a plug-in's ``register(api)`` may call (see the module docstring)."""

    def __init__(self, prov: Provenance):
        self.provenance = prov

    # -- components
    def point_feature(self, name: str, factory: Callable[..., Any], doc: str = "") -> None:
        self._component("point_feature", name, factory, doc)

    def line_detector(self, name: str, factory: Callable[..., Any], doc: str = "") -> None:
        self._component("line_detector", name, factory, doc)

    def line_descriptor(self, name: str, factory: Callable[..., Any], doc: str = "") -> None:
        self._component("line_descriptor", name, factory, doc)

    def point_matcher(
        self,
        name: str,
        factory: Callable[..., Any],
        doc: str = "",
        *,
        feature: str = "orb",
        feature_conf: dict | None = None,
        label: str | None = None,
    ) -> None:
        self._component("point_matcher", name, factory, doc)
        comps = {"point_feature": feature, "conf": {"point_feature": dict(feature_conf or {})}}
        self._entry(MatcherEntry("points", name, _check_label(label or name, self.provenance.plugin), comps))

    def line_matcher(
        self,
        name: str,
        factory: Callable[..., Any],
        doc: str = "",
        *,
        detector: str = "lsd",
        descriptor: str = "lbd",
        detector_conf: dict | None = None,
        descriptor_conf: dict | None = None,
        label: str | None = None,
    ) -> None:
        self._component("line_matcher", name, factory, doc)
        comps = {
            "line_detector": detector,
            "line_descriptor": descriptor,
            "conf": {"line_detector": dict(detector_conf or {}), "line_descriptor": dict(descriptor_conf or {})},
        }
        self._entry(MatcherEntry("lines", name, _check_label(label or name, self.provenance.plugin), comps))

    # -- whole methods
    def method(self, name: str, **fields: Any) -> None:
        _check_name(name, self.provenance.plugin, "method")
        if _method_registrar is None:
            raise PluginError(
                f"plugin '{self.provenance.plugin}': method '{name}': the method registry is not "
                "loaded (import plvo_bench.vo first)"
            )
        try:
            _method_registrar(name, fields, f"plugin '{self.provenance.plugin}'")
        except (ConfigError, TypeError) as e:
            raise PluginError(f"plugin '{self.provenance.plugin}': method '{name}': {e}") from None
        _STATE.components[("method", name)] = self.provenance

    # -- weights
    @staticmethod
    def load_weights(path: str | Path) -> dict:
        return load_weights(path)

    # -- internals
    def _component(self, kind: str, name: str, factory: Callable[..., Any], doc: str) -> None:
        who = self.provenance.plugin
        _check_name(name, who, kind.replace("_", " "))
        if not callable(factory):
            raise PluginError(
                f"plugin '{who}': {kind} '{name}': expected a callable factory, got {type(factory).__name__}"
            )
        reg = registry(kind)
        if name in reg:
            raise PluginError(
                f"plugin '{who}': {kind.replace('_', ' ')} '{name}' is already registered "
                f"({_owner(kind, name)}); choose another name"
            )
        reg.register(name, doc)(factory)
        _STATE.components[(kind, name)] = self.provenance

    def _entry(self, e: MatcherEntry) -> None:
        _STATE.entries[e.name] = e


def registry(kind: str):
    """The project registry of a component kind."""
    regs = {
        "point_feature": POINT_FEATURES,
        "line_detector": LINE_DETECTORS,
        "line_descriptor": LINE_DESCRIPTORS,
        "point_matcher": POINT_MATCHERS,
        "line_matcher": LINE_MATCHERS,
    }
    if kind not in regs:
        raise PluginError(f"component kind {kind!r}: expected one of {', '.join(regs)}")
    return regs[kind]


def _owner(kind: str, name: str) -> str:
    p = _STATE.components.get((kind, name))
    return "built in" if p is None else f"by plugin '{p.plugin}'"


def provenance(kind: str, name: str | None) -> Provenance | None:
    """The plug-in that registered component ``name`` of ``kind`` (None: built in)."""
    return None if name is None else _STATE.components.get((kind, name))


# ----------------------------------------------------------------------------- loading


def _register_with(obj: Any, prov: Provenance) -> None:
    if not callable(obj):
        raise PluginError(
            f"plugin '{prov.plugin}' ({prov.value}): expected a callable register(api), got {type(obj).__name__}"
        )
    obj(PluginAPI(prov))


def load_plugin(spec: str, *, strict: bool = True) -> Provenance | None:
    """Load ``module:object`` (an importable module, a callable ``register(api)``). A
    malformed ``spec`` always raises (the command line is wrong, not the plug-in); a plug-in
    that fails to import or whose ``register`` raises raises :class:`PluginError` when
    ``strict``, else is logged, kept in :func:`load_errors` and None is returned (what it
    registered before failing is marked failed: :func:`failed_reason`)."""
    if spec in _STATE.loaded:
        return _STATE.loaded[spec]
    if spec in _STATE.errors and not strict:
        return None
    mod, sep, attr = spec.partition(":")
    if not sep or not mod or not attr:
        raise PluginError(f"--plugin {spec!r}: expected 'module:object', e.g. 'my_pkg.plvo:register'")
    prov = Provenance(spec, spec)
    try:
        try:
            obj = import_object(mod, attr)
        except ImportError as e:
            raise PluginError(f"--plugin {spec!r}: cannot import module '{mod}': {e}") from None
        except AttributeError as e:
            raise PluginError(f"--plugin {spec!r}: {e}") from None
        _register_with(obj, prov)
    except Exception as e:  # noqa: BLE001  (third-party code: any failure is reported, not raised)
        msg = str(e) if isinstance(e, PluginError) else f"plugin '{spec}': register raised {_what(e)}"
        if strict and isinstance(e, PluginError):
            raise
        if strict:
            raise PluginError(msg) from e
        log.warning("%s", msg)
        _STATE.errors[spec] = msg
        return None
    _STATE.loaded[spec] = prov
    return prov


def _what(e: BaseException) -> str:
    """An exception in one line: its type and message (a plug-in's failure as a row shows it)."""
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def load_entry_points(*, strict: bool = False) -> list[Provenance]:
    """Load every ``plvo_bench.plugins`` entry point once. A plug-in that fails to load is
    logged and kept in :func:`load_errors` (one broken package must not break every
    command) unless ``strict``."""
    if _STATE.scanned:
        return list(_STATE.loaded.values())
    _STATE.scanned = True
    for ep in metadata.entry_points(group=GROUP):
        dist = getattr(ep, "dist", None)
        prov = Provenance(ep.name, ep.value, getattr(dist, "name", None), getattr(dist, "version", None))
        if ep.value in _STATE.loaded:
            continue
        try:
            _register_with(ep.load(), prov)
        except Exception as e:  # noqa: BLE001  (third-party code: any failure is reported, not raised)
            msg = f"plugin '{ep.name}' ({ep.value}, distribution {prov.distribution}): {_what(e)}"
            if strict:
                raise PluginError(msg) from e
            log.warning("%s", msg)
            _STATE.errors[ep.name] = msg
            continue
        _STATE.loaded[ep.value] = prov
    return list(_STATE.loaded.values())


def load_errors() -> dict[str, str]:
    """Plug-ins that failed to load: plug-in name -> why (one line)."""
    return dict(_STATE.errors)


def failed_reason(prov: Provenance | None) -> str | None:
    """Why a registration cannot be used: its plug-in failed while registering (None: usable)."""
    return None if prov is None else _STATE.errors.get(prov.plugin)


def loaded() -> list[Provenance]:
    return list(_STATE.loaded.values())


# ----------------------------------------------------------------------------- leaderboard rows


def matcher_entry(name: str) -> MatcherEntry | None:
    """The leaderboard row plug-in matcher ``name`` asked for (None: no plug-in matcher of
    that name); :mod:`plvo_bench.harness.leaderboard` turns it into a row,
    :mod:`plvo_bench.eval.matcher_bench` ranks it."""
    return _STATE.entries.get(name)


def matcher_names() -> list[str]:
    """The plug-in matchers that asked for a leaderboard row, sorted."""
    return sorted(_STATE.entries)


# ----------------------------------------------------------------------------- output checks


def _fail(who: str, what: str) -> None:
    raise PluginError(f"plugin {who}: {what}")


def check_keypoints(kp: Any, who: str) -> None:
    """A plug-in point feature's output against the interface (module docstring)."""
    if not isinstance(kp, Keypoints):
        _fail(who, f"expected Keypoints, got {type(kp).__name__}")
    n = len(kp.xy)
    xy = np.asarray(kp.xy)
    if xy.shape != (n, 2) or not np.isfinite(xy).all():
        _fail(who, f"Keypoints.xy: expected finite (N, 2) pixels, got shape {xy.shape}")
    if np.asarray(kp.scores).shape != (n,):
        _fail(who, f"Keypoints.scores: expected shape ({n},), got {np.asarray(kp.scores).shape}")
    _check_desc(kp.desc, kp.desc_kind, n, who, "Keypoints")


def check_lines(lines: Any, who: str, described: bool) -> None:
    if not isinstance(lines, Lines):
        _fail(who, f"expected Lines, got {type(lines).__name__}")
    s = np.asarray(lines.segments)
    if s.ndim != 2 or s.shape[1] != 4 or not np.isfinite(s).all():
        _fail(who, f"Lines.segments: expected finite (L, 4) (x1, y1, x2, y2) pixels, got shape {s.shape}")
    if described:
        _check_desc(lines.desc, lines.desc_kind, len(s), who, "Lines")


def _check_desc(desc: Any, kind: Any, n: int, who: str, what: str) -> None:
    if kind not in ("binary", "float"):
        _fail(who, f"{what}.desc_kind: expected 'binary' or 'float', got {kind!r}")
    d = np.asarray(desc)
    if d.ndim != 2 or d.shape[0] != n:
        _fail(who, f"{what}.desc: expected ({n}, D), got shape {d.shape}")
    if kind == "binary" and d.dtype != np.uint8:
        _fail(who, f"{what}.desc: binary descriptors must be uint8 bytes, got {d.dtype}")


def check_matches(m: Any, n0: int, n1: int, who: str) -> None:
    """A plug-in matcher's output: (M, 2) int64 indices in range, one-to-one, (M,) scores.
    Other integer types are refused, not converted: the interface says int64, and a matcher
    that returns int32 here would return it to the VO too, which indexes and concatenates
    with int64 arrays."""
    if not isinstance(m, Matches):
        _fail(who, f"expected Matches, got {type(m).__name__}")
    idx = np.asarray(m.idx)
    if idx.ndim != 2 or idx.shape[1] != 2 or idx.dtype != np.int64:
        _fail(who, f"Matches.idx: expected int64 (M, 2), got {idx.dtype} {idx.shape}")
    if len(idx) and (idx.min() < 0 or idx[:, 0].max() >= n0 or idx[:, 1].max() >= n1):
        _fail(who, f"Matches.idx: indices outside ({n0}, {n1}) features")
    if len(np.unique(idx[:, 0])) != len(idx) or len(np.unique(idx[:, 1])) != len(idx):
        _fail(who, "Matches.idx: a feature is matched more than once (expected one-to-one)")
    if np.asarray(m.scores).shape != (len(idx),):
        _fail(who, f"Matches.scores: expected shape ({len(idx)},), got {np.asarray(m.scores).shape}")


def load_weights(path: str | Path) -> dict:
    """A submission's weights without running its code (``torch.load(weights_only=True)``)."""
    from .learned.checkpoint import load_torch_file

    return load_torch_file(path)
