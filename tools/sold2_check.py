"""Load a plvo-bench SOLD2 export through SOLD2's own, unmodified dataset code.

Not a pytest test (no ``test_`` prefix): it needs a SOLD2 source tree (cvg/SOLD2, read
from outside this repository, never copied in) and SOLD2's dependencies: numpy < 1.24,
torch + torchvision, scikit-image, opencv, h5py, shapely, PyYAML; a separate venv, see
docs/sold2-export.md. A CPU torch is enough: PyPI's torchvision (built against the CUDA torch)
imports beside it once ``torchvision_shim.install()`` has declared the ``nms`` / ``qnms``
schemas, which this check does before importing SOLD2 (and records what it did).
``tests/test_sold2_check.py`` runs it when SOLD2's code is present.

It imports SOLD2's ``sold2.dataset.dataset_util.get_dataset``, builds the Wireframe dataset
in train and test mode with the export's ``sold2_wireframe_<name>.yaml`` as written
(``yaml.safe_load``, nothing edited but ``return_type``), draws every item through SOLD2's
own ``DataLoader`` + collate_fn (worker processes as in SOLD2's train.py) for single,
paired_desc and SOLD2's "official" path (labels from the L-CNN ``_label.npz``), and checks
the batches against SOLD2's item contract and against our h5 / PNG files. Then it breaks
copies of the export in the ways SOLD2 rejects or silently mislabels (1-channel PNGs, h5
keyed by name, (x, y) junctions, no ``_line.mat``, a stray PNG) and requires each to fail.
The record goes to ``--out`` (default results/sold2_check.json); exit 0 = all passed.

SOLD2 uses ``np.int`` / ``np.float``, removed in numpy 1.24. Under an older numpy nothing
is touched; under a newer one the two aliases are put back on the numpy module (the
builtins they always meant) and the record says so; ``--strict`` refuses that instead.

    python tools/sold2_check.py --sold2 /tmp/sold2 --export /tmp/sold2_export \\
        [--sold2-git /path/to/SOLD2.git] [--strict] [--out results/sold2_check.json]
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from plvo_bench.errors import PlvoError  # noqa: E402  (after the sys.path entry: runs from any folder)
from plvo_bench.provenance import provenance  # noqa: E402

sys.path.insert(0, str(ROOT / "tools"))
import torchvision_shim  # noqa: E402  (tools/: imports torch only)

# SOLD2 files on the path of get_dataset("wireframe"): checked byte-equal to the SOLD2 commit
SOLD2_FILES = (
    "sold2/config/project_config.py",
    "sold2/dataset/dataset_util.py",
    "sold2/dataset/wireframe_dataset.py",
    "sold2/dataset/synthetic_util.py",
    "sold2/dataset/synthetic_dataset.py",
    "sold2/dataset/holicity_dataset.py",
    "sold2/dataset/merge_dataset.py",
    "sold2/dataset/transforms/homographic_transforms.py",
    "sold2/dataset/transforms/photometric_transforms.py",
    "sold2/dataset/transforms/utils.py",
    "sold2/misc/train_utils.py",
    "sold2/misc/geometry_utils.py",
)
PACKAGES = (
    "numpy",
    "torch",
    "torchvision",
    "scikit-image",
    "opencv-python-headless",
    "opencv-contrib-python-headless",
    "opencv-python",
    "h5py",
    "scipy",
    "shapely",
    "PyYAML",
)
BATCH_KEYS = ("image", "junction_map", "valid_mask", "heatmap")  # stacked by SOLD2's collate
LIST_KEYS = ("junctions", "line_map")  # one entry per item (N varies)


@dataclass(frozen=True)
class RunKind:
    """How SOLD2 is driven: labels from our h5 (single / paired_desc) or from the L-CNN
    ``_label.npz`` (SOLD2's "official" ground-truth path, gt_source_* left out)."""

    return_type: str
    prefixes: tuple[str, ...]
    maps: tuple[str, ...]  # stacked (B, 1, H, W) integer maps
    line_maps: tuple[str, ...]  # per-item (N, N) int32
    official: bool = False

    @property
    def desc(self) -> bool:
        return self.return_type == "paired_desc"


EXPORTED_MAPS, EXPORTED_LINES = ("junction_map", "heatmap", "valid_mask"), ("line_map",)
RUN_KINDS = {
    "single": RunKind("single", ("",), EXPORTED_MAPS, EXPORTED_LINES),
    "paired_desc": RunKind("paired_desc", ("ref_", "target_"), EXPORTED_MAPS, EXPORTED_LINES),
    # line_map_neg is left out: SOLD2's train_preprocessing warps it with a second random
    # homography of its own, so its size follows another junction set (SOLD2's doing)
    "official": RunKind(
        "single", ("",), ("junction_map", "heatmap_pos", "heatmap_neg", "valid_mask"), ("line_map_pos",), official=True
    ),
}


class Sold2CheckError(PlvoError):
    """Setup problem: the check could not run (one line, no traceback)."""


# ----------------------------------------------------------------------------- setup


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sold2", required=True, type=Path, help="SOLD2 source tree (holds sold2/dataset)")
    p.add_argument("--export", required=True, type=Path, help="plvo-bench export-sold2 --out folder")
    p.add_argument(
        "--sold2-git",
        type=Path,
        help="SOLD2 git dir: records its commit and checks that the SOLD2 files used are byte-equal to it",
    )
    p.add_argument("--out", type=Path, default=ROOT / "results" / "sold2_check.json")
    p.add_argument("--batch-size", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2, help="DataLoader worker processes (SOLD2 trains with 8)")
    p.add_argument("--no-controls", action="store_true", help="skip the broken-export controls")
    p.add_argument("--strict", action="store_true", help="refuse numpy >= 1.24 (no alias restore)")
    return p.parse_args(argv)


def restore_numpy_aliases(strict: bool) -> bool:
    """True when np.int / np.float had to be put back (numpy >= 1.24)."""
    with warnings.catch_warnings():  # numpy 1.20-1.23 still serve them, with a DeprecationWarning
        warnings.simplefilter("ignore", DeprecationWarning)
        missing = [n for n in ("int", "float") if not hasattr(np, n)]
    if not missing:
        return False
    if strict:
        raise Sold2CheckError(f"numpy {np.__version__} lacks np.{missing[0]} (SOLD2 needs numpy < 1.24)")
    np.int = int  # type: ignore[attr-defined]  # what the alias was before numpy 1.24
    np.float = float  # type: ignore[attr-defined]
    return True


def import_get_dataset(sold2_dir: Path, export: Path, exp_dir: Path) -> Callable:
    """SOLD2's Config reads DATASET_ROOT / EXP_PATH when its module is imported (and makes
    the folders), so both are set first; EXP_PATH goes to a temporary folder, not the cwd."""
    if not (sold2_dir / "sold2" / "dataset" / "wireframe_dataset.py").is_file():
        raise Sold2CheckError(f"{sold2_dir}: not a SOLD2 source tree (no sold2/dataset/wireframe_dataset.py)")
    torchvision_shim.install()  # before SOLD2's first import of torchvision (no-op when not needed)
    os.environ["DATASET_ROOT"] = str(export.resolve())
    os.environ["EXP_PATH"] = str(exp_dir)
    sys.path.insert(0, str(sold2_dir.resolve()))
    try:
        mod = importlib.import_module("sold2.dataset.dataset_util")
    except (ImportError, RuntimeError) as e:  # a torchvision without its C ops raises RuntimeError
        raise Sold2CheckError(f"cannot import SOLD2's dataset code: {type(e).__name__}: {e}".splitlines()[0]) from None
    if not mod.__file__.startswith(str(sold2_dir.resolve())):
        raise Sold2CheckError(f"imported {mod.__file__}, not the SOLD2 tree {sold2_dir}")
    return mod.get_dataset


def load_export(export: Path) -> tuple[dict, dict, Path]:
    """(export.json, the dataset yaml as SOLD2 reads it, yaml path)."""
    import yaml

    try:
        manifest = json.loads((export / "export.json").read_text())
    except (OSError, ValueError) as e:
        raise Sold2CheckError(f"{export}: no readable export.json ({e})") from None
    yaml_path = export / manifest["sold2_config"]
    return manifest, yaml.safe_load(yaml_path.read_text()), yaml_path


# ----------------------------------------------------------------------------- provenance


def git_blob_sha(data: bytes) -> str:
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def sold2_provenance(sold2_dir: Path, git_dir: Path | None) -> dict:
    """Commit and whether every SOLD2 file used is byte-equal to that commit's blob."""
    files = {f: git_blob_sha((sold2_dir / f).read_bytes()) for f in SOLD2_FILES}
    out: dict[str, Any] = {"source": str(sold2_dir), "files": files}
    if git_dir is None:
        return out
    git = ["git", f"--git-dir={git_dir}"]
    out["commit"] = subprocess.run(
        [*git, "rev-parse", "HEAD"], capture_output=True, text=True, check=True
    ).stdout.strip()
    tree = subprocess.run(
        [*git, "ls-tree", "-r", "HEAD", "--", *SOLD2_FILES], capture_output=True, text=True, check=True
    ).stdout.splitlines()
    blobs = {line.split("\t")[1]: line.split()[2] for line in tree}
    out["modified"] = sorted(f for f, sha in files.items() if blobs.get(f) != sha)
    out["unmodified"] = not out["modified"]
    return out


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


# ----------------------------------------------------------------------------- describing


def describe(v: Any) -> Any:
    """Shape and dtype of a tensor / array, or of each entry of a list."""
    import torch

    if isinstance(v, (torch.Tensor, np.ndarray)):
        return {"shape": list(v.shape), "dtype": str(v.dtype).replace("torch.", "")}
    if isinstance(v, list):
        return {"list": len(v), "first": describe(v[0]) if v else None}
    return type(v).__name__


def _fail(fails: list[str], ok: bool, what: str) -> None:
    if not ok:
        fails.append(what)


def check_view(batch: dict, prefix: str, hw: tuple[int, int], kind: RunKind, fails: list[str]) -> None:
    """SOLD2's item contract for one view (``__getitem__`` docstring + what its loss reads):
    image float32 (B,1,H,W) in [0,1]; junction_map / heat maps / valid_mask int (B,1,H,W) in
    {0,1}; junctions per item (N,2) float32 (row, col); line maps (N,N) int32 symmetric 0/1;
    paired_desc: line_points (B,P,2) float32, line_indices (B,P)."""
    import torch

    b = len(batch["file_key"])
    img = batch[prefix + "image"]
    _fail(fails, img.dtype == torch.float32 and tuple(img.shape) == (b, 1, *hw), f"{prefix}image {describe(img)}")
    _fail(fails, bool(img.min() >= 0) and bool(img.max() <= 1), f"{prefix}image outside [0, 1]")
    for k in kind.maps:
        t = batch[prefix + k]
        _fail(fails, tuple(t.shape) == (b, 1, *hw) and not t.is_floating_point(), f"{prefix}{k} {describe(t)}")
        _fail(fails, set(t.unique().tolist()) <= {0, 1}, f"{prefix}{k} not 0/1")
    for i, j in enumerate(batch[prefix + "junctions"]):
        n = j.shape[0]
        _fail(fails, j.dtype == torch.float32 and tuple(j.shape) == (n, 2), f"{prefix}junctions {describe(j)}")
        for k in kind.line_maps:
            lm = batch[prefix + k][i]
            _fail(fails, lm.dtype == torch.int32 and tuple(lm.shape) == (n, n), f"{prefix}{k} {describe(lm)}")
            _fail(
                fails,
                bool((lm == lm.T).all()) and set(lm.unique().tolist()) <= {0, 1},
                f"{prefix}{k} not symmetric 0/1",
            )
    if kind.desc:
        pts, idx = batch[prefix + "line_points"], batch[prefix + "line_indices"]
        _fail(fails, pts.dim() == 3 and pts.shape[0] == b and pts.shape[2] == 2, f"{prefix}line_points {describe(pts)}")
        _fail(fails, tuple(idx.shape) == tuple(pts.shape[:2]), f"{prefix}line_indices {describe(idx)}")
        _fail(fails, int((idx > 0).sum()) > 0, f"{prefix}line_indices: no line point survived")


# ----------------------------------------------------------------------------- drawing


def draw(get_dataset: Callable, mode: str, cfg: dict, kind: RunKind, args: argparse.Namespace) -> tuple[Any, dict]:
    """Build SOLD2's dataset and draw every item through its DataLoader + collate_fn."""
    import torch
    from torch.utils.data import DataLoader

    np.random.seed(args.seed)  # SOLD2's augmentation draws from numpy's global generator
    torch.manual_seed(args.seed)
    dataset, collate = get_dataset(mode, cfg)
    # workers > 0 as in SOLD2's train.py: the dataset must pickle and open its h5 per item
    loader = DataLoader(
        dataset, batch_size=args.batch_size, shuffle=False, num_workers=args.workers, collate_fn=collate
    )
    hw = tuple(cfg["preprocessing"]["resize"])
    fails: list[str] = []
    batches, items, shapes = 0, 0, {}
    for batch in loader:
        if not shapes:
            shapes = {k: describe(v) for k, v in sorted(batch.items())}
        for p in kind.prefixes:
            check_view(batch, p, hw, kind, fails)
        batches, items = batches + 1, items + len(batch["file_key"])
    out = {
        "items": items,
        "dataset_len": len(dataset),
        "batches": batches,
        "batch_shapes": shapes,
        "failures": sorted(set(fails)),
    }
    _fail(out["failures"], items == len(dataset) > 0, f"drew {items} of {len(dataset)} items")
    return dataset, out


# ----------------------------------------------------------------------------- our files


def check_keys(dataset: Any, manifest: dict, split: str, export: Path) -> list[str]:
    """SOLD2's own key -> image mapping (its filename dataset) is the one in splits.json."""
    ours = json.loads((export / "splits.json").read_text())[split]["keys"]
    theirs = {Path(v["image"]).name[: -len(".png")]: k for k, v in dataset.filename_dataset.items()}
    fails = [] if theirs == ours else [f"{split}: SOLD2's key->image map differs from splits.json"]
    _fail(fails, len(theirs) == manifest["counts"]["images"][split], f"{split}: image count")
    return fails


def check_test_items(dataset: Any, h5_path: Path) -> tuple[list[str], dict]:
    """Test mode, single (no augmentation): SOLD2's junctions are the h5's, its line map is
    ours, its image is our gray PNG / 255, and its GT heat map lies on image edges."""
    import h5py

    fails: list[str] = []
    on, off = [], []
    with h5py.File(h5_path, "r") as f:
        for i in range(len(dataset)):
            item = dataset[i]
            if item["file_key"] not in f:
                fails.append(f"{h5_path.name}: no key {item['file_key']!r}")
                continue
            g = f[item["file_key"]]
            _fail(
                fails, np.array_equal(item["junctions"].numpy(), g["junctions"][()]), f"{item['file_key']}: junctions"
            )
            _fail(fails, np.array_equal(item["line_map"].numpy(), g["line_map"][()]), f"{item['file_key']}: line_map")
            png = _read_gray(dataset.filename_dataset[item["file_key"]]["image"])
            img = item["image"].numpy()[0]
            _fail(fails, np.abs(img * 255 - png).max() <= 1.0 + 1e-3, f"{item['file_key']}: image != PNG / 255")
            grad = np.hypot(*np.gradient(img))
            heat = item["heatmap"].numpy()[0] > 0
            on.append(grad[heat].mean())
            off.append(grad[~heat].mean())
    stats = {
        "mean_gradient_on_heatmap": round(float(np.mean(on)), 4),
        "mean_gradient_elsewhere": round(float(np.mean(off)), 4),
    }
    # (row, col) swapped or mis-scaled junctions would draw the heat map off the edges
    _fail(fails, stats["mean_gradient_on_heatmap"] > 2 * stats["mean_gradient_elsewhere"], "heat map not on edges")
    return fails, stats


def check_official_items(dataset: Any, h5_path: Path) -> list[str]:
    """Test mode, official path: SOLD2's junctions from ``junc`` (x size/128) are the h5's,
    its positive line map is our line map and no negative pair is a line."""
    import h5py

    fails: list[str] = []
    with h5py.File(h5_path, "r") as f:
        for i in range(len(dataset)):
            item = dataset[i]
            key = item["file_key"]
            if key not in f:
                fails.append(f"{h5_path.name}: no key {key!r}")
                continue
            g = f[key]
            _fail(fails, np.allclose(item["junctions"].numpy(), g["junctions"][()], atol=1e-3), f"{key}: junc != h5")
            pos, neg = item["line_map_pos"].numpy(), item["line_map_neg"].numpy()
            _fail(fails, np.array_equal(pos, g["line_map"][()]), f"{key}: Lpos != h5 line_map")
            _fail(fails, not (pos & neg).any(), f"{key}: Lneg holds a line")
    return fails


def _read_gray(path: str) -> np.ndarray:
    import cv2

    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    return (img[..., 0] if img.ndim == 3 else img).astype(np.float64)


# ----------------------------------------------------------------------------- controls


def _one_channel_png(ds: Path) -> None:
    import cv2

    for p in (ds / "wireframe").glob("*/*.png"):
        cv2.imwrite(str(p), cv2.imread(str(p), cv2.IMREAD_UNCHANGED)[..., 0])


def _h5_files(ds: Path) -> list[Path]:
    return sorted((ds / "export_datasets").glob("*.h5"))


def _stem_keys(ds: Path) -> None:
    import h5py

    splits = json.loads((ds / "splits.json").read_text())
    h5 = json.loads((ds / "export.json").read_text())["h5"]
    for split in ("train", "valid"):
        with h5py.File(ds / h5[split], "a") as f:
            for stem, key in splits[split]["keys"].items():
                f.move(key, stem)


def _xy_junctions(ds: Path) -> None:
    import h5py

    for h5 in _h5_files(ds):
        with h5py.File(h5, "a") as f:
            seen = set()
            for key in f:  # a frame's conditions are hard links to one group: flip it once
                addr = h5py.h5o.get_info(f[key].id).addr
                if addr not in seen:
                    seen.add(addr)
                    f[key]["junctions"][...] = f[key]["junctions"][()][:, ::-1]


def _no_line_mat(ds: Path) -> None:
    for p in (ds / "wireframe" / "valid").glob("*_line.mat"):
        p.unlink()


def _stray_png(ds: Path) -> None:
    """An image of an earlier export left in the folder (with its label): it sorts first."""
    src = min((ds / "wireframe" / "train").glob("*_0.png"))
    shutil.copy(src, src.with_name("aaa_0.png"))
    shutil.copy(src.with_name(src.stem + "_label.npz"), src.with_name("aaa_0_label.npz"))


# Broken variants of the export (the findings and their kin): each must fail the check
CONTROLS: dict[str, Callable[[Path], None]] = {
    "one_channel_png": _one_channel_png,
    "h5_keyed_by_stem": _stem_keys,
    "junctions_xy": _xy_junctions,
    "no_line_mat": _no_line_mat,
    "stray_png": _stray_png,
}


def run_controls(args: argparse.Namespace) -> dict:
    """Each control on a copy of the export, in a fresh process (SOLD2 binds DATASET_ROOT
    at import)."""
    out = {}
    for name, mutate in CONTROLS.items():
        with tempfile.TemporaryDirectory(prefix=f"sold2_{name}_") as tmp:
            ds = Path(tmp) / "ds"
            shutil.copytree(args.export, ds)
            mutate(ds)
            cmd = [
                sys.executable,
                "-W",
                "ignore::DeprecationWarning",
                __file__,
                "--sold2",
                str(args.sold2),
                "--export",
                str(ds),
                "--out",
                f"{tmp}/r.json",
                "--no-controls",
                "--workers",
                "0",
                *(["--strict"] if args.strict else []),
            ]
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)  # 1 = caught
            out[name] = _control_result(proc, Path(tmp) / "r.json", ds)
    return out


def _control_result(proc: subprocess.CompletedProcess, path: Path, ds: Path) -> dict:
    if proc.returncode not in (0, 1) or not path.is_file():
        return {"caught": False, "error": (proc.stderr.strip().splitlines() or ["?"])[-1]}
    r = json.loads(path.read_text())
    first = next((f"{n}: {run['failures'][0]}" for n, run in r["runs"].items() if run["failures"]), None)
    # the copy's temporary path would make every record differ
    return {"caught": not r["ok"], "first_failure": first and first.replace(str(ds), "EXPORT")}


# ----------------------------------------------------------------------------- main


def one_run(
    get_dataset: Callable, mode: str, cfg: dict, kind: RunKind, manifest: dict, export: Path, args: argparse.Namespace
) -> dict:
    """One (kind, mode): SOLD2 raising is a recorded failure (with SOLD2's file and line),
    not a crash, so the record says where SOLD2 stopped."""
    cfg = {k: v for k, v in cfg.items() if not (kind.official and k.startswith("gt_source_"))}
    cfg["return_type"] = kind.return_type  # the yaml's own return_type is "single"
    try:
        dataset, out = draw(get_dataset, mode, cfg, kind, args)
    except Exception as e:  # noqa: BLE001 - whatever SOLD2 raises is the finding
        if args.workers:  # a worker's traceback is a string: rerun in-process to find SOLD2's line
            return one_run(
                get_dataset, mode, cfg, kind, manifest, export, argparse.Namespace(**{**vars(args), "workers": 0})
            )
        first_line = str(e).splitlines()[0] if str(e) else ""
        return {"failures": [f"SOLD2 raised {type(e).__name__}: {first_line} at {_sold2_frame(e)}"]}
    split = "train" if mode == "train" else "valid"
    out["failures"] += check_keys(dataset, manifest, split, export)
    h5 = export / manifest["h5"]["valid"]
    if mode == "test" and kind.official:
        out["failures"] += check_official_items(dataset, h5)
    elif mode == "test" and not kind.desc:
        fails, out["edges"] = check_test_items(dataset, h5)
        out["failures"] += fails
    return out


def _sold2_frame(e: BaseException) -> str:
    """The innermost traceback frame inside SOLD2's tree (where SOLD2 gave up)."""
    frames = [f for f in traceback.extract_tb(e.__traceback__) if f"{os.sep}sold2{os.sep}" in f.filename]
    f = (frames or traceback.extract_tb(e.__traceback__))[-1]
    return f"{f.filename.split(os.sep + 'sold2' + os.sep, 1)[-1]}:{f.lineno} ({f.name})"


def remove_sold2_caches(export: Path) -> None:
    """SOLD2 pickles its file list (absolute paths) to wireframe/wireframe_{train,test}_cache.pkl
    and trusts it on the next start: a left-over one would hide the listing and go stale
    when the folder moves, so none is left before or after the check."""
    for name in ("wireframe_train_cache.pkl", "wireframe_test_cache.pkl"):
        (export / "wireframe" / name).unlink(missing_ok=True)


def run_check(args: argparse.Namespace) -> dict:
    restored = restore_numpy_aliases(args.strict)
    export = args.export.resolve()
    manifest, cfg, yaml_path = load_export(export)
    created = not (export / "synthetic_shapes").exists()
    remove_sold2_caches(export)  # SOLD2 must build its file list from the folder, not a stale cache
    with tempfile.TemporaryDirectory(prefix="sold2_exp_") as exp_dir:
        get_dataset = import_get_dataset(args.sold2, export, Path(exp_dir))
        record = {
            "sold2": sold2_provenance(args.sold2, args.sold2_git),
            "versions": versions(),
            "numpy_aliases_restored": restored,
            "torchvision_shim": torchvision_shim.install(),  # what the import above needed
            "export": _export_info(manifest, yaml_path),
            "check": {k: getattr(args, k) for k in ("strict", "workers", "batch_size", "seed")},
            "config": {
                k: cfg[k]
                for k in (
                    "dataset_name",
                    "gray_scale",
                    "gt_source_train",
                    "gt_source_test",
                    "return_type",
                    "preprocessing",
                )
            },
            "runs": {},
        }
        for name, kind in RUN_KINDS.items():
            for mode in ("train", "test"):
                record["runs"][f"{name}/{mode}"] = one_run(get_dataset, mode, cfg, kind, manifest, export, args)
        remove_sold2_caches(export)
    if created and (export / "synthetic_shapes").is_dir() and not any((export / "synthetic_shapes").iterdir()):
        (export / "synthetic_shapes").rmdir()  # SOLD2's Config makes it on import; not part of the export
    if not args.no_controls:
        record["controls"] = run_controls(args)
    record["ok"] = (
        record["sold2"].get("unmodified", True)
        and not any(r["failures"] for r in record["runs"].values())
        and all(c["caught"] for c in record.get("controls", {}).values())
    )
    return record


def _export_info(manifest: dict, yaml_path: Path) -> dict:
    seg = manifest["counts"]["segments"]
    return {
        "yaml": yaml_path.name,
        "images": manifest["counts"]["images"],
        "worlds": manifest["worlds"],
        "size": manifest["config"]["size"],
        "format_version": manifest["format_version"],
        "segments": {k: seg[k] for k in ("gt_segments", "dropped_total", "merged", "kept", "junctions")},
    }


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        record = run_check(args)
    except Sold2CheckError as e:
        print(f"sold2_check: {e}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    record["provenance"] = provenance()
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    for name, r in record["runs"].items():
        print(
            f"{name}: {r.get('items', 0)} items in {r.get('batches', 0)} batches, "
            f"{'ok' if not r['failures'] else 'FAILED: ' + '; '.join(r['failures'][:5])}"
        )
    for name, c in record.get("controls", {}).items():
        print(
            f"control {name}: {'caught' if c['caught'] else 'NOT CAUGHT'} ({c.get('first_failure') or c.get('error')})"
        )
    print(
        f"SOLD2 {record['sold2'].get('commit', '?')[:12]} unmodified={record['sold2'].get('unmodified')}; "
        f"numpy {np.__version__} aliases restored={record['numpy_aliases_restored']}; "
        f"{'OK' if record['ok'] else 'FAILED'} -> {args.out}"
    )
    return 0 if record["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
