"""Content-addressed dataset cache: one folder per rendered (drive, condition) sequence.

The key of a sequence is the fingerprint of everything that decides its pixels:

- the scenario content (world, drive, camera, render, seed, the condition's name and
  parameters; the name feeds the sensor-noise seed), *not* the scenario's name, its
  description or its comments;
- the scene recipe file's bytes (materials and asset sizes live there, not in the scenario);
- the generator / renderer code: the package version and a hash of the source files under
  ``plvo_bench/{world,render,gt,dataset}`` plus the render pipeline and seeding modules;
- the Mitsuba variant and the versions of the packages that compute pixels.

Layout under the cache root::

    <root>/<key[:24]>/key.json        full key and what went into it (written first)
    <root>/<key[:24]>/scenario.toml   the materialised scenario (one condition, all values)
    <root>/<key[:24]>/seq/<condition>/  the sequence (plvo_bench.dataset.layout)

A folder whose ``key.json`` is missing or holds another key is *stale* and is never
reused: :func:`open_entry` refuses it. A changed key is a different folder, so it renders
afresh; old folders stay until removed by hand.
"""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import json
import math
from functools import lru_cache
from pathlib import Path

from ..atomic import write_json, write_text
from ..errors import PlvoError
from ..fingerprint import fingerprint, package_version
from ..provenance import package_versions
from ..scenario import Scenario, load_scenario
from ..world.assets import resolve_recipe
from .layout import MANIFEST, SequenceLayout

KEY_SCHEMA = 2  # 2: code keyed by syntax tree, not bytes
SEQUENCE_DIR = "seq"  # fixed: the folder name must not depend on a name the key ignores
KEY_FILE = "key.json"
SCENARIO_FILE = "scenario.toml"
PIXEL_PACKAGES = ("mitsuba", "drjit", "numpy", "pyoidn", "opencv-contrib-python-headless")
_PKG = Path(__file__).resolve().parents[1]
# The code that decides a sequence's files: the generator, the renderer, the GT and the writer
# with its on-disk formats. Readers, exports, releases and this module do not (a change there
# must not invalidate hours of renders); a change to what this module keys bumps KEY_SCHEMA.
CODE_DIRS = ("world", "render", "gt")
CODE_FILES = (
    "jobs/render.py",
    "seeding.py",
    "conventions.py",
    "dataset/writer.py",
    "dataset/layout.py",
    "dataset/formats.py",
)


class CacheError(PlvoError):
    pass


def _code_text(path: Path) -> bytes:
    """A source file as its syntax tree without docstrings: comments, docstrings and
    formatting (a ``ruff format`` run) decide no pixels, so they must not invalidate hours
    of cached renders; any change to code does. Unparsable bytes are keyed as they are."""
    src = path.read_bytes()
    try:
        tree = ast.parse(src)
    except (SyntaxError, ValueError):
        return src
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree).encode()


@lru_cache(maxsize=1)
def code_hash() -> str:
    """sha256 over the generator/renderer code (relative path + syntax tree, sorted)."""
    found = {p for d in CODE_DIRS for p in (_PKG / d).rglob("*.py")} | {_PKG / f for f in CODE_FILES}
    # This module decides no pixels (a change to what it keys bumps KEY_SCHEMA instead).
    files = sorted(found - {Path(__file__).resolve()})
    h = hashlib.sha256()
    for p in files:
        h.update(p.relative_to(_PKG).as_posix().encode() + b"\0" + _code_text(p) + b"\0")
    return h.hexdigest()


def pixel_content(sc: Scenario, condition: str) -> dict:
    """The part of a scenario that decides the pixels of one condition's sequence."""
    d = sc.to_dict()
    recipe = resolve_recipe(sc.world.recipe)
    render = {k: v for k, v in d["render"].items() if k != "variant"}  # the resolved one is keyed apart
    return {
        "seed": sc.meta.seed,
        "world": d["world"],
        "drive": d["drive"],
        "camera": d["camera"],
        "render": render,
        "condition": {"name": condition, **d["conditions"][condition]},
        "recipe_sha256": hashlib.sha256(recipe.read_bytes()).hexdigest() if recipe.is_file() else None,
    }


def key_inputs(sc: Scenario, condition: str, variant: str) -> dict:
    return {
        "schema": KEY_SCHEMA,
        "content": pixel_content(sc, condition),
        "code": {"package": package_version(), "sources_sha256": code_hash()},
        "variant": variant,
        "versions": package_versions(PIXEL_PACKAGES),
    }


def sequence_key(sc: Scenario, condition: str, variant: str) -> str:
    return fingerprint(key_inputs(sc, condition, variant))


# ----------------------------------------------------------------------------- TOML out


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise CacheError(f"cannot write {v!r} to a scenario file")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise CacheError(f"cannot write a {type(v).__name__} to a scenario file")


def _toml_table(name: str, table: dict) -> str:
    rows = [f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items() if v is not None]
    return "\n".join(rows) + "\n"


def scenario_toml(sc: Scenario, condition: str, name: str, description: str) -> str:
    """Every value written out, so loading it needs no defaults and reproduces ``sc``."""
    parts = [
        "# Materialised by plvo-bench suite render: the exact scenario of this cache entry.\n",
        _toml_table("scenario", {"name": name, "seed": sc.meta.seed, "description": description}),
    ]
    for section in ("world", "drive", "camera", "render"):
        parts.append(_toml_table(section, dataclasses.asdict(getattr(sc, section))))
    parts.append(_toml_table(f"conditions.{condition}", dataclasses.asdict(sc.conditions[condition])))
    return "\n".join(parts)


# ----------------------------------------------------------------------------- entries


@dataclasses.dataclass
class Entry:
    """One cache folder: the sequence of one (drive, condition)."""

    dir: Path
    key: str
    condition: str

    @property
    def scenario_file(self) -> Path:
        return self.dir / SCENARIO_FILE

    @property
    def sequence_dir(self) -> Path:
        return SequenceLayout.of(self.dir, SEQUENCE_DIR, self.condition).dir

    @property
    def complete(self) -> bool:
        return (self.sequence_dir / MANIFEST).is_file()

    def frames_done(self) -> int:
        """Frames whose last-written file (the right image) exists."""
        d = self.sequence_dir / "right"
        return sum(1 for p in d.glob("*.png") if not p.name.startswith(".")) if d.is_dir() else 0


def entry_for(root: str | Path, key: str, condition: str) -> Entry:
    return Entry(Path(root) / key[:24], key, condition)


def stored_key(entry: Entry) -> str | None:
    try:
        return json.loads((entry.dir / KEY_FILE).read_text()).get("key")
    except (OSError, ValueError, AttributeError):
        return None


def check_entry(entry: Entry) -> None:
    """An existing folder must hold this very key; anything else is stale and refused."""
    if not entry.dir.exists():
        return
    got = stored_key(entry)
    if got != entry.key:
        what = "no readable key.json" if got is None else f"key {got[:16]}..."
        raise CacheError(
            f"{entry.dir}: stale cache folder ({what}, expected key {entry.key[:16]}...); "
            "it is never reused: remove it and render again"
        )


def entry_label(seq_dir: str | Path) -> str | None:
    """``name/condition`` of a sequence folder inside the cache (from its entry's key.json
    label, "suite S: name/condition"), None for a folder that is not a cache entry's."""
    d = Path(seq_dir)
    key_file = d.parent.parent / KEY_FILE
    if d.parent.name != SEQUENCE_DIR or not key_file.is_file():
        return None
    try:
        label = json.loads(key_file.read_text()).get("label")
    except (OSError, ValueError, AttributeError):
        return None
    return label.split(": ", 1)[-1] if isinstance(label, str) and label else None


def prepare_entry(root: str | Path, sc: Scenario, condition: str, variant: str, label: str) -> Entry:
    """Create (or check) the entry of one sequence; key.json first, then scenario.toml."""
    inputs = key_inputs(sc, condition, variant)
    key = fingerprint(inputs)
    entry = entry_for(root, key, condition)
    check_entry(entry)
    if not (entry.dir / KEY_FILE).is_file():
        write_json(entry.dir / KEY_FILE, {"key": key, "label": label, "inputs": inputs})
    if not entry.scenario_file.is_file():
        mat = _materialised(sc, condition, variant)
        write_text(
            entry.scenario_file,
            scenario_toml(mat, condition, SEQUENCE_DIR, f"{label} ({sc.path.name}), cache key {key}"),
        )
        _check_round_trip(entry, mat, condition, variant)
    return entry


def _materialised(sc: Scenario, condition: str, variant: str) -> Scenario:
    """The scenario with the resolved variant, so every worker renders with the key's variant."""
    return dataclasses.replace(sc, render=dataclasses.replace(sc.render, variant=variant))


def _check_round_trip(entry: Entry, sc: Scenario, condition: str, variant: str) -> None:
    """The written file must load back to the very content the key was made of."""
    back = load_scenario(entry.scenario_file)
    if pixel_content(back, condition) != pixel_content(sc, condition):
        raise CacheError(
            f"{entry.scenario_file}: does not reproduce the scenario it was written from "
            "(a bug in the TOML writer); nothing was rendered"
        )


# ----------------------------------------------------------------------------- comparison


def cache_digest(root: str | Path) -> dict[str, str]:
    """{path relative to the cache root: sha256} of every file (the texture scratch folders
    left out): equal digests = same bytes. Nothing in an entry names where it lies, so two
    caches of one suite compare equal wherever (and by whichever engine) they were made."""
    root = Path(root)
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root)
        if p.is_file() and ".textures" not in rel.parts and not p.name.startswith("."):
            out[rel.as_posix()] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out
