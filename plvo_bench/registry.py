"""A small name -> factory registry (glue-factory style): components are swapped by name."""

from __future__ import annotations

import copy
import importlib
import math
import numbers
from typing import Any, Callable, Generic, TypeVar

from .errors import ConfigError, PlvoError, _short

T = TypeVar("T")


class UnknownComponent(PlvoError):
    pass


def import_object(module: str, attr: str) -> Any:
    """``attr`` (dotted) of the imported ``module``: how a data file or a command line names
    code (``'pkg.mod:obj'``: a method's runner, a ``--plugin``). Raises ImportError, or
    AttributeError naming the attribute; callers turn both into their one-line errors."""
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise AttributeError(f"module '{module}' has no attribute '{attr}'")
        obj = getattr(obj, part)
    return obj


def _kind(value: Any) -> str:
    """The config type of a value: TOML's kinds, so a TOML file and Python agree."""
    if isinstance(value, bool) or type(value).__name__ == "bool_":  # bool is an int subclass
        return "bool"
    if isinstance(value, numbers.Integral):
        return "int"
    if isinstance(value, numbers.Real):
        return "float"
    if isinstance(value, str):
        return "string"
    if isinstance(value, (list, tuple)):
        return "list"
    if isinstance(value, dict):
        return "table"
    return type(value).__name__


def _check_type(component: str, key: str, default: Any, value: Any, error: type[ConfigError]) -> None:
    want, got = _kind(default), _kind(value)
    if want == got or (want == "float" and got == "int"):  # 1 for 1.0 is no mistake
        return
    raise error(f"{component}: config key '{_short(key)}': expected {want}, got {_shown(value)}")


Range = tuple[float, float]  # inclusive (low, high) of a numeric config value, both ends


def _numbers(value: Any) -> list[float]:
    if _kind(value) in ("int", "float"):
        return [value]
    if isinstance(value, (list, tuple)):
        return [x for v in value for x in _numbers(v)]
    return []


def check_range(
    component: str, key: str, value: Any, bounds: Range | None, error: type[ConfigError] = ConfigError
) -> None:
    """A numeric value (or every number of a list) is finite and, where the component
    declares ``bounds``, inside them: NaN, inf or 1e300 would otherwise reach OpenCV or
    torch and fail far from the config (or run silently wrong)."""
    for x in _numbers(value):
        # an int is finite (math.isfinite would overflow on a 400-digit one); compare it exactly
        if _kind(x) == "float" and not math.isfinite(x):
            raise error(f"{component}: config key '{_short(key)}': expected a finite number, got {_short(repr(x))}")
        if bounds is not None and not bounds[0] <= x <= bounds[1]:
            raise error(
                f"{component}: config key '{_short(key)}': expected a number in "
                f"[{bounds[0]:g}, {bounds[1]:g}], got {_shown(x)}"
            )


def _shown(x: Any) -> str:
    """A number for a message: an integer too long to print says how long it is."""
    n = abs(int(x)) if _kind(x) == "int" else 0
    if n.bit_length() > 1000:  # ~300 digits; repr fails past 4300
        digits = int(n.bit_length() * math.log10(2)) + 1
        return f"an integer of {digits - (10 ** (digits - 1) > n)} digits"
    return _short(repr(x))


def merge_config(
    component: str,
    defaults: dict[str, Any],
    overrides: dict[str, Any] | None,
    error: type[ConfigError] = ConfigError,
    _prefix: str = "",
    ranges: dict[str, Range] | None = None,
) -> dict[str, Any]:
    """``defaults`` updated by ``overrides``, refusing what the component would silently
    ignore: an unknown key (one line naming the component and the known keys) or a value
    whose type differs from its default's (int accepted for float; a default of None
    accepts anything). Dict defaults merge recursively (dotted keys in messages); an empty
    dict default is an open table that its consumer checks (e.g. a model's own config).
    Numbers must be finite, and inside ``ranges[dotted key]`` where the component declares
    a range (:func:`check_range`)."""
    out = copy.deepcopy(defaults)
    if overrides is None:
        return out
    if not isinstance(overrides, dict):
        raise error(
            f"{component}: config{' key ' + repr(_prefix[:-1]) if _prefix else ''}: "
            f"expected a table, got {_short(repr(overrides))}"
        )
    for key, value in overrides.items():
        path = f"{_prefix}{key}"
        if key not in defaults:
            raise error(
                f"{component}: unknown key '{_short(str(path))}'; known keys: {', '.join(sorted(map(str, defaults)))}"
            )
        default = defaults[key]
        if default is None:
            out[key] = copy.deepcopy(value)
        elif isinstance(default, dict) and default:
            out[key] = merge_config(component, default, value, error, f"{path}.", ranges)
        else:
            _check_type(component, path, default, value, error)
            check_range(component, str(path), value, (ranges or {}).get(str(path)), error)
            out[key] = copy.deepcopy(value)
    return out


def prefixed(prefix: str, ranges: dict[str, Range]) -> dict[str, Range]:
    """The ranges of a nested table, keyed as :func:`merge_config` reports them."""
    return {f"{prefix}.{k}": r for k, r in ranges.items()}


def unranged_keys(defaults: dict[str, Any], ranges: dict[str, Range], _prefix: str = "") -> list[str]:
    """Numeric keys of ``defaults`` without a declared range (tests demand none), and
    declared ranges that name no key."""
    missing = []
    for key, default in defaults.items():
        path = f"{_prefix}{key}"
        if isinstance(default, dict) and default:
            missing += unranged_keys(default, ranges, f"{path}.")
        elif _numbers(default) and path not in ranges:
            missing.append(path)
    if not _prefix:
        known = {p for p in _paths(defaults)}
        missing += [f"{k} (no such key)" for k in ranges if k not in known]
    return missing


def _paths(defaults: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for key, default in defaults.items():
        if isinstance(default, dict) and default:
            out += _paths(default, f"{prefix}{key}.")
        else:
            out.append(f"{prefix}{key}")
    return out


def _qualified(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


class Registry(Generic[T]):
    def __init__(self, kind: str):
        self.kind = kind
        self._factories: dict[str, Callable[..., T]] = {}
        self._docs: dict[str, str] = {}

    def register(self, name: str, doc: str = "") -> Callable[[Callable[..., T]], Callable[..., T]]:
        def deco(factory: Callable[..., T]) -> Callable[..., T]:
            old = self._factories.get(name)
            # the same code registering again (a module imported twice, or reloaded) is
            # harmless; any other factory under a taken name is a clash, never silently skipped
            if old is not None and _qualified(old) != _qualified(factory):
                raise ValueError(f"{self.kind} '{name}' registered twice ({_qualified(old)} and {_qualified(factory)})")
            self._factories[name] = factory
            self._docs[name] = doc or (factory.__doc__ or "").strip().split("\n")[0]
            return factory

        return deco

    def create(self, name: str, **config: Any) -> T:
        if name not in self._factories:
            raise UnknownComponent(
                f"unknown {self.kind} '{name}': expected one of {', '.join(sorted(self._factories))}"
            )
        try:
            return self._factories[name](**config)
        except ConfigError as e:  # say which registry entry the user asked for
            raise type(e)(f"{self.kind} '{name}': {e}") from None

    def get(self, name: str) -> T:
        """The registered object itself (for registries of objects, not factories)."""
        if name not in self._factories:
            raise UnknownComponent(
                f"unknown {self.kind} '{name}': expected one of {', '.join(sorted(self._factories)) or '(none)'}"
            )
        return self._factories[name]  # type: ignore[return-value]

    def names(self) -> list[str]:
        return sorted(self._factories)

    def describe(self) -> dict[str, str]:
        return {n: self._docs[n] for n in self.names()}

    def __contains__(self, name: str) -> bool:
        return name in self._factories
