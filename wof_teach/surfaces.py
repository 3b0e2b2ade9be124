"""Meshes from radii, meshes back to voxel masks on an image grid, and mesh files.

Chapter "Message passing" (first end-to-end fit); the radii's median filter, chapter "One-shot
pericardium". Positions are world mm; voxelisation works in
the image's voxel index space, reached through the affine, so any rotated, anisotropic or
flipped grid gives the mask that lies under the mesh. Only numpy: no VTK at import or in use.
"""

from __future__ import annotations

from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from torch import Tensor

from wof_teach import raycast
from wof_teach.priors import Mesh, in_edge_table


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


RING_TABLE_KEY = "one_ring_table"    # Mesh.derived key of `one_ring_table`


def one_ring_table(mesh: Mesh) -> Tensor:
    """(V, 1 + D) int64: each vertex, then its neighbours, padded with V (none); D the largest degree.

    Kept on the mesh (`Mesh.derived`), so a template's table is built once. E.g. a triangle
    (0, 1, 2) gives [[0, 1, 2], [1, 0, 2], [2, 0, 1]].
    """
    def build(m: Mesh) -> Tensor:
        src = m.edge_index[0]
        padded_src = torch.cat([src, src.new_full((1,), m.n_vertices)])             # edge E: none
        neighbours = padded_src[in_edge_table(m.edge_index[1], m.n_vertices)]     # (V, D)
        return torch.cat([torch.arange(m.n_vertices)[:, None], neighbours], dim=1)

    return mesh.derived(RING_TABLE_KEY, build)


def ring_median_filter(values: Tensor, mesh: Mesh, threshold: float) -> Tensor:
    """Replace each value that lies further than `threshold` from its 1-ring median by that median.

    The median runs over the vertex and its neighbours (the lower median where they are an even
    number, as torch.nanmedian). A ray that caught the wrong edge is one vertex whose radius
    stands out from all its neighbours': the median removes it and leaves a surface that bends
    smoothly (a difference below the threshold) as it was.

    Args:
        values: (V,) or (V, C) per-vertex values, e.g. radii in mm.
        mesh: the template whose edges define the 1-rings.
        threshold: same unit as values; 0 replaces every value by its median.

    Returns:
        Tensor of values' shape and dtype.
    """
    if values.shape[0] != mesh.n_vertices:
        raise ValueError(f"values must have one row per mesh vertex ({mesh.n_vertices}), got {tuple(values.shape)}")
    table = one_ring_table(mesh).to(values.device)                                 # (V, 1 + D)
    columns = values.reshape(len(values), -1)                                      # (V, C)
    padded = torch.cat([columns, columns.new_full((1, columns.shape[1]), float("nan"))])   # row V: none
    median = padded[table].nanmedian(dim=1).values                                 # (V, 1 + D, C) -> (V, C)
    far = (columns - median).abs() > threshold
    return torch.where(far, median, columns).reshape(values.shape)


def voxelize(mesh: Mesh, affine: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """(I, J, K) bool: the voxel centres inside a closed mesh, on the grid `affine` describes.

    Scanline parity: the mesh is carried into voxel index coordinates, a line along axis 0 is cast
    through every (j, k) column of voxel centres, and a centre is inside when an odd number of
    faces cross its line before it. Each crossing is found by an exact, tie-consistent
    point-in-triangle test in the (j, k) plane (edge functions evaluated once per edge, and the
    top-left rule for lines through an edge or a vertex), so a line through a shared edge is
    counted once, never zero or two times: no leaks on closed meshes.

    An open mesh (a tube, a cylinder) is first capped: every loop of boundary edges is closed by a
    fan of triangles to the loop's centroid.

    Args:
        mesh: closed or open (tube) triangle mesh, world mm.
        affine: (4, 4) voxel index -> world mm of the target image.
        shape: (I, J, K) of the target image.
    """
    affine = np.asarray(affine, dtype=np.float64)
    if affine.shape != (4, 4) or len(shape) != 3:
        raise ValueError(f"voxelize needs a (4, 4) affine and an (I, J, K) shape, got "
                         f"{affine.shape} and {tuple(shape)}")
    vertices = mesh.vertices.detach().cpu().double().numpy()                           # (V, 3)
    ijk = np.linalg.solve(affine[:3, :3], (vertices - affine[:3, 3]).T).T              # (V, 3) voxel coords
    ijk, faces = _capped(ijk, mesh.faces.cpu().numpy())
    n_i, n_j, n_k = (int(n) for n in shape)
    tri, j, k, i_cross = _column_crossings(ijk, faces, n_j, n_k)
    first_after = np.clip(np.floor(i_cross).astype(np.int64) + 1, 0, n_i)             # (X,)
    # e.g. a crossing at i = 3.2 toggles voxels 4, 5, ...: voxel i is inside after odd toggles
    flat = (first_after * n_j + j) * n_k + k                                            # (X,)
    toggles = np.bincount(flat, minlength=(n_i + 1) * n_j * n_k).reshape(n_i + 1, n_j, n_k)
    return (np.cumsum(toggles[:n_i], axis=0, dtype=np.int32) % 2).astype(bool)         # (I, J, K)


def capped(mesh: Mesh) -> Mesh:
    """`mesh` closed: every loop of boundary edges (a tube's two ends) gets a fan of triangles to
    the loop's centroid, oriented like the mesh, as `voxelize` closes it; a closed mesh comes back
    with the same vertices and faces. Positions as in `mesh` (world mm)."""
    vertices = mesh.vertices.detach().cpu()
    points, faces = _capped(vertices.double().numpy(), mesh.faces.cpu().numpy())
    return Mesh(torch.as_tensor(points, dtype=vertices.dtype), torch.as_tensor(faces, dtype=torch.int64))


def _capped(points: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Close every boundary loop with a fan to its centroid: (V', 3) points, (F', 3) faces.

    A directed edge a -> b is on the boundary when no face has b -> a; the cap face (b, a, centre)
    then runs against it, so the cap keeps the mesh's orientation."""
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)                         # (3F, 2) a -> b
    n = len(points)
    key = directed[:, 0] * n + directed[:, 1]
    boundary = directed[~np.isin(directed[:, 1] * n + directed[:, 0], key)]       # (B, 2)
    if len(boundary) == 0:
        return points, faces
    graph = coo_matrix((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])), shape=(n, n))
    _, loop_of = connected_components(graph, directed=False)                       # (V,) component id
    loops, loop_idx = np.unique(loop_of[boundary[:, 0]], return_inverse=True)      # (L,), (B,)
    on_loop = np.unique(boundary.ravel())                                          # loop vertices
    sums = np.zeros((len(loops), 3))
    np.add.at(sums, np.searchsorted(loops, loop_of[on_loop]), points[on_loop])
    counts = np.bincount(np.searchsorted(loops, loop_of[on_loop]), minlength=len(loops))
    centres = sums / counts[:, None]                                               # (L, 3)
    caps = np.stack([boundary[:, 1], boundary[:, 0], n + loop_idx], axis=1)        # (B, 3)
    return np.vstack([points, centres]), np.vstack([faces, caps])


def _column_crossings(ijk: np.ndarray, faces: np.ndarray, n_j: int, n_k: int):
    """Where faces cross the lines (j, k) = integers, running along axis 0.

    Returns (X,) arrays: face index, j, k (int64) and the i coordinate of each crossing."""
    jk = ijk[:, 1:]                                                                # (V, 2)
    lo = np.clip(np.ceil(jk[faces].min(axis=1)), 0, [n_j, n_k]).astype(np.int64)  # (F, 2)
    hi = np.clip(np.floor(jk[faces].max(axis=1)), -1, [n_j - 1, n_k - 1]).astype(np.int64)
    size = np.maximum(hi - lo + 1, 0)                                              # (F, 2) lines per axis
    per_face = size[:, 0] * size[:, 1]                                             # (F,)
    tri = np.repeat(np.arange(len(faces)), per_face)                               # (C,) candidates
    offset = np.arange(len(tri)) - np.repeat(np.cumsum(per_face) - per_face, per_face)
    j = lo[tri, 0] + offset // size[tri, 1]                                        # (C,)
    k = lo[tri, 1] + offset % size[tri, 1]                                         # (C,)
    p = np.stack([j, k], axis=1).astype(np.float64)                                # (C, 2)
    # Edge e of face f runs faces[f, e] -> faces[f, e + 1]; evaluate it from its lower vertex id
    # to its higher one, so both faces on an edge compute the same number (then flip the sign).
    start, end = faces, np.roll(faces, -1, axis=1)                                 # (F, 3) each
    lower, upper = np.minimum(start, end), np.maximum(start, end)
    sign = np.where(start == lower, 1.0, -1.0)                                     # (F, 3)
    a, b = jk[lower[tri]], jk[upper[tri]]                                          # (C, 3, 2) each
    rel = p[:, None, :] - a                                                        # (C, 3, 2)
    edge = b - a                                                                   # (C, 3, 2)
    w = sign[tri] * (edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0])      # (C, 3)
    area2 = w.sum(axis=1)                                                          # (C,) twice signed area
    ccw = np.sign(area2)[:, None]                                                  # (C, 1)
    d = ccw[..., None] * sign[tri][..., None] * edge                               # (C, 3, 2) edge as run CCW
    top_left = (d[..., 1] < 0) | ((d[..., 1] == 0) & (d[..., 0] > 0))              # (C, 3)
    ccw_w = ccw * w
    inside = np.all((ccw_w > 0) | ((ccw_w == 0) & top_left), axis=1) & (area2 != 0)
    tri, j, k, w, area2 = tri[inside], j[inside], k[inside], w[inside], area2[inside]
    # w[:, e] is the edge function of edge e (from corner e to corner e + 1), which vanishes at
    # both of its corners: it is the barycentric weight of the opposite corner e + 2, times area2.
    i_corner = ijk[faces[tri], 0]                                                  # (X, 3)
    i_cross = (w[:, [1, 2, 0]] * i_corner).sum(axis=1) / area2                     # (X,)
    return tri, j, k, i_cross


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
