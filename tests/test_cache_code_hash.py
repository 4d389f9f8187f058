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
