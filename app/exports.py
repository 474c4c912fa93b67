"""Downloads of an analysis: a CSV of every angle, and an OpenSim ``.sto`` for OpenSense.

Pure functions from a :class:`fusion.Analysis` to text, and ``stored_*`` twins that take the
arrays the server keeps (``app.analysis_store.StoredAnalysis``, see
:class:`app.series.StoredArrays`); the server only sets the file name and the content type
(``text/csv``, ``text/plain``).

- :func:`angles_csv` — one row per sample: ``time_s``, the clinical joint angles
  (``left_knee_flexion_deg`` …) and the per-segment paper Eq. 10 angles
  (``pelvis_x_roll_deg`` …), units in the column names, ``#`` lines above the header saying what
  the numbers are (session, filter settings, frame, notes). Spreadsheet- and pandas-friendly:
  ``pd.read_csv(f, comment="#")``; a missing value is an empty cell.
- :func:`opensense_sto` — the module orientations as OpenSense's IMU placer and IMU inverse
  kinematics read them: OpenSim's quaternion table, one column per IMU named after the body it
  rides on (``pelvis_imu``, ``femur_l_imu`` …).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from app.series import StoredArrays
from fusion.analysis import Analysis
from fusion.conventions import EULER_AXES, JOINT_ANGLE_NAMES, JOINTS, SEGMENTS
from fusion.rotations import FloatArray

__all__ = ["OPENSENSE_IMU_NAMES", "angles_csv", "opensense_sto", "stored_angles_csv",
           "stored_opensense_sto"]

#: Our segment → the OpenSense IMU name (``<OpenSim body>_imu`` of the Rajagopal / gait2392
#: models), in the column order of the export.
OPENSENSE_IMU_NAMES: Final[dict[str, str]] = {
    "pelvis": "pelvis_imu",
    "left_thigh": "femur_l_imu",
    "left_shank": "tibia_l_imu",
    "left_foot": "calcn_l_imu",
    "right_thigh": "femur_r_imu",
    "right_shank": "tibia_r_imu",
    "right_foot": "calcn_r_imu",
}

_TIME_FMT: Final = "%.6f"
_ANGLE_FMT: Final = "%.4f"  # 0.1 millidegree: far below any IMU's accuracy, exact enough
_STO_FMT: Final = "%.16g"   # what OpenSim writes (digits10 + 1 significant digits)


def _one_line(value: object) -> str:
    return " ".join(str(value).split())


@dataclass(frozen=True)
class _Source:
    """The parts of an analysis the exports read, from an Analysis or the stored arrays."""

    time_s: FloatArray
    sensor_quat: Mapping[str, FloatArray]
    euler_deg: Mapping[str, FloatArray]
    joint_angles_deg: Mapping[str, FloatArray]
    settings: Mapping[str, Any] | None = None
    frame: str | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)
    #: the knee methods beside the 9-axis one: flexion without a magnetometer (N,) and the
    #: angles with the shank's heading from the hinge (N,3), per knee
    hinge_flexion_deg: Mapping[str, FloatArray] = field(default_factory=dict)
    hinge_heading_deg: Mapping[str, FloatArray] = field(default_factory=dict)


def _from_analysis(a: Analysis) -> _Source:
    return _Source(np.asarray(a.time_s, dtype=np.float64), a.sensor_quat, a.euler_deg,
                   a.joint_angles_deg, a.settings.to_dict(), a.agreement_frame, a.notes,
                   a.constraint_knee_flexion_deg, a.constraint_knee_angles_deg)


def _from_stored(s: StoredArrays, settings: Mapping[str, Any] | None) -> _Source:
    g = s.groups
    joints = g.get("joint_angles_deg", {})
    # The stored arrays do not say the frame; joint angles exist only for an aligned chain.
    return _Source(np.asarray(s.time_s, dtype=np.float64), g.get("sensor_quat", {}),
                   g.get("euler_deg", {}), joints, settings,
                   "segment panels" if joints else "raw modules",
                   hinge_flexion_deg=g.get("constraint_knee_flexion_deg", {}),
                   hinge_heading_deg=g.get("constraint_knee_angles_deg", {}))


def angles_csv(analysis: Analysis, *, session_id: str | int | None = None,
               metadata: Mapping[str, Any] | None = None) -> str:
    """Every angle of the analysis as CSV text (see the module docstring).

    Columns: ``time_s``; per joint present, in the suit's order (left hip, knee, ankle, then
    right), ``{joint}_{flexion|dorsiflexion}_deg``, ``{joint}_{adduction|inversion}_deg``,
    ``{joint}_internal_rotation_deg``; per knee with the hinge methods,
    ``{knee}_flexion_no_magnetometer_deg`` and ``{knee}_{angle}_hinge_heading_deg``; per
    segment present, ``{segment}_x_roll_deg``,
    ``{segment}_y_pitch_deg``, ``{segment}_z_yaw_deg``. The ``#`` lines carry ``session_id``
    and ``metadata`` when given (one ``# key: value`` line each), the stage-1 filter settings
    as JSON, the frame of the segment angles and the analysis notes — what a number in the
    file cannot be read without.
    """
    return _angles_csv(_from_analysis(analysis), session_id, metadata)


def stored_angles_csv(stored: StoredArrays, *, session_id: str | int | None = None,
                      metadata: Mapping[str, Any] | None = None,
                      settings: Mapping[str, Any] | None = None) -> str:
    """:func:`angles_csv` from the server's stored arrays; ``settings`` (the session's filter
    settings, which the arrays do not carry) go in a ``#`` line when given."""
    return _angles_csv(_from_stored(stored, settings), session_id, metadata)


def _angles_csv(src: _Source, session_id: str | int | None,
                metadata: Mapping[str, Any] | None) -> str:
    t = src.time_s
    names = ["time_s"]
    blocks: list[FloatArray] = [t[:, None]]
    for j in JOINTS:
        if j.name in src.joint_angles_deg:
            names += [f"{j.name}_{a}_deg" for a in JOINT_ANGLE_NAMES[j.kind]]
            blocks.append(np.asarray(src.joint_angles_deg[j.name], dtype=np.float64))
    knees = [j for j in JOINTS if j.kind == "knee"]
    for j in knees:
        if j.name in src.hinge_flexion_deg:
            names.append(f"{j.name}_flexion_no_magnetometer_deg")
            blocks.append(np.asarray(src.hinge_flexion_deg[j.name], dtype=np.float64)
                          .reshape(-1, 1))
    for j in knees:
        if j.name in src.hinge_heading_deg:
            names += [f"{j.name}_{a}_hinge_heading_deg" for a in JOINT_ANGLE_NAMES[j.kind]]
            blocks.append(np.asarray(src.hinge_heading_deg[j.name], dtype=np.float64))
    segments = [s for s in SEGMENTS if s in src.euler_deg]
    segments += [s for s in src.euler_deg if s not in SEGMENTS]
    for seg in segments:
        names += [f"{seg}_{axis}_deg" for axis in EULER_AXES]
        blocks.append(np.asarray(src.euler_deg[seg], dtype=np.float64))
    table = np.hstack(blocks)

    frame = ("segment panels: X anterior, Y left, Z up, zero in the upright still posture"
             if src.frame == "segment panels"
             else "raw modules (chain not aligned): each module's own axes in ENU")
    head = ["# gaitdash angles export"]
    if session_id is not None:
        head.append(f"# session_id: {_one_line(session_id)}")
    for key, value in (metadata or {}).items():
        head.append(f"# {_one_line(key)}: {_one_line(value)}")
    head += [
        "# units: time in seconds, angles in degrees; empty cell = no value",
        "# joints: Grood & Suntay / ISB joint coordinate system, positive on both sides: "
        "flexion (ankle dorsiflexion), adduction (ankle inversion), internal rotation",
        f"# segments: paper Eq. 10 Euler angles (roll x, pitch y, yaw z) in {frame}",
    ]
    if src.hinge_flexion_deg or src.hinge_heading_deg:
        head.append("# knees also by the hinge: *_flexion_no_magnetometer_deg from the thigh's and "
                    "shank's gyros and accelerometers alone (Seel et al. 2014); "
                    "*_hinge_heading_deg with the shank's heading relative to the thigh from "
                    "the hinge instead of the magnetometer (after Laidig et al. 2017)")
    if src.settings is not None:
        head.append(f"# filter_settings: {json.dumps(dict(src.settings), sort_keys=True)}")
    head += [f"# note: {_one_line(n)}" for n in src.notes]
    row_fmt = ",".join([_TIME_FMT] + [_ANGLE_FMT] * (table.shape[1] - 1)) + "\n"
    body = "".join(row_fmt % tuple(r) for r in table.tolist())
    # "%f" writes NaN as "nan" and nothing else in the body contains those letters.
    return "\n".join(head) + "\n" + ",".join(names) + "\n" + body.replace("nan", "")


def _slerp_at(t: FloatArray, q: FloatArray, t_out: FloatArray) -> FloatArray:
    """Orientation at times ``t_out`` by spherical linear interpolation between the two
    neighbouring samples — the rotation at constant rate between them; averaging components
    would not be one. On a sample's own time it returns that sample, exactly."""
    n = t.size
    if n == 1:
        return np.repeat(q, t_out.size, axis=0)
    i = np.clip(np.searchsorted(t, t_out, side="right") - 1, 0, n - 2)
    dt = t[i + 1] - t[i]
    f = np.clip(np.where(dt > 0, (t_out - t[i]) / np.where(dt > 0, dt, 1.0), 0.0), 0.0, 1.0)
    q0, q1 = q[i], q[i + 1].copy()
    dot = np.sum(q0 * q1, axis=1)
    q1[dot < 0] *= -1.0  # the short way round: q and −q are one orientation
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    s = np.sin(theta)
    small = s < 1e-9
    safe_s = np.where(small, 1.0, s)
    w0 = np.where(small, 1.0 - f, np.sin((1.0 - f) * theta) / safe_s)
    w1 = np.where(small, f, np.sin(f * theta) / safe_s)
    out = w0[:, None] * q0 + w1[:, None] * q1
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    on_sample = f == 0.0
    out[on_sample] = q0[on_sample]
    on_next = f == 1.0  # the last sample, with its own sign
    out[on_next] = q[i + 1][on_next]
    return out


def opensense_sto(analysis: Analysis, *, rate_hz: float | None = None) -> str:
    """The module orientations as an OpenSim quaternion ``.sto`` (OpenSense's input) text.

    Header ``DataRate=`` (``%f``, as OpenSense writes it), ``DataType=Quaternion``,
    ``version=3``, ``OpenSimVersion=4.1``, ``endheader``; then a tab-separated table: ``time``
    and one column per IMU present (:data:`OPENSENSE_IMU_NAMES`), each cell ``w,x,y,z``;
    numbers with 16 significant digits, as OpenSim writes them.

    Orientations are the stage-1 estimates ``sensor_quat``: sensor → earth (ENU), the frame
    the Xsens exports OpenSense reads are in. Not the segment frames: OpenSense applies its own
    sensor-to-OpenSim rotation (``sensor_to_opensim_rotations``; −π/2 about X in its examples
    for a Z-up source) and finds each sensor's offset on its body from the first frame (the
    IMU placer), so the file must hold what the sensor measured.

    Rows are on a uniform grid at ``rate_hz`` (default: the recording's own rate, from its
    median sample interval) from the first sample's time to the last: OpenSim takes the
    header's rate at its word, so the file must keep it. Between samples the
    orientation is slerped; at the recording's own rate on a regular time base the rows are the
    samples themselves. A NaN sample stays NaN (``nan``), it is not invented.
    """
    return _opensense_sto(_from_analysis(analysis), rate_hz)


def stored_opensense_sto(stored: StoredArrays, *, rate_hz: float | None = None) -> str:
    """:func:`opensense_sto` from the server's stored arrays."""
    return _opensense_sto(_from_stored(stored, None), rate_hz)


def _own_rate(t: FloatArray) -> float:
    dt = np.diff(t)
    dt = dt[dt > 0]
    if dt.size == 0:
        raise ValueError("cannot tell the sample rate of fewer than two distinct times: "
                         "give rate_hz")
    return float(1.0 / np.median(dt))


def _opensense_sto(src: _Source, rate_hz: float | None) -> str:
    t = src.time_s
    if t.size == 0:
        raise ValueError("the analysis has no samples")
    if rate_hz is None:
        rate_hz = _own_rate(t)
        # 199.99999 Hz from float time stamps is 200 Hz: keep the header clean.
        if abs(rate_hz - round(rate_hz)) < 1e-6 * rate_hz:
            rate_hz = float(round(rate_hz))
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
    columns = [(seg, name) for seg, name in OPENSENSE_IMU_NAMES.items()
               if seg in src.sensor_quat]
    if not columns:
        raise ValueError("no fused module of the seven OpenSense segments in this analysis")
    n_out = math.floor((t[-1] - t[0]) * rate_hz + 1e-6) + 1
    t_out = t[0] + np.arange(n_out) / rate_hz
    quats = [_slerp_at(t, np.asarray(src.sensor_quat[seg], dtype=np.float64), t_out)
             for seg, _ in columns]
    table = np.hstack([t_out[:, None], *quats])
    cell = ",".join([_STO_FMT] * 4)
    row_fmt = "\t".join([_STO_FMT] + [cell] * len(columns)) + "\n"
    head = (f"DataRate={rate_hz:f}\nDataType=Quaternion\nversion=3\nOpenSimVersion=4.1\n"
            "endheader\n" + "\t".join(["time"] + [name for _, name in columns]) + "\n")
    return head + "".join(row_fmt % tuple(r) for r in table.tolist())
