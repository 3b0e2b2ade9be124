"""Write synthetic subjects to disk: one subject folder per seed, with the exact truth beside it.

Chapter "Synthetic CCTA". Each folder follows DESIGN.md (image, masks, landmarks, centerlines)
and adds `truth/phantom.json`: the phantom's anatomy and the scan's pose, enough for
`load_truth` to rebuild every implicit shape exactly. `style` picks the generator
(data_synth.styles: "fatty", the default, or "lean"); the default's records carry no style key,
so its files are byte for byte what they were before styles existed.

    python -m data_synth cohort --kind heart --n 5 --seed 0 --out data/heart [--style lean]
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Iterator

import numpy as np

from data_synth import styles
from data_synth.lean_phantom import LeanPhantom
from data_synth.lean_render import LeanScanParams
from data_synth.phantom import Phantom, to_plain
from data_synth.render import ScanParams
from data_synth.styles import DEFAULT_STYLE
from wof_teach import io

TRUTH_FILE = "truth/phantom.json"
KINDS = ("heart", "coronary")


def subject_seeds(seed: int, n: int) -> list[int]:
    """n independent 63-bit seeds derived from one cohort seed (numpy SeedSequence)."""
    children = np.random.SeedSequence(seed).spawn(n)
    return [int(c.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1)) for c in children]


def make_subject(kind: str, seed: int, spacing_mm: np.ndarray | None = None, *,
                 style: str = DEFAULT_STYLE) -> tuple[io.Subject, dict]:
    """One subject of `kind` from `seed` in `style`: the subject and its truth record (JSON-ready)."""
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r}: expected one of {KINDS}")
    styles.check_kind(style, kind)
    phantom = styles.draw_phantom(style, seed)
    subject, scan = styles.make_scan(style, kind, KINDS.index(kind), phantom, seed, spacing_mm)
    return subject, truth_record(kind, seed, phantom, scan, style=style)


def truth_record(kind: str, seed: int, phantom: Phantom | LeanPhantom, scan: ScanParams | LeanScanParams, *,
                 style: str = DEFAULT_STYLE) -> dict:
    """What truth/phantom.json holds: enough to rebuild the phantom and the scan exactly.

    The default style's record has no "style" key (its bytes predate styles); others name theirs.
    """
    record = {"kind": kind, "seed": seed, "phantom": phantom.to_dict(), "scan": to_plain(asdict(scan))}
    return record if style == DEFAULT_STYLE else {"kind": kind, "style": style, **record}


def truth_json(record: dict) -> str:
    """The text of truth/phantom.json for a truth_record (full float precision)."""
    return json.dumps(record, indent=1) + "\n"


def write_subject(out: Path, kind: str, seed: int, spacing_mm: np.ndarray | None = None,
                  overwrite: bool = False, *, style: str = DEFAULT_STYLE) -> Path:
    """Make one subject of `style` and write it to `out` (all or nothing)."""
    subject, truth = make_subject(kind, seed, spacing_mm, style=style)
    return io.save_subject(subject, out, overwrite=overwrite, extra_files={TRUTH_FILE: truth_json(truth)})


def write_cohort(out: Path, kind: str, n: int, seed: int, overwrite: bool = False, *,
                 style: str = DEFAULT_STYLE) -> Iterator[Path]:
    """Write n subjects as out/<kind>_000, out/<kind>_001, ...; yields each folder when written."""
    if n < 1:
        raise ValueError(f"--n {n}: need at least one subject")
    styles.check_kind(style, kind)                 # before the first folder, not after it
    for i, s in enumerate(subject_seeds(seed, n)):
        yield write_subject(Path(out) / f"{kind}_{i:03d}", kind, s, overwrite=overwrite, style=style)


def load_truth(subject_dir: Path) -> tuple[Phantom | LeanPhantom, ScanParams | LeanScanParams]:
    """The exact phantom and scan behind a data_synth subject folder, of either style."""
    path = Path(subject_dir) / TRUTH_FILE
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        raise io.SubjectError(f"{path}: missing; only data_synth subjects carry exact truth") from None
    except json.JSONDecodeError as err:
        raise io.SubjectError(f"{path}: not valid JSON (line {err.lineno}, column {err.colno})") from None
    try:
        style = styles.check_style(record.get("style", DEFAULT_STYLE))
    except ValueError as err:
        raise io.SubjectError(f"{path}: {err}") from None
    return styles.phantom_from_dict(record["phantom"]), styles.scan_from_dict(style, record["scan"])
