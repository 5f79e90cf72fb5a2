"""Give the study notebooks the metadata JupyterLab writes back, so that opening and saving one
leaves ``git diff`` empty.

    python scripts/notebook_metadata.py [--check] [notebooks/*.ipynb]    # default: every notebook

When JupyterLab opens a notebook and its kernel starts, it sets ``metadata.kernelspec`` from the
kernel's spec (name, display name, language) and ``metadata.language_info`` from the kernel's
``kernel_info`` reply; a notebook committed without them opens as modified. This script writes
both as the project kernel gives them (``make kernel``: :data:`KERNEL_NAME`, ipykernel's
``language_info`` for this Python), after ``nbstripout --keep-id`` has removed outputs and
execution counts (``make strip`` runs both). ``--check`` changes nothing and exits 1 when a
notebook differs. The Python version in ``language_info`` is the venv's (3.11.x): a JupyterLab
on another patch release writes its own.
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat

ROOT = Path(__file__).resolve().parents[1]
#: The project kernel of ``make kernel`` (``ipykernel install --name etnapatrol``).
KERNEL_NAME = "etnapatrol"
KERNEL_DISPLAY_NAME = "Python 3 (etnapatrol)"


def kernelspec() -> dict:
    """``metadata.kernelspec`` as JupyterLab writes it for the project kernel."""
    return {"display_name": KERNEL_DISPLAY_NAME, "language": "python", "name": KERNEL_NAME}


def language_info() -> dict:
    """``metadata.language_info`` as the kernel reports it (ipykernel's own dict)."""
    from ipykernel.ipkernel import IPythonKernel

    return dict(IPythonKernel.language_info)


def fix(path: Path, check: bool = False) -> bool:
    """Set the two entries; True when the file was (or, with ``check``, would be) changed."""
    before = path.read_text(encoding="utf-8")
    nb = nbformat.reads(before, as_version=4)
    nb.metadata["kernelspec"] = kernelspec()
    nb.metadata["language_info"] = language_info()
    after = nbformat.writes(nb) + "\n"
    if after == before:
        return False
    if not check:
        path.write_text(after, encoding="utf-8")
    return True


def main(argv: list[str]) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 when a notebook differs")
    parser.add_argument("notebooks", nargs="*", type=Path, help="default: every notebook under notebooks/")
    args = parser.parse_args(argv)
    check = args.check
    paths = args.notebooks or sorted((ROOT / "notebooks").glob("*.ipynb"))
    missing = [p for p in paths if not p.is_file()]
    if missing:
        parser.error(f"no such notebook: {', '.join(map(str, missing))}")
    changed = [p for p in paths if fix(p, check)]
    for p in changed:
        print(f"{p}: {'metadata differs from what JupyterLab writes' if check else 'metadata set'}")
    return 1 if check and changed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
