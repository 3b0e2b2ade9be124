"""Check the gauge exercises: the parallel transport angle between two frames, turning features.

Chapter "Gauge equivariance". Angles are radians in each vertex's tangent frame (x-axis gauge_x,
y-axis normal x gauge_x); feats (N, C, 2M+1) hold rho_0 and the (cos n, sin n) pairs."""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from .core import Case, CheckResult, checker, run_cases
from .inputs import on_copies


def _rho(feats: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """rho(angle) written with complex numbers: pair n, read as cos_n + i sin_n, times e^(i n angle).

    The checker's own reference (the chapter's reader writes the library's rotate_features).

    Args:
        feats: (N, C, 2M+1) features.
        angle_rad: (N,) one angle per row.

    Returns:
        (N, C, 2M+1) turned features.
    """
    order = (feats.shape[-1] - 1) // 2
    z = feats[..., 1::2] + 1j * feats[..., 2::2]                                  # (N, C, M)
    z = z * np.exp(1j * angle_rad[:, None, None] * np.arange(1, order + 1))       # (N, C, M)
    out = feats.copy()
    out[..., 1::2], out[..., 2::2] = z.real, z.imag
    return out


@checker
def check_rotate_features(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(feats (N, C, 2M+1), angle_rad (N,)) -> (N, C, 2M+1)`` applies rho(angle).

    rho_0 unchanged, each (cos n, sin n) pair turned anticlockwise by n * angle, every row by its
    own angle; `feats` must be left as it was (the reference, `_rho`, is the checker's own).
    """
    import torch

    f64 = torch.float64
    quarter = torch.tensor([np.pi / 2], dtype=f64)
    x1 = torch.tensor([[[5.0, 1.0, 0.0]]], dtype=f64)                 # order 1: (rho0, cos, sin)
    x2 = torch.tensor([[[0.0, 0.0, 0.0, 1.0, 0.0]]], dtype=f64)
    rows = torch.tensor([[[0.0, 1.0, 0.0]], [[0.0, 1.0, 0.0]]], dtype=f64)
    row_angles = torch.tensor([np.pi / 2, np.pi], dtype=f64)
    rng = torch.Generator().manual_seed(2)
    xr = torch.randn(6, 3, 5, generator=rng, dtype=f64)
    gr = torch.rand(6, generator=rng, dtype=f64) * 6.28
    cases = [
        Case("order 1, a quarter turn", (x1, quarter), np.array([[[5.0, 0.0, 1.0]]]),
             "rho_0 stays 5; (1, 0) turned by 90 degrees is (0, 1).",
             known_wrong=((np.array([[[5.0, 0.0, -1.0]]]),
                           "the pair turned the wrong way: rho(g) turns anticlockwise, (1, 0) -> "
                           "(cos g, sin g) = (0, 1) for a quarter turn."),
                          (np.array([[[-1.0, 5.0, 0.0]]]),
                           "component 0 is rho_0, a scalar that does not turn; the pairs are "
                           "components (1, 2), (3, 4), ..."))),
        Case("order 2 turns twice as fast", (x2, quarter), np.array([[[0.0, 0.0, 0.0, -1.0, 0.0]]]),
             "An order-2 pair turns by 2 * angle: a quarter turn of the gauge is a half turn here.",
             known_wrong=((np.array([[[0.0, 0.0, 0.0, 0.0, 1.0]]]),
                           "the order-2 pair turned by 1 * angle; it turns twice as fast, by "
                           "2 * angle: a quarter turn of the gauge is a half turn here."),)),
        Case("every row its own angle", (rows, row_angles),
             np.array([[[0.0, 0.0, 1.0]], [[0.0, -1.0, 0.0]]]),
             "Row 0 turns by 90 degrees, row 1 by 180: (0, 1) and (-1, 0).",
             known_wrong=((np.array([[[0.0, 0.0, 1.0]], [[0.0, 0.0, 1.0]]]),
                           "both rows turned by the first angle: angle_rad (N,) holds one angle per "
                           "row; broadcast it over the channels, e.g. angle_rad[:, None]."),)),
        Case("random features", (xr, gr), _rho(xr.numpy(), gr.numpy()),
             "Turn every (cos n, sin n) pair with the 2x2 rotation by n * angle, per row."),
    ]
    return run_cases("rotate_features", on_copies(fn, ("feats", "angle_rad")), cases)


def _fold_frames(fold_rad: float, angle_rad: float) -> tuple:
    """Frames of p (normal z, x-axis x) and of q, whose plane is p's turned by fold_rad about y.

    q's x-axis points angle_rad round from the direction that p's x-axis has on q's plane, so the
    transport q -> p is angle_rad. Each of the four is (1, 3) float64, for one edge.
    """
    import torch

    c, s = math.cos(fold_rad), math.sin(fold_rad)
    e1, e2 = np.array([c, 0.0, -s]), np.array([0.0, 1.0, 0.0])        # p's x and y carried to q
    x_q = math.cos(angle_rad) * e1 + math.sin(angle_rad) * e2
    return tuple(torch.tensor(np.array([v]), dtype=torch.float64)
                 for v in ([s, 0.0, c], x_q, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]))


def _projected(normal_q, gauge_x_q, normal_p, gauge_x_p) -> np.ndarray:
    """The plausible mistake: q's x-axis read in p's frame without carrying it over first."""
    a, n, x = gauge_x_q.numpy(), normal_p.numpy(), gauge_x_p.numpy()
    return np.arctan2((a * np.cross(n, x)).sum(1), (a * x).sum(1))


@checker
def check_transport_angle(fn: Callable[..., Any]) -> CheckResult:
    """Check ``fn(normal_q, gauge_x_q, normal_p, gauge_x_p (E, 3)) -> (E,)``: g_{q->p} in radians.

    q's x-axis is carried into p's tangent plane by the smallest rotation taking normal_q onto
    normal_p, and its angle read in p's frame (x = gauge_x_p, y = normal_p x gauge_x_p), in
    (-pi, pi]. The last case compares with the library's geometry of an icosphere
    (gem_geometry(...).transport_rad), which the GEM networks use.
    """
    import torch

    from wof_teach import priors
    from wof_teach.nn.geometry import gem_geometry

    f64 = torch.float64
    flat = (torch.tensor([[0.0, 0.0, 1.0]], dtype=f64), torch.tensor([[0.0, 1.0, 0.0]], dtype=f64),
            torch.tensor([[0.0, 0.0, 1.0]], dtype=f64), torch.tensor([[1.0, 0.0, 0.0]], dtype=f64))
    fold_45 = _fold_frames(math.radians(60), math.radians(45))
    fold_m120 = _fold_frames(math.radians(60), math.radians(-120))
    mesh = priors.icosphere(1, dtype=f64)
    geo = gem_geometry(mesh)
    src, dst = geo.edge_index
    sphere = (geo.normals[src], geo.gauge_x[src], geo.normals[dst], geo.gauge_x[dst])   # (E, 3) each
    sign = ("the angle has the wrong sign: carry q's x-axis to p (carrying p's to q gives "
            "g_{p->q} = -g_{q->p}), take p's y-axis as normal_p x gauge_x_p, and use atan2, not "
            "arccos (which drops the sign).")
    projected = ("you read q's x-axis in p's frame without carrying it over: across a fold its "
                 "component across the hinge shrinks by the cosine of the fold angle. Rotate it "
                 "first, by the smallest rotation taking normal_q onto normal_p (Rodrigues' formula).")
    degrees = "that is the angle in degrees; return radians."
    cases = [
        Case("one plane, q's x-axis a quarter turn from p's", flat, np.array([np.pi / 2]),
             "Both tangent planes are z = 0; q's x-axis is p's y-axis, at +90 degrees in p's frame.",
             known_wrong=((np.array([-np.pi / 2]), sign), (np.array([90.0]), degrees))),
        Case("a 60-degree fold, q's x-axis at 45 degrees", fold_45, np.array([np.pi / 4]),
             "q's plane is p's turned 60 degrees about y; rotated back flat, q's x-axis lies at "
             "45 degrees in p's frame.",
             known_wrong=((_projected(*fold_45), projected), (np.array([-np.pi / 4]), sign),
                          (np.array([45.0]), degrees))),
        Case("a 60-degree fold, q's x-axis at -120 degrees", fold_m120, np.array([-2 * np.pi / 3]),
             "Rotated back flat, q's x-axis lies at -120 degrees in p's frame; angles lie in (-pi, pi].",
             known_wrong=((np.array([4 * np.pi / 3]), "the right direction, but return the angle in "
                                                      "(-pi, pi], atan2's range."),
                          (np.array([2 * np.pi / 3]), sign), (_projected(*fold_m120), projected))),
        Case("every edge of an icosphere of level 1", sphere, geo.transport_rad.numpy(),
             "Checked against gem_geometry(mesh).transport_rad: rotate gauge_x_q by the smallest "
             "rotation taking normal_q onto normal_p, then atan2 against p's y and x axes.",
             known_wrong=((_projected(*sphere), projected),)),
    ]
    return run_cases("transport_angle",
                     on_copies(fn, ("normal_q", "gauge_x_q", "normal_p", "gauge_x_p")), cases)
