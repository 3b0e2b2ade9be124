"""Show meshes in 3D: live and interactive in Jupyter, a picture plus a rotatable view in the book.

Chapter "Introduction" and every chapter after it. Positions are drawn as given (world mm for
anything that came from an image); nothing here transforms geometry.

One entry point, :func:`show`. Where it draws depends on the environment variable ``WOF_VIZ``:

- ``trame`` (the default, and what ``make lab`` sets): pyvista's trame backend, a live
  interactive view that talks to the kernel;
- ``static`` (what ``make book`` and ``make test`` set): an off-screen render returned as a
  :class:`StaticView`, which a notebook displays as a self-contained vtk.js page (rotate and
  zoom with no kernel and no network) with the PNG snapshot beside it for print.
"""

from __future__ import annotations

import base64
import contextlib
import html
import io
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import anywidget
import numpy as np
import traitlets

# Off-screen VTK on a Linux machine without a display: EGL, else VTK tries X and prints
# "bad X server connection" into the page. trame-vtklocal fetches VTK-WASM at run time unless
# pointed at a folder; the empty one shipped with the package keeps everything offline.
if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
os.environ.setdefault("VTK_WASM_DIR_OVERRIDE", str(Path(__file__).parent / "_no_vtk_wasm"))

import pyvista as pv  # noqa: E402  (after the environment above)

VIZ_MODE_ENV = "WOF_VIZ"
VIZ_MODES = ("trame", "static")
WINDOW_SIZE = (720, 480)
BACKGROUND = "white"
MESH_COLOR = "#d9a273"
JS_DIR = Path(__file__).with_name("js")      # the widgets' JavaScript, one file each


@dataclass(frozen=True)
class StaticView:
    """A rendered scene for pages without a kernel.

    Attributes:
        png: the snapshot, PNG bytes, ``window_size`` pixels.
        vtkjs_html: a complete HTML page (vtk.js and the scene inlined, no external URL).
        title: what the scene shows; used as the frame's accessible title.
        height_px: height of the interactive frame in the page, pixels.
    """

    png: bytes
    vtkjs_html: str
    title: str
    height_px: int

    def to_html(self) -> str:
        """The interactive frame with the snapshot folded beneath it, as an HTML fragment."""
        png_b64 = base64.b64encode(self.png).decode("ascii")
        title = html.escape(self.title)
        return (
            f'<figure class="wof-view" style="margin:0 0 1em 0">'
            f'<iframe class="wof-view-3d" title="{title}" srcdoc="{html.escape(self.vtkjs_html)}" '
            f'style="width:100%;height:{self.height_px}px;border:1px solid #ddd;border-radius:4px" '
            f'loading="eager"></iframe>'
            f'<figcaption style="font-size:0.85em;color:#555">{title} '
            f"(drag to rotate, scroll to zoom, shift-drag to pan)"
            f"<details><summary>Static image</summary>"
            f'<img class="wof-view-png" alt="{title}" src="data:image/png;base64,{png_b64}"/>'
            f"</details></figcaption></figure>"
        )

    def _repr_mimebundle_(self, include: Any = None, exclude: Any = None) -> dict[str, str]:
        # HTML for web pages; the PNG for renderers that take no HTML (PDF, LaTeX).
        return {"text/html": self.to_html(),
                "image/png": base64.b64encode(self.png).decode("ascii")}


def viz_mode() -> str:
    """The drawing mode named by ``WOF_VIZ`` (``trame`` when unset)."""
    mode = os.environ.get(VIZ_MODE_ENV, "trame").strip().lower()
    if mode not in VIZ_MODES:
        raise ValueError(f"environment variable {VIZ_MODE_ENV}={mode!r}: expected one of {VIZ_MODES}")
    return mode


def to_polydata(obj: Any) -> pv.DataSet:
    """Turn a mesh-like object into a pyvista dataset.

    Args:
        obj: a pyvista dataset (returned as is); an object with ``vertices`` (V, 3) and
            ``faces`` (F, 3) attributes, such as ``wof_teach.priors.Mesh``; or a
            ``(vertices, faces)`` pair. Arrays may be numpy or torch.

    Returns:
        the surface as ``pyvista.PolyData`` (triangles), positions unchanged.
    """
    if isinstance(obj, pv.DataSet):
        return obj
    if hasattr(obj, "vertices") and hasattr(obj, "faces"):
        vertices, faces = obj.vertices, obj.faces
    elif isinstance(obj, (tuple, list)) and len(obj) == 2:
        vertices, faces = obj
    else:
        raise TypeError(f"cannot draw {type(obj).__name__}: expected a pyvista dataset, an object "
                        "with .vertices and .faces, or a (vertices, faces) pair")
    vertices = _as_numpy(vertices).astype(np.float64)
    faces = _as_numpy(faces).astype(np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must be (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (F, 3) triangles, got {faces.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(f"faces index vertices 0..{len(vertices) - 1}, got {faces.min()}..{faces.max()}")
    cells = np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces])   # (F, 4): 3, i, j, k
    return pv.PolyData(vertices, cells.ravel())


def _as_numpy(a: Any) -> np.ndarray:
    if hasattr(a, "detach"):  # a torch tensor, on any device
        a = a.detach().cpu().numpy()
    return np.asarray(a)


def scene(*objects: Any, scalars: Any = None, window_size: tuple[int, int] = WINDOW_SIZE,
          **mesh_kwargs: Any) -> pv.Plotter:
    """An off-screen plotter with each object added, for chapters that add more (rays, points).

    Args:
        objects: anything :func:`to_polydata` takes.
        scalars: per-vertex (V,) values coloured on the first object, or None.
        window_size: (width, height) in pixels.
        mesh_kwargs: passed to ``Plotter.add_mesh`` for every object (e.g. ``opacity``).
    """
    plotter = pv.Plotter(off_screen=True, window_size=window_size)
    plotter.set_background(BACKGROUND)
    for i, obj in enumerate(objects):
        kwargs = {"show_edges": True, "edge_color": "#555555", "smooth_shading": False, **mesh_kwargs}
        if i == 0 and scalars is not None:
            kwargs["scalars"] = _as_numpy(scalars)
        elif "color" not in kwargs:
            kwargs["color"] = MESH_COLOR
        plotter.add_mesh(to_polydata(obj), **kwargs)
    return plotter


def show(*objects: Any, title: str = "3D view", scalars: Any = None,
         window_size: tuple[int, int] = WINDOW_SIZE, **mesh_kwargs: Any) -> Any:
    """Draw meshes (or a prepared :func:`scene`) in 3D, the way the current mode asks for.

    Args:
        objects: meshes as :func:`to_polydata` takes them, or a single ``pyvista.Plotter``.
        title: what the view shows (caption and accessible name).
        scalars: per-vertex (V,) values for the first mesh, or None for a plain colour.
        window_size: (width, height) of the render in pixels.
        mesh_kwargs: passed to ``Plotter.add_mesh``.

    Returns:
        in ``trame`` mode pyvista's live viewer widget; in ``static`` mode a :class:`StaticView`.
        Either displays itself as the last expression of a notebook cell.
    """
    mode = viz_mode()
    if len(objects) == 1 and isinstance(objects[0], pv.Plotter):
        plotter = objects[0]
    elif objects:
        plotter = scene(*objects, scalars=scalars, window_size=window_size, **mesh_kwargs)
    else:
        raise ValueError("show() needs at least one mesh or a Plotter")
    if mode == "trame":
        with _without_trame_chatter():
            return plotter.show(jupyter_backend="trame", return_viewer=True)
    return render_static(plotter, title=title)


def _without_trame_chatter() -> contextlib.AbstractContextManager:
    """trame-vtklocal prints its WASM folder whenever it starts a view or a page: keep it out of
    the cell and the built page."""
    return contextlib.redirect_stdout(io.StringIO())


def render_static(plotter: pv.Plotter, title: str = "3D view") -> StaticView:
    """Render `plotter` off screen to a PNG and a self-contained vtk.js page, then close it."""
    png = _png_bytes(plotter.screenshot(return_img=True))
    with _without_trame_chatter():
        page = offline_page(plotter.trame.export_html(None).getvalue())
    height_px = int(plotter.window_size[1])
    plotter.close()
    return StaticView(png=png, vtkjs_html=page, title=title, height_px=height_px)


# vtk.js adds <link rel="icon"> tags pointing at kitware.github.io when its page loads, so
# every 3D view would fetch favicons from the network; an empty data URI keeps it offline.
_VTKJS_FAVICON = re.compile(r"https?://kitware\.github\.io/vtk-js/icon/favicon-[^`'\"]*")


def offline_page(page: str) -> str:
    """The vtk.js page with the favicon links its script adds pointed at an empty data URI."""
    return _VTKJS_FAVICON.sub("data:,", page)


def _png_bytes(image: np.ndarray) -> bytes:
    """(H, W, 3 or 4) uint8 pixels -> PNG bytes."""
    import matplotlib.image

    buf = io.BytesIO()
    matplotlib.image.imsave(buf, image, format="png")
    return buf.getvalue()


class SubdivisionCounter(anywidget.AnyWidget):
    """A slider over icosphere subdivision levels that shows V, E and F at each level.

    The counts are computed in the browser (V = 10 * 4^l + 2, E = 30 * 4^l, F = 20 * 4^l), so
    the slider works on the built site without a kernel. ``level`` syncs back in a live kernel.
    """

    _esm = JS_DIR / "subdivision_counter.js"
    level = traitlets.Int(2).tag(sync=True)


SLICE_VIEW_MAX_VOXELS = 110          # per axis: keeps an inlined volume near 1 MB on a page
MASK_COLORS = {"pericardium": "#f5c400", "lv_cavity": "#e8384f", "lv_myocardium": "#1fb5c9",
               "lumen": "#c84bd6"}


class SliceViewer(anywidget.AnyWidget):
    """Slices of a CT volume with window/level, a slice slider and mask outlines.

    Everything is drawn in the browser from a copy of the volume kept in the widget, so the
    sliders work on the built site with no kernel. Build it with :func:`slice_viewer`. A click
    on the slice picks a voxel: the page shows its (i, j, k) on the full-resolution grid, and in a
    live kernel ``picked_ijk`` holds it (``io.voxel_to_world(affine, picked_ijk)`` is a seed, mm).
    """

    _esm = JS_DIR / "slice_viewer.js"
    volume = traitlets.Bytes().tag(sync=True)
    labels = traitlets.Bytes().tag(sync=True)
    shape = traitlets.List(traitlets.Int()).tag(sync=True)
    spacing_mm = traitlets.List(traitlets.Float()).tag(sync=True)
    mask_names = traitlets.List(traitlets.Unicode()).tag(sync=True)
    mask_colors = traitlets.List(traitlets.Unicode()).tag(sync=True)
    axis = traitlets.Int(2).tag(sync=True)
    index = traitlets.Int(0).tag(sync=True)
    window_hu = traitlets.Int(800).tag(sync=True)
    level_hu = traitlets.Int(150).tag(sync=True)
    step = traitlets.Int(1).tag(sync=True)                 # subsampling: volume voxel n = image voxel n * step
    picked_ijk = traitlets.List(traitlets.Int()).tag(sync=True)   # [] until a click; image voxel indices


def slice_viewer(image_hu: np.ndarray, spacing_mm: Any, masks: dict[str, np.ndarray] | None = None,
                 *, window_hu: int = 800, level_hu: int = 150, axis: int = 2) -> SliceViewer:
    """A :class:`SliceViewer` of a CT volume, subsampled to at most SLICE_VIEW_MAX_VOXELS per axis.

    Args:
        image_hu: (I, J, K) HU in voxel order (any affine; slices are along voxel axes).
        spacing_mm: (3,) voxel size, mm, so slices are drawn with the right aspect.
        masks: {structure: (I, J, K) bool} outlined in colour (at most 8).
        window_hu, level_hu: the starting grey-scale window (800/150 suits CCTA).
        axis: the voxel axis to slice across first.
    """
    image_hu = _as_numpy(image_hu)
    step = max(1, int(np.ceil(max(image_hu.shape) / SLICE_VIEW_MAX_VOXELS)))
    vol = np.ascontiguousarray(np.clip(image_hu[::step, ::step, ::step], -1024, 3071).astype("<i2"))
    masks = masks or {}
    if len(masks) > 8:
        raise ValueError(f"slice_viewer shows at most 8 masks, got {len(masks)}")
    labels = np.zeros(vol.shape, dtype=np.uint8)
    for bit, (name, mask) in enumerate(masks.items()):
        mask = _as_numpy(mask)
        if mask.shape != image_hu.shape:
            raise ValueError(f"mask {name!r} has shape {mask.shape}, the image {image_hu.shape}")
        labels |= (mask[::step, ::step, ::step].astype(np.uint8) << bit)
    names = list(masks)
    return SliceViewer(volume=vol.tobytes(), labels=np.ascontiguousarray(labels).tobytes(),
                       shape=list(vol.shape), spacing_mm=[float(s) * step for s in np.ravel(spacing_mm)],
                       mask_names=names, mask_colors=[MASK_COLORS.get(n, "#33cc33") for n in names],
                       axis=axis, index=vol.shape[axis] // 2, window_hu=window_hu, level_hu=level_hu,
                       step=step)


def mid_slices(image_hu: np.ndarray, spacing_mm: Any, masks: dict[str, np.ndarray] | None = None,
               *, window_hu: float = 800.0, level_hu: float = 150.0, title: str = "",
               colors: dict[str, str] | None = None, at_ijk: Any = None):
    """A matplotlib figure of three slices along the voxel axes (the middle ones), masks outlined.

    Args:
        image_hu: (I, J, K) HU.
        spacing_mm: (3,) voxel size, so each slice has its true aspect ratio.
        masks: {name: (I, J, K) bool}, drawn as coloured contours.
        window_hu, level_hu: grey-scale window.
        colors: {name: matplotlib colour} for the contours (default: the structure colours).
        at_ijk: (3,) voxel index the three slices pass through (default: the middle voxel), e.g.
            a landmark's voxel.

    Returns:
        the matplotlib Figure (a notebook displays it).
    """
    import matplotlib.pyplot as plt

    image_hu = _as_numpy(image_hu)
    spacing = np.ravel(spacing_mm).astype(float)
    masks = masks or {}
    color = lambda name: (colors or {}).get(name) or MASK_COLORS.get(name, "#33cc33")
    centre = [n // 2 for n in image_hu.shape] if at_ijk is None else [int(round(float(c))) for c in at_ijk]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
    for a, ax in enumerate(axes):
        mid = min(max(centre[a], 0), image_hu.shape[a] - 1)
        dims = [d for d in range(3) if d != a]
        take = lambda vol: np.take(vol, mid, axis=a).T                  # rows = second remaining axis
        extent = (0, image_hu.shape[dims[0]] * spacing[dims[0]], 0, image_hu.shape[dims[1]] * spacing[dims[1]])
        ax.imshow(take(image_hu), cmap="gray", origin="lower", extent=extent,
                  vmin=level_hu - window_hu / 2, vmax=level_hu + window_hu / 2)
        for name, mask in masks.items():
            sl = take(_as_numpy(mask)).astype(float)
            if sl.any():
                ax.contour(sl, levels=[0.5], colors=[color(name)], linewidths=1.0,
                           extent=extent, origin="lower")
        ax.set_title(f"slice {mid} across voxel axis {'IJK'[a]}")
        ax.set_xlabel(f"axis {'IJK'[dims[0]]} (mm)")
        ax.set_ylabel(f"axis {'IJK'[dims[1]]} (mm)")
    handles = [plt.Line2D([], [], color=color(n), label=n) for n in masks]
    if handles:
        fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.06 if handles else 0, 1, 1))
    return fig


def structures_scene(meshes: dict[str, Any], tubes: dict[str, tuple[Any, Any]] | None = None,
                     *, opacity: dict[str, float] | None = None,
                     window_size: tuple[int, int] = WINDOW_SIZE) -> pv.Plotter:
    """A plotter with named structures in their mask colours and vessels as tubes.

    Args:
        meshes: {structure: mesh as to_polydata takes it}.
        tubes: {vessel name: (points (N, 3) mm, radii (N,) mm)} drawn as tubes of those radii.
        opacity: {structure: 0..1}; default 1, except the pericardium at 0.25.
    """
    plotter = pv.Plotter(off_screen=True, window_size=window_size)
    plotter.set_background(BACKGROUND)
    alpha = {"pericardium": 0.25, **(opacity or {})}
    for name, mesh in meshes.items():
        plotter.add_mesh(to_polydata(mesh), color=MASK_COLORS.get(name, MESH_COLOR),
                         opacity=alpha.get(name, 1.0), smooth_shading=True, label=name)
    for name, (points, radii) in (tubes or {}).items():
        line = pv.lines_from_points(_as_numpy(points).astype(np.float64))
        line["radius_mm"] = _as_numpy(radii).astype(np.float64)
        plotter.add_mesh(line.tube(scalars="radius_mm", absolute=True, n_sides=12),
                         color=MASK_COLORS["lumen"], label=name)
    return plotter


class ImageSlider(anywidget.AnyWidget):
    """A slider that flips between prepared pictures (e.g. one render per subdivision level).

    The pictures travel with the widget, so it works on the built site with no kernel.
    Build it with :func:`image_slider`.
    """

    _esm = JS_DIR / "image_slider.js"
    images = traitlets.List(traitlets.Unicode()).tag(sync=True)
    labels = traitlets.List(traitlets.Unicode()).tag(sync=True)
    name = traitlets.Unicode("").tag(sync=True)
    index = traitlets.Int(0).tag(sync=True)



class TriangleQuality(anywidget.AnyWidget):
    """One triangle whose corners the reader drags (in the page, no kernel needed), with its
    minimum angle, Verdict aspect ratio and scaled Jacobian read out as it moves.

    The page computes them with the definitions of wof_teach.metrics.quality (tests/test_viz.py
    runs the page's function beside the library). `corners` holds the three (x, y) corners in
    pixels of the 360 x 260 drawing, updated when a drag ends.
    """

    _esm = JS_DIR / "triangle_quality.js"
    corners = traitlets.List(traitlets.List(traitlets.Float())).tag(sync=True)


def triangle_quality(corners: Any = ((60.0, 210.0), (300.0, 210.0), (170.0, 40.0))) -> TriangleQuality:
    """A :class:`TriangleQuality` widget starting from `corners` (3, 2), pixels (y down)."""
    corners = [[float(x), float(y)] for x, y in np.asarray(corners, dtype=float).reshape(3, 2)]
    return TriangleQuality(corners=corners)


def image_slider(pictures: dict[str, Any], *, name: str = "", start: int = 0) -> ImageSlider:
    """A slider over pictures: {label: plotter, StaticView or PNG bytes}, shown in that order."""
    pngs = []
    for picture in pictures.values():
        if isinstance(picture, pv.Plotter):
            picture = _png_bytes(picture.screenshot(return_img=True))
        elif isinstance(picture, StaticView):
            picture = picture.png
        pngs.append(base64.b64encode(picture).decode("ascii"))
    if not pngs:
        raise ValueError("image_slider needs at least one picture")
    return ImageSlider(images=pngs, labels=list(pictures), name=name, index=min(start, len(pngs) - 1))


def rays_scene(starts_mm: Any, ends_mm: Any, surfaces: dict[str, Any] | None = None, *,
               window_size: tuple[int, int] = WINDOW_SIZE) -> pv.Plotter:
    """Rays as line segments from starts (R, 3) to ends (R, 3) mm, over named surfaces."""
    plotter = structures_scene(surfaces or {}, window_size=window_size)
    starts, ends = _as_numpy(starts_mm).astype(np.float64), _as_numpy(ends_mm).astype(np.float64)
    points = np.concatenate([starts, ends])                                  # (2R, 3)
    n = len(starts)
    cells = np.column_stack([np.full(n, 2), np.arange(n), np.arange(n, 2 * n)]).ravel()
    plotter.add_mesh(pv.PolyData(points, lines=cells), color="#f5a623", line_width=1.5)
    # the first ray's start as a small sphere mesh (vtk.js mishandles points drawn as spheres)
    plotter.add_mesh(pv.Sphere(radius=1.5, center=starts[0]), color="#d0021b")
    return plotter
