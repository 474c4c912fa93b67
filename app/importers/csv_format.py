"""gaitdash CSV: one row per sample, one column per channel axis, units in the column names.

Why this schema: spreadsheets and lab scripts can write it without a library, the names say
the units (so nobody guesses whether a gyro is in °/s), and :func:`recording_to_csv` writes
it back out losslessly enough (9 significant digits) for the server's CSV export.

Layout (UTF-8 or ASCII; Latin-1 is read with a warning)::

    # gaitdash-csv: 1                         optional metadata lines, only above the header
    # source: lab-bench-3                     "# key: value"; other "#" lines are comments
    # config.sample_rate_hz: 200
    time_s,M1_gyr_x_rad_s,M1_gyr_y_rad_s,M1_gyr_z_rad_s,M1_acc_x_m_s2,…,M1_quat_z,M2_gyr_x_rad_s,…
    0.000000,0.0123,-0.0042,…

- **Delimiter** ``,`` (or ``;`` or tab, detected from the header line); decimal point only;
  no quotes around numbers (quotes around header names are stripped); no trailing delimiter.
- **First column** ``time_s``: seconds, finite, strictly increasing (shared by all modules).
- **Module columns** ``M<n>_<channel>_<axis>_<unit>``, n = 1 … 7 (the suit's modules, keyed
  by segment as in :data:`fusion.conventions.MODULE_SEGMENTS`, or by a ``# segments:
  M1=pelvis, …`` line). Names are case-insensitive, ``µT`` may be written ``uT``. Channels:

  ==========  ====  ===========================================  =====================
  channel     axes  units accepted (→ stored as)                 meaning
  ==========  ====  ===========================================  =====================
  ``gyr``     xyz   ``rad_s``, ``deg_s`` (→ rad/s)                angular rate
  ``acc``     xyz   ``m_s2``, ``g`` (×9.80665 → m/s²)             specific force
  ``dtheta``  xyz   ``rad``, ``deg`` (→ rad)                      orientation increment
  ``dv``      xyz   ``m_s`` (→ m/s)                               velocity increment
  ``mag``     xyz   ``uT``, ``nT``, ``mG``, ``gauss`` (→ µT), or   magnetic field
                    ``au`` (any consistent unit, kept as is)
  ``quat``    wxyz  none (``M1_quat_w`` …)                        reference orientation,
                                                                  sensor → earth (ENU)
  ==========  ====  ===========================================  =====================

  Every module needs a gyroscope (``gyr`` *or* ``dtheta``) and an accelerometer (``acc``
  *or* ``dv``), all three axes; ``mag`` and ``quat`` are optional. Increments are integrated
  over the interval that ends at the row's time (as LIVE frames carry them). ``mag`` in
  ``au`` cannot be mixed with physical units in one file.
- **Other columns.** A column that starts like a module column (``M<digits>_``) but does not
  fit the pattern is an **error** (a typo would silently drop a channel); any other column
  (an event marker, a frame number) is **ignored with a warning** in the report.
- **Missing values**: an empty cell or ``nan``. An isolated missing value is an invalid
  sample (the filter bridges it); a run longer than ``max_nan_run_s`` (0.5 s) in a gyroscope
  or accelerometer column is an error naming the column and lines. A reference quaternion
  whose norm is not within 0.1 of 1 is an invalid reference sample.
- **Plausibility**: ``|gyr| > 50 rad/s``, ``|acc| > 50 g``, ``|mag| > 5000 µT`` (the same
  bounds on increments per interval) are errors naming line and column: they are unit or
  column mistakes, not motion.
- **Metadata keys**: ``gaitdash-csv`` (format version, 1), ``source``, ``segments``,
  ``config.<field>`` (a :class:`~fusion.recording.SensorConfig` field, e.g.
  ``config.gyro_range_dps``), anything else goes to ``Recording.metadata`` (values parsed
  as JSON when they are JSON, else kept as text).
- Limits: :data:`~app.importers.limits.MIN_CSV_ROWS` … :data:`~app.importers.limits.MAX_CSV_ROWS`
  data rows.

Parsing is numpy's C parser (``np.loadtxt``, numpy ≥ 1.23) over the whole body; only when it
fails is the offending region re-scanned in Python, to name the exact line and column.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import re
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from app.importers.errors import ImportFormatError, to_jsonable
from app.importers.limits import (
    MAX_ABS_ACC_G,
    MAX_ABS_GYRO_RAD_S,
    MAX_ABS_MAG_UT,
    MAX_CSV_ROWS,
    MAX_MODULES,
    MAX_NAN_RUN_S,
    MIN_CSV_ROWS,
)
from fusion.conventions import GRAVITY_M_S2, MODULE_SEGMENTS, SEGMENT_MODULES, SEGMENTS
from fusion.gaps import find_gaps, gap_counts
from fusion.recording import ModuleSignals, Recording, SensorConfig
from fusion.rotations import FloatArray
from fusion.settings import BRIDGE_MAX_S

__all__ = ["CSV_FORMAT_VERSION", "CSV_SCHEMA", "csv_template", "import_csv",
           "recording_to_csv"]

CSV_FORMAT_VERSION: Final = 1
TIME_COLUMN: Final = "time_s"
_XYZ: Final = ("x", "y", "z")
_WXYZ: Final = ("w", "x", "y", "z")
_MODULE_PREFIX = re.compile(r"^m(\d+)_", re.IGNORECASE)
_COLUMN = re.compile(r"^m(\d+)_([a-z]+)_([a-z])(?:_(.+))?$")
_META = re.compile(r"^#\s*([A-Za-z_][A-Za-z0-9_.\-]*)\s*:\s?(.*)$")
_NUMBER = re.compile(r"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|inf|infinity|nan)",
                     re.IGNORECASE)
_DECIMAL_COMMA = re.compile(r"^[+-]?\d+,\d+$")
_NON_SPACE = re.compile(rb"\S")
_MAX_COMMENTS = 100
_MAX_IGNORED_LISTED = 20


@dataclass(frozen=True)
class _Channel:
    key: str
    field: str  # ModuleSignals attribute
    axes: tuple[str, ...]
    units: Mapping[str, float]  # lower-case suffix → factor to the stored unit
    kind: str  # "gyro", "acc", "mag", "ref"
    limit: float | None  # plausibility bound in stored units (per second for increments)
    stored_unit: str
    increment: bool = False


_CHANNELS: Final[dict[str, _Channel]] = {c.key: c for c in (
    _Channel("gyr", "gyr_rad_s", _XYZ, {"rad_s": 1.0, "deg_s": math.pi / 180.0}, "gyro",
             MAX_ABS_GYRO_RAD_S, "rad/s"),
    _Channel("acc", "acc_m_s2", _XYZ, {"m_s2": 1.0, "g": GRAVITY_M_S2}, "acc",
             MAX_ABS_ACC_G * GRAVITY_M_S2, "m/s²"),
    _Channel("dtheta", "gyr_increment_rad", _XYZ, {"rad": 1.0, "deg": math.pi / 180.0},
             "gyro", MAX_ABS_GYRO_RAD_S, "rad", increment=True),
    _Channel("dv", "vel_increment_m_s", _XYZ, {"m_s": 1.0}, "acc",
             MAX_ABS_ACC_G * GRAVITY_M_S2, "m/s", increment=True),
    _Channel("mag", "mag", _XYZ, {"ut": 1.0, "nt": 1e-3, "mg": 0.1, "gauss": 100.0,
                                  "au": 1.0}, "mag", MAX_ABS_MAG_UT, "µT"),
    _Channel("quat", "ref_quat", _WXYZ, {"": 1.0}, "ref", None, ""),
)}
_ORDER: Final = ("gyr", "dtheta", "acc", "dv", "mag", "quat")
_DEFAULT_UNITS: Final = {"gyr": "rad_s", "acc": "m_s2", "dtheta": "rad", "dv": "m_s",
                         "mag": "uT", "quat": ""}
_UNIT_NAMES: Final = {"ut": "uT", "nt": "nT", "mg": "mG"}
_CONFIG_FIELDS: Final = {f.name: f for f in dataclasses.fields(SensorConfig)}

CSV_SCHEMA: Final[dict[str, Any]] = {
    "format": "gaitdash-csv",
    "version": CSV_FORMAT_VERSION,
    "encoding": "UTF-8 (ASCII is UTF-8; Latin-1 read with a warning)",
    "delimiters": [",", ";", "\t"],
    "decimal_separator": ".",
    "metadata_lines": "'# key: value' above the header; keys: gaitdash-csv, source, "
                      "segments ('M1=pelvis, M2=left_thigh, …'), config.<SensorConfig field>,"
                      " any other key → Recording.metadata",
    "time_column": {"name": TIME_COLUMN, "position": 1, "unit": "s",
                    "rule": "finite, strictly increasing"},
    "module_column_pattern": "M<n>_<channel>_<axis>[_<unit>], n = 1 … 7 (case-insensitive)",
    "modules": dict(MODULE_SEGMENTS),
    "channels": {
        k: {"axes": list(c.axes), "units": sorted(u for u in c.units if u) or None,
            "stored_as": c.stored_unit or None, "kind": c.kind,
            "required": c.kind in ("gyro", "acc")}
        for k, c in _CHANNELS.items()},
    "required_per_module": "gyr or dtheta (x, y, z) and acc or dv (x, y, z)",
    "missing_values": "empty cell or nan: an isolated one is an invalid sample; a run longer "
                      f"than {MAX_NAN_RUN_S} s in a gyroscope/accelerometer column is an error",
    "plausibility": {"gyro_rad_s": MAX_ABS_GYRO_RAD_S, "acc_g": MAX_ABS_ACC_G,
                     "mag_uT": MAX_ABS_MAG_UT},
    "unknown_columns": "M<digits>_… names that do not fit the pattern: error; other names: "
                       "ignored with a warning",
    "rows": {"min": MIN_CSV_ROWS, "max": MAX_CSV_ROWS},
}


# --------------------------------------------------------------------------- text layer

def _check_text(data: bytes, path: str) -> None:
    """Refuse UTF-16/32 and binary data (the text itself is decoded per header line; the body
    stays bytes for the C parser)."""
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise ImportFormatError("UTF-16/UTF-32 text (byte-order mark): save the CSV as UTF-8",
                                path=path)
    head = data[:4096]
    nul = head.find(b"\x00")
    if nul >= 0:
        chars = head[0::2] if nul % 2 else head[1::2]  # the half without the zeros
        if len(head) >= 4 and head.count(b"\x00") >= len(head) // 2 - 1 and all(
                32 <= c < 127 or c in (9, 10, 13) for c in chars[:64]):
            raise ImportFormatError("UTF-16 text (every other byte is 0): save the CSV as "
                                    "UTF-8", path=path)
        raise ImportFormatError(f"not a text file: binary data (a 0 byte at offset {nul})",
                                path=path)
    controls = sum(1 for c in head if c < 32 and c not in (9, 10, 13))
    if controls > max(2, len(head) // 100):
        raise ImportFormatError(f"not a text file: binary data ({controls} control bytes in "
                                f"the first {len(head)})", path=path)
    nul = data.find(b"\x00")
    if nul >= 0:
        raise ImportFormatError(f"not a text file: a 0 byte at offset {nul}", path=path,
                                line=data.count(b"\n", 0, nul) + 1)


def _line_text(raw: bytes, line_no: int, warnings: list[str]) -> str:
    try:
        return raw.decode("utf-8").rstrip("\r")
    except UnicodeDecodeError:
        warnings.append(f"line {line_no} is not UTF-8: read as Latin-1")
        return raw.decode("latin-1").rstrip("\r")


@dataclass(frozen=True)
class _Column:
    index: int  # 0-based position in the file
    name: str
    module: int  # 1-based
    channel: _Channel
    axis: str
    unit: str  # lower-case suffix
    factor: float


@dataclass
class _Header:
    line: int  # 1-based line of the column names
    delimiter: str
    names: list[str]
    meta: dict[str, Any]
    meta_lines: dict[str, int]
    comments: list[str]
    body_start: int  # byte offset of the first body line


def _parse_header(data: bytes, path: str, warnings: list[str]) -> _Header:
    meta: dict[str, Any] = {}
    meta_lines: dict[str, int] = {}
    comments: list[str] = []
    pos = 3 if data.startswith(b"\xef\xbb\xbf") else 0
    line_no = 1
    n = len(data)
    while pos < n:
        end = data.find(b"\n", pos)
        if end < 0:
            end = n
        line = _line_text(data[pos:end], line_no, warnings)
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            break
        if stripped:
            m = _META.match(stripped)
            if m:
                meta[m.group(1)] = m.group(2).strip()
                meta_lines[m.group(1)] = line_no
            elif len(comments) < _MAX_COMMENTS:
                comments.append(stripped.lstrip("#").strip())
        pos, line_no = end + 1, line_no + 1
    else:
        raise ImportFormatError("no header line: the file holds only '#' comment lines",
                                path=path)
    delimiter = next((d for d in (",", ";", "\t") if d in line), ",")
    names = [c.strip().strip("\"'").strip() for c in line.split(delimiter)]
    names = [c.replace("\ufeff", "") for c in names]
    return _Header(line_no, delimiter, names, meta, meta_lines, comments, min(end + 1, n))


def _classify(header: _Header, path: str, warnings: list[str]) -> list[_Column]:
    """The module columns; raises on a malformed, duplicate or missing column."""
    names, line = header.names, header.line

    def err(msg: str, k: int | None = None) -> ImportFormatError:
        return ImportFormatError(msg, path=path, line=line,
                                 column=None if k is None else names[k],
                                 column_number=None if k is None else k + 1)

    if names[0].lower() != TIME_COLUMN:
        where = (f"; 'time_s' is column {[n.lower() for n in names].index(TIME_COLUMN) + 1}"
                 if TIME_COLUMN in (n.lower() for n in names) else "")
        raise err(f"the first column must be 'time_s' (seconds), found {names[0]!r}{where}", 0)
    seen: dict[str, int] = {}
    for k, name in enumerate(names):
        if not name:
            raise err(f"empty column name (position {k + 1}; a trailing delimiter?)", k)
        if name.lower() in seen:
            raise err(f"duplicate column {name!r} (columns {seen[name.lower()] + 1} and "
                      f"{k + 1})", k)
        seen[name.lower()] = k
    columns: list[_Column] = []
    ignored: list[str] = []
    axes_seen: dict[tuple[int, str, str], int] = {}
    for k, name in enumerate(names[1:], start=1):
        low = name.lower().replace("µ", "u").replace("μ", "u")
        if not _MODULE_PREFIX.match(low):
            ignored.append(name)
            continue
        m = _COLUMN.match(low)
        if m is None:
            raise err(f"column {name!r} does not fit M<n>_<channel>_<axis>_<unit> "
                      "(e.g. M1_gyr_x_rad_s)", k)
        module, chan_key, axis, unit = int(m.group(1)), m.group(2), m.group(3), m.group(4) or ""
        if not 1 <= module <= MAX_MODULES:
            raise err(f"module id 'M{module}' is not one of M1…M{MAX_MODULES} (the suit has "
                      f"{MAX_MODULES} modules)", k)
        chan = _CHANNELS.get(chan_key)
        if chan is None:
            raise err(f"unknown channel {chan_key!r} in {name!r} (channels: "
                      f"{', '.join(_ORDER)})", k)
        if axis not in chan.axes:
            raise err(f"unknown axis {axis!r} for {chan_key} (axes: {', '.join(chan.axes)})", k)
        if unit not in chan.units:
            accepted = ", ".join(u for u in chan.units if u)
            if not unit:
                raise err(f"{name!r} has no unit suffix (accepted for {chan_key}: "
                          f"{accepted})", k)
            raise err(f"unknown unit {m.group(4)!r} for {chan_key} in {name!r} ("
                      + (f"accepted: {accepted}" if accepted else "it takes no unit") + ")", k)
        akey = (module, chan_key, axis)
        if akey in axes_seen:
            raise err(f"M{module} {chan_key} {axis} is given twice (columns "
                      f"{axes_seen[akey] + 1} and {k + 1})", k)
        axes_seen[akey] = k
        columns.append(_Column(k, name, module, chan, axis, unit, chan.units[unit]))
    if ignored:
        listed = ", ".join(repr(n) for n in ignored[:_MAX_IGNORED_LISTED])
        more = f" and {len(ignored) - _MAX_IGNORED_LISTED} more" if len(ignored) > \
            _MAX_IGNORED_LISTED else ""
        warnings.append(f"ignored {len(ignored)} column(s) that are not module channels: "
                        f"{listed}{more}")
    if not columns:
        raise err("no module columns: expected names like M1_gyr_x_rad_s, M1_acc_x_m_s2 "
                  f"after time_s (found {names[1:][:8]})")
    by_module: dict[int, dict[str, list[_Column]]] = {}
    for c in columns:
        by_module.setdefault(c.module, {}).setdefault(c.channel.key, []).append(c)
    mag_units = {c.unit == "au" for c in columns if c.channel.key == "mag"}
    if len(mag_units) > 1:
        k = next(c.index for c in columns if c.channel.key == "mag" and c.unit == "au")
        raise err("magnetometer columns mix 'au' with physical units: use one or the other", k)
    for module, chans in sorted(by_module.items()):
        for key, cols in chans.items():
            chan = _CHANNELS[key]
            have = {c.axis for c in cols}
            if have != set(chan.axes):
                missing = [f"M{module}_{key}_{a}" + (f"_{_DEFAULT_UNITS[key]}"
                                                       if _DEFAULT_UNITS[key] else "")
                           for a in chan.axes if a not in have]
                raise err(f"M{module}: incomplete {key} columns: missing {', '.join(missing)}",
                          cols[0].index)
        for forms, what in ((("gyr", "dtheta"), "gyroscope"), (("acc", "dv"), "accelerometer")):
            present = [f for f in forms if f in chans]
            first = min(c.index for cs in chans.values() for c in cs)
            if not present:
                raise err(f"M{module}: no {what} columns (need M{module}_{forms[0]}_x/y/z_"
                          f"{_DEFAULT_UNITS[forms[0]]} or M{module}_{forms[1]}_x/y/z_"
                          f"{_DEFAULT_UNITS[forms[1]]})", first)
            if len(present) > 1:
                raise err(f"M{module}: both {forms[0]} and {forms[1]} columns: give the "
                          f"{what} as samples or as increments, not both",
                          chans[forms[1]][0].index)
    return columns


# --------------------------------------------------------------------------- body layer

class _Rows:
    """Row index → file line (the C parser skips blank lines), computed when an error needs
    it."""

    def __init__(self, data: bytes, start: int, first_line: int) -> None:
        self._data = data
        self._start = start
        self._first = first_line
        self._lines: np.ndarray | None = None
        self._clean: bool | None = None

    def line(self, row: int) -> int:
        if self._clean is None:
            d, k = self._data, self._start
            self._clean = d.find(b"\n\n", k) < 0 and d.find(b"\n\r\n", k) < 0 and \
                not d.startswith((b"\n", b"\r\n"), k)
        if self._clean:
            return self._first + row
        if self._lines is None:
            u8 = np.frombuffer(self._data, dtype=np.uint8, offset=self._start)
            nl = np.flatnonzero(u8 == 10)
            starts = np.concatenate([[0], nl + 1])
            ends = np.concatenate([nl, [u8.size]])
            length = ends - starts
            cr_only = (length == 1) & (u8[np.minimum(starts, u8.size - 1)] == 13)
            self._lines = self._first + np.flatnonzero((length > 0) & ~cr_only)
        return int(self._lines[row])


def _loadtxt(data: bytes, start: int, delimiter: str) -> FloatArray:
    # Bytes in (BytesIO shares the buffer, no copy), decoded by numpy chunk by chunk: a str or
    # StringIO of a 100 MB body would cost 4 bytes per character. Latin-1 never fails; a
    # non-ASCII byte is then a non-numeric cell.
    f = io.BytesIO(data)
    f.seek(start)
    out: FloatArray = np.loadtxt(f, delimiter=delimiter, comments=None, dtype=np.float64,
                                 ndmin=2, encoding="latin-1")
    return out


def _repair(body: bytes, delimiter: str) -> bytes:
    """Empty cells → ``nan``; whitespace-only lines → empty (skipped). Line count is kept."""
    d = re.escape(delimiter.encode())
    sp = b"[ ]*" if delimiter == "\t" else b"[ \t]*"
    blank = b"[ \r]*" if delimiter == "\t" else b"[ \t\r]*"
    body = re.sub(rb"(?m)^" + blank + rb"$", b"", body)
    return re.sub(rb"(?m)^" + sp + rb"(?=" + d + rb")|(?<=" + d + rb")" + sp + rb"(?=" + d
                  + rb"|\r?$)", b"nan", body)


def _scan_error(body: bytes, header: _Header, path: str, start_row: int
                ) -> ImportFormatError | None:
    """The first malformed row at or after data row ``start_row`` (Python; error path only)."""
    text = body.decode("latin-1")
    lines = text.split("\n")
    names, delim, n = header.names, header.delimiter, len(header.names)
    last = max((i for i, x in enumerate(lines) if x.strip("\r")), default=-1)
    row = -1
    for i, raw in enumerate(lines):
        line = raw.rstrip("\r")
        if not line:
            continue
        row += 1
        if row < start_row:
            continue
        line_no = header.line + 1 + i
        cells = line.split(delim)
        if len(cells) != n:
            hint = ""
            if i == last and not text.endswith("\n") and len(cells) < n:
                hint = ": the last line is incomplete (the file looks truncated)"
            elif len(cells) > n and cells[-1].strip() in ("", "nan"):
                hint = " (a trailing delimiter?)"
            return ImportFormatError(f"expected {n} cells (as the header), found "
                                     f"{len(cells)}{hint}", path=path, line=line_no)
        for k, cell in enumerate(cells):
            c = cell.strip()
            if c and not _NUMBER.fullmatch(c):
                hint = " (decimal commas are not accepted: use '.')" if \
                    _DECIMAL_COMMA.match(c) else ""
                return ImportFormatError(f"non-numeric cell {c[:40]!r}{hint}", path=path,
                                         line=line_no, column=names[k], column_number=k + 1)
    return None


def _parse_body(data: bytes, header: _Header, path: str) -> tuple[FloatArray, bytes, int]:
    """All rows as floats (C parser) and the bytes they came from (``data`` from the header's
    ``body_start``, or a repaired copy from 0); on failure the first bad row, named exactly.

    Empty cells and whitespace-only lines are not errors but numpy refuses them: only when
    the first failure could be one of those is the body repaired and parsed again.
    """
    start = header.body_start
    try:
        return _loadtxt(data, start, header.delimiter), data, start
    except ValueError as exc:
        m = re.search(r"could not convert string '(.*)' to", str(exc))
        if m is not None and m.group(1).strip():
            raise _locate(data[start:], header, path, exc) from exc
    body = _repair(data[start:], header.delimiter)
    try:
        return _loadtxt(body, 0, header.delimiter), body, 0
    except ValueError as exc:
        raise _locate(body, header, path, exc) from exc


def _locate(body: bytes, header: _Header, path: str, exc: ValueError) -> ImportFormatError:
    """The precise error for numpy's failure: scan from the row it names, then from the top."""
    m = re.search(r"at row (\d+)", str(exc))
    hint = max(0, int(m.group(1)) - 2) if m else 0
    err = _scan_error(body, header, path, hint) or (
        _scan_error(body, header, path, 0) if hint else None)
    return err or ImportFormatError(f"unreadable rows ({exc})", path=path)


def _nan_runs(bad: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) row of every run of True."""
    if not bad.any():
        return []
    d = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def _meta_value(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text


def _config(header: _Header, path: str, warnings: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in header.meta.items():
        if not key.startswith("config."):
            continue
        name = key[len("config."):]
        line = header.meta_lines[key]
        f = _CONFIG_FIELDS.get(name)
        if f is None:
            warnings.append(f"unknown metadata key {key!r} (line {line}) ignored")
            continue
        if value in ("", "None", "null"):
            out[name] = None
        elif name in ("mag_unit", "reference_name"):
            out[name] = value
        elif name == "reference_has_magnetometer":
            if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ImportFormatError(f"{key}: expected true or false, found {value!r}",
                                        path=path, line=line)
            out[name] = value.lower() in ("true", "1", "yes")
        else:
            try:
                number = float(value)
            except ValueError:
                raise ImportFormatError(f"{key}: expected a number, found {value!r}",
                                        path=path, line=line) from None
            if not (math.isfinite(number) and number > 0):
                raise ImportFormatError(f"{key}: expected a positive number, found {value!r}",
                                        path=path, line=line)
            out[name] = number
    return out


def _segments(header: _Header, path: str) -> dict[int, str]:
    out = {int(m[1:]): s for m, s in MODULE_SEGMENTS.items()}
    text = header.meta.get("segments")
    if text is None:
        return out
    line = header.meta_lines["segments"]
    given: dict[int, str] = {}
    for item in filter(None, (x.strip() for x in re.split(r"[,;]", text))):
        mod, sep, seg = (x.strip() for x in item.partition("="))
        m = re.fullmatch(r"[Mm](\d+)", mod)
        if not sep or m is None or not 1 <= int(m.group(1)) <= MAX_MODULES:
            raise ImportFormatError(f"segments: {item!r} is not M<n>=<segment>", path=path,
                                    line=line)
        if seg not in SEGMENTS:
            raise ImportFormatError(f"segments: unknown segment {seg!r} (segments: "
                                    f"{', '.join(SEGMENTS)})", path=path, line=line)
        given[int(m.group(1))] = seg
    out.update(given)
    if len(set(given.values())) != len(given):
        raise ImportFormatError("segments: two modules on one segment", path=path, line=line)
    return out


def import_csv(data: bytes, *, filename: str = "<csv>", max_nan_run_s: float = MAX_NAN_RUN_S,
               max_rows: int = MAX_CSV_ROWS) -> Recording:
    """A gaitdash CSV (schema in the module docstring) → recording; the import report (rows,
    units, invalid samples, warnings, parse speed) is ``metadata["import_report"]``.

    Raises:
        ImportFormatError: naming the file and, where it applies, line and column.
    """
    path = filename
    t_start = time.perf_counter()
    warnings: list[str] = []
    if not data or data.isspace():
        raise ImportFormatError("empty file", path=path)
    _check_text(data, path)
    if b"\r" in data and b"\n" not in data:
        data = data.replace(b"\r", b"\n")  # classic Mac line ends
    header = _parse_header(data, path, warnings)
    version = header.meta.get("gaitdash-csv")
    if version is not None and version.strip() != str(CSV_FORMAT_VERSION):
        raise ImportFormatError(f"unknown gaitdash CSV version {version!r} (this gaitdash "
                                f"reads {CSV_FORMAT_VERSION})", path=path,
                                line=header.meta_lines["gaitdash-csv"])
    columns = _classify(header, path, warnings)
    if _NON_SPACE.search(data, header.body_start) is None:
        raise ImportFormatError("no data rows after the header (header only)", path=path,
                                line=header.line)
    if data.count(b"\n", header.body_start) > max_rows + 1:
        raise ImportFormatError(f"more than {max_rows} data rows (the import limit)", path=path)
    t_parse = time.perf_counter()
    table, body, start = _parse_body(data, header, path)
    t_parse = time.perf_counter() - t_parse
    rows = _Rows(body, start, header.line + 1)
    n, width = table.shape
    if width != len(header.names):
        raise ImportFormatError(f"expected {len(header.names)} cells (as the header), found "
                                f"{width}", path=path, line=rows.line(0))
    if n < MIN_CSV_ROWS:
        raise ImportFormatError(f"too few rows: {n} data row(s), at least {MIN_CSV_ROWS} needed",
                                path=path, line=rows.line(0))
    if n > max_rows:
        raise ImportFormatError(f"{n} data rows exceed the import limit of {max_rows}",
                                path=path)
    t = table[:, 0]
    bad_t = np.flatnonzero(~np.isfinite(t))
    if bad_t.size:
        raise ImportFormatError("time_s is missing or not finite", path=path,
                                line=rows.line(int(bad_t[0])), column=TIME_COLUMN,
                                column_number=1)
    dt = np.diff(t)
    bad_dt = np.flatnonzero(dt <= 0.0)
    if bad_dt.size:
        k = int(bad_dt[0])
        if dt[k] == 0.0:
            msg = (f"duplicate timestamp: time_s {float(t[k + 1]):.9g} repeats the previous "
                   f"row's (line {rows.line(k)})")
        else:
            msg = (f"time_s is not increasing: {float(t[k + 1]):.9g} after "
                   f"{float(t[k]):.9g} (line {rows.line(k)})")
        raise ImportFormatError(msg, path=path, line=rows.line(k + 1), column=TIME_COLUMN,
                                column_number=1)
    median_dt = float(np.median(dt))
    eff_dt = np.minimum(np.concatenate([dt[:1], dt]), median_dt)  # increment intervals
    time_gaps = _time_gaps(t, rows, warnings)

    segments = _segments(header, path)
    by_module: dict[int, dict[str, list[_Column]]] = {}
    for c in columns:
        by_module.setdefault(c.module, {}).setdefault(c.channel.key, []).append(c)
    used = [segments[m] for m in by_module]
    if len(set(used)) != len(used):
        clash = next(s for s in used if used.count(s) > 1)
        raise ImportFormatError(f"two modules on segment {clash!r} (see the segments line)",
                                path=path, line=header.meta_lines.get("segments"))
    modules: dict[str, ModuleSignals] = {}
    module_report: dict[str, Any] = {}
    for module, chans in sorted(by_module.items()):
        kw: dict[str, Any] = {}
        invalid: dict[str, int] = {}
        units: dict[str, str] = {}
        for key in _ORDER:
            cols = chans.get(key)
            if cols is None:
                continue
            chan = _CHANNELS[key]
            cols = sorted(cols, key=lambda c: chan.axes.index(c.axis))
            idx = [c.index for c in cols]
            arr = table[:, idx] * np.array([c.factor for c in cols])
            units[key] = _UNIT_NAMES.get(cols[0].unit, cols[0].unit)
            _check_plausible(arr, chan, cols, eff_dt, rows, path)
            bad = ~np.all(np.isfinite(arr), axis=1)
            if chan.kind in ("gyro", "acc"):
                _check_nan_runs(bad, arr, cols, t, median_dt, max_nan_run_s, rows, path)
            if key == "quat":
                with np.errstate(over="ignore", invalid="ignore"):
                    norm = np.linalg.norm(arr, axis=1)
                ok = np.isfinite(norm) & (np.abs(norm - 1.0) < 0.1)
                arr = np.where(ok[:, None], arr / np.where(ok, norm, 1.0)[:, None], np.nan)
                bad = ~ok
                kw["ref_valid"] = ok
            invalid[chan.kind] = int(bad.sum())
            kw[chan.field] = arr
        seg = segments[module]
        mid = f"M{module}"
        try:
            modules[seg] = ModuleSignals(module=mid, segment=seg, time_s=t, **kw)
        except ValueError as exc:
            raise ImportFormatError(f"{mid}: {exc}", path=path) from exc
        module_report[seg] = {"module": mid, "samples": n, "units": units, "invalid": invalid}
        for kind, count in invalid.items():
            if count and kind in ("gyro", "acc"):
                warnings.append(f"{mid}: {count} {kind} sample(s) missing (invalid samples)")

    cfg_kw = _config(header, path, warnings)
    if "sample_rate_hz" not in cfg_kw and median_dt > 0:
        cfg_kw["sample_rate_hz"] = round(1.0 / median_dt, 6)
    mags = [c for c in columns if c.channel.key == "mag"]
    cfg_kw["mag_unit"] = ("a.u." if mags[0].unit == "au" else "µT") if mags else \
        cfg_kw.get("mag_unit") or "µT"
    try:
        config = SensorConfig(**cfg_kw)
        rec = Recording(modules=modules, config=config,
                        source=str(header.meta.get("source") or "csv"))
    except (TypeError, ValueError) as exc:
        raise ImportFormatError(str(exc), path=path) from exc
    reserved = {"gaitdash-csv", "source", "segments"}
    meta = {k: _meta_value(v) for k, v in header.meta.items()
            if k not in reserved and not k.startswith("config.")}
    if header.comments:
        meta["comments"] = list(header.comments)
    elapsed = time.perf_counter() - t_start
    report = to_jsonable({
        "file": filename,
        "format": "csv",
        "bytes": len(data),
        "rows": n,
        "columns": len(header.names),
        "delimiter": header.delimiter,
        "header_line": header.line,
        "duration_s": float(t[-1] - t[0]),
        "sample_rate_hz": cfg_kw.get("sample_rate_hz"),
        "modules": module_report,
        "time_gaps": time_gaps,
        "warnings": warnings,
        "import_seconds": elapsed,
        "import_mb_per_s": len(data) / 1e6 / elapsed if elapsed > 0 else None,
        "parser_mb_per_s": len(data) / 1e6 / t_parse if t_parse > 0 else None,
    })
    return dataclasses.replace(rec, metadata={**meta, "import_report": report})


def _time_gaps(t: FloatArray, rows: _Rows, warnings: list[str]) -> dict[str, Any]:
    """Timestamps that jump (a radio drop, a pause in the logging): accepted, reported.

    The filter bridges a gap up to ``FilterSettings.gap_bridge_max_s`` and re-initialises
    after a longer one (:mod:`fusion.gaps`); the report lists where (the first 20)."""
    gaps = find_gaps(t, bridge_max_s=BRIDGE_MAX_S)
    listed = [{"line": rows.line(g.index), "start_s": g.start_s, "stop_s": g.stop_s,
               "missing_s": g.missing_s} for g in gaps[:_MAX_IGNORED_LISTED]]
    counts = gap_counts(gaps)
    if gaps:
        longest = max(gaps, key=lambda g: g.missing_s)
        warnings.append(
            f"time_s jumps {len(gaps)} time(s): {counts['gap_missing_s']:.4g} s without data "
            f"in all, the longest {longest.missing_s:.4g} s before line "
            f"{rows.line(longest.index)}; {counts['gaps_reinitialised']} longer than the "
            f"{BRIDGE_MAX_S:g} s the filter bridges (it re-initialises after those)")
    return {**counts, "list": listed}


def _check_plausible(arr: FloatArray, chan: _Channel, cols: Sequence[_Column],
                     eff_dt: FloatArray, rows: _Rows, path: str) -> None:
    """Refuse values no body produces: they are unit or column mistakes."""
    if chan.limit is None or (chan.key == "mag" and cols[0].unit == "au"):
        return
    bound = chan.limit * eff_dt[:, None] if chan.increment else chan.limit
    with np.errstate(invalid="ignore"):
        over = np.abs(arr) > bound
    if not over.any():
        return
    r, k = divmod(int(np.argmax(over)), arr.shape[1])
    c = cols[k]
    value = float(arr[r, k] / c.factor)  # as written in the file
    where = {"path": path, "line": rows.line(r), "column": c.name, "column_number": c.index + 1}
    if not math.isfinite(value):
        raise ImportFormatError(f"non-finite {chan.key} value {value!r}", **where)
    if chan.kind == "acc":
        limit = f"{MAX_ABS_ACC_G:g} g"
    else:
        limit = f"{chan.limit:g} {'rad/s' if chan.increment else chan.stored_unit}"
    per = " (per interval)" if chan.increment else ""
    raise ImportFormatError(f"implausible {chan.key} value {value:g}: |{chan.kind}| beyond "
                            f"{limit}{per}; check the units in the column name", **where)


def _check_nan_runs(bad: np.ndarray, arr: FloatArray, cols: Sequence[_Column], t: FloatArray,
                    median_dt: float, max_nan_run_s: float, rows: _Rows, path: str) -> None:
    for first, last in _nan_runs(bad):
        span = float(t[last] - t[first]) + median_dt
        if span > max_nan_run_s:
            k = int(np.argmax(~np.isfinite(arr[first])))
            c = cols[k]
            raise ImportFormatError(
                f"{last - first + 1} consecutive missing values from line {rows.line(first)} "
                f"to line {rows.line(last)} ({span:.3g} s, more than {max_nan_run_s:g} s) in a "
                f"required channel", path=path, line=rows.line(first), column=c.name,
                column_number=c.index + 1)


# --------------------------------------------------------------------------- writing

def _module_id(seg: str, sig: ModuleSignals) -> int:
    m = re.fullmatch(r"M(\d+)", sig.module)
    if m and 1 <= int(m.group(1)) <= MAX_MODULES:
        return int(m.group(1))
    if seg in SEGMENT_MODULES:
        return int(SEGMENT_MODULES[seg][1:])
    raise ValueError(f"module {sig.module!r} on segment {seg!r} has no suit module id M1…M7")


def _valid_or_nan(a: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    return a if valid is None else np.where(valid[:, None], a, np.nan)


def _meta_lines(recording: Recording) -> Iterable[str]:
    cfg = recording.config.to_dict()
    for k, v in cfg.items():
        if v is not None:
            yield f"# config.{k}: {v}"
    for k, v in recording.metadata.items():
        if k in ("import_report", "comments", "gaitdash-csv", "source", "segments") or \
                not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.\-]*", str(k)) or k.startswith("config."):
            continue
        value = v if isinstance(v, str) else json.dumps(to_jsonable(v), ensure_ascii=False)
        if "\n" not in value and "\r" not in value:
            yield f"# {k}: {value}"


def recording_to_csv(recording: Recording, *, digits: int = 9) -> str:
    """The recording as gaitdash CSV (what :func:`import_csv` reads back).

    Modules are written in module order with their stored units (rad/s, m/s², µT or a.u.,
    increments as ``dtheta``/``dv``); an invalid sample is written as ``nan`` (its masked value
    is not kept). Modules on different time bases share the union of their timestamps
    (rounded to the µs ``time_s`` is written with), ``nan`` where a module has no sample.
    Values keep ``digits`` significant digits; metadata goes into ``#`` lines.
    """
    if not recording.modules:
        raise ValueError("the recording has no modules")
    items = sorted(((_module_id(seg, sig), seg, sig) for seg, sig in recording.modules.items()))
    if len({m for m, _, _ in items}) != len(items):
        raise ValueError("two modules share a module id")
    keys = {seg: np.rint(sig.time_s * 1e6).astype(np.int64) for _, seg, sig in items}
    for seg, k in keys.items():
        if np.any(np.diff(k) <= 0):
            raise ValueError(f"{seg}: timestamps closer than 1 µs cannot be written")
    grid = np.unique(np.concatenate(list(keys.values())))
    mag_au = recording.config.mag_unit not in ("µT", "uT")
    names = [TIME_COLUMN]
    blocks: list[np.ndarray] = [grid[:, None] / 1e6]
    for mid, seg, sig in items:
        pos = np.searchsorted(grid, keys[seg])
        chans: list[tuple[str, np.ndarray | None, np.ndarray | None]] = [
            ("gyr", sig.gyr_rad_s, sig.gyr_valid), ("dtheta", sig.gyr_increment_rad,
                                                     sig.gyr_valid),
            ("acc", sig.acc_m_s2, sig.acc_valid), ("dv", sig.vel_increment_m_s, sig.acc_valid),
            ("mag", sig.mag, sig.mag_valid), ("quat", sig.ref_quat, sig.ref_valid)]
        for key, a, valid in chans:
            if a is None:
                continue
            chan = _CHANNELS[key]
            unit = "au" if key == "mag" and mag_au else _DEFAULT_UNITS[key]
            names += [f"M{mid}_{key}_{ax}" + (f"_{unit}" if unit else "") for ax in chan.axes]
            col = np.full((grid.size, a.shape[1]), np.nan)
            col[pos] = _valid_or_nan(a, valid)
            blocks.append(col)
    table = np.hstack(blocks)
    out = io.StringIO()
    out.write(f"# gaitdash-csv: {CSV_FORMAT_VERSION}\n")
    out.write(f"# source: {recording.source}\n")
    out.write("# segments: " + ", ".join(f"M{m}={seg}" for m, seg, _ in items) + "\n")
    for line in _meta_lines(recording):
        out.write(line + "\n")
    out.write(",".join(names) + "\n")
    np.savetxt(out, table, fmt=["%.6f"] + [f"%.{digits}g"] * (table.shape[1] - 1),
               delimiter=",")
    return out.getvalue()


def csv_template(modules: Sequence[str] = tuple(MODULE_SEGMENTS), with_reference: bool = True,
                 *, with_mag: bool = True) -> str:
    """A CSV with the metadata line, a short guide and the header row, ready to fill."""
    mods: list[int] = []
    for mod in modules:
        mm = re.fullmatch(r"[Mm](\d+)", mod.strip())
        if mm is None or not 1 <= int(mm.group(1)) <= MAX_MODULES:
            raise ValueError(f"module id {mod!r} is not one of M1…M{MAX_MODULES}")
        mods.append(int(mm.group(1)))
    mods = sorted(set(mods))
    names = [TIME_COLUMN]
    for m in mods:
        for key in ("gyr", "acc") + (("mag",) if with_mag else ()) + \
                (("quat",) if with_reference else ()):
            unit = _DEFAULT_UNITS[key]
            names += [f"M{m}_{key}_{ax}" + (f"_{unit}" if unit else "")
                      for ax in _CHANNELS[key].axes]
    guide = [
        f"# gaitdash-csv: {CSV_FORMAT_VERSION}",
        "# One row per sample. time_s in seconds, strictly increasing.",
        "# Units are in the column names; also accepted: gyr in deg_s, acc in g, mag in nT, "
        "mG, gauss or au.",
        "# The modules are " + ", ".join(f"M{m} = {MODULE_SEGMENTS[f'M{m}']}" for m in mods)
        + ".",
        "# mag and quat (reference orientation w x y z, sensor to earth ENU) are optional.",
        "# An empty cell or nan is a missing sample. Delete these guide lines or keep them.",
    ]
    return "\n".join([*guide, ",".join(names)]) + "\n"
