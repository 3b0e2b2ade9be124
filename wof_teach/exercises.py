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
        hint: for every failing case, what went wrong and a likely cause (one line each);
            "" when all pass.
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

    `view` picks the part of the answer this case is about (default: all of it). `known_wrong`
    holds (answer, diagnosis) pairs of plausible mistakes: an answer equal to one of them gets that
    diagnosis instead of the generic hint.
    """

    name: str
    args: tuple
    expected: np.ndarray
    hint: str
    view: Callable[[Any], Any] | None = None
    known_wrong: tuple[tuple[Any, str], ...] = ()


def run_cases(exercise: str, fn: Callable[..., Any], cases: list[Case]) -> CheckResult:
    """Call `fn` on every case and compare with the expected array (shape first, then values).

    A stub that raises ``NotImplementedError`` is reported as not attempted, not as a crash.
    """
    n_passed, problems = 0, []
    for case in cases:
        try:
            got = fn(*case.args)
            if got is None:
                problem = f"case '{case.name}': your function returned None; did it miss a `return`? {case.hint}"
            else:
                problem = _compare(case, case.view(got) if case.view is not None else got)
        except NotImplementedError:
            return CheckResult(exercise, 0, len(cases),
                               "not attempted yet: replace the `raise NotImplementedError` with your code")
        except Exception as err:  # the reader's code: report, don't crash the notebook
            problem = f"case '{case.name}' raised {type(err).__name__}: {err}. {case.hint}"
        if problem:
            problems.append(problem)
        else:
            n_passed += 1
    return CheckResult(exercise, n_passed, len(cases), "\n  ".join(problems))


def _scalar(value: Any) -> Any:
    """A reader's scalar answer as a 0-d array, None passed through (run_cases explains it)."""
    return None if value is None else np.array(float(value))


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
        for wrong, diagnosis in case.known_wrong:
            wrong = np.asarray(wrong, dtype=float)
            if wrong.shape == got.shape and np.allclose(got, wrong, rtol=RTOL, atol=ATOL_MM):
                return f"case '{case.name}': {diagnosis}"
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


# --- One-shot pericardium: the target of a ray and the trivial predictor ----------------------------

def check_last_exit(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(values (S,), step_mm) -> radius mm``: where a ray, sampled at t = 0, step, ..
    (S - 1) step through a 0..1 mask, last leaves it (value falls below 0.5), linearly
    interpolated; 0 when it is never inside, the ray's end (S - 1) step when still inside there."""
    one = np.array([1.0, 1.0, 1.0, 0.75, 0.25, 0.0, 0.0])
    twice = np.array([1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0])
    enters = np.array([0.0, 0.0, 1.0, 1.0, 0.6, 0.2])
    never, still = np.zeros(5), np.ones(4)
    first_fall = "keep the last fall, not the first: "
    cases = [
        Case("one crossing, 0.5 mm steps", (one, 0.5), np.array(1.75),
             "The value falls from 0.75 (t = 1.5 mm) to 0.25 (t = 2.0 mm): 0.5 is crossed half-way, at 1.75 mm.",
             known_wrong=((1.5, "1.5 mm is the last sample inside; the boundary lies between it and the next "
                                "sample: interpolate to where the value crosses 0.5 (1.75 mm)."),
                          (2.0, "2.0 mm is the first sample outside; interpolate between it and the sample "
                                "before to where the value crosses 0.5 (1.75 mm)."))),
        Case("leaves, comes back, leaves", (twice, 1.0), np.array(5.5),
             "The ray leaves at 1.5 mm, re-enters and leaves for good at 5.5 mm; the target is where it "
             "leaves for good.",
             known_wrong=((5.0, "5 mm is the last sample inside; interpolate to where the value crosses 0.5."),
                          (1.5, first_fall + "a seed moved by augmentation, or a sac that folds around the "
                                "great vessels, is crossed more than once, and the surface is where the "
                                "ray leaves the structure for good (5.5 mm)."),)),
        Case("starts outside", (enters, 1.0), np.array(4.25),
             "The seed is outside (values 0 at first); the ray enters at 2 mm and leaves between 0.6 "
             "(4 mm) and 0.2 (5 mm): at 4.25 mm.",
             known_wrong=((0.0, "a ray whose first sample is outside can still cross the structure later: "
                                "look for the last fall over the whole ray, not only from t = 0."),
                          (4.0, "4 mm is the last sample inside; interpolate to where the value crosses 0.5."),
                          (1.5, "that is where the ray enters (0 -> 1 between 1 and 2 mm); the target is "
                                "where it leaves."))),
        Case("never inside", (never, 1.0), np.array(0.0),
             "A ray that never enters the structure (a seed moved outside it, looking away) gets 0.",
             known_wrong=((4.0, "a ray that never enters gets 0, not the ray's length."),)),
        Case("still inside at the end", (still, 2.0), np.array(6.0),
             "A ray that never leaves is clipped at its end: the last sample, t = (S - 1) x step = 6 mm.",
             known_wrong=((0.0, "this ray is inside all the way: it has not left, so clip it at its end, "
                                "(S - 1) x step = 6 mm, rather than calling it empty (0)."),
                          (8.0, "the last sample is at (S - 1) x step = 6 mm (the first is at t = 0), "
                                "not S x step = 8 mm."))),
    ]
    return run_cases("last_exit", lambda v, s: _scalar(fn(v, s)), cases)


def check_equivalent_radius(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(mask (I, J, K) bool, affine (4, 4)) -> mm``: the radius of the ball with the
    mask's volume, (3 V / (4 pi))^(1/3) with V in mm^3 (baselines.equivalent_radius_mm)."""
    from wof_teach.baselines import equivalent_radius_mm

    box = np.zeros((14, 14, 14), bool)
    box[2:12, 2:12, 2:12] = True                                  # 1000 voxels
    iso = np.eye(4)
    aniso = np.diag([0.5, 1.0, 3.0, 1.0])                         # 1.5 mm^3 voxels
    c, s = np.cos(0.6), np.sin(0.6)
    turned = np.eye(4)
    turned[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ np.diag([0.5, 1.0, 3.0])
    ball = lambda volume: (3 * volume / (4 * np.pi)) ** (1 / 3)
    counted = "you counted voxels, not mm^3: multiply the count by the voxel volume |det A[:3, :3]|."
    cases = [
        Case("1000 voxels of 1 mm", (box, iso), np.array(ball(1000.0)),
             "V = 1000 mm^3 and 4/3 pi r^3 = V gives r = (3 V / (4 pi))^(1/3) = 6.20 mm.",
             known_wrong=((10.0, "10 mm is the cube root of V, the side of a cube of that volume; a ball "
                                 "of volume V has r = (3 V / (4 pi))^(1/3)."),
                          (2 * ball(1000.0), "that is the diameter; the radius is half of it."),
                          (np.sqrt(3 * 1000 / (4 * np.pi)), "a volume needs the cube root, not the square root."))),
        Case("anisotropic 0.5 x 1 x 3 mm voxels", (box, aniso), np.array(ball(1500.0)),
             "Each voxel holds 0.5 x 1 x 3 = 1.5 mm^3, so V = 1500 mm^3.",
             known_wrong=((ball(1000.0), counted),
                          (ball(1000.0 * 1.5**3), "the mean spacing cubed (1.5^3 = 3.4 mm^3) is not the "
                                                  "voxel volume of a 0.5 x 1 x 3 mm voxel (1.5 mm^3)."))),
        Case("the same grid, turned", (box, turned), np.array(equivalent_radius_mm(box, turned)),
             "Turning the grid changes no volume: the voxel volume is |det A[:3, :3]| = 1.5 mm^3.",
             known_wrong=((ball(1000.0), counted),
                          (ball(1000.0 * abs(np.prod(np.diag(turned)[:3]))),
                           "the diagonal of a turned affine is not the voxel size: use |det A[:3, :3]| "
                           "(or the lengths of its columns)."))),
    ]
    return run_cases("equivalent_radius", lambda m, a: _scalar(fn(m, a)), cases)


# --- One-shot LV and myocardium: the balanced wall loss and two nested surfaces ----------------------

def check_balanced_myo_loss(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(thickness (R,), reference (R,), min_wall_mm) -> scalar`` (mm): the mean error over
    the rays whose reference wall is at least min_wall_mm thick, plus the mean predicted thickness
    over the others (the valve rays), each 0 when it has no rays (tasks.lv_myo's L_myo)."""
    import torch

    from wof_teach.tasks.lv_myo import MIN_WALL_MM, LVMyoTask

    def library(t: np.ndarray, ref: np.ndarray) -> float:          # the task's own L_myo (min wall MIN_WALL_MM)
        t, ref = torch.as_tensor(t, dtype=torch.float64), torch.as_tensor(ref, dtype=torch.float64)
        r_in = torch.full_like(ref, 20.0)
        return float(LVMyoTask().loss_terms(torch.stack([r_in, t], 1), torch.stack([r_in, ref, r_in + ref], 1))[1])

    pred, ref = np.array([2.0, 3.0, 4.0, 1.5]), np.array([2.0, 5.0, 4.0, 0.0])
    thin_p, thin_r = np.array([1.0, 2.0]), np.array([0.5, 2.0])
    rng = np.random.default_rng(9)
    rand_p, rand_r = rng.uniform(0, 6, 12), np.where(rng.uniform(size=12) < 0.3, 0.0, rng.uniform(2, 8, 12))
    as_torch = lambda *a: tuple(torch.as_tensor(x, dtype=torch.float64) if isinstance(x, np.ndarray) else x for x in a)
    cases = [
        Case("three wall rays, one valve ray", as_torch(pred, ref, 1.0), np.array(2 / 3 + 1.5),
             "Wall rays 0-2 have errors 0, 2, 0 (mean 0.667 mm); the valve ray predicts a 1.5 mm wall "
             "where there is none: L_myo = 0.667 + 1.5 = 2.167 mm.",
             known_wrong=((0.875, "that is the plain mean absolute error over all four rays: the one valve "
                                  "ray then weighs a quarter, and a network can ignore the valves. Average "
                                  "the wall rays and the valve rays separately, then add."),
                          (2 / 3, "the valve rays are missing: over rays with no wall (reference below "
                                  "min_wall_mm) add the mean predicted thickness."),
                          (1.5, "the wall rays are missing: add the mean |error| over the rays whose "
                                "reference wall is at least min_wall_mm."))),
        Case("a wall thinner than min_wall_mm", as_torch(thin_p, thin_r, 1.0), np.array(1.0),
             "The 0.5 mm reference wall is below min_wall_mm = 1: it counts as a valve ray, whose error is "
             "its predicted thickness (1 mm); the other ray is exact.",
             known_wrong=((0.25, "a reference wall below min_wall_mm (here 0.5 mm < 1 mm) counts as 'no "
                                 "myocardium': compare with >= min_wall_mm, not > 0."),)),
        Case("no valve rays", as_torch(np.array([1.0, 2.0]), np.array([1.0, 3.0]), 1.0), np.array(0.5),
             "Both rays cross the wall (errors 0 and 1): the valve term has no rays and adds 0, not the "
             "mean of nothing (NaN)."),
        Case("twelve random rays", as_torch(rand_p, rand_r, MIN_WALL_MM), np.array(library(rand_p, rand_r)),
             "mean(|t - ref|[ref >= min_wall]) + mean(t[ref < min_wall]), each 0 without rays."),
    ]
    return run_cases("balanced_myo_loss", lambda t, r, m: _scalar(fn(t, r, m)), cases)


def check_nested_radii(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(raw (R, 2), min_wall_mm) -> (R, 2)``: per ray the endocardial radius max(raw_0, 0)
    and the epicardial radius r_in + |raw_1|, with walls thinner than min_wall_mm dropped to 0
    (tasks.lv_myo.LVMyoTask.radii_mm)."""
    import torch

    from wof_teach.tasks.lv_myo import MIN_WALL_MM, LVMyoTask

    one = lambda r_in, t: torch.tensor([[r_in, t]], dtype=torch.float64)
    rng = torch.Generator().manual_seed(4)
    raw = torch.cat([torch.rand(10, 1, generator=rng) * 30 - 3, torch.randn(10, 1, generator=rng) * 4], 1).double()
    library = torch.stack(list(LVMyoTask().radii_mm(raw).values()), 1).numpy()
    cases = [
        Case("an ordinary ray", (one(20.0, 5.0), MIN_WALL_MM), np.array([[20.0, 25.0]]),
             "Inner radius 20 mm and a 5 mm wall: the epicardium is at r_in + r_myo = 25 mm.",
             known_wrong=((np.array([[20.0, 5.0]]), "the second column is the epicardial radius r_in + "
                                                     "thickness, not the thickness."),
                          (np.array([[25.0, 20.0]]), "the columns are swapped: endocardium first."))),
        Case("a negative thickness output", (one(18.0, -4.0), MIN_WALL_MM), np.array([[18.0, 22.0]]),
             "The thickness is |raw| = 4 mm, so the epicardium is at 22 mm.",
             known_wrong=((np.array([[18.0, 18.0]]), "clamping the thickness at 0 turns -4 into no wall; the "
                                                     "task keeps it non-negative with |raw|, so the output "
                                                     "can cross 0 without the wall vanishing."),
                          (np.array([[18.0, 14.0]]), "a negative raw thickness put the epicardium inside the "
                                                     "endocardium; the thickness is |raw|."))),
        Case("a negative inner radius", (one(-2.0, 3.0), MIN_WALL_MM), np.array([[0.0, 3.0]]),
             "A radius is never negative: r_in = max(raw, 0) = 0, and the 3 mm wall starts there.",
             known_wrong=((np.array([[-2.0, 1.0]]), "clamp the inner radius at 0 before adding the wall: a "
                                                    "negative radius points the vertex backwards."),
                          (np.array([[2.0, 5.0]]), "the inner radius is max(raw, 0), not |raw|: a seed on "
                                                   "the cavity's edge gives 0, not a mirrored radius."))),
        Case("a wall thinner than min_wall_mm", (one(25.0, 0.5), MIN_WALL_MM), np.array([[25.0, 25.0]]),
             "A 0.5 mm wall is below min_wall_mm = 1: a valve ray, where the epicardium meets the "
             "endocardium (no myocardium is drawn there).",
             known_wrong=((np.array([[25.0, 25.5]]), "walls thinner than min_wall_mm are dropped (thickness 0): "
                                                     "they are the valve rays."),)),
        Case("ten random rays", (raw, MIN_WALL_MM), library,
             "r_in = max(raw_0, 0); t = |raw_1|, set to 0 where below min_wall_mm; return [r_in, r_in + t]."),
    ]

    def as_array(r, m):
        out = fn(r, m)
        if isinstance(out, (tuple, list)):
            out = torch.stack([torch.as_tensor(o, dtype=torch.float64) for o in out], 1)
        return out

    return run_cases("nested_radii", as_array, cases)


# --- Measuring a segmentation: Dice with empty masks, the quality of one triangle ------------------

def check_dice(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(prediction, reference) -> float`` on bool masks: 2 |A n B| / (|A| + |B|), 1.0 when
    both are empty and 0.0 when only one is (metrics.dice)."""
    a = np.zeros((4, 4, 4), bool)
    b = np.zeros((4, 4, 4), bool)
    a[0, :2, :] = True                  # 8 voxels
    b[0, 1:3, :] = True                 # 8 voxels, 4 shared
    empty = np.zeros((4, 4, 4), bool)
    ints = a.astype(np.uint8), (b * 255).astype(np.uint8)       # 0/1 and 0/255 masks
    cases = [
        Case("8 and 8 voxels sharing 4", (a, b), np.array(0.5),
             "2 x 4 / (8 + 8) = 0.5.",
             known_wrong=((1 / 3, "4 / 12 is |A n B| / |A u B|, the Jaccard index (IoU), not Dice."),
                          (0.25, "4 / 16 forgot the factor 2: Dice is 2 |A n B| / (|A| + |B|)."))),
        Case("both empty", (empty, empty), np.array(1.0),
             "Both masks say the structure is absent: they agree, and DSC is defined as 1 (0 / 0 "
             "otherwise).",
             known_wrong=((0.0, "two empty masks agree perfectly; scoring them 0 would punish a correct "
                                "'not there'. Return 1 when |A| + |B| = 0."),)),
        Case("prediction empty", (empty, b), np.array(0.0),
             "Nothing predicted where there is a structure: no overlap, DSC 0."),
        Case("0/1 and 0/255 masks", ints, np.array(0.5),
             "Treat any non-zero voxel as inside (convert to bool first): sums of 0/255 values are not "
             "voxel counts.",
             known_wrong=((2 * 4 * 255 / (8 + 8 * 255), "you summed the mask values, not the voxels: "
                                                         "convert to bool first."),)),
    ]
    return run_cases("dice", lambda p, r: _scalar(fn(p, r)), cases)


def check_triangle_quality(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(a, b, c) -> (min_angle_deg, aspect_ratio)`` for one triangle's corners (3,):
    the smallest interior angle in degrees and Verdict's aspect ratio
    l_max (l_a + l_b + l_c) / (4 sqrt(3) area) (metrics.min_angle_deg, metrics.aspect_ratio)."""
    import torch

    from wof_teach.metrics import aspect_ratio, min_angle_deg
    from wof_teach.priors import Mesh

    def library(*corners):
        mesh = Mesh(torch.tensor(np.array(corners), dtype=torch.float64), torch.tensor([[0, 1, 2]]))
        return np.array([float(min_angle_deg(mesh)[0]), float(aspect_ratio(mesh)[0])])

    equilateral = (np.zeros(3), np.array([2.0, 0, 0]), np.array([1.0, np.sqrt(3), 0]))
    right = (np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    flat = (np.zeros(3), np.array([4.0, 0, 0]), np.array([3.0, 0.5, 1.0]))
    right_ar = (1 + np.sqrt(2)) / np.sqrt(3)
    cases = [
        Case("equilateral", equilateral, np.array([60.0, 1.0]),
             "Every angle is 60 degrees, and the aspect ratio is 1 for the best triangle there is.",
             known_wrong=((np.array([np.pi / 3, 1.0]), "the angle is in radians; return degrees."),)),
        Case("right isosceles", right, np.array([45.0, right_ar]),
             "Angles 90, 45, 45. Longest side sqrt 2, perimeter 2 + sqrt 2, area 1/2: "
             "sqrt 2 (2 + sqrt 2) / (4 sqrt 3 / 2) = 1.3938.",
             known_wrong=((np.array([np.pi / 4, right_ar]), "the angle is in radians; return degrees."),
                          (np.array([90.0, right_ar]), "90 degrees is the largest angle; the quality "
                                                       "measure is the smallest."),
                          (np.array([45.0, right_ar / np.sqrt(2)]), "use the longest side, not the "
                                                                    "shortest, in the aspect ratio."),
                          (np.array([45.0, np.sqrt(2)]), "that is longest / shortest side; Verdict's "
                                                         "aspect ratio is l_max (l_a + l_b + l_c) / "
                                                         "(4 sqrt(3) area)."))),
        Case("a flat, tilted triangle in 3D", flat, library(*flat),
             "Work in 3D: the angle at a corner is atan2(|u x v|, u . v) of its two edge vectors, the "
             "area is half |u x v|."),
    ]
    def answer(a, b, c):
        out = fn(a, b, c)
        return None if out is None else np.array([float(v) for v in out])

    return run_cases("triangle_quality", answer, cases)
