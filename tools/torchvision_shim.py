"""Let PyPI's torchvision import beside a CPU-only torch (for code that needs only its Python parts).

PyPI's torchvision wheel is built against the CUDA torch build: beside ``torch==2.13.0+cpu`` its
``_C`` extension fails to load (``OSError``), torchvision carries on without its C++ ops, and then
dies at import in ``torchvision/_meta_registrations.py``: ``register_fake("torchvision::nms")``
needs the operator's schema, which only ``_C`` would have declared (``RuntimeError: operator
torchvision::nms does not exist``; the same for ``qnms``). :func:`install` declares those two
schemas through :mod:`torch.library` first, so the import goes through. SOLD2's dataset and
training code use ``torchvision.transforms`` only (``batched_nms`` is imported by its
``model/metrics.py`` but never called), which needs no C++ op.

Calling an op still fails, clearly: ``torchvision.ops.nms`` raises torchvision's own "Couldn't load
custom C++ ops" (its ``_has_ops()`` stays False), and ``torch.ops.torchvision.nms`` called directly
raises :class:`ShimOpError` naming this shim. When torchvision's ``_C`` *does* load (a matching
build), :func:`install` does nothing: declaring the schemas first would make ``_C``'s own
registration fail.

Standalone (imports torch only), so it also runs in a SOLD2 venv that lacks plvo-bench:

    python tools/torchvision_shim.py -m sold2.experiment --mode train ...   # shim, then the module
    python tools/torchvision_shim.py SCRIPT.py ARGS...                      # shim, then the script
"""

from __future__ import annotations

import importlib.util
import os
import runpy
import sys
from pathlib import Path

# (name, schema) of the operators torchvision's _meta_registrations.py looks up at import
SCHEMAS = (
    ("nms", "nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor"),
    ("qnms", "qnms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor"),
)

_LIBS: list = []  # torch.library.Library objects must stay alive, or their definitions are dropped
_DONE: list[str] = []  # what the first install() did


class ShimOpError(RuntimeError):
    """A torchvision C++ op was called while only its schema (this shim) is registered."""


def _extension_path() -> Path | None:
    """torchvision's ``_C`` library, found without importing torchvision (None if not installed)."""
    spec = importlib.util.find_spec("torchvision")
    if spec is None or not spec.submodule_search_locations:
        return None
    for folder in spec.submodule_search_locations:
        hits = sorted(Path(folder).glob("_C*.so")) + sorted(Path(folder).glob("_C*.pyd"))
        if hits:
            return hits[0]
    return None


def _has_op(name: str) -> bool:
    import torch

    try:
        getattr(torch.ops.torchvision, name)
    except (AttributeError, RuntimeError):
        return False
    return True


def _raise(name: str):
    def kernel(*args, **kwargs):
        raise ShimOpError(
            f"torchvision::{name} is only declared (tools/torchvision_shim.py): this torchvision's C++ ops "
            "do not load beside this torch build; install a matching torch/torchvision pair to run it"
        )

    return kernel


def install() -> str:
    """Declare the missing schemas when needed; returns what was done, for the record:
    ``"not needed"`` (ops present or torchvision absent) or ``"declared nms, qnms"``.
    Call it before the first ``import torchvision``; later calls return the first one's answer."""

    if _DONE:
        return _DONE[0]  # the first call's answer: a later call would see its own schemas
    _DONE.append(_install())
    return _DONE[0]


def _install() -> str:
    import torch

    if all(_has_op(n) for n, _ in SCHEMAS):
        return "not needed (torchvision ops present)"
    lib_path = _extension_path()
    if lib_path is None:
        return "not needed (torchvision not installed)"
    try:
        torch.ops.load_library(str(lib_path))  # what torchvision.extension would do
        if all(_has_op(n) for n, _ in SCHEMAS):
            return "not needed (torchvision _C loads)"
    except (OSError, ImportError):
        pass  # the CUDA-built _C beside a CPU torch: declare what the import looks up
    lib = torch.library.Library("torchvision", "FRAGMENT")
    declared = []
    for name, schema in SCHEMAS:
        if not _has_op(name):
            lib.define(schema)
            lib.impl(name, _raise(name), "CompositeExplicitAutograd")
            declared.append(name)
    _LIBS.append(lib)
    return f"declared {', '.join(declared)}"


def main(argv: list[str]) -> int:
    """``-m MODULE ARGS`` or ``SCRIPT ARGS``: install the shim, then run it as ``python`` would."""
    if not argv or argv[0] == "-m" and len(argv) < 2:
        print("usage: torchvision_shim.py (-m MODULE | SCRIPT) [ARGS...]", file=sys.stderr)
        return 2
    install()
    if argv[0] == "-m":
        sys.argv = [argv[1], *argv[2:]]
        sys.path.insert(0, os.getcwd())  # as ``python -m`` puts the working folder first
        runpy.run_module(argv[1], run_name="__main__", alter_sys=True)
    else:
        sys.argv = list(argv)
        sys.path.insert(0, str(Path(argv[0]).resolve().parent))
        runpy.run_path(argv[0], run_name="__main__")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
