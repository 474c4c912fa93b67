"""The serial link: one reader thread per port, a bounded queue, a raw capture, reconnection.

Why a thread of its own: the UART delivers 11 520 B/s whether or not anyone is ready, and the
OS buffer behind a pty or USB adapter is only some kilobytes deep. The reader thread does
nothing but ``read`` → append to the capture → ``put_nowait``; it never waits on the consumer
(a full queue counts an overflow, the bytes are still in the capture file) and never waits for
the disk to sync (see :mod:`hardware.capture`). Decoding happens in the consumer's thread, in
:meth:`SerialLink.read_frames`, through one :class:`hardware.xbee.XBeeReceiver` for the whole
session, so the live frames are exactly those :func:`hardware.capture.decode_capture` finds in
the capture (unless the queue overflowed).

Unplugging (``SerialException``/``OSError``, EIO or a hung-up pty, or the device path vanishing
or being re-pointed at another device while the port is quiet) sets the state to
``"disconnected"`` with the error text; the port is reopened **by the same path name** (a
stable symlink such as the emulator's, or ``/dev/serial/by-id/…``) with exponential back-off.
The capture and the decoder carry on across the gap: the partial frame at the cut is skipped
and counted like any truncated frame, and the sequence gap shows up as dropped frames.
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Final, Literal

import serial

from hardware.capture import XBEE_MODES, CaptureWriter
from hardware.frames import Frame
from hardware.xbee import Mode, ReceiverStats, XBeeReceiver

LinkState = Literal["connecting", "open", "disconnected", "stopped"]

#: Largest single read; at 11 520 B/s the reader normally gets a few bytes to a frame per read.
MAX_READ: Final = 4096
#: While the port is quiet for this long, check that the path still names the open device.
_PATH_CHECK_S: Final = 0.25
_RATE_WINDOW_S: Final = 1.0


@dataclass(frozen=True)
class LinkStats:
    """A consistent snapshot of the link. Rates are over the last second. Decoder counters come
    from the receiver (``crc_errors``: frame candidates whose CRC failed; ``skipped_bytes``:
    bytes not part of any good frame, transport and frame layer; ``false_syncs``: rejected frame
    candidates of any kind; ``dropped_frames``: sequence gaps; ``api_errors``: XBee API frames
    with a bad checksum, length or structure, API modes only); ``decoder`` is the receiver's
    full snapshot. ``frames_*`` count what :meth:`SerialLink.read_frames` decoded; ``bytes_*``
    what the reader thread received (with or without a consumer). ``capture_errors``: chunks
    the capture file could not take (the live stream continued)."""

    state: LinkState
    port: str
    mode: str
    baudrate: int
    bytes_total: int
    bytes_per_s: float
    frames_total: int
    frames_per_s: float
    crc_errors: int
    skipped_bytes: int
    false_syncs: int
    dropped_frames: int
    api_errors: int
    queue_overflows: int
    overflow_bytes: int
    queued_chunks: int
    opens: int
    reconnects: int
    disconnects: int
    open_failures: int
    last_error: str | None
    capture_path: str | None
    capture_bytes: int
    capture_errors: int
    decoder: ReceiverStats


def decoder_counts(stats: ReceiverStats) -> dict[str, int]:
    """The receiver's error counters under the names :class:`LinkStats` uses."""
    api = stats.transport
    return {
        "crc_errors": stats.crc_errors,
        "skipped_bytes": stats.bytes_skipped,
        "false_syncs": stats.frames.false_syncs,
        "dropped_frames": stats.dropped_frames,
        "api_errors": 0 if api is None else api.checksum_errors + api.length_errors
        + api.malformed,
    }


class _Rate:
    """Events in the last ``window`` seconds (a sliding window, exact, O(events))."""

    def __init__(self, window: float = _RATE_WINDOW_S) -> None:
        self.window = window
        self._events: deque[tuple[float, int]] = deque()
        self._sum = 0

    def add(self, now: float, n: int) -> None:
        self._events.append((now, n))
        self._sum += n
        self._prune(now)

    def _prune(self, now: float) -> None:
        while self._events and self._events[0][0] < now - self.window:
            self._sum -= self._events.popleft()[1]

    def per_s(self, now: float) -> float:
        self._prune(now)
        return self._sum / self.window


class SerialLink:
    """A serial port read by a background thread, decoded on demand.

    ``queue_size`` counts chunks (each ≤ :data:`MAX_READ` bytes). ``reopen_backoff`` is
    (first, maximum) delay in seconds between open attempts, doubling after each failure and
    reset by a successful open. ``read_timeout`` bounds how long the reader sleeps in ``read``
    (and so how fast ``stop`` and the path check react). Single use: ``start`` once, ``stop``
    once (``stop`` is idempotent).
    """

    def __init__(self, port: str, *, baudrate: int = 115200, mode: Mode = "at",
                 capture_path: str | os.PathLike[str] | None = None, queue_size: int = 1024,
                 reopen_backoff: tuple[float, float] = (0.1, 2.0), read_timeout: float = 0.05,
                 fsync_interval_s: float = 1.0, exclusive: bool = True) -> None:
        if mode not in XBEE_MODES:
            raise ValueError(f"mode must be one of {XBEE_MODES}, got {mode!r}")
        lo, hi = reopen_backoff
        if not 0 < lo <= hi:
            raise ValueError("reopen_backoff must be (first, maximum) with 0 < first <= maximum")
        self.port = port
        self.baudrate = int(baudrate)
        self.mode: Mode = mode
        self.capture_path = Path(capture_path) if capture_path is not None else None
        self.reopen_backoff = (float(lo), float(hi))
        self.read_timeout = float(read_timeout)
        self.fsync_interval_s = float(fsync_interval_s)
        self.exclusive = exclusive
        self._queue: queue.Queue[bytes] = queue.Queue(maxsize=queue_size)
        self._receiver = XBeeReceiver(mode)
        self._lock = threading.Lock()  # counters and state
        self._decode_lock = threading.Lock()  # the receiver (consumer thread vs stats())
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._serial: serial.Serial | None = None
        self._capture: CaptureWriter | None = None
        self._capture_lock = threading.Lock()  # a capture is never closed mid-write
        self._captured_bytes = 0  # what the last capture (ended) took
        self._state: LinkState = "connecting"
        self._started = False
        self._bytes_total = 0
        self._byte_rate = _Rate()
        self._frames_total = 0
        self._frame_rate = _Rate()
        self._overflows = 0
        self._overflow_bytes = 0
        self._opens = 0
        self._disconnects = 0
        self._open_failures = 0
        self._capture_errors = 0
        self._last_error: str | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> SerialLink:
        """Open the capture and start the reader thread (it opens the port, retrying)."""
        if self._started:
            raise RuntimeError("SerialLink.start() called twice (a link is single use)")
        self._started = True
        if self.capture_path is not None:
            self._capture = CaptureWriter(self.capture_path, mode=self.mode, port=self.port,
                                          baudrate=self.baudrate,
                                          fsync_interval_s=self.fsync_interval_s)
        self._thread = threading.Thread(target=self._run, name=f"serial-link {self.port}",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop reading, close the port and the capture (synced). Frames still queued can be
        read afterwards."""
        self._stop.set()
        ser = self._serial
        if ser is not None:
            with contextlib.suppress(Exception):
                ser.cancel_read()
        if self._thread is not None:
            self._thread.join(timeout)
        self.end_capture()
        with self._lock:
            self._state = "stopped"

    def begin_capture(self, path: str | os.PathLike[str]) -> None:
        """Append every byte received from now on to the capture ``path`` (a link opened
        without one, e.g. to check the suit before recording): the live stream is unchanged.
        The capture starts at a chunk boundary, usually inside a frame, which its decoder
        skips as it skips any cut frame. One capture at a time (RuntimeError)."""
        writer = CaptureWriter(path, mode=self.mode, port=self.port, baudrate=self.baudrate,
                               fsync_interval_s=self.fsync_interval_s)
        with self._capture_lock:
            if self._capture is not None:
                writer.close()
                raise RuntimeError(f"{self.port}: a capture is already being written")
            self._capture, self.capture_path = writer, Path(path)

    def end_capture(self) -> None:
        """Close the capture (synced); the link goes on reading. Idempotent."""
        with self._capture_lock:
            writer, self._capture = self._capture, None
        if writer is not None:
            writer.close()
            self._captured_bytes = writer.bytes_written  # the stats still say what it took

    def __enter__(self) -> SerialLink:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    @property
    def state(self) -> LinkState:
        with self._lock:
            return self._state

    # -- the reader thread -------------------------------------------------------------------
    def _set_state(self, state: LinkState, error: str | None = None) -> None:
        with self._lock:
            if self._state != "stopped":
                self._state = state
            if error is not None:
                self._last_error = error

    def _run(self) -> None:
        delay = self.reopen_backoff[0]
        while not self._stop.is_set():
            self._set_state("connecting")
            try:
                ser = serial.Serial(self.port, self.baudrate, timeout=self.read_timeout,
                                    exclusive=self.exclusive)
            except (serial.SerialException, OSError, ValueError) as e:
                with self._lock:
                    self._open_failures += 1
                self._set_state("disconnected", str(e))
                self._stop.wait(delay)
                delay = min(delay * 2.0, self.reopen_backoff[1])
                continue
            delay = self.reopen_backoff[0]
            self._serial = ser
            with self._lock:
                self._opens += 1
            self._set_state("open")
            try:
                self._read_until_error(ser)
            except (serial.SerialException, OSError) as e:
                if not self._stop.is_set():
                    with self._lock:
                        self._disconnects += 1
                    self._set_state("disconnected", f"{self.port} lost: {e}")
            finally:
                self._serial = None
                with contextlib.suppress(serial.SerialException, OSError):
                    ser.close()
            if not self._stop.is_set():
                self._stop.wait(delay)

    def _read_until_error(self, ser: serial.Serial) -> None:
        """Read until stopped; raises on any port error, or OSError if the path goes away."""
        opened = os.fstat(ser.fileno())
        last_data = last_check = time.monotonic()
        while not self._stop.is_set():
            data = ser.read(min(ser.in_waiting or 1, MAX_READ))
            now = time.monotonic()
            if data:
                self._deliver(data, now)
                last_data = now
            elif now - last_data >= _PATH_CHECK_S and now - last_check >= _PATH_CHECK_S:
                last_check = now
                cur = os.stat(self.port)  # FileNotFoundError if the device node is gone
                if (cur.st_rdev, cur.st_ino) != (opened.st_rdev, opened.st_ino):
                    raise OSError(f"{self.port} now names another device")

    def _deliver(self, data: bytes, now: float) -> None:
        """Capture first (the capture is complete even when the queue is not), then queue.

        A failing capture (disk full, file system gone) is counted and reported but does not
        stop the live stream: that would lose the session twice.
        """
        with self._capture_lock:
            capture = self._capture
            if capture is not None:
                try:
                    capture.write(data)
                except (OSError, ValueError) as e:
                    with self._lock:
                        self._capture_errors += 1
                        self._last_error = f"capture write failed: {e}"
        try:
            self._queue.put_nowait(data)
            overflow = False
        except queue.Full:
            overflow = True
        with self._lock:
            self._bytes_total += len(data)
            self._byte_rate.add(now, len(data))
            if overflow:
                self._overflows += 1
                self._overflow_bytes += len(data)

    # -- the consumer ------------------------------------------------------------------------
    def read_frames(self, timeout: float = 0.1) -> list[Frame]:
        """Everything received so far, decoded; waits up to ``timeout`` s for the first chunk."""
        chunks: list[bytes] = []
        try:
            chunks.append(self._queue.get(timeout=timeout) if timeout > 0
                          else self._queue.get_nowait())
        except queue.Empty:
            return []
        while True:
            try:
                chunks.append(self._queue.get_nowait())
            except queue.Empty:
                break
        with self._decode_lock:
            frames = self._receiver.feed(b"".join(chunks))
        if frames:
            now = time.monotonic()
            with self._lock:
                self._frames_total += len(frames)
                self._frame_rate.add(now, len(frames))
        return frames

    def stats(self) -> LinkStats:
        with self._decode_lock:
            rx = self._receiver.stats
        now = time.monotonic()
        with self._lock:
            return LinkStats(
                state=self._state, port=self.port, mode=self.mode, baudrate=self.baudrate,
                bytes_total=self._bytes_total, bytes_per_s=self._byte_rate.per_s(now),
                frames_total=self._frames_total, frames_per_s=self._frame_rate.per_s(now),
                queue_overflows=self._overflows, overflow_bytes=self._overflow_bytes,
                queued_chunks=self._queue.qsize(), opens=self._opens,
                reconnects=max(self._opens - 1, 0), disconnects=self._disconnects,
                open_failures=self._open_failures, last_error=self._last_error,
                capture_path=str(self.capture_path) if self.capture_path else None,
                capture_bytes=capture.bytes_written if (capture := self._capture)
                else self._captured_bytes,
                capture_errors=self._capture_errors,
                decoder=rx, **decoder_counts(rx))
