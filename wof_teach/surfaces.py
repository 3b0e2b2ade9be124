"""Meshes from radii, meshes back to voxel masks on an image grid, and mesh files.

Chapter "Message passing" (first end-to-end fit). Positions are world mm; voxelisation works in
the image's voxel index space, reached through the affine, so any rotated, anisotropic or
flipped grid gives the mask that lies under the mesh.
"""

from __future__ import annotations

from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pyvista as pv
import torch
from torch import Tensor

from wof_teach import raycast
from wof_teach.priors import Mesh


def mesh_from_radii(template: Mesh, origins_mm: Tensor, directions: Tensor, radii_mm: Tensor) -> Mesh:
    """The template with vertex v moved to origin_v + r_v * direction_v (connectivity unchanged).

    Args:
        template: the prior (icosphere, cylinder, tube) whose faces the result keeps.
        origins_mm: (V, 3) ray starts, world mm.
        directions: (V, 3) unit ray directions.
        radii_mm: (V,) distance along each ray, mm.
    """
    vertices = raycast.vertices_from_radii(origins_mm, directions, radii_mm)          # (V, 3)
    return Mesh(vertices.to(template.vertices.dtype), template.faces)


def voxelize(mesh: Mesh, affine: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """(I, J, K) bool: the voxel centres inside a closed mesh, on the grid `affine` describes.

    Uses VTK's polygon-to-stencil filter (through pyvista) on the mesh carried into voxel index
    coordinates.

    Args:
        mesh: closed triangle mesh, world mm.
        affine: (4, 4) voxel index -> world mm of the target image.
        shape: (I, J, K) of the target image.
    """
    affine = np.asarray(affine, dtype=np.float64)
    vertices = mesh.vertices.detach().cpu().double().numpy()
    ijk = np.linalg.solve(affine[:3, :3], (vertices - affine[:3, 3]).T).T              # (V, 3) voxel coords
    faces = mesh.faces.cpu().numpy()
    cells = np.hstack([np.full((len(faces), 1), 3), faces]).ravel()
    surface = pv.PolyData(ijk, cells)
    grid = pv.ImageData(dimensions=tuple(int(n) for n in shape), spacing=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0))
    stencil = surface.voxelize_binary_mask(reference_volume=grid)
    values = np.asarray(stencil.point_data[stencil.point_data.keys()[0]])
    return values.reshape(tuple(shape)[::-1]).transpose(2, 1, 0).astype(bool)        # VTK is x-fastest


# --- export -----------------------------------------------------------------------------------

MESH_FORMATS = (".vtp", ".stl", ".ply")


def write_mesh(mesh: Mesh, path: str | Path) -> Path:
    """Write a triangle mesh (world mm) as VTK XML PolyData (.vtp), binary STL or ASCII PLY.

    The format follows the suffix. Written without VTK, so the command needs no 3D stack; the
    .vtp is plain ASCII XML that ParaView, 3D Slicer, pyvista and `read_mesh` open.
    """
    path = Path(path)
    if path.suffix not in MESH_FORMATS:
        raise ValueError(f"{path}: unknown mesh format {path.suffix!r}; expected one of {MESH_FORMATS}")
    vertices = mesh.vertices.detach().cpu().double().numpy()                       # (V, 3)
    faces = mesh.faces.cpu().numpy()                                               # (F, 3)
    {".vtp": _write_vtp, ".stl": _write_stl, ".ply": _write_ply}[path.suffix](path, vertices, faces)
    return path


def read_mesh(path: str | Path) -> Mesh:
    """Read a .vtp written by `write_mesh` (ASCII VTK XML PolyData of triangles) back into a Mesh."""
    path = Path(path)
    try:
        root = ElementTree.parse(path).getroot()
        points = root.find("./PolyData/Piece/Points/DataArray")
        arrays = {a.get("Name"): a for a in root.findall("./PolyData/Piece/Polys/DataArray")}
        vertices = np.array(points.text.split(), dtype=np.float64).reshape(-1, 3)
        connectivity = np.array(arrays["connectivity"].text.split(), dtype=np.int64)
        offsets = np.array(arrays["offsets"].text.split(), dtype=np.int64)
    except (ElementTree.ParseError, AttributeError, KeyError, ValueError, OSError) as err:
        raise ValueError(f"{path}: not an ASCII VTK PolyData file as write_mesh writes it ({err})") from None
    if not np.array_equal(offsets, 3 * np.arange(1, len(offsets) + 1)):
        raise ValueError(f"{path}: holds polygons that are not all triangles")
    return Mesh(torch.as_tensor(vertices), torch.as_tensor(connectivity.reshape(-1, 3)))


def _numbers(values: np.ndarray, fmt: str) -> str:
    return " ".join(fmt % v for v in values.ravel())


def _write_vtp(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    offsets = 3 * np.arange(1, len(faces) + 1)
    path.write_text(
        '<?xml version="1.0"?>\n'
        '<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">\n<PolyData>\n'
        f'<Piece NumberOfPoints="{len(vertices)}" NumberOfVerts="0" NumberOfLines="0" '
        f'NumberOfStrips="0" NumberOfPolys="{len(faces)}">\n'
        '<Points><DataArray type="Float64" NumberOfComponents="3" format="ascii">\n'
        f'{_numbers(vertices, "%.6f")}\n</DataArray></Points>\n<Polys>\n'
        f'<DataArray type="Int64" Name="connectivity" format="ascii">\n{_numbers(faces, "%d")}\n</DataArray>\n'
        f'<DataArray type="Int64" Name="offsets" format="ascii">\n{_numbers(offsets, "%d")}\n</DataArray>\n'
        '</Polys>\n</Piece>\n</PolyData>\n</VTKFile>\n')


def _write_stl(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    corners = vertices[faces]                                                      # (F, 3, 3)
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])   # (F, 3)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), np.finfo(float).tiny)
    record = np.zeros(len(faces), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    record["n"], record["v"] = normals, corners
    with open(path, "wb") as f:
        f.write(b"wof-teach mesh, world mm".ljust(80, b" "))
        f.write(np.uint32(len(faces)).tobytes())
        f.write(record.tobytes())


def _write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    header = (f"ply\nformat ascii 1.0\ncomment wof-teach mesh, world mm\nelement vertex {len(vertices)}\n"
              "property double x\nproperty double y\nproperty double z\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    rows = "\n".join(" ".join(f"{c:.6f}" for c in v) for v in vertices)
    tris = "\n".join(f"3 {a} {b} {c}" for a, b, c in faces)
    path.write_text(header + rows + "\n" + tris + "\n")
