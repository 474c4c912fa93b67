"""Deterministic random streams: one per (module, purpose), independent of everything else.

Each stream is ``SeedSequence(seed, spawn_key=(module index, purpose))``, so a module's
hardware constants (bias, hard/soft iron, mounting misalignment, reference heading) depend only
on ``(seed, module)`` — the same in ``walk(seed)`` and ``figure_eight(seed, module)`` — and
adding draws to one stream never shifts another.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

__all__ = ["Stream", "module_index", "rng_for"]


class Stream(IntEnum):
    SUBJECT = 0    # heading, cadence (module index 0)
    HARDWARE = 1   # per-module constants
    NOISE = 2      # per-module measurement noise
    REFERENCE = 3  # per-module DMP-like tilt noise
    DISTURBANCE = 4  # per-module magnetic disturbance (only drawn when one is asked for)
    SOFT_TISSUE = 5  # per-module soft-tissue artefact phases and axis (only when asked for)
    FIDGET = 6       # per-module fidget movements in the stand (only when asked for)


def module_index(module: str) -> int:
    """``"M1"`` … ``"M7"`` → 1 … 7 (0 is reserved for the subject stream)."""
    if len(module) < 2 or module[0] != "M" or not module[1:].isdigit():
        raise ValueError(f"module ids look like 'M1', got {module!r}")
    return int(module[1:])


def rng_for(seed: int, stream: Stream, module: str | None = None) -> np.random.Generator:
    """The generator of one stream; ``module=None`` for the subject stream."""
    idx = 0 if module is None else module_index(module)
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(idx, int(stream))))
