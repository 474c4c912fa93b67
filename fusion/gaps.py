"""Gaps in time: where a module has no gyro data, and what the orientation after one rests on.

A gap is time without gyro data, whether the timestamps jump (a radio drop, a CSV with a
hole) or rows hold missing samples (an Xsens counter gap read onto the counter grid). One
rule serves every source, the filter kernel's (:mod:`fusion.kernel`): the *missing time*
is the time from the last sample with gyro data to the next one, less one regular interval.

- Up to ``FilterSettings.gap_bridge_max_s`` the gap is **bridged**: the rotation over it
  from the gyro rates at its ends (a lost frame or two: the rates hardly change).
- Longer, the orientation is unknown and the filter **re-initialises**. The batch form
  (:func:`reinit_orientation`) starts from the mean specific force and field over the next
  seconds carried back to the gap's end by the gyro: averaged over whole strides in that
  almost-inertial frame, linear accelerations cancel, so tilt and heading start right
  instead of converging over the heading correction's ~17 s (K_p·W'_y = 0.06/s, extended
  preset). The live (causal) form starts from the next accelerometer + magnetometer sample.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from itertools import pairwise
from typing import TYPE_CHECKING, Any

import numpy as np

from fusion.rotations import FloatArray, quat_about_z, quat_from_acc_mag, quat_multiply, rotate

if TYPE_CHECKING:
    from fusion.estimate import ModuleEstimate
    from fusion.filter import DoubleStageFilter
    from fusion.recording import Recording

__all__ = ["REINIT_MIN_S", "REINIT_WINDOW_S", "Gap", "field_azimuth", "find_gaps",
           "gap_counts", "gap_findings", "gap_spans", "merge_spans", "reinit_orientation",
           "segments", "withhold_blind_spans"]

#: Window (s) after a long gap whose mean specific force and field give the new orientation:
#: at least two strides (a stride ≈ 1.1 s) so swing and stance accelerations cancel, short
#: enough that gyro drift over it stays small (0.1 °/s residual bias: < 0.2° at its centre).
REINIT_WINDOW_S = 3.0
#: Shortest window (s) worth averaging; below it the filter re-initialises from one sample.
REINIT_MIN_S = 1.0
#: A timestamp step this many regular intervals long is a gap (jitter stays below it).
JUMP_FACTOR = 1.5


@dataclass(frozen=True)
class Gap:
    """Time without gyro data in one module."""

    index: int  # the first sample with gyro data after the gap
    start_s: float  # time of the last sample with gyro data before it
    stop_s: float  # time of ``index``
    missing_s: float  # stop − start less one regular interval
    reinitialised: bool  # longer than the bridge: the filter started afresh at ``index``

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def find_gaps(time_s: Any, gyr: Any = None, *, bridge_max_s: float,
              gyr_valid: Any = None) -> list[Gap]:
    """Every gap of one module (timestamp jumps and runs of missing gyro samples).

    ``gyr`` (N,3): a row is missing where it is not finite (a clipped, flagged sample is data);
    ``gyr_valid`` only narrows that where the row is not finite either.
    """
    t = np.asarray(time_s, dtype=np.float64).reshape(-1)
    n = t.size
    if n < 2:
        return []
    present = np.ones(n, bool)
    if gyr is not None:
        present = np.all(np.isfinite(np.asarray(gyr, dtype=np.float64)), axis=1)
    del gyr_valid  # a flagged finite sample is still data: the mask cannot make a gap
    idx = np.flatnonzero(present)
    if idx.size < 2:
        return []
    nominal = float(np.median(np.diff(t)))
    steps = np.diff(t[idx])
    out = []
    for k in np.flatnonzero((steps > JUMP_FACTOR * nominal) | (np.diff(idx) > 1)):
        a, b = int(idx[k]), int(idx[k + 1])
        missing = float(t[b] - t[a] - nominal)
        if missing <= 0.0:
            continue
        out.append(Gap(index=b, start_s=float(t[a]), stop_s=float(t[b]), missing_s=missing,
                       reinitialised=missing > bridge_max_s))
    return out


def segments(n: int, gaps: Iterable[Gap]) -> list[tuple[int, int]]:
    """Sample ranges between the re-initialising gaps: where one filter run is continuous."""
    cuts = [0, *sorted(g.index for g in gaps if g.reinitialised), n]
    return [(a, b) for a, b in pairwise(cuts) if b > a]


def merge_spans(spans: Iterable[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    """Overlapping (start, stop) spans as one (the modules' gaps on one time axis)."""
    out: list[list[float]] = []
    for a, b in sorted(spans):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return tuple((float(a), float(b)) for a, b in out)


def _hann(time_s: FloatArray) -> FloatArray:
    tt = time_s - time_s[0]
    return np.asarray(np.sin(np.pi * tt / max(float(tt[-1]), 1e-9)) ** 2 + 1e-6)


def field_azimuth(quat: FloatArray, mag: FloatArray, ok: np.ndarray,
                  time_s: FloatArray) -> float | None:
    """Compass azimuth (rad, clockwise from north) of the Hann-weighted mean field as the
    orientations ``quat`` put it in earth axes: 0 where the filter's heading and the
    magnetometer's agree, the module's standing heading offset otherwise."""
    ok = ok & np.all(np.isfinite(mag), axis=1) & np.all(np.isfinite(quat), axis=1)
    if np.count_nonzero(ok) < 3:
        return None
    f = np.sum(_hann(time_s)[ok, None] * rotate(quat[ok], mag[ok]), axis=0)
    return float(np.arctan2(f[0], f[1]))


def reinit_orientation(filt: DoubleStageFilter, gyr: FloatArray, acc: FloatArray,
                       mag: FloatArray | None, time_s: FloatArray, dt: FloatArray,
                       start: int, stop: int, *, gyr_valid: np.ndarray,
                       acc_valid: np.ndarray, mag_valid: np.ndarray | None,
                       held: FloatArray | None,
                       azimuth_before: float | None = None) -> FloatArray | None:
    """The orientation (sensor → ENU) at sample ``start``, the first after a long gap.

    The gyro (less the filter's offset, learnt bias and integral: its estimate of the bias
    has not changed in the gap) carries each sample of the next :data:`REINIT_WINDOW_S`
    (within ``start:stop``) back to ``start``; the Hann-weighted means of specific force and
    calibrated field there give up and north (the window's smooth ends keep a partial
    stride's velocity change out of the mean). ``azimuth_before`` (:func:`field_azimuth`
    over the seconds before the gap) keeps the heading offset the filter had against the
    magnetometer: the magnetometer gives the heading's *change* across the gap. Its
    absolute value is off by an attitude-dependent amount wherever the iron is not
    calibrated, and the sensor-to-segment alignment has absorbed the offset at the still
    posture (measured on the synthetic walk without calibration records: the right ankle's
    rotation 5.7° off the gap-free run with the absolute heading, within 2° with the
    change). Without a magnetometer the heading is ``held``'s (from before the gap: nothing
    else knows it). ``None`` when the window is shorter than :data:`REINIT_MIN_S` or lacks
    data: the kernel then starts from one sample.
    """
    from fusion import kernel
    from fusion.filter import DoubleStageFilter

    end = min(stop, int(np.searchsorted(time_s, time_s[start] + REINIT_WINDOW_S)))
    if end - start < 3 or time_s[end - 1] - time_s[start] < REINIT_MIN_S:
        return None
    vec = filt.state.vector
    s = filt.settings
    offset = (filt.gyro_offset_rad_s + vec[kernel.S_BIAS:kernel.S_BIAS + 3]
              - s.ki_per_s2 * vec[kernel.S_INTEGRAL:kernel.S_INTEGRAL + 3])
    gyro_only = replace(s, acc_weight=0.0, mag_weight=0.0, kp_per_s=0.0, ki_per_s2=0.0,
                        rest_min_duration_s=0.0, sat_stance_min_duration_s=0.0,
                        mag_norm_tolerance=0.0, acc_inertial_time_constant_s=0.0)
    carry = DoubleStageFilter(gyro_only, gyro_offset_rad_s=offset,
                              initial_orientation=[1.0, 0.0, 0.0, 0.0], use_magnetometer=False)
    sl = slice(start, end)
    d = dt[sl].copy()
    d[0] = 0.0
    rel = carry.update(gyr[sl], acc[sl], None, d, gyr_valid=gyr_valid[sl])
    w = _hann(time_s[sl])
    a_ok = acc_valid[sl] & np.all(np.isfinite(acc[sl]), axis=1) & np.all(np.isfinite(rel), 1)
    if not np.any(a_ok):
        return None
    up = np.sum(w[a_ok, None] * rotate(rel[a_ok], acc[sl][a_ok]), axis=0)
    if mag is None or mag_valid is None:
        if held is None or not np.all(np.isfinite(held)):
            return None
        north = rotate(np.asarray(held, dtype=np.float64) * [1.0, -1.0, -1.0, -1.0],
                       np.array([0.0, 1.0, 0.0]))
        return np.asarray(quat_from_acc_mag(up, north), dtype=np.float64)
    m_ok = mag_valid[sl] & np.all(np.isfinite(mag[sl]), axis=1) & np.all(np.isfinite(rel), 1)
    if not np.any(m_ok):
        return None
    field = np.sum(w[m_ok, None] * rotate(rel[m_ok], mag[sl][m_ok]), axis=0)
    q = quat_from_acc_mag(up, field)
    if azimuth_before is not None:  # turn the estimate so the field sits where it sat
        q = quat_multiply(quat_about_z(-azimuth_before), q)
    return np.asarray(q, dtype=np.float64)


def gap_spans(gaps: Sequence[Gap]) -> list[tuple[float, float]]:
    """(start, stop) in seconds of the gaps the filter re-initialised after."""
    return [(g.start_s, g.stop_s) for g in gaps if g.reinitialised]


def gap_counts(gaps: Sequence[Gap]) -> dict[str, Any]:
    """The quality flags' gap fields of one module (``fusion.analysis.QualityFlags``)."""
    missing = [g.missing_s for g in gaps]
    return {"gaps": len(gaps), "gap_missing_s": float(sum(missing)),
            "longest_gap_s": float(max(missing, default=0.0)),
            "gaps_reinitialised": sum(g.reinitialised for g in gaps)}


#: Where a module's heading after a long gap rests on nothing: (start, stop) seconds.
BlindSpans = dict[str, list[tuple[float, float]]]


def gap_findings(recording: Recording, estimates: Mapping[str, ModuleEstimate]
                 ) -> tuple[list[str], BlindSpans]:
    """Notes on the long gaps, and per segment the spans whose orientation cannot be trusted:
    after a long gap in a module without magnetometer (its heading is held from before the
    gap, to the recording's end: nothing else re-initialises it), and a stretch between two
    gaps too short to re-initialise from (< :data:`REINIT_MIN_S`)."""
    notes: list[str] = []
    blind: BlindSpans = {}
    alike: dict[tuple[tuple[float, float], ...], list[str]] = {}
    for seg, est in estimates.items():
        spans = tuple(gap_spans(est.gaps))
        if spans:
            alike.setdefault(spans, []).append(recording.modules[seg].module)
    for spans, mods in alike.items():
        where = ", ".join(f"{a:.2f}–{b:.2f} s" for a, b in spans[:5])
        more = f" and {len(spans) - 5} more" if len(spans) > 5 else ""
        who = "every module" if len(mods) == len(estimates) > 1 else ", ".join(mods)
        notes.append(f"{len(spans)} gap(s) in time longer than the filter bridges in "
                     f"{who} ({where}{more}): the orientation re-initialised after each")
    for seg, est in estimates.items():
        sig = recording.modules[seg]
        long = [g for g in est.gaps if g.reinitialised]
        if not long:
            continue
        t = sig.time_s
        cuts = [g.index for g in long] + [t.size]
        for g, nxt in zip(long, cuts[1:], strict=True):
            end = float(t[nxt - 1])
            if sig.mag is None:
                blind.setdefault(seg, []).append((g.stop_s, float(t[-1])))
                notes.append(f"{sig.module} ({seg}): no magnetometer to re-initialise the "
                             f"heading after the gap at {g.start_s:.2f} s: its joint angles "
                             "are withheld from there on")
                break
            if end - g.stop_s < REINIT_MIN_S:
                blind.setdefault(seg, []).append((g.stop_s, end))
                notes.append(f"{sig.module} ({seg}): only {end - g.stop_s:.2f} s of data "
                             f"after the gap at {g.start_s:.2f} s, too little to "
                             "re-initialise from: its joint angles there are withheld")
    return notes, blind


def withhold_blind_spans(angles: dict[str, FloatArray], blind: BlindSpans,
                         time_s: FloatArray) -> dict[str, FloatArray]:
    """Joint angles NaN wherever one of the joint's two segments is blind (see
    :func:`gap_findings`)."""
    from fusion.conventions import JOINTS

    if not blind:
        return angles
    out = dict(angles)
    for j in JOINTS:
        if j.name not in out:
            continue
        spans = blind.get(j.proximal, []) + blind.get(j.distal, [])
        if not spans:
            continue
        a = out[j.name].copy()
        for t0, t1 in spans:
            a[(time_s >= t0) & (time_s <= t1)] = np.nan
        out[j.name] = a
    return out
