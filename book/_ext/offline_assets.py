"""Sphinx extension: keep every page free of CDN references.

Jupyter Book v1 always loads sphinx-thebe, whose inline script names a thebe build on unpkg.com
even though live code on the page is switched off in _config.yml (`launch_buttons.thebe: false`).
This drops thebe's scripts from each page, so a page opened from file:// refers to nothing
outside the book. MathJax, require.js and the widget manager come from book/widgets_static.
"""

from __future__ import annotations

from typing import Any


def _is_thebe(script: Any) -> bool:
    body = getattr(script, "attributes", {}).get("body", "")
    return "thebe" in str(getattr(script, "filename", script)) or "THEBE_JS_URL" in body


def _drop_thebe(app: Any, pagename: str, templatename: str, context: dict, doctree: Any) -> None:
    scripts = context.get("script_files")
    if scripts:
        scripts[:] = [s for s in scripts if not _is_thebe(s)]


def setup(app: Any) -> dict:
    app.connect("html-page-context", _drop_thebe)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
