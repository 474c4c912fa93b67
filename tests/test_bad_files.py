"""A corpus of bad (and two tolerated) files, generated here: every bad one must raise
ImportFormatError — never another exception — naming the upload's own file name (not the
temporary path it was stored under) and, where it applies, line and column."""

from __future__ import annotations

import io
import json
import re
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.importers import ImportFormatError, MappingError
from app.importers.errors import NoFramesError
from app.importers.registry import ImportResult, import_file, import_files
from app.importers.session_format import export_session
from fusion import synthetic
from fusion.recording import Recording
from hardware.device import default_config, device_stream
from hardware.frames import DataFrame, FrameType
from hardware.protocol import encode_frame

Files = list[tuple[str, bytes]]


@cache
def walk() -> Recording:
    return synthetic.walk(0, "clean").recording


@cache
def frames(stream_type: FrameType = FrameType.LIVE) -> tuple[Any, ...]:
    cfg = default_config("at", stream_type=stream_type)
    return tuple(device_stream(walk(), cfg, loop=False))


def stream(stream_type: FrameType = FrameType.LIVE) -> bytes:
    return b"".join(encode_frame(f) for f in frames(stream_type))


def junk(n: int, seed: int = 7) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


# --------------------------------------------------------------------------- CSV builders
# Two modules (gyr + acc): 13 columns; no comment lines, so data row i is on line i + 2.

NAMES = ["time_s"] + [f"M{m}_{c}_{a}_{u}" for m in (1, 2)
                      for c, u in (("gyr", "rad_s"), ("acc", "m_s2")) for a in "xyz"]


def table(n: int = 200) -> np.ndarray:
    cols = [walk().modules["pelvis"].time_s[:n]]
    for seg in ("pelvis", "left_thigh"):
        s = walk().modules[seg]
        cols += [s.gyr_rad_s[:n], s.acc_m_s2[:n]]  # type: ignore[index]
    return np.column_stack(cols)


def lines(t: np.ndarray | None = None) -> list[str]:
    t = table() if t is None else t
    return [",".join([f"{r[0]:.6f}", *(f"{v:.9g}" for v in r[1:])]) for r in t]


def csv(names: list[str] | None = None, rows: list[str] | None = None,
        head: str = "") -> bytes:
    rows = lines() if rows is None else rows
    return (head + ",".join(NAMES if names is None else names) + "\n" + "\n".join(rows)
            + "\n").encode()


def with_cell(line_no: int, col: int, value: str) -> bytes:
    rows = lines()
    cells = rows[line_no - 2].split(",")
    cells[col - 1] = value
    rows[line_no - 2] = ",".join(cells)
    return csv(rows=rows)


def renamed(old: str, new: str) -> list[str]:
    return [new if n == old else n for n in NAMES]


def nan_run(first_line: int, count: int) -> bytes:
    t = table()
    t[first_line - 2:first_line - 2 + count, 1] = np.nan
    return csv(rows=lines(t))


def time_edit(line_no: int, delta_rows: int) -> bytes:
    t = table()
    t[line_no - 2, 0] = t[line_no - 2 + delta_rows, 0]
    return csv(rows=lines(t))


def truncated_csv() -> bytes:
    data = csv()
    return data[: len(data) - 40]  # cut inside the last row, no final newline


def ragged() -> bytes:
    rows = lines()
    rows[40] = rows[40].rsplit(",", 1)[0]
    return csv(rows=rows)


def crlf_blank_lines() -> bytes:
    """CRLF line ends, a blank and a whitespace-only line: line numbers still count them."""
    rows = lines()
    rows[60] = rows[60].replace(rows[60].split(",")[3], "oops", 1)  # row 60 → line 62 …
    rows[10:10] = ["", "   "]  # … then two more lines above it → line 64
    return (",".join(NAMES) + "\r\n" + "\r\n".join(rows) + "\r\n").encode()


def absurd(col: int, value: float) -> bytes:
    t = table()
    t[28, col - 1] = value
    return csv(rows=lines(t))


def acc_in_g(value: float) -> bytes:
    names = [n.replace("acc_z_m_s2", "acc_z_g") for n in NAMES]
    t = table()
    t[:, [6, 12]] /= 9.80665
    t[50, 6] = value
    return csv(names=names, rows=lines(t))


def decimal_comma() -> bytes:
    rows = [r.replace(",", ";") for r in lines()]
    rows[3] = rows[3].replace(".", ",", 2)
    return (";".join(NAMES) + "\n" + "\n".join(rows) + "\n").encode()


def trailing_delimiter() -> bytes:
    return ("\n".join(x + "," for x in [",".join(NAMES), *lines()]) + "\n").encode()


# --------------------------------------------------------------------------- capture builders

def no_config() -> bytes:
    return b"".join(encode_frame(f) for f in frames() if isinstance(f, DataFrame))


def config_only() -> bytes:
    return b"".join(encode_frame(f) for f in frames() if not isinstance(f, DataFrame))


def mostly_garbage() -> bytes:
    return stream()[:20_000] + junk(60_000)


def mixed() -> bytes:
    return stream(FrameType.LIVE)[:30_000] + stream(FrameType.RAW)[:30_000]


def truncated_capture() -> bytes:
    return stream()[:-50]


# --------------------------------------------------------------------------- session builders

@cache
def session() -> bytes:
    return export_session(walk(), {"session_id": "s1"})


def members() -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(session())) as z:
        return {n: z.read(n) for n in z.namelist()}


def zipped(parts: dict[str, bytes]) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in parts.items():
            z.writestr(name, data)
    return out.getvalue()


def manifest_edit(**changes: Any) -> bytes:
    parts = members()
    m = json.loads(parts["manifest.json"])
    m.update(changes)
    parts["manifest.json"] = json.dumps(m).encode()
    return zipped(parts)


def checksum_mismatch() -> bytes:
    parts = members()
    other = export_session(walk(), {"session_id": "other"})  # same arrays: same npz …
    with zipfile.ZipFile(io.BytesIO(other)) as z:
        npz = bytearray(z.read("recording.npz"))
    npz[-200] ^= 0x01  # … but one byte of the arrays flipped
    parts["recording.npz"] = bytes(npz)
    return zipped(parts)


def flipped_member() -> bytes:
    data = bytearray(session())
    k = data.find(b"recording.npz") + 400  # inside the deflated member
    data[k] ^= 0xFF
    return bytes(data)


# --------------------------------------------------------------------------- Xsens builders

XS_HEADER = "// Start Time: Unknown\n// Update Rate: 100.0Hz\n"
XS_COLS = "PacketCounter\tAcc_X\tAcc_Y\tAcc_Z\tQuat_q0\tQuat_q1\tQuat_q2\tQuat_q3\n"


def xs_rows(counters: list[int]) -> str:
    return "".join(f"{c:05d}\t0.1\t0.2\t9.8\t1\t0\t0\t0\n" for c in counters)


# --------------------------------------------------------------------------- the corpus

@dataclass(frozen=True)
class Case:
    """One file (or upload set) and what its import must say."""

    id: str
    filename: str
    make: Callable[[], bytes | Files]
    match: str | None  # message fragment; None: the file is tolerated (``check`` inspects)
    line: int | None = None
    column: str | None = None
    column_number: int | None = None
    options: dict[str, Any] = field(default_factory=dict)
    fmt: str | None = None
    check: Callable[[ImportResult], None] | None = None


def _isolated_nan_ok(res: ImportResult) -> None:
    s = res.recording.modules["pelvis"]
    assert not s.gyr_valid[98] and int(s.gyr_valid.sum()) == s.n_samples - 1
    assert any("missing" in w for w in res.report["warnings"])


def _truncated_capture_ok(res: ImportResult) -> None:
    rep = res.report
    n_data = sum(isinstance(f, DataFrame) for f in frames())
    assert rep["data_frames"] == n_data - 1  # every complete frame, not the cut one
    assert rep["incomplete_tail_bytes"] > 0 and rep["truncated"] >= 1
    assert any("truncated capture" in w for w in rep["warnings"])


CASES = [
    # --- CSV structure
    Case("csv-wrong-columns", "wrong.csv",
         lambda: csv(names=["t", "gx", "gy", "gz", "ax", "ay", "az"], rows=[
             ",".join(x.split(",")[:7]) for x in lines()]),
         "the first column must be 'time_s'", line=1, column="t", column_number=1),
    Case("csv-no-module-columns", "nomods.csv",
         lambda: csv(names=["time_s", "gx", "gy", "gz"], rows=[
             ",".join(x.split(",")[:4]) for x in lines()]), "no module columns", line=1),
    Case("csv-missing-gyro", "nogyro.csv",
         lambda: csv(names=NAMES[:7] + NAMES[10:], rows=[
             ",".join(c for k, c in enumerate(x.split(",")) if k not in (7, 8, 9))
             for x in lines()]),
         "M2: no gyroscope columns", line=1, column="M2_acc_x_m_s2", column_number=8),
    Case("csv-duplicate-column", "dup.csv", lambda: csv(names=renamed("M2_gyr_x_rad_s",
                                                                      "M1_gyr_x_rad_s")),
         "duplicate column 'M1_gyr_x_rad_s' (columns 2 and 8)", line=1, column_number=8),
    Case("csv-incomplete-axes", "axes.csv", lambda: csv(names=renamed("M1_gyr_z_rad_s",
                                                                      "event")),
         "M1: incomplete gyr columns: missing M1_gyr_z_rad_s", line=1),
    Case("csv-non-numeric-cell", "cells.csv", lambda: with_cell(57, 4, "abc"),
         "non-numeric cell 'abc'", line=57, column="M1_gyr_z_rad_s", column_number=4),
    Case("csv-crlf-blank-lines", "crlf.csv", crlf_blank_lines, "non-numeric cell 'oops'",
         line=64, column="M1_gyr_z_rad_s", column_number=4),
    Case("csv-decimal-comma", "komma.csv", decimal_comma, "decimal commas are not accepted",
         line=5, column_number=1),
    Case("csv-nan-run", "gap.csv", lambda: nan_run(22, 120),
         "120 consecutive missing values from line 22 to line 141 (0.6 s, more than 0.5 s)",
         line=22, column="M1_gyr_x_rad_s", column_number=2),
    Case("csv-isolated-nan-accepted", "onenan.csv", lambda: with_cell(100, 2, "nan"), None,
         check=_isolated_nan_ok),
    Case("csv-time-backwards", "back.csv", lambda: time_edit(32, -3),
         "time_s is not increasing", line=32, column="time_s", column_number=1),
    Case("csv-duplicate-timestamps", "same.csv", lambda: time_edit(31, -1),
         "duplicate timestamp", line=31, column="time_s", column_number=1),
    Case("csv-time-missing", "notime.csv", lambda: with_cell(12, 1, ""),
         "time_s is missing or not finite", line=12, column="time_s"),
    Case("csv-truncated", "cut.csv", truncated_csv, "the file looks truncated", line=201),
    Case("csv-ragged-row", "ragged.csv", ragged, "expected 13 cells (as the header), found 12",
         line=42),
    Case("csv-trailing-delimiter", "trail.csv", trailing_delimiter,
         "empty column name (position 14; a trailing delimiter?)", line=1),
    Case("csv-empty", "empty.csv", lambda: b"", "empty file"),
    Case("csv-blank", "blank.csv", lambda: b"\n  \n\t\n", "empty file"),
    Case("csv-header-only", "header.csv", lambda: csv(rows=[]).rstrip(b"\n"),
         "no data rows after the header", line=1),
    Case("csv-one-row", "one.csv", lambda: csv(rows=lines()[:1]), "too few rows: 1 data row",
         line=2),
    Case("csv-binary-junk", "junk.csv", lambda: junk(5000), "not a text file: binary data"),
    Case("csv-utf16", "excel.csv", lambda: csv().decode().encode("utf-16"), "UTF-16"),
    Case("csv-utf16-no-bom", "excel2.csv", lambda: csv().decode().encode("utf-16-le"),
         "UTF-16 text (every other byte is 0)"),
    Case("csv-gyro-absurd", "huge.csv", lambda: absurd(3, 1e6),
         "implausible gyr value 1e+06: |gyro| beyond 50 rad/s", line=30,
         column="M1_gyr_y_rad_s", column_number=3),
    Case("csv-acc-absurd-g", "hugeg.csv", lambda: acc_in_g(80.0),
         "implausible acc value 80: |acc| beyond 50 g", line=52, column="M1_acc_z_g",
         column_number=7),
    Case("csv-bad-module-id", "m9.csv", lambda: csv(names=renamed("M2_gyr_x_rad_s",
                                                                  "M9_gyr_x_rad_s")),
         "module id 'M9' is not one of M1…M7", line=1, column="M9_gyr_x_rad_s",
         column_number=8),
    Case("csv-too-many-modules", "m8.csv",
         lambda: csv(names=[n.replace("M2_", "M8_") for n in NAMES]),
         "module id 'M8' is not one of M1…M7 (the suit has 7 modules)", line=1),
    Case("csv-unknown-unit", "rpm.csv", lambda: csv(names=renamed("M1_gyr_x_rad_s",
                                                                  "M1_gyr_x_rpm")),
         "unknown unit 'rpm' for gyr", line=1, column="M1_gyr_x_rpm", column_number=2),
    Case("csv-unknown-channel", "gyro.csv", lambda: csv(names=renamed("M1_gyr_x_rad_s",
                                                                      "M1_gyro_x_rad_s")),
         "unknown channel 'gyro'", line=1, column_number=2),
    Case("csv-rates-and-increments", "both.csv",
         lambda: csv(names=[*NAMES, "M1_dtheta_x_rad", "M1_dtheta_y_rad", "M1_dtheta_z_rad"],
                     rows=[x + ",0,0,0" for x in lines()]),
         "M1: both gyr and dtheta columns", line=1),
    Case("csv-unknown-version", "v7.csv", lambda: csv(head="# gaitdash-csv: 7\n"),
         "unknown gaitdash CSV version '7'", line=1),
    Case("csv-bad-config-value", "cfg.csv",
         lambda: csv(head="# source: bench\n# config.sample_rate_hz: fast\n"),
         "config.sample_rate_hz: expected a number, found 'fast'", line=2),
    Case("csv-segment-clash", "seg.csv", lambda: csv(head="# segments: M1=left_thigh\n"),
         "two modules on segment 'left_thigh'", line=1),
    Case("csv-unknown-segment", "seg2.csv", lambda: csv(head="# segments: M1=torso\n"),
         "segments: unknown segment 'torso'", line=1),
    Case("csv-too-many-rows", "long.csv", csv, "more than 100 data rows",
         options={"max_rows": 100}),
    # --- format detection
    Case("unknown-format-text", "notes.dat", lambda: b"hello, world\nthis is not data\n",
         "unknown format: text"),
    Case("unknown-format-binary", "blob.dat", lambda: junk(3000, seed=3),
         "unknown format: binary data"),
    # --- captures
    Case("capture-no-config", "noconf.cap", no_config,
         "no configuration frame: the units of the data are unknown"),
    Case("capture-config-only", "conf.cap", config_only, "no data frames"),
    Case("capture-garbage", "garbage.cap", lambda: junk(20_000, seed=1),
         "no ASMS frames found"),
    Case("capture-mostly-garbage", "noisy.cap", mostly_garbage, "mostly undecodable"),
    Case("capture-truncated-ok", "power-cut.cap", truncated_capture, None,
         check=_truncated_capture_ok),
    Case("capture-mixed-live-raw", "mixed.cap", mixed, "mixes LIVE"),
    Case("capture-empty", "empty.cap", lambda: b"", "empty file", fmt="capture"),
    Case("capture-bad-xbee-mode", "mode.cap", stream, "unknown XBee mode 'zigbee'",
         options={"xbee_mode": "zigbee"}),
    Case("capture-bad-sidecar", "walk.cap",
         lambda: [("walk.cap", stream()), ("walk.cap.json", b"{not json")],
         "sidecar is not valid JSON"),
    # --- session exports
    Case("session-corrupt-zip", "broken.gaitdash.zip", lambda: session()[: len(session()) // 2],
         "not a valid zip archive"),
    Case("session-corrupt-member", "flip.gaitdash.zip", flipped_member, "corrupt"),
    Case("session-missing-manifest", "nomani.gaitdash.zip",
         lambda: zipped({"recording.npz": members()["recording.npz"]}),
         "missing member 'manifest.json'"),
    Case("session-missing-npz", "nonpz.gaitdash.zip",
         lambda: zipped({"manifest.json": members()["manifest.json"]}),
         "missing member 'recording.npz'"),
    Case("session-checksum-mismatch", "tamper.gaitdash.zip", checksum_mismatch,
         "checksum mismatch for 'recording.npz'"),
    Case("session-unknown-version", "future.gaitdash.zip",
         lambda: manifest_edit(format_version=99), "unknown session format version 99"),
    Case("session-foreign-zip", "other.zip", lambda: manifest_edit(format="something-else"),
         "names format 'something-else'"),
    Case("session-bad-manifest-json", "json.gaitdash.zip",
         lambda: zipped({**members(), "manifest.json": b"{oops"}),
         "manifest.json is not valid JSON"),
    # --- Xsens
    Case("xsens-non-numeric", "MT_bad-000_00B40001.txt",
         lambda: [("MT_bad-000_00B40001.txt", (XS_HEADER + XS_COLS + xs_rows([1, 2])
                                               + "3\t0.1\tabc\t9.8\t1\t0\t0\t0\n").encode())],
         "non-numeric cell 'abc'", line=6, column="Acc_Y", options={"segment": "pelvis"}),
    Case("xsens-no-header", "MT_nohead-000_00B40002.txt",
         lambda: [("MT_nohead-000_00B40002.txt", xs_rows([1, 2, 3]).encode())],
         "no column-name line", line=1, options={"mapping": {"00B40002": "pelvis"}},
         fmt="xsens"),
    Case("xsens-no-mapping", "MT_x-000_00B40003.txt",
         lambda: [("MT_x-000_00B40003.txt", (XS_HEADER + XS_COLS + xs_rows([1, 2])).encode()),
                  ("MT_x-000_00B40004.txt", (XS_HEADER + XS_COLS + xs_rows([1, 2])).encode())],
         "no sensor → segment mapping"),
    Case("xsens-bad-mapping-target", "MT_y-000_00B40005.txt",
         lambda: [("MT_y-000_00B40005.txt", (XS_HEADER + XS_COLS + xs_rows([1, 2])).encode())],
         "is not a segment", options={"mapping": {"00B40005": "left_elbow"}}, fmt="xsens"),
]


def test_corpus_is_large_enough() -> None:
    assert len([c for c in CASES if c.match is not None]) >= 25
    assert len({c.id for c in CASES}) == len(CASES)


def _run(case: Case, tmp_path: Path) -> ImportResult:
    made = case.make()
    if isinstance(made, bytes):
        p = tmp_path / "upload-0001.tmp"  # uploads are stored under temporary names
        p.write_bytes(made)
        return import_file(p, filename=case.filename, fmt=case.fmt, options=case.options)
    paths, names = [], []
    for k, (name, data) in enumerate(made):
        p = tmp_path / f"upload-{k:04d}.tmp"
        p.write_bytes(data)
        paths.append(p)
        names.append(name)
    return import_files(paths, names, fmt=case.fmt, options=case.options)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_file(case: Case, tmp_path: Path) -> None:
    if case.match is None:
        result = _run(case, tmp_path)
        assert case.check is not None
        case.check(result)
        json.dumps(result.report, allow_nan=False)
        return
    with pytest.raises(ImportFormatError) as info:
        _run(case, tmp_path)
    err = info.value
    msg = str(err)
    # a wrong mapping is the user's (400); too few frames to decode a file's own (422)
    assert type(err) in (ImportFormatError, MappingError, NoFramesError)
    assert re.search(re.escape(case.match), msg), msg
    assert case.filename in msg and err.file is not None and case.filename in err.file, msg
    assert "upload-0" not in msg, msg  # never the temporary path
    if case.line is not None:
        assert err.line == case.line, msg
    if case.column is not None:
        assert err.column == case.column, msg
    if case.column_number is not None:
        assert err.column_number == case.column_number, msg
    detail = err.to_dict()
    assert detail["file"] == err.file and json.dumps(detail)
