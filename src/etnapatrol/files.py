"""Files that a crash never leaves half written: a temporary file beside the target, fsync, rename.

The ground floor of the package: the run store, evaluation results and the study's records all
write through :func:`atomic_path`.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["atomic_path", "replace_between", "table_script", "torch_save_atomic",
           "write_between", "write_json_atomic"]


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_path(target: Path) -> Iterator[Path]:
    """A temporary path beside ``target``; renamed onto it (after fsync) when the block succeeds.

    A crash at any point leaves either the old file or the new one at ``target``, never a part;
    the temporary file is removed if the block fails.
    """
    target = Path(target)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.stem}.", suffix=f".tmp{target.suffix}")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, target)
        _fsync_dir(target.parent)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def write_json_atomic(path: Path, data: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True, allow_nan=True) + "\n")


def torch_save_atomic(obj: Any, path: Path) -> None:
    import torch

    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def replace_between(text: str, start: str, end: str, block: str, *, where: str = "the text") -> str:
    """``text`` with what lies between the marker lines ``start`` and ``end`` replaced by ``block``
    (the generated tables the scripts write into the README and docs); the markers stay. Refuses,
    in one line naming ``where``, a text that lacks them."""
    if start not in text or end not in text:
        raise SystemExit(f"{where} lacks the markers {start!r} ... {end!r}; put them where the block goes")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{start}\n{block}{end}{tail}"


def write_between(path: Path, start: str, end: str, block: str) -> None:
    """Rewrite the file ``path`` with :func:`replace_between` (a generated table's ``--write``)."""
    path = Path(path)
    path.write_text(replace_between(path.read_text(encoding="utf-8"), start, end, block, where=str(path)),
                    encoding="utf-8")


def table_script(description: str, render, path: Path, start: str, end: str, argv=None) -> int:
    """The ``main`` of a script that generates one table: print ``render()``, or with ``--write``
    put it between the markers ``start`` and ``end`` of ``path`` (:func:`write_between`)."""
    import argparse

    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--write", action="store_true", help=f"write the table into {Path(path).name}")
    args = parser.parse_args(argv)
    table = render()
    if args.write:
        write_between(path, start, end, table)
        print(f"wrote the table into {path}")
    else:
        print(table, end="")
    return 0
