"""Recordings no analysis can use, refused at the import instead of failing later.

An upload the importer can parse may still be one the analysis can only fail on, or make
nothing of: two samples, timestamps near 1e300 (a recording with them was stored and its
analysis failed — a session in the list that never had a chance). Each module is held to
the bounds of :mod:`app.importers.limits`: finite timestamps within ±``MAX_ABS_TIME_S``, a
sample rate (from the median interval, so gaps do not count) between ``MIN_RATE_HZ`` and
``MAX_RATE_HZ``, and at least ``MIN_RECORDING_S`` of samples. Timestamps that do not increase
are the importers' own errors (with line numbers) and ``ModuleSignals``' invariant.

The registry stays a format reader (a five-line MT Manager sample is a valid Xsens file);
this is the server's rule for what becomes a session (``app.ingest.run_import``: uploads,
a live session's full-rate recording, a new sensor mapping).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from app.importers.errors import ImportFormatError
from app.importers.limits import MAX_ABS_TIME_S, MAX_RATE_HZ, MIN_RATE_HZ, MIN_RECORDING_S
from fusion.recording import ModuleSignals, Recording

__all__ = ["check_analysable"]


def _hint(rate_hz: float) -> str:
    """What a rate outside the bounds most likely means."""
    for factor, unit in ((1e3, "milliseconds"), (1e6, "microseconds")):
        if MIN_RATE_HZ <= rate_hz * factor <= MAX_RATE_HZ:
            return f": are the times in {unit}? They must be seconds"
    return ": the times must be seconds"


def _problem(sig: ModuleSignals) -> str | None:
    """Why the analysis can make nothing of this module's samples, or None."""
    t = sig.time_s
    if not np.all(np.isfinite(t)):
        return "its timestamps are not all finite"
    reach = float(np.max(np.abs(t)))
    if reach > MAX_ABS_TIME_S:
        return (f"its timestamps reach {reach:.3g} s, beyond any clock (at most "
                f"{MAX_ABS_TIME_S:.0e} s, 317 years): the time column is not seconds")
    if t.size < 2:
        return (f"it holds {t.size} sample; the analysis needs at least {MIN_RECORDING_S:g} s "
                "of samples")
    dt = float(np.median(np.diff(t)))
    rate = 1.0 / dt if dt > 0 else float("inf")
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        return (f"its samples are {dt:.3g} s apart ({rate:.3g} Hz), outside the "
                f"{MIN_RATE_HZ:g}–{MAX_RATE_HZ:g} Hz of any IMU recording{_hint(rate)}")
    covered = t.size * dt
    if covered < MIN_RECORDING_S * (1 - 1e-6):
        return (f"its {t.size} samples cover {covered:.3g} s; the analysis needs at least "
                f"{MIN_RECORDING_S:g} s (its shortest rest, on which it aligns the segments: "
                "a shorter recording yields no segment orientation, joint angle or 3D view)")
    return None


def check_analysable(rec: Recording, filename: str,
                     files: Mapping[str, str] | None = None) -> None:
    """Refuse ``rec`` if any module is one the analysis can make nothing of.

    Args:
        filename: the upload's name, for the error.
        files: segment → the file that module came from (an Xsens set), if known.

    Raises:
        ImportFormatError: naming the file, the module and why.
    """
    for seg, sig in rec.modules.items():
        why = _problem(sig)
        if why is not None:
            name = (files or {}).get(seg) or filename
            raise ImportFormatError(f"{sig.module} ({seg.replace('_', ' ')}): {why}",
                                    path=name)
