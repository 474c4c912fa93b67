"""One door for uploads: detect a file's format, import it, report what happened.

Why one registry: the server should not know the formats. It hands over a file (or an Xsens
set) and gets an :class:`ImportResult` — the recording, the format's name and a JSON-able
report (warnings, dropped frames, invalid samples) — or an :class:`ImportFormatError` naming
the file, and where it applies the line and column. Nothing else escapes: an unexpected
exception inside an importer is wrapped (its type and message kept) so a bad upload can never
become a 500.

Formats (:data:`FORMATS`), detected by magic first, then by content, then by extension:

============  =====================================================  =====================
format        recognised by                                          importer
============  =====================================================  =====================
``session``   zip magic ``PK\\x03\\x04`` (``.gaitdash.zip``)            :mod:`.session_format`
``capture``   starts with ``A5 5A`` (ASMS sync) or ``7E`` (XBee API),  :mod:`.capture_format`
              or binary whose first bytes hold CRC-valid frames;
              ``.cap``/``.bin``/``.raw``/``.asms``
``csv``       text whose header (after ``#`` lines) starts ``time_s``;  :mod:`.csv_format`
              ``.csv``/``.tsv`` (then the CSV importer says what is
              wrong)
``xsens``     text starting with ``//`` (MT Manager header) or with    :mod:`.xsens_format`
              Xsens column names; ``.txt``
============  =====================================================  =====================

Options (``options=`` dict; ``None`` values are ignored, options of another format are ignored
with a warning, unknown names are an error): capture ``xbee_mode``, ``sidecar`` (dict or JSON
bytes), ``sidecar_filename``, ``radio_source``, ``max_garbage_fraction``; csv
``max_nan_run_s``, ``max_rows``; xsens ``mapping``, ``segment``, ``rate_hz``, ``earth_frame``.
Limits are the constants of :mod:`app.importers.limits`, re-exported here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from app.importers.capture_format import import_capture
from app.importers.csv_format import import_csv
from app.importers.errors import ImportFormatError, to_jsonable
from app.importers.limits import (
    CAPTURE_DETECT_BYTES,
    MAX_ABS_ACC_G,
    MAX_ABS_GYRO_RAD_S,
    MAX_ABS_MAG_UT,
    MAX_CSV_ROWS,
    MAX_FILE_BYTES,
    MAX_GARBAGE_FRACTION,
    MAX_MODULES,
    MAX_NAN_RUN_S,
    MAX_SESSION_UNCOMPRESSED_BYTES,
    MAX_XSENS_FILES,
    MIN_CSV_ROWS,
)
from app.importers.session_format import import_session
from app.importers.xsens_format import import_xsens_upload
from fusion.recording import Recording
from hardware.frames import SYNC
from hardware.xbee import Mode, XBeeReceiver

__all__ = [
    "CAPTURE_DETECT_BYTES",
    "FORMATS",
    "HEAD_BYTES",
    "MAX_ABS_ACC_G",
    "MAX_ABS_GYRO_RAD_S",
    "MAX_ABS_MAG_UT",
    "MAX_CSV_ROWS",
    "MAX_FILE_BYTES",
    "MAX_GARBAGE_FRACTION",
    "MAX_MODULES",
    "MAX_NAN_RUN_S",
    "MAX_SESSION_UNCOMPRESSED_BYTES",
    "MAX_XSENS_FILES",
    "MIN_CSV_ROWS",
    "OPTIONS",
    "ImportResult",
    "detect_format",
    "import_file",
    "import_files",
    "import_xsens_files",
]

FORMATS: Final = ("capture", "csv", "xsens", "session")
#: Bytes of a file :func:`import_file` reads to detect its format.
HEAD_BYTES: Final = 64 * 1024
#: Options each format accepts.
OPTIONS: Final[dict[str, frozenset[str]]] = {
    "capture": frozenset({"xbee_mode", "sidecar", "sidecar_filename", "radio_source",
                          "max_garbage_fraction"}),
    "csv": frozenset({"max_nan_run_s", "max_rows"}),
    "xsens": frozenset({"mapping", "segment", "rate_hz", "earth_frame"}),
    "session": frozenset(),
}
_CAPTURE_EXT: Final = (".cap", ".capture", ".bin", ".raw", ".asms")
_CSV_EXT: Final = (".csv", ".tsv")
_XSENS_COLUMNS: Final = ("PacketCounter", "SampleTimeFine", "Acc_X", "Gyr_X", "Quat_q0",
                         "Mat[1][1]", "Roll")


@dataclass(frozen=True)
class ImportResult:
    """What an import produced. ``report`` is JSON-able (it is stored with the session);
    ``metadata`` is a session export's session metadata (empty for other formats)."""

    recording: Recording
    format: str
    report: dict[str, Any]
    metadata: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------------------- detection

def _ext(filename: str) -> str:
    name = filename.lower()
    return ".gaitdash.zip" if name.endswith(".gaitdash.zip") else Path(name).suffix


def _head_text(head: bytes) -> str | None:
    """The head as text for sniffing, or None if it is binary (UTF-16 is text here: the CSV
    importer then names the encoding)."""
    if head.startswith((b"\xff\xfe", b"\xfe\xff")):
        return head.decode("utf-16", errors="replace")
    sample = head[:4096]
    if b"\x00" in sample:
        even, odd = sample[0::2], sample[1::2]
        for zeros, chars, enc in ((odd, even, "utf-16-le"), (even, odd, "utf-16-be")):
            if zeros.count(0) >= len(zeros) - 1 and all(32 <= b < 127 or b in (9, 10, 13)
                                                        for b in chars[:256]):
                return head[: len(head) // 2 * 2].decode(enc, errors="replace")
        return None
    controls = sum(1 for b in sample if b < 32 and b not in (9, 10, 13))
    if controls > max(2, len(sample) // 100):
        return None
    return head.decode("utf-8", errors="replace")


def _has_frames(head: bytes) -> bool:
    modes: tuple[Mode, ...] = ("at", "api1", "api2") if 0x7E in head else ("at",)
    for mode in modes:
        rx = XBeeReceiver(mode)
        if rx.feed(head) or rx.flush():
            return True
    return False


def detect_format(filename: str, head: bytes) -> str:
    """The format of a file from its name and first bytes (see the module docstring).

    Raises:
        ImportFormatError: an empty file, or no format fits (``"unknown format …"``).
    """
    if not head:
        raise ImportFormatError("empty file", path=filename)
    if head.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        return "session"
    if head.startswith(SYNC) or head[:1] == b"\x7e":
        return "capture"
    ext = _ext(filename)
    text = _head_text(head)
    if text is not None:
        lines = [x.strip() for x in text.lstrip("\ufeff").splitlines() if x.strip()]
        first = lines[0] if lines else ""
        data = next((x for x in lines if not x.startswith("#")), "")
        if first.startswith("//"):
            return "xsens"
        if data.split(",")[0].split(";")[0].split("\t")[0].strip().strip("\"'").lower() \
                == "time_s":
            return "csv"
        if any(c in first for c in _XSENS_COLUMNS):
            return "xsens"
    elif _has_frames(head):
        return "capture"
    if ext in _CSV_EXT:
        return "csv"
    if ext in _CAPTURE_EXT:
        return "capture"
    if ext in (".zip", ".gaitdash.zip"):
        return "session"
    if ext == ".txt" and text is not None:
        return "xsens"
    kind = "text" if text is not None else "binary data"
    raise ImportFormatError(f"unknown format: {kind} that is not a gaitdash capture or device "
                            "recording (A5 5A frames), CSV (a 'time_s' header), Xsens export "
                            "('//' header) or session export (zip)", path=filename)


# ---------------------------------------------------------------------------- importing

def _options(fmt: str, options: Mapping[str, Any] | None, filename: str,
             warnings: list[str]) -> dict[str, Any]:
    given = {k: v for k, v in (options or {}).items() if v is not None}
    known = frozenset().union(*OPTIONS.values())
    unknown = sorted(set(given) - known)
    if unknown:
        raise ImportFormatError(f"unknown import option(s) {unknown} (accepted: "
                                f"{sorted(known)})", path=filename)
    foreign = sorted(set(given) - OPTIONS[fmt])
    if foreign:
        warnings.append(f"option(s) {foreign} do not apply to a {fmt} file: ignored")
    return {k: v for k, v in given.items() if k in OPTIONS[fmt]}


def _summary(rec: Recording) -> dict[str, Any]:
    mods = {seg: {"module": s.module, "samples": s.n_samples,
                  "duration_s": float(s.time_s[-1] - s.time_s[0])}
            for seg, s in rec.modules.items()}
    return {"n_modules": len(mods), "module_map": rec.module_map(), "module_samples": mods,
            "sample_rate_hz": rec.config.sample_rate_hz, "source": rec.source}


def _result(rec: Recording, fmt: str, filename: str, warnings: list[str],
            metadata: dict[str, Any] | None = None) -> ImportResult:
    if len(rec.modules) > MAX_MODULES:
        raise ImportFormatError(f"{len(rec.modules)} modules, more than {MAX_MODULES}",
                                path=filename)
    report: dict[str, Any] = dict(rec.metadata.get("import_report") or {}) \
        if fmt != "session" else {
        "file": filename, "format": "session",
        "original_import_report": rec.metadata.get("import_report")}
    report.setdefault("file", filename)
    report["format"] = fmt
    report["warnings"] = [*warnings, *report.get("warnings", [])]
    report.update(_summary(rec))
    return ImportResult(rec, fmt, to_jsonable(report), dict(metadata or {}))


def _guard(filename: str, call: Any) -> Any:
    """Run ``call()``; any exception but ImportFormatError becomes one naming the file."""
    try:
        return call()
    except ImportFormatError:
        raise
    except MemoryError as exc:
        raise ImportFormatError("the file is too large to import", path=filename) from exc
    except Exception as exc:
        raise ImportFormatError(f"could not import ({type(exc).__name__}: {exc})",
                                path=filename) from exc


def import_file(path: str | Path, *, filename: str, fmt: str | None = None,
                options: Mapping[str, Any] | None = None) -> ImportResult:
    """Import one file (capture, device recording, CSV, session export, one Xsens export).

    Args:
        path: the file on disk (any name).
        filename: its original name: detection uses the extension, errors name it.
        fmt: one of :data:`FORMATS`, or None to detect.
        options: per-format options (module docstring).
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(HEAD_BYTES)
    except OSError as exc:
        raise ImportFormatError(f"cannot read the file ({exc.strerror})", path=filename) \
            from exc
    if size > MAX_FILE_BYTES:
        raise ImportFormatError(f"{size} bytes, more than the limit of {MAX_FILE_BYTES}",
                                path=filename)
    if fmt is None:
        fmt = detect_format(filename, head)
    elif fmt not in FORMATS:
        raise ImportFormatError(f"unknown format {fmt!r} (formats: {', '.join(FORMATS)})",
                                path=filename)
    warnings: list[str] = []
    opts = _options(fmt, options, filename, warnings)
    if fmt == "xsens":
        mapping = opts.pop("mapping", None)
        res = import_xsens_files([path], [filename], mapping, options=opts)
        return ImportResult(res.recording, res.format,
                            {**res.report, "warnings": [*warnings, *res.report["warnings"]]})
    if not head:
        raise ImportFormatError("empty file", path=filename)

    def run() -> ImportResult:
        data = path.read_bytes()
        if fmt == "capture":
            return _result(import_capture(data, filename=filename, **opts), fmt, filename,
                           warnings)
        if fmt == "csv":
            return _result(import_csv(data, filename=filename, **opts), fmt, filename,
                           warnings)
        rec, meta = import_session(data, filename=filename)
        return _result(rec, fmt, filename, warnings, meta)

    result: ImportResult = _guard(filename, run)
    return result


def _is_capture_with_sidecar(paths: Sequence[Path], names: Sequence[str]) -> int | None:
    """Index of the capture when the upload is a capture plus its ``.json`` sidecar."""
    if len(paths) != 2:
        return None
    js = [k for k, n in enumerate(names) if n.lower().endswith(".json")]
    if len(js) != 1:
        return None
    k = 1 - js[0]
    try:
        with open(paths[k], "rb") as f:
            head = f.read(HEAD_BYTES)
        return k if head and detect_format(names[k], head) == "capture" else None
    except (OSError, ImportFormatError):
        return None


def import_files(paths: Sequence[str | Path], names: Sequence[str], *, fmt: str | None = None,
                 options: Mapping[str, Any] | None = None) -> ImportResult:
    """Any upload: one file, a capture with its sidecar JSON, or an Xsens set (``.txt``
    exports plus an optional ``myIMUMappings.xml``)."""
    ps = [Path(p) for p in paths]
    if len(ps) != len(names):
        raise ValueError("paths and names differ in length")
    if not ps:
        raise ImportFormatError("no files in the upload", path="<upload>")
    if len(ps) == 1 and fmt != "xsens":
        return import_file(ps[0], filename=names[0], fmt=fmt, options=options)
    k = _is_capture_with_sidecar(ps, names) if fmt in (None, "capture") else None
    if k is not None:
        side = 1 - k
        try:
            sidecar = ps[side].read_bytes()
        except OSError as exc:
            raise ImportFormatError(f"cannot read the file ({exc.strerror})",
                                    path=names[side]) from exc
        opts = {**(options or {}), "sidecar": sidecar, "sidecar_filename": names[side]}
        return import_file(ps[k], filename=names[k], fmt="capture", options=opts)
    if fmt not in (None, "xsens"):
        raise ImportFormatError(f"{len(ps)} files: only Xsens exports (or a capture with its "
                                f"sidecar) come as several files, not {fmt}",
                                path=", ".join(names))
    opts = dict(options or {})
    mapping = opts.pop("mapping", None)
    return import_xsens_files(ps, names, mapping, options=opts)


def import_xsens_files(paths: Sequence[str | Path], names: Sequence[str],
                       mapping: Mapping[str, str] | None = None, *,
                       options: Mapping[str, Any] | None = None) -> ImportResult:
    """Xsens exports (one ``.txt`` per sensor, optional ``myIMUMappings.xml``) as one recording;
    ``mapping`` is device id → segment, module id or OpenSim name.

    An upload that is evidently a capture plus its sidecar JSON is imported as that instead.
    """
    ps = [Path(p) for p in paths]
    label = ", ".join(names) or "<xsens>"
    if len(ps) != len(names):
        raise ImportFormatError("paths and names differ in length", path=label)
    if _is_capture_with_sidecar(ps, names) is not None:
        return import_files(ps, names, fmt="capture", options=options)
    warnings: list[str] = []
    opts = _options("xsens", options, label, warnings)
    opts.pop("mapping", None)
    for p, n in zip(ps, names, strict=True):
        try:
            size = p.stat().st_size
        except OSError as exc:
            raise ImportFormatError(f"cannot read the file ({exc.strerror})", path=n) from exc
        if size > MAX_FILE_BYTES:
            raise ImportFormatError(f"{size} bytes, more than the limit of {MAX_FILE_BYTES}",
                                    path=n)
        if size == 0:
            raise ImportFormatError("empty file", path=n)
    rec: Recording = _guard(label, lambda: import_xsens_upload(
        ps, list(names), mapping, **opts))
    return _result(rec, "xsens", label, warnings)

