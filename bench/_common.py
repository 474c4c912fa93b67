"""Shared bench helpers: data location, the filter under test and its settings overrides."""

from __future__ import annotations

import ast
import dataclasses
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fusion.rotations import FloatArray

REPO_ROOT = Path(__file__).resolve().parents[1]

#: The filter entry point's signature: (gyr, acc, mag | None, rate_hz, params) -> (N, 4).
Estimator = Callable[..., FloatArray]


def shared_dir() -> Path:
    """The read-only reference folder: ``$GAITDASH_SHARED`` or ``../shared`` from the repo."""
    env = os.environ.get("GAITDASH_SHARED")
    return Path(env) if env else REPO_ROOT.parent / "shared"


def filter_available() -> bool:
    """True once ``fusion.estimate_orientation`` exists (the lead is writing it)."""
    import fusion

    return hasattr(fusion, "estimate_orientation")


def _coerce(text: str, current: Any) -> Any:
    """Parse ``text`` as a value of the same kind as ``current`` (bool, int, float, str...)."""
    low = text.strip().lower()
    if isinstance(current, bool):
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"not a boolean: {text!r}")
    if low == "none":
        return None
    if isinstance(current, int):
        return int(float(text)) if float(text).is_integer() else float(text)
    if isinstance(current, float):
        return float(text)
    if isinstance(current, str):
        return text
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def parse_assignments(items: Iterable[str]) -> dict[str, str]:
    """``["a=1", "b=x"]`` → ``{"a": "1", "b": "x"}`` (raises on a missing ``=``)."""
    out: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"expected name=value, got {item!r}")
        out[name.strip()] = value.strip()
    return out


def make_settings(overrides: dict[str, str] | None = None) -> Any:
    """``fusion.FilterSettings()`` with ``overrides`` (field → text) applied, or None if the
    filter has no settings type yet and there is nothing to override."""
    import fusion

    cls = getattr(fusion, "FilterSettings", None)
    if cls is None:
        if overrides:
            raise RuntimeError("fusion.FilterSettings does not exist yet: cannot apply --param")
        return None
    base = cls()
    return vary_settings(base, overrides or {})


def vary_settings(base: Any, overrides: dict[str, str]) -> Any:
    """``dataclasses.replace(base, ...)`` with each text value coerced to the field's kind."""
    fields = {f.name for f in dataclasses.fields(base)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown FilterSettings field(s) {unknown}; known: {sorted(fields)}")
    values = {k: _coerce(v, getattr(base, k)) for k, v in overrides.items()}
    return dataclasses.replace(base, **values)


def settings_summary(settings: Any) -> str:
    """One line naming the settings that differ from the defaults (or 'defaults')."""
    if settings is None:
        return "defaults (no FilterSettings type)"
    default = type(settings)()
    diff = [f"{f.name}={getattr(settings, f.name)!r}" for f in dataclasses.fields(settings)
            if getattr(settings, f.name) != getattr(default, f.name)]
    return ", ".join(diff) if diff else "defaults"


def as_float64(*arrays: Any) -> list[FloatArray]:
    """C-contiguous float64 copies (what the C++/C peers require)."""
    return [np.ascontiguousarray(a, dtype=np.float64) for a in arrays]


def percentile(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile (0–100) as the nearest sample: what a latency table prints."""
    xs = sorted(values)
    if not xs:
        return float("nan")
    return xs[min(len(xs) - 1, max(0, round(q / 100 * (len(xs) - 1))))]


def proc_memory_kib(pid: int) -> dict[str, int]:
    """A process's ``VmRSS`` and ``VmHWM`` (peak) from /proc, in KiB ({} once it is gone)."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError:
        return {}
    out = {}
    for line in lines:
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0])
    return out


def first_data_frames(frames: Iterable[Any], n_data: int) -> Iterator[Any]:
    """``frames`` (a looped device stream) up to and including its ``n_data``-th data frame."""
    from hardware.frames import DataFrame

    data = 0
    for frame in frames:
        yield frame
        if isinstance(frame, DataFrame):
            data += 1
            if data == n_data:
                return
