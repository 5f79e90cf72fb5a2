"""The records: what each notebook made, in ``results/records/<notebook>.json`` (which
:mod:`etnapatrol.study.reproduce` merges into ``results/manifest.json``), our numbers beside the
thesis' as rows, markdown and the README's anchor sentences, and :class:`Published`, a saved
figure shown with its comparison in Jupyter."""

from __future__ import annotations

import base64
import html
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .figures import NOTEBOOKS, FigureSpec, check_notebook, figure_spec

__all__ = [
    "Published",
    "anchor_rows",
    "anchor_sentences",
    "comparison_markdown",
    "comparison_rows",
    "format_value",
    "jsonable",
    "read_records",
    "record_figure",
    "records_path",
    "shown_path",
]


def jsonable(value: Any) -> Any:
    """``value`` as JSON holds it: mappings with string keys, tuples and arrays as lists, numpy
    numbers as Python ones, non-finite floats as None."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def records_path(results_dir: str | os.PathLike, notebook: str) -> Path:
    return Path(results_dir) / "records" / f"{check_notebook(notebook)}.json"


def read_records(results_dir: str | os.PathLike, notebook: str | None = None) -> dict[str, dict]:
    """figure id -> record, of one notebook or of all."""
    out: dict[str, dict] = {}
    for nb in ([notebook] if notebook else NOTEBOOKS):
        path = records_path(results_dir, nb)
        if path.exists():
            out.update(json.loads(path.read_text(encoding="utf-8")))
    return out


def record_figure(fig_id: str, results_dir: str | os.PathLike, *, ours: Mapping[str, Any] | None = None,
                  budget: str, seeds: Sequence[int] | Mapping[str, Sequence[int]], note: str | None = None
                  ) -> dict[str, Any]:
    """Add (or replace) figure ``fig_id`` in ``<results_dir>/records/<notebook>.json``, with its
    file, the thesis' value and ours; returns the record. ``seeds``: the training seeds behind
    the figure, or label -> seeds where its arms were trained over different seeds (a sweep's
    points over fewer seeds than its nominal arm)."""
    spec = figure_spec(fig_id)
    files = [str(p.relative_to(Path(results_dir))) for p in spec.paths(results_dir)]
    entry = {
        "id": spec.id,
        "file": spec.relpath(),
        "files": files,
        "notebook": spec.notebook,
        "caption": spec.caption,
        "budget": budget,
        "seeds": ({str(k): [int(s) for s in v] for k, v in seeds.items()} if isinstance(seeds, Mapping)
                  else [int(s) for s in seeds]),
        "thesis_value": spec.thesis_value,
        "thesis": jsonable(dict(spec.thesis_numbers)),
        "ours": jsonable(dict(ours or {})),
        "note": note,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    path = records_path(results_dir, spec.notebook)
    path.parent.mkdir(parents=True, exist_ok=True)
    records = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
    records[spec.id] = entry
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(records, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return entry


def anchor_rows(entry: Mapping[str, Any], metrics: Sequence[str] = ("kappa", "T_eff", "weighted_idleness")
                ) -> list[tuple[str, list[str]]]:
    """Rows of the results README's "against the classical anchor" table from the record of
    ``beyond.baselines``: ("<policy>, <map>", [mean [95% CI] per metric])."""
    ours = entry.get("ours") or {}
    labels = list(dict.fromkeys(k.split(": ", 1)[0] for k in ours))
    rows = []
    for label in labels:
        cells = []
        for m in metrics:
            mean, ci = ours.get(f"{label}: {m} (mean)"), ours.get(f"{label}: {m} (95% CI)")
            digits = 3 if m == "kappa" else 1
            cells.append("" if mean is None else f"{mean:.{digits}f}" + (
                f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else ""))
        rows.append((label, cells))
    return rows


def anchor_sentences(entry: Mapping[str, Any], agents: Sequence[str] = ("tuned DDQN", "patrol DDQN")) -> str:
    """One sentence per agent and map from the record of ``beyond.baselines``: the agent against
    the best classical policy on each figure (kappa: highest; T_eff and the weighted idleness:
    lowest among the policies that cover the whole area), so that a T_eff won by not covering
    the area is read as such."""
    ours = entry.get("ours") or {}

    def mean(label: str, metric: str) -> float | None:
        return ours.get(f"{label}: {metric} (mean)")

    labels = list(dict.fromkeys(k.split(": ", 1)[0] for k in ours))
    sentences = []
    for label in labels:
        agent, _, map_name = label.rpartition(", ")
        if agent not in agents:
            continue
        classical = [c for c in labels if c.endswith(f", {map_name}") and c.rpartition(", ")[0] not in agents]
        covering = [c for c in classical if (mean(c, "kappa") or 0) >= 0.95]
        parts = []
        for metric, name, pool, better in (("kappa", "kappa", classical, max),
                                           ("T_eff", "T_eff", covering, min),
                                           ("weighted_idleness", "weighted idleness", covering, min)):
            values = {c: mean(c, metric) for c in pool if mean(c, metric) is not None}
            mine = mean(label, metric)
            if not values or mine is None:
                continue
            best = better(values, key=values.get)
            digits = 3 if metric == "kappa" else 1
            verdict = "beats it" if better(mine, values[best]) == mine and mine != values[best] else "does not beat it"
            if metric == "T_eff" and verdict == "beats it" and (mean(label, "kappa") or 0) < 0.95:
                verdict = (f"lower, but at kappa {mean(label, 'kappa'):.2f}: T_eff averages over the visited "
                           "cells only, so this is no win")
            parts.append(f"{name} {mine:.{digits}f} against {values[best]:.{digits}f} ({best.rpartition(', ')[0]}): "
                         f"{verdict}")
        if parts:
            sentences.append(f"{map_name}, {agent}: " + "; ".join(parts) + ".")
    return " ".join(sentences)


def format_value(value: Any) -> str:
    """A number as the README shows it: shares as percentages when in (0, 1], else 3 significant digits."""
    if value is None:
        return "-"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    if isinstance(value, int):
        return str(value)
    return f"{value:.4g}"


def comparison_rows(entry: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    """(quantity, thesis, ours) rows of a record: the thesis' keys first, then our other numbers."""
    thesis = dict(entry.get("thesis") or {})
    ours = dict(entry.get("ours") or {})
    rows = [(k, format_value(v), format_value(ours.get(k))) for k, v in thesis.items()]
    rows += [(k, "", format_value(v)) for k, v in ours.items() if k not in thesis]
    return rows


def comparison_markdown(entry: Mapping[str, Any]) -> str:
    """The thesis-vs-ours comparison of one record, as markdown."""
    lines = [f"**Fig. {entry['id']}** ({entry['budget']} budget, seeds {entry['seeds']}). "
             f"Thesis: {entry.get('thesis_value') or 'no number given'}."]
    rows = comparison_rows(entry)
    if rows:
        lines += ["", "| quantity | thesis | ours |", "|---|---|---|"]
        lines += [f"| {q} | {t} | {o} |" for q, t, o in rows]
    if entry.get("note"):
        lines += ["", str(entry["note"])]
    return "\n".join(lines)


@dataclass
class Published:
    """A saved figure or table with its record; shows the image and the comparison in Jupyter."""

    spec: FigureSpec
    entry: dict[str, Any]
    image: Path
    table: Any = None
    results_dir: Path | None = None
    """The context's results folder: the caption names ``image`` relative to its parent."""

    @property
    def shown_file(self) -> str:
        """The file the figure on screen was read from (``results/figures/...``, or the scratch
        or map folder it went to), as the caption names it."""
        if self.results_dir is None:
            return str(self.image)
        return shown_path(self.image, self.results_dir)

    @property
    def budget_text(self) -> str:
        """The budget the figure stands at, with its size (``smoke (4 episodes x 30 moves, ...)``)."""
        from ..runs.budgets import get_budget

        name = self.entry.get("budget")
        try:
            return str(get_budget(name))
        except ValueError:
            return str(name)

    def markdown(self) -> str:
        return (f"**{_title_of(self.spec.id)}** · {self.spec.caption} File: `{self.shown_file}`, budget "
                f"**{self.budget_text}**, seeds {self.entry['seeds']}.\n\n" + comparison_markdown(self.entry))

    def _repr_markdown_(self) -> str:  # a fallback where HTML is not shown
        return self.markdown()

    def _repr_html_(self) -> str:
        parts = [f"<p><b>{html.escape(_title_of(self.spec.id))} · {html.escape(self.spec.caption)}</b><br/>"
                 f"File: <code>{html.escape(self.shown_file)}</code> · budget "
                 f"<b>{html.escape(self.budget_text)}</b>, seeds {html.escape(str(self.entry['seeds']))}</p>"]
        if self.image.exists():
            data = base64.b64encode(self.image.read_bytes()).decode("ascii")
            parts.append(f'<img src="data:image/png;base64,{data}" style="max-width:100%"/>')
        rows = comparison_rows(self.entry)
        parts.append(f"<p>Thesis: {html.escape(str(self.entry.get('thesis_value') or 'no number given'))}. "
                     f"Ours at the <b>{html.escape(self.entry['budget'])}</b> budget, seeds "
                     f"{self.entry['seeds']}:</p>")
        if rows:
            body = "".join(f"<tr><td>{html.escape(q)}</td><td>{html.escape(t)}</td><td>{html.escape(o)}</td></tr>"
                           for q, t, o in rows)
            parts.append(f"<table><tr><th>quantity</th><th>thesis</th><th>ours</th></tr>{body}</table>")
        if self.entry.get("note"):
            parts.append(f"<p>{html.escape(str(self.entry['note']))}</p>")
        return "\n".join(parts)

    def __repr__(self) -> str:
        return f"Published({self.spec.id!r}, {self.shown_file!r})"


def _title_of(fig_id: str) -> str:
    if fig_id.startswith("table"):
        return f"Table {fig_id[5:]}"
    return fig_id if fig_id.startswith("beyond") else f"Fig. {fig_id}"


def shown_path(path: Path, results_dir: Path) -> str:
    """A written file as a caption names it: relative to the results folder's parent (so it
    reads ``results/figures/...``), or absolute when outside it."""
    try:
        return str(Path(path).resolve().relative_to(Path(results_dir).resolve().parent))
    except ValueError:
        return str(path)
