"""A command's ``--config`` / ``--set`` checked against the work it is about to do, before any.

:func:`check_config` is what every command that runs methods calls first (``run``, ``all``,
``leaderboard``, ``suite run``, ``nightly``; ``methods`` too): each ``--set`` line must
name a method the command runs and a section it reads (a typo'd method would otherwise be
silently ignored), and every method the layers define or change must pass the checks its
run would make (a typo'd key would otherwise fail in every worker, after the renders, and
read as a regression). One line naming the ``--set`` (or ``--config``), the method and the key.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from ..errors import PlvoError, _short
from ..settings import SetLine
from .methods import MethodError, MethodsConfig, MethodSpec
from .peers import peer_of
from .pipeline import check_method

Runs = Mapping[str, Iterable[str]]  # method -> the modes it runs in (empty: its own mode)


def check_config(config: MethodsConfig, runs: Runs | Iterable[str] | None, reads: Iterable[str] = ("methods",)) -> None:
    """Refuse, in one line, a ``--set`` the work would not use and a method setting its run
    would refuse. ``runs``: the methods the command runs, with their modes (None: any, as
    for ``methods``, which lists them); ``reads``: the config sections it reads."""
    runs = None if runs is None else ({m: () for m in runs} if not isinstance(runs, Mapping) else dict(runs))
    reads = tuple(reads)
    for line in config.sets:
        _check_used(config, line, runs, reads)
    for name in sorted(config.methods if runs is None else runs):
        spec = config.spec(name)
        if config.changed(name):
            _check_spec(config, spec)
        for mode in (runs or {}).get(name, ()):
            if not spec.external:
                _attributed(config, spec.name, spec.check_mode, mode)


def _check_used(config: MethodsConfig, line: SetLine, runs: dict | None, reads: tuple[str, ...]) -> None:
    where = f"--set {_short(line.given)}"
    section = line.path[0]
    if section not in reads:
        raise MethodError(f"{where}: this command does not read [{section}] (it reads {', '.join(reads)})")
    name = line.path[2] if section == "leaderboard" else line.path[1]
    try:
        config.spec(name)
    except MethodError as e:
        raise MethodError(f"{where}: {e}") from None
    if runs is not None and name not in runs:
        raise MethodError(
            f"{where}: method '{name}' is not run by this command (it runs {', '.join(sorted(runs)) or 'nothing'})"
        )


def _check_spec(config: MethodsConfig, spec: MethodSpec) -> None:
    peer = peer_of(spec) if spec.external else None
    if peer is not None:
        _attributed(config, spec.name, peer.check_conf, f"method '{spec.name}' conf", spec.conf)
    else:
        _attributed(config, spec.name, check_method, spec)


def _attributed(config: MethodsConfig, name: str, check, *args) -> None:
    """Run ``check``; its error names the layers that set method ``name`` (the --set lines
    aimed at it, else --config)."""
    try:
        check(*args)
    except PlvoError as e:  # a component's ConfigError, an unknown runner, a module that does not import
        where = _sources(config, name)
        raise MethodError(f"{where}: {e}" if where else str(e)) from None


def _sources(config: MethodsConfig, name: str) -> str:
    sets = [f"--set {_short(s.given)}" for s in config.sets if s.path[1 if s.path[0] != "leaderboard" else 2] == name]
    config_files = [s for s in config.sources if s.startswith("--config ")]
    return ", ".join(sets or config_files)
