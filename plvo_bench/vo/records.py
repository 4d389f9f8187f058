"""FrameRecord files: one ``.npz`` per frame in a run dir's ``matches/`` folder.

What is stored follows the dataclass fields of :class:`~plvo_bench.vo.types.FrameRecord`:
every field is saved under its own name, encoded by its annotated type (:data:`_CODECS`).
A new field needs no edit here unless its type is new (then importing this module fails,
naming the field), and records written before it load with its dataclass default when it
is listed in :data:`_ADDED_LATER`.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_open
from ..errors import PlvoError
from .types import FrameRecord

MATCHES_DIR = "matches"


class RecordError(PlvoError):
    pass


@dataclass(frozen=True)
class _Codec:
    encode: Callable[[Any], Any]  # field value -> numpy value; None: not stored
    decode: Callable[[np.ndarray], Any]
    optional: bool = False  # a file may lack it (stored only when set): load the default


def _decode_ref(a: np.ndarray) -> int | None:
    return None if int(a) < 0 else int(a)


# Annotated type (as written in vo/types.py) -> codec. Fields are saved codec by codec in
# this order, each group in field order: the entry order of the files written so far.
_CODECS: dict[str, _Codec] = {
    "np.ndarray": _Codec(np.asarray, lambda a: a),
    "np.ndarray | None": _Codec(lambda v: None if v is None else np.asarray(v), lambda a: a, optional=True),
    "int": _Codec(np.int64, int),
    "float": _Codec(np.float64, float),
    "str": _Codec(np.str_, str),
    "dict[str, float]": _Codec(lambda v: np.str_(json.dumps(v)), lambda a: json.loads(str(a))),
    "int | None": _Codec(lambda v: np.int64(-1 if v is None else v), _decode_ref),  # -1: None
}
# fields added after the first records were written: older files lack them
_ADDED_LATER = frozenset({"ref_index", "lines3d_idx", "lines3d_cur"})


def _fields() -> list[tuple[str, _Codec]]:
    fields = dataclasses.fields(FrameRecord)
    unknown = [f"{f.name}: {f.type}" for f in fields if f.type not in _CODECS]
    if unknown:
        raise RecordError(f"FrameRecord field(s) {', '.join(unknown)}: no file encoding in vo/records.py")
    return [(f.name, codec) for codec_type, codec in _CODECS.items() for f in fields if f.type == codec_type]


_FIELDS = _fields()


def save_record(path: str | Path, rec: FrameRecord) -> None:
    data = {}
    for name, codec in _FIELDS:
        value = codec.encode(getattr(rec, name))
        if value is not None:
            data[name] = value
    with atomic_open(path, binary=True) as fh:
        np.savez_compressed(fh, **data)


def load_record(path: str | Path) -> FrameRecord:
    try:
        with np.load(path, allow_pickle=False) as z:
            kw = {}
            for name, codec in _FIELDS:
                if name in z.files:
                    kw[name] = codec.decode(z[name])
                elif not (codec.optional or name in _ADDED_LATER):
                    raise KeyError(f"{name} is not a file in the archive")
            return FrameRecord(**kw)
    except (OSError, KeyError, ValueError) as e:
        raise RecordError(f"{path}: not a frame record ({e})") from e


def save_records(run_dir: str | Path, records: list[FrameRecord]) -> None:
    """``run_dir/matches/NNNNNN.npz`` per record, after deleting the ones there: a rerun
    into the same dir must not keep frames of the old run."""
    d = Path(run_dir) / MATCHES_DIR
    for old in d.glob("*.npz") if d.is_dir() else []:
        old.unlink()
    for rec in records:
        save_record(d / f"{rec.index:06d}.npz", rec)


def load_records(run_dir: str | Path) -> list[FrameRecord]:
    d = Path(run_dir) / MATCHES_DIR
    files = sorted(d.glob("*.npz")) if d.is_dir() else []
    if not files:
        raise RecordError(f"{d}: no per-frame match files (matches/NNNNNN.npz)")
    return [load_record(f) for f in files]
