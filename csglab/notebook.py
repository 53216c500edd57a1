"""The set-up every notebook starts with, in one call: `setup` seeds the random generators, sets
torch's CPU threads and returns the quick flag (``CSGLAB_QUICK=1``, which `make test` sets: smaller
sizes and fewer steps, the same code)."""

from __future__ import annotations

import os
import random

import numpy as np
import torch

__all__ = ["setup", "is_quick"]


def is_quick() -> bool:
    """True when the environment asks for the quick setting (``CSGLAB_QUICK=1``)."""
    return os.environ.get("CSGLAB_QUICK") == "1"


def setup(seed: int = 0, threads: int | None = None, banner: bool = True) -> bool:
    """Seed Python's, NumPy's and torch's global generators with ``seed``; use ``threads`` CPU threads
    for torch (default: ``$CSGLAB_THREADS`` when set, else torch's own choice); print one line with
    the csglab version, the setting and the thread count (unless ``banner`` is False).

    Returns the quick flag (`is_quick`). Every random thing in csglab also takes its own seed; the
    global seeds only make ad-hoc notebook code reproducible."""
    import csglab

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    if threads is None and os.environ.get("CSGLAB_THREADS"):
        threads = int(os.environ["CSGLAB_THREADS"])
    if threads is not None:
        if threads < 1:
            raise ValueError(f"threads must be ≥ 1, got {threads}")
        torch.set_num_threads(threads)
    quick = is_quick()
    if banner:
        print(f"csglab {csglab.__version__} | {'quick mode' if quick else 'full classroom setting'} "
              f"| torch threads: {torch.get_num_threads()}")
    return quick
