"""Helpers of the kill-and-resume tests (tests/test_training.py, tests/test_stacked.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

from etnapatrol.runs.store import rows_without_timing


#: The head of a training script run as ``script CONFIG RUNS_DIR HANG_AFTER``: with HANG_AFTER > 0
#: it stands still once a run has logged that many episodes (after writing RUNS_DIR/HANGING), so
#: that the test kills it mid-run. The script then reads its config(s) from ``sys.argv[1]``.
HANGING_SCRIPT_HEAD = """
import json, os, sys, time
import torch
torch.set_num_threads(1)
from etnapatrol.runs import training
from etnapatrol.runs.config import RunConfig

runs_dir, hang_after = sys.argv[2], int(sys.argv[3])
if hang_after:
    original = training._EpisodeLog.__call__
    def logged(self, agent, record):
        out = original(self, agent, record)
        if self.rows == hang_after:
            open(os.path.join(runs_dir, "HANGING"), "w").close()
            time.sleep(600)
        return out
    training._EpisodeLog.__call__ = logged
"""


#: The rows of an episodes.csv without its timing columns (which differ from run to run).
csv_without_timing = rows_without_timing


def kill_when_hanging(proc: subprocess.Popen, marker: Path, timeout: float, what: str) -> None:
    """SIGKILL ``proc`` once it has written ``marker`` (it then stands still mid-run)."""
    try:
        deadline = time.monotonic() + timeout
        while not marker.exists():
            assert proc.poll() is None, proc.communicate()[0]
            assert time.monotonic() < deadline, f"the training script never reached {what}"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
