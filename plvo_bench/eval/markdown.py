"""One rule for putting text into a Markdown table cell: labels come from user configs and
plug-ins, so a ``|`` must not split the row, a newline must not end the table (a ``# `` line
after it would become a heading), and HTML must stay text (Markdown passes raw HTML through)."""

from __future__ import annotations

from typing import Any

_HTML = str.maketrans({"&": "&amp;", "<": "&lt;", ">": "&gt;"})


def md_cell(x: Any) -> str:
    """``x`` as the text of one table cell: one line, pipes escaped, HTML inert."""
    s = " ".join(str(x).splitlines())  # every line break (\\n, \\r, \\u2028, ...) becomes a space
    return s.translate(_HTML).replace("|", "\\|")
