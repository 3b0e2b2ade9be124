"""wof_teach.viz: meshes in, a self-contained 3D page and a non-blank PNG out."""

from __future__ import annotations

import io
import re

import numpy as np
import pytest
import torch

from wof_teach import viz

TETRA_VERTICES = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
TETRA_FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])   # outward


class _MeshLike:
    def __init__(self, vertices, faces):
        self.vertices, self.faces = vertices, faces


def test_to_polydata_keeps_positions_and_triangles():
    poly = viz.to_polydata((TETRA_VERTICES, TETRA_FACES))
    np.testing.assert_array_equal(np.asarray(poly.points), TETRA_VERTICES)
    np.testing.assert_array_equal(np.asarray(poly.regular_faces), TETRA_FACES)


def test_to_polydata_takes_mesh_objects_and_torch_tensors():
    mesh = _MeshLike(torch.tensor(TETRA_VERTICES, dtype=torch.float32), torch.tensor(TETRA_FACES))
    poly = viz.to_polydata(mesh)
    assert poly.n_points == 4 and poly.n_cells == 4
    np.testing.assert_allclose(np.asarray(poly.points), TETRA_VERTICES, atol=1e-6)


@pytest.mark.parametrize("faces, message", [
    (np.array([[0, 1, 4]]), r"faces index vertices 0\.\.3, got 0\.\.4"),
    (np.array([[0, 1, 2, 3]]), r"faces must be \(F, 3\) triangles, got \(1, 4\)"),
])
def test_to_polydata_rejects_bad_faces(faces, message):
    with pytest.raises(ValueError, match=message):
        viz.to_polydata((TETRA_VERTICES, faces))


def test_to_polydata_rejects_2d_vertices():
    with pytest.raises(ValueError, match=r"vertices must be \(V, 3\), got \(4, 2\)"):
        viz.to_polydata((TETRA_VERTICES[:, :2], TETRA_FACES))


def test_to_polydata_names_what_it_cannot_draw():
    with pytest.raises(TypeError, match="cannot draw int"):
        viz.to_polydata(3)


def test_unknown_mode_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("WOF_VIZ", "webgl")
    with pytest.raises(ValueError, match=r"WOF_VIZ='webgl': expected one of \('trame', 'static'\)"):
        viz.viz_mode()


@pytest.fixture(scope="module")
def tetra_view():
    import os
    os.environ["WOF_VIZ"] = "static"
    return viz.show((TETRA_VERTICES, TETRA_FACES), scalars=np.arange(4.0), title="A tetrahedron",
                    window_size=(320, 240))


def test_static_png_has_the_window_size_and_is_not_blank(tetra_view):
    import matplotlib.image

    img = matplotlib.image.imread(io.BytesIO(tetra_view.png), format="png")
    assert img.shape[:2] == (240, 320)
    background = img[0, 0, :3]
    assert (np.abs(img[..., :3] - background).max(axis=-1) > 0.1).mean() > 0.02


def test_static_page_is_self_contained(tetra_view):
    page = tetra_view.vtkjs_html
    assert page.lstrip().lower().startswith(("<!doctype html", "<html"))
    assert len(page) > 100_000, "vtk.js and the scene should be inlined in the page"
    external = re.findall(r"""(?:src|href)\s*=\s*["'](?:https?:)?//""", page)
    assert external == [], f"the 3D page loads external resources: {external}"
    # links its script creates: vtk.js adds favicons from kitware.github.io unless pointed away
    assert "kitware.github.io/vtk-js/icon" not in page
    assert viz.offline_page('e.setAttribute("href",`https://kitware.github.io/vtk-js/icon/'
                            'favicon-${t}x${t}.png`)') == 'e.setAttribute("href",`data:,`)'
    assert "Using wasm_dir" not in page


def test_html_fragment_embeds_page_and_png(tetra_view):
    fragment = tetra_view.to_html()
    assert fragment.count("<iframe") == 1 and 'class="wof-view-3d"' in fragment
    assert "srcdoc=" in fragment and "data:image/png;base64," in fragment
    assert 'title="A tetrahedron"' in fragment
    bundle = tetra_view._repr_mimebundle_()
    assert set(bundle) == {"text/html", "image/png"}


def test_show_rejects_nothing_to_draw():
    with pytest.raises(ValueError, match="at least one mesh"):
        viz.show()



def test_triangle_widget_computes_the_library_quality_in_the_page(tmp_path):
    """The drag widget's JavaScript `quality` (run by node) equals metrics.quality on random triangles."""
    import json
    import shutil
    import subprocess

    import torch

    from wof_teach.metrics import aspect_ratio, min_angle_deg, scaled_jacobian
    from wof_teach.priors import Mesh

    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (make book installs npm, which brings it)")
    rng = np.random.default_rng(3)
    triangles = rng.uniform(0, 300, (20, 3, 2))
    script = tmp_path / "check.mjs"
    script.write_text(f"import {{ quality }} from {json.dumps((viz.JS_DIR / 'triangle_quality.js').as_uri())};\n"
                      f"console.log(JSON.stringify({json.dumps(triangles.tolist())}.map(quality)));\n")
    got = json.loads(subprocess.run([node, str(script)], capture_output=True, text=True, check=True).stdout)
    vertices = torch.tensor(np.concatenate([triangles, np.zeros((20, 3, 1))], 2).reshape(-1, 3), dtype=torch.float64)
    mesh = Mesh(vertices, torch.arange(60).reshape(20, 3))
    np.testing.assert_allclose([g["minAngleDeg"] for g in got], min_angle_deg(mesh).numpy(), rtol=1e-9)
    np.testing.assert_allclose([g["aspectRatio"] for g in got], aspect_ratio(mesh).numpy(), rtol=1e-9)
    np.testing.assert_allclose([g["scaledJacobian"] for g in got], scaled_jacobian(mesh).numpy(), rtol=1e-9)
    widget = viz.triangle_quality()
    assert len(widget.corners) == 3 and "export function quality" in widget._esm


_DOM_STUB = """
const canvases = [];
const element = (tag) => { const e = { style: {}, children: [], listeners: {}, value: "", width: 0, height: 0,
  append(...c) { this.children.push(...c); }, addEventListener(t, f) { this.listeners[t] = f; },
  getContext: () => ({ createImageData: (w, h) => ({ data: new Uint8ClampedArray(w * h * 4) }), putImageData() {} }),
  getBoundingClientRect: () => ({ left: 10, top: 20, width: 300, height: 250 }) };
  if (tag === "canvas") canvases.push(e); return e; };
globalThis.document = { createElement: element };
globalThis.Option = function (text, value) { return { text, value }; };
"""


def test_slice_viewer_click_picks_the_voxel_on_the_full_resolution_grid(tmp_path):
    """A click on the slice (run by node on a stub DOM) sets picked_ijk: the voxel under the cursor,
    scaled back from the subsampled volume to the image's own indices."""
    import json
    import shutil
    import subprocess

    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (make book installs npm, which brings it)")
    image = np.zeros((220, 10, 8), dtype=np.float32)                  # 220 > 110: every 2nd voxel shown
    widget = viz.slice_viewer(image, (1.0, 1.0, 1.0), axis=2)
    assert widget.step == 2 and widget.picked_ijk == [] and widget.shape == [110, 5, 4]
    state = {k: getattr(widget, k) for k in ("shape", "spacing_mm", "mask_names", "mask_colors", "axis",
                                             "index", "window_hu", "level_hu", "step", "picked_ijk")}
    # Slice k = 2 of the shown volume; the canvas is 110 columns (i) by 5 rows (j, top row = last j).
    # A click at column 40.5 / 110 and row 0.5 / 5 of its box is shown voxel (40, 4, 2): image (80, 8, 4).
    script = tmp_path / "click.mjs"
    script.write_text(_DOM_STUB + f"""
const {{ default: viewer }} = await import({json.dumps((viz.JS_DIR / 'slice_viewer.js').as_uri())});
const state = {{ ...{json.dumps(state)}, volume: new DataView(new Int16Array(2200).buffer),
                 labels: new DataView(new Uint8Array(2200).buffer) }};
const model = {{ get: (k) => state[k], set: (k, v) => {{ state[k] = v; }}, save_changes: () => {{}} }};
const root = element("div");
viewer.render({{ model, el: root }});
canvases[0].listeners.click({{ clientX: 10 + 40.5 / 110 * 300, clientY: 20 + 0.5 / 5 * 250 }});
console.log(JSON.stringify({{ picked: state.picked_ijk, text: root.children[0].children[3].textContent }}));
""")
    got = json.loads(subprocess.run([node, str(script)], capture_output=True, text=True, check=True).stdout)
    assert got["picked"] == [80, 8, 4]
    assert got["text"].endswith("picked voxel (80, 8, 4)")


def test_live_view_in_a_kernel_prints_nothing_into_the_cell(tmp_path):
    """In Jupyter (trame mode, `make lab`), the cell shows the viewer and no library chatter:
    trame-vtklocal prints its WASM folder when its server starts."""
    import nbclient
    import nbformat
    cell = nbformat.v4.new_code_cell(
        "import os\nos.environ['WOF_VIZ'] = 'trame'\nfrom wof_teach import viz\n"
        f"viz.show(({TETRA_VERTICES.tolist()}, {TETRA_FACES.tolist()}))")
    notebook = nbformat.v4.new_notebook(cells=[cell])
    nbclient.NotebookClient(notebook, timeout=120, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    kinds = [output["output_type"] for output in cell.outputs]
    assert kinds == ["execute_result"], cell.outputs
    assert "application/vnd.jupyter.widget-view+json" in cell.outputs[0]["data"]
