"""External peers: whole VO systems with their own code (ORB-SLAM3), registered by name.

A method entry with ``runner = "NAME"`` (``plvo_bench/methods/peers.toml``) is run by the
:class:`ExternalPeer` registered here as NAME, not by the VO pipeline. The peer is an
object, not a ``"module:function"`` string, so nothing imports code named in a data file:
the module that defines a peer registers it when it is imported (the built-in ORB-SLAM3
glue, :mod:`plvo_bench.vo.orbslam3_runner`, by :mod:`plvo_bench.vo` itself; another one by
a method's ``modules``, as learned components register).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..registry import Registry, UnknownComponent
from .methods import MethodError, MethodSpec, get_method
from .types import VOResult


@dataclass(frozen=True)
class ExternalPeer:
    """What an external peer provides.

    ``run(sequence, spec, mode, mask, config=None, progress=True) -> VOResult`` runs it
    (``spec``: the method entry, whose ``conf`` holds the peer's settings; ``config``: the
    run's own additions); ``check_conf(where, conf)`` refuses a setting it does not have (one
    line naming ``where`` and the key) before any work; ``report_note(run)`` is the note a
    report carries for its runs, or None."""

    run: Callable[..., VOResult]
    check_conf: Callable[[str, dict], Any]
    report_note: Callable[[dict], str | None] | None = None
    uses_orb_vocab: bool = False  # takes the suite's ORB vocabulary as 'vocab_path' (ORB-SLAM3)


EXTERNAL_RUNNERS: Registry[ExternalPeer] = Registry("external runner")


def peer_of(spec: MethodSpec) -> ExternalPeer | None:
    """The peer that runs ``spec`` (its ``modules`` imported first: they may register it);
    None for a method the VO pipeline runs."""
    if spec.runner is None:
        return None
    get_method(spec)
    try:
        return EXTERNAL_RUNNERS.get(spec.runner)
    except UnknownComponent as e:
        raise MethodError(f"method '{spec.name}': key 'runner': {e}") from None
