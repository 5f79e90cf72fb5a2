"""A Jupyter server of our own, with the project kernel installed in a scratch Jupyter data folder.

Shared by ``scripts/lab_check.py`` (runs the notebooks through JupyterLab's APIs),
``scripts/lab_screenshot.py`` (drives JupyterLab in headless Chromium) and
``tests/test_lab_save.py`` (open-then-save through the contents API)::

    with JupyterServer(root, scratch, app="jupyterlab") as server:
        server.api("GET", "/api/status")
        ws = server.kernel_channels(kernel_id)
        msg_id = send_request(ws, "kernel_info_request")

The server listens on a free loopback port with a random token, serves ``root`` and finds the
kernel ``etnapatrol`` (``make kernel``'s name and display name) in ``<scratch>/prefix``; its
runtime, config, IPython and Matplotlib folders are in ``scratch`` too, so that nothing of the
user's own Jupyter setup takes part.
"""

from __future__ import annotations

import json
import os
import secrets
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from notebook_metadata import KERNEL_DISPLAY_NAME, KERNEL_NAME  # noqa: E402

__all__ = ["JupyterServer", "free_port", "send_request"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class JupyterServer:
    """``python -m <app>`` (``jupyter_server`` or ``jupyterlab``) serving ``root``.

    ``args``: more command-line options; ``env``: more environment variables, a value of None
    removing one.
    """

    def __init__(self, root: Path, scratch: Path, *, app: str = "jupyter_server", args: Sequence[str] = (),
                 env: Mapping[str, str | None] | None = None, start_timeout: float = 60) -> None:
        self.root, self.port, self.token = Path(root), free_port(), secrets.token_hex(16)
        prefix = Path(scratch) / "prefix"
        subprocess.run([sys.executable, "-m", "ipykernel", "install", "--prefix", str(prefix), "--name", KERNEL_NAME,
                        "--display-name", KERNEL_DISPLAY_NAME], check=True, capture_output=True)
        environ = {**os.environ, "JUPYTER_PATH": str(prefix / "share" / "jupyter"),
                   "JUPYTER_RUNTIME_DIR": str(scratch / "runtime"), "JUPYTER_CONFIG_DIR": str(scratch / "config"),
                   "IPYTHONDIR": str(scratch / "ipython"), "MPLCONFIGDIR": str(scratch / "mpl")}
        for name, value in (env or {}).items():
            if value is None:
                environ.pop(name, None)
            else:
                environ[name] = value
        self.process = subprocess.Popen(
            [sys.executable, "-m", app, "--no-browser", f"--port={self.port}", "--ip=127.0.0.1",
             f"--IdentityProvider.token={self.token}", f"--ServerApp.root_dir={self.root}", "--allow-root", *args],
            env=environ, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + start_timeout
        while True:
            try:
                self.api("GET", "/api/status")
                return
            except (urllib.error.URLError, ConnectionError):
                if time.monotonic() > deadline:
                    self.close()
                    raise RuntimeError(f"{app} did not start within {start_timeout:.0f} s") from None
                time.sleep(0.25)

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def api(self, method: str, path: str, body: dict | None = None, raw: bool = False) -> Any:
        """A REST call with the token: the decoded JSON, or ``(status, bytes)`` with ``raw``."""
        request = urllib.request.Request(
            f"{self.base}{path}", method=method, data=None if body is None else json.dumps(body).encode(),
            headers={"Authorization": f"token {self.token}", "Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=30) as response:
            data = response.read()
            return (response.status, data) if raw else (json.loads(data) if data else None)

    def kernel_channels(self, kernel_id: str, timeout: float = 60):
        """The websocket of a kernel's channels (websocket-client, which JupyterLab installs)."""
        import websocket

        return websocket.create_connection(f"ws://127.0.0.1:{self.port}/api/kernels/{kernel_id}/channels",
                                           header=[f"Authorization: token {self.token}"], timeout=timeout)

    def close(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()

    def __enter__(self) -> "JupyterServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def send_request(ws: Any, msg_type: str, content: Mapping[str, Any] | None = None, username: str = "etnapatrol") -> str:
    """Send a shell-channel request (``execute_request``, ``kernel_info_request``); its msg_id."""
    msg_id = uuid.uuid4().hex
    ws.send(json.dumps({"header": {"msg_id": msg_id, "username": username, "session": uuid.uuid4().hex,
                                   "msg_type": msg_type, "version": "5.3"},
                        "parent_header": {}, "metadata": {}, "channel": "shell", "content": dict(content or {})}))
    return msg_id
