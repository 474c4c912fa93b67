"""Decoder throughput: frames/s and MB/s of the ASMS receiver, single core, pure Python.

Usage (from the repository root)::

    python -m bench.decoder                          # 20 000 frames per scenario, best of 3
    python -m bench.decoder --frames 200 --repeat 1  # smoke run

Scenarios: 7-module (203-byte) and 1-module (41-byte) LIVE frames; XBee transparent (AT)
mode and API mode with AP=2 escaping (100-byte RX packets, 16-bit source); clean, and with
1 % garbage (random bytes, a quarter of the bursts carrying a sync ``A5 5A``, inserted between
frames in AT mode and between API frames in API mode). The bytes go through
:class:`hardware.xbee.XBeeReceiver` in 4096-byte chunks, the path the serial link uses.
One thread (the decoder is pure Python), pinned to one CPU where the OS allows; best of
``--repeat``.

The link's maximum frame rate (``PROTOCOL.md`` section 1: the UART carries 11 520 B/s):

- AT: 11 520 / frame bytes → 56.7 frames/s (7 modules), 281 frames/s (1 module);
- API AP=2: (frame bytes + 9 header bytes per ≤ 100-byte RX packet) × (1 + 4/256) for
  escaping → 233.6 B, 49.3 frames/s (7 modules); 50.8 B, 226.8 frames/s (1 module).

The ratio column is measured frames/s over that maximum: how many links one core keeps up with.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hardware.frames import N_MODULES, DataFrame, Frame, FrameType, ModuleBlock
from hardware.protocol import UART_BYTES_PER_S, data_frame_size, encode_frame
from hardware.xbee import (
    AP2_ESCAPE_FACTOR,
    API_PACKET_OVERHEAD,
    MAX_RF_PAYLOAD,
    Mode,
    XBeeReceiver,
    encode_api_frame,
    rx16_packet,
)

FRAME_INTERVAL_US = 25_000  # 40 Hz
SOURCE = 0x0001
CHUNK = 4096


def link_max_frame_rate(frame_bytes: int, mode: Mode) -> float:
    """Frames/s the 11 520 B/s UART carries at most, from PROTOCOL.md's arithmetic."""
    if mode == "at":
        return UART_BYTES_PER_S / frame_bytes
    wire = float(frame_bytes + API_PACKET_OVERHEAD * math.ceil(frame_bytes / MAX_RF_PAYLOAD))
    if mode == "api2":
        wire *= AP2_ESCAPE_FACTOR
    return UART_BYTES_PER_S / wire


@dataclass(frozen=True)
class Scenario:
    modules: int
    mode: Mode
    garbage: float  # fraction of garbage bytes added
    keep: bool = False  # hold on to every decoded frame (an offline decode of a capture)

    @property
    def label(self) -> str:
        dirt = f"{self.garbage:.0%} garbage" if self.garbage else "clean"
        return f"{self.modules}-module {self.mode.upper():4s} {dirt}" + (", kept" if self.keep
                                                                          else "")


@dataclass(frozen=True)
class Row:
    scenario: Scenario
    frames: int
    decoded: int
    wire_bytes: int
    seconds: float

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds

    @property
    def mb_per_s(self) -> float:
        return self.wire_bytes / self.seconds / 1e6

    @property
    def link_max(self) -> float:
        return link_max_frame_rate(data_frame_size(self.scenario.modules), self.scenario.mode)


# ------------------------------------------------------------------------------ inputs

def make_frames(n: int, modules: int, seed: int = 0) -> list[bytes]:
    """``n`` encoded LIVE frames of ``modules`` modules with random counts, 40 Hz timestamps."""
    rng = np.random.default_rng(seed)
    values = rng.integers(-32768, 32768, size=(n, modules, 13)).tolist()
    status = rng.integers(0, 64, size=(n, modules)).tolist()
    out = []
    for k in range(n):
        blocks = {m: ModuleBlock(tuple(v[0:3]), tuple(v[3:6]), tuple(v[6:9]), tuple(v[9:13]),
                                 status[k][m])
                  for m, v in enumerate(values[k])}
        out.append(encode_frame(DataFrame(FrameType.LIVE, k & 0xFFFF,
                                          (k * FRAME_INTERVAL_US) & 0xFFFFFFFF, blocks)))
    return out


def transport_units(encoded: list[bytes], mode: Mode) -> list[bytes]:
    """The units garbage goes between: ASMS frames (AT) or API frames (API)."""
    if mode == "at":
        return encoded
    stream = b"".join(encoded)
    return [encode_api_frame(rx16_packet(SOURCE, stream[k:k + MAX_RF_PAYLOAD]),
                             escaped=mode == "api2")
            for k in range(0, len(stream), MAX_RF_PAYLOAD)]


def with_garbage(units: list[bytes], fraction: float, seed: int = 1) -> bytes:
    """Join ``units`` with random bursts making up ≈ ``fraction`` of the result."""
    if fraction <= 0:
        return b"".join(units)
    rng = np.random.default_rng(seed)
    total = sum(map(len, units))
    mean_burst = 8
    n_bursts = max(1, round(total * fraction / mean_burst))
    where = np.sort(rng.integers(0, len(units) + 1, size=n_bursts))
    parts: list[bytes] = []
    k = 0
    for i, unit in enumerate([*units, b""]):
        while k < n_bursts and where[k] == i:
            size = int(rng.integers(1, 2 * mean_burst))
            burst = rng.integers(0, 256, size=size, dtype=np.uint8).tobytes()
            parts.append(burst[:2] + b"\xa5\x5a" + burst[2:] if rng.random() < 0.25 else burst)
            k += 1
        parts.append(unit)
    return b"".join(parts)


# ---------------------------------------------------------------------------- measuring

def time_receiver(data: bytes, mode: Mode, repeat: int, chunk: int = CHUNK,
                  keep: bool = False) -> tuple[float, int]:
    """Best wall time over ``repeat`` runs of a fresh receiver, and the frames it decoded.

    Frames are dropped as they come (a live consumer's steady state) unless ``keep``: then all
    stay alive, and the cyclic garbage collector's passes over them show in the time.
    """
    best, decoded = math.inf, 0
    for _ in range(max(1, repeat)):
        rx = XBeeReceiver(mode)
        kept: list[Frame] = []
        t0 = time.perf_counter()
        n = 0
        for k in range(0, len(data), chunk):
            frames = rx.feed(data[k:k + chunk])
            n += len(frames)
            if keep:
                kept += frames
        n += len(rx.flush())
        best = min(best, time.perf_counter() - t0)
        decoded = n
        del kept
    return best, decoded


def run_throughput(n_frames: int, repeat: int, chunk: int = CHUNK) -> list[Row]:
    rows = []
    modes: tuple[Mode, ...] = ("at", "api2")
    for modules in (N_MODULES, 1):
        encoded = make_frames(n_frames, modules)
        for mode in modes:
            units = transport_units(encoded, mode)
            for garbage in (0.0, 0.01):
                sc = Scenario(modules, mode, garbage)
                data = with_garbage(units, garbage)
                seconds, decoded = time_receiver(data, sc.mode, repeat, chunk)
                rows.append(Row(sc, n_frames, decoded, len(data), seconds))
        if modules == N_MODULES:
            sc = Scenario(modules, "at", 0.0, keep=True)
            data = b"".join(encoded)
            seconds, decoded = time_receiver(data, "at", repeat, chunk, keep=True)
            rows.append(Row(sc, n_frames, decoded, len(data), seconds))
    return rows


def format_rows(rows: Sequence[Row]) -> str:
    head = (f"{'scenario':34s} {'frames':>7s} {'lost':>5s} {'MB':>6s} {'s':>7s} "
            f"{'frames/s':>9s} {'MB/s':>6s} {'link max/s':>10s} {'× link':>7s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r.scenario.label:34s} {r.frames:7d} {r.frames - r.decoded:5d} "
                     f"{r.wire_bytes / 1e6:6.2f} {r.seconds:7.3f} {r.frames_per_s:9.0f} "
                     f"{r.mb_per_s:6.2f} {r.link_max:10.1f} {r.frames_per_s / r.link_max:6.0f}×")
    return "\n".join(lines)


def pin_single_core() -> tuple[str, set[int] | None]:
    """Pin to one CPU (Linux); returns a note and the previous affinity to restore."""
    if not hasattr(os, "sched_setaffinity"):
        return "not pinned (no sched_setaffinity)", None
    before = os.sched_getaffinity(0)
    cpu = min(before)
    os.sched_setaffinity(0, {cpu})
    return f"pinned to CPU {cpu}", before


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bench.decoder", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=20_000, help="frames per scenario (20000)")
    p.add_argument("--repeat", type=int, default=3, help="best of N (3)")
    p.add_argument("--chunk", type=int, default=CHUNK, help=f"bytes per feed ({CHUNK})")
    p.add_argument("--no-pin", action="store_true", help="do not pin to one CPU")
    p.add_argument("--latency-frames", type=int, default=250,
                   help="frames per mode for the pty latency section (250; 0 skips it)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    note, affinity = ("not pinned (--no-pin)", None) if args.no_pin else pin_single_core()
    try:
        rows = run_throughput(args.frames, args.repeat, args.chunk)
    finally:
        if affinity is not None:
            os.sched_setaffinity(0, affinity)
    print(f"decoder throughput: {args.frames} frames per scenario, {args.chunk}-byte chunks, "
          f"best of {args.repeat}; one thread, {note}")
    print(format_rows(rows))
    print(f"link max: UART {UART_BYTES_PER_S} B/s; AT = 11520 / frame bytes; API AP=2 = "
          f"(frame + {API_PACKET_OVERHEAD} B per ≤ {MAX_RF_PAYLOAD} B packet) × (1 + 4/256). "
          f"Live rates: 40 Hz (AT), 33⅓ Hz (API).")
    print_latency(args.latency_frames)
    return 0


# ------------------------------------------------------------------------------ latency
# Emulator → decoded latency through a real pty (hardware.emulator → pyserial SerialLink).

@dataclass(frozen=True)
class LatencyRow:
    mode: Mode
    frames: int  # frames the emulator sent
    decoded: int
    latencies_ms: tuple[float, ...]
    wire_ms: float  # one 7-module frame's own time on the UART (not in the latencies)

    def percentile(self, q: float) -> float:
        return float(np.percentile(self.latencies_ms, q)) if self.latencies_ms else math.nan


def measure_latency(mode: Mode, n_frames: int = 250, seed: int = 0) -> LatencyRow:
    """Send ``n_frames`` LIVE frames at the budget's rate through the emulator's pty and time
    each from the moment its last byte was written to the pty master (the emulator's record)
    to the moment :meth:`SerialLink.read_frames` returned it decoded, by sequence number."""
    import tempfile
    from pathlib import Path

    from hardware.emulator import Emulator
    from hardware.serial_link import SerialLink

    with tempfile.TemporaryDirectory(prefix="gaitdash-bench-") as tmp:
        emu = Emulator(mode=mode, seed=seed, link=Path(tmp) / "emu", register=False)
        emu.duration_s = (n_frames - 0.5) / emu.frame_rate_hz
        emu.open()
        link = SerialLink(emu.path, mode=mode, reopen_backoff=(0.02, 0.2))
        decoded_at: dict[int, float] = {}
        try:
            link.start()
            deadline = time.monotonic() + 5.0
            while link.state != "open" and time.monotonic() < deadline:
                time.sleep(0.01)
            emu.start()
            deadline = time.monotonic() + emu.duration_s + 10.0
            while time.monotonic() < deadline:
                frames = link.read_frames(0.05)
                now = time.monotonic()
                for f in frames:
                    decoded_at.setdefault(f.seq, now)
                if not frames and emu.wait(0):
                    break
        finally:
            link.stop()
            emu.stop()
    sent = {r.seq: r for r in emu.sent_frames if r.t_sent is not None
            and isinstance(r.frame, DataFrame)}
    lat = tuple(sorted((decoded_at[s] - r.t_sent) * 1e3 for s, r in sent.items()
                       if s in decoded_at and r.t_sent is not None))
    wire_s = 1.0 / link_max_frame_rate(data_frame_size(N_MODULES), mode)  # bytes / (B/s)
    return LatencyRow(mode, len(sent), len(lat), lat, wire_s * 1e3)


def run_latency(n_frames: int, modes: Sequence[Mode] = ("at", "api2")) -> list[LatencyRow]:
    return [measure_latency(m, n_frames) for m in modes]


def format_latency(rows: Sequence[LatencyRow]) -> str:
    head = (f"{'mode':10s} {'frames':>7s} {'lost':>5s} {'median ms':>10s} {'p99 ms':>8s} "
            f"{'max ms':>8s} {'+ wire ms':>10s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r.mode.upper():10s} {r.frames:7d} {r.frames - r.decoded:5d} "
                     f"{r.percentile(50):10.2f} {r.percentile(99):8.2f} "
                     f"{r.percentile(100):8.2f} {r.wire_ms:10.1f}")
    return "\n".join(lines)


def print_latency(n_frames: int) -> None:
    """The latency section of ``python -m bench.decoder`` (``--latency-frames 0`` skips it)."""
    if n_frames <= 0:
        return
    rows = run_latency(n_frames)
    print(f"\nemulator → decoded latency through a pty: {n_frames} LIVE frames per mode at the "
          f"budget's rate (AT 40 Hz, API 33⅓ Hz), emulator and SerialLink in this process")
    print(format_latency(rows))
    print("latency: last byte written to the pty master → frame returned by "
          "SerialLink.read_frames; '+ wire ms' is the frame's own transmission time at "
          "11 520 B/s, which a real device adds before its last byte leaves")


if __name__ == "__main__":
    raise SystemExit(main())
