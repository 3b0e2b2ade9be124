"""Meshes the conventional way: marching cubes on a voxel mask (and remeshed), to compare with.

Chapters "Synthetic CCTA" and "Measuring a segmentation". Vertices are world mm: marching cubes
runs in voxel index space and the image affine carries the result into the world, so rotated,
anisotropic and flipped grids all give correctly placed, outward-oriented surfaces.

The paper remeshes marching-cubes output with Geogram (appendix A.4: 5124 vertices for the
pericardium, 10248 for the myocardium, anisotropy 1, pre/post repair). Geogram is not on PyPI, so
`remeshed_marching_cubes` uses MeshLab's isotropic explicit remeshing (pymeshlab) after Taubin
smoothing: the same aim (near-equilateral triangles of one edge length on the same surface), not
the same algorithm (Geogram places points by a centroidal Voronoi tessellation).
"""

from __future__ import annotations

import numpy as np
from skimage import measure

MASK_LEVEL = 0.5
PAPER_VERTICES = {"pericardium": 5124, "lv_myocardium": 10248}  # appendix A.4, Geogram targets
SMOOTHING_STEPS = 20          # Taubin steps that take the voxel staircase off before remeshing
REMESH_ITERATIONS = 10        # MeshLab's default: split / collapse / flip / relax rounds
REMESH_FEATURE_DEG = 180.0    # keep no crease: the staircase's 45-90 degree edges are not features
REMESH_ROUNDS = 3             # edge-length corrections to reach the vertex count
VERTEX_COUNT_RTOL = 0.05      # accept a remeshed count within 5 % of the target


def marching_cubes(mask: np.ndarray, affine: np.ndarray, level: float = MASK_LEVEL, *,
                   in_voxels: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The surface of a binary mask as a closed, outward-oriented triangle mesh in world mm.

    The mask is padded by one empty voxel on every side, so a structure touching the image
    border still gives a closed surface (capped at the border).

    Args:
        mask: (I, J, K) bool or 0/1, True = inside.
        affine: (4, 4) voxel index -> world mm.
        level: iso-value between 0 and 1 (0.5: the surface halfway between voxel centres).
        in_voxels: return vertices in voxel index coordinates instead of world mm (same faces).
            On a 0/1 mask marching cubes puts many faces exactly against each other (at
            half-voxel positions); in index space exact predicates see them touch, while the
            rounding of the affine map can make them appear to cross by 1e-15 mm. A non-singular
            affine map preserves whether two triangles intersect, so count self-intersections
            of marching-cubes meshes here.

    Returns:
        vertices (V, 3) world mm and faces (F, 3) int64 with normals pointing out of the mask.
    """
    mask = np.asarray(mask)
    if mask.ndim != 3:
        raise ValueError(f"mask must be 3D (I, J, K), got shape {mask.shape}")
    if not mask.any():
        raise ValueError("mask is empty: there is no surface to extract")
    padded = np.pad(mask.astype(np.float32), 1)
    verts_vox, faces, _, _ = measure.marching_cubes(padded, level=level)
    verts_vox -= 1.0                                                         # undo the padding
    vertices = verts_vox @ affine[:3, :3].T + affine[:3, 3]                  # (V, 3) world mm
    faces = faces.astype(np.int64)
    if signed_volume_mm3(vertices, faces) < 0:                               # affine or skimage flipped it
        faces = faces[:, ::-1].copy()
    return (np.ascontiguousarray(verts_vox, dtype=np.float64) if in_voxels else vertices), faces


def signed_volume_mm3(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed triangle mesh, positive when its faces point outward (mm^3)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))                     # (F, 3) each
    return float(np.einsum("fi,fi->f", a, np.cross(b, c)).sum() / 6.0)


def remeshed_marching_cubes(mask: np.ndarray, affine: np.ndarray, n_vertices: int, *,
                            smoothing_steps: int = SMOOTHING_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes, Taubin smoothing, then isotropic remeshing to about `n_vertices` vertices.

    The target edge length L follows from the area A: a closed mesh of V vertices has about 2V
    equilateral faces of area sqrt(3) L^2 / 4, so L = sqrt(2 A / (sqrt(3) V)); up to REMESH_ROUNDS
    rounds rescale L by sqrt(V_got / V) until the count is within VERTEX_COUNT_RTOL.

    Args:
        mask: (I, J, K) bool or 0/1, True = inside.
        affine: (4, 4) voxel index -> world mm.
        n_vertices: target vertex count (PAPER_VERTICES has the paper's).
        smoothing_steps: Taubin (lambda 0.5, mu -0.53) steps before remeshing; 0 remeshes the
            staircase itself.

    Returns:
        vertices (V, 3) world mm and faces (F, 3) int64, normals pointing out of the mask.
    """
    import pymeshlab  # only this baseline needs MeshLab

    if n_vertices < 4:
        raise ValueError(f"n_vertices must be at least 4 (a tetrahedron), got {n_vertices}")
    vertices, faces = marching_cubes(mask, affine)
    source = pymeshlab.MeshSet()
    source.add_mesh(pymeshlab.Mesh(vertices, faces.astype(np.int32)))
    if smoothing_steps:
        source.apply_coord_taubin_smoothing(stepsmoothnum=smoothing_steps)
    area_mm2 = source.get_geometric_measures()["surface_area"]
    edge_mm = float(np.sqrt(2.0 * area_mm2 / (np.sqrt(3.0) * n_vertices)))
    for _ in range(REMESH_ROUNDS):
        work = pymeshlab.MeshSet()
        work.add_mesh(source.current_mesh())
        work.meshing_isotropic_explicit_remeshing(
            targetlen=pymeshlab.PureValue(edge_mm), iterations=REMESH_ITERATIONS,
            featuredeg=REMESH_FEATURE_DEG, checksurfdist=False)
        n_got = work.current_mesh().vertex_number()
        if abs(n_got - n_vertices) <= VERTEX_COUNT_RTOL * n_vertices:
            break
        edge_mm *= float(np.sqrt(n_got / n_vertices))
    out = work.current_mesh()
    vertices, faces = out.vertex_matrix().astype(np.float64), out.face_matrix().astype(np.int64)
    if signed_volume_mm3(vertices, faces) < 0:
        faces = faces[:, ::-1].copy()
    return vertices, faces


# --- the trivial predictor: a ball of the training structure's volume around the landmark -------

def equivalent_radius_mm(mask: np.ndarray, affine: np.ndarray) -> float:
    """Radius (mm) of the ball with the volume of `mask` (I, J, K) bool on the grid of `affine`.

    r = (3 V / (4 pi))^(1/3), V = voxel count x |det A| (the voxel volume, mm^3, of any affine).
    """
    voxel_mm3 = abs(float(np.linalg.det(np.asarray(affine, dtype=float)[:3, :3])))
    return float((3.0 * np.count_nonzero(mask) * voxel_mm3 / (4.0 * np.pi)) ** (1.0 / 3.0))


def ball_mask(center_mm: np.ndarray, radius_mm: float, affine: np.ndarray,
              shape: tuple[int, int, int]) -> np.ndarray:
    """(I, J, K) bool: the voxels whose centres lie within radius_mm of center_mm (3,), world mm."""
    affine = np.asarray(affine, dtype=float)
    axes = [np.arange(n, dtype=float) for n in shape]
    ijk = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)                   # (I, J, K, 3)
    xyz = ijk @ affine[:3, :3].T + affine[:3, 3]                                 # world mm
    return np.linalg.norm(xyz - np.asarray(center_mm, dtype=float), axis=-1) <= radius_mm
