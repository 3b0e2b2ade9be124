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
        return plotter.show(jupyter_backend="trame", return_viewer=True)
    return render_static(plotter, title=title)


def render_static(plotter: pv.Plotter, title: str = "3D view") -> StaticView:
    """Render `plotter` off screen to a PNG and a self-contained vtk.js page, then close it."""
    png = _png_bytes(plotter.screenshot(return_img=True))
    # trame-vtklocal prints its WASM folder on import; keep that out of the page.
    with contextlib.redirect_stdout(io.StringIO()):
        page = plotter.trame.export_html(None).getvalue()
    height_px = int(plotter.window_size[1])
    plotter.close()
    return StaticView(png=png, vtkjs_html=page, title=title, height_px=height_px)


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

    _esm = r"""
    function render({ model, el }) {
      const slider = Object.assign(document.createElement("input"),
        { type: "range", min: 0, max: 7, step: 1, value: model.get("level") });
      slider.setAttribute("aria-label", "subdivision level");
      const out = document.createElement("span");
      out.style.marginLeft = "1em";
      out.style.fontFamily = "monospace";
      const update = () => {
        const l = Number(model.get("level"));
        const p = 4 ** l;
        out.textContent = `level ${l}: V = ${10 * p + 2}, E = ${30 * p}, F = ${20 * p}` +
                          `, V - E + F = ${10 * p + 2 - 30 * p + 20 * p}`;
      };
      slider.addEventListener("input", () => {
        model.set("level", Number(slider.value));
        model.save_changes();
      });
      model.on("change:level", update);
      update();
      el.classList.add("wof-subdivision-counter");
      el.append(slider, out);
    }
    export default { render };
    """
    level = traitlets.Int(2).tag(sync=True)
