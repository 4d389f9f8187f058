"""Run one VO method on one sequence and write a self-contained RUN_DIR; re-evaluate it.

RUN_DIR layout (every file written atomically: a hidden temporary name, then ``os.replace``)::

    run.json          what was run: method, mode, mask, sequence (its folder relative to
                      RUN_DIR), sequence_name, condition, config, fingerprint
    trajectory.tum    estimated T_world_left, TUM 't x y z qx qy qz qw'
    trajectory.kitti  the same poses, KITTI 3x4 rows
    gt.tum            GT T_world_left at the same timestamps
    metrics.json      ATE/RPE, matching totals, tracking, timings, FPS, versions (+ run.json)
    frames.csv        one row per frame: D/M, precision/recall, inliers, timings, status, APE
    ape.csv           APE time series (t, error_m)
    matches/NNNNNN.npz  the FrameRecord of frame NNNNNN (keypoints, segments, matches, ...)

``eval_run`` recomputes metrics.json / frames.csv / ape.csv from the saved files and the
sequence (for the GT depth, poses and 2D lines), so metrics can change without rerunning VO.

Nothing in RUN_DIR names an absolute place: the sequence is recorded relative to RUN_DIR
(a tree holding both can move), and the fingerprint hashes what the sequence *is*
(:mod:`plvo_bench.dataset.identity`), never where it lies, so a copied cache and its copied
runs are accepted as they are.
The evaluation itself is library code (:mod:`plvo_bench.eval.run_eval`, per frame
:mod:`plvo_bench.eval.frames`), the records' file format :mod:`plvo_bench.vo.records`; this
module checks the inputs, writes the files and holds the CLI.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import re
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..atomic import jsonable, write_json
from ..dataset import formats
from ..dataset.identity import manifest_fingerprint
from ..dataset.reader import Sequence, open_sequence, verify_sequence
from ..errors import PlvoError
from ..eval import trajectory as tr
from ..eval.frames import ref_index
from ..eval.run_eval import evaluate_records, write_ape_csv, write_frames_csv
from ..fingerprint import fingerprint, package_version
from ..paths import ensure_under, project_out, recorded_path, relative_path
from ..provenance import package_versions
from ..scenario import ALL_KINDS
from ..vo.methods import MODES, MethodError, MethodsConfig, MethodSpec, find_method, list_methods
from ..vo.peers import peer_of
from ..vo.pipeline import MASKS, run_vo
from ..vo.records import load_records, save_records
from ..vo.types import FrameRecord, VOResult
from ..vo.validate import check_config

SCHEMA = 1
# versions recorded in metrics.json (those installed)
PACKAGES = ("plvo-bench", "numpy", "scipy", "opencv-contrib-python-headless", "evo", "torch", "mitsuba", "matplotlib")
DEFAULT_OUT = project_out("runs")  # the project's out/, not the cwd's (plvo_bench.paths.project_root)
log = logging.getLogger(__name__)


class RunError(PlvoError):
    pass


# ----------------------------------------------------------------------------- json / trajectories


def read_json(path: Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise RunError(f"{p}: missing (expected a JSON file written by 'plvo-bench run')")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise RunError(f"{p}: not valid JSON ({e})") from e


def _write_trajectory(path: Path, kind: str, ts: np.ndarray, poses: np.ndarray) -> None:
    """TUM / KITTI through the dataset layer's (atomic, round-trip exact) writers."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if kind == "tum":
        formats.write_tum(path, ts, poses)
    else:
        formats.write_kitti(path, poses)


# ----------------------------------------------------------------------------- sequence


def _manifest(seq: Any) -> dict | None:
    try:
        man = getattr(seq, "manifest", None)
    except (PlvoError, OSError):  # a sequence without a readable manifest: use the dir name
        return None
    return man if isinstance(man, dict) else None


def condition_of(sequence_dir: str | Path, seq: Any = None) -> str:
    """Condition name: the sequence manifest's ``condition`` if any, else a known condition
    kind found in the directory name (``..._fog``), else the directory name itself."""
    p = Path(sequence_dir)
    cands: list[Any] = [getattr(seq, "condition", None)]
    man = _manifest(seq)
    if man is not None:
        cands.append(man.get("condition"))
    for name in ("manifest.json", "sequence.json"):
        f = p / name
        if f.is_file():
            try:
                cands.append(json.loads(f.read_text(encoding="utf-8")).get("condition"))
            except (ValueError, AttributeError, OSError):  # garbage: fall back to the dir name
                pass
    for c in cands:
        if isinstance(c, dict):
            c = c.get("name") or c.get("kind")
        if isinstance(c, str) and c:
            return c
    if p.name.lower() in ALL_KINDS:  # 'night_unlit' is a kind, not 'night' + 'unlit'
        return p.name.lower()
    tokens = re.split(r"[^a-z0-9]+", p.name.lower())
    for kind in sorted(ALL_KINDS, key=len, reverse=True):
        if kind in tokens:
            return kind
    return p.name


# ----------------------------------------------------------------------------- checks before work


def check_sequence(seq: Any, path: str | Path, verify: bool = True) -> None:
    """A VO run needs at least 2 frames; ``verify`` also checks every checksum and the
    manifest of an on-disk sequence (cached, see ``dataset.reader.verify_sequence``).
    In-memory sources (synthetic drives, test fakes) have nothing to verify."""
    n = len(seq)
    if n < 2:
        raise RunError(f"{path}: the sequence has {n} frame(s); a VO run needs at least 2")
    if verify and isinstance(seq, Sequence):
        t0 = time.perf_counter()
        k = verify_sequence(seq)
        log.debug("%s: %d files verified in %.2f s", path, k, time.perf_counter() - t0)


def _check_records_fit(run_dir: Path, records: list[FrameRecord], sequence: Any) -> None:
    if sequence is None:
        return
    top = max(max(r.index, ref_index(r)) for r in records)
    if top >= len(sequence):
        raise RunError(
            f"{run_dir}: the run has frames up to {top} but its sequence has only "
            f"{len(sequence)} frames (re-rendered shorter?); rerun the method on it"
        )


def _sequence_fingerprint(seq: Any) -> str:
    """What the sequence is, wherever it lies: its manifest's identity (scenario content,
    condition and file checksums: :func:`plvo_bench.dataset.identity.manifest_identity`),
    or, for a source without a manifest, its timestamps and GT poses."""
    man = _manifest(seq)
    if man is not None:
        return manifest_fingerprint(man)
    return fingerprint(
        {"timestamps": np.asarray(seq.timestamps, np.float64), "poses_left": np.asarray(seq.poses_left, np.float64)}
    )


@functools.lru_cache(maxsize=64)
def _file_sha256(path: str, size: int, mtime_ns: int) -> str:  # size and mtime: a changed file is hashed anew
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _located(config: Any) -> Any:
    """``config`` with each existing file named by a ``*_path`` key (a suite's ORB-SLAM3
    vocabulary) replaced by its name and sha256: the run depends on the file's content,
    and the same cache at another root passes another absolute path."""
    if not isinstance(config, dict):
        return config
    out = {}
    for k, v in config.items():
        if isinstance(k, str) and k.endswith("_path") and isinstance(v, (str, os.PathLike)) and Path(v).is_file():
            st = Path(v).stat()
            out[k] = {"file": Path(v).name, "sha256": _file_sha256(str(Path(v).resolve()), st.st_size, st.st_mtime_ns)}
        else:
            out[k] = _located(v)
    return out


def _method_fingerprint(method: str | MethodSpec, mode: str, mask: str, config: dict | None) -> str:
    try:
        spec: dict = find_method(method).to_dict()
    except MethodError:  # caller-supplied runners of unregistered names: the name is all we know
        spec = {"name": method}
    # config may hold arbitrary objects: hash their JSON form, repr for the rest
    plain = json.loads(json.dumps(jsonable(_located(config or {})), default=repr))
    return fingerprint({"spec": spec, "mode": mode, "mask": mask, "config": plain})


def run_fingerprint(seq: Any, method: str | MethodSpec, mode: str, mask: str, config: dict | None = None) -> dict:
    """{"value": hash of the parts, "parts": {sequence, method, version}} of one run."""
    parts = {
        "sequence": _sequence_fingerprint(seq),
        "method": _method_fingerprint(method, mode, mask, config),
        "version": package_version(),
    }
    return {"value": fingerprint(parts), "parts": parts}


def _stored_fingerprint(run_json: Path) -> dict:
    fp = read_json(run_json).get("fingerprint")
    return fp if isinstance(fp, dict) else {}


def check_resume(
    run_dir: str | Path, fp: dict, force: bool = False, method: str | None = None, sequence: str | None = None
) -> None:
    """Refuse to reuse RUN_DIR unless it is empty, absent, or holds a run of the same method
    (``method``; None: any) on the same sequence (``sequence``, its name; None: any). Another
    configuration of that run (mode, mask, settings, the sequence's files) is refused unless
    ``force``; anything else -- a folder that is no run folder, a run of another method or
    sequence -- always: writing a run into it would mix two runs' files, or scatter one among
    someone's files."""
    rd = Path(run_dir)
    f = rd / "run.json"
    if not f.is_file():
        if rd.is_dir() and any(rd.iterdir()):
            raise RunError(f"{rd}: --out is a folder that holds other files, not a run; use an empty or new folder")
        return
    meta = read_json(f)
    old = _stored_fingerprint(f)
    other = [
        f"{what} '{meta.get(key)}'"
        for what, key, mine in (("method", "method", method), ("sequence", "sequence_name", sequence))
        if mine is not None and meta.get(key) not in (None, mine)  # None: an older run.json, judged below
    ]
    if other:
        raise RunError(
            f"{rd}: --out holds a run of {' on '.join(other)}; use an empty or new folder "
            "(--force does not mix two runs)"
        )
    if force:
        return
    if old.get("value") == fp["value"]:
        return
    before = old.get("parts") if isinstance(old.get("parts"), dict) else {}
    changed = [k for k in fp["parts"] if before.get(k) != fp["parts"][k]] if before else []
    why = (
        f"its {', '.join(changed)} changed"
        if changed
        else "it has no config fingerprint (written by an older plvo-bench)"
    )
    raise RunError(
        f"{run_dir}: holds a run of another configuration ({why}); use --force to overwrite it, or another --out"
    )


def _check_same_sequence(run_dir: Path, meta: dict, sequence: Any) -> None:
    old = (meta.get("fingerprint") or {}).get("parts", {}) if isinstance(meta.get("fingerprint"), dict) else {}
    if "sequence" in old and old["sequence"] != _sequence_fingerprint(sequence):
        raise RunError(
            f"{run_dir}: the sequence {meta.get('sequence')} changed since this run was made "
            "(another scenario, condition or files); rerun the method, or use --force to "
            "evaluate the old run against it anyway"
        )


def _finish(run_dir: Path, meta: dict, records, sequence, align: str, progress: bool) -> dict:
    gt = tr.read_tum(run_dir / "gt.tum")
    est = tr.read_tum(run_dir / "trajectory.tum")
    exposed = (meta.get("config") or {}).get("matches_exposed", True) is not False
    ev = evaluate_records(records, gt, est, sequence, align, progress, matches_exposed=exposed)
    full = {"schema": SCHEMA, **meta, **ev.metrics, "versions": package_versions(PACKAGES, installed_only=True)}
    write_frames_csv(run_dir / "frames.csv", ev.frames)
    write_ape_csv(run_dir / "ape.csv", ev.ape)
    write_json(run_dir / "metrics.json", full, finite=True)
    return jsonable(full)


def write_run(
    result: VOResult,
    sequence: Any,
    sequence_dir: str | Path,
    out: str | Path,
    wall_s: float | None = None,
    align: str = "none",
    progress: bool = True,
    fingerprint: dict | None = None,
) -> Path:
    """Write RUN_DIR for a finished VO run and evaluate it."""
    run_dir = Path(out)
    run_dir.mkdir(parents=True, exist_ok=True)
    seq_dir = Path(sequence_dir).resolve()
    ts = np.asarray(result.timestamps, np.float64)
    est = np.asarray(result.T_world_left, np.float64)
    gt_ts = np.asarray(sequence.timestamps, np.float64)
    gt_poses = np.asarray(sequence.poses_left, np.float64)
    if len(est) != len(ts):
        raise RunError(f"VO result has {len(est)} poses but {len(ts)} timestamps")
    meta = {
        "method": result.method,
        "mode": result.mode,
        "mask": result.mask,
        "sequence": relative_path(seq_dir, run_dir),
        "sequence_name": sequence_name(seq_dir, sequence),
        "condition": condition_of(seq_dir, sequence),
        "align": align,
        "n_frames": int(len(ts)),
        "vo_wall_s": wall_s,
        "config": result.config,
    }
    if fingerprint is not None:
        meta["fingerprint"] = fingerprint
    write_json(run_dir / "run.json", meta, finite=True)
    _write_trajectory(run_dir / "trajectory.tum", "tum", ts, est)
    _write_trajectory(run_dir / "trajectory.kitti", "kitti", ts, est)
    _write_trajectory(run_dir / "gt.tum", "tum", gt_ts, gt_poses)
    save_records(run_dir, result.records)
    _finish(run_dir, meta, result.records, sequence, align, progress)
    return run_dir


def _check_run_args(method: str | MethodSpec, mode: str, mask: str, registry: bool = True) -> None:
    if mode not in MODES:
        raise RunError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    if mask not in MASKS:
        raise RunError(f"mask: expected one of {', '.join(MASKS)}, got {mask!r}")
    if isinstance(method, MethodSpec):
        return
    if not isinstance(method, str) or not method:
        raise RunError(f"method: expected a method name, got {method!r}")
    if not registry:  # a caller-supplied runner knows its own methods
        return
    names = list_methods()
    if method not in names:
        raise RunError(f"method: unknown method {method!r}; expected one of {', '.join(sorted(names))}")


def sequence_name(sequence_dir: str | Path, seq: Any = None) -> str:
    """'<sequence>/<condition>' for the dataset layout <root>/<sequence>/<condition>/."""
    p = Path(sequence_dir).resolve()
    man = _manifest(seq)
    name = man.get("sequence") if man is not None else None
    return f"{name or p.parent.name}/{p.name}"


def run_dir_name(method: str, mode: str, mask: str) -> str:
    """The folder name of a run of (method, mode, mask), '+' made '-' (shell and URL safe)."""
    return f"{method.replace('+', '-')}__{mode}__mask-{mask}"


def default_run_dir(sequence_dir: str | Path, method: str, mode: str, mask: str) -> Path:
    slug = sequence_name(sequence_dir).replace("/", "__").replace("+", "-")
    rd = DEFAULT_OUT / f"{slug}__{run_dir_name(method, mode, mask)}"
    ensure_under(DEFAULT_OUT, rd, "default run folder")  # the slug comes from a manifest
    return rd


def external_runner(method: str | MethodSpec) -> Callable[..., VOResult] | None:
    """The run function of an external peer (the registered peer its method entry's
    ``runner`` names, e.g. ORB-SLAM3 in ``plvo_bench/methods/peers.toml``); None for
    VO-pipeline methods and unknown names."""
    try:
        spec = find_method(method)
    except MethodError:  # unknown here: _check_run_args names the known ones
        return None
    peer = peer_of(spec)
    return None if peer is None else peer.run


def run_method(
    method: str | MethodSpec,
    sequence_dir: str | Path,
    mode: str = "both",
    mask: str = "none",
    out: str | Path | None = None,
    config: dict | None = None,
    *,
    methods: MethodsConfig | None = None,
    runner: Callable[..., VOResult] | None = None,
    align: str = "none",
    progress: bool = True,
    verify: bool = True,
    force: bool = False,
) -> Path:
    """Run ``method`` on the sequence, write RUN_DIR (see module doc) and return its path.

    ``method``: a name, resolved through ``methods`` (a ``--config`` / ``--set``
    :class:`MethodsConfig`, checked against this run before any work, see
    :func:`plvo_bench.vo.validate.check_config`) or the registry; or a :class:`MethodSpec`
    (what suite and nightly workers get, checked by their command). ``runner`` defaults to
    the method's own for an external peer (:func:`external_runner`), else
    ``plvo_bench.vo.run_vo`` (same signature; both get the MethodSpec, a caller-supplied
    runner the name). Before the VO starts the sequence is checked (``verify``: checksums
    too, see :func:`check_sequence`) and an existing RUN_DIR of another configuration is
    refused unless ``force``."""
    if methods is not None and isinstance(method, str):
        _check_run_args(method, mode, mask, registry=False)
        method = methods.spec(method)
        check_config(methods, {method.name: (mode,)})
    name = method.name if isinstance(method, MethodSpec) else method
    target: str | MethodSpec = name
    if runner is None:
        _check_run_args(method, mode, mask)
        target = find_method(method)
        peer = peer_of(target)
        runner = run_vo if peer is None else peer.run
    else:
        _check_run_args(method, mode, mask, registry=False)
    run: Callable[..., VOResult] = runner
    seq = open_sequence(sequence_dir)
    check_sequence(seq, sequence_dir, verify)
    run_dir = Path(out) if out is not None else default_run_dir(sequence_dir, name, mode, mask)
    fp = run_fingerprint(seq, method, mode, mask, config)
    check_resume(run_dir, fp, force, name, sequence_name(sequence_dir, seq))
    t0 = time.perf_counter()
    try:
        result = run(seq, target, mode, mask, config=config, progress=progress)
    except KeyError as e:  # registries that raise KeyError still give one clear line
        raise RunError(f"method {name!r}: {e}") from e
    wall = time.perf_counter() - t0
    return write_run(result, seq, sequence_dir, run_dir, wall_s=wall, align=align, progress=progress, fingerprint=fp)


def sequence_dir_of(run_dir: str | Path, meta: dict) -> Path:
    """The sequence folder a run's run.json / metrics.json (``meta``) records."""
    return recorded_path(meta["sequence"], run_dir)


def eval_run(
    run_dir: str | Path,
    sequence: Any = None,
    align: str | None = None,
    progress: bool = True,
    verify: bool = True,
    force: bool = False,
) -> dict:
    """Recompute metrics from RUN_DIR's files (+ the sequence named in run.json) and
    rewrite metrics.json, frames.csv and ape.csv. Returns the metrics dict.

    The sequence is checked first (``verify``: checksums too); one that no longer is the
    sequence the run was made on (another fingerprint) is refused unless ``force``."""
    d = Path(run_dir)
    if not d.is_dir():
        raise RunError(f"{d}: run directory not found")
    meta = read_json(d / "run.json")
    for key in ("method", "mode", "mask", "sequence"):
        if key not in meta:
            raise RunError(f"{d / 'run.json'}: key '{key}' missing")
    records = load_records(d)
    if sequence is None:
        seq_dir = sequence_dir_of(d, meta)
        sequence = open_sequence(seq_dir)
        check_sequence(sequence, seq_dir, verify)
    _check_records_fit(d, records, sequence)
    if not force:
        _check_same_sequence(d, meta, sequence)
    if align is not None:
        meta["align"] = align
    return _finish(d, meta, records, sequence, meta.get("align", "none"), progress)


# ----------------------------------------------------------------------------- CLI
