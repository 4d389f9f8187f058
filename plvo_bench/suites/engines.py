"""Execution engines for suite work units: a local pool of spawned processes, or Ray.

A work unit is a small picklable record; its worker function returns a small dict record.
Outputs (frames, run folders) go to the shared filesystem, never through the engine. Units
are idempotent (a render unit skips frames whose files exist, a run unit skips a finished
run), so an engine may run a unit again after a worker died.

Mitsuba/drjit start an LLVM thread pool that is not fork-safe, so local workers are
*spawned*, never forked; every unit imports Mitsuba and sets the variant on the worker's
main thread (Ray runs tasks on the worker process's main thread too). A local worker dies
with its driver (:func:`_die_with_driver`).
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Callable, Iterable

from ..errors import PlvoError

Tick = Callable[[int], None]  # progress callback: units finished so far
log = logging.getLogger(__name__)

ENGINES = ("local", "ray")
POLL_S = 1.0  # how often the driver refreshes progress while units run


class EngineError(PlvoError):
    pass


@dataclass
class EngineConfig:
    engine: str = "local"
    workers: int | None = None  # default: one per core (local) / the cluster's CPUs (ray)
    address: str | None = None  # ray only: an existing cluster; None starts a local instance
    retries: int = 2  # times a unit may be run again after its worker died
    cpus_per_unit: int = 1  # ray: CPUs requested per task
    gpus_per_unit: float = 0.0  # ray: GPUs requested per task (one render per GPU: 1)
    # drjit threads per render unit; None: the cores shared out (local: cores / workers,
    # ray: cpus_per_unit). 1 makes every worker single-threaded, which isolates the
    # engine's own scaling from Mitsuba's threads (the engine bench's "-1t" rows).
    threads: int | None = None

    def worker_count(self) -> int:
        return self.workers or os.cpu_count() or 1


def unit_failure(label: str, e: BaseException) -> dict:
    """A unit's failure as a record: project errors hold several init args and do not unpickle."""
    return {
        "unit": label,
        "ok": False,
        "error": f"{type(e).__name__}: {e}",
        "traceback": "".join(traceback.format_exception(e))[-4000:],
    }


# ----------------------------------------------------------------------------- local

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _watch_driver(driver_pid: int) -> None:
    while True:
        time.sleep(POLL_S)
        if os.getppid() != driver_pid:
            os._exit(1)


def _die_with_driver(driver_pid: int) -> None:
    """Worker initializer. A worker whose driver was killed would otherwise finish its unit
    (minutes of rendering) with nobody to collect it, and a rerun's workers would render
    the same frames beside it (seen: a killed `suite render` left a worker rendering for
    14 minutes). On Linux the kernel sends SIGTERM when the driver dies (prctl); a watcher
    thread covers other systems and a driver that died before the prctl took effect."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
        except (OSError, AttributeError):
            pass
    if os.getppid() != driver_pid:
        os._exit(1)
    threading.Thread(target=_watch_driver, args=(driver_pid,), daemon=True, name="driver-watch").start()


def _run_local(fn: Callable[[Any], dict], units: list, cfg: EngineConfig, tick: Tick) -> list[dict]:
    """Process pool of spawned workers; a dead worker breaks the pool, so the units that
    did not finish run again in a fresh pool (at most ``retries`` times)."""
    ctx = multiprocessing.get_context("spawn")
    pending = list(range(len(units)))
    records: dict[int, dict] = {}
    for attempt in range(cfg.retries + 1):
        broken = _local_round(fn, units, pending, records, cfg, ctx, tick)
        pending = [i for i in pending if i not in records]
        if not pending:
            break
        if not broken:
            raise EngineError(f"local engine: {len(pending)} units returned nothing")
        log.warning(
            "a worker died: %d unfinished units run again (retry %d of %d)", len(pending), attempt + 1, cfg.retries
        )
    if pending:
        raise EngineError(
            f"local engine: workers died {cfg.retries + 1} times; unfinished: "
            f"{', '.join(_label(units[i]) for i in pending[:5])}"
        )
    return [records[i] for i in range(len(units))]


def _local_round(fn, units, pending, records, cfg, ctx, tick) -> bool:
    broken = False
    with ProcessPoolExecutor(
        max_workers=min(cfg.worker_count(), len(pending)),
        mp_context=ctx,
        initializer=_die_with_driver,
        initargs=(os.getpid(),),
    ) as pool:
        futures: dict[Future, int] = {pool.submit(fn, units[i]): i for i in pending}
        waiting = set(futures)
        while waiting:
            done, waiting = wait(waiting, timeout=POLL_S, return_when=FIRST_COMPLETED)
            for f in done:
                try:
                    records[futures[f]] = f.result()
                except BrokenProcessPool:
                    broken = True
            tick(len(records))
    return broken


def _label(unit: Any) -> str:
    return getattr(unit, "label", repr(unit))


# ----------------------------------------------------------------------------- ray


def _ray():
    try:
        import ray
    except ImportError:
        raise EngineError("--engine ray: Ray is not installed (pip install 'plvo-bench[ray]')") from None
    return ray


def _ray_init(ray, cfg: EngineConfig) -> bool:
    """Join ``address`` or start a local instance with ``workers`` CPUs; True if we started it."""
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
    if cfg.address:
        ray.init(address=cfg.address, **kw)
    else:
        # A small object store: results are small records, frames go to the filesystem.
        ray.init(num_cpus=cfg.worker_count(), object_store_memory=100 * 2**20, **kw)
    return True


def _run_ray(fn: Callable[[Any], dict], units: list, cfg: EngineConfig, tick: Tick) -> list[dict]:
    ray = _ray()
    started = _ray_init(ray, cfg)
    try:
        remote = ray.remote(num_cpus=cfg.cpus_per_unit, num_gpus=cfg.gpus_per_unit, max_retries=cfg.retries)(
            fn
        )  # retried by Ray when a worker dies
        refs = [remote.remote(u) for u in units]
        index = {r: i for i, r in enumerate(refs)}
        records: dict[int, dict] = {}
        waiting = list(refs)
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1, timeout=POLL_S)
            for r in done:
                try:
                    records[index[r]] = ray.get(r)
                except ray.exceptions.RayError as e:  # worker died more than max_retries times
                    raise EngineError(f"ray engine: unit {_label(units[index[r]])} failed: {e}") from None
            tick(len(records))
        return [records[i] for i in range(len(units))]
    finally:
        if started:
            ray.shutdown()


def run_units(
    fn: Callable[[Any], dict], units: Iterable, cfg: EngineConfig, tick: Tick = lambda done: None
) -> list[dict]:
    """Run ``fn(unit)`` for every unit on the chosen engine; records in unit order.
    ``tick(done)`` is called about every second on the driver with the number of units
    finished so far (progress bars)."""
    units = list(units)
    if not units:
        return []
    if cfg.engine not in ENGINES:
        raise EngineError(f"--engine: expected one of {', '.join(ENGINES)}, got {cfg.engine!r}")
    if cfg.engine == "local" and cfg.address:
        raise EngineError("--address: only with --engine ray")
    t0 = time.perf_counter()
    out = (_run_local if cfg.engine == "local" else _run_ray)(fn, units, cfg, tick)
    log.info("%s engine: %d units in %.1f s", cfg.engine, len(units), time.perf_counter() - t0)
    return out
