"""The suit on a pseudo-terminal: a device emulator the real serial path can open.

Why a pty: the serial link, the capture and the decoder are exercised exactly as with the USB
adapter (pyserial opens a path, termios, EIO on unplug), with no hardware and nothing bound or
connected anywhere. The emulator owns the master side; the PC side opens the slave through a
**stable symlink** (default :data:`hardware.ports.EMULATOR_LINK_DEFAULT`,
``/tmp/gaitdash-emulator``) that survives reconnects: it is re-pointed atomically
(``symlink`` to a temporary name, then ``os.replace``), so an opener sees the old or the new
device, never a missing or half-written link. Running emulators also register in
:func:`hardware.ports.emulator_registry_dir` so :func:`hardware.ports.list_ports` finds them.

Raw mode at once: a fresh pty is cooked (echo, ICRNL turns 0x0D into 0x0A, IXON swallows
0x11/0x13, ISIG turns 0x03 into SIGINT and flushes the queue, ICANON holds bytes back until a
newline). Frames are binary, so the slave is made raw before the first byte is written
(:func:`make_raw`), whoever opens it later and however they configure it.

Timing is the UART's: frames leave at the budget's frame rate (``default_config(mode)``: AT
40 Hz, API 33⅓ Hz, ``PROTOCOL.md`` section 1) and within a frame the bytes are paced at
baud / 10 = 11 520 B/s, each chunk written when its last byte would have finished arriving.
Writes to the master are non-blocking: when nobody reads and the pty buffer is full, bytes are
dropped and counted (a real device does not wait for the PC).

Faults (all randomness from one seed): ``garbage`` random bytes inserted per transmitted byte
(between and inside frames, one in ten starting like a frame so false syncs are exercised),
``drop`` and ``bitflip`` probabilities per byte, ``stall_every_s``/``stall_s`` (the device keeps
sampling but sends nothing: a sequence gap), ``disconnect_every_s``/``disconnect_s`` (the pty
pair is closed mid-stream, the reader sees a hang-up, a new pair appears behind the same link,
not before the unplug has lasted ``disconnect_s`` of real time; the device then goes on from
that moment rather than bursting). Fault windows and ``duration_s`` are on the stream's own
schedule (the frame's index over the frame rate), not the wall clock: on a busy machine the
frames go out late, but the same frames meet the same faults.
In API modes the faults hit the bytes of the PC-side radio's UART (after API packetisation).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import itertools
import json
import os
import signal
import sys
import termios
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType as _PyFrame
from typing import TYPE_CHECKING, Final, TextIO

import numpy as np

from hardware.capture import XBEE_MODES
from hardware.frames import SYNC, DataFrame, Frame
from hardware.ports import EMULATOR_LINK_DEFAULT, emulator_registry_dir
from hardware.xbee import Mode

if TYPE_CHECKING:
    from fusion.recording import Recording
    from fusion.synthetic import MagDisturbance

#: Bits per byte on the UART (8N1: start, 8 data, stop).
BITS_PER_BYTE: Final = 10
#: the paper's MPU-6050 settings (section 2): what ``profile="paper_hardware"`` announces
PAPER_GYRO_RANGE_DPS: Final = 250
PAPER_ACCEL_RANGE_G: Final = 2
PAPER_DLPF_CFG: Final = 6  # 5 Hz
#: Source address the emulated suit radio uses in API mode (16-bit, RX packet 0x81).
SUITE_SOURCE_ADDRESS: Final = 0x0001
_API_START: Final = b"\x7e"
_registry_ids = itertools.count()


# ------------------------------------------------------------------------------ the pty

def make_raw(fd: int) -> None:
    """Put a tty in raw 8-bit mode: no echo, no signals, no CR/NL or flow-control mapping.

    A superset of ``tty.setraw`` (which keeps IXOFF, INLCR, IGNCR, PARMRK, ECHONL...).
    """
    attrs = termios.tcgetattr(fd)
    iflag, oflag, cflag, lflag = attrs[0], attrs[1], attrs[2], attrs[3]
    iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR
               | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF | termios.IXANY
               | termios.INPCK | termios.IMAXBEL)
    oflag &= ~termios.OPOST
    lflag &= ~(termios.ECHO | termios.ECHONL | termios.ECHOE | termios.ECHOK | termios.ICANON
               | termios.ISIG | termios.IEXTEN)
    cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB)
    cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
    cc = list(attrs[6])
    cc[termios.VMIN] = 1
    cc[termios.VTIME] = 0
    speed = termios.B115200
    termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])


def _unread(fd: int | None) -> int:
    """Bytes waiting to be read on a tty (FIONREAD); 0 if unknown."""
    if fd is None:
        return 0
    try:
        got = fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0")
    except OSError:
        return 0
    return int.from_bytes(got, sys.byteorder)


def open_raw_pty() -> tuple[int, int, str]:
    """(master, slave, slave path) of a new pty whose slave is raw before any byte moves."""
    master, slave = os.openpty()
    try:
        make_raw(slave)
        make_raw(master)
        os.set_blocking(master, False)
        return master, slave, os.ttyname(slave)
    except BaseException:
        os.close(master)
        os.close(slave)
        raise


def point_link(link: str | os.PathLike[str], target: str) -> None:
    """Make ``link`` a symlink to ``target`` atomically (never missing, never half-made)."""
    link = Path(link)
    if os.path.lexists(link) and not link.is_symlink():
        raise FileExistsError(f"{link} exists and is not a symlink: not replacing it")
    tmp = link.with_name(f".{link.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    os.symlink(target, tmp)
    os.replace(tmp, link)


# ------------------------------------------------------------------------------ faults

@dataclass(frozen=True)
class Faults:
    """What goes wrong on the wire; all zero/None = a perfect link (the default)."""

    garbage: float = 0.0
    drop: float = 0.0
    bitflip: float = 0.0
    stall_every_s: float | None = None
    stall_s: float = 0.5
    disconnect_every_s: float | None = None
    disconnect_s: float = 1.0
    max_disconnects: int | None = None  # unplug this many times, then stay plugged in

    def __post_init__(self) -> None:
        for name in ("garbage", "drop", "bitflip"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} rate must be within 0 … 1, got {v}")
        for every, length in ((self.stall_every_s, self.stall_s),
                              (self.disconnect_every_s, self.disconnect_s)):
            if every is not None and not 0 < length < every:
                raise ValueError("a fault must last less than its period (0 < length < every)")
        if self.max_disconnects is not None and self.max_disconnects < 0:
            raise ValueError(f"max_disconnects must be ≥ 0, got {self.max_disconnects}")

    @staticmethod
    def _window(t: float, every: float | None, length: float) -> int | None:
        """Index k ≥ 1 of the window [k·every, k·every + length) holding t, or None."""
        if every is None or t < every:
            return None
        k = int(t // every)
        return k if t - k * every < length else None

    def stall_window(self, t: float) -> int | None:
        return self._window(t, self.stall_every_s, self.stall_s)

    def disconnect_window(self, t: float) -> int | None:
        k = self._window(t, self.disconnect_every_s, self.disconnect_s)
        return None if k is None or (self.max_disconnects is not None
                                     and k > self.max_disconnects) else k


@dataclass
class _Injected:
    garbage: int = 0
    dropped: int = 0
    flipped: int = 0
    damaged: bool = False


class FaultInjector:
    """Applies the byte faults to one frame's wire bytes; deterministic for a given seed."""

    def __init__(self, faults: Faults, seed: int, mode: str) -> None:
        self.faults = faults
        self.rng = np.random.default_rng([int(seed), 0xFA017])
        self.start_pattern = SYNC if mode == "at" else _API_START

    def apply(self, data: bytes) -> tuple[bytes, _Injected]:
        f, rng, out = self.faults, self.rng, _Injected()
        if not (f.garbage or f.drop or f.bitflip):
            return data, out
        n = len(data)
        arr = np.frombuffer(data, dtype=np.uint8).copy()
        if f.bitflip:
            hit = np.flatnonzero(rng.random(n) < f.bitflip)
            arr[hit] ^= (1 << rng.integers(0, 8, hit.size)).astype(np.uint8)
            out.flipped = int(hit.size)
        keep = rng.random(n) >= f.drop if f.drop else np.ones(n, dtype=bool)
        out.dropped = int(n - keep.sum())
        pieces: list[bytes] = []
        if f.garbage:
            # Insertion points 0 … n: 0 and n lie between frames, the rest inside this one.
            k = int(rng.binomial(n + 1, f.garbage))
            points = np.sort(rng.integers(0, n + 1, k))
            inside = int(((points > 0) & (points < n)).sum())
            prev = 0
            for p in points:
                pieces.append(arr[prev:p][keep[prev:p]].tobytes())
                junk = rng.integers(0, 256, 1 + int(rng.integers(0, 4)), dtype=np.uint8).tobytes()
                if rng.random() < 0.1:
                    junk = self.start_pattern + junk
                pieces.append(junk)
                out.garbage += len(junk)
                prev = int(p)
            pieces.append(arr[prev:][keep[prev:]].tobytes())
            out.damaged = inside > 0
        else:
            pieces.append(arr[keep].tobytes())
        out.damaged = out.damaged or out.flipped > 0 or out.dropped > 0
        return b"".join(pieces), out


# ------------------------------------------------------------------------------ records

@dataclass(frozen=True)
class SentFrame:
    """One frame the emulator handled. ``t_sent``: ``time.monotonic()`` right after its last
    byte was written to the master (None if it was not sent). ``damaged``: a byte fault hit it;
    ``unwritten``: bytes the pty did not take (buffer full or disconnected mid-frame);
    ``skipped``: not sent at all (stall or disconnect window)."""

    index: int
    seq: int
    frame: Frame
    t_sent: float | None
    damaged: bool = False
    unwritten: int = 0
    skipped: bool = False

    @property
    def intact(self) -> bool:
        """Every byte reached the pty unaltered."""
        return not (self.skipped or self.damaged or self.unwritten)


@dataclass(frozen=True)
class EmulatorCounters:
    frames_generated: int
    frames_sent: int
    frames_intact: int
    frames_damaged: int
    frames_skipped: int
    bytes_written: int
    bytes_unwritten: int
    bytes_from_host: int
    garbage_bytes: int
    dropped_bytes: int
    bitflips: int
    stalls: int
    disconnects: int
    connections: int
    #: bytes written but not yet read by the PC when the cable was pulled (they are lost,
    #: as on a real unplug): a reader that lags on a busy machine loses that tail
    bytes_unread_at_unplug: int


# ------------------------------------------------------------------------------ the emulator

class Emulator:
    """Streams a recording (default: ``fusion.synthetic.walk(seed, profile)``) through
    ``hardware.device.device_stream`` into a pty, with the budget's timing and the faults.

    ``start()`` opens the pty and the link before returning and streams in a daemon thread;
    ``run()`` streams in the calling thread. ``duration_s`` stops after that much stream time
    (``duration_s`` × frame rate data frames; None: loop forever). ``record_limit`` bounds
    :attr:`sent_frames` (oldest first out).
    ``mag_disturbance``: a local magnetic field at one module of the default walk (what a
    steel frame or a magnet near a shank does to the live view).
    """

    def __init__(self, *, mode: Mode = "at", seed: int = 0, profile: str = "clean",
                 recording: Recording | None = None, link: str | os.PathLike[str] | None = None,
                 faults: Faults | None = None, baudrate: int = 115200,
                 duration_s: float | None = None, chunk_bytes: int = 16,
                 record_limit: int = 20_000, register: bool = True,
                 mag_disturbance: MagDisturbance | None = None) -> None:
        if mode not in XBEE_MODES:
            raise ValueError(f"mode must be one of {XBEE_MODES}, got {mode!r}")
        from hardware.device import default_config

        self.mode = mode
        self.seed = int(seed)
        self.profile = profile
        self._recording = recording
        self.mag_disturbance = mag_disturbance
        self.link = Path(link if link is not None else EMULATOR_LINK_DEFAULT)
        self.faults = faults or Faults()
        self.baudrate = int(baudrate)
        self.byte_rate = self.baudrate / BITS_PER_BYTE
        self.duration_s = duration_s
        self.chunk_bytes = max(1, int(chunk_bytes))
        # the chip the recording came from: the paper's profile clipped at ±250 °/s and ±2 g
        # behind a 5 Hz DLPF, and the configuration the suit announces must say so
        self.config = (default_config(mode, gyro_range_dps=PAPER_GYRO_RANGE_DPS,
                                      accel_range_g=PAPER_ACCEL_RANGE_G,
                                      dlpf_cfg=PAPER_DLPF_CFG)
                       if profile == "paper_hardware" else default_config(mode))
        self.frame_rate_hz = float(self.config.frame_rate_hz)
        self.register = register
        self._injector = FaultInjector(self.faults, self.seed, mode)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self._slave_path: str | None = None
        self._registry_file: Path | None = None
        self._sent: deque[SentFrame] = deque(maxlen=record_limit)
        self._c = dict.fromkeys(
            (f.name for f in dataclasses.fields(EmulatorCounters)), 0)
        self._last_stall: int | None = None
        self._unplugged_at: float | None = None  # wall time of the current unplug
        self.error: BaseException | None = None

    # -- public state --------------------------------------------------------------------
    @property
    def path(self) -> str:
        """The stable device path to open (the symlink)."""
        return str(self.link)

    @property
    def slave_path(self) -> str | None:
        """The current pty slave (/dev/pts/N); None while disconnected."""
        with self._lock:
            return self._slave_path

    @property
    def sent_frames(self) -> list[SentFrame]:
        """A copy of the record, oldest first."""
        with self._lock:
            return list(self._sent)

    def counters(self) -> EmulatorCounters:
        with self._lock:
            return EmulatorCounters(**self._c)

    @property
    def running(self) -> bool:
        return self._thread is not None and not self._done.is_set()

    # -- lifecycle -------------------------------------------------------------------------
    def _connect(self) -> None:
        master, slave, name = open_raw_pty()
        with self._lock:
            self._master, self._slave, self._slave_path = master, slave, name
            self._c["connections"] += 1
        point_link(self.link, name)

    def _disconnect(self) -> None:
        with self._lock:
            fds = (self._master, self._slave)
            self._master = self._slave = self._slave_path = None
        for fd in fds:
            if fd is not None:
                os.close(fd)

    def _register(self) -> None:
        if not self.register:
            return
        reg = emulator_registry_dir()
        try:
            reg.mkdir(mode=0o755, parents=True, exist_ok=True)
            entry = reg / f"{os.getpid()}-{next(_registry_ids)}.json"
            entry.write_text(json.dumps({
                "link": str(self.link), "pid": os.getpid(), "mode": self.mode,
                "started_utc": datetime.now(UTC).isoformat(timespec="seconds")}),
                encoding="utf-8")
            self._registry_file = entry
        except OSError:
            self._registry_file = None  # the glob in hardware.ports still finds default links

    def _check_link_free(self) -> None:
        """Refuse to steal the link of another running emulator (it would silently lose its
        reader); a stale link of a dead one is simply replaced."""
        from hardware.ports import registered_emulators

        for entry in registered_emulators():
            if Path(entry.link) == self.link and entry.pid != os.getpid():
                raise FileExistsError(f"{self.link} belongs to a running emulator (pid "
                                      f"{entry.pid}); choose another link path")

    def open(self) -> None:
        """Open the first pty pair, point the link at it, register. Idempotent."""
        if self._master is None and not self._done.is_set():
            self._check_link_free()
            self._connect()
            self._register()

    def start(self) -> Emulator:
        """Open the pty and link now, then stream in a background thread."""
        if self._thread is not None:
            raise RuntimeError("Emulator.start() called twice")
        self.open()
        self._thread = threading.Thread(target=self._run_safely, name="gaitdash-emulator",
                                        daemon=True)
        self._thread.start()
        return self

    def halt(self, timeout: float = 5.0) -> None:
        """Stop streaming but keep the pty open: a reader can still drain what was written."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def stop(self, timeout: float = 5.0) -> None:
        """Stop streaming, close the pty, remove the link (if still ours) and the registration."""
        self.halt(timeout)
        self._cleanup()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the stream to end (``duration_s`` or ``stop``); True if it did."""
        return self._done.wait(timeout)

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _unplug_link(self) -> None:
        """Remove the stable link while unplugged, as a USB adapter's device node goes. Left
        dangling at the old ``/dev/pts/N``, it resolved to whatever pty took that number next
        — another emulator's on a busy machine — and the reader reopened into a stranger's
        stream (320 kB of someone else's frames in a test)."""
        current = self._slave_path
        with contextlib.suppress(OSError):
            if self.link.is_symlink() and os.readlink(self.link) == current:
                self.link.unlink()

    def _cleanup(self) -> None:
        current = self.slave_path
        self._disconnect()
        try:
            if self.link.is_symlink() and (current is None or os.readlink(self.link) == current
                                           or not self.link.exists()):
                self.link.unlink()
        except OSError:
            pass
        if self._registry_file is not None:
            with contextlib.suppress(OSError):
                self._registry_file.unlink()
            self._registry_file = None

    def run(self) -> None:
        """Stream in the calling thread until ``duration_s``, ``stop`` or an error; cleans up."""
        self.open()
        try:
            self._run_safely()
        finally:
            self._cleanup()

    def _run_safely(self) -> None:
        try:
            self._stream()
        except BaseException as e:
            self.error = e
        finally:
            self._done.set()

    # -- streaming -------------------------------------------------------------------------
    def _frames(self) -> Iterator[Frame]:
        from hardware.device import device_stream

        rec = self._recording
        if rec is None:
            from fusion.synthetic import walk

            rec = walk(seed=self.seed, profile=self.profile,
                       mag_disturbance=self.mag_disturbance).recording
        return device_stream(rec, self.config, loop=True)

    def _wire(self, frame: Frame) -> bytes:
        from hardware.protocol import encode_frame

        data = encode_frame(frame)
        if self.mode == "at":
            return data
        from hardware.xbee import packetise

        return packetise(data, SUITE_SOURCE_ADDRESS, escaped=self.mode == "api2")

    def _drain_host(self) -> None:
        """Discard what the PC sends (AT commands, echoes): the buffer must never fill."""
        master = self._master
        if master is None:
            return
        n = 0
        try:
            while data := os.read(master, 4096):
                n += len(data)
        except OSError:  # BlockingIOError: nothing (more) to read
            pass
        if n:
            with self._lock:
                self._c["bytes_from_host"] += n

    def _sleep_until(self, t: float) -> bool:
        """Sleep to monotonic time ``t``; False if stopped meanwhile."""
        delay = t - time.monotonic()
        if delay > 0:
            return not self._stop.wait(delay)
        return not self._stop.is_set()

    def _faults_at(self, t_stream: float) -> str | None:
        """Apply connect/disconnect transitions at stream time ``t_stream``; the active fault.

        Stream time is the schedule's (frame index / frame rate + the byte's offset on the
        line), not the wall clock: a late thread on a busy machine sends late, but the same
        frames fall in the same fault windows, so a run of ``duration_s`` always holds the
        same faults."""
        if self.faults.disconnect_window(t_stream) is not None:
            if self._master is not None:
                unread = _unread(self._slave)
                self._unplug_link()  # before the pty closes: its number is free after that
                self._disconnect()
                self._unplugged_at = time.monotonic()
                with self._lock:
                    self._c["disconnects"] += 1
                    self._c["bytes_unread_at_unplug"] += unread
            return "disconnect"
        if self._master is None:
            self._replug()
        win = self.faults.stall_window(t_stream)
        if win is not None:
            if win != self._last_stall:
                self._last_stall = win
                with self._lock:
                    self._c["stalls"] += 1
            return "stall"
        return None

    def _replug(self) -> None:
        """A new pty pair behind the link, but not before the unplug has lasted ``disconnect_s``
        of real time: a thread that was late would otherwise make it a blink no reader sees."""
        if self._unplugged_at is not None:
            self._sleep_until(self._unplugged_at + self.faults.disconnect_s)
            self._unplugged_at = None
        if not self._stop.is_set():
            self._connect()

    def _write_paced(self, data: bytes, start: float, t_stream: float) -> tuple[int, float]:
        """Write ``data`` as a UART would deliver it from ``start`` (wall clock; the first byte
        at stream time ``t_stream``); (unwritten, t_done)."""
        unwritten = 0
        t_done = time.monotonic()
        step = self.chunk_bytes
        for a in range(0, len(data), step):
            b = min(a + step, len(data))
            if not self._sleep_until(start + b / self.byte_rate):
                return unwritten + len(data) - a, time.monotonic()
            self._faults_at(t_stream + b / self.byte_rate)
            master = self._master
            if master is None:  # disconnected mid-frame: the rest is lost
                return unwritten + len(data) - a, time.monotonic()
            try:
                written = os.write(master, data[a:b])
            except OSError:  # BlockingIOError: the pty is full, nobody is reading
                written = 0
            unwritten += (b - a) - written
            t_done = time.monotonic()
            with self._lock:
                self._c["bytes_written"] += written
                self._c["bytes_unwritten"] += (b - a) - written
        self._drain_host()
        return unwritten, t_done

    def _stream(self) -> None:
        period = 1.0 / self.frame_rate_hz
        frames = self._frames()
        first = next(frames, None)  # builds the recording's frames: not part of the timeline
        if first is None:
            return
        t0 = time.monotonic() + 0.01  # wall time of stream time 0 (moved on by a re-plug)
        line_free = t0  # wall time the line is free again
        line_free_s = 0.0  # the same on the schedule (stream time)
        n_live = 0
        t_stream = 0.0  # stream time of the current frame: the device's clock since the start
        for index, frame in enumerate(itertools.chain([first], frames)):
            if self._stop.is_set():
                return
            if isinstance(frame, DataFrame):
                t_stream = n_live * period
                if self.duration_s is not None and t_stream >= self.duration_s:
                    return
                n_live += 1
                due = t0 + t_stream
                if not self._sleep_until(due):
                    return
            else:
                due = time.monotonic()  # configuration: straight after the previous frame
            with self._lock:
                self._c["frames_generated"] += 1
            connections = self._c["connections"]
            fault = self._faults_at(t_stream)
            now = time.monotonic()
            if self._c["connections"] != connections and now > due:
                # re-plugged after holding the unplug: the device goes on from now, on time,
                # instead of bursting what it sampled meanwhile (those frames were skipped)
                t0, due = t0 + now - due, now
            if fault is not None:
                self._record(SentFrame(index, frame.seq, frame, None, skipped=True))
                line_free = max(line_free, now)
                line_free_s = max(line_free_s, t_stream)
                continue
            data, inj = self._injector.apply(self._wire(frame))
            start = max(due, line_free)
            if now - start > 0.5:  # far behind (suspended?): resync instead of bursting
                start = now
            start_s = max(t_stream, line_free_s)
            unwritten, t_done = self._write_paced(data, start, start_s)
            line_free = start + len(data) / self.byte_rate
            line_free_s = start_s + len(data) / self.byte_rate
            with self._lock:
                self._c["garbage_bytes"] += inj.garbage
                self._c["dropped_bytes"] += inj.dropped
                self._c["bitflips"] += inj.flipped
            self._record(SentFrame(index, frame.seq, frame, t_done, inj.damaged, unwritten))

    def _record(self, rec: SentFrame) -> None:
        with self._lock:
            self._sent.append(rec)
            if rec.skipped:
                self._c["frames_skipped"] += 1
                return
            self._c["frames_sent"] += 1
            if rec.intact:
                self._c["frames_intact"] += 1
            elif rec.damaged:
                self._c["frames_damaged"] += 1


# ------------------------------------------------------------------------------ foreground

def run_foreground(emulator: Emulator, out: TextIO) -> int:
    """The CLI's loop: print the device path first (flushed), stream until SIGINT/SIGTERM or
    the duration, clean up the link, print a one-line summary."""
    stop = threading.Event()

    def _on_signal(signum: int, _frame: _PyFrame | None) -> None:
        stop.set()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        emulator.start()
        print(emulator.path, file=out, flush=True)
        print(f"# {emulator.mode} mode, {emulator.frame_rate_hz:.4g} frames/s, "
              f"pty {emulator.slave_path}; SIGINT/SIGTERM to stop", file=out, flush=True)
        while not stop.is_set() and not emulator.wait(0.2):
            pass
    finally:
        emulator.stop()
        for s, h in old.items():
            signal.signal(s, h)
    c = emulator.counters()
    print(f"# sent {c.frames_sent} frames ({c.bytes_written} bytes, {c.bytes_unwritten} "
          f"dropped by a full pty), faults: {c.garbage_bytes} garbage bytes, "
          f"{c.dropped_bytes} dropped bytes, {c.bitflips} bit flips, {c.stalls} stalls, "
          f"{c.disconnects} disconnects", file=out, flush=True)
    if emulator.error is not None:
        print(f"# error: {emulator.error!r}", file=out, flush=True)
        return 1
    return 0
