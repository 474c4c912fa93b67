"""app.exports: the angles CSV reads back to the analysis; the OpenSense .sto has the layout of
real OpenSense files (read here with one parser, modelled on OpenSim's reader) and round-trips
the module quaternions."""

from __future__ import annotations

import csv
import io
import json
import os
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.analysis_store import analysis_to_npz, load_npz
from app.exports import (
    OPENSENSE_IMU_NAMES,
    angles_csv,
    opensense_sto,
    stored_angles_csv,
    stored_opensense_sto,
)
from fusion import Analysis
from fusion.conventions import EULER_AXES, JOINT_ANGLE_NAMES, JOINTS, SEGMENTS
from fusion.rotations import geodesic_angle

SHARED = Path(os.environ.get("GAITDASH_SHARED",
                             Path(__file__).resolve().parents[1].parent / "shared"))
STO_DIR = SHARED / "data" / "xsens-opensim" / "sto"
REAL_STO = sorted(STO_DIR.glob("*.sto")) if STO_DIR.is_dir() else []
needs_sto = pytest.mark.skipif(not REAL_STO, reason=f"real OpenSense .sto files not at {STO_DIR}")

STO_HEADER = ("DataRate=100.000000\nDataType=Quaternion\nversion=3\nOpenSimVersion=4.1\n"
              "endheader\n")


# ------------------------------------------------------------------- one .sto parser for all

def read_sto(text: str) -> tuple[dict[str, str], list[str], np.ndarray, np.ndarray]:
    """Parse an OpenSim quaternion .sto as OpenSim's DelimFileAdapter does: header lines up to
    ``endheader``, ``key=value`` ones as metadata (others are the table's name); a tab-separated
    label line starting with ``time``; rows of ``time`` and ``w,x,y,z`` cells.
    Returns (metadata, labels without time, time (N,), quaternions (N, columns, 4))."""
    lines = text.split("\n")
    meta: dict[str, str] = {}
    i = 0
    while not re.fullmatch(r"[ \t]*endheader[ \t]*", lines[i].rstrip("\r")):
        m = re.fullmatch(r"(.*)=(.*)", lines[i].rstrip("\r"))
        if m and m[1] and m[2]:
            meta[m[1].strip()] = m[2]
        i += 1
    labels = lines[i + 1].rstrip("\r").split("\t")
    assert labels[0] == "time", labels[:1]
    times, quats = [], []
    for line in lines[i + 2:]:
        line = line.rstrip("\r")
        if not line:
            continue
        cells = line.split("\t")
        assert len(cells) == len(labels), f"row of {len(cells)} cells for {len(labels)} labels"
        times.append(float(cells[0]))
        q = [[float(c) for c in cell.split(",")] for cell in cells[1:]]
        assert all(len(c) == 4 for c in q), "a quaternion cell without 4 components"
        quats.append(q)
    return meta, labels[1:], np.array(times), np.array(quats, dtype=np.float64)


def numbers_as_opensim_writes(text: str) -> bool:
    """Every number in the table is printed as C++ setprecision(16) / '%.16g' prints it."""
    body = text.split("endheader\n", 1)[1].split("\n", 1)[1]
    tokens = re.split(r"[\t,\n]", body.strip("\n"))
    return all(f"{float(tok):.16g}" == tok for tok in tokens)


@needs_sto
@pytest.mark.parametrize("path", REAL_STO, ids=[p.name for p in REAL_STO])
def test_parser_reads_the_real_opensense_files(path: Path) -> None:
    text = path.read_text()
    meta, labels, t, q = read_sto(text)
    assert meta["DataType"] == "Quaternion" and meta["version"] == "3"
    assert meta["OpenSimVersion"].startswith("4.")
    assert "DataRate" not in meta or meta["DataRate"] == "100.000000"
    assert q.shape == (t.size, len(labels), 4) and t.size >= 1
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)
    assert np.all(np.diff(t) > 0)
    assert numbers_as_opensim_writes(text)
    # Our seven names are the names OpenSense gives these sensors.
    assert set(OPENSENSE_IMU_NAMES.values()) <= set(labels)


@needs_sto
def test_header_is_byte_identical_to_opensense_output() -> None:
    """Xsens → OpenSense files start with an empty table name; the rest is ours exactly."""
    real = next(p for p in REAL_STO if p.name.startswith("MT_")).read_text()
    assert real.lstrip("\n").startswith(STO_HEADER)


# --------------------------------------------------------------------------- OpenSense .sto

def test_sto_round_trips_the_sensor_quaternions(walk_analysis: Analysis) -> None:
    a = walk_analysis
    text = opensense_sto(a, rate_hz=200.0)  # the recording's own rate: the samples themselves
    assert text.startswith(STO_HEADER.replace("100.000000", "200.000000"))
    meta, labels, t, q = read_sto(text)
    assert meta == {"DataRate": "200.000000", "DataType": "Quaternion", "version": "3",
                    "OpenSimVersion": "4.1"}
    assert labels == ["pelvis_imu", "femur_l_imu", "tibia_l_imu", "calcn_l_imu",
                      "femur_r_imu", "tibia_r_imu", "calcn_r_imu"]
    np.testing.assert_allclose(t, a.time_s, rtol=0, atol=1e-12)
    for j, seg in enumerate(OPENSENSE_IMU_NAMES):
        # Sensor → ENU, the stage-1 estimate: not the segment frames (OpenSense finds those).
        np.testing.assert_allclose(q[:, j], a.sensor_quat[seg], rtol=0, atol=1e-15)
    assert numbers_as_opensim_writes(text)
    assert "\r" not in text and text.endswith("\n") and "nan" not in text


def test_sto_at_a_lower_rate(walk_analysis: Analysis) -> None:
    a = walk_analysis
    meta, _, t, q = read_sto(opensense_sto(a, rate_hz=100.0))
    assert meta["DataRate"] == "100.000000"
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-12)
    assert t[0] == a.time_s[0] and t[-1] <= a.time_s[-1]
    # 100 Hz from 200 Hz: every other sample, untouched.
    np.testing.assert_allclose(q[:, 0], a.sensor_quat["pelvis"][::2][:t.size], atol=1e-12)
    # 60 Hz falls between samples: slerp stays on the short arc between the two neighbours.
    _, _, t60, q60 = read_sto(opensense_sto(a, rate_hz=60.0))
    np.testing.assert_allclose(np.diff(t60), 1 / 60, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(q60, axis=-1), 1.0, atol=1e-12)
    src = a.sensor_quat["left_shank"]
    i = np.clip(np.searchsorted(a.time_s, t60, side="right") - 1, 0, a.time_s.size - 2)
    step = geodesic_angle(src[i], src[i + 1])
    assert np.all(geodesic_angle(src[i], q60[:, 2]) <= step + 1e-9)
    assert np.all(geodesic_angle(q60[:, 2], src[i + 1]) <= step + 1e-9)


def test_sto_missing_modules_and_bad_rates(walk_analysis: Analysis) -> None:
    a = walk_analysis
    partial = replace(a, sensor_quat={k: v for k, v in a.sensor_quat.items()
                                      if k in ("pelvis", "right_shank")})
    _, labels, _, q = read_sto(opensense_sto(partial, rate_hz=200.0))
    assert labels == ["pelvis_imu", "tibia_r_imu"] and q.shape[1] == 2
    with pytest.raises(ValueError, match="no fused module"):
        opensense_sto(replace(a, sensor_quat={}), rate_hz=100.0)
    for bad in (0.0, -5.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="rate_hz"):
            opensense_sto(a, rate_hz=bad)


# ---------------------------------------------------------------------------------- CSV

def read_angles_csv(text: str) -> tuple[list[str], list[str], list[list[str]]]:
    comments = [ln for ln in text.splitlines() if ln.startswith("#")]
    rows = list(csv.reader(io.StringIO("\n".join(ln for ln in text.splitlines()
                                                 if not ln.startswith("#")))))
    return comments, rows[0], rows[1:]


def test_angles_csv_reads_back(walk_analysis: Analysis) -> None:
    a = walk_analysis
    comments, names, rows = read_angles_csv(
        angles_csv(a, session_id="S-17\nbad", metadata={"subject": "P03", "side": "both"}))
    expected = ["time_s"]
    expected += [f"{j.name}_{ang}_deg" for j in JOINTS for ang in JOINT_ANGLE_NAMES[j.kind]]
    knees = ("left_knee", "right_knee")
    expected += [f"{k}_flexion_no_magnetometer_deg" for k in knees]
    expected += [f"{k}_{ang}_hinge_heading_deg" for k in knees
                 for ang in JOINT_ANGLE_NAMES["knee"]]
    expected += [f"{s}_{ax}_deg" for s in SEGMENTS for ax in EULER_AXES]
    assert names == expected
    assert "left_knee_flexion_deg" in names and "pelvis_x_roll_deg" in names
    assert "right_ankle_dorsiflexion_deg" in names and "right_foot_z_yaw_deg" in names
    assert len(rows) == a.time_s.size
    data = np.array(rows, dtype=float)
    np.testing.assert_allclose(data[:, 0], a.time_s, atol=5e-7)
    col = {n: i for i, n in enumerate(names)}
    np.testing.assert_allclose(data[:, col["left_knee_flexion_deg"]],
                               a.joint_angles_deg["left_knee"][:, 0], atol=5e-5)
    np.testing.assert_allclose(data[:, col["right_hip_internal_rotation_deg"]],
                               a.joint_angles_deg["right_hip"][:, 2], atol=5e-5)
    np.testing.assert_allclose(data[:, col["left_foot_y_pitch_deg"]],
                               a.euler_deg["left_foot"][:, 1], atol=5e-5)
    np.testing.assert_allclose(data[:, col["right_knee_flexion_no_magnetometer_deg"]],
                               a.constraint_knee_flexion_deg["right_knee"], atol=5e-5)
    np.testing.assert_allclose(data[:, col["left_knee_internal_rotation_hinge_heading_deg"]],
                               a.constraint_knee_angles_deg["left_knee"][:, 2], atol=5e-5)
    assert any("hinge_heading_deg with the shank's heading" in c for c in comments)
    assert "# session_id: S-17 bad" in comments  # one line, whatever it was given
    assert "# subject: P03" in comments and "# side: both" in comments
    settings_line = next(c for c in comments if c.startswith("# filter_settings: "))
    assert json.loads(settings_line.split(": ", 1)[1]) == a.settings.to_dict()
    assert any("segment panels" in c for c in comments)


def test_angles_csv_gaps_and_unaligned_chain(walk_analysis: Analysis) -> None:
    a = walk_analysis
    euler = {**a.euler_deg, "pelvis": a.euler_deg["pelvis"].copy()}
    euler["pelvis"][10:20, 1] = np.nan
    # an unaligned chain has no joint angles and no hinge-heading knees (they need the
    # alignment); the magnetometer-free flexion needs none
    raw = replace(a, euler_deg=euler, joint_angles_deg={}, alignment=None,
                  agreement_frame="raw modules", notes=("no pelvis heading",),
                  constraint_knee_angles_deg={})
    text = angles_csv(raw)
    comments, names, rows = read_angles_csv(text)
    assert names[0] == "time_s" and len(names) == 1 + 2 + 3 * len(SEGMENTS)
    assert names[1:3] == ["left_knee_flexion_no_magnetometer_deg",
                          "right_knee_flexion_no_magnetometer_deg"]
    assert not any("_hip_" in n for n in names)
    pitch = names.index("pelvis_y_pitch_deg")
    assert all(r[pitch] == "" for r in rows[10:20]) and rows[9][pitch] != ""
    assert "nan" not in text.split("\n", len(comments) + 1)[-1]
    assert any("raw modules" in c for c in comments)
    assert "# note: no pelvis heading" in comments
    assert not any(c.startswith("# session_id") for c in comments)


# ------------------------------------------------------------- from the server's stored arrays

def test_stored_exports_match_the_analysis(walk_analysis: Analysis) -> None:
    """The server exports from its .npz artifact (float32): same layout, same numbers."""
    a = walk_analysis
    stored = load_npz(analysis_to_npz(a))
    text = stored_opensense_sto(stored)  # rate from the time base
    assert text.startswith(STO_HEADER.replace("100.000000", "200.000000"))
    assert opensense_sto(a).startswith(STO_HEADER.replace("100.000000", "200.000000"))
    _, labels, t, q = read_sto(text)
    assert labels == list(OPENSENSE_IMU_NAMES.values())
    np.testing.assert_allclose(t, a.time_s, atol=1e-12)
    for j, seg in enumerate(OPENSENSE_IMU_NAMES):
        np.testing.assert_allclose(q[:, j], a.sensor_quat[seg], atol=1e-6)

    _, names, rows = read_angles_csv(angles_csv(a))
    comments, stored_names, stored_rows = read_angles_csv(
        stored_angles_csv(stored, session_id="abc", settings=a.settings.to_dict()))
    assert stored_names == names
    np.testing.assert_allclose(np.array(stored_rows, float), np.array(rows, float), atol=1e-3)
    assert "# session_id: abc" in comments
    assert any(c.startswith("# filter_settings: ") for c in comments)
    assert any("segment panels" in c for c in comments)
    bare, _, _ = read_angles_csv(stored_angles_csv(stored))
    assert not any(c.startswith("# filter_settings") for c in bare)
