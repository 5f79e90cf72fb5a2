"""Open and run the notebooks the way JupyterLab does, without a browser.

    python scripts/lab_check.py [notebooks/01_gridmap.ipynb ...]     # default: every notebook

Starts ``jupyter lab`` on a free local port, checks that the Lab page is served and that the
ipywidgets extension (the sliders of 01_gridmap, the play widget) is installed, then for each
notebook: reads it through the server's contents API, starts a kernel session for its path (so the
kernel runs in ``notebooks/``, as in Lab) and sends every code cell over the kernel's websocket, in
order, as "Run All" does, stopping at the first error. The notebooks run as they are, with the
defaults of their ``parameters`` cell (the ``smoke`` budget), so a committed result of a larger
budget is never replaced (the figure goes to ``results/executed/scratch-smoke/``).

Prints one line per notebook and exits 1 if any cell raised.
"""

from __future__ import annotations

import json
import secrets
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path

import websocket  # websocket-client, installed with jupyterlab

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Lab:
    def __init__(self) -> None:
        self.port, self.token = _free_port(), secrets.token_hex(16)
        self.base = f"http://127.0.0.1:{self.port}"
        self.process = subprocess.Popen(
            [sys.executable, "-m", "jupyterlab", "--no-browser", f"--port={self.port}",
             f"--IdentityProvider.token={self.token}", f"--ServerApp.root_dir={ROOT}", "--allow-root"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for _ in range(60):
            try:
                self.api("GET", "/api/status")
                return
            except (urllib.error.URLError, ConnectionError):
                time.sleep(0.5)
        self.close()
        raise SystemExit("jupyter lab did not start within 30 s")

    def api(self, method: str, path: str, body: dict | None = None, raw: bool = False):
        request = urllib.request.Request(
            f"{self.base}{path}", method=method, data=None if body is None else json.dumps(body).encode(),
            headers={"Authorization": f"token {self.token}", "Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=30) as response:
            data = response.read()
            return (response.status, data) if raw else (json.loads(data) if data else None)

    def run_all(self, notebook: str) -> list[tuple[int, str, str]]:
        content = self.api("GET", f"/api/contents/{notebook}")["content"]
        session = self.api("POST", "/api/sessions", {
            "path": notebook, "type": "notebook", "name": Path(notebook).name,
            "kernel": {"name": content["metadata"]["kernelspec"]["name"]}})
        ws = websocket.create_connection(
            f"ws://127.0.0.1:{self.port}/api/kernels/{session['kernel']['id']}/channels",
            header=[f"Authorization: token {self.token}"], timeout=1800)
        errors: list[tuple[int, str, str]] = []
        try:
            code_cells = [c for c in content["cells"] if c["cell_type"] == "code"]
            for number, cell in enumerate(code_cells, 1):
                msg_id = uuid.uuid4().hex
                ws.send(json.dumps({
                    "header": {"msg_id": msg_id, "username": "lab_check", "session": uuid.uuid4().hex,
                               "msg_type": "execute_request", "version": "5.3"},
                    "parent_header": {}, "metadata": {}, "channel": "shell",
                    "content": {"code": "".join(cell["source"]), "silent": False, "store_history": True,
                                "user_expressions": {}, "allow_stdin": False, "stop_on_error": True}}))
                while True:
                    message = json.loads(ws.recv())
                    if message.get("parent_header", {}).get("msg_id") != msg_id:
                        continue
                    if message["msg_type"] == "error":
                        errors.append((number, message["content"]["ename"], message["content"]["evalue"][:300]))
                    if message["channel"] == "shell" and message["msg_type"] == "execute_reply":
                        break
                if errors:
                    break
            return errors if errors else [(0, "", f"{len(code_cells)} code cells")]
        finally:
            ws.close()
            self.api("DELETE", f"/api/sessions/{session['id']}")

    def close(self) -> None:
        self.process.terminate()
        self.process.wait(timeout=30)


def main(argv: list[str]) -> int:
    notebooks = argv or sorted(str(p.relative_to(ROOT)) for p in (ROOT / "notebooks").glob("*.ipynb"))
    lab = Lab()
    try:
        status, _ = lab.api("GET", "/lab", raw=True)
        extensions = [e["name"] for e in lab.api("GET", "/lab/api/extensions")]
        print(f"JupyterLab page: HTTP {status}; extensions: {', '.join(extensions)}")
        ok = status == 200 and "jupyter-widgets-jupyterlab-manager" in extensions
        for notebook in notebooks:
            start = time.perf_counter()
            result = lab.run_all(notebook)
            failed = result[0][0] != 0
            ok &= not failed
            what = (f"cell {result[0][0]} raised {result[0][1]}: {result[0][2]}" if failed
                    else f"{result[0][2]} ran without error")
            print(f"{notebook}: {what} ({time.perf_counter() - start:.0f} s)", flush=True)
    finally:
        lab.close()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
