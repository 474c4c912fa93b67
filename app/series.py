"""Time series for the dashboard's plots, decimated so that no peak is lost at any zoom.

A 10-minute walk at 200 Hz is 120 000 samples per channel; a plot is ~2 000 pixels wide. Plain
subsampling (every n-th sample) or averaging drops exactly what a clinician looks for: the
heel-strike spike, the peak knee flexion. So the series is cut into buckets and every bucket
keeps, for each column, the sample where that column is lowest and the one where it is highest
(a min/max decimation): the drawn envelope is the true envelope, and the global minimum and
maximum of every column are always in the output. Zooming in asks for a time window, which is
decimated afresh, so detail appears as the window narrows.

Pure numpy; :func:`series_payload` turns a :class:`fusion.Analysis` into JSON-able dicts,
:func:`stored_series_payload` does the same from the arrays the server stores
(``app.analysis_store.StoredAnalysis``: ``time_s`` and ``groups`` named like the Analysis
fields).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Final, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fusion.analysis import Analysis
from fusion.conventions import EULER_AXES, JOINT_ANGLE_NAMES, JOINTS
from fusion.rotations import FloatArray

__all__ = ["KINDS", "StoredArrays", "decimate_minmax", "decimation_indices", "series_payload",
           "stored_series_payload"]

IntArray = NDArray[np.intp]


class StoredArrays(Protocol):
    """What the server keeps of an analysis: its time base and, per Analysis field name
    (``sensor_quat``, ``segment_quat``, ``euler_deg``, ``joint_angles_deg``,
    ``trajectories``), the arrays by segment or joint."""

    @property
    def time_s(self) -> np.ndarray: ...

    @property
    def groups(self) -> Mapping[str, Mapping[str, np.ndarray]]: ...


#: values gathered per step of a bucketing pass: the memory a decimation needs beyond its
#: input is a few times this (2 MB as float64) and its output, however long the window
_CHUNK_VALUES: Final = 1 << 18


def _argext(v: FloatArray) -> tuple[IntArray, IntArray]:
    """Positions (b, k) of each bucket's min and max along axis 1 of ``v`` (b, w, k).

    NaN-aware: a column that is all NaN in a bucket gets the bucket's first sample (a NaN
    there), so the gap stays visible."""
    if not np.isnan(v).any():
        return v.argmin(axis=1), v.argmax(axis=1)
    valid = ~np.isnan(v)
    any_valid = valid.any(axis=1)
    first_valid = valid.argmax(axis=1)
    found = []
    for fill, arg in ((np.inf, np.argmin), (-np.inf, np.argmax)):
        pos = arg(np.where(valid, v, fill), axis=1)
        # A column whose only values are ±inf could tie with the fill: take a real one.
        bad = any_valid & ~np.take_along_axis(valid, pos[:, None, :], axis=1)[:, 0, :]
        found.append(np.where(bad, first_valid, pos))
    return found[0], found[1]


def _bucket_extrema(y: FloatArray, n_buckets: int) -> IntArray:
    """Sorted unique indices of each column's min and max in each of ``n_buckets`` buckets of
    (nearly) equal sample count of ``y`` (N, k), taken a run of buckets at a time so that no
    step gathers more than :data:`_CHUNK_VALUES` values (a forty-minute window is never
    copied whole)."""
    n, k = y.shape
    edges = (np.arange(n_buckets + 1, dtype=np.intp) * n) // n_buckets
    width = int(np.diff(edges).max())
    step = max(1, _CHUNK_VALUES // (width * k))
    offsets = np.arange(width, dtype=np.intp)[None, :]
    kept: list[IntArray] = []
    for b0 in range(0, n_buckets, step):
        b1 = min(b0 + step, n_buckets)
        # Buckets one sample short repeat their last sample: it cannot change a min or a
        # max, and argmin/argmax return the first occurrence, the real one.
        rows = np.minimum(edges[b0:b1, None] + offsets, (edges[b0 + 1:b1 + 1] - 1)[:, None])
        pos_min, pos_max = _argext(y[rows])                                # (b, k) each
        line = np.arange(b1 - b0)[:, None]
        kept += [rows[line, pos_min].ravel(), rows[line, pos_max].ravel()]
    return np.unique(np.concatenate(kept))


def decimation_indices(y: ArrayLike, max_points: int) -> IntArray:
    """The sample indices :func:`decimate_minmax` keeps (ascending); all of them when
    ``len(y) <= max_points``. Use it to pick samples of companion arrays (quaternions).
    A float32 or float64 ``y`` is read where it is (a view of the stored arrays), not
    copied."""
    y2 = np.asarray(y)
    if not np.issubdtype(y2.dtype, np.floating):
        y2 = y2.astype(np.float64)
    if y2.ndim == 1:
        y2 = y2[:, None]
    if y2.ndim != 2:
        raise ValueError(f"y must be (N,) or (N, k), got shape {np.shape(y)}")
    n, k = y2.shape
    if max_points < 1:
        raise ValueError(f"max_points must be ≥ 1, got {max_points}")
    if n <= max_points:
        return np.arange(n, dtype=np.intp)
    if max_points < 2 * k + 2:
        raise ValueError(f"max_points={max_points} cannot hold the first and last sample and "
                         f"one min and max per column of {k} (needs ≥ {2 * k + 2})")
    ends = np.array([0, n - 1], dtype=np.intp)

    def keep(b: int) -> IntArray:
        return np.union1d(_bucket_extrema(y2, b), ends)

    # Each bucket adds at most 2k indices, so this many buckets always fit...
    lo = (max_points - 2) // (2 * k)
    best = keep(lo)
    # ...but columns often peak at the same samples (and monotone stretches put min and max
    # at the bucket's ends for every column), so search for the finest bucketing that fits.
    # Stop within 2 % of the finest: a finer search costs more than the plot would show.
    hi = min(max_points - 2, n)
    while hi - lo > max(1, lo // 50):
        mid = (lo + hi + 1) // 2
        idx = keep(mid)
        if idx.size <= max_points:
            lo, best = mid, idx
        else:
            hi = mid - 1
    return best


def decimate_minmax(t: ArrayLike, y: ArrayLike, max_points: int
                    ) -> tuple[FloatArray, FloatArray]:
    """Min/max decimation of ``y`` (N,) or (N, k) sampled at times ``t`` (N,).

    Rule: when N ≤ ``max_points`` the inputs are returned as they are. Otherwise the samples
    are cut into B buckets of equal sample count (±1) and each bucket keeps, per column, its
    minimum and maximum sample — real samples, never averages — plus the series' first and last
    sample so the plot spans the whole recording. The kept samples form one shared time axis
    (rows, in time order, no duplicates), so B is the largest bucket count (found by bisection,
    to within 2 %) whose union of kept rows is ≤ ``max_points``: never fewer than
    (max_points − 2) // (2k) buckets for k columns, about (max_points − 2) // 2 for one column
    or for columns whose extremes fall on the same samples. NaN is a gap: a column entirely
    NaN in a bucket keeps one NaN sample there, so the plot shows the gap; ±inf are values.
    ``max_points`` must be ≥ 2k + 2 (the ends and one bucket's min and max per column).

    Guarantees: every column's global minimum and maximum (ignoring NaN) are in the output;
    ``len(t_out) <= max_points``; ``t_out`` is sorted (the input is sorted by time first if it
    is not); no value is altered.
    """
    t_arr = np.asarray(t, dtype=np.float64)
    y_arr = np.asarray(y, dtype=np.float64)
    if t_arr.ndim != 1 or y_arr.shape[:1] != t_arr.shape:
        raise ValueError(f"t must be (N,) and y (N,) or (N, k); got {t_arr.shape}, "
                         f"{y_arr.shape}")
    if not np.all(np.isfinite(t_arr)):
        raise ValueError("t must be finite")
    if max_points < 1:
        raise ValueError(f"max_points must be ≥ 1, got {max_points}")
    if t_arr.size <= max_points:
        return t_arr, y_arr
    if np.any(np.diff(t_arr) < 0):
        order = np.argsort(t_arr, kind="stable")
        t_arr, y_arr = t_arr[order], y_arr[order]
    idx = decimation_indices(y_arr, max_points)
    return t_arr[idx], y_arr[idx]


# ---------------------------------------------------------------------------------- payloads

#: What each kind shows: the Analysis field, column names, unit, decimals sent to the browser.
#: Rounding is far below what any plot resolves (1e-3° ≈ 20 µm at a shank's length) and
#: halves the JSON.
_KIND_SPEC: Final[dict[str, tuple[str, str, int]]] = {
    "orientation": ("sensor_quat", "1", 6),
    "segments": ("segment_quat", "1", 6),
    "euler": ("euler_deg", "deg", 3),
    "joints": ("joint_angles_deg", "deg", 3),
    "trajectory": ("trajectories", "1", 5),
    "reference_euler": ("reference_euler_deg", "deg", 3),
    "reference_joints": ("reference_joint_angles_deg", "deg", 3),
    "reference_segments": ("reference_segment_quat", "1", 6),
    "constraint_knees": ("constraint_knee_flexion_deg", "deg", 3),
    "hinge_knees": ("constraint_knee_angles_deg", "deg", 3),
}
KINDS: Final[tuple[str, ...]] = tuple(_KIND_SPEC)
_TIME_DECIMALS: Final = 4  # 0.1 ms: a 200 Hz sample is 5 ms
_QUAT_COLUMNS: Final = ("w", "x", "y", "z")
_JOINT_KIND: Final = {j.name: j.kind for j in JOINTS}
_DESCRIPTIONS: Final = {
    "orientation": "stage-1 module orientation, quaternion [w, x, y, z], sensor → earth (ENU)",
    "segments": "anatomical segment orientation, quaternion [w, x, y, z], "
                           "segment (ISB axes) → earth (ENU)",
    "euler": "paper Eq. 10 Euler angles per segment (roll x, pitch y, yaw z), degrees",
    "joints": "clinical joint angles (Grood & Suntay / ISB JCS), degrees, positive on both "
              "sides: flexion (ankle dorsiflexion), adduction (ankle inversion), internal "
              "rotation",
    "trajectory": "paper Eq. 11 trajectory: the point [0, 0, −1] carried by the module, in "
                  "earth axes (ENU, unit length)",
    "reference_euler": "the recording's reference (DMP or vendor filter) as Eq. 10 angles in "
                       "the same panel axes, degrees",
    "reference_joints": "joint angles from the reference orientations through the same "
                        "sensor-to-segment alignment, degrees",
    "reference_segments": "the reference's segment orientations, quaternion [w, x, y, z], "
                          "segment → earth (ENU)",
    "constraint_knees": "knee flexion from the hinge constraint (Seel et al. 2014): gyros and "
                        "accelerometers of thigh and shank only, no magnetometer, zero at the "
                        "still posture, degrees",
    "hinge_knees": "knee angles (flexion, adduction, internal rotation) with the shank's "
                   "heading relative to the thigh from the hinge constraint instead of the "
                   "magnetometer (after Laidig et al. 2017): a local field at either module "
                   "cannot turn them, degrees",
}


def _columns(kind: str, name: str) -> tuple[str, ...]:
    if kind in ("orientation", "segments", "reference_segments"):
        return _QUAT_COLUMNS
    if kind in ("euler", "reference_euler"):
        return EULER_AXES
    if kind in ("joints", "reference_joints", "hinge_knees"):
        return JOINT_ANGLE_NAMES[_JOINT_KIND[name]] if name in _JOINT_KIND else ("a", "b", "c")
    if kind == "constraint_knees":
        return ("flexion",)
    return ("x", "y", "z")


def _json_list(a: FloatArray, decimals: int) -> list[float | None]:
    """Rounded floats, NaN/±inf → None (JSON has neither)."""
    r = np.round(a, decimals)
    out: list[float | None] = r.tolist()
    if not np.all(np.isfinite(r)):
        out = [v if v is not None and math.isfinite(v) else None for v in out]
    return out


def series_payload(analysis: Analysis, kind: str, *, max_points: int,
                   segments: Sequence[str] | None = None,
                   t_range: tuple[float, float] | None = None) -> dict[str, Any]:
    """The JSON-able plot data of one ``kind`` (see :data:`KINDS`) of an analysis.

    ``segments`` selects series by name (segments, or joints for ``"joints"``; all by default;
    an unknown name is a ``ValueError`` listing the known ones). ``t_range`` (s, inclusive)
    restricts to a zoom window, decimated afresh. Each series has its own time axis: its
    min/max samples are its own. Quaternions (``orientation``: the modules, ``segments``: the
    anatomical segments) are decimated by picking samples (the extremes of their components)
    — never averaged, which would not be a rotation.

    Shape::

        {"kind", "description", "unit", "max_points", "n_samples", "t_range": [t0, t1],
         "series": {name: {"columns": [...], "time_s": [...], "values": {col: [...]},
                           "decimated": bool}}}
    """
    if kind not in _KIND_SPEC:
        raise ValueError(f"unknown kind {kind!r}; one of {', '.join(KINDS)}")
    return _payload(analysis.time_s, getattr(analysis, _KIND_SPEC[kind][0]), kind,
                    max_points=max_points, segments=segments, t_range=t_range)


def stored_series_payload(stored: StoredArrays, kind: str, *, max_points: int,
                          segments: Sequence[str] | None = None,
                          t_range: tuple[float, float] | None = None) -> dict[str, Any]:
    """:func:`series_payload` from the server's stored arrays (a missing group is empty)."""
    if kind not in _KIND_SPEC:
        raise ValueError(f"unknown kind {kind!r}; one of {', '.join(KINDS)}")
    return _payload(stored.time_s, stored.groups.get(_KIND_SPEC[kind][0], {}), kind,
                    max_points=max_points, segments=segments, t_range=t_range)


def _payload(time_s: ArrayLike, data: Mapping[str, ArrayLike], kind: str, *, max_points: int,
             segments: Sequence[str] | None,
             t_range: tuple[float, float] | None) -> dict[str, Any]:
    _, unit, decimals = _KIND_SPEC[kind]
    names = list(data) if segments is None else list(segments)
    unknown = [s for s in names if s not in data]
    if unknown:
        raise ValueError(f"no {kind} series {', '.join(map(repr, unknown))} in this analysis; "
                         f"available: {', '.join(data) or 'none'}")
    t = np.asarray(time_s, dtype=np.float64)
    window: slice | NDArray[np.bool_] = slice(None)
    if t_range is not None:
        t0, t1 = map(float, t_range)
        if not t0 <= t1:
            raise ValueError(f"t_range must be (start, end) with start ≤ end, got {t_range}")
        if t.size < 2 or bool(np.all(t[1:] >= t[:-1])):  # a time base: a slice, no copy
            window = slice(int(np.searchsorted(t, t0, side="left")),
                           int(np.searchsorted(t, t1, side="right")))
        else:
            window = (t >= t0) & (t <= t1)
    tw = t[window]
    series: dict[str, dict[str, Any]] = {}
    for name in names:
        values = np.asarray(data[name])[window]
        if not np.issubdtype(values.dtype, np.floating):
            values = values.astype(np.float64)
        if values.ndim == 1:
            values = values[:, None]
        idx = decimation_indices(values, max_points)
        cols = _columns(kind, name)
        series[name] = {
            "columns": list(cols),
            "time_s": _json_list(tw[idx], _TIME_DECIMALS),
            "values": {c: _json_list(values[idx, j], decimals) for j, c in enumerate(cols)},
            "decimated": bool(idx.size < tw.size),
        }
    span = [float(tw[0]), float(tw[-1])] if tw.size else None
    return {"kind": kind, "description": _DESCRIPTIONS[kind], "unit": unit,
            "max_points": max_points, "n_samples": int(tw.size), "t_range": span,
            "series": series}
