"""The raw capture file: every byte the serial port delivered, in order, as it arrived.

Why raw: the capture is the evidence. It holds the exact bytes from the port, API framing,
garbage and all, so any later decoder (a fixed one, a stricter one) can re-derive the session;
:func:`decode_capture` does so with the XBee mode recorded beside it and yields exactly the
frames the live decoder produced from the same bytes.

Files
    ``<capture>``       the bytes, append-only (a reopened capture continues at the end).
    ``<capture>.json``  the sidecar (the capture's full name plus ``.json``, e.g.
                        ``walk.cap`` → ``walk.cap.json``): ``format_version``, ``xbee_mode``,
                        ``port``, ``baudrate``, ``started_utc`` (ISO 8601), ``fsync_interval_s``,
                        ``flush_policy`` (this prose in one line), and ``opened_utc``, one entry
                        per time the file was opened for appending.

Flush policy
    The capture is opened **unbuffered** (``buffering=0``): every ``write`` is a ``write(2)``
    that reaches the OS page cache before it returns, so a crash of this process (exception,
    SIGKILL, OOM) loses nothing that was received. ``os.fsync`` runs **at most once per
    ``fsync_interval_s``** (default 1 s) from a small background thread, and only when bytes
    were written since the last sync, so a power cut or kernel crash costs at most the last
    ``fsync_interval_s`` of data, and the serial reader never waits for the disk to sync. The
    sidecar is written once per open (temp file + ``os.replace``, fsynced). ``close`` syncs.

    After a power cut the file may end inside a frame: :func:`decode_capture` decodes
    everything before the truncated last frame and skips (counts) the tail, as the live decoder
    does with any truncated frame.
"""

from __future__ import annotations

import dataclasses
import json
import os
import threading
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Final

from hardware.frames import DataFrame, Frame
from hardware.xbee import Mode, XBeeReceiver

CAPTURE_FORMAT_VERSION: Final = 1
XBEE_MODES: Final[tuple[Mode, ...]] = ("at", "api1", "api2")
FLUSH_POLICY: Final = (
    "unbuffered writes (each chunk reaches the OS page cache as it arrives: a process crash "
    "loses nothing); os.fsync at most every {interval:g} s when dirty, from a background "
    "thread (a power cut loses at most the last {interval:g} s); fsync on close"
)
_READ_CHUNK: Final = 64 * 1024


def sidecar_path(capture_path: str | os.PathLike[str]) -> Path:
    """``walk.cap`` → ``walk.cap.json`` (appended, so two captures never share a sidecar)."""
    p = Path(capture_path)
    return p.with_name(p.name + ".json")


@dataclass(frozen=True)
class CaptureInfo:
    """The sidecar's contents."""

    format_version: int
    xbee_mode: Mode
    port: str
    baudrate: int
    started_utc: str
    fsync_interval_s: float
    flush_policy: str
    opened_utc: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"format_version": self.format_version, "xbee_mode": self.xbee_mode,
                "port": self.port, "baudrate": self.baudrate, "started_utc": self.started_utc,
                "fsync_interval_s": self.fsync_interval_s, "flush_policy": self.flush_policy,
                "opened_utc": list(self.opened_utc)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CaptureInfo:
        return cls(format_version=int(d["format_version"]), xbee_mode=_check_mode(d["xbee_mode"]),
                   port=str(d.get("port", "")), baudrate=int(d.get("baudrate", 0)),
                   started_utc=str(d.get("started_utc", "")),
                   fsync_interval_s=float(d.get("fsync_interval_s", 0.0)),
                   flush_policy=str(d.get("flush_policy", "")),
                   opened_utc=tuple(str(x) for x in d.get("opened_utc", ())))


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def _check_mode(mode: str) -> Mode:
    for m in XBEE_MODES:
        if mode == m:
            return m
    raise ValueError(f"XBee mode must be one of {XBEE_MODES}, got {mode!r}")


def read_capture_info(capture_path: str | os.PathLike[str]) -> CaptureInfo:
    """The sidecar of ``capture_path`` (raises FileNotFoundError / ValueError if unusable)."""
    with open(sidecar_path(capture_path), encoding="utf-8") as f:
        info = CaptureInfo.from_dict(json.load(f))
    if info.format_version != CAPTURE_FORMAT_VERSION:
        raise ValueError(f"capture format version {info.format_version} is not supported "
                         f"(this code reads {CAPTURE_FORMAT_VERSION})")
    _check_mode(info.xbee_mode)
    return info


def _write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class CaptureWriter:
    """Append-only raw capture with the flush policy of the module docstring.

    ``write`` is called by one thread (the serial reader); ``close`` after that thread has
    stopped. The fsync thread only ever calls ``os.fsync`` under a lock that ``close`` takes,
    so it can never sync a closed (or reused) descriptor.
    """

    def __init__(self, path: str | os.PathLike[str], *, mode: Mode, port: str = "",
                 baudrate: int = 115200, fsync_interval_s: float = 1.0) -> None:
        if fsync_interval_s <= 0:
            raise ValueError("fsync_interval_s must be > 0")
        self.path = Path(path)
        self.fsync_interval_s = float(fsync_interval_s)
        now = _utc_now()
        side = sidecar_path(self.path)
        if self.path.exists() and self.path.stat().st_size > 0 and side.exists():
            old = read_capture_info(self.path)
            if old.xbee_mode != mode:
                raise ValueError(f"{self.path} was captured in XBee mode {old.xbee_mode!r}; "
                                 f"appending {mode!r} bytes would make it undecodable")
            info = dataclasses.replace(old, opened_utc=(*old.opened_utc, now))
        else:
            info = CaptureInfo(format_version=CAPTURE_FORMAT_VERSION, xbee_mode=_check_mode(mode),
                               port=port, baudrate=int(baudrate), started_utc=now,
                               fsync_interval_s=self.fsync_interval_s,
                               flush_policy=FLUSH_POLICY.format(interval=self.fsync_interval_s),
                               opened_utc=(now,))
        self.info = info
        self._file = open(self.path, "ab", buffering=0)  # noqa: SIM115 (closed in close())
        _write_json_atomic(side, info.to_dict())
        self._lock = threading.Lock()
        self._closed = False
        self._dirty = False
        self._bytes = 0
        self._syncs = 0
        self._wake = threading.Event()
        self._syncer = threading.Thread(target=self._sync_loop, name="capture-fsync", daemon=True)
        self._syncer.start()

    @property
    def bytes_written(self) -> int:
        return self._bytes

    @property
    def fsyncs(self) -> int:
        return self._syncs

    def write(self, data: bytes) -> None:
        """Append ``data``; returns once all of it is in the OS (raw writes may be partial)."""
        view = memoryview(data)
        while view:
            n = self._file.write(view)
            if n is None:  # only for non-blocking files, which this is not
                continue
            view = view[n:]
            self._bytes += n
        self._dirty = True

    def sync(self) -> None:
        """fsync now if anything was written since the last sync."""
        with self._lock:
            if self._closed or not self._dirty:
                return
            self._dirty = False
            os.fsync(self._file.fileno())
            self._syncs += 1

    def _sync_loop(self) -> None:
        while not self._wake.wait(self.fsync_interval_s):
            try:
                self.sync()
            except OSError:
                # A full or vanished disk: the writer's next write raises and reports it.
                self._dirty = True

    def close(self) -> None:
        if self._closed:
            return
        self._wake.set()
        self._syncer.join(timeout=5.0)
        self.sync()
        with self._lock:
            self._closed = True
            self._file.close()

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def decode_capture(capture_path: str | os.PathLike[str], *, mode: str | None = None,
                   flush: bool = False) -> list[Frame]:
    """Re-decode a capture offline with the XBee mode from its sidecar (or ``mode``).

    The decoder is chunking-invariant (``PROTOCOL.md`` section 6), so feeding the file in large
    blocks yields the same frames, in the same order, as the live path fed chunk by chunk. The
    live decoder never sees an end of stream, so by default neither does this one; ``flush``
    also rescans the bytes behind a truncated last candidate (frames only a false sync hid).
    """
    xmode = _check_mode(mode) if mode is not None else read_capture_info(capture_path).xbee_mode
    rx = XBeeReceiver(xmode)
    frames: list[Frame] = []
    with open(capture_path, "rb") as f:
        while block := f.read(_READ_CHUNK):
            frames.extend(rx.feed(block))
    if flush:
        frames.extend(f for _, f in rx.flush())
    return frames


def first_data_timestamp_us(capture_path: str | os.PathLike[str], *, mode: Mode,
                            max_bytes: int = 16 * 1024) -> int | None:
    """The raw device timestamp (u32 µs) of the capture's first data frame, from its first
    ``max_bytes`` (None: none decoded there yet). A capture begun mid-stream is the case in
    point: its time zero is this frame, whichever bytes before it were cut."""
    try:
        with open(capture_path, "rb") as f:
            head = f.read(max_bytes)
    except OSError:
        return None
    return next((fr.timestamp_us for fr in XBeeReceiver(mode).feed(head)
                 if isinstance(fr, DataFrame)), None)
