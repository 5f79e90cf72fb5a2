"""Open and run the notebooks the way JupyterLab does, without a browser.

    python scripts/lab_check.py [notebooks/01_gridmap.ipynb ...]     # default: every notebook

Starts ``jupyter lab`` on a free local port (``scripts/lab_server.py``, with the project
kernel in a scratch Jupyter data folder), checks that the Lab page is served and that the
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
import sys
import tempfile
import time
from pathlib import Path

from lab_server import JupyterServer, send_request  # scripts/lab_server.py

ROOT = Path(__file__).resolve().parents[1]


def run_all(lab: JupyterServer, notebook: str) -> list[tuple[int, str, str]]:
    content = lab.api("GET", f"/api/contents/{notebook}")["content"]
    session = lab.api("POST", "/api/sessions", {
        "path": notebook, "type": "notebook", "name": Path(notebook).name,
        "kernel": {"name": content["metadata"]["kernelspec"]["name"]}})
    ws = lab.kernel_channels(session["kernel"]["id"], timeout=1800)
    errors: list[tuple[int, str, str]] = []
    try:
        code_cells = [c for c in content["cells"] if c["cell_type"] == "code"]
        for number, cell in enumerate(code_cells, 1):
            msg_id = send_request(ws, "execute_request", {
                "code": "".join(cell["source"]), "silent": False, "store_history": True,
                "user_expressions": {}, "allow_stdin": False, "stop_on_error": True}, username="lab_check")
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
        lab.api("DELETE", f"/api/sessions/{session['id']}")


def main(argv: list[str]) -> int:
    notebooks = argv or sorted(str(p.relative_to(ROOT)) for p in (ROOT / "notebooks").glob("*.ipynb"))
    with tempfile.TemporaryDirectory(prefix="etnapatrol-lab-check-") as scratch, \
            JupyterServer(ROOT, Path(scratch), app="jupyterlab") as lab:
        status, _ = lab.api("GET", "/lab", raw=True)
        extensions = [e["name"] for e in lab.api("GET", "/lab/api/extensions")]
        print(f"JupyterLab page: HTTP {status}; extensions: {', '.join(extensions)}")
        ok = status == 200 and "jupyter-widgets-jupyterlab-manager" in extensions
        for notebook in notebooks:
            start = time.perf_counter()
            result = run_all(lab, notebook)
            failed = result[0][0] != 0
            ok &= not failed
            what = (f"cell {result[0][0]} raised {result[0][1]}: {result[0][2]}" if failed
                    else f"{result[0][2]} ran without error")
            print(f"{notebook}: {what} ({time.perf_counter() - start:.0f} s)", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
