"""gaitdash session export (``.gaitdash.zip``): a recording plus its session metadata, exactly.

Why a zip of JSON + npz: the manifest is readable by any tool (and by a person), the arrays are
stored bit-exact as float64/bool (no text rounding), and checksums make a damaged download an
error instead of a silently different analysis. Layout (format version 1)::

    manifest.json      {"format": "gaitdash-session", "format_version": 1,
                        "created_utc", "generator",
                        "metadata":  {...}                 the session metadata (caller's dict)
                        "recording": {"source", "config": SensorConfig fields,
                                      "metadata": Recording.metadata},
                        "module_map": {"M1": "pelvis", ...},
                        "modules": [{"key": "m0", "segment", "module", "n_samples",
                                     "channels": ["time_s", "gyr_rad_s", "gyr_valid", ...]}],
                        "members": {"recording.npz": {"sha256", "size"}}}
    recording.npz      "<key>.<channel>" per module and present channel (absent = None);
                       float64 signals, bool masks; no pickled objects

Metadata is stored as JSON (numpy values become numbers and lists, tuples lists, NaN null).
:func:`import_session` verifies the format name and version, that every member listed is
present with its size and SHA-256, and every array's dtype and shape, before building the
:class:`~fusion.recording.Recording`; failures are :class:`ImportFormatError`. The archive's
members share one uncompressed budget (:data:`~app.importers.limits.
MAX_SESSION_UNCOMPRESSED_BYTES`): their sizes in the central directory are added up before
anything is inflated, and the bytes are counted again as they are inflated, a chunk at a time,
so a directory entry that lies about a size costs no more than the budget.
"""

from __future__ import annotations

import hashlib
import io
import json
import struct
import zipfile
import zlib
from collections.abc import Mapping
from dataclasses import fields
from datetime import UTC, datetime
from typing import Any, Final

import numpy as np

from app.importers.errors import ImportFormatError, to_jsonable
from app.importers.limits import (
    ARCHIVE_READ_CHUNK_BYTES,
    MAX_MODULES,
    MAX_SESSION_UNCOMPRESSED_BYTES,
)
from fusion.recording import ModuleSignals, Recording, SensorConfig

__all__ = ["MANIFEST", "RECORDING_MEMBER", "SESSION_FORMAT", "SESSION_FORMAT_VERSION",
           "export_session", "import_session"]

SESSION_FORMAT: Final = "gaitdash-session"
SESSION_FORMAT_VERSION: Final = 1
MANIFEST: Final = "manifest.json"
RECORDING_MEMBER: Final = "recording.npz"
_SIGNALS: Final = ("gyr_rad_s", "gyr_increment_rad", "acc_m_s2", "vel_increment_m_s", "mag",
                   "ref_quat")
_MASKS: Final = ("gyr_valid", "acc_valid", "mag_valid", "ref_valid")
_CHANNELS: Final = ("time_s", *_SIGNALS, *_MASKS)
_CONFIG_FIELDS: Final = frozenset(f.name for f in fields(SensorConfig))


def _generator() -> str:
    try:
        from importlib.metadata import version

        return f"gaitdash {version('gaitdash')}"
    except Exception:  # not installed as a distribution: the name is enough
        return "gaitdash"


def export_session(recording: Recording, metadata: Mapping[str, Any]) -> bytes:
    """The session export's bytes (see the module docstring)."""
    arrays: dict[str, np.ndarray] = {}
    modules = []
    for k, (seg, sig) in enumerate(recording.modules.items()):
        key = f"m{k}"
        channels = []
        for name in _CHANNELS:
            a = getattr(sig, name)
            if a is None:
                continue
            arrays[f"{key}.{name}"] = np.ascontiguousarray(
                a, dtype=bool if name in _MASKS else np.float64)
            channels.append(name)
        modules.append({"key": key, "segment": seg, "module": sig.module,
                        "n_samples": sig.n_samples, "channels": channels})
    buf = io.BytesIO()
    np.savez(buf, allow_pickle=False, **arrays)
    npz = buf.getvalue()
    manifest = {
        "format": SESSION_FORMAT,
        "format_version": SESSION_FORMAT_VERSION,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "generator": _generator(),
        "metadata": to_jsonable(dict(metadata)),
        "recording": {"source": recording.source, "config": to_jsonable(recording.config),
                      "metadata": to_jsonable(recording.metadata)},
        "module_map": recording.module_map(),
        "modules": modules,
        "members": {RECORDING_MEMBER: {"sha256": hashlib.sha256(npz).hexdigest(),
                                       "size": len(npz)}},
    }
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as z:
        z.writestr(MANIFEST, json.dumps(manifest, indent=2, allow_nan=False,
                                        ensure_ascii=False))
        z.writestr(RECORDING_MEMBER, npz)
    return out.getvalue()


class _Budget:
    """What is left of the archive's uncompressed budget; every inflated byte is taken."""

    def __init__(self, z: zipfile.ZipFile, path: str) -> None:
        declared = sum(i.file_size for i in z.infolist())
        if declared > MAX_SESSION_UNCOMPRESSED_BYTES:
            raise ImportFormatError(f"the archive's members add up to {declared} bytes "
                                    f"uncompressed, over the limit of "
                                    f"{MAX_SESSION_UNCOMPRESSED_BYTES} for a session export",
                                    path=path)
        self.left, self.path = MAX_SESSION_UNCOMPRESSED_BYTES, path

    def take(self, name: str, n: int) -> None:
        self.left -= n
        if self.left < 0:
            raise ImportFormatError(f"member {name!r} inflates past the limit of "
                                    f"{MAX_SESSION_UNCOMPRESSED_BYTES} uncompressed bytes for "
                                    "a session export (its directory entry understates it)",
                                    path=self.path)


def _read_member(z: zipfile.ZipFile, name: str, path: str, budget: _Budget) -> bytes:
    try:
        info = z.getinfo(name)
    except KeyError:
        raise ImportFormatError(f"missing member {name!r}: not a complete gaitdash session "
                                "export", path=path) from None
    out = io.BytesIO()
    try:
        with z.open(info) as f:
            while chunk := f.read(ARCHIVE_READ_CHUNK_BYTES):  # never inflates more at once
                budget.take(name, len(chunk))
                out.write(chunk)
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, NotImplementedError,
            RuntimeError, ValueError, struct.error) as exc:  # shifted offsets: ValueError
        if isinstance(exc, ImportFormatError):
            raise
        raise ImportFormatError(f"member {name!r} is corrupt ({exc})", path=path) from exc
    return out.getvalue()


def _manifest(z: zipfile.ZipFile, path: str, budget: _Budget) -> dict[str, Any]:
    raw = _read_member(z, MANIFEST, path, budget)
    try:
        m = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise ImportFormatError(f"{MANIFEST} is not valid JSON ({exc})", path=path) from exc
    if not isinstance(m, dict):
        raise ImportFormatError(f"{MANIFEST} is not a JSON object", path=path)
    if m.get("format") != SESSION_FORMAT:
        raise ImportFormatError(f"{MANIFEST} names format {m.get('format')!r}, not "
                                f"{SESSION_FORMAT!r}", path=path)
    version = m.get("format_version")
    if version != SESSION_FORMAT_VERSION:
        raise ImportFormatError(f"unknown session format version {version!r} (this gaitdash "
                                f"reads version {SESSION_FORMAT_VERSION}; a newer gaitdash "
                                "wrote it?)", path=path)
    for key, kind in (("members", dict), ("modules", list), ("recording", dict),
                      ("metadata", dict)):
        if not isinstance(m.get(key), kind):
            raise ImportFormatError(f"{MANIFEST}: {key!r} is missing or not a "
                                    f"{kind.__name__}", path=path)
    return m


def _config(d: Any, path: str) -> SensorConfig:
    if not isinstance(d, dict):
        raise ImportFormatError(f"{MANIFEST}: recording.config is not an object", path=path)
    try:
        return SensorConfig(**{k: v for k, v in d.items() if k in _CONFIG_FIELDS})
    except TypeError as exc:
        raise ImportFormatError(f"{MANIFEST}: recording.config: {exc}", path=path) from exc


def _module(entry: Any, npz: Any, path: str) -> tuple[str, ModuleSignals]:
    if not isinstance(entry, dict) or not all(k in entry for k in
                                              ("key", "segment", "module", "n_samples",
                                               "channels")):
        raise ImportFormatError(f"{MANIFEST}: a module entry lacks key/segment/module/"
                                "n_samples/channels", path=path)
    key, seg, n, channels = entry["key"], entry["segment"], entry["n_samples"], \
        entry["channels"]
    if not (isinstance(key, str) and isinstance(seg, str) and isinstance(entry["module"], str)
            and isinstance(n, int) and not isinstance(n, bool) and isinstance(channels, list)):
        raise ImportFormatError(f"{MANIFEST}: a module entry has fields of the wrong type",
                                path=path)
    kw: dict[str, Any] = {}
    for name in channels:
        if not isinstance(name, str) or name not in _CHANNELS:
            raise ImportFormatError(f"{MANIFEST}: module {seg}: unknown channel {name!r}",
                                    path=path)
        member = f"{key}.{name}"
        if member not in npz.files:
            raise ImportFormatError(f"{RECORDING_MEMBER}: array {member!r} is missing",
                                    path=path)
        try:
            a = npz[member]
        except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error,
                struct.error) as exc:
            raise ImportFormatError(f"{RECORDING_MEMBER}: array {member!r} is unreadable "
                                    f"({exc})", path=path) from exc
        want = np.bool_ if name in _MASKS else np.float64
        if a.dtype != want or a.ndim < 1 or a.shape[0] != n:
            raise ImportFormatError(f"{RECORDING_MEMBER}: {member!r} is {a.dtype}{a.shape}, "
                                    f"expected {np.dtype(want)} with {n} rows", path=path)
        kw[name] = a
    if "time_s" not in kw:
        raise ImportFormatError(f"{RECORDING_MEMBER}: module {seg} has no time_s", path=path)
    try:
        return seg, ModuleSignals(module=str(entry["module"]), segment=seg, **kw)
    except ValueError as exc:
        raise ImportFormatError(f"module {seg}: {exc}", path=path) from exc


def import_session(data: bytes, *, filename: str = "<session>"
                   ) -> tuple[Recording, dict[str, Any]]:
    """A session export's recording and session metadata, verified (module docstring)."""
    path = filename
    try:
        z = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, struct.error) as exc:
        raise ImportFormatError(f"not a valid zip archive, corrupt or truncated ({exc})",
                                path=path) from exc
    with z:
        budget = _Budget(z, path)
        m = _manifest(z, path, budget)
        members = m["members"]
        if RECORDING_MEMBER not in members:
            raise ImportFormatError(f"{MANIFEST} does not list {RECORDING_MEMBER!r}", path=path)
        blobs: dict[str, bytes] = {}
        for name, meta in members.items():
            blob = _read_member(z, str(name), path, budget)
            if not isinstance(meta, dict) or "sha256" not in meta:
                raise ImportFormatError(f"{MANIFEST}: no checksum for {name!r}", path=path)
            digest = hashlib.sha256(blob).hexdigest()
            if digest != meta["sha256"] or meta.get("size", len(blob)) != len(blob):
                raise ImportFormatError(f"checksum mismatch for {name!r}: the file was altered "
                                        "or damaged", path=path)
            blobs[str(name)] = blob
    try:
        npz = np.load(io.BytesIO(blobs[RECORDING_MEMBER]), allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, struct.error) as exc:
        raise ImportFormatError(f"{RECORDING_MEMBER} is not a readable npz ({exc})",
                                path=path) from exc
    inner = sum(i.file_size for i in npz.zip.infolist()) if npz.zip is not None else 0
    if inner > MAX_SESSION_UNCOMPRESSED_BYTES:
        npz.close()
        raise ImportFormatError(f"{RECORDING_MEMBER} holds {inner} bytes of arrays, over the "
                                f"limit of {MAX_SESSION_UNCOMPRESSED_BYTES}", path=path)
    if len(m["modules"]) > MAX_MODULES:
        npz.close()
        raise ImportFormatError(f"{len(m['modules'])} modules, more than {MAX_MODULES}",
                                path=path)
    with npz:
        modules = dict(_module(e, npz, path) for e in m["modules"])
    if len(modules) != len(m["modules"]):
        raise ImportFormatError(f"{MANIFEST}: two modules on one segment", path=path)
    rec_meta = m["recording"].get("metadata", {})
    try:
        recording = Recording(modules=modules, config=_config(m["recording"].get("config", {}),
                                                              path),
                              source=str(m["recording"].get("source", "unknown")),
                              metadata=rec_meta if isinstance(rec_meta, dict) else {})
    except ValueError as exc:
        raise ImportFormatError(str(exc), path=path) from exc
    return recording, dict(m["metadata"])
