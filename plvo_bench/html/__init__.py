"""Static HTML pages (Jinja2 templates in ``templates/``, inline CSS/JS from ``static/``).

Pages are self-contained: styles and the sort script are inlined, images are files in the
same folder, a Content-Security-Policy forbids any other fetch, and :func:`render_page`
refuses to write a page that references an http(s) or protocol-relative URL. Tables are
sortable in the page (``static/table.js``; ``#sort=KEY[:desc]`` sorts on load).
"""

from .pages import Cell, Column, HtmlError, Row, Table, render_page, write_leaderboard_page

__all__ = ["Cell", "Column", "Row", "Table", "HtmlError", "render_page", "write_leaderboard_page"]
