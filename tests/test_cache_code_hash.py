"""The dataset cache keys code by syntax tree: cosmetic edits keep hours of renders valid."""

from __future__ import annotations

from pathlib import Path

from plvo_bench.dataset.cache import _code_text, code_hash

BASE = '''"""Module doc."""
def f(x):
    """Function doc."""
    return x * 2  # a comment
'''


def _text(tmp_path: Path, src: str) -> bytes:
    p = tmp_path / "m.py"
    p.write_text(src)
    return _code_text(p)


def test_comments_docstrings_and_formatting_do_not_change_the_key(tmp_path):
    cosmetic = '''"""Another module doc, longer."""


def f( x ):
    """Changed doc."""
    # a new comment line
    return (x*2)
'''
    assert _text(tmp_path, BASE) == _text(tmp_path, cosmetic)


def test_code_changes_do_change_the_key(tmp_path):
    base = _text(tmp_path, BASE)
    for edit in (
        BASE.replace("x * 2", "x * 3"),
        BASE.replace("def f(x)", "def f(x, y=0)"),
        BASE + "Y = 1\n",
        BASE.replace('    """Function doc."""\n', '    s = "Function doc."\n'),
    ):
        assert _text(tmp_path, edit) != base, edit


def test_docstring_only_function_still_differs_from_a_missing_one(tmp_path):
    assert _text(tmp_path, BASE + 'def g():\n    """Only a doc."""\n') != _text(tmp_path, BASE)


def test_code_hash_is_stable_within_a_process():
    assert code_hash() == code_hash() and len(code_hash()) == 64


def _render_job_imports() -> set[str]:
    """plvo_bench modules the render job imports, transitively (relative imports, by AST)."""
    import ast

    pkg = Path(__file__).resolve().parents[1] / "plvo_bench"
    seen: set[str] = set()
    todo = ["jobs/render.py"]
    while todo:
        rel = todo.pop()
        if rel in seen:
            continue
        seen.add(rel)
        base = (pkg / rel).parent
        for node in ast.walk(ast.parse((pkg / rel).read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                root = base
                for _ in range(node.level - 1):
                    root = root.parent
                parts = (node.module or "").split(".") if node.module else []
                names = [n.name for n in node.names] if not parts else [""]
                for name in names:
                    target = root.joinpath(*parts, name) if name else root.joinpath(*parts)
                    for cand in (target.with_suffix(".py"), target / "__init__.py"):
                        if cand.is_file():
                            todo.append(cand.relative_to(pkg).as_posix())
                            break
    return seen


def test_every_module_the_render_job_imports_is_keyed_or_decides_no_pixels():
    """A renderer or GT module outside the code hash would let stale renders pass for fresh
    ones; the modules left out are the ones that decide no pixels (named here, so adding one
    is a decision)."""
    from plvo_bench.dataset.cache import CODE_DIRS, CODE_FILES

    decides_no_pixels = {
        "dataset/cache.py",  # keys; a change to what it keys bumps KEY_SCHEMA
        "dataset/reader.py",  # reads GT written by another condition back (bytes checked by the writer)
        "dataset/__init__.py",
        "jobs/__init__.py",
        "atomic.py",
        "errors.py",
        "paths.py",
        "provenance.py",
        "fingerprint.py",
        "scenario.py",  # keyed by content: the resolved scenario is part of the key
        "registry.py",
        "settings.py",
        "__init__.py",
    }
    keyed = set(CODE_FILES)
    unkeyed = {
        m for m in _render_job_imports() if m.split("/")[0] not in CODE_DIRS and m not in keyed
    } - decides_no_pixels
    assert not unkeyed, f"imported by the render job but not in the code hash: {sorted(unkeyed)}"
