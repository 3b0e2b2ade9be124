"""The `wof` command: one entry point for the library's long-running steps.

Chapter "Introduction" (set-up). Subcommands are added as the library grows (DESIGN.md lists
pretrain, fit, predict and evaluate); each turns bad input into one line on stderr naming the
file or argument and what is wrong, with exit code 2.

    wof --version
    wof doctor          check that this machine can run the book (torch, off-screen 3D)
"""

from __future__ import annotations

import argparse
import platform
import sys
from importlib import metadata
from typing import Callable, Sequence

EXIT_OK = 0
EXIT_FAILED_CHECK = 1
EXIT_BAD_INPUT = 2


def _version() -> str:
    try:
        return metadata.version("wof-teach")
    except metadata.PackageNotFoundError:  # running from a source tree that is not installed
        return "unknown"


def _check_torch() -> str:
    import torch

    x = torch.linspace(0.0, 1.0, 5, dtype=torch.float64)
    if not torch.allclose(x.sum(), torch.tensor(2.5, dtype=torch.float64)):
        raise RuntimeError("torch arithmetic gave a wrong sum")
    return f"torch {torch.__version__}, {torch.get_num_threads()} threads"


def _check_offscreen_3d() -> str:
    import numpy as np

    from wof_teach import viz

    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    view = viz.render_static(viz.scene((vertices, faces), window_size=(160, 120)))
    if len(view.png) < 500 or len(view.vtkjs_html) < 100_000:
        raise RuntimeError("the off-screen render came back empty")
    return f"PNG {len(view.png) / 1e3:.0f} kB, vtk.js page {len(view.vtkjs_html) / 1e6:.1f} MB"


CHECKS: dict[str, Callable[[], str]] = {
    "torch": _check_torch,
    "off-screen 3D (pyvista/VTK)": _check_offscreen_3d,
}


def doctor(args: argparse.Namespace) -> int:
    """Run every check in CHECKS and print one line each; exit 1 if any failed."""
    print(f"wof-teach {_version()} on Python {platform.python_version()} ({platform.machine()})")
    failed = 0
    for name, check in CHECKS.items():
        try:
            print(f"  ok    {name}: {check()}")
        except Exception as err:  # report every failing check, not just the first
            failed += 1
            print(f"  FAIL  {name}: {type(err).__name__}: {err}")
    return EXIT_FAILED_CHECK if failed else EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wof", description="World of Forms, taught: one-shot "
                                     "surface meshing in coronary CT angiography.")
    parser.add_argument("--version", action="version", version=f"wof-teach {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("doctor", help="check that this machine can run the library and the book")
    p.set_defaults(run=doctor)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "run", None) is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return args.run(args)
    except (ValueError, FileNotFoundError) as err:
        print(f"wof {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
