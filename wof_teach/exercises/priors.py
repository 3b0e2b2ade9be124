"""Check the priors exercises: one subdivision step towards an icosphere, a cylinder's rings.

Chapter "Geometric priors". Icosphere vertices (V, 3) are unit directions (no unit), faces (F, 3)
index them; cylinder positions are mm along +z, angles rad from +x towards +y."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, checker, run_cases
from .inputs import on_copies


def _children(faces: Any, m_ab: Any, m_bc: Any, m_ca: Any) -> Any:
    """(4F, 3) children of every face (a, b, c): its three corners' triangles, then the middle one."""
    import torch

    a, b, c = faces.unbind(dim=1)
    return torch.stack([torch.stack([a, m_ab, m_ca], dim=1), torch.stack([b, m_bc, m_ab], dim=1),
                        torch.stack([c, m_ca, m_bc], dim=1), torch.stack([m_ab, m_bc, m_ca], dim=1)],
                       dim=1).reshape(-1, 3)


def _subdivide_mistakes(vertices: Any, faces: Any,
                        right: tuple[Any, Any]) -> tuple[tuple[tuple[Any, Any], str], ...]:
    """((vertices, faces), diagnosis) for plausible wrong versions of subdivide on these inputs,
    built from the `right` answer (new vertices, new faces)."""
    import torch

    from wof_teach.priors import unique_edges

    new_v, new_f = right
    edges = unique_edges(faces)                                                    # (E, 2)
    flat = torch.cat([vertices, 0.5 * (vertices[edges[:, 0]] + vertices[edges[:, 1]])])
    sides = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)                            # (3F, 2): ab, bc, ca
    per_side = torch.cat([vertices, torch.nn.functional.normalize(
        vertices[sides[:, 0]] + vertices[sides[:, 1]], dim=1)])                    # (V + 3F, 3)
    side_faces = _children(faces, *(len(vertices) + torch.arange(len(sides)).reshape(-1, 3)).unbind(dim=1))
    children = new_f.reshape(-1, 4, 3)                                             # (F, 4, 3)
    inward = children.clone()
    inward[:, 3] = children[:, 3][:, [0, 2, 1]]                                    # middle one reversed
    return (
        ((flat, new_f), "the midpoints (v_a + v_b) / 2 lie inside the sphere: divide each by its "
                        "length, (v_a + v_b) / |v_a + v_b|."),
        ((new_v, children[:, :3].reshape(-1, 3)),
         "3F faces: each triangle splits into four, its three corner triangles *and* the middle "
         "one (m_ab, m_bc, m_ca)."),
        ((per_side, side_faces),
         "one new vertex per edge, not per face side: an edge is shared by two faces, so add its "
         "midpoint once (priors.unique_edges gives the 30 edges: 12 + 30 = 42 vertices)."),
        ((new_v, inward.reshape(-1, 3)),
         "some child triangles point inward: give every child its parent's corner order, "
         "(a, m_ab, m_ca), (b, m_bc, m_ab), (c, m_ca, m_bc), and the middle one (m_ab, m_bc, m_ca)."),
    )


@checker
def check_subdivide(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(vertices (V, 3), faces (F, 3)) -> (vertices, faces)`` splits each triangle in four.

    Compared with wof_teach.priors.subdivide on the icosahedron: the old vertices first, one new
    unit vector per edge (in any order), 4F faces, every face outward.
    """
    import torch

    from wof_teach.priors import icosphere, subdivide

    ico = icosphere(0, dtype=torch.float64)
    args = (ico.vertices.clone(), ico.faces.clone())
    n_old = len(ico.vertices)

    def counts(out):
        return np.array([len(out[0]), len(out[1])], dtype=float)

    def old_first(out):
        return np.asarray(out[0], dtype=float)[:n_old]

    def new_sorted(out):                              # any numbering of the edges compares equal
        new = np.asarray(out[0], dtype=float)[n_old:]
        return new[np.lexsort(new.round(9).T[::-1])]

    def outward(out):
        v, f = torch.as_tensor(out[0], dtype=torch.float64), torch.as_tensor(out[1], dtype=torch.int64)
        normal = torch.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]], dim=1)
        return np.array([float(((normal * v[f].mean(dim=1)).sum(dim=1) > 0).all())])

    def norms(out):
        return np.linalg.norm(np.asarray(out[0], dtype=float), axis=1)

    ref = subdivide(*args)
    mistakes = _subdivide_mistakes(*args, ref)

    def case(name, expected, hint, view):
        return Case(name, args, expected, hint, view, tuple((view(out), why) for out, why in mistakes))

    cases = [
        case("vertex and face counts", counts(ref),
             "Level 1 has 12 + 30 = 42 vertices (one per edge) and 4 x 20 = 80 faces.", counts),
        case("old vertices first", old_first(ref),
             "Keep the 12 old vertices first and in order: that makes coarse-first ordering.", old_first),
        case("new vertices are edge midpoints on the sphere", new_sorted(ref),
             "Each new vertex is (v_a + v_b) / |v_a + v_b| for an edge (a, b), one per edge.", new_sorted),
        case("faces point outward", np.array([1.0]),
             "Give each child triangle the corner order of its parent, e.g. (a, m_ab, m_ca).", outward),
        case("every vertex on the unit sphere", np.ones(42),
             "Project the midpoints back onto the sphere by normalising them.", norms),
    ]
    return run_cases("subdivide", on_copies(fn, ("vertices", "faces")), cases)


def _rings_mm(level: int, n_rings: int, ring_spacing_mm: float, radius_mm: float,
              turned: np.ndarray, step: float = 0.5, seam: bool = False,
              angle_scale: float = 1.0, z_scale: float | None = None) -> np.ndarray:
    """(n_rings, n, 3) ring positions with ring r turned by turned[r] * step angle steps; the
    keywords make the plausible mistakes (np.linspace to 2 pi, degrees, rings 1 mm apart)."""
    n = 3 * 2**level
    j = np.arange(n)                                                       # (n,)
    grid_rad = np.linspace(0, 2 * np.pi, n) if seam else j * 2 * np.pi / n  # (n,) seam: 2 pi repeated
    angle_rad = angle_scale * (grid_rad[None, :] + step * turned[:, None] * 2 * np.pi / n)  # (R, n)
    z_mm = (ring_spacing_mm if z_scale is None else z_scale) * np.arange(n_rings)  # (R,)
    return np.stack([radius_mm * np.cos(angle_rad), radius_mm * np.sin(angle_rad),
                     np.broadcast_to(z_mm[:, None], angle_rad.shape)], axis=-1)  # (R, n, 3)


def _ring_mistakes(level: int, n_rings: int, ring_spacing_mm: float, radius_mm: float,
                   triangulation: str) -> tuple[tuple[np.ndarray, str], ...]:
    """(answer, diagnosis) for plausible wrong versions of cylinder_rings on these inputs."""
    r = np.arange(n_rings)
    odd = (r % 2).astype(float)                                            # (R,) 0 1 0 1 ...
    args = (level, n_rings, ring_spacing_mm, radius_mm)
    turned = odd if triangulation == "equilateral" else np.zeros(n_rings)  # (R,) the right stagger
    either = (
        (_rings_mm(*args, turned, seam=True),
         "the last angle of a ring is 2 pi (n - 1) / n, never 2 pi (which repeats angle 0): use "
         "2 pi j / n, j = 0..n-1 (np.linspace(0, 2 pi, n) includes the end point)."),
        (_rings_mm(*args, turned, angle_scale=180 / np.pi),
         "the angles are in degrees where cos and sin expect radians."),
        (_rings_mm(*args, turned, z_scale=1.0),
         "ring r sits at z = r * ring_spacing_mm, not at z = r."),
    )
    if triangulation != "equilateral":
        return either + ((_rings_mm(*args, odd), "only the \"equilateral\" scheme turns rings; in "
                                                 "\"right\" every ring has the angles 2 pi j / n."),)
    return either + (
        (_rings_mm(*args, np.zeros(n_rings)),
         "in the \"equilateral\" scheme the odd rings are turned by half an angle step, pi / n."),
        (_rings_mm(*args, 1.0 - odd),
         "the turned rings are the odd ones: ring 0 is not turned, ring 1 is."),
        (_rings_mm(*args, odd, step=1.0),
         "turn the odd rings by half an angle step (pi / n), not a whole one: a whole step gives "
         "the same ring again, and the triangles stay right-angled."),
        (_rings_mm(*args, r.astype(float)),
         "only the odd rings are turned: ring 2 is back in line with ring 0 (turning every ring "
         "by another half step twists the cylinder)."),
    )


@checker
def check_cylinder_rings(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(level, n_rings, ring_spacing_mm, radius_mm, triangulation) -> (n_rings, n, 3)``:
    the cylinder's vertex positions in mm, ring by ring (ring r at z = r * ring_spacing_mm) and
    around each ring by angle (j + s_r / 2) * 2 pi / n from +x towards +y, n = 3 * 2^level,
    s_r = 1 on odd rings of the "equilateral" scheme and 0 otherwise.

    Hand-worked level-0 rings, and wof_teach.priors.cylinder at level 4 put in ring-and-angle
    order (the library numbers its vertices coarse-first).
    """
    import torch

    from wof_teach.priors import cylinder

    def library(level, n_rings, ring_spacing_mm, radius_mm, triangulation):
        mesh = cylinder(level, length_mm=(n_rings - 1) * ring_spacing_mm, radius_mm=radius_mm,
                        ring_spacing_mm=ring_spacing_mm, triangulation=triangulation, dtype=torch.float64)
        order = np.lexsort((mesh.rings.angle_rad.numpy(), mesh.rings.ring.numpy()))  # ring, then angle
        return mesh.vertices.numpy()[order].reshape(n_rings, -1, 3)

    h = np.sqrt(3) / 2
    tri = np.array([[1.0, 0.0], [-0.5, h], [-0.5, -h]])                 # angles 0, 120, 240 degrees
    turned = np.array([[0.5, h], [-1.0, 0.0], [0.5, -h]])                # 60, 180, 300 degrees

    def ring(xy, z_mm):
        return np.column_stack([xy, np.full(3, z_mm)])

    def case(name, args, expected, hint):
        return Case(name, args, expected, hint, known_wrong=_ring_mistakes(*args))

    paper = (4, 5, 0.5, 1.5, "equilateral")
    cases = [
        case("level 0, right-angled", (0, 2, 0.5, 1.0, "right"),
             np.stack([ring(tri, 0.0), ring(tri, 0.5)]),
             "Level 0 has 3 angles per ring, 0, 120 and 240 degrees, on both rings (z = 0 and 0.5 mm)."),
        case("level 0, equilateral", (0, 3, 0.5, 2.0, "equilateral"),
             np.stack([ring(2 * tri, 0.0), ring(2 * turned, 0.5), ring(2 * tri, 1.0)]),
             "Ring 1 is turned by half a step, to 60, 180 and 300 degrees; rings 0 and 2 are not."),
        case("level 4, the paper's rings", paper, library(*paper),
             "n = 3 * 2^level = 48 angles per ring at level 4; this case is priors.cylinder's vertices "
             "put ring by ring, each ring by angle."),
    ]
    return run_cases("cylinder_rings", fn, cases)
