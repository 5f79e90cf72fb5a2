"""Opening then saving a study notebook in JupyterLab leaves its bytes unchanged (issue 12).

A real Jupyter server (the one JupyterLab runs on) serves a copy of ``notebooks/`` with the
project kernel installed in a scratch Jupyter data folder. For each notebook the test does what
JupyterLab does on open and save: reads the notebook model (contents API), starts a session with
the kernel the notebook names, takes the kernel's ``language_info`` (kernel_info reply) and the
kernel spec into the metadata as JupyterLab's session context does, and PUTs the model back. The
file must come back byte for byte. ``scripts/lab_screenshot.py --save-check`` does the same in
JupyterLab itself, in headless Chromium.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path

import pytest

from etnapatrol import reproduce, study

websocket = pytest.importorskip("websocket")

NOTEBOOKS_DIR = reproduce.default_notebooks_dir()
KERNEL_NAME, KERNEL_DISPLAY = "etnapatrol", "Python 3 (etnapatrol)"  # Makefile's KERNEL_NAME / _DISPLAY


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Server:
    def __init__(self, root: Path, scratch: Path):
        self.port, self.token = _free_port(), secrets.token_hex(16)
        prefix = scratch / "prefix"
        subprocess.run([sys.executable, "-m", "ipykernel", "install", "--prefix", str(prefix), "--name", KERNEL_NAME,
                        "--display-name", KERNEL_DISPLAY], check=True, capture_output=True)
        env = {**os.environ, "JUPYTER_PATH": str(prefix / "share" / "jupyter"),
               "JUPYTER_RUNTIME_DIR": str(scratch / "runtime"), "JUPYTER_CONFIG_DIR": str(scratch / "config"),
               "IPYTHONDIR": str(scratch / "ipython"), "MPLCONFIGDIR": str(scratch / "mpl")}
        self.process = subprocess.Popen(
            [sys.executable, "-m", "jupyter_server", "--no-browser", f"--port={self.port}", "--ip=127.0.0.1",
             f"--IdentityProvider.token={self.token}", f"--ServerApp.root_dir={root}", "--allow-root"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for _ in range(120):
            try:
                self.api("GET", "/api/status")
                return
            except (urllib.error.URLError, ConnectionError):
                time.sleep(0.25)
        self.close()
        raise RuntimeError("jupyter server did not start within 30 s")

    def api(self, method: str, path: str, body: dict | None = None):
        request = urllib.request.Request(
            f"http://127.0.0.1:{self.port}{path}", method=method,
            data=None if body is None else json.dumps(body).encode(),
            headers={"Authorization": f"token {self.token}", "Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=30) as response:
            data = response.read()
            return json.loads(data) if data else None

    def language_info(self, kernel_id: str) -> dict:
        ws = websocket.create_connection(f"ws://127.0.0.1:{self.port}/api/kernels/{kernel_id}/channels",
                                         header=[f"Authorization: token {self.token}"], timeout=60)
        try:
            msg_id = uuid.uuid4().hex
            ws.send(json.dumps({"header": {"msg_id": msg_id, "username": "test", "session": uuid.uuid4().hex,
                                           "msg_type": "kernel_info_request", "version": "5.3"},
                                "parent_header": {}, "metadata": {}, "content": {}, "channel": "shell"}))
            while True:
                message = json.loads(ws.recv())
                if message.get("msg_type") == "kernel_info_reply" and \
                        message.get("parent_header", {}).get("msg_id") == msg_id:
                    return message["content"]["language_info"]
        finally:
            ws.close()

    def close(self) -> None:
        self.process.terminate()
        self.process.wait(timeout=30)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("lab")
    shutil.copytree(NOTEBOOKS_DIR, root / "notebooks")
    srv = _Server(root, tmp_path_factory.mktemp("jupyter"))
    srv.root = root
    yield srv
    srv.close()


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
            content["metadata"]["language_info"] = server.language_info(session["kernel"]["id"])
        finally:
            server.api("DELETE", f"/api/sessions/{session['id']}")
        server.api("PUT", f"/api/contents/{path}", {"type": "notebook", "format": "json", "content": content})
        written = (server.root / path).read_bytes()
        assert written == committed, f"{name}: open-then-save changes the file (run `make strip`)"
