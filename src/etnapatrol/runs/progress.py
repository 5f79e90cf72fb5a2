"""Progress bars of training: one run's episodes, or a whole plan of runs.

tqdm in a terminal or a notebook (``tqdm.auto``), off under pytest, papermill's batch runs
(``progress=False``) or ``ETNAPATROL_PROGRESS=0``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from typing import Any


__all__ = [
    "episode_note",
    "make_bar",
    "PlanBar",
    "progress_enabled",
]


def _in_notebook() -> bool:
    if "IPython" not in sys.modules:
        return False
    try:
        from IPython import get_ipython

        shell = get_ipython()
    except Exception:  # noqa: BLE001
        return False
    return shell is not None and type(shell).__name__ == "ZMQInteractiveShell"


def progress_enabled(progress: bool = True) -> bool:
    """Whether to show a progress bar: ``progress`` and (ETNAPATROL_PROGRESS=1, or a tty or notebook).

    ``ETNAPATROL_PROGRESS=0`` turns bars off everywhere (CI, papermill logs); ``=1`` forces them on.
    """
    if not progress:
        return False
    flag = os.environ.get("ETNAPATROL_PROGRESS", "").strip().lower()
    if flag in {"0", "false", "no", "off"}:
        return False
    if flag in {"1", "true", "yes", "on"}:
        return True
    return _in_notebook() or bool(getattr(sys.stderr, "isatty", lambda: False)())


def make_bar(enabled: bool, total: int, initial: int, desc: str, unit: str = "ep") -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    # In a notebook every refresh is kept in the cell's output: refresh rarely there.
    mininterval = 5.0 if _in_notebook() else 0.5
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, mininterval=mininterval, dynamic_ncols=True)


def episode_note(run_hash: str, episode: int, total: int, filtered: float | None,
                  record: Mapping[str, Any]) -> dict[str, Any]:
    """What one logged episode tells a plan's bar (:func:`train_many`): picklable plain data."""
    kappa, sps = record.get("kappa"), record.get("sps")
    return {"run": run_hash, "episode": int(episode), "episodes": int(total),
            "filtered_reward": None if filtered is None else float(filtered),
            "kappa": None if kappa is None else float(kappa), "sps": None if sps is None else float(sps)}


def _plan_postfix(note: Mapping[str, Any]) -> dict[str, str]:
    """The plan bar's postfix: the current run's episode, filtered reward, kappa and steps/s."""
    def fmt(value, spec):
        return "-" if value is None else format(value, spec)

    postfix = {"run": note["run"], "episode": f"{note['episode']}/{note['episodes']}",
               "filtered reward": fmt(note["filtered_reward"], ".2f"), "kappa": fmt(note["kappa"], ".2f"),
               "steps/s": fmt(note["sps"], ".0f")}
    return postfix


class PlanBar:
    """:func:`~etnapatrol.runs.executors.train_many`'s bar: runs done, running and failed of runs
    planned in its description, the time left, and the current run's episode, filtered reward,
    kappa and steps/s after it; the bar itself moves with the episodes (a run in training counts
    for its share of episodes done), so it never sits at 0% for the length of a run. Does nothing
    when ``enabled`` is False."""

    def __init__(self, enabled: bool, planned: int, done: int):
        self.planned, self.done, self.failed, self.running = planned, done, 0, 0
        self.share: dict[str, float] = {}  # run hash -> share of its episodes done
        self.bar = make_bar(enabled, planned, done, self._description(), unit="run")
        self.enabled = self.bar is not None
        if self.bar is not None:
            self.bar.bar_format = "{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}{postfix}]"
            self.bar.refresh()

    def _description(self) -> str:
        text = f"{self.done} of {self.planned} runs done"
        if self.running:
            text += f", {self.running} running"
        if self.failed:
            text += f", {self.failed} failed"
        return text

    def episode(self, note: Mapping[str, Any], running: int = 1) -> None:
        if self.bar is None:
            return
        self.share[note["run"]] = note["episode"] / max(1, note["episodes"])
        self.running = running
        self.bar.set_description_str(self._description(), refresh=False)
        self.bar.set_postfix(_plan_postfix(note), refresh=False)
        self._move()

    def run_done(self, run_hash: str, failed: bool = False) -> None:
        """A run has ended: finished (it counts as done) or failed (counted apart)."""
        self.share.pop(run_hash, None)
        self.running = max(0, self.running - 1)
        if failed:
            self.failed += 1
        else:
            self.done += 1
        if self.bar is not None:
            self.bar.set_description_str(self._description(), refresh=False)
            self._move()

    def _move(self) -> None:
        # update() redraws only when tqdm's mininterval has passed (a notebook keeps every redraw)
        self.bar.update(min(self.planned, self.done + self.failed + sum(self.share.values())) - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
