"""The serial link end to end: emulator → real pty → pyserial ``SerialLink`` → frames, with every
fault the emulator can inject, and the capture file re-decoded offline. No mocks; every wait
is bounded."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from hardware.capture import (
    CAPTURE_FORMAT_VERSION,
    CaptureWriter,
    decode_capture,
    read_capture_info,
    sidecar_path,
)
from hardware.emulator import Emulator, EmulatorCounters, Faults, SentFrame
from hardware.frames import Frame
from hardware.ports import list_ports
from hardware.protocol import encode_frame
from hardware.serial_link import LinkStats, SerialLink
from hardware.xbee import Mode


@pytest.fixture(autouse=True)
def _private_registry(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Emulators of this test register in its own directory, not the machine's."""
    monkeypatch.setenv("GAITDASH_EMULATOR_REGISTRY", str(tmp_path / "registry"))


def wait_for(cond: Callable[[], bool], timeout: float, step: float = 0.02) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return cond()


@dataclass
class Session:
    frames: list[Frame]
    stats: LinkStats
    counters: EmulatorCounters
    sent: list[SentFrame]
    capture: Path

    @property
    def by_seq(self) -> dict[int, SentFrame]:
        return {s.seq: s for s in self.sent}


def run_session(tmp_path: Path, mode: Mode, faults: Faults | None = None, seconds: float = 2.0,
                seed: int = 1, until: Callable[[Emulator, list[Frame]], bool] | None = None,
                timeout_s: float = 60.0) -> Session:
    """Emulate ``seconds`` of stream time (the emulator's schedule: ``seconds`` × frame rate
    frames, however late a busy machine sends them), read it all through a SerialLink, stop
    both cleanly. With ``until``: stream until ``until(emulator, frames so far)`` holds (an
    AssertionError if not within ``timeout_s``), then stop the emulator.

    The link is open before the first byte is sent, and stopped only once every byte the
    emulator wrote has been read, so in the fault-free case nothing may be missing at all.
    """
    emu = Emulator(mode=mode, seed=seed, link=tmp_path / "emu", faults=faults,
                   duration_s=None if until else seconds)
    capture = tmp_path / "session.cap"
    link = SerialLink(emu.path, mode=mode, capture_path=capture, reopen_backoff=(0.05, 0.2))
    frames: list[Frame] = []
    try:
        emu.open()
        link.start()
        assert wait_for(lambda: link.state == "open", 5.0), link.stats()
        emu.start()
        end = time.monotonic() + timeout_s
        while not emu.wait(0) and time.monotonic() < end:
            frames += link.read_frames(0.05)
            if until is not None and until(emu, frames):
                break
        else:
            assert until is None, f"never happened: {emu.counters()}, {link.stats()}"
        emu.halt()  # the pty stays open until the link has read every byte
        assert emu.wait(1.0), "emulator did not finish"
        assert emu.error is None, emu.error
        written = emu.counters().bytes_written
        wait_for(lambda: link.stats().bytes_total >= written, 5.0)  # short if bytes were lost
        frames += link.read_frames(0.05)
    finally:
        link.stop()
        emu.stop()
    while more := link.read_frames(0.01):
        frames += more
    return Session(frames, link.stats(), emu.counters(), emu.sent_frames, capture)


def check_common(s: Session, *, every_byte: bool = True) -> None:
    """Invariants of every session, whatever the faults. ``every_byte``: the link read all
    the emulator wrote (not so after an unplug: pyserial flushes what arrived before it
    reopened, as a USB adapter loses what arrives before the port is opened)."""
    by_seq = s.by_seq
    assert s.frames, "nothing decoded"
    # Every decoded frame is one the emulator sent, bit for bit (no false frame got through).
    for f in s.frames:
        assert f.seq in by_seq, f"decoded seq {f.seq} was never sent"
        assert by_seq[f.seq].frame == f
        assert not by_seq[f.seq].skipped
    # Decoded in sending order, each at most once.
    index = [by_seq[f.seq].index for f in s.frames]
    assert index == sorted(set(index))
    # Link statistics are consistent with each other and with the capture file.
    st = s.stats
    assert st.state == "stopped"
    assert st.frames_total == len(s.frames)
    assert st.queue_overflows == 0
    assert st.bytes_total == st.capture_bytes == s.capture.stat().st_size
    if every_byte:
        assert st.bytes_total == s.counters.bytes_written
    else:
        assert st.bytes_total <= s.counters.bytes_written
    assert st.opens >= 1
    # The capture re-decodes offline to exactly the live frames, unwrapped fields included.
    offline = decode_capture(s.capture)
    assert offline == s.frames
    assert [(f.seq_unwrapped, f.time_unwrapped_us) for f in offline] == \
        [(f.seq_unwrapped, f.time_unwrapped_us) for f in s.frames]


def decoded_and_intact(s: Session) -> tuple[set[int], set[int]]:
    decoded = {s.by_seq[f.seq].index for f in s.frames}
    intact = {r.index for r in s.sent if r.intact}
    return decoded, intact


def sent_range_missing(s: Session) -> int:
    """Frames the emulator generated between the first and the last decoded one, not decoded."""
    decoded, _ = decoded_and_intact(s)
    return max(decoded) - min(decoded) + 1 - len(decoded)


# ------------------------------------------------------------------------------ no faults

@pytest.mark.parametrize("mode", ["at", "api1", "api2"])
def test_clean_link_loses_nothing(tmp_path: Path, mode: Mode) -> None:
    s = run_session(tmp_path, mode, seconds=1.5)
    check_common(s)
    decoded, intact = decoded_and_intact(s)
    assert decoded == intact == {r.index for r in s.sent}
    assert s.counters.frames_sent == len(s.frames) >= 1.5 * (40 if mode == "at" else 33) - 2
    st = s.stats
    assert (st.crc_errors, st.false_syncs, st.skipped_bytes, st.dropped_frames,
            st.api_errors) == (0, 0, 0, 0, 0)
    assert st.reconnects == st.disconnects == st.open_failures == 0
    assert st.last_error is None
    # Live rates while open: about the budget (8 156 B/s AT, ≈ 7 850 B/s API).
    assert 0 < st.bytes_total / 1.5 < 9000


# ------------------------------------------------------------------------------ byte faults

def test_garbage_at(tmp_path: Path) -> None:
    s = run_session(tmp_path, "at", Faults(garbage=0.002))
    check_common(s)
    decoded, intact = decoded_and_intact(s)
    assert s.counters.garbage_bytes > 0 and s.counters.frames_damaged > 0
    # AT mode: resynchronisation at the next byte keeps every undamaged frame.
    assert intact <= decoded
    st = s.stats
    assert st.false_syncs > 0 and st.skipped_bytes >= s.counters.garbage_bytes
    assert st.dropped_frames == sent_range_missing(s) > 0


@pytest.mark.parametrize("mode", ["api1", "api2"])
def test_garbage_api(tmp_path: Path, mode: Mode) -> None:
    s = run_session(tmp_path, mode, Faults(garbage=0.002))
    check_common(s)
    decoded, intact = decoded_and_intact(s)
    assert s.counters.garbage_bytes > 0
    # A junk 0x7E can swallow the next real API frame, so some undamaged frames go too.
    assert len(decoded & intact) >= 0.6 * len(intact)
    st = s.stats
    assert st.skipped_bytes > 0 and st.api_errors + st.false_syncs > 0
    assert st.dropped_frames == sent_range_missing(s) > 0


@pytest.mark.parametrize("mode", ["at", "api1"])
def test_dropped_bytes(tmp_path: Path, mode: Mode) -> None:
    s = run_session(tmp_path, mode, Faults(drop=0.001))
    check_common(s)
    decoded, intact = decoded_and_intact(s)
    c = s.counters
    assert c.dropped_bytes > 0 and c.frames_damaged > 0
    assert s.stats.dropped_frames == sent_range_missing(s) > 0
    assert not decoded & {r.index for r in s.sent if r.damaged}
    assert s.stats.false_syncs + s.stats.api_errors + s.stats.skipped_bytes > 0
    if mode == "at":
        assert intact <= decoded


@pytest.mark.parametrize("mode", ["at", "api2"])
def test_bit_flips(tmp_path: Path, mode: Mode) -> None:
    s = run_session(tmp_path, mode, Faults(bitflip=0.001))
    check_common(s)
    decoded, intact = decoded_and_intact(s)
    assert s.counters.bitflips > 0
    st = s.stats
    if mode == "at":
        assert st.crc_errors > 0 and intact <= decoded
    else:  # the API checksum catches most flips before the frame CRC sees them
        assert st.api_errors + st.crc_errors > 0
    assert st.dropped_frames == sent_range_missing(s) > 0


# ------------------------------------------------------------------------------ time faults

def test_stall_keeps_the_link_open(tmp_path: Path) -> None:
    s = run_session(tmp_path, "at", Faults(stall_every_s=0.8, stall_s=0.35), seconds=2.0)
    check_common(s)
    decoded, intact = decoded_and_intact(s)
    c = s.counters
    assert c.stalls == 2 and c.frames_skipped > 0
    assert decoded == intact  # silence is not damage
    st = s.stats
    assert st.reconnects == st.disconnects == 0 and st.last_error is None
    assert st.crc_errors == st.skipped_bytes == 0
    # The device kept sampling: the frames of the stall are a sequence gap.
    assert st.dropped_frames == c.frames_skipped == sent_range_missing(s)


@pytest.mark.parametrize("mode", ["at", "api2"])
def test_disconnect_reconnects_through_the_link_path(tmp_path: Path, mode: Mode) -> None:
    def third_connection_delivered(emu: Emulator, frames: list[Frame]) -> bool:
        """The second unplug is over and ≥ 5 frames sent after it were decoded."""
        if emu.counters().connections < 3:
            return False
        sent = emu.sent_frames
        replugged = max(r.index for r in sent if r.skipped)
        after = {r.seq for r in sent if r.index > replugged}
        return sum(f.seq in after for f in frames) >= 5

    # two unplugs (stream time 0.8 … 1.1 s and 1.6 … 1.9 s), then streaming until the third
    # connection has delivered: however late a busy machine runs either side, never a count
    # of what happened within a fixed time
    s = run_session(tmp_path, mode, Faults(disconnect_every_s=0.8, disconnect_s=0.3,
                                           max_disconnects=2),
                    until=third_connection_delivered)
    check_common(s, every_byte=False)
    decoded, intact = decoded_and_intact(s)
    c, st = s.counters, s.stats
    assert c.disconnects == 2 and c.connections == 3
    assert st.disconnects >= 2 and st.reconnects >= 2 and st.open_failures >= 1
    assert st.last_error is not None
    # Three connections: each delivers frames, through the same link path, into one capture.
    # Once frames flow again after a reconnect, every undamaged frame is decoded up to the
    # last one read before the unplug; lost are only those sent before the link had reopened
    # (back-off ≤ 0.2 s here: ≤ 8 frames + 1 s margin for a loaded machine), the frame cut by
    # the unplug and, on a busy machine, what was still unread in the pty when the cable was
    # pulled (the emulator counts those bytes; they are lost on a real unplug too).
    segments: list[list[int]] = [[]]
    for r in s.sent:
        if r.skipped:
            if segments[-1]:
                segments.append([])
        else:
            segments[-1].append(r.index)
    assert len(segments) == 3
    for k, seg in enumerate(segments):
        got = decoded.intersection(seg)
        assert got, f"nothing decoded from the connection of frames {seg[0]}…{seg[-1]}"
        assert {i for i in intact.intersection(seg) if min(got) <= i <= max(got)} <= got
        tail = {i for i in intact.intersection(seg) if i > max(got)}
        last = k == len(segments) - 1  # drained before the link stopped: nothing left unread
        # lost at an unplug: what the pty still held (counted by the emulator), or the last
        # frames before it still in the kernel's hand-over from master to slave, which its
        # count cannot see yet on a loaded machine (≤ 4 frames, 0.1 s, at the very end)
        in_flight = bool(tail) and len(tail) <= 4 and max(tail) == seg[-1]
        assert not tail or (not last and (c.bytes_unread_at_unplug > 0 or in_flight)), \
            (k, sorted(tail), c.bytes_unread_at_unplug)
        assert min(got) - seg[0] <= 8 + 40
    assert st.dropped_frames == sent_range_missing(s) >= c.frames_skipped


# ------------------------------------------------------------------------------ the link itself

def test_missing_port_reports_and_retries_then_opens(tmp_path: Path) -> None:
    path = tmp_path / "not-yet"
    with SerialLink(str(path), reopen_backoff=(0.05, 0.2)) as link:
        assert wait_for(lambda: link.stats().open_failures >= 3, 3.0)
        st = link.stats()
        assert st.state in ("disconnected", "connecting")
        assert st.last_error is not None and str(path) in st.last_error
        assert st.opens == 0 and link.read_frames(0.01) == []
        # The device appears under that name: the link picks it up by itself.
        with Emulator(link=path) as emu:
            assert wait_for(lambda: link.state == "open", 3.0), link.stats()
            frames: list[Frame] = []
            end = time.monotonic() + 3.0
            while len(frames) < 5 and time.monotonic() < end:
                frames += link.read_frames(0.05)
    sent = {r.seq: r.frame for r in emu.sent_frames}  # complete once the emulator stopped
    assert len(frames) >= 5 and all(sent[f.seq] == f for f in frames)
    assert link.state == "stopped"


def test_reader_never_blocks_on_a_full_queue(tmp_path: Path) -> None:
    """Nobody consumes: the queue overflows, counted, and the capture still has every byte."""
    cap = tmp_path / "c.cap"
    emu = Emulator(link=tmp_path / "emu", duration_s=1.0)
    emu.open()
    link = SerialLink(emu.path, capture_path=cap, queue_size=4).start()
    try:
        assert wait_for(lambda: link.state == "open", 5.0)
        emu.start()
        assert emu.wait(5.0)
        written = emu.counters().bytes_written
        assert wait_for(lambda: link.stats().bytes_total >= written, 3.0)
    finally:
        link.stop()
        emu.stop()
    st = link.stats()
    assert st.queue_overflows > 0 and st.overflow_bytes > 0
    assert st.capture_bytes == written == cap.stat().st_size
    assert len(decode_capture(cap)) == emu.counters().frames_sent


def test_stats_are_consistent_while_running(tmp_path: Path) -> None:
    """The link's rates are what arrived in its window: compared with what the emulator
    wrote in that window (its own record), not with the budget — a busy machine sends late,
    and the rates must say so."""
    from hardware.serial_link import _RATE_WINDOW_S as WINDOW_S

    emu = Emulator(link=tmp_path / "emu", duration_s=2.5)
    emu.open()
    with SerialLink(emu.path) as link:
        assert wait_for(lambda: link.state == "open", 5.0)
        emu.start()
        read = 0
        while read < 60:  # 1.5 s of stream time, however long it takes
            read += len(link.read_frames(0.05))
        now = time.monotonic()
        st = link.stats()
        sent = emu.sent_frames
        emu.stop()
    assert st.state == "open"
    recent = [r for r in sent if r.t_sent is not None and now - WINDOW_S <= r.t_sent <= now]
    lag = 0.25 * 40  # frames: what may still be in the pty or queue (a busy reader)
    assert abs(st.frames_per_s * WINDOW_S - len(recent)) <= lag, (st.frames_per_s, len(recent))
    wire = sum(len(encode_frame(r.frame)) for r in recent)
    assert abs(st.bytes_per_s * WINDOW_S - wire) <= lag * 204, (st.bytes_per_s, wire)
    assert st.bytes_total > 0 and st.queued_chunks >= 0 and st.frames_per_s > 0


def test_list_ports_includes_the_emulator(tmp_path: Path) -> None:
    link = tmp_path / "my-suit"
    with Emulator(link=link) as emu:
        ports = {p.device: p for p in list_ports(extra=[str(tmp_path / "configured")])}
        assert emu.path in ports
        p = ports[emu.path]
        assert p.kind == "emulator" and p.exists and p.target == emu.slave_path
        assert ports[str(tmp_path / "configured")].kind == "configured"
        assert not ports[str(tmp_path / "configured")].exists
        assert not any(d.startswith("/dev/pts") for d in ports)  # the link, not the pty
    assert emu.path not in {p.device for p in list_ports()}


# ------------------------------------------------------------------------------ capture file

def test_capture_sidecar_and_policy(tmp_path: Path) -> None:
    cap = tmp_path / "x.cap"
    with CaptureWriter(cap, mode="api2", port="/dev/ttyUSB0", fsync_interval_s=0.05) as w:
        w.write(b"\x7e\x00")
        assert cap.stat().st_size == 2  # unbuffered: in the OS before write() returns
        assert wait_for(lambda: w.fsyncs >= 1, 2.0)
    info = read_capture_info(cap)
    assert sidecar_path(cap) == tmp_path / "x.cap.json"
    assert info.format_version == CAPTURE_FORMAT_VERSION and info.xbee_mode == "api2"
    assert info.port == "/dev/ttyUSB0" and info.baudrate == 115200
    assert info.fsync_interval_s == 0.05 and "fsync" in info.flush_policy
    assert info.started_utc.endswith("+00:00")
    # Append-only: reopening continues the same file and records the second opening.
    with CaptureWriter(cap, mode="api2") as w:
        w.write(b"\x01")
    assert cap.read_bytes() == b"\x7e\x00\x01"
    assert len(read_capture_info(cap).opened_utc) == 2
    with pytest.raises(ValueError, match="mode"):
        CaptureWriter(cap, mode="at")


def test_truncated_capture_decodes_everything_before_the_cut(tmp_path: Path) -> None:
    from fusion.synthetic import walk
    from hardware.device import default_config, device_stream

    frames = [f for _, f in zip(range(30), device_stream(walk(seed=2).recording,
                                                         default_config("at")), strict=False)]
    wire = b"".join(encode_frame(f) for f in frames)
    cap = tmp_path / "cut.cap"
    with CaptureWriter(cap, mode="at") as w:
        for k in range(0, len(wire), 37):  # any chunking
            w.write(wire[k:k + 37])
    assert decode_capture(cap) == frames
    with open(cap, "r+b") as f:  # a power cut in the middle of the last frame
        f.truncate(len(wire) - 50)
    assert decode_capture(cap) == frames[:-1]
    assert decode_capture(cap, flush=True) == frames[:-1]
    os.truncate(cap, 0)
    assert decode_capture(cap) == []
