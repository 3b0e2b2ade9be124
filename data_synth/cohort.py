"""Write synthetic subjects to disk: one subject folder per seed, with the exact truth beside it.

Chapter "Synthetic CCTA". Each folder follows DESIGN.md (image, masks, landmarks, centerlines)
and adds `truth/phantom.json`: the phantom's anatomy and the scan's pose, enough for
`load_truth` to rebuild every implicit shape exactly.

    python -m data_synth cohort --kind heart --n 5 --seed 0 --out data/heart
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Iterator

import numpy as np

from data_synth import render
from data_synth.phantom import Phantom, to_plain
from data_synth.render import ScanParams
from wof_teach import io

TRUTH_FILE = "truth/phantom.json"
KINDS = ("heart", "coronary")


def subject_seeds(seed: int, n: int) -> list[int]:
    """n independent 63-bit seeds derived from one cohort seed (numpy SeedSequence)."""
    children = np.random.SeedSequence(seed).spawn(n)
    return [int(c.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1)) for c in children]


def make_subject(kind: str, seed: int, spacing_mm: np.ndarray | None = None) -> tuple[io.Subject, dict]:
    """One subject of `kind` from `seed`: the subject and its truth record (JSON-ready)."""
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r}: expected one of {KINDS}")
    phantom = Phantom.draw(seed)
    rng = np.random.default_rng([seed, KINDS.index(kind)])     # the scan's own stream
    make = render.heart_subject if kind == "heart" else render.coronary_subject
    subject, scan = make(phantom, rng, spacing_mm)
    return subject, truth_record(kind, seed, phantom, scan)


def truth_record(kind: str, seed: int, phantom: Phantom, scan: ScanParams) -> dict:
    """What truth/phantom.json holds: enough to rebuild the phantom and the scan exactly."""
    return {"kind": kind, "seed": seed, "phantom": phantom.to_dict(), "scan": to_plain(asdict(scan))}


def truth_json(record: dict) -> str:
    """The text of truth/phantom.json for a truth_record (full float precision)."""
    return json.dumps(record, indent=1) + "\n"


def write_subject(out: Path, kind: str, seed: int, spacing_mm: np.ndarray | None = None,
                  overwrite: bool = False) -> Path:
    """Make one subject and write it to `out` (all or nothing)."""
    subject, truth = make_subject(kind, seed, spacing_mm)
    return io.save_subject(subject, out, overwrite=overwrite, extra_files={TRUTH_FILE: truth_json(truth)})


def write_cohort(out: Path, kind: str, n: int, seed: int, overwrite: bool = False) -> Iterator[Path]:
    """Write n subjects as out/<kind>_000, out/<kind>_001, ...; yields each folder when written."""
    if n < 1:
        raise ValueError(f"--n {n}: need at least one subject")
    for i, s in enumerate(subject_seeds(seed, n)):
        yield write_subject(Path(out) / f"{kind}_{i:03d}", kind, s, overwrite=overwrite)


def load_truth(subject_dir: Path) -> tuple[Phantom, ScanParams]:
    """The exact phantom and scan behind a data_synth subject folder."""
    path = Path(subject_dir) / TRUTH_FILE
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        raise io.SubjectError(f"{path}: missing; only data_synth subjects carry exact truth") from None
    except json.JSONDecodeError as err:
        raise io.SubjectError(f"{path}: not valid JSON (line {err.lineno}, column {err.colno})") from None
    scan = record["scan"]
    return Phantom.from_dict(record["phantom"]), ScanParams(
        kind=scan["kind"], spacing_mm=np.array(scan["spacing_mm"]), rotation=np.array(scan["rotation"]),
        flips=np.array(scan["flips"]), fwhm_mm=scan["fwhm_mm"], noise_hu=scan["noise_hu"],
        noise_correlation_mm=scan["noise_correlation_mm"], vessel=scan["vessel"])
