"""Build the book in three steps: stage the sources, execute every chapter once, render.

`make book` and `make test` call this; tests/test_book_pipeline.py calls the same steps on a
throwaway copy of a chapter to show that a failing cell fails the build.

    python tools/book.py stage   --src . --stage _book_stage
    python tools/book.py execute --stage _book_stage          # nbmake, 2 workers
    python tools/book.py render  --stage _book_stage --out .  # strict: -W -n --keep-going

The stage is not under _build/: nbmake refuses to collect notebooks below a folder of that name.
Chapters are committed without outputs. `execute` runs each notebook once with nbmake and
writes the outputs into the staged copy; `render` then builds the HTML from those outputs
with execution off, so no chapter runs twice. A failing cell stops `execute`; a warning
(stderr in a page, a broken reference) stops `render`.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

BOOK_FILES = ("_config.yml", "_toc.yml")
BOOK_DIRS = ("book",)
SKIP = shutil.ignore_patterns(".ipynb_checkpoints", "__pycache__", "_build", "*.pyc")
CELL_TIMEOUT_S = 600


LIBRARIES = ("wof_teach", "data_synth")    # their .py files, for the chapters' literalinclude


def _only_python(folder: str, names: list[str]) -> list[str]:
    """shutil.copytree's ignore: keep sub-folders and .py files, skip everything else."""
    return [n for n in names if n == "__pycache__" or not (n.endswith(".py") or (Path(folder) / n).is_dir())]


def stage(src: Path, stage_dir: Path) -> list[Path]:
    """Copy the book sources to `stage_dir` with execution switched off in its _config.yml.

    Returns the staged notebooks.
    """
    missing = [name for name in (*BOOK_FILES, *BOOK_DIRS) if not (src / name).exists()]
    if missing:
        raise FileNotFoundError(f"{src}: not a book source folder, missing {missing}")
    if stage_dir.exists():
        shutil.rmtree(stage_dir)
    stage_dir.mkdir(parents=True)
    for name in BOOK_FILES:
        shutil.copy2(src / name, stage_dir / name)
    for name in BOOK_DIRS:
        shutil.copytree(src / name, stage_dir / name, ignore=SKIP)
    # The libraries' Python sources, for the chapters' literalinclude (only .py: no stray pages).
    for library in LIBRARIES:
        if (src / library).is_dir():                  # a throwaway test book has none
            shutil.copytree(src / library, stage_dir / library, ignore=_only_python)

    config_path = stage_dir / "_config.yml"
    config = yaml.safe_load(config_path.read_text())
    config.setdefault("execute", {})["execute_notebooks"] = "off"
    config_path.write_text(yaml.safe_dump(config, sort_keys=False))
    return sorted(stage_dir.rglob("*.ipynb"))


def execute(stage_dir: Path, workers: int = 2) -> int:
    """Run every staged notebook once with nbmake, writing outputs in place. Returns pytest's code."""
    stage_dir = stage_dir.resolve()
    notebooks = sorted(stage_dir.rglob("*.ipynb"))
    if not notebooks:
        raise FileNotFoundError(f"{stage_dir}: no notebooks to execute; run `stage` first")
    cmd = [
        sys.executable, "-m", "pytest", "--nbmake", "--overwrite",
        f"--nbmake-timeout={CELL_TIMEOUT_S}", "-p", "no:cacheprovider",
        "-o", "addopts=", "-q", "--rootdir", str(stage_dir),
        "--durations=0", "--durations-min=1",     # each chapter's execution time, printed
    ]
    env = dict(os.environ)
    if workers > 1 and len(notebooks) > 1:
        cmd += ["-n", str(min(workers, len(notebooks)))]
        # one kernel per core: more threads per kernel only makes them fight over the cores
        threads = max(1, (os.cpu_count() or 1) // min(workers, len(notebooks)))
        env.setdefault("OMP_NUM_THREADS", str(threads))
        env.setdefault("MKL_NUM_THREADS", str(threads))
    return subprocess.call([*cmd, *map(str, notebooks)], cwd=stage_dir, env=env)


def render(stage_dir: Path, out: Path) -> int:
    """Build HTML from the executed staged notebooks, strictly. Returns jupyter-book's code."""
    jupyter_book = Path(sys.executable).with_name("jupyter-book")
    cmd = [str(jupyter_book), "build", str(stage_dir), "--path-output", str(out),
           "-W", "-n", "--keep-going"]
    return subprocess.call(cmd)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="step", required=True)
    p = sub.add_parser("stage")
    p.add_argument("--src", type=Path, default=Path("."))
    p.add_argument("--stage", type=Path, required=True)
    p = sub.add_parser("execute")
    p.add_argument("--stage", type=Path, required=True)
    p.add_argument("--workers", type=int, default=int(os.environ.get("WOF_WORKERS", "2")))
    p = sub.add_parser("render")
    p.add_argument("--stage", type=Path, required=True)
    p.add_argument("--out", type=Path, default=Path("."))
    args = parser.parse_args(argv)

    if args.step == "stage":
        notebooks = stage(args.src, args.stage)
        print(f"    staged {len(notebooks)} notebooks in {args.stage}")
        return 0
    if args.step == "execute":
        return execute(args.stage, args.workers)
    return render(args.stage, args.out)


if __name__ == "__main__":
    sys.exit(main())
