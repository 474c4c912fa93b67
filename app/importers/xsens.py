"""Xsens MT Manager text exports (one ``.txt`` per sensor) → :class:`ModuleSignals`.

Format, as written by MT Manager 4.x (2016–2018) and 2019–2022:

- ``//`` header lines, any number (5 in 4.x, 12 from 2019 on). 4.x writes
  ``// Update Rate: 100.0Hz``; 2019+ writes ``// Coordinate system: ENU`` and
  ``//  DeviceId: 00B42D4B`` but no rate (pass ``rate_hz`` then).
- One column-name line, then one row per sample. Delimiter: tab, comma, semicolon or a
  single space (detected from the column-name line); an empty cell or ``NaN`` is a missing
  value. With semicolons, decimal commas (an OS locale MT Manager follows) are accepted.
- Columns used: ``PacketCounter`` (16-bit, wraps at 65536: unwrapped here; the time axis is
  ``counter / rate`` and missing counters are reported as gaps), ``SampleTimeFine`` (10 kHz
  ticks; only to derive a rate the header does not state), ``Acc_X..Z`` (m/s²),
  ``Gyr_X..Z`` (rad/s), ``Mag_X..Z`` (a.u., normalised to the field at the vendor's
  calibration: any consistent unit suits the filter), and the vendor orientation as
  ``Quat_q0..q3`` (scalar first, sensor → earth), ``Mat[i][j]`` (row i, column j of the
  sensor → earth matrix, listed column by column: Mat[1][1], Mat[2][1], Mat[3][1],
  Mat[1][2] …) or ``Roll``/``Pitch``/``Yaw`` (degrees, Xsens' aerospace sequence
  ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``, i.e. paper Eq. 10 / :func:`fusion.rotations.euler_zyx`).
  If several are present: quaternion, then matrix, then Euler.
- Earth frame: 2019+ exports state it (``// Coordinate system: ENU``, the default; ``NWU`` is
  converted, ``NED`` — which also flips the sensor axes — is refused). Older exports do not
  say, and the 4.x files here are NWU (Xsens' legacy x north, y west, z up): their vendor
  heading is 90° from the heading their own accelerometer + magnetometer give in ENU. So
  with ``earth_frame="auto"`` an unstated frame is *detected* from the data when Mag is
  present (vendor heading vs acc/mag heading on quasi-static samples: ≈0° → ENU, ≈+90° →
  NWU) and otherwise assumed ENU with a note. Output is always ENU: q_ENU = Rz(90°) ⊗ q_NWU.

The vendor orientation becomes ``ref_quat`` (reference "Xsens", which fuses a magnetometer).
Errors are :class:`ImportFormatError` (a ``ValueError``) naming file, line and column.
"""

from __future__ import annotations

import io
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.importers.errors import ImportFormatError
from fusion.conventions import GRAVITY_M_S2
from fusion.recording import ModuleSignals, Recording, SensorConfig
from fusion.rotations import (
    FloatArray,
    dcm_to_quat,
    heading_rotation,
    quat_about_z,
    quat_from_acc_mag,
    quat_multiply,
    quat_normalize,
)

__all__ = [
    "CounterGap",
    "ImportFormatError",
    "XsensExport",
    "find_trial_files",
    "load_xsens_recording",
    "read_opensense_mappings",
    "read_xsens",
]

COUNTER_MODULUS = 1 << 16
#: A counter step this large (modulo 2¹⁶) is read as the counter going backwards.
_MAX_FORWARD_STEP = COUNTER_MODULUS // 2
SAMPLE_TIME_FINE_HZ = 10_000.0

_VECTORS = {"acc": "Acc", "gyr": "Gyr", "mag": "Mag"}
_QUAT_COLS = tuple(f"Quat_q{i}" for i in range(4))
#: Matrix columns in the order MT Manager writes them (column by column).
_MAT_COLS = tuple(f"Mat[{i}][{j}]" for j in (1, 2, 3) for i in (1, 2, 3))
_EULER_COLS = ("Roll", "Pitch", "Yaw")
#: Columns MT Manager may write that this importer reads past on purpose.
_IGNORED_COLS = frozenset({
    "SampleTimeFine", "SampleTimeCoarse", "Year", "Month", "Day", "Hour", "Minute", "Second",
    "UTC_Nano", "UTC_Year", "UTC_Month", "UTC_Day", "UTC_Hour", "UTC_Minute", "UTC_Second",
    "UTC_Valid", "StatusWord", "Status", "ClippingFlags", "Temperature", "Pressure", "RSSI",
    "FreeAcc_E", "FreeAcc_N", "FreeAcc_U", "FreeAcc_X", "FreeAcc_Y", "FreeAcc_Z",
    "VelInc_X", "VelInc_Y", "VelInc_Z", "OriInc_q0", "OriInc_q1", "OriInc_q2", "OriInc_q3",
    "Latitude", "Longitude", "Altitude", "Vel_E", "Vel_N", "Vel_U", "Vel_X", "Vel_Y", "Vel_Z",
})
_KNOWN_COLS = frozenset({
    "PacketCounter", *_QUAT_COLS, *_MAT_COLS, *_EULER_COLS, *_IGNORED_COLS,
    *(f"{p}_{a}" for p in _VECTORS.values() for a in "XYZ"),
})
_DEVICE_ID = re.compile(r"_([0-9A-Fa-f]{8})$")
EARTH_FRAMES = ("auto", "ENU", "NWU")
#: Largest distance (deg) of the measured heading offset from 0° / 90° to call the frame.
_FRAME_TOLERANCE_DEG = 25.0


@dataclass(frozen=True)
class CounterGap:
    """Samples missing between two consecutive rows: ``missing`` counters after ``index``."""

    index: int  # row (0-based sample index) before the gap
    counter: int  # unwrapped PacketCounter of that row
    missing: int


@dataclass(frozen=True)
class XsensExport:
    """One imported sensor file: the signals plus what the file said about them."""

    signals: ModuleSignals
    config: SensorConfig
    path: Path
    device_id: str
    rate_hz: float
    rate_source: str  # "header", "SampleTimeFine", "argument"
    packet_counter: np.ndarray | None  # unwrapped, int64, one per row
    gaps: tuple[CounterGap, ...]
    columns: tuple[str, ...]
    orientation_source: str | None  # "Quat", "Mat", "Euler" or None
    header: dict[str, str] = field(default_factory=dict)
    earth_frame: str = "ENU"  # the file's frame (ref_quat is converted to ENU regardless)
    earth_frame_source: str = "header"
    notes: tuple[str, ...] = ()

    @property
    def missing_samples(self) -> int:
        return sum(g.missing for g in self.gaps)

    def metadata(self) -> dict[str, Any]:
        """JSON-able summary for :attr:`Recording.metadata`."""
        return {
            "file": self.path.name,
            "device_id": self.device_id,
            "rate_hz": self.rate_hz,
            "rate_source": self.rate_source,
            "samples": self.signals.n_samples,
            "first_counter": None if self.packet_counter is None else int(self.packet_counter[0]),
            "last_counter": None if self.packet_counter is None else int(self.packet_counter[-1]),
            "gaps": len(self.gaps),
            "missing_samples": self.missing_samples,
            "gap_list": [[g.index, g.counter, g.missing] for g in self.gaps],
            "orientation_source": self.orientation_source,
            "earth_frame": self.earth_frame,
            "earth_frame_source": self.earth_frame_source,
            "columns": list(self.columns),
            "header": dict(self.header),
            "notes": list(self.notes),
        }


# ------------------------------------------------------------------------------- parsing

@dataclass(frozen=True)
class _Table:
    header: dict[str, str]
    columns: tuple[str, ...]
    data: FloatArray  # (N, C)
    first_data_line: int  # 1-based line number of data row 0
    line_numbers: np.ndarray  # 1-based line number of every data row


def _read_text(path: Path) -> str:
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return text.replace("\r\n", "\n").replace("\r", "\n")


def _detect_delimiter(line: str) -> str:
    for d in ("\t", ";", ","):
        if d in line:
            return d
    return " "


def _split(line: str, delim: str | None) -> list[str]:
    """Cells of one row (``None``: any whitespace run); trailing empty cells are kept."""
    return line.split() if delim is None else line.split(delim)


def _cell_count(line: str, delim: str | None, n_names: int) -> int:
    """Cells of a row, not counting empty ones beyond the names (a trailing delimiter)."""
    cells = _split(line, delim)
    while len(cells) > n_names and cells[-1].strip() == "":
        cells.pop()
    return len(cells)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _parse_header_lines(lines: Sequence[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for raw in lines:
        body = raw.lstrip()[2:].strip()
        key, sep, value = body.partition(":")
        if sep and key.strip():
            out.setdefault(key.strip(), value.strip())
    return out


def _first_bad_cell(rows: Sequence[str], delim: str | None, columns: Sequence[str],
                    line_numbers: Sequence[int], path: Path) -> ImportFormatError | None:
    """The precise error for the first malformed row (slow path, only after a failure)."""
    n = len(columns)
    for text, line_no in zip(rows, line_numbers, strict=True):
        cells = _split(text, delim)
        while len(cells) > n and cells[-1].strip() == "":
            cells.pop()
        if len(cells) > n:
            return ImportFormatError(f"more cells than the {n} column names", path=path,
                                     line=line_no)
        if len(cells) != n:
            return ImportFormatError(f"expected {n} cells, found {len(cells)}", path=path,
                                     line=line_no)
        for name, cell in zip(columns, cells, strict=True):
            c = cell.strip()
            if c == "":
                continue
            if not _is_number(c.replace(",", ".") if delim == ";" else c):
                return ImportFormatError(f"non-numeric cell {c!r}", path=path, line=line_no,
                                         column=name)
    return None


def _parse_table(path: Path) -> _Table:
    text = _read_text(path)
    lines = text.split("\n")
    header_lines: list[str] = []
    idx = 0
    while idx < len(lines) and (lines[idx].lstrip().startswith("//") or not lines[idx].strip()):
        if lines[idx].strip():
            header_lines.append(lines[idx])
        idx += 1
    if idx >= len(lines):
        raise ImportFormatError("empty file: no column-name line and no data" if not
                                header_lines else "no column-name line after the // header",
                                path=path)
    head = lines[idx].strip("\n")
    head_line_no = idx + 1
    delim = _detect_delimiter(head)
    names = [c.strip() for c in (head.split() if delim == " " else head.split(delim))]
    while names and names[-1] == "":
        names.pop()
    if all(_is_number(n) or n == "" for n in names):
        raise ImportFormatError("no column-name line (the first non-// line holds numbers)",
                                path=path, line=head_line_no)
    for k, name in enumerate(names):
        if name == "":
            raise ImportFormatError(f"empty column name at position {k + 1}", path=path,
                                    line=head_line_no)
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ImportFormatError(f"duplicate column(s) {dupes}", path=path, line=head_line_no,
                                column=dupes[0])
    unknown = [n for n in names if n not in _KNOWN_COLS]
    if unknown:
        raise ImportFormatError(f"unknown column(s) {unknown}: not an Xsens MT Manager export "
                                "this importer understands", path=path, line=head_line_no,
                                column=unknown[0])
    rows: list[str] = []
    row_lines: list[int] = []
    for k in range(idx + 1, len(lines)):
        s = lines[k]
        if not s.strip() or s.lstrip().startswith("//"):
            continue
        rows.append(s.rstrip(" ") if delim != " " else s)
        row_lines.append(k + 1)
    if not rows:
        raise ImportFormatError("no data rows after the column-name line", path=path,
                                line=head_line_no)
    # A space-delimited file either keeps empty cells as runs of single spaces (MT Manager)
    # or pads columns; fall back to whitespace splitting when single spaces do not fit.
    loadtxt_delim: str | None = delim
    if delim == " " and _cell_count(rows[0], " ", len(names)) != len(names):
        if len(rows[0].split()) != len(names):
            raise ImportFormatError(f"expected {len(names)} cells, found "
                                    f"{_cell_count(rows[0], ' ', len(names))}", path=path,
                                    line=row_lines[0])
        loadtxt_delim = None
    body = "\n".join(rows)
    if loadtxt_delim == ";" and "," in body and "." not in body:
        body = body.replace(",", ".")  # a decimal-comma locale (MT Manager follows the OS)
    if loadtxt_delim is not None:
        d = re.escape(loadtxt_delim)
        pad = "" if loadtxt_delim == " " else "[ ]*"
        body = re.sub(rf"(?m)(?:^|(?<={d})){pad}(?={d}|$)", "nan", body)
    try:
        data = np.loadtxt(io.StringIO(body), delimiter=loadtxt_delim, ndmin=2,
                          usecols=range(len(names)), dtype=np.float64, comments=None)
    except ValueError as exc:
        err = _first_bad_cell(rows, loadtxt_delim, names, row_lines, path)
        raise (err or ImportFormatError(f"malformed row ({exc})", path=path)) from exc
    # Extra cells beyond the names are allowed only when empty (a trailing delimiter).
    if loadtxt_delim is not None:
        wide = [k for k, r in enumerate(rows) if r.count(loadtxt_delim) >= len(names)]
        bad = [k for k in wide if _cell_count(rows[k], loadtxt_delim, len(names)) > len(names)]
        if bad:
            raise ImportFormatError(f"more cells than the {len(names)} column names",
                                    path=path, line=row_lines[bad[0]])
    return _Table(_parse_header_lines(header_lines), tuple(names), data, row_lines[0],
                  np.asarray(row_lines))


# ---------------------------------------------------------------------------- conversions

def unwrap_counter(raw: np.ndarray, *, path: Path | None = None,
                   line_numbers: np.ndarray | None = None) -> np.ndarray:
    """Unwrap a 16-bit PacketCounter into a strictly increasing int64 count.

    A step of 0 or one that is only explained by the counter going backwards (more than
    2¹⁵ forward, modulo 2¹⁶) raises :class:`ImportFormatError`.
    """
    def line(k: int) -> int | None:
        return None if line_numbers is None else int(line_numbers[k])

    bad = np.flatnonzero(~np.isfinite(raw) | (raw < 0) | (raw != np.round(raw)))
    if bad.size:
        k = int(bad[0])
        raise ImportFormatError(f"PacketCounter {raw[k]!r} is not a non-negative integer",
                                path=path, line=line(k), column="PacketCounter")
    c = raw.astype(np.int64)
    if c.size and int(c.max()) >= COUNTER_MODULUS:
        # Already wider than 16 bits (some exports): only require it to increase.
        steps = np.diff(c)
    else:
        steps = np.mod(np.diff(c), COUNTER_MODULUS)
    back = np.flatnonzero((steps <= 0) | (steps > _MAX_FORWARD_STEP))
    if back.size:
        k = int(back[0]) + 1
        raise ImportFormatError(
            f"PacketCounter is not increasing ({int(c[k - 1])} then {int(c[k])})", path=path,
            line=line(k), column="PacketCounter")
    return np.concatenate([c[:1], c[0] + np.cumsum(steps)]) if c.size else c


def euler_xsens_to_quat(roll_deg: np.ndarray, pitch_deg: np.ndarray,
                        yaw_deg: np.ndarray) -> FloatArray:
    """Xsens Euler angles (deg; ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``) → [w, x, y, z]."""
    hr, hp, hy = (np.radians(np.asarray(a, dtype=np.float64)) / 2.0
                  for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hy), \
        np.sin(hy)
    return quat_normalize(np.stack([
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    ], axis=-1))


def _rate_from_header(header: Mapping[str, str]) -> float | None:
    for key, value in header.items():
        if key.lower().replace(" ", "") in ("updaterate", "samplerate", "outputrate"):
            m = re.search(r"([0-9]+(?:\.[0-9]*)?)\s*Hz", value, re.IGNORECASE)
            if m:
                return float(m.group(1))
    return None


def _rate_from_sample_time_fine(stf: np.ndarray, counter: np.ndarray | None) -> float | None:
    ok = np.isfinite(stf)
    if ok.sum() < 3:
        return None
    t = np.mod(np.diff(stf[ok]), 2.0**32)
    steps = np.diff(counter[ok]) if counter is not None else np.ones_like(t)
    per = t / np.where(steps > 0, steps, 1)
    dt = float(np.median(per[per > 0])) if np.any(per > 0) else 0.0
    return SAMPLE_TIME_FINE_HZ / dt if dt > 0 else None


def _orientation(table: _Table, col: dict[str, int], path: Path
                 ) -> tuple[FloatArray | None, str | None]:
    d = table.data
    if all(c in col for c in _QUAT_COLS):
        return d[:, [col[c] for c in _QUAT_COLS]].copy(), "Quat"
    if all(c in col for c in _MAT_COLS):
        r = np.empty((d.shape[0], 3, 3))
        for j in (1, 2, 3):
            for i in (1, 2, 3):
                r[:, i - 1, j - 1] = d[:, col[f"Mat[{i}][{j}]"]]
        ok = np.all(np.isfinite(r), axis=(1, 2))
        q = np.full((d.shape[0], 4), np.nan)
        if np.any(ok):
            q[ok] = dcm_to_quat(r[ok])
        return q, "Mat"
    if all(c in col for c in _EULER_COLS):
        return euler_xsens_to_quat(*(d[:, col[c]] for c in _EULER_COLS)), "Euler"
    for group in (_QUAT_COLS, _MAT_COLS, _EULER_COLS):
        present = [c for c in group if c in col]
        if present:
            missing = [c for c in group if c not in col]
            raise ImportFormatError(f"incomplete orientation columns: {missing} missing",
                                    path=path, column=present[0])
    return None, None


def _vector(table: _Table, col: dict[str, int], prefix: str, path: Path) -> FloatArray | None:
    names = [f"{prefix}_{a}" for a in "XYZ"]
    present = [n for n in names if n in col]
    if not present:
        return None
    if len(present) != 3:
        raise ImportFormatError(f"incomplete {prefix} columns: "
                                f"{[n for n in names if n not in col]} missing",
                                path=path, column=present[0])
    return table.data[:, [col[n] for n in names]].copy()


def _device_id(path: Path, header: Mapping[str, str]) -> str:
    for key in ("DeviceId", "Device ID", "DeviceID"):
        if header.get(key):
            return header[key].strip()
    m = _DEVICE_ID.search(path.stem)
    return m.group(1).upper() if m else path.stem


def heading_offset_deg(ref_quat: FloatArray, acc: FloatArray, mag: FloatArray,
                       gyr: FloatArray | None = None, max_samples: int = 2000) -> float | None:
    """Vendor heading relative to the heading the file's own acc + mag give in ENU (deg).

    Circular median over quasi-static samples (‖acc‖ within 0.5 m/s² of g, ‖gyr‖ < 0.5 rad/s)
    among the first ``max_samples``; None if fewer than 10 qualify. ≈0 for an ENU export,
    ≈+90 for NWU (whose x axis points north).
    """
    n = min(ref_quat.shape[0], max_samples)
    q, a, m = ref_quat[:n], acc[:n], mag[:n]
    ok = np.all(np.isfinite(q), 1) & np.all(np.isfinite(a), 1) & np.all(np.isfinite(m), 1)
    ok &= np.abs(np.linalg.norm(a, axis=1) - GRAVITY_M_S2) < 0.5
    ok &= np.linalg.norm(m, axis=1) > 0.0
    if gyr is not None:
        g = gyr[:n]
        ok &= np.all(np.isfinite(g), 1) & (np.linalg.norm(np.nan_to_num(g), axis=1) < 0.5)
    if ok.sum() < 10:
        return None
    d = heading_rotation(quat_normalize(q[ok]), quat_from_acc_mag(a[ok], m[ok]))
    mean = math.atan2(float(np.mean(np.sin(d))), float(np.mean(np.cos(d))))
    resid = np.angle(np.exp(1j * (d - mean)))
    return math.degrees(float(np.angle(np.exp(1j * (mean + np.median(resid))))))


def _earth_frame(header: Mapping[str, str], requested: str, quat: FloatArray | None,
                 acc: FloatArray | None, mag: FloatArray | None, gyr: FloatArray | None,
                 path: Path) -> tuple[str, str]:
    """The export's earth frame and how it was established."""
    stated = header.get("Coordinate system")
    if stated is not None:
        frame = stated.strip().upper()
        if frame not in ("ENU", "NWU"):
            raise ImportFormatError(f"coordinate system {stated.strip()!r} is not supported "
                                    "(export with ENU, MT Manager's default)", path=path)
        if requested not in ("auto", frame):
            raise ImportFormatError(f"earth_frame={requested!r} contradicts the header's "
                                    f"{frame}", path=path)
        off = None if quat is None or acc is None or mag is None else \
            heading_offset_deg(quat, acc, mag, gyr)
        target = 0.0 if frame == "ENU" else 90.0
        if off is not None and abs((off - target + 180.0) % 360.0 - 180.0) > _FRAME_TOLERANCE_DEG:
            return frame, (f"header (but the vendor heading is {off:+.1f}° from the acc/mag "
                           "heading: check the magnetometer or a heading reset)")
        return frame, "header"
    if requested != "auto":
        return requested, "argument"
    if quat is None:
        return "ENU", "assumed (no orientation columns)"
    if acc is None or mag is None:
        return "ENU", "assumed: no 'Coordinate system' line and no Mag to check it"
    off = heading_offset_deg(quat, acc, mag, gyr)
    if off is None:
        return "ENU", "assumed: no 'Coordinate system' line, too few quasi-static samples"
    for frame, target in (("ENU", 0.0), ("NWU", 90.0)):
        if abs((off - target + 180.0) % 360.0 - 180.0) <= _FRAME_TOLERANCE_DEG:
            return frame, f"detected: vendor heading {off:+.1f}° from the acc/mag heading"
    return "ENU", (f"assumed: vendor heading {off:+.1f}° from the acc/mag heading fits "
                   "neither ENU nor NWU")


# ---------------------------------------------------------------------------- public API

def read_xsens(path: str | Path, *, segment: str | None = None, module: str | None = None,
               rate_hz: float | None = None, earth_frame: str = "auto") -> XsensExport:
    """Import one MT Manager export.

    Args:
        path: the ``.txt`` file.
        segment: the segment it was worn on (default: the device id).
        module: module id for the signals (default: the device id).
        rate_hz: sampling rate for files whose header does not state it (2019+ exports) and
            without a usable ``SampleTimeFine``; a rate in the header takes precedence.
        earth_frame: the vendor orientation's earth frame when the header does not state it:
            ``"auto"`` (detect from Mag, else assume ENU), ``"ENU"`` or ``"NWU"``. The
            returned ``ref_quat`` is always sensor → ENU.

    Raises:
        ImportFormatError: empty file, no column-name line, unknown or incomplete columns,
            a non-numeric cell, a counter that does not increase, no rate to be found.
    """
    path = Path(path)
    if not path.is_file():
        raise ImportFormatError("no such file", path=path)
    table = _parse_table(path)
    col = {name: k for k, name in enumerate(table.columns)}
    notes: list[str] = []
    if earth_frame not in EARTH_FRAMES:
        raise ValueError(f"earth_frame must be one of {EARTH_FRAMES}, got {earth_frame!r}")

    counter = None
    if "PacketCounter" in col:
        counter = unwrap_counter(table.data[:, col["PacketCounter"]], path=path,
                                 line_numbers=table.line_numbers)
    else:
        notes.append("no PacketCounter: samples assumed contiguous")

    rate = _rate_from_header(table.header)
    source = "header"
    if rate is None and "SampleTimeFine" in col:
        rate = _rate_from_sample_time_fine(table.data[:, col["SampleTimeFine"]], counter)
        source = "SampleTimeFine"
    if rate is None and rate_hz is not None:
        rate, source = float(rate_hz), "argument"
    if rate is None or not math.isfinite(rate) or rate <= 0:
        raise ImportFormatError("the file does not state its sampling rate (no 'Update Rate' "
                                "header, no SampleTimeFine): pass rate_hz", path=path)
    if rate_hz is not None and source != "argument" and abs(rate - rate_hz) > 1e-6 * rate:
        notes.append(f"rate_hz={rate_hz:g} ignored: the file says {rate:g} Hz ({source})")

    n = table.data.shape[0]
    ticks = (counter - counter[0]) if counter is not None else np.arange(n, dtype=np.int64)
    gaps: tuple[CounterGap, ...] = ()
    if counter is not None:
        jumps = np.flatnonzero(np.diff(counter) > 1)
        gaps = tuple(CounterGap(int(k), int(counter[k]), int(counter[k + 1] - counter[k] - 1))
                     for k in jumps)
        wraps = int(np.sum(np.diff(table.data[:, col["PacketCounter"]]) < 0))
        if wraps:
            notes.append(f"PacketCounter wrapped {wraps} time(s) at 65536 (unwrapped)")

    acc = _vector(table, col, "Acc", path)
    gyr = _vector(table, col, "Gyr", path)
    mag = _vector(table, col, "Mag", path)
    quat, ori_source = _orientation(table, col, path)
    if acc is None and gyr is None and mag is None and quat is None:
        raise ImportFormatError("no sensor or orientation columns (Acc_*, Gyr_*, Mag_*, "
                                "Quat_*, Mat[i][j], Roll/Pitch/Yaw)", path=path,
                                line=table.first_data_line - 1)
    ref_valid = None
    if quat is not None:
        norm = np.linalg.norm(quat, axis=1)
        ref_valid = np.isfinite(norm) & (np.abs(norm - 1.0) < 0.1)
        quat = np.where(ref_valid[:, None], quat_normalize(np.nan_to_num(quat)), np.nan)
    if gyr is None:
        notes.append("no gyroscope columns: vendor orientation / accelerometer only")
    frame, frame_source = _earth_frame(table.header, earth_frame, quat, acc, mag, gyr, path)
    if quat is not None and frame == "NWU":
        quat = quat_normalize(quat_multiply(quat_about_z(np.pi / 2), quat))
    if frame_source.startswith("assumed"):
        notes.append(f"earth frame ENU {frame_source}")
    elif frame_source.startswith("header (but"):
        notes.append(f"earth frame {frame} from the {frame_source}")

    device = _device_id(path, table.header)
    seg = segment or device
    signals = ModuleSignals(module=module or device, segment=seg, time_s=ticks / rate,
                            gyr_rad_s=gyr, acc_m_s2=acc, mag=mag, ref_quat=quat,
                            ref_valid=ref_valid)
    config = SensorConfig(sample_rate_hz=rate, mag_unit="a.u.", reference_name="Xsens",
                          reference_has_magnetometer=True)
    return XsensExport(signals=signals, config=config, path=path, device_id=device,
                       rate_hz=rate, rate_source=source, packet_counter=counter, gaps=gaps,
                       columns=table.columns, orientation_source=ori_source,
                       header=table.header, notes=tuple(notes), earth_frame=frame,
                       earth_frame_source=frame_source)


def _common_counter_axis(counters: Mapping[str, np.ndarray | None]) -> dict[str, np.ndarray]:
    """Unwrapped counters of several files rebased onto one axis.

    Each file is unwrapped from its own first row, so a file that started just after a wrap
    would look 65536 counts early. The files' first counters are compared on the 16-bit circle
    (a start within ±2¹⁵ counts of the first file's) and shifted to match.
    """
    items = [(k, c) for k, c in counters.items() if c is not None]
    ref = int(items[0][1][0])
    out = {}
    for k, c in items:
        start = int(c[0])
        if ref < COUNTER_MODULUS and start < COUNTER_MODULUS:
            delta = (start - ref + _MAX_FORWARD_STEP) % COUNTER_MODULUS - _MAX_FORWARD_STEP
            out[k] = c - start + ref + delta
        else:
            out[k] = c
    return out


def _reindex(sig: ModuleSignals, counter: np.ndarray, grid: np.ndarray,
             time_s: FloatArray) -> ModuleSignals:
    """``sig`` on the counter ``grid``: rows of missing counters are NaN and invalid."""
    pos = np.searchsorted(counter, grid)
    pos = np.clip(pos, 0, counter.size - 1)
    hit = counter[pos] == grid

    def take(a: np.ndarray | None, fill: Any) -> np.ndarray | None:
        if a is None:
            return None
        out = np.full((grid.size, *a.shape[1:]), fill, dtype=a.dtype)
        out[hit] = a[pos[hit]]
        return out

    kw: dict[str, Any] = {"time_s": time_s}
    for name in ("gyr_rad_s", "gyr_increment_rad", "acc_m_s2", "vel_increment_m_s", "mag",
                 "ref_quat"):
        kw[name] = take(getattr(sig, name), np.nan)
    for name in ("gyr_valid", "acc_valid", "mag_valid", "ref_valid"):
        kw[name] = take(getattr(sig, name), False)
    return replace(sig, **kw)


def load_xsens_recording(files: Mapping[str, str | Path], *, rate_hz: float | None = None,
                         earth_frame: str = "auto", modules: Mapping[str, str] | None = None,
                         source: str = "xsens") -> Recording:
    """Several exports (segment → file) on one time base, aligned on PacketCounter.

    The common span is the overlap of all counter ranges; within it, a counter missing from
    a file becomes a NaN row with its masks False, so every module shares ``time_s`` (time 0
    at the first common counter). Per-file metadata (gaps, rate, header) is kept under
    ``metadata["modules"][segment]``.

    Raises:
        ImportFormatError: a file fails to import, lacks a PacketCounter, the rates differ,
            or the counter ranges do not overlap.
    """
    if not files:
        raise ValueError("no files given")
    exports = {seg: read_xsens(p, segment=seg, module=(modules or {}).get(seg),
                               rate_hz=rate_hz, earth_frame=earth_frame)
               for seg, p in files.items()}
    for ex in exports.values():
        if ex.packet_counter is None:
            raise ImportFormatError("cannot align without a PacketCounter column",
                                    path=ex.path, column="PacketCounter")
    rates = {ex.rate_hz for ex in exports.values()}
    if max(rates) - min(rates) > 1e-6 * max(rates):
        raise ImportFormatError(f"the files have different rates {sorted(rates)} Hz",
                                path=next(iter(exports.values())).path)
    rate = max(rates)
    counters = _common_counter_axis({seg: ex.packet_counter for seg, ex in exports.items()})
    first = max(int(c[0]) for c in counters.values())
    last = min(int(c[-1]) for c in counters.values())
    if last < first:
        spans = "; ".join(f"{exports[seg].path.name} {int(c[0])}..{int(c[-1])}"
                          for seg, c in counters.items())
        raise ImportFormatError(f"PacketCounter ranges do not overlap (common span would be "
                                f"{first}..{last}; {spans}): these files are not of one "
                                "recording — leave out the others",
                                path=next(iter(exports.values())).path, column="PacketCounter")
    grid = np.arange(first, last + 1, dtype=np.int64)
    time_s = (grid - first) / rate
    out: dict[str, ModuleSignals] = {}
    meta: dict[str, Any] = {}
    for seg, ex in exports.items():
        c = counters[seg]
        out[seg] = _reindex(ex.signals, c, grid, time_s)
        m = ex.metadata()
        m["rows_before_common_span"] = int(np.sum(c < first))
        m["rows_after_common_span"] = int(np.sum(c > last))
        m["missing_in_common_span"] = int(grid.size - np.isin(grid, c).sum())
        meta[seg] = m
    config = replace(next(iter(exports.values())).config, sample_rate_hz=rate)
    return Recording(modules=out, config=config, source=source,
                     metadata={"modules": meta, "common_counter_span": [first, last],
                               "samples": int(grid.size)})


def find_trial_files(directory: str | Path, prefix: str) -> dict[str, Path]:
    """Device id → file for the exports ``<prefix>_<DEVICEID>.txt`` of one trial."""
    out: dict[str, Path] = {}
    for p in sorted(Path(directory).glob(f"{prefix}_*.txt")):
        m = _DEVICE_ID.search(p.stem)
        if m and p.stem[: m.start()] == prefix:
            out[m.group(1).upper()] = p
    return out


def read_opensense_mappings(xml_path: str | Path) -> tuple[str, dict[str, str]]:
    """OpenSense ``XsensDataReaderSettings`` XML → ``(trial_prefix, {device id: model name})``.

    Model names are OpenSim frame names such as ``pelvis_imu`` or ``femur_r_imu``.
    """
    path = Path(xml_path)
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise ImportFormatError(f"not a readable XML mapping ({exc})", path=path) from exc
    settings = root.find(".//XsensDataReaderSettings")
    if settings is None:
        raise ImportFormatError("no XsensDataReaderSettings element", path=path)
    prefix = (settings.findtext("trial_prefix") or "").strip()
    mapping: dict[str, str] = {}
    for sensor in settings.iter("ExperimentalSensor"):
        device = (sensor.get("name") or "").strip().lstrip("_").upper()
        name = (sensor.findtext("name_in_model") or "").strip()
        if device and name:
            mapping[device] = name
    return prefix, mapping
