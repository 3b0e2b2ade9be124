"""Read and write NRRD images (the format of ASOCA and 3D Slicer) with their geometry in world mm.

Chapter "Your own data". An NRRD file names its own frame ("left-posterior-superior" in ASOCA);
reading turns it into the project's frame (nibabel RAS+), writing names the frame it was asked
for. Only what scans need: 3D, raw or gzip, the integer and float types of NRRD_TYPES, a
space-directions matrix. A bad file is one SubjectError whose message starts with its path."""

from __future__ import annotations

import gzip
import os
import re
import secrets
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .save import GZIP_LEVEL, GZIP_MTIME
from .subject import PathLike, _error

LPS = "left-posterior-superior"  # DICOM's patient frame, ASOCA's and 3D Slicer's NRRD space
RAS = "right-anterior-superior"  # nibabel's and this project's world frame
NRRD_SPACES = {LPS: LPS, "lps": LPS, RAS: RAS, "ras": RAS}
LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])  # one point named in the other frame (its own inverse)
NRRD_MAGIC = b"NRRD000"
NRRD_TYPES = {  # numpy dtype -> the NRRD type names that mean it (the first is the one we write)
    "i1": ("signed char", "int8", "int8_t"), "u1": ("unsigned char", "uchar", "uint8", "uint8_t"),
    "i2": ("short", "short int", "signed short", "signed short int", "int16", "int16_t"),
    "u2": ("unsigned short", "ushort", "unsigned short int", "uint16", "uint16_t"),
    "i4": ("int", "signed int", "int32", "int32_t"), "u4": ("unsigned int", "uint", "uint32", "uint32_t"),
    "f4": ("float",), "f8": ("double",)}
NRRD_ENCODINGS = {"raw": "raw", "gzip": "gzip", "gz": "gzip"}
_DTYPE_OF = {name: code for code, names in NRRD_TYPES.items() for name in names}



class NrrdImage(NamedTuple):
    """A 3D NRRD image with its geometry in the project's frame."""

    values: np.ndarray  # (I, J, K) in the file's type; axis 0 is the NRRD's fastest axis
    affine: np.ndarray  # (4, 4) float64 voxel index -> world mm, RAS+ (converted from `space`)
    space: str  # the file's frame, LPS or RAS (full names)


def nrrd_affine(directions: np.ndarray, origin: np.ndarray, space: str) -> np.ndarray:
    """The RAS+ affine of an NRRD header's `space directions`, `space origin` and `space`.

    Args:
        directions: (3, 3) one row per voxel axis, as the header lists them: row n is the step in
            mm, in `space`, from voxel index n to n + 1 along axis n.
        origin: (3,) the centre of voxel (0, 0, 0), mm in `space`.
        space: LPS or RAS (full name or abbreviation).

    Returns:
        (4, 4) voxel index -> world mm, RAS+: x_ras = A @ [i, j, k, 1].
    """
    frame = NRRD_SPACES.get(str(space).strip().lower())
    if frame is None:
        raise ValueError(f"space {space!r}: expected {LPS!r} or {RAS!r} (or LPS/RAS)")
    affine = np.eye(4)
    affine[:3, :3] = np.asarray(directions, dtype=np.float64).T  # rows in the header -> columns
    affine[:3, 3] = np.asarray(origin, dtype=np.float64)
    return LPS_TO_RAS @ affine if frame == LPS else affine  # e.g. LPS (10, 20, -30) -> RAS (-10, -20, -30)


def read_nrrd(path: PathLike) -> NrrdImage:
    """Read a 3D NRRD with its data attached, raw or gzip encoded (what ASOCA ships).

    Needs `space` (LPS or RAS), `space directions` and `space origin`; detached data, byte or
    line skips, and other encodings are refused with a message saying so.

    Raises:
        SubjectError: missing file, not an NRRD, an unsupported header, or a payload whose size
            does not match `sizes` and `type`.
    """
    path = Path(path)
    if not path.is_file():
        raise _error(path, "missing; expected an NRRD image (.nrrd)")
    raw = path.read_bytes()
    if not raw.startswith(NRRD_MAGIC):
        raise _error(path, f"not an NRRD file: starts with {raw[:8]!r}, expected {NRRD_MAGIC!r}x")
    blank = re.search(rb"\r?\n\r?\n", raw)  # the header ends at the first empty line
    if blank is None:
        raise _error(path, "no empty line ends the header; is the file truncated?")
    fields = _header_fields(raw[:blank.start()].decode("latin-1"), path)
    for key in ("data file", "datafile", "byte skip", "byteskip", "line skip", "lineskip"):
        if fields.get(key, "0") != "0":
            raise _error(path, f"'{key}: {fields[key]}' is not supported: save the image as one "
                               f".nrrd with its data attached (3D Slicer: File > Save, .nrrd)")
    for key in ("type", "dimension", "sizes", "encoding", "space", "space directions", "space origin"):
        if key not in fields:
            hint = " (it has 'spacings': an image without an orientation)" if "spacings" in fields else ""
            raise _error(path, f"header has no '{key}' field{hint}; expected a 3D oriented NRRD")
    sizes = tuple(int(s) for s in fields["sizes"].split() if s.isdigit() and int(s) > 0)
    if fields["dimension"] != "3" or len(sizes) != 3 or len(fields["sizes"].split()) != 3:
        raise _error(path, f"dimension {fields['dimension']}, sizes {fields['sizes']}; expected a 3D image")
    dtype = _nrrd_dtype(fields, path)
    space = NRRD_SPACES.get(fields["space"].lower())
    if space is None:
        raise _error(path, f"space '{fields['space']}': expected {LPS} or {RAS}")
    if any(u != "mm" for u in fields.get("space units", "").replace('"', "").split()):
        raise _error(path, f"space units {fields['space units']}; expected mm")
    directions = _vectors(fields["space directions"], 3, path, "space directions")  # (3, 3)
    origin = _vectors(fields["space origin"], 1, path, "space origin")[0]  # (3,)
    data = _decoded(raw[blank.end():], fields["encoding"], path)
    expected = int(np.prod(sizes)) * dtype.itemsize
    if len(data) != expected:
        raise _error(path, f"payload has {len(data)} bytes; sizes {sizes} of {fields['type']} need "
                           f"{expected}. Is the file truncated?")
    # NRRD lists the fastest axis first, so the bytes are Fortran order over (I, J, K).
    values = np.frombuffer(data, dtype=dtype).reshape(sizes, order="F")  # (I, J, K)
    return NrrdImage(values.astype(dtype.newbyteorder("=")), nrrd_affine(directions, origin, space), space)


def write_nrrd(path: PathLike, values: np.ndarray, affine: np.ndarray, *, space: str = LPS,
               encoding: str = "gzip") -> Path:
    """Write a 3D image as an NRRD file (atomically), its geometry stated in `space`.

    Args:
        path: the .nrrd file to write.
        values: (I, J, K) voxels of one of the NRRD_TYPES dtypes; axis 0 becomes the fastest axis.
        affine: (4, 4) voxel index -> world mm, RAS+ (converted to `space` in the header).
        space: LPS (ASOCA's and DICOM's frame, the default) or RAS.
        encoding: "gzip" or "raw".
    """
    path, values = Path(path), np.asarray(values)
    frame, enc = NRRD_SPACES.get(space.lower()), NRRD_ENCODINGS.get(encoding.lower())
    if frame is None or enc is None or values.ndim != 3 or values.dtype.str[1:] not in NRRD_TYPES:
        raise ValueError(f"{path}: need a 3D array of {sorted(NRRD_TYPES)}, space LPS or RAS and "
                         f"encoding raw or gzip; got {values.dtype} {values.shape}, {space!r}, {encoding!r}")
    affine = np.asarray(affine, dtype=np.float64)
    in_space = LPS_TO_RAS @ affine if frame == LPS else affine  # (4, 4) voxel -> mm in `space`
    vector = lambda v: "(" + ",".join(repr(float(x) + 0.0) for x in v) + ")"  # repr: exact; + 0.0: no -0.0
    header = "\n".join([
        "NRRD0004", "# written by wof_teach.io.convert", f"type: {NRRD_TYPES[values.dtype.str[1:]][0]}",
        "dimension: 3", f"space: {frame}", "sizes: " + " ".join(str(n) for n in values.shape),
        "space directions: " + " ".join(vector(in_space[:3, n]) for n in range(3)),
        "kinds: domain domain domain", "endian: little", f"encoding: {enc}",
        f"space origin: {vector(in_space[:3, 3])}"]) + "\n\n"
    data = values.astype(values.dtype.newbyteorder("<")).tobytes(order="F")  # fastest axis first
    if enc == "gzip":
        data = gzip.compress(data, compresslevel=GZIP_LEVEL, mtime=GZIP_MTIME)
    tmp = path.with_name(f".{path.name}.tmp-{secrets.token_hex(4)}")
    try:
        tmp.write_bytes(header.encode("latin-1") + data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _header_fields(text: str, path: Path) -> dict[str, str]:
    """`field: value` lines -> {field: value}; comments (#) and key:=value pairs are skipped."""
    fields = {}
    for line in text.splitlines()[1:]:  # line 0 is the magic NRRD000x
        if line.startswith("#") or ":=" in line.split(": ", 1)[0] or not line.strip():
            continue
        key, sep, value = line.partition(": ")
        if not sep:
            raise _error(path, f"header line {line!r} is not 'field: value'")
        fields[key.strip().lower()] = value.strip()
    return fields


def _nrrd_dtype(fields: Mapping[str, str], path: Path) -> np.dtype:
    code = _DTYPE_OF.get(fields["type"].lower())
    if code is None:
        raise _error(path, f"type '{fields['type']}' is not supported; expected one of "
                           f"{[names[0] for names in NRRD_TYPES.values()]}")
    endian = fields.get("endian", "little" if code[1] == "1" else "")
    if endian not in ("little", "big"):
        raise _error(path, f"endian '{endian}': a {fields['type']} image needs 'endian: little' or big")
    return np.dtype(("<" if endian == "little" else ">") + code)


def _vectors(text: str, n: int, path: Path, field: str) -> np.ndarray:
    """'(a,b,c) (d,e,f) ...' -> (n, 3) float64."""
    groups = re.findall(r"\(([^)]*)\)", text)
    try:
        rows = np.array([[float(x) for x in g.split(",")] for g in groups], dtype=np.float64)
    except ValueError:
        rows = np.zeros((0, 0))
    if rows.shape != (n, 3) or not np.all(np.isfinite(rows)):
        raise _error(path, f"'{field}: {text}': expected {n} vector(s) (x,y,z) of finite mm")
    return rows


def _decoded(payload: bytes, named: str, path: Path) -> bytes:
    encoding = NRRD_ENCODINGS.get(named.lower())
    if encoding not in ("raw", "gzip"):
        raise _error(path, f"encoding '{named}' is not supported; expected raw or gzip")
    if encoding == "raw":
        return payload
    try:
        return zlib.decompress(payload, zlib.MAX_WBITS | 32)  # 32: accept a gzip or a zlib header
    except zlib.error as err:
        raise _error(path, f"gzip payload does not decompress ({err}); is the file truncated?") from None
