"""`make lab`'s live mode: a Jupyter kernel with WOF_VIZ=trame draws a 3D view and a widget.

The other viz tests run the static mode the built book uses. Here a real kernel (jupyter_client,
as JupyterLab starts one) runs a 3D cell and a widget cell; the 3D view must come back as a
widget whose trame page is served from this machine (and answers), never from the network.
"""

from __future__ import annotations

import os
import urllib.request

import pytest

jupyter_client = pytest.importorskip("jupyter_client")

CELL = """
import re
import ipywidgets
from wof_teach import viz
from wof_teach.priors import icosphere
view = viz.show(icosphere(1), title="live")
display(view)
display(ipywidgets.IntSlider(3, description="level"))
print("SRC", re.search(r'src="([^"]+)"', view.value).group(1))
"""


def execute(client, code: str) -> list[dict]:
    """iopub messages (type, content) of one execution, up to the kernel going idle."""
    msg_id = client.execute(code)
    messages = []
    while True:
        msg = client.get_iopub_msg(timeout=180)
        if msg["parent_header"].get("msg_id") != msg_id:
            continue
        messages.append({"type": msg["msg_type"], "content": msg["content"]})
        if msg["msg_type"] == "status" and msg["content"]["execution_state"] == "idle":
            return messages


def test_live_kernel_draws_a_3d_view_and_a_widget_from_this_machine():
    env = {**os.environ, "WOF_VIZ": "trame", "OMP_NUM_THREADS": "1"}
    manager, client = jupyter_client.manager.start_new_kernel(kernel_name="python3", env=env)
    try:
        messages = execute(client, CELL)
        errors = [m["content"] for m in messages if m["type"] == "error"]
        assert not errors, errors[0]["evalue"] if errors else ""
        widgets = [m for m in messages if m["type"] == "display_data"
                   and "application/vnd.jupyter.widget-view+json" in m["content"]["data"]]
        assert len(widgets) == 2                                   # the 3D view and the slider
        printed = "".join(m["content"]["text"] for m in messages if m["type"] == "stream")
        src = printed.split("SRC ")[-1].strip()
        assert src.startswith("http://localhost:"), src
        # the idle kernel's event loop serves the trame page, as it does for JupyterLab
        with urllib.request.urlopen(src, timeout=60) as reply:
            assert reply.status == 200 and len(reply.read()) > 500
    finally:
        client.stop_channels()
        manager.shutdown_kernel(now=True)
