"""Write and read the project's checkpoints: one plain-dict format for fitted models and MAEs.

Chapters "Spherical MAE" and "One-shot pericardium". A checkpoint is a dict of tensors, numbers,
strings, lists and dicts only, so `torch.load(weights_only=True)` reads it without running code.
Every record names its kind in "format"; writing is atomic (a temporary file, then a rename).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

FORMATS = {"mae": "wof_teach.mae/1",          # a spherical MAE (wof pretrain)
           "fit": "wof_teach.fit/1"}          # a one-shot fitted model (wof fit)
MADE_BY = {"mae": "wof pretrain", "fit": "wof fit"}


def save_checkpoint(record: dict[str, Any], path: str | Path) -> Path:
    """Write `record` to `path` all or nothing: a temporary file beside it, then os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        torch.save(record, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_checkpoint(path: str | Path, kind: str) -> dict[str, Any]:
    """The plain dict in checkpoint `path`, checked to be of `kind` ("mae" or "fit").

    Raises:
        FileNotFoundError: no file at `path`.
        ValueError: not a torch file, or a checkpoint of another kind (naming both kinds).
    """
    if kind not in FORMATS:
        raise ValueError(f"kind {kind!r}: expected one of {sorted(FORMATS)}")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    try:
        record = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for truncated or foreign files
        first_line = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise ValueError(f"{path}: not a readable torch checkpoint ({type(err).__name__}: {first_line})") from None
    found = record.get("format") if isinstance(record, dict) else None
    if found != FORMATS[kind]:
        other = next((k for k, f in FORMATS.items() if f == found), None)
        what = (f"a {other} checkpoint (made by {MADE_BY[other]})" if other
                else f"not a wof checkpoint (format {found!r})")
        raise ValueError(f"{path}: is {what}; expected a {kind} checkpoint (made by {MADE_BY[kind]})")
    return record
