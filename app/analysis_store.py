"""A :class:`fusion.Analysis` as a compressed ``.npz`` artifact and a JSON summary.

The arrays (orientations, panel Euler angles, joint angles, trajectories) go to disk; what the
lists and panels need without loading arrays (quality flags, agreement figures, notes) goes to
the database row.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Hashable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.byte_cache import ByteLRU
from fusion import Analysis

__all__ = ["StoredAnalysis", "analysis_summary", "analysis_to_npz", "load_npz", "open_npz"]

_GROUPS = ("sensor_quat", "segment_quat", "euler_deg", "joint_angles_deg", "trajectories",
           "reference_euler_deg", "reference_segment_quat", "reference_joint_angles_deg",
           "constraint_knee_flexion_deg", "constraint_knee_angles_deg")
#: Bland–Altman points (pairwise mean, difference est − ref) per segment and axis,
#: ``ba/<seg>/<axis>``, and per joint and angle, ``ba/<joint>/<angle>``.
BA_GROUP = "ba"


def analysis_to_npz(a: Analysis) -> bytes:
    arrays: dict[str, np.ndarray] = {
        "time_s": np.asarray(a.time_s),
        "still_periods_s": np.asarray(a.still_periods_s, dtype=np.float64).reshape(-1, 2),
        "gap_spans_s": np.asarray(a.gap_spans_s, dtype=np.float64).reshape(-1, 2)}
    for group in _GROUPS:
        for name, arr in getattr(a, group).items():
            arrays[f"{group}/{name}"] = np.asarray(arr, dtype=np.float32)
    for seg, agr in a.reference_agreement.items():
        for axis, pts in agr.points.items():
            arrays[f"{BA_GROUP}/{seg}/{axis}"] = np.stack(
                [np.asarray(pts.mean), np.asarray(pts.diff)], axis=1).astype(np.float32)
    for joint, per_angle in a.joint_agreement_points.items():
        for angle, pts in per_angle.items():
            arrays[f"{BA_GROUP}/{joint}/{angle}"] = np.stack(
                [np.asarray(pts.mean), np.asarray(pts.diff)], axis=1).astype(np.float32)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


@dataclass(frozen=True)
class StoredAnalysis:
    """The arrays of a stored analysis, grouped as in :class:`fusion.Analysis`."""

    time_s: np.ndarray
    groups: Mapping[str, Mapping[str, np.ndarray]]
    #: (k, 2) rest intervals of the pelvis in seconds (empty for analyses stored before them)
    still_periods_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    #: (k, 2) gaps in time the filter re-initialised after, in seconds (empty before them)
    gap_spans_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


def load_npz(data: bytes) -> StoredAnalysis:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        groups: dict[str, dict[str, np.ndarray]] = {g: {} for g in _GROUPS}
        for key in z.files:
            if "/" in key:
                group, name = key.split("/", 1)
                groups.setdefault(group, {})[name] = z[key].astype(np.float64)
        still = z["still_periods_s"] if "still_periods_s" in z.files else np.zeros((0, 2))
        gaps = z["gap_spans_s"] if "gap_spans_s" in z.files else np.zeros((0, 2))
        return StoredAnalysis(z["time_s"].astype(np.float64), groups,
                              np.asarray(still, dtype=np.float64).reshape(-1, 2),
                              np.asarray(gaps, dtype=np.float64).reshape(-1, 2))


class _LazyGroup(Mapping[str, np.ndarray]):
    """One group's arrays by name, each read from the file only when asked for."""

    def __init__(self, read: Callable[[str], np.ndarray], group: str, names: list[str]
                 ) -> None:
        self._read, self._group, self._names = read, group, tuple(names)

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._names:
            raise KeyError(name)
        return self._read(f"{self._group}/{name}")

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


def open_npz(path: Path, cache: ByteLRU[np.ndarray], key: Hashable) -> StoredAnalysis:
    """A stored analysis whose arrays are read one member at a time, when first asked for,
    and kept in ``cache`` (a byte budget: a forty-minute recording's arrays as float64 are
    over half a GB, and a plot of its joints needs 6 of its ≈ 50 members). ``key`` names the
    file in the cache (its checksum). Cached arrays are read-only: they are shared."""
    with np.load(path, allow_pickle=False) as z:
        members = list(z.files)
        time_s = z["time_s"].astype(np.float64)
        still = z["still_periods_s"] if "still_periods_s" in members else np.zeros((0, 2))
        gaps = z["gap_spans_s"] if "gap_spans_s" in members else np.zeros((0, 2))

    def read(member: str) -> np.ndarray:
        arr = cache.get((key, member))
        if arr is None:
            with np.load(path, allow_pickle=False) as z:
                arr = z[member].astype(np.float64)
            arr.flags.writeable = False
            cache.put((key, member), arr, arr.nbytes)
        return arr

    names: dict[str, list[str]] = {g: [] for g in _GROUPS}
    for m in members:
        if "/" in m:
            group, name = m.split("/", 1)
            names.setdefault(group, []).append(name)
    return StoredAnalysis(time_s, {g: _LazyGroup(read, g, n) for g, n in names.items()},
                          np.asarray(still, dtype=np.float64).reshape(-1, 2),
                          np.asarray(gaps, dtype=np.float64).reshape(-1, 2))


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def analysis_summary(a: Analysis) -> dict[str, Any]:
    """Agreement (per segment/axis and joint) and quality, JSON-able, NaN → null."""
    def stats(s: Any) -> dict[str, Any]:
        d = s.to_dict()
        return {k: (_finite(v) if isinstance(v, float) else v) for k, v in d.items()}

    agreement = {
        "frame": a.agreement_frame,
        "segments": {seg: {"geodesic_rmse_deg": _finite(ag.geodesic_rmse_deg),
                           "heading_offset_deg": ag.heading_offset_deg,
                           "axes": {ax: stats(s) for ax, s in ag.per_axis.items()}}
                     for seg, ag in a.reference_agreement.items()},
        "joints": {j: {ang: stats(s) for ang, s in per.items()}
                   for j, per in a.joint_agreement.items()},
    }
    quality = {seg: q.to_dict() for seg, q in a.quality.items()}
    return {"agreement": agreement, "quality": quality, "notes": list(a.notes),
            "withheld": dict(a.withheld), "settings": a.settings.to_dict(),
            "range_flags": {m: {j: {ang: f.to_dict() for ang, f in per.items()}
                                for j, per in joints.items()}
                            for m, joints in a.range_flags.items()}}
