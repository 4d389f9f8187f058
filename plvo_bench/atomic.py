"""Atomic file writes: a killed job never leaves a half-written file under a final name."""

from __future__ import annotations

import fcntl
import json
import logging
import math
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it over ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        # mkstemp creates 0600 files; give the result the mode a plain open() would have.
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except OSError as e:
        _remove(tmp)
        if e.filename is None or str(e.filename) == tmp:  # a full disk names the file meant, not the temporary
            raise OSError(e.errno, e.strerror or str(e), str(path)) from e
        raise
    except BaseException:
        _remove(tmp)
        raise


def _remove(tmp: str) -> None:
    if os.path.exists(tmp):
        os.unlink(tmp)


@contextmanager
def locked(lock_file: str | Path, *, shared: bool = False, what: str = "") -> Iterator[None]:
    """Hold an advisory lock on ``lock_file`` (created if absent) while the block runs; wait,
    saying so once, while another process holds it. Exclusive by default; ``shared`` holders
    exclude only exclusive ones. The kernel drops the lock when its holder dies, so a killed
    job never leaves a folder locked."""
    lock_file = Path(lock_file)
    lock_file.parent.mkdir(parents=True, exist_ok=True)
    mode = fcntl.LOCK_SH if shared else fcntl.LOCK_EX
    with open(lock_file, "a") as fh:
        try:
            fcntl.flock(fh, mode | fcntl.LOCK_NB)
        except BlockingIOError:
            logging.getLogger(__name__).info("waiting: another process is writing %s", what or lock_file)
            fcntl.flock(fh, mode)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def write_text(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


@contextmanager
def atomic_open(path: str | Path, binary: bool = False) -> Iterator[IO]:
    """``open(path, "w")`` (newline="", as csv wants) or ``"wb"`` through :func:`atomic_path`:
    the file is closed before it is renamed over ``path``."""
    with atomic_path(path) as tmp, open(tmp, "wb" if binary else "w", newline=None if binary else "") as fh:
        yield fh


def write_json(path: str | Path, obj: object, *, sort_keys: bool = False, finite: bool = False) -> None:
    """Indented JSON and a final newline; numpy values and paths become plain JSON.
    ``sort_keys`` for files whose bytes are checksummed (dataset files); ``finite`` writes
    NaN / inf as null (JSON has no NaN; without it Python's ``NaN`` literal is written)."""
    data = jsonable(obj) if finite else obj
    write_text(path, json.dumps(data, indent=2, sort_keys=sort_keys, default=_json_default) + "\n")


def jsonable(o: Any) -> Any:
    """``o`` as plain JSON values: numpy scalars / arrays and paths converted, dict keys
    made strings, non-finite float scalars None."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return o.tolist()  # as written since schema 1: NaN inside an array stays NaN
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, Path):
        return str(o)
    return o


def _json_default(o: object) -> object:
    if isinstance(o, np.generic):  # numpy scalars: int, float, bool, str
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
