"""Assemble the JavaScript the built book serves itself, so pages work from file:// offline.

Run by `make book` after `npm ci --prefix tools/book_static`. It copies into
book/widgets_static/ (git-ignored, regenerated):

- require.js (requirejs 2.3.7) and a config.js that maps "anywidget" to the local copy;
- embed-amd.js of @jupyter-widgets/html-manager 1.0.6 with its font files;
- anywidget.js, the nbextension bundle of the installed anywidget Python package;
- mathjax/tex-svg.js (MathJax 3.2.2) with the components it loads on demand;
- each package's licence beside its files.

The folder is deliberately not called `_static`: Jupyter Book v1 adds a script tag for
every .js file in a `_static` folder, which would load these twice.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import anywidget

HERE = Path(__file__).resolve().parent
NODE_MODULES = HERE / "node_modules"
FONT_SUFFIXES = (".woff", ".woff2", ".ttf", ".eot", ".svg")
MATHJAX_PARTS = ("tex-svg.js", "input", "output", "ui", "a11y", "sre", "adaptors")

# Pages sit at different depths, so paths are taken from this script's own URL. The widget
# manager finds its fonts beside the URL that require.js gives its own module id.
CONFIG_JS = """// Written by tools/book_static/build.py: widget modules and fonts load from here, not a CDN.
(function () {
  var here = document.currentScript.src.replace(/[^\\/]*$/, "").replace(/\\/$/, "");
  require.config({paths: {
    "anywidget": here + "/anywidget",
    "@jupyter-widgets/html-manager/dist": here
  }});
})();
"""


def _copy(src: Path, dst: Path) -> None:
    if not src.exists():
        raise FileNotFoundError(f"{src}: missing; did `npm ci --prefix {HERE}` run?")
    dst.parent.mkdir(parents=True, exist_ok=True)
    if src.is_dir():
        shutil.copytree(src, dst, dirs_exist_ok=True)
    else:
        shutil.copy2(src, dst)


def build(out: Path) -> list[Path]:
    """Fill `out` with the book's local JavaScript and return the files written.

    Args:
        out: target folder, e.g. book/widgets_static; replaced as a whole.
    """
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)

    _copy(NODE_MODULES / "requirejs" / "require.js", tmp / "require.js")
    # requirejs ships no LICENSE file: its licence (MIT) is in require.js's header.
    (tmp / "LICENSE.requirejs").write_text(
        "require.js 2.3.7 (https://github.com/requirejs/requirejs), MIT licence: see the "
        "copyright header at the top of require.js.\n")

    manager = NODE_MODULES / "@jupyter-widgets" / "html-manager"
    for f in sorted((manager / "dist").iterdir()):
        # embed-amd.js is one bundle (no chunks); it loads the widget fonts beside it.
        if f.name in ("embed-amd.js", "embed.js.LICENSE.txt") or f.name.endswith(FONT_SUFFIXES):
            _copy(f, tmp / f.name)
    _copy(manager / "LICENSE", tmp / "LICENSE.html-manager")

    anywidget_js = Path(anywidget.__file__).parent / "nbextension" / "index.js"
    _copy(anywidget_js, tmp / "anywidget.js")
    (tmp / "LICENSE.anywidget").write_text(
        "anywidget (https://github.com/manzt/anywidget) is MIT licensed; anywidget.js is its "
        "nbextension bundle, copied from the installed Python package.\n"
    )

    mathjax = NODE_MODULES / "mathjax" / "es5"
    for part in MATHJAX_PARTS:
        if (mathjax / part).exists():
            _copy(mathjax / part, tmp / "mathjax" / part)
    _copy(NODE_MODULES / "mathjax" / "LICENSE", tmp / "mathjax" / "LICENSE")

    (tmp / "config.js").write_text(CONFIG_JS)

    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)
    return sorted(p for p in out.rglob("*") if p.is_file())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="target folder")
    args = parser.parse_args(argv)
    files = build(args.out)
    size_mb = sum(f.stat().st_size for f in files) / 1e6
    print(f"    {len(files)} files, {size_mb:.1f} MB in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
