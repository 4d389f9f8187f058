"""SOLD2 on a CPU-only torch: the torchvision shim (tools/torchvision_shim.py) and
tools/sold2_check.py (SOLD2's own dataset code loading our export), run when SOLD2 is present.

The check needs a SOLD2 source tree and an interpreter with SOLD2's dependencies
(docs/sold2-export.md): ``PLVO_SOLD2=/path/to/SOLD2`` and ``PLVO_SOLD2_PYTHON=/path/to/venv/bin/python``
(default: this interpreter). Without them it is skipped, saying why. The shim's own tests run
everywhere, in subprocesses (declaring operators changes torch's process-wide registry)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOLD2 = os.environ.get("PLVO_SOLD2")
SOLD2_PY = os.environ.get("PLVO_SOLD2_PYTHON", sys.executable)

# what torchvision's _meta_registrations.py does at import, with a _C that cannot load (the CPU
# torch + PyPI torchvision case): register_fake on an operator whose schema only _C declares
FAKE_INIT = """\
import torch

@torch.library.register_fake("torchvision::nms")
def meta_nms(dets, scores, iou_threshold):
    return dets.new_empty(0, dtype=torch.long)

@torch.library.register_fake("torchvision::qnms")
def meta_qnms(dets, scores, iou_threshold):
    return dets.new_empty(0, dtype=torch.long)
"""


def _py(code: str, path: Path | None = None, python: str = sys.executable) -> subprocess.CompletedProcess:
    pre = f"import sys; sys.path[:0] = [{str(ROOT / 'tools')!r}{', ' + repr(str(path)) if path else ''}]\n"
    return subprocess.run([python, "-c", pre + code], capture_output=True, text=True, timeout=300, check=False)


@pytest.fixture()
def fake_torchvision(tmp_path) -> Path:
    pytest.importorskip("torch")
    pkg = tmp_path / "torchvision"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(FAKE_INIT)
    (pkg / "_C.so").write_bytes(b"not a shared library")  # torch.ops.load_library -> OSError
    return tmp_path


def test_fake_reproduces_the_failure_and_the_shim_fixes_it(fake_torchvision):
    bare = _py("import torchvision", fake_torchvision)
    assert bare.returncode != 0 and "operator torchvision::nms does not exist" in bare.stderr
    fixed = _py(
        "import torchvision_shim as s\n"
        "print(s.install()); print(s.install())\n"
        "import torch, torchvision\n"
        "try:\n    torch.ops.torchvision.nms(torch.zeros(1, 4), torch.zeros(1), 0.5)\n"
        "except s.ShimOpError as e:\n    print('raised:', e)\n",
        fake_torchvision,
    )
    assert fixed.returncode == 0, fixed.stderr
    first, second, raised = fixed.stdout.splitlines()
    assert first == second == "declared nms, qnms"  # a later call reports the first one's work
    assert raised.startswith("raised: torchvision::nms is only declared")


def test_shim_does_nothing_without_torchvision(tmp_path):
    pytest.importorskip("torch")
    probe = _py("import importlib.util; print(importlib.util.find_spec('torchvision') is None)")
    if probe.stdout.strip() != "True":
        pytest.skip("torchvision is installed in this interpreter")
    r = _py("import torchvision_shim as s, torch\nprint(s.install()); print(hasattr(torch.ops.torchvision, 'nms'))")
    assert r.stdout.splitlines() == ["not needed (torchvision not installed)", "False"], r.stderr


def _real_torchvision_python() -> str | None:
    for py in dict.fromkeys([sys.executable, SOLD2_PY]):
        r = _py("import importlib.util; print(importlib.util.find_spec('torchvision') is not None)", python=py)
        if r.returncode == 0 and r.stdout.strip() == "True":
            return py
    return None


def test_shim_then_a_real_torchvision_imports_its_transforms():
    py = _real_torchvision_python()
    if py is None:
        pytest.skip("no interpreter with torchvision (set PLVO_SOLD2_PYTHON to SOLD2's venv python)")
    r = _py(
        "import torchvision_shim as s\nprint(s.install())\n"
        "import torch, torchvision, torchvision.transforms as T\n"
        "x = T.Resize((4, 6), antialias=True)(torch.ones(1, 8, 12))\nprint(tuple(x.shape))",
        python=py,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-1] == "(1, 4, 6)"


def _sold2_skip_reason() -> str | None:
    if not SOLD2:
        return "SOLD2 not present: set PLVO_SOLD2=/path/to/SOLD2 (and PLVO_SOLD2_PYTHON, docs/sold2-export.md)"
    if not (Path(SOLD2) / "sold2" / "dataset" / "wireframe_dataset.py").is_file():
        return f"PLVO_SOLD2={SOLD2}: not a SOLD2 source tree"
    return None


@pytest.mark.slow
def test_sold2_loads_the_export_with_its_own_code(tmp_path):
    reason = _sold2_skip_reason()
    if reason:
        pytest.skip(reason)
    from plvo_bench.dataset.export_sold2 import ExportConfig, export_sold2
    from plvo_bench.jobs.render import render_scenario

    env = {**os.environ, "DATASET_ROOT": str(tmp_path / "probe_ds"), "EXP_PATH": str(tmp_path / "probe_exp")}
    probe = subprocess.run(
        [SOLD2_PY, "-c", _PROBE.format(tools=str(ROOT / "tools"), sold2=SOLD2)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )
    if probe.returncode != 0:
        pytest.skip(f"SOLD2's dataset code does not import under {SOLD2_PY}: {probe.stderr.strip().splitlines()[-1:]}")
    text = (ROOT / "scenarios" / "tiny.toml").read_text()
    for name, seed in (("tiny", 11), ("tinyb", 12)):
        toml = tmp_path / f"{name}.toml"
        toml.write_text(text.replace('name = "tiny"', f'name = "{name}"').replace("seed = 11", f"seed = {seed}"))
        render_scenario(toml, tmp_path / "data", conditions=["clear", "fog"], frames=2, progress=False)
    export = export_sold2([tmp_path / "data"], tmp_path / "export", ExportConfig(), progress=False)
    out = tmp_path / "sold2_check.json"
    cmd = [SOLD2_PY, "-W", "ignore::DeprecationWarning", str(ROOT / "tools" / "sold2_check.py")]
    cmd += ["--sold2", SOLD2, "--export", str(export), "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, check=False)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    rec = json.loads(out.read_text())
    assert rec["ok"] and len(rec["runs"]) == 6 and len(rec["controls"]) == 5
    assert all(c["caught"] for c in rec["controls"].values())
    assert rec["runs"]["single/test"]["items"] == rec["export"]["images"]["valid"] == 4
    assert rec["torchvision_shim"]  # recorded: declared, or not needed with a matching build
    assert not (export / "synthetic_shapes").exists()  # SOLD2's import made it; the check removed it


_PROBE = """\
import sys
sys.path[:0] = [{tools!r}, {sold2!r}]
import torchvision_shim
torchvision_shim.install()
import sold2.dataset.dataset_util
"""
