"""A small name -> factory registry (glue-factory style): components are swapped by name."""
from __future__ import annotations

from typing import Any, Callable, Generic, TypeVar

from .errors import PlvoError

T = TypeVar("T")


class UnknownComponent(PlvoError):
    pass


class Registry(Generic[T]):
    def __init__(self, kind: str):
        self.kind = kind
        self._factories: dict[str, Callable[..., T]] = {}
        self._docs: dict[str, str] = {}

    def register(self, name: str, doc: str = "") -> Callable[[Callable[..., T]], Callable[..., T]]:
        def deco(factory: Callable[..., T]) -> Callable[..., T]:
            if name in self._factories:
                raise ValueError(f"{self.kind} '{name}' registered twice")
            self._factories[name] = factory
            self._docs[name] = doc or (factory.__doc__ or "").strip().split("\n")[0]
            return factory
        return deco

    def create(self, name: str, **config: Any) -> T:
        if name not in self._factories:
            raise UnknownComponent(
                f"unknown {self.kind} '{name}': expected one of {', '.join(sorted(self._factories))}")
        return self._factories[name](**config)

    def names(self) -> list[str]:
        return sorted(self._factories)

    def describe(self) -> dict[str, str]:
        return {n: self._docs[n] for n in self.names()}

    def __contains__(self, name: str) -> bool:
        return name in self._factories
