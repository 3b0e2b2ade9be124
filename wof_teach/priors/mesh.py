"""Hold a triangle mesh (a prior template or a predicted surface) and what follows from its faces.

Chapter "Geometric priors". Vertices are world mm for tubes and outputs, unit directions for the
icosphere prior; faces are counter-clockwise seen from outside, so normals point outwards."""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import torch
import torch.nn.functional as F
from torch import Tensor

from .hierarchy import Hierarchy, join_hierarchies, start_offsets

if TYPE_CHECKING:  # the metadata types live beside the priors that fill them in
    from .icosphere import SphereCoords
    from .rings import RingFrames


def unique_edges(faces: Tensor) -> Tensor:
    """The undirected edges of a triangle mesh, each once.

    Args:
        faces: (F, 3) int64 vertex indices.

    Returns:
        (E, 2) int64 edges (i, j) with i < j, sorted lexicographically, so the same faces always
        give the same edge list.
    """
    n = int(faces.max()) + 1 if faces.numel() else 1
    keys = torch.unique(side_keys(faces, n))                                   # (E,) ascending
    return torch.stack([keys // n, keys % n], dim=1)                           # (E, 2)


def side_keys(faces: Tensor, n: int) -> Tensor:
    """One int64 key per face side, i * n + j for the side's vertices i < j, which sorts like
    (i, j): a 1-D unique or search is many times faster than one over rows. e.g. n = 4: side (3, 1)
    -> 7.

    Args:
        faces: (F, 3) int64 vertex indices, all < n.
        n: the number of vertices (or more).

    Returns:
        (F, 3) int64 keys of each face's sides ab, bc, ca.
    """
    following = faces.roll(-1, dims=1)                                         # (F, 3) b, c, a
    return torch.minimum(faces, following) * n + torch.maximum(faces, following)


@dataclass(frozen=True, eq=False)  # eq=False: fields are tensors, compare them yourself
class Mesh:
    """A triangle mesh with optional metadata from the prior that built it.

    Every per-vertex tensor (here and in the metadata) is indexed like `vertices`, so `permute`
    relabels them all at once. Derived quantities (`edges`, normals, and what other modules keep
    with `derived`, such as the GEM geometry) are computed on first use and kept on this object, as
    PyTorch3D's Meshes keeps its derived data; treat them and the mesh as read-only. For the same
    faces with new positions (a predicted surface), use `dataclasses.replace(mesh,
    vertices=new_vertices)`: a new Mesh starts with nothing kept.
    """

    vertices: Tensor                   # (V, 3) float positions (world mm, or unit directions)
    faces: Tensor                      # (F, 3) int64, counter-clockwise seen from outside
    hierarchy: Hierarchy | None = None  # coarser levels and parent maps (subdivision priors)
    sphere: SphereCoords | None = None  # ray directions and spherical angles (icosphere prior)
    rings: RingFrames | None = None     # ring index, angle and per-ring frames (cylinder, tube)

    def __post_init__(self) -> None:
        v, f = self.vertices, self.faces
        if not isinstance(v, Tensor) or v.ndim != 2 or v.shape[1] != 3 or not v.is_floating_point():
            raise ValueError(f"vertices must be a (V, 3) float tensor, got {_describe(v)}")
        if not isinstance(f, Tensor) or f.ndim != 2 or f.shape[1] != 3 or f.dtype != torch.int64:
            raise ValueError(f"faces must be an (F, 3) int64 tensor, got {_describe(f)}")
        if f.numel() and (int(f.min()) < 0 or int(f.max()) >= v.shape[0]):
            raise ValueError(f"faces must index vertices 0..{v.shape[0] - 1}, got "
                             f"{int(f.min())}..{int(f.max())}")
        n_meta = {"hierarchy": None if self.hierarchy is None else self.hierarchy.n_fine,
                  "sphere": None if self.sphere is None else self.sphere.directions.shape[0],
                  "rings": None if self.rings is None else self.rings.ring.shape[0]}
        for name, n in n_meta.items():
            if n is not None and n != v.shape[0]:
                raise ValueError(f"{name} describes {n} vertices but the mesh has {v.shape[0]}")

    @property
    def n_vertices(self) -> int:
        return self.vertices.shape[0]

    @property
    def n_faces(self) -> int:
        return self.faces.shape[0]

    @cached_property
    def edges(self) -> Tensor:
        """(E, 2) int64 undirected edges, i < j, sorted lexicographically."""
        return unique_edges(self.faces)

    @cached_property
    def edge_index(self) -> Tensor:
        """(2, 2E) int64 directed edges, row 0 source, row 1 target: columns e and E + e are edge e
        of `edges` in both directions (i -> j first, then j -> i)."""
        return torch.cat([self.edges.T, self.edges.T.flip(0)], dim=1)  # (2, 2E)

    @cached_property
    def _face_cross(self) -> Tensor:
        """(F, 3) (b - a) x (c - a) per face: outward, with norm twice the face area."""
        a, b, c = self.vertices[self.faces].unbind(dim=1)   # (F, 3) each
        return torch.linalg.cross(b - a, c - a, dim=1)      # (F, 3)

    @cached_property
    def face_areas(self) -> Tensor:
        """(F,) triangle areas, in the square of the vertex unit (mm^2 for world positions)."""
        return 0.5 * self._face_cross.norm(dim=1)

    @cached_property
    def face_normals(self) -> Tensor:
        """(F, 3) unit outward normals; zero for a degenerate (zero-area) face."""
        return F.normalize(self._face_cross, dim=1)

    @cached_property
    def vertex_normals(self) -> Tensor:
        """(V, 3) unit normals: the area-weighted mean normal of the faces at each vertex."""
        corner_face = self._face_cross.repeat_interleave(3, dim=0)  # (3F, 3) face f: rows 3f..3f+2
        summed = torch.zeros_like(self.vertices).index_add_(0, self.faces.reshape(-1), corner_face)
        return F.normalize(summed, dim=1)                           # (V, 3)

    def derived(self, key: Hashable, compute: Callable[[Mesh], Any]) -> Any:
        """`compute(self)`, computed on the first call with this `key` and kept on this mesh.

        How modules above the priors keep what they derive from a template (e.g. the networks' GEM
        geometry, under keys they own), so it is computed once per template however often a model
        is called on it. Keys name the quantity and its options, e.g. ("gem_geometry", 2).
        """
        kept = self.__dict__.setdefault("_derived", {})  # frozen dataclass: not via setattr
        if key not in kept:
            kept[key] = compute(self)
        return kept[key]

    def permute(self, perm: Tensor) -> Mesh:
        """Relabel the vertices: vertex i of the result is vertex perm[i] of this mesh.

        Faces keep their order (and orientation), so face f and its normal describe the same
        triangle before and after. Per-vertex metadata is gathered with `perm`; the hierarchy's
        coarse levels keep their own numbering and only learn where their vertices went.

        Args:
            perm: (V,) int64, a permutation of 0..V-1.

        Returns:
            the relabelled Mesh.
        """
        n = self.n_vertices
        if (perm.shape != (n,) or perm.dtype != torch.int64
                or not torch.equal(perm.sort().values, torch.arange(n))):
            raise ValueError(f"perm must be an int64 permutation of 0..{n - 1}, got "
                             f"{_describe(perm)}")
        inverse = torch.empty_like(perm)
        inverse[perm] = torch.arange(n)  # e.g. perm = [2, 0, 1] -> inverse = [1, 2, 0]
        return Mesh(
            vertices=self.vertices[perm],
            faces=inverse[self.faces],
            hierarchy=None if self.hierarchy is None else self.hierarchy.permute(perm, inverse),
            sphere=None if self.sphere is None else self.sphere.select(perm),
            rings=None if self.rings is None else self.rings.select(perm),
        )

    def at_level(self, level: int) -> Mesh:
        """The coarser mesh of `level` that this prior contains (chapter "Multiresolution meshes").

        Its vertices are this mesh's vertices at `hierarchy.coarse_ids`, in the level's own order,
        with the level's faces; metadata and hierarchy are cut down to match. For a prior built in
        coarse-first order these are simply the first V_k vertices.

        Args:
            level: one of `hierarchy.levels`.

        Returns:
            the level-`level` Mesh (this mesh itself for its own level).
        """
        if self.hierarchy is None:
            raise ValueError("this mesh has no hierarchy; only subdivision priors have coarser "
                             "levels")
        if level == self.hierarchy.level:
            self.hierarchy.slot(level)  # validates the level
            return self
        ids = self.hierarchy.ids_at(level)                # (V_k,)
        ring_step = 2 ** (self.hierarchy.level - level)   # e.g. level 4 -> 2: every 4th ring
        return Mesh(
            vertices=self.vertices[ids],
            faces=self.hierarchy.faces_at(level),
            hierarchy=self.hierarchy.restrict(level),
            sphere=None if self.sphere is None else self.sphere.select(ids),
            rings=None if self.rings is None else self.rings.coarsen(ids, ring_step),
        )


def join_meshes(meshes: Sequence[Mesh]) -> Mesh:
    """Several meshes as one, with no edge between them (PyTorch3D's join_meshes_as_scene): the
    vertices of mesh 0, then those of mesh 1, ..., each mesh's faces shifted by the vertices before
    it, and their hierarchies joined level by level (`join_hierarchies`) when every mesh has one.

    A network run on the joined mesh treats each part as the mesh it was, in one call (a batch of
    views of different shape). The prior's metadata (`sphere`, `rings`) is joined where every
    mesh has it, for the fine level only: a ring mesh's coarse levels cannot be cut from a join
    (`at_level`), so a GEM-UNet reads the joined geometry of its parts (`nn.batch_graph`).

    Args:
        meshes: at least one Mesh; vertices of one dtype.

    Returns:
        the joined Mesh (sum V_i vertices, sum F_i faces).
    """
    if not meshes:
        raise ValueError("join_meshes needs at least one mesh")
    if len({m.vertices.dtype for m in meshes}) > 1:
        raise ValueError(f"the meshes' vertices must share a dtype, got "
                         f"{sorted({str(m.vertices.dtype) for m in meshes})}")
    with_hierarchy = [m.hierarchy is not None for m in meshes]
    if any(with_hierarchy) and not all(with_hierarchy):
        raise ValueError(f"meshes {[i for i, h in enumerate(with_hierarchy) if not h]} have no "
                         f"hierarchy and the others have one: join meshes of one kind")
    offsets = start_offsets([m.n_vertices for m in meshes])

    def joined(name: str) -> Any:
        parts = [getattr(m, name) for m in meshes]
        return None if any(p is None for p in parts) else type(parts[0]).join(parts)

    return Mesh(vertices=torch.cat([m.vertices for m in meshes]),
                faces=torch.cat([m.faces + o for m, o in zip(meshes, offsets)]),
                hierarchy=join_hierarchies([m.hierarchy for m in meshes]) if all(with_hierarchy)
                else None, sphere=joined("sphere"), rings=joined("rings"))


def in_edge_table(dst: Tensor, n_vertices: int) -> Tensor:
    """The edges into each vertex side by side, in edge order, padded with E (no edge).

    Args:
        dst: (E,) int64 target of each edge.
        n_vertices: V.

    Returns:
        (V, D) int64, D the largest in-degree. E.g. targets [1, 0, 1] -> [[1, 3], [0, 2]].
    """
    n_edges = dst.shape[0]
    degree = torch.bincount(dst, minlength=n_vertices)                        # (V,)
    order = torch.argsort(dst, stable=True)                                   # grouped by target
    first = torch.cumsum(degree, 0) - degree                                  # e.g. [1, 2] -> [0, 1]
    target = dst[order]
    column = torch.arange(n_edges, device=dst.device) - first[target]         # place in its group
    table = torch.full((n_vertices, int(degree.max()) if n_edges else 0), n_edges,
                       dtype=torch.int64, device=dst.device)
    table[target, column] = order
    return table


def _describe(x: object) -> str:
    if isinstance(x, Tensor):
        return f"shape {tuple(x.shape)} {x.dtype}"
    return type(x).__name__
