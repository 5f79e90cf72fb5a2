"""Opening then saving a study notebook in JupyterLab leaves its bytes unchanged (issue 12).

A real Jupyter server (the one JupyterLab runs on) serves a copy of ``notebooks/`` with the
project kernel installed in a scratch Jupyter data folder. For each notebook the test does what
JupyterLab does on open and save: reads the notebook model (contents API), starts a session with
the kernel the notebook names, takes the kernel's ``language_info`` (kernel_info reply) and the
kernel spec into the metadata as JupyterLab's session context does, and PUTs the model back. The
file must come back byte for byte. The server is ``scripts/lab_server.py``'s, as for
``scripts/lab_check.py``. ``scripts/lab_screenshot.py --save-check`` does the same in
JupyterLab itself, in headless Chromium.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

from etnapatrol import study
from etnapatrol.study import reproduce

pytest.importorskip("websocket")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from lab_server import JupyterServer, send_request  # noqa: E402

NOTEBOOKS_DIR = reproduce.default_notebooks_dir()


def language_info(server: JupyterServer, kernel_id: str) -> dict:
    """The kernel's ``language_info``, from its kernel_info reply."""
    ws = server.kernel_channels(kernel_id)
    try:
        msg_id = send_request(ws, "kernel_info_request", username="test")
        while True:
            message = json.loads(ws.recv())
            if message.get("msg_type") == "kernel_info_reply" and \
                    message.get("parent_header", {}).get("msg_id") == msg_id:
                return message["content"]["language_info"]
    finally:
        ws.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("lab")
    shutil.copytree(NOTEBOOKS_DIR, root / "notebooks")
    with JupyterServer(root, tmp_path_factory.mktemp("jupyter")) as srv:
        yield srv


def test_open_then_save_through_the_server_changes_no_byte(server):
    specs = server.api("GET", "/api/kernelspecs")["kernelspecs"]
    for name in study.NOTEBOOKS:
        path = f"notebooks/{name}.ipynb"
        committed = (NOTEBOOKS_DIR / f"{name}.ipynb").read_bytes()
        model = server.api("GET", f"/api/contents/{path}?type=notebook&content=1")
        content = model["content"]
        kernel = content["metadata"]["kernelspec"]["name"]
        assert kernel in specs, f"{name} names kernel {kernel!r}, which `make kernel` does not install"
        session = server.api("POST", "/api/sessions", {"path": path, "type": "notebook", "name": f"{name}.ipynb",
                                                       "kernel": {"name": kernel}})
        try:
            # what JupyterLab's session context writes into the model once the kernel is up
            spec = specs[kernel]["spec"]
            content["metadata"]["kernelspec"] = {"name": kernel, "display_name": spec["display_name"],
                                                 "language": spec["language"]}
            content["metadata"]["language_info"] = language_info(server, session["kernel"]["id"])
        finally:
            server.api("DELETE", f"/api/sessions/{session['id']}")
        server.api("PUT", f"/api/contents/{path}", {"type": "notebook", "format": "json", "content": content})
        written = (server.root / path).read_bytes()
        assert written == committed, f"{name}: open-then-save changes the file (run `make strip`)"
