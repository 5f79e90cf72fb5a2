"""Shared test setup: tests import the reference model beside them; warnings are errors where
the tests ask for it; torch uses one thread (2-core machines, several workers)."""

import os
import sys
import warnings

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("ETNAPATROL_PROGRESS", "0")

try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass
