"""Xsens MT Manager importer: every real export in shared/, plus corrupt inputs."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from app.importers import (
    ImportFormatError,
    find_trial_files,
    load_xsens_recording,
    read_opensense_mappings,
    read_xsens,
)
from app.importers.xsens import euler_xsens_to_quat, unwrap_counter
from fusion.rotations import (
    euler_zyx,
    geodesic_angle,
    heading_rotation,
    quat_conjugate,
    quat_from_acc_mag,
    rotate,
)

SHARED = Path(os.environ.get("GAITDASH_SHARED",
                             Path(__file__).resolve().parents[1].parent / "shared"))
XSENS = SHARED / "data" / "xsens-opensim"
WALK = XSENS / "opensense-walk"
needs_data = pytest.mark.skipif(not XSENS.is_dir(),
                                reason=f"shared Xsens exports not found at {XSENS}")
ALL_FILES = sorted(XSENS.glob("*.txt")) + sorted(WALK.glob("*.txt")) if XSENS.is_dir() else []
EXPORTS = [p for p in ALL_FILES if p.name != "LICENSE.txt"]
NO_RATE_RATE = 100.0  # 2019+ headers do not state the rate


def _data_rows(path: Path) -> int:
    lines = [x for x in path.read_text().splitlines() if x.strip()]
    return sum(1 for x in lines if not x.lstrip().startswith("//")) - 1


def _up_angles_deg(q: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """Angle between the rotated accelerometer and earth up, quasi-static samples only."""
    ok = np.all(np.isfinite(q), 1) & np.all(np.isfinite(acc), 1)
    ok &= np.abs(np.linalg.norm(acc, axis=1) - 9.81) < 0.6
    v = rotate(q[ok], acc[ok])
    return np.degrees(np.arccos(np.clip(v[:, 2] / np.linalg.norm(v, axis=1), -1, 1)))


# ------------------------------------------------------------------------------ real files

@needs_data
def test_all_exports_found() -> None:
    assert len(EXPORTS) == 25  # 17 top level + 8 OpenSense walk


@needs_data
@pytest.mark.parametrize("path", EXPORTS, ids=lambda p: p.name)
def test_every_export_imports(path: Path) -> None:
    ex = read_xsens(path, rate_hz=NO_RATE_RATE)
    s = ex.signals
    assert s.n_samples == _data_rows(path)
    assert np.all(np.diff(s.time_s) > 0)
    assert ex.config.reference_name == "Xsens" and ex.config.reference_has_magnetometer
    assert ex.device_id == path.stem.rsplit("_", 1)[1]
    if s.ref_quat is not None:
        ok = s.ref_valid
        assert ok.any()
        np.testing.assert_allclose(np.linalg.norm(s.ref_quat[ok], axis=1), 1.0, atol=1e-9)
        if s.acc_m_s2 is not None:
            up = _up_angles_deg(s.ref_quat, s.acc_m_s2)
            if up.size:  # the vendor orientation maps the accelerometer to about earth up
                assert np.median(up) < 10.0, path.name  # (the 2019 file is moving: 8°)


@needs_data
def test_rate_from_header_or_argument() -> None:
    assert read_xsens(XSENS / "MT_012005D6_031-000_00B421AF.txt").rate_source == "header"
    with pytest.raises(ImportFormatError, match="rate_hz"):
        read_xsens(XSENS / "MT2022_ACC_GYRO_ROT_MAT_COMMA_00B42D4B.txt")
    ex = read_xsens(XSENS / "MT2022_ACC_GYRO_ROT_MAT_COMMA_00B42D4B.txt", rate_hz=60.0)
    assert ex.rate_hz == 60.0 and ex.rate_source == "argument"
    np.testing.assert_allclose(np.diff(ex.signals.time_s), 1 / 60.0)
    # A rate in the header wins over the argument (and says so).
    ex = read_xsens(XSENS / "MT_012005D6_031-000_00B421AF.txt", rate_hz=50.0)
    assert ex.rate_hz == 100.0 and any("ignored" in n for n in ex.notes)


@needs_data
def test_sit_to_stand_gaps_40hz() -> None:
    ex = read_xsens(XSENS / "MT_012005D6-000_sit_to_stand-000_00B421ED.txt")
    c = ex.packet_counter
    assert ex.rate_hz == 40.0
    assert len(ex.gaps) == 64
    assert ex.missing_samples == int(c[-1] - c[0] + 1 - c.size) == 68
    assert ex.signals.gyr_rad_s is None and ex.signals.acc_m_s2 is None  # orientation only
    np.testing.assert_allclose(ex.signals.time_s, (c - c[0]) / 40.0)
    g = ex.gaps[0]
    assert (g.index, g.counter, g.missing) == (2, 35168, 1)  # 35168 → 35170
    m = ex.metadata()
    assert m["gaps"] == 64 and m["missing_samples"] == 68 and len(m["gap_list"]) == 64


@needs_data
def test_2019_header() -> None:
    ex = read_xsens(XSENS / "MT_01200454_000-000_00B40DE4.txt", rate_hz=NO_RATE_RATE)
    assert ex.header["DeviceId"] == "00B40DE4"
    assert ex.header["MT Manager version"] == "2019.2.0"
    assert ex.header["Coordinate system"] == "ENU" and ex.earth_frame == "ENU"
    assert ex.signals.n_samples == 4
    assert ex.signals.mag is not None and ex.signals.gyr_rad_s is not None
    np.testing.assert_allclose(ex.signals.acc_m_s2[0], [8.880785, 2.105674, 4.022115])
    np.testing.assert_allclose(ex.packet_counter, [3027, 3028, 3029, 3030])


@needs_data
def test_delimiter_variants_agree() -> None:
    names = ["TAB_NAN", "MAT_COMMA", "MAT_SEMICOLON", "MAT_SPACE"]
    paths = {n: next(XSENS.glob(f"MT2022_ACC_GYRO_ROT*{n}_*.txt")) for n in names}
    ex = {n: read_xsens(p, rate_hz=NO_RATE_RATE) for n, p in paths.items()}
    base = ex["MAT_COMMA"].signals
    for n in names:
        s = ex[n].signals
        np.testing.assert_allclose(s.gyr_rad_s, base.gyr_rad_s)
        np.testing.assert_array_equal(s.time_s, base.time_s)
        assert np.degrees(geodesic_angle(s.ref_quat, base.ref_quat)).max() < 0.01
        ok = s.acc_valid
        np.testing.assert_allclose(s.acc_m_s2[ok], base.acc_m_s2[ok])
    assert ex["TAB_NAN"].orientation_source == "Quat"  # quaternion preferred over Mat / Euler
    assert ex["MAT_SPACE"].orientation_source == "Mat"


@needs_data
def test_nan_cells_are_invalid_samples() -> None:
    s = read_xsens(next(XSENS.glob("MT2022_*ALL_TAB_NAN_*.txt")), rate_hz=NO_RATE_RATE).signals
    assert np.isnan(s.acc_m_s2[0, 0])
    np.testing.assert_array_equal(s.acc_valid, [False, True, True, True, True])
    assert s.gyr_valid.all() and s.ref_valid.all()


@needs_data
def test_euler_convention_matches_quaternion() -> None:
    """Xsens Roll/Pitch/Yaw: R = Rz(yaw)·Ry(pitch)·Rx(roll) = paper Eq. 10 (euler_zyx)."""
    path = next(XSENS.glob("MT2022_*ALL_TAB_NAN_*.txt"))
    lines = [x for x in path.read_text().splitlines() if not x.startswith("//")]
    head = lines[0].split("\t")
    rows = np.array([[float(c) for c in x.split("\t")] for x in lines[1:]])
    col = {n: k for k, n in enumerate(head)}
    q = rows[:, [col[f"Quat_q{i}"] for i in range(4)]]
    rpy = rows[:, [col["Roll"], col["Pitch"], col["Yaw"]]]
    np.testing.assert_allclose(np.degrees(euler_zyx(q / np.linalg.norm(q, axis=1)[:, None])),
                               rpy, atol=2e-3)
    assert np.degrees(geodesic_angle(euler_xsens_to_quat(*rpy.T), q)).max() < 1e-3
    euler_file = next(XSENS.glob("MT2022_*EULER*.txt"))
    ex = read_xsens(euler_file, rate_hz=NO_RATE_RATE)
    assert ex.orientation_source == "Euler"
    assert np.median(_up_angles_deg(ex.signals.ref_quat, ex.signals.acc_m_s2)) < 2.0


@needs_data
def test_matrix_is_listed_column_by_column() -> None:
    """Mat[i][j] is row i, column j of sensor → earth: it (not its transpose) lifts the
    accelerometer of a strongly tilted sensor to earth up."""
    s = read_xsens(XSENS / "MT_012005D6_031-000_00B42263.txt").signals  # x axis ≈ down
    assert s.acc_m_s2[0, 0] < -9.0
    assert np.median(_up_angles_deg(s.ref_quat, s.acc_m_s2)) < 3.0
    assert np.median(_up_angles_deg(quat_conjugate(s.ref_quat), s.acc_m_s2)) > 45.0


@needs_data
@pytest.mark.parametrize("path", sorted(XSENS.glob("MT_012005D6_031-000_*.txt")),
                         ids=lambda p: p.name)
def test_legacy_export_detected_as_nwu(path: Path) -> None:
    """4.x exports state no frame; their vendor heading is 90° off the ENU acc/mag heading
    (Xsens' legacy NWU). After conversion the vendor heading agrees with acc/mag."""
    ex = read_xsens(path)
    assert ex.earth_frame == "NWU" and ex.earth_frame_source.startswith("detected")
    s = ex.signals
    k = slice(0, 300)
    d = np.degrees(heading_rotation(s.ref_quat[k], quat_from_acc_mag(s.acc_m_s2[k], s.mag[k])))
    assert abs(np.median(d)) < 10.0
    forced = read_xsens(path, earth_frame="ENU")
    assert np.degrees(geodesic_angle(forced.signals.ref_quat[:1], s.ref_quat[:1]))[0] == \
        pytest.approx(90.0, abs=0.01)


@needs_data
def test_accelerometer_and_orientation_only() -> None:
    ex = read_xsens(XSENS / "MT_01200312-002-000_00B474BA.txt", rate_hz=NO_RATE_RATE)
    assert ex.signals.gyr_rad_s is None and ex.signals.acc_m_s2 is not None
    assert ex.signals.ref_quat is not None
    assert any("no gyroscope" in n for n in ex.notes)


@needs_data
def test_opensense_walk_aligned_on_packet_counter() -> None:
    prefix, mapping = read_opensense_mappings(WALK / "myIMUMappings.xml")
    assert prefix == "MT_012005D6_009-001"
    assert mapping["00B42279"] == "pelvis_imu" and len(mapping) == 8
    files = find_trial_files(WALK, prefix)
    assert set(files) == set(mapping)
    rec = load_xsens_recording({mapping[d]: p for d, p in files.items()})
    lengths = {s.n_samples for s in rec.modules.values()}
    assert len(lengths) == 1
    first, last = rec.metadata["common_counter_span"]
    assert lengths == {last - first + 1}
    t0 = next(iter(rec.modules.values())).time_s
    for seg, s in rec.modules.items():
        np.testing.assert_array_equal(s.time_s, t0)
        assert s.gyr_rad_s is None and s.acc_valid.all() and s.ref_valid.all()
        assert rec.metadata["modules"][seg]["missing_in_common_span"] == 0
    assert rec.config.reference_name == "Xsens"
    assert sum(m["rows_after_common_span"] for m in rec.metadata["modules"].values()) > 0


# ------------------------------------------------------------------------- written inputs

HEADER = "// Start Time: Unknown\n// Update Rate: 100.0Hz\n"
COLS = "PacketCounter\tAcc_X\tAcc_Y\tAcc_Z\tQuat_q0\tQuat_q1\tQuat_q2\tQuat_q3\n"


def _write(tmp_path: Path, text: str, name: str = "MT_test-000_00B40001.txt") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _rows(counters: list[int]) -> str:
    return "".join(f"{c:05d}\t0.1\t0.2\t9.8\t1\t0\t0\t0\n" for c in counters)


def test_counter_wraps_at_65536(tmp_path: Path) -> None:
    p = _write(tmp_path, HEADER + COLS + _rows([65533, 65534, 65535, 0, 2, 3]))
    ex = read_xsens(p)
    np.testing.assert_array_equal(ex.packet_counter, [65533, 65534, 65535, 65536, 65538, 65539])
    np.testing.assert_allclose(ex.signals.time_s, [0, 0.01, 0.02, 0.03, 0.05, 0.06])
    assert [(g.index, g.missing) for g in ex.gaps] == [(3, 1)]
    assert any("wrapped 1" in n for n in ex.notes)


def test_unwrap_counter_rejects_backwards() -> None:
    with pytest.raises(ImportFormatError, match="not increasing"):
        unwrap_counter(np.array([10.0, 11.0, 11.0]))
    with pytest.raises(ImportFormatError, match="not increasing"):
        unwrap_counter(np.array([10.0, 11.0, 5.0]))


@pytest.mark.parametrize(("text", "line", "column", "match"), [
    (HEADER + COLS + _rows([1, 2]) + "3\t0.1\tabc\t9.8\t1\t0\t0\t0\n", 6, "Acc_Y",
     "non-numeric"),
    (HEADER + COLS + _rows([1, 2, 2]), 6, "PacketCounter", "not increasing"),
    (HEADER + COLS + _rows([5, 6, 4]), 6, "PacketCounter", "not increasing"),
    (HEADER + COLS + _rows([1]) + "2\t0.1\t0.2\n", 5, None, "expected 8 cells, found 3"),
    (HEADER + COLS + _rows([1]) + "2\t0.1\t0.2\t9.8\t1\t0\t0\t0\t7\n", 5, None,
     "more cells"),
    (HEADER + _rows([1, 2]), 3, None, "no column-name line"),
    (HEADER + COLS.replace("Acc_Z", "Foo"), 3, "Foo", "unknown column"),
    (HEADER + COLS, 3, None, "no data rows"),
    (HEADER + COLS.replace("\tAcc_Z", "") + "1\t0.1\t0.2\t1\t0\t0\t0\n", None, "Acc_X",
     "incomplete Acc"),
    (HEADER + COLS + "\t0.1\t0.2\t9.8\t1\t0\t0\t0\n", 4, "PacketCounter",
     "not a non-negative"),
], ids=["non-numeric", "duplicate-counter", "backwards-counter", "short-row", "long-row",
        "no-header", "unknown-column", "no-rows", "incomplete-vector", "missing-counter"])
def test_corrupt_inputs_name_file_line_column(tmp_path: Path, text: str, line: int | None,
                                              column: str | None, match: str) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(ImportFormatError, match=match) as info:
        read_xsens(p)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.path == str(p) and str(p) in str(err)
    assert err.line == line
    assert err.column == column


@pytest.mark.parametrize("text", ["", "\n\n", HEADER])
def test_empty_files(tmp_path: Path, text: str) -> None:
    with pytest.raises(ImportFormatError, match=r"empty file|no column-name"):
        read_xsens(_write(tmp_path, text))


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ImportFormatError, match="no such file"):
        read_xsens(tmp_path / "absent.txt")


def test_unsupported_coordinate_system(tmp_path: Path) -> None:
    with pytest.raises(ImportFormatError, match="NED"):
        read_xsens(_write(tmp_path, "// Coordinate system: NED\n" + HEADER + COLS + _rows([1])))


def test_stated_nwu_is_converted(tmp_path: Path) -> None:
    ex = read_xsens(_write(tmp_path, "// Coordinate system: NWU\n" + HEADER + COLS
                           + _rows([1, 2])))
    assert ex.earth_frame == "NWU"
    np.testing.assert_allclose(ex.signals.ref_quat[0], [np.sqrt(0.5), 0, 0, np.sqrt(0.5)])


@pytest.mark.parametrize("delim", [",", ";", " "])
def test_delimiters_and_empty_cells(tmp_path: Path, delim: str) -> None:
    head = COLS.replace("\t", delim)
    rows = _rows([1, 2, 3]).replace("\t", delim).replace(f"{delim}0.2{delim}", delim * 2, 1)
    s = read_xsens(_write(tmp_path, HEADER + head + rows)).signals
    np.testing.assert_array_equal(s.acc_valid, [False, True, True])
    np.testing.assert_allclose(s.acc_m_s2[1], [0.1, 0.2, 9.8])


def test_decimal_comma_with_semicolons(tmp_path: Path) -> None:
    text = HEADER + COLS.replace("\t", ";") + _rows([1, 2]).replace(".", ",").replace("\t", ";")
    s = read_xsens(_write(tmp_path, text)).signals
    np.testing.assert_allclose(s.acc_m_s2[0], [0.1, 0.2, 9.8])


def test_numeric_first_line_is_no_header(tmp_path: Path) -> None:
    with pytest.raises(ImportFormatError, match="no column-name line") as info:
        read_xsens(_write(tmp_path, "1e5\t2\n3\t4\n"))
    assert info.value.line == 1


def test_crlf_and_trailing_delimiter(tmp_path: Path) -> None:
    text = (HEADER + COLS.replace("\n", "\t\n") + _rows([1, 2]).replace("\n", "\t\n"))
    p = tmp_path / "MT_crlf_00B40002.txt"
    p.write_bytes(text.replace("\n", "\r\n").encode())
    ex = read_xsens(p)
    assert ex.signals.n_samples == 2 and ex.device_id == "00B40002"


def test_recording_alignment_fills_gaps(tmp_path: Path) -> None:
    a = _write(tmp_path, HEADER + COLS + _rows([10, 11, 12, 13, 14, 15]), "T_00B40001.txt")
    b = _write(tmp_path, HEADER + COLS + _rows([12, 13, 15, 16, 17]), "T_00B40002.txt")
    rec = load_xsens_recording({"pelvis": a, "left_thigh": b})
    assert rec.metadata["common_counter_span"] == [12, 15]
    pa, pb = rec.modules["pelvis"], rec.modules["left_thigh"]
    np.testing.assert_allclose(pa.time_s, [0, 0.01, 0.02, 0.03])
    np.testing.assert_array_equal(pb.acc_valid, [True, True, False, True])
    assert np.isnan(pb.acc_m_s2[2]).all() and not pb.ref_valid[2]
    assert pa.module == "00B40001" and pb.segment == "left_thigh"
    assert rec.metadata["modules"]["left_thigh"]["missing_in_common_span"] == 1
    assert rec.metadata["modules"]["pelvis"]["rows_before_common_span"] == 2


def test_recording_alignment_across_a_wrap(tmp_path: Path) -> None:
    a = _write(tmp_path, HEADER + COLS + _rows([65534, 65535, 0, 1, 2]), "T_00B40001.txt")
    b = _write(tmp_path, HEADER + COLS + _rows([0, 1, 2, 3]), "T_00B40002.txt")  # after wrap
    rec = load_xsens_recording({"a": a, "b": b})
    assert rec.modules["a"].n_samples == rec.modules["b"].n_samples == 3
    assert rec.modules["a"].acc_valid.all() and rec.modules["b"].acc_valid.all()


def test_recording_alignment_errors(tmp_path: Path) -> None:
    a = _write(tmp_path, HEADER + COLS + _rows([1, 2, 3]), "T_00B40001.txt")
    b = _write(tmp_path, HEADER + COLS + _rows([10, 11]), "T_00B40002.txt")
    with pytest.raises(ImportFormatError, match="do not overlap"):
        load_xsens_recording({"a": a, "b": b})
    c = _write(tmp_path, HEADER.replace("100.0Hz", "60Hz") + COLS + _rows([1, 2]),
               "T_00B40003.txt")
    with pytest.raises(ImportFormatError, match="different rates"):
        load_xsens_recording({"a": a, "c": c})


def test_large_file_parses_fast(tmp_path: Path) -> None:
    n = 60_000  # ten minutes at 100 Hz
    rng = np.random.default_rng(0)
    vals = rng.normal(size=(n, 7))
    body = "\n".join(f"{k % 65536:05d}\t" + "\t".join(f"{v:.6f}" for v in row)
                     for k, row in enumerate(vals))
    p = _write(tmp_path, HEADER + COLS + body + "\n")
    t0 = time.perf_counter()
    ex = read_xsens(p)
    elapsed = time.perf_counter() - t0
    assert ex.signals.n_samples == n and ex.packet_counter[-1] == n - 1
    assert elapsed < 5.0


@pytest.mark.skipif(not WALK.is_dir(),
                    reason="the OpenSense example walk is not in ../shared")
def test_the_opensense_walk_without_gyros_gets_joint_angles_from_the_vendor() -> None:
    """acc + the Xsens filter's matrix, no gyro (was "nothing to fuse"): stage 2 runs on the
    vendor orientations, the page's fusion rows are not applicable (``orientation_source``),
    and the knees look like walking knees — flexion 60–70° in swing, adduction small (before
    the walking direction was checked against the legs' axes the subject's 90° turn after
    the stand put 60–70° of flexion into adduction)."""
    from app.importers.registry import import_files
    from fusion import FilterSettings, analyse_recording

    d = WALK
    files = [f for f in sorted(d.iterdir()) if f.suffix in (".txt", ".xml")]
    rec = import_files(files, [f.name for f in files]).recording
    assert all(m.gyr_rad_s is None for m in rec.modules.values())
    an = analyse_recording(rec, FilterSettings.extended())
    assert not an.withheld and any("no gyroscope" in n for n in an.notes), an.notes
    assert {q.orientation_source for q in an.quality.values()} == {"vendor"}
    assert an.reference_agreement == {}  # the vendor against itself: not applicable
    for knee in ("left_knee", "right_knee"):
        lo, hi = np.nanpercentile(an.joint_angles_deg[knee], [1, 99], axis=0)
        assert 50.0 < hi[0] < 80.0 and lo[0] > -10.0, (knee, lo, hi)
        assert lo[1] > -20.0 and hi[1] < 20.0, (knee, lo, hi)
