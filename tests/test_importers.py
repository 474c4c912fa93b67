"""Importers round-trip the synthetic walk through every format, within each format's
quantisation; the registry detects formats; the real Xsens exports import as one recording."""

from __future__ import annotations

import io
import math
import os
import time
import zipfile
from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from app.importers import ImportFormatError, load_xsens_recording, read_opensense_mappings
from app.importers.capture_format import import_capture
from app.importers.csv_format import CSV_SCHEMA, csv_template, import_csv, recording_to_csv
from app.importers.registry import (
    ImportResult,
    detect_format,
    import_file,
    import_files,
    import_xsens_files,
)
from app.importers.session_format import export_session, import_session
from app.importers.xsens_format import OPENSIM_SEGMENTS
from fusion import synthetic
from fusion.conventions import GRAVITY_M_S2, MODULE_SEGMENTS, SEGMENTS
from fusion.recording import ModuleSignals, Recording
from hardware.capture import CaptureWriter
from hardware.decoded import frames_to_recording
from hardware.device import default_config, device_stream
from hardware.frames import DELTA_ANGLE_LSB_RAD, DELTA_VELOCITY_LSB_M_S, FrameType
from hardware.protocol import decode_all, encode_frame
from hardware.strapdown import strapdown_increments
from hardware.units import mag_lsb_per_gauss
from hardware.xbee import transport_encode

SHARED = Path(os.environ.get("GAITDASH_SHARED",
                             Path(__file__).resolve().parents[1].parent / "shared"))
XSENS_DIR = SHARED / "data" / "xsens-opensim"
WALK_DIR = XSENS_DIR / "opensense-walk"
REAL_EXPORTS = sorted(p for p in XSENS_DIR.glob("*.txt") if p.name != "LICENSE.txt") \
    if XSENS_DIR.is_dir() else []
needs_xsens = pytest.mark.skipif(not WALK_DIR.is_dir(),
                                 reason=f"shared Xsens exports not found at {WALK_DIR}")
CHANNELS = ("gyr_rad_s", "gyr_increment_rad", "acc_m_s2", "vel_increment_m_s", "mag",
            "ref_quat")
MASKS = ("gyr_valid", "acc_valid", "mag_valid", "ref_valid")


@cache
def walk() -> Recording:
    return synthetic.walk(0, "clean").recording


@cache
def stream(mode: str = "at", stream_type: FrameType = FrameType.LIVE) -> bytes:
    cfg = default_config(mode, stream_type=stream_type)
    return b"".join(encode_frame(f) for f in device_stream(walk(), cfg, loop=False))


def _write(tmp_path: Path, name: str, data: bytes | str) -> Path:
    p = tmp_path / name
    if isinstance(data, str):
        p.write_text(data, encoding="utf-8")
    else:
        p.write_bytes(data)
    return p


def assert_same(a: Recording, b: Recording, *, rtol: float = 0.0, atol: float = 0.0) -> None:
    """Same segments, modules, timestamps, masks; channels equal within the tolerances."""
    assert list(a.modules) == list(b.modules)
    for seg in a.modules:
        x, y = a.modules[seg], b.modules[seg]
        assert x.module == y.module
        np.testing.assert_allclose(x.time_s, y.time_s, rtol=0, atol=max(atol, 1e-9))
        for name in MASKS:
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=name)
        for name in CHANNELS:
            u, v = getattr(x, name), getattr(y, name)
            assert (u is None) == (v is None), (seg, name)
            if u is not None:
                np.testing.assert_allclose(u, v, rtol=rtol, atol=atol, equal_nan=True,
                                           err_msg=f"{seg} {name}")


# ------------------------------------------------------------------------------- capture

def test_capture_at_live_round_trip(tmp_path: Path) -> None:
    """AT capture of LIVE frames: increments within half an LSB of the device model's
    strapdown integration of the 200 Hz walk; quaternion within q14, mag within its LSB."""
    data = stream("at")
    res = import_file(_write(tmp_path, "walk.cap", data), filename="walk.cap")
    assert isinstance(res, ImportResult) and res.format == "capture"
    rec = res.recording
    assert_same(rec, frames_to_recording(decode_all(data)))  # exactly the live decoder's
    rep = res.report
    assert rep["xbee_mode"] == "at" and rep["xbee_mode_source"] == "detected"
    assert rep["frame_type"] == "LIVE" and rep["dropped_frames"] == 0
    assert rep["crc_errors"] == 0 and rep["bytes_skipped"] == 0 and rep["warnings"] == []
    assert rec.metadata["import_report"]["data_frames"] == rep["data_frames"]
    k = default_config("at").stream_divider
    for seg, orig in walk().modules.items():
        got = rec.modules[seg]
        assert orig.gyr_rad_s is not None and orig.acc_m_s2 is not None
        d_theta, d_v = strapdown_increments(orig.gyr_rad_s, orig.acc_m_s2, 0.005, k)
        n = got.n_samples
        assert n == d_theta.shape[0]
        np.testing.assert_allclose(got.gyr_increment_rad, d_theta[:n], rtol=0,
                                   atol=DELTA_ANGLE_LSB_RAD / 2 + 1e-12)
        np.testing.assert_allclose(got.vel_increment_m_s, d_v[:n], rtol=0,
                                   atol=DELTA_VELOCITY_LSB_M_S / 2 + 1e-12)
        ends = slice(k - 1, n * k, k)
        np.testing.assert_allclose(got.time_s, orig.time_s[ends] - orig.time_s[0], atol=1e-6)
        np.testing.assert_allclose(got.ref_quat, orig.ref_quat[ends], atol=1e-4)
        mag_lsb = 100.0 / mag_lsb_per_gauss(default_config().mag_gain_code)
        np.testing.assert_allclose(got.mag, orig.mag[ends], atol=mag_lsb / 2 + 1e-9)


@pytest.mark.parametrize("mode", ["api1", "api2"])
def test_capture_api_framed_detected_or_given(tmp_path: Path, mode: str) -> None:
    """API-framed bytes decode to exactly the frames of the device stream, whether the mode is
    detected, given, or read from the sidecar."""
    dev = stream(mode)
    data = transport_encode(dev, mode)  # type: ignore[arg-type]
    expected = frames_to_recording(decode_all(dev))
    p = _write(tmp_path, "walk.cap", data)
    detected = import_file(p, filename="walk.cap")
    assert detected.report["xbee_mode"] == mode
    assert detected.report["xbee_mode_source"] == "detected"
    assert detected.report["mode_scores"][mode] > detected.report["mode_scores"]["at"]
    assert detected.report["transport"]["checksum_errors"] == 0
    assert_same(detected.recording, expected)
    given = import_file(p, filename="walk.cap", options={"xbee_mode": mode})
    assert given.report["xbee_mode_source"] == "argument"
    assert_same(given.recording, expected)


def test_capture_with_sidecar_upload(tmp_path: Path) -> None:
    """A capture written by CaptureWriter, uploaded with its sidecar: the mode comes from it."""
    cap = tmp_path / "session.cap"
    dev = stream("api2")
    with CaptureWriter(cap, mode="api2", port="/dev/ttyUSB0") as w:
        for k in range(0, len(dev), 997):
            w.write(transport_encode(dev[k:k + 997], "api2"))
    side = tmp_path / "session.cap.json"
    res = import_files([cap, side], ["session.cap", "session.cap.json"])
    assert res.format == "capture" and res.report["xbee_mode_source"] == "sidecar"
    assert res.report["sidecar"]["port"] == "/dev/ttyUSB0"
    # the lead's router sends every multi-file upload to import_xsens_files: still a capture
    res2 = import_xsens_files([side, cap], ["session.cap.json", "session.cap"])
    assert res2.format == "capture"
    assert_same(res.recording, res2.recording)


def test_raw_device_recording_round_trip(tmp_path: Path) -> None:
    """RAW full-rate frames: every 200 Hz sample, within half an LSB of the configured ranges."""
    data = stream("at", FrameType.RAW)
    res = import_file(_write(tmp_path, "SD0001.BIN", data), filename="SD0001.BIN")
    assert res.format == "capture" and res.report["frame_type"] == "RAW"
    assert "device recording" in res.report["kind"]
    cfg = default_config("at", stream_type=FrameType.RAW)
    gyro_lsb = math.radians(cfg.gyro_range_dps / 32768)
    acc_lsb = cfg.accel_range_g * GRAVITY_M_S2 / 32768
    mag_lsb = 100.0 / mag_lsb_per_gauss(cfg.mag_gain_code)
    for seg, orig in walk().modules.items():
        got = res.recording.modules[seg]
        assert got.n_samples == orig.n_samples
        np.testing.assert_allclose(got.time_s, orig.time_s - orig.time_s[0], atol=1e-6)
        np.testing.assert_allclose(got.gyr_rad_s, orig.gyr_rad_s, atol=gyro_lsb / 2 + 1e-12)
        np.testing.assert_allclose(got.acc_m_s2, orig.acc_m_s2, atol=acc_lsb / 2 + 1e-12)
        np.testing.assert_allclose(got.mag, orig.mag, atol=mag_lsb / 2 + 1e-9)
        np.testing.assert_allclose(got.ref_quat, orig.ref_quat, atol=1e-4)
        assert got.gyr_valid.all() and got.mag_valid.all()


def test_capture_reports_garbage_dropped_frames_and_restart() -> None:
    frames = list(device_stream(walk(), default_config("at"), loop=False))
    enc = [encode_frame(f) for f in frames]
    lost = {40, 41, 200}
    data = b"".join(b"\x00\xa5\x13garbage" * (k % 50 == 0) + e for k, e in enumerate(enc)
                    if k not in lost)
    rec = import_capture(data, filename="noisy.cap")
    rep = rec.metadata["import_report"]
    assert rep["dropped_frames"] == len(lost) and rep["bytes_skipped"] > 0
    assert any("lost on the link" in w for w in rep["warnings"])
    # A device restart (sequence and clock start again): the longer run is imported.
    rerun = import_capture(b"".join(enc[:150]) + b"".join(enc), filename="restart.cap")
    rep = rerun.metadata["import_report"]
    assert any("restarted 1 time" in w for w in rep["warnings"])
    assert rep["data_frames"] == sum(1 for f in frames if f.__class__.__name__ == "DataFrame")


def test_capture_two_radios_need_a_choice() -> None:
    dev = stream("api1")
    data = transport_encode(dev, "api1", source=0x11) + transport_encode(dev, "api1",
                                                                         source=0x22)
    with pytest.raises(ImportFormatError, match="2 radios"):
        import_capture(data, filename="two.cap", xbee_mode="api1")
    rec = import_capture(data, filename="two.cap", xbee_mode="api1", radio_source="0022")
    assert rec.metadata["import_report"]["radio_source"] == "0022"


# ------------------------------------------------------------------------------------ CSV

def test_csv_round_trip_rates(tmp_path: Path) -> None:
    text = recording_to_csv(walk())
    res = import_file(_write(tmp_path, "walk.csv", text), filename="walk.csv")
    assert res.format == "csv"
    assert_same(res.recording, walk(), rtol=1e-8, atol=1e-12)  # 9 significant digits
    assert res.recording.config == walk().config
    assert res.recording.source == walk().source
    meta = {k: v for k, v in res.recording.metadata.items() if k != "import_report"}
    assert meta == walk().metadata
    rep = res.report
    assert rep["rows"] == walk().modules["pelvis"].n_samples and rep["warnings"] == []
    assert rep["modules"]["pelvis"]["units"] == {"gyr": "rad_s", "acc": "m_s2", "mag": "uT",
                                                 "quat": ""}


def test_csv_round_trip_live_increments() -> None:
    """A LIVE capture's recording (increments, stale magnetometer samples) survives CSV."""
    live = import_capture(stream("at"), filename="walk.cap")
    back = import_csv(recording_to_csv(live).encode(), filename="live.csv")
    for seg, a in live.modules.items():
        b = back.modules[seg]
        assert b.gyr_increment_rad is not None and b.gyr_rad_s is None
        np.testing.assert_allclose(b.gyr_increment_rad, a.gyr_increment_rad, rtol=1e-8)
        np.testing.assert_allclose(b.vel_increment_m_s, a.vel_increment_m_s, rtol=1e-8)
        np.testing.assert_array_equal(b.mag_valid, a.mag_valid)
        np.testing.assert_array_equal(b.gyr_valid, a.gyr_valid)
        ok = a.mag_valid
        np.testing.assert_allclose(b.mag[ok], a.mag[ok], rtol=1e-8)


def test_csv_unit_variants_convert_at_the_door() -> None:
    """deg/s, g, nT and gauss columns convert to rad/s, m/s², µT."""
    sig = walk().modules["left_shank"]
    assert sig.gyr_rad_s is not None and sig.acc_m_s2 is not None and sig.mag is not None
    n = 200
    names = (["time_s"] + [f"M3_gyr_{a}_deg_s" for a in "xyz"] + [f"M3_acc_{a}_g" for a in "xyz"]
             + ["M3_mag_x_nT", "M3_mag_y_gauss", "M3_mag_z_µT"])
    table = np.column_stack([sig.time_s[:n], np.degrees(sig.gyr_rad_s[:n]),
                             sig.acc_m_s2[:n] / GRAVITY_M_S2, sig.mag[:n, 0] * 1e3,
                             sig.mag[:n, 1] / 100.0, sig.mag[:n, 2]])
    buf = io.StringIO()
    buf.write("# note: unit variants\n" + ";".join(names) + "\n")
    np.savetxt(buf, table, fmt="%.12g", delimiter=";")
    rec = import_csv(buf.getvalue().encode(), filename="units.csv")
    got = rec.modules["left_shank"]
    assert got.module == "M3" and list(rec.modules) == ["left_shank"]
    np.testing.assert_allclose(got.gyr_rad_s, sig.gyr_rad_s[:n], rtol=1e-10)
    np.testing.assert_allclose(got.acc_m_s2, sig.acc_m_s2[:n], rtol=1e-10)
    np.testing.assert_allclose(got.mag, sig.mag[:n], rtol=1e-10)
    assert rec.metadata["note"] == "unit variants" and rec.config.mag_unit == "µT"
    assert rec.metadata["import_report"]["delimiter"] == ";"


def test_csv_template_is_importable() -> None:
    tpl = csv_template(modules=("M1", "M4"), with_reference=True)
    header = next(x for x in tpl.splitlines() if not x.startswith("#")).split(",")
    assert header[0] == "time_s" and "M4_quat_z" in header and "M2_gyr_x_rad_s" not in header
    assert len(header) == 1 + 2 * 13
    row = ["0"] * len(header)
    for k, name in enumerate(header):
        if name.endswith("acc_z_m_s2"):
            row[k] = "9.81"
        if name.endswith("quat_w"):
            row[k] = "1"
    rows = [",".join([f"{t * 0.005:.3f}", *row[1:]]) for t in range(3)]
    rec = import_csv((tpl + "\n".join(rows) + "\n").encode(), filename="filled.csv")
    assert list(rec.modules) == ["pelvis", "left_foot"]
    assert "comments" in rec.metadata and rec.metadata["import_report"]["warnings"] == []
    bare = csv_template(with_reference=False, with_mag=False).splitlines()[-1]
    assert bare.count(",") == 7 * 6
    assert CSV_SCHEMA["channels"]["gyr"]["units"] == ["deg_s", "rad_s"]


def test_csv_isolated_nan_and_empty_cell_are_invalid_samples() -> None:
    text = recording_to_csv(walk()).splitlines()
    first = next(k for k, x in enumerate(text) if x.startswith("time_s")) + 1
    cells = text[first + 10].split(",")
    cells[1] = "nan"  # M1 gyr x
    cells[5] = ""  # M1 acc y
    text[first + 10] = ",".join(cells)
    rec = import_csv("\n".join(text).encode(), filename="nan.csv")
    s = rec.modules["pelvis"]
    assert not s.gyr_valid[10] and not s.acc_valid[10] and s.gyr_valid.sum() == s.n_samples - 1
    assert any("missing" in w for w in rec.metadata["import_report"]["warnings"])


def test_csv_parse_speed(tmp_path: Path) -> None:
    """~20 MB of seven-module CSV through the C parser; prints MB/s (no assertion on time)."""
    reps = 8
    mods = {}
    for seg, s in walk().modules.items():
        n = s.n_samples * reps
        mods[seg] = ModuleSignals(s.module, seg, np.arange(n) / 200.0,
                                  gyr_rad_s=np.tile(s.gyr_rad_s, (reps, 1)),
                                  acc_m_s2=np.tile(s.acc_m_s2, (reps, 1)),
                                  mag=np.tile(s.mag, (reps, 1)),
                                  ref_quat=np.tile(s.ref_quat, (reps, 1)))
    big = Recording(mods, walk().config, "speed", {})
    t0 = time.perf_counter()
    data = recording_to_csv(big).encode()
    t_write = time.perf_counter() - t0
    p = _write(tmp_path, "big.csv", data)
    t0 = time.perf_counter()
    res = import_file(p, filename="big.csv")
    t_read = time.perf_counter() - t0
    mb = len(data) / 1e6
    print(f"\nCSV {mb:.1f} MB, {res.report['rows']} rows × {res.report['columns']} columns: "
          f"import {t_read:.2f} s = {mb / t_read:.0f} MB/s (np.loadtxt alone "
          f"{res.report['parser_mb_per_s']:.0f} MB/s); write {mb / t_write:.0f} MB/s")
    assert mb > 15 and res.report["rows"] == walk().modules["pelvis"].n_samples * reps


# -------------------------------------------------------------------------------- session

def test_session_round_trip_is_exact(tmp_path: Path) -> None:
    meta = {"session_id": "abc", "subject": "S01", "weights": np.arange(3.0), "t": (1, 2)}
    data = export_session(walk(), meta)
    res = import_file(_write(tmp_path, "abc.gaitdash.zip", data), filename="abc.gaitdash.zip")
    assert res.format == "session"
    assert_same(res.recording, walk())
    assert res.recording.config == walk().config and res.recording.source == walk().source
    assert res.recording.metadata == walk().metadata
    assert res.metadata == {"session_id": "abc", "subject": "S01", "weights": [0.0, 1.0, 2.0],
                            "t": [1, 2]}
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        assert sorted(z.namelist()) == ["manifest.json", "recording.npz"]


def test_session_round_trip_live_recording() -> None:
    """Increments, masks (stale magnetometer, invalid samples) and metadata are kept exactly."""
    live = import_capture(stream("at"), filename="walk.cap")
    rec, meta = import_session(export_session(live, {}))
    assert_same(rec, live)
    assert rec.metadata["import_report"]["file"] == "walk.cap" and meta == {}


# ---------------------------------------------------------------------------------- xsens

@needs_xsens
def test_xsens_walk_with_opensense_mapping() -> None:
    files = sorted(WALK_DIR.iterdir())
    res = import_files(files, [p.name for p in files])
    assert res.format == "xsens"
    rec = res.recording
    assert list(rec.modules) == list(SEGMENTS)
    assert rec.module_map() == {m: s for m, s in MODULE_SEGMENTS.items()}
    assert any("torso_imu" in w for w in res.report["warnings"])
    # the same as the existing importer, keyed by segment instead of OpenSim name
    prefix, mapping = read_opensense_mappings(WALK_DIR / "myIMUMappings.xml")
    direct = load_xsens_recording({OPENSIM_SEGMENTS[name]: WALK_DIR / f"{prefix}_{dev}.txt"
                                   for dev, name in mapping.items() if name in OPENSIM_SEGMENTS})
    for seg, s in rec.modules.items():
        np.testing.assert_array_equal(s.time_s, direct.modules[seg].time_s)
        np.testing.assert_array_equal(s.acc_m_s2, direct.modules[seg].acc_m_s2)
        np.testing.assert_allclose(s.ref_quat, direct.modules[seg].ref_quat)
        assert rec.metadata["modules"][seg]["file"].startswith(prefix)


@needs_xsens
def test_xsens_explicit_mapping_temp_names(tmp_path: Path) -> None:
    """Uploads arrive under temporary names: device ids come from the original names."""
    txt = sorted(WALK_DIR.glob("*.txt"))[:3]
    temps = []
    for k, p in enumerate(txt):
        temps.append(_write(tmp_path, f"upload{k}.tmp", p.read_bytes()))
    devs = [p.stem.rsplit("_", 1)[1] for p in txt]
    res = import_xsens_files(temps, [p.name for p in txt],
                             {devs[0]: "M1", devs[1]: "left_thigh", devs[2]: "tibia_r_imu"})
    assert list(res.recording.modules) == ["pelvis", "left_thigh", "right_shank"]
    assert res.report["mapping_source"] == "argument"
    one = import_file(temps[0], filename=txt[0].name, options={"segment": "right_foot"})
    assert one.format == "xsens" and list(one.recording.modules) == ["right_foot"]


@needs_xsens
@pytest.mark.parametrize("path", REAL_EXPORTS, ids=lambda p: p.name)
def test_every_real_export_through_the_registry(path: Path, tmp_path: Path) -> None:
    """Each real MT Manager export is detected as Xsens and imports as one module."""
    assert detect_format(path.name, path.read_bytes()[:65536]) == "xsens"
    tmp = _write(tmp_path, "upload.tmp", path.read_bytes())
    res = import_file(tmp, filename=path.name, options={"segment": "left_foot", "rate_hz": 100})
    assert res.format == "xsens" and list(res.recording.modules) == ["left_foot"]
    s = res.recording.modules["left_foot"]
    assert s.module == "M4" and s.n_samples >= 3
    assert res.report["sensors"]["left_foot"]["device_id"] == path.stem.rsplit("_", 1)[1]
    assert "upload.tmp" not in str(res.report)


# ------------------------------------------------------------------------------- registry

@pytest.mark.parametrize(("name", "head", "fmt"), [
    ("x.gaitdash.zip", b"PK\x03\x04rest", "session"),
    ("anything.bin", b"\xa5\x5a\x12\x00", "capture"),
    ("api.cap", b"\x7e\x00\x10\x81", "capture"),
    ("walk.csv", b"# gaitdash-csv: 1\ntime_s,M1_gyr_x_rad_s\n", "csv"),
    ("noext", b"\xef\xbb\xbftime_s;M1_gyr_x_rad_s\n", "csv"),
    ("MT_1_00B421AF.txt", b"// Start Time: Unknown\n// Update Rate: 100.0Hz\n", "xsens"),
    ("export", b"PacketCounter\tAcc_X\tAcc_Y\n", "xsens"),
    ("utf16.csv", "time_s,M1\n".encode("utf-16"), "csv"),
    ("junk.csv", bytes(range(256)) * 4, "csv"),
    ("late-start.dat", b"\x13\x37" * 40 + stream("at")[:2000], "capture"),
])
def test_detect_format(name: str, head: bytes, fmt: str) -> None:
    assert detect_format(name, head) == fmt


def test_registry_reports_are_json_and_foreign_options_warn(tmp_path: Path) -> None:
    import json

    p = _write(tmp_path, "walk.csv", recording_to_csv(walk()))
    res = import_file(p, filename="walk.csv", options={"xbee_mode": "at", "max_rows": None})
    json.dumps(res.report, allow_nan=False)
    assert any("do not apply" in w for w in res.report["warnings"])
    assert res.report["n_modules"] == 7 and res.report["file"] == "walk.csv"
    cap = import_file(_write(tmp_path, "w.cap", stream("at")), filename="w.cap")
    json.dumps(cap.report, allow_nan=False)
    with pytest.raises(ImportFormatError, match="unknown import option"):
        import_file(p, filename="walk.csv", options={"colour": "red"})


def test_internal_errors_become_import_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                              ) -> None:
    import app.importers.registry as registry

    def boom(*_: object, **__: object) -> None:
        raise KeyError("surprise")

    monkeypatch.setattr(registry, "import_csv", boom)
    p = _write(tmp_path, "walk.csv", recording_to_csv(replace(walk(), metadata={})))
    with pytest.raises(ImportFormatError, match=r"walk\.csv: could not import \(KeyError"):
        import_file(p, filename="walk.csv")
