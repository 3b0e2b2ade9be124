"""Check a reader's exercise answers and say specifically what is wrong.

Every chapter's exercises. A checker takes the reader's function, runs it on cases whose answers
can be worked out by hand, and returns a :class:`CheckResult` that shows as ``4/4 cases pass``
or as the first failing case with a hint. Positions are world mm, like the rest of the library.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import numpy as np

RTOL = 1e-5
ATOL_MM = 1e-5


@dataclass(frozen=True)
class CheckResult:
    """What a checker found. True when every case passed; its repr is the message to the reader.

    Attributes:
        exercise: the function the reader writes, e.g. ``"ray_sphere_radius"``.
        n_passed: cases that gave the expected answer.
        n_cases: cases run.
        hint: for the first failing case, what went wrong and a likely cause; "" when all pass.
    """

    exercise: str
    n_passed: int
    n_cases: int
    hint: str = ""

    def __bool__(self) -> bool:
        return self.n_cases > 0 and self.n_passed == self.n_cases

    def __repr__(self) -> str:
        head = f"{self.exercise}: {self.n_passed}/{self.n_cases} cases pass"
        return head if self else f"{head}\n  {self.hint}"


class Case(NamedTuple):
    """One checked call: ``view(fn(*args))`` must equal ``expected`` (numerically close).

    `view` picks the part of the answer this case is about (default: all of it).
    """

    name: str
    args: tuple
    expected: np.ndarray
    hint: str
    view: Callable[[Any], Any] | None = None


def run_cases(exercise: str, fn: Callable[..., Any], cases: list[Case]) -> CheckResult:
    """Call `fn` on every case and compare with the expected array (shape first, then values).

    A stub that raises ``NotImplementedError`` is reported as not attempted, not as a crash.
    """
    n_passed, hint = 0, ""
    for case in cases:
        try:
            got = fn(*case.args)
            if case.view is not None:
                got = case.view(got)
        except NotImplementedError:
            return CheckResult(exercise, 0, len(cases),
                               "not attempted yet: replace the `raise NotImplementedError` with your code")
        except Exception as err:  # the reader's code: report, don't crash the notebook
            problem = f"case '{case.name}' raised {type(err).__name__}: {err}"
        else:
            problem = _compare(case, got)
        if problem:
            hint = hint or problem
        else:
            n_passed += 1
    return CheckResult(exercise, n_passed, len(cases), hint)


def _compare(case: Case, got: Any) -> str:
    """'' when `got` matches the case, else a sentence saying how it differs."""
    if hasattr(got, "detach"):  # a torch tensor
        got = got.detach().cpu().numpy()
    got = np.asarray(got, dtype=float)
    expected = np.asarray(case.expected, dtype=float)
    if got.shape != expected.shape:
        return f"case '{case.name}': expected shape {expected.shape}, got {got.shape}. {case.hint}"
    if not np.all(np.isfinite(got)):
        return f"case '{case.name}': the answer contains NaN or inf. {case.hint}"
    if not np.allclose(got, expected, rtol=RTOL, atol=ATOL_MM):
        worst = int(np.argmax(np.abs(got - expected).ravel()))
        return (f"case '{case.name}': expected {expected.ravel()[worst]:.4f}, "
                f"got {got.ravel()[worst]:.4f} at element {worst}. {case.hint}")
    return ""


# --- Introduction: where a ray from a seed leaves a sphere ----------------------------------

def _ray_sphere_radius(seed_mm: np.ndarray, directions: np.ndarray, center_mm: np.ndarray,
                       radius_mm: float) -> np.ndarray:
    """Reference answer: distance t_mm >= 0 with |seed + t d - center| = radius, seed inside."""
    offset_mm = seed_mm - center_mm                                      # (3,)
    b_mm = directions @ offset_mm                                        # (R,) d . (s - c)
    c_mm2 = offset_mm @ offset_mm - radius_mm**2                         # < 0 inside
    return -b_mm + np.sqrt(b_mm**2 - c_mm2)                              # (R,) the positive root


def check_ray_sphere_radius(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(seed_mm (3,), directions (R, 3), center_mm (3,), radius_mm) -> (R,) t_mm``."""
    axes = np.eye(3)
    diag = np.array([[1.0, 1.0, 1.0]]) / np.sqrt(3.0)
    rng = np.random.default_rng(0)
    random_dirs = rng.normal(size=(16, 3))
    random_dirs /= np.linalg.norm(random_dirs, axis=1, keepdims=True)
    origin = np.zeros(3)
    cases = [
        Case("seed at the centre", (origin, axes, origin, 5.0), np.full(3, 5.0),
             "With the seed at the centre every ray has length radius_mm."),
        Case("seed 2 mm off-centre along x",
             (np.array([2.0, 0.0, 0.0]), np.vstack([axes[:1], -axes[:1], axes[1:2]]), origin, 5.0),
             np.array([3.0, 7.0, np.sqrt(21.0)]),
             "Along +x the ray has 5 - 2 = 3 mm to go, along -x 5 + 2 = 7 mm; along +y "
             "Pythagoras gives sqrt(25 - 4). Keep the larger root of the quadratic."),
        Case("one diagonal ray", (origin, diag, np.array([1.0, 1.0, 1.0]), 2.0),
             _ray_sphere_radius(origin, diag, np.array([1.0, 1.0, 1.0]), 2.0),
             "Solve |s + t d - c|^2 = r^2 for t: t^2 + 2 t d.(s - c) + |s - c|^2 - r^2 = 0."),
        Case("16 random rays", (np.array([1.0, -2.0, 0.5]), random_dirs, np.array([0.0, 1.0, 0.0]), 9.0),
             _ray_sphere_radius(np.array([1.0, -2.0, 0.5]), random_dirs, np.array([0.0, 1.0, 0.0]), 9.0),
             "Handle all R rays at once: directions is (R, 3), the answer (R,)."),
    ]
    return run_cases("ray_sphere_radius", fn, cases)


# --- Synthetic CCTA: a stenosis as a smooth narrowing of the lumen ----------------------------

def check_stenosis_profile(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(arc_mm (N,), center_mm, length_mm, severity) -> (N,) radius factor``.

    The reference is the closed form data_synth.coronary.stenosis_profile implements (written out
    here: the library does not import the phantom generator): 1 - severity * cos^2(pi u / 2) with
    u = (arc - center) / (length / 2) inside the narrowing and 1 outside.
    """
    arc = np.linspace(0.0, 40.0, 401)                                    # 0.1 mm steps
    cases = [
        Case("no narrowing far away", (np.array([0.0, 5.0, 35.0]), 20.0, 8.0, 0.7), np.ones(3),
             "Outside center +- length / 2 the lumen keeps its full radius (factor 1)."),
        Case("70 % at the centre", (np.array([20.0]), 20.0, 8.0, 0.7), np.array([0.3]),
             "A 70 % diameter stenosis leaves 1 - 0.7 = 0.3 of the radius at its narrowest point."),
        Case("half-way up the shoulder", (np.array([18.0, 22.0]), 20.0, 8.0, 0.7),
             np.array([1 - 0.7 * 0.5, 1 - 0.7 * 0.5]),
             "Half-way between the centre and the end, cos^2(pi/4) = 0.5 of the severity remains."),
        Case("whole vessel", (arc, 12.5, 6.0, 0.55),
             1 - 0.55 * np.where(np.abs(arc - 12.5) < 3.0, np.cos(np.pi * (arc - 12.5) / 6.0) ** 2, 0.0),
             "Work on the whole (N,) array at once; use np.where for inside/outside."),
    ]
    return run_cases("stenosis_profile", fn, cases)


# --- Ray casting: where the samples of a ray lie -----------------------------------------------

def check_ray_points(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(origins (R, 3), directions (R, 3), n_samples, step_mm) -> (R, n_samples, 3)``.

    Sample k (k = 1..n_samples) lies at origin + k * step_mm * direction: the origin itself is
    not sampled, as in wof_teach.raycast.
    """
    import torch

    def ref(o, d, n, s):
        k = torch.arange(1, n + 1, dtype=o.dtype)
        return o[:, None] + s * k[None, :, None] * d[:, None]

    rng = torch.Generator().manual_seed(0)
    o2 = torch.randn(2, 3, generator=rng, dtype=torch.float64)
    d2 = torch.nn.functional.normalize(torch.randn(2, 3, generator=rng, dtype=torch.float64), dim=1)
    x = torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)
    ex = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    cases = [
        Case("one ray along x", (x, ex, 3, 0.5), np.array([[[0.5, 0, 0], [1.0, 0, 0], [1.5, 0, 0]]]),
             "Sample k sits at k * step_mm along the ray, k = 1..n_samples: 0.5, 1.0, 1.5 mm here "
             "(not 0, 0.5, 1.0)."),
        Case("two rays, four samples", (o2, d2, 4, 0.7), ref(o2, d2, 4, 0.7).numpy(),
             "The answer is (R, n_samples, 3) = (2, 4, 3): if you got (4, 2, 3), you swapped R and "
             "n_samples; broadcast origins[:, None] with t[None, :, None] * directions[:, None]."),
    ]
    return run_cases("ray_points_mm", fn, cases)


# --- Geometric priors: one subdivision step ------------------------------------------------------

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
    cases = [
        Case("vertex and face counts", args, counts(ref),
             "Level 1 has 12 + 30 = 42 vertices (one per edge) and 4 x 20 = 80 faces.", counts),
        Case("old vertices first", args, old_first(ref),
             "Keep the 12 old vertices first and in order: that makes coarse-first ordering.", old_first),
        Case("new vertices are edge midpoints on the sphere", args, new_sorted(ref),
             "Each new vertex is (v_a + v_b) / |v_a + v_b| for an edge (a, b), one per edge.", new_sorted),
        Case("faces point outward", args, np.array([1.0]),
             "Give each child triangle the corner order of its parent, e.g. (a, m_ab, m_ca).", outward),
        Case("every vertex on the unit sphere", args, np.ones(42),
             "Project the midpoints back onto the sphere by normalising them.", norms),
    ]
    return run_cases("subdivide", fn, cases)


# --- Message passing: average over neighbours -----------------------------------------------------

def check_mean_aggregation(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(x (V, C), edge_index (2, E)) -> (V, C)``: each target's mean over its sources.

    edge_index row 0 holds sources, row 1 targets (PyTorch Geometric's convention); a vertex
    without incoming edges gets zeros.
    """
    import torch

    def ref(x, edge_index):
        out = torch.zeros_like(x).index_add_(0, edge_index[1], x[edge_index[0]])
        count = torch.zeros(len(x), dtype=x.dtype).index_add_(0, edge_index[1], torch.ones(edge_index.shape[1], dtype=x.dtype))
        return out / count.clamp(min=1)[:, None]

    path = torch.tensor([[0, 1, 1, 2], [1, 0, 2, 1]])                 # 0 - 1 - 2
    x = torch.tensor([[1.0], [10.0], [100.0]])
    directed = torch.tensor([[0, 1], [2, 2]])                        # 0 -> 2, 1 -> 2 only
    rng = torch.Generator().manual_seed(1)
    big = torch.randint(0, 20, (2, 60), generator=rng)
    xb = torch.randn(20, 3, generator=rng)
    cases = [
        Case("a path 0 - 1 - 2", (x, path), np.array([[10.0], [50.5], [10.0]]),
             "Vertex 1 averages its two neighbours (1 + 100) / 2; the ends see only vertex 1."),
        Case("edges point from row 0 to row 1", (x, directed), np.array([[0.0], [0.0], [5.5]]),
             "Messages flow from edge_index[0] (source) to edge_index[1] (target); a vertex with "
             "no incoming edge gets 0."),
        Case("random graph, 3 channels", (xb, big), ref(xb, big).numpy(),
             "Use index_add_ over the targets for the sum and for the count, then divide."),
    ]
    return run_cases("mean_aggregation", fn, cases)


# --- Ray encoders: how far a 1D CNN sees ------------------------------------------------------------

def check_receptive_field(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(kernels: list[int], strides: list[int]) -> int``: input samples one output sees.

    Each layer widens the field by (kernel - 1) times the product of all earlier strides.
    """
    def ref(kernels, strides):
        field, jump = 1, 1
        for k, s in zip(kernels, strides):
            field += (k - 1) * jump
            jump *= s
        return field

    encoder_layers = ([3, 3, 3] * 7, [1, 1, 2] * 7)
    cases = [
        Case("one 3-tap convolution", ([3], [1]), np.array(3.0), "A kernel of 3 sees 3 samples."),
        Case("two 3-tap convolutions", ([3, 3], [1, 1]), np.array(5.0),
             "Stacking adds (kernel - 1) = 2 samples per layer: 3, then 5."),
        Case("a stride before a convolution", ([3, 3], [2, 1]), np.array(7.0),
             "After a stride of 2, each step of the next layer spans 2 input samples: 3 + 2 * 2 = 7."),
        Case("the sphere RayEncoder", encoder_layers, np.array(float(ref(*encoder_layers))),
             "Multiply the running 'jump' by every stride, and widen by (k - 1) * jump per layer."),
    ]
    return run_cases("receptive_field", lambda k, s: np.array(float(fn(k, s))), cases)


# --- Gauge equivariance: turning features with the gauge ------------------------------------------

def check_rotate_features(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(feats (N, C, 2M+1), angle_rad (N,)) -> (N, C, 2M+1)`` applies rho(angle).

    The reference is wof_teach.nn.gem.rotate_features: rho_0 unchanged, each (cos n, sin n)
    pair turned by n * angle.
    """
    import torch

    from wof_teach.nn.gem_kernel import rotate_features

    quarter = torch.tensor([np.pi / 2], dtype=torch.float64)
    x1 = torch.tensor([[[5.0, 1.0, 0.0]]], dtype=torch.float64)          # order 1: (rho0, cos, sin)
    x2 = torch.tensor([[[0.0, 0.0, 0.0, 1.0, 0.0]]], dtype=torch.float64)
    rng = torch.Generator().manual_seed(2)
    xr = torch.randn(6, 3, 5, generator=rng, dtype=torch.float64)
    gr = torch.rand(6, generator=rng, dtype=torch.float64) * 6.28
    cases = [
        Case("order 1, a quarter turn", (x1, quarter), np.array([[[5.0, 0.0, 1.0]]]),
             "rho_0 stays 5; (1, 0) turned by 90 degrees is (0, 1)."),
        Case("order 2 turns twice as fast", (x2, quarter), np.array([[[0.0, 0.0, 0.0, -1.0, 0.0]]]),
             "An order-2 pair turns by 2 * angle: a quarter turn of the gauge is a half turn here."),
        Case("random features", (xr, gr), rotate_features(xr, gr).numpy(),
             "Turn every (cos n, sin n) pair with the 2x2 rotation by n * angle, per row."),
    ]
    return run_cases("rotate_features", fn, cases)


# --- Multiresolution: pooling to a coarser level and back -----------------------------------------

def check_pool_mean(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(x (V, C), parent (V,), n_coarse) -> (V_c, C)``: each coarse vertex's mean over
    the fine vertices whose parent it is (scalars, so no transport is needed)."""
    import torch

    def ref(x, parent, n_coarse):
        total = x.new_zeros(n_coarse, x.shape[1]).index_add_(0, parent, x)
        return total / torch.bincount(parent, minlength=n_coarse).clamp(min=1).to(x.dtype)[:, None]

    x = torch.tensor([[1.0], [2.0], [3.0], [4.0], [5.0]], dtype=torch.float64)
    parent = torch.tensor([0, 0, 1, 0, 1])
    rng = torch.Generator().manual_seed(3)
    xr = torch.randn(40, 3, generator=rng, dtype=torch.float64)
    pr = torch.randint(0, 7, (40,), generator=rng)
    cases = [
        Case("five vertices, two parents", (x, parent, 2), np.array([[7 / 3], [4.0]]),
             "Parent 0 has vertices 0, 1, 3: (1 + 2 + 4) / 3; parent 1 has vertices 2, 4."),
        Case("a coarse vertex with no children", (x, parent, 3), np.array([[7 / 3], [4.0], [0.0]]),
             "Return n_coarse rows; a vertex nobody pools into gets 0 (divide by max(count, 1))."),
        Case("random, 3 channels", (xr, pr, 7), ref(xr, pr, 7).numpy(),
             "Sum with index_add_ over `parent`, count with torch.bincount(parent, minlength=n_coarse)."),
    ]
    return run_cases("pool_mean", fn, cases)


def check_unpool_vectors(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(y (V_c, C, 3), parent (V,), transport_rad (V,)) -> (V, C, 3)``: every fine
    vertex gets its parent's order-1 features turned back into its own gauge, rho(-g_{i->c})."""
    import torch

    from wof_teach.nn.gem_kernel import rotate_features

    y = torch.tensor([[[2.0, 1.0, 0.0]]], dtype=torch.float64)         # one coarse vertex
    parent = torch.tensor([0, 0])
    turns = torch.tensor([0.0, np.pi / 2], dtype=torch.float64)
    rng = torch.Generator().manual_seed(4)
    yr = torch.randn(5, 2, 3, generator=rng, dtype=torch.float64)
    pr = torch.randint(0, 5, (30,), generator=rng)
    gr = torch.rand(30, generator=rng, dtype=torch.float64) * 6.28
    cases = [
        Case("no turn: a copy", (y, parent, torch.zeros(2, dtype=torch.float64)),
             np.array([[[2.0, 1.0, 0.0]]] * 2),
             "With transport 0 every child simply gets its parent's features."),
        Case("a quarter turn, undone", (y, parent, turns), np.array([[[2.0, 1.0, 0.0]], [[2.0, 0.0, -1.0]]]),
             "transport_rad carries the child's gauge into the parent's; going back turns by "
             "-transport: (1, 0) turned by -90 degrees is (0, -1). rho_0 never turns."),
        Case("random", (yr, pr, gr), rotate_features(yr[pr], -gr).numpy(),
             "Gather y[parent], then turn each (cos 1, sin 1) pair by -transport_rad."),
    ]
    return run_cases("unpool_vectors", fn, cases)


# --- Spherical MAE: the loss and the simplest baseline ---------------------------------------------

def check_masked_mse(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(prediction (B, R, S), target (B, R, S), hidden (B, R) bool) -> scalar``: the mean
    squared error over the samples of hidden rays only (wof_teach.mae.masked_mse)."""
    import torch

    from wof_teach.mae import masked_mse

    target = torch.zeros(1, 3, 2, dtype=torch.float64)
    prediction = torch.tensor([[[1.0, 1.0], [2.0, 0.0], [9.0, 9.0]]], dtype=torch.float64)
    hidden = torch.tensor([[True, True, False]])
    rng = torch.Generator().manual_seed(5)
    pr, tr = (torch.randn(2, 6, 4, generator=rng, dtype=torch.float64) for _ in range(2))
    hr = torch.rand(2, 6, generator=rng) < 0.5
    hr[:, 0] = True
    cases = [
        Case("two hidden rays, one visible", (prediction, target, hidden), np.array(1.5),
             "Ray 0 has squared errors (1, 1), ray 1 (4, 0): mean 6 / 4 = 1.5. The visible ray 2, "
             "however wrong, must not count."),
        Case("random batch", (pr, tr, hr), np.array(float(masked_mse(pr, tr, hr))),
             "Average the squared error over samples per ray, then over the hidden rays of every "
             "sample in the batch: err[hidden].mean()."),
    ]
    return run_cases("masked_mse", lambda p, t, h: np.array(float(fn(p, t, h))), cases)


def check_nearest_visible(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(rays (R, S), directions (R, 3), visible_ids (K,)) -> (R, S)``: every ray replaced
    by the visible ray whose direction is angularly nearest (a visible ray is its own nearest)."""
    import torch

    from wof_teach.pretrain import nearest_visible
    from wof_teach.priors import icosphere

    axes = torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.8, 0.6, 0]], dtype=torch.float64)
    rays = torch.tensor([[1.0], [2.0], [3.0], [4.0]], dtype=torch.float64)
    sphere = icosphere(2, dtype=torch.float64).sphere.directions
    rng = torch.Generator().manual_seed(6)
    rr = torch.randn(len(sphere), 5, generator=rng, dtype=torch.float64)
    vis = torch.randperm(len(sphere), generator=rng)[:9].sort().values
    cases = [
        Case("x, y, z and a ray near x", (rays, axes, torch.tensor([0, 1])), np.array([[1.0], [2.0], [1.0], [1.0]]),
             "Ray 3 points at (0.8, 0.6, 0): closer to x (cos 0.8) than to y (cos 0.6). Ray 2 (z) is "
             "equally far from both: take the first, as argmax does."),
        Case("icosphere 2, 9 visible", (rr, sphere, vis), nearest_visible(rr[None], sphere, vis[None])[0].numpy(),
             "Nearest on the sphere = largest dot product directions @ directions[visible].T; "
             "gather the visible rays at the argmax."),
    ]
    return run_cases("nearest_visible", fn, cases)
