"""`python -m data_synth cohort --kind heart|coronary --n N --seed S --out DIR [--style fatty|lean]`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from data_synth.cohort import KINDS, write_cohort
from data_synth.styles import DEFAULT_STYLE, STYLES
from wof_teach.io import SubjectError

EXIT_BAD_INPUT = 2


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m data_synth",
                                     description="Synthetic CCTA phantoms with exact ground truth.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("cohort", help="write N subject folders")
    p.add_argument("--kind", choices=KINDS, required=True, help="whole-heart scans or coronary patches")
    p.add_argument("--n", type=int, required=True, help="number of subjects")
    p.add_argument("--seed", type=int, default=0, help="cohort seed (same seed, same bytes)")
    p.add_argument("--out", type=Path, required=True, help="folder to write <kind>_000, ... into")
    p.add_argument("--overwrite", action="store_true", help="replace subject folders that exist")
    p.add_argument("--style", choices=STYLES, default=DEFAULT_STYLE,
                   help=f"phantom generator (default {DEFAULT_STYLE}; lean: heart scans only)")
    args = parser.parse_args(argv)
    if args.n < 1:
        parser.error(f"--n {args.n}: need at least one subject")
    try:
        for _ in tqdm(write_cohort(args.out, args.kind, args.n, args.seed, args.overwrite, style=args.style),
                      total=args.n, desc=f"{args.style} {args.kind} subjects", unit="subject"):
            pass
    except (SubjectError, ValueError) as err:
        print(f"data_synth cohort: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


if __name__ == "__main__":
    sys.exit(main())
