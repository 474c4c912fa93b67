"""The device emulator: raw pty (with a cooked-mode control), stable link, pacing at the budget,
non-blocking writes, seeded faults, and ``gaitdash emulate`` as a process. Real ptys, no mocks,
every wait bounded."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hardware.emulator import Emulator, FaultInjector, Faults, open_raw_pty, point_link
from hardware.frames import SYNC, Frame
from hardware.ports import list_ports
from hardware.protocol import decode_all

REPO = Path(__file__).resolve().parents[1]
#: Bytes a cooked tty would mangle: CR (ICRNL), XON/XOFF (IXON), ^C (ISIG), ^D, ^Z, ^\\, NL.
SPECIAL = b"A\rB\x11C\x13D\x03E\x04F\x1aG\x1cH\nI\r\n"


@pytest.fixture(autouse=True)
def _private_registry(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GAITDASH_EMULATOR_REGISTRY", str(tmp_path / "registry"))


def read_for(fd: int, seconds: float) -> bytes:
    """Everything readable from ``fd`` within ``seconds`` (stops early on EOF/EIO)."""
    out = b""
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        ready, _, _ = select.select([fd], [], [], min(left, 0.05))
        if ready:
            try:
                data = os.read(fd, 4096)
            except OSError:
                break
            if not data:
                break
            out += data
    return out


# ------------------------------------------------------------------------------ raw mode

def test_a_fresh_pty_is_cooked_and_mangles_binary() -> None:
    """The control: without raw mode the special bytes do not arrive as sent."""
    master, slave = os.openpty()
    try:
        os.write(master, SPECIAL)
        got = read_for(slave, 0.3)
        echoed = read_for(master, 0.2)
    finally:
        os.close(master)
        os.close(slave)
    assert got != SPECIAL
    assert b"\r" not in got  # ICRNL: 0x0D became 0x0A
    assert b"\x03" not in got and b"\x11" not in got  # ISIG ate ^C (and flushed), IXON XON
    assert echoed  # ECHO: the line came back to the writer


def test_raw_pty_passes_every_byte_unchanged() -> None:
    master, slave, _ = open_raw_pty()
    try:
        data = SPECIAL + bytes(range(256)) * 4
        os.write(master, data)
        got = read_for(slave, 0.3)
        echoed = read_for(master, 0.1)
    finally:
        os.close(master)
        os.close(slave)
    assert got == data
    assert echoed == b""


def test_emulator_stream_is_binary_clean_through_pyserial(tmp_path: Path) -> None:
    """Frames full of 0x0D/0x11/0x13/0x03 bytes decode intact through the emulator's pty."""
    import serial

    with (Emulator(link=tmp_path / "emu", duration_s=1.0) as emu,
          serial.Serial(emu.path, 115200, timeout=0.05) as port):
        data = b""
        end = time.monotonic() + 3.0
        while not emu.wait(0) and time.monotonic() < end:
            data += port.read(4096)
        data += port.read(4096)
    frames = decode_all(data)
    sent = {r.seq: r.frame for r in emu.sent_frames}
    assert len(frames) >= 35 and all(sent[f.seq] == f for f in frames)
    assert any(b in data for b in (b"\r", b"\x11", b"\x13", b"\x03"))


# ------------------------------------------------------------------------------ the link path

def test_stable_link_is_replaced_atomically(tmp_path: Path) -> None:
    link = tmp_path / "dev"
    point_link(link, "/dev/pts/998")
    point_link(link, "/dev/pts/999")
    assert os.readlink(link) == "/dev/pts/999"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dev"]  # no temp name left behind
    (tmp_path / "file").write_text("x")
    with pytest.raises(FileExistsError):
        point_link(tmp_path / "file", "/dev/pts/1")


def test_link_follows_reconnects_and_is_removed_on_stop(tmp_path: Path) -> None:
    link = tmp_path / "emu"
    emu = Emulator(link=link, faults=Faults(disconnect_every_s=0.5, disconnect_s=0.2))
    emu.start()
    try:
        first = emu.slave_path
        assert first is not None and os.readlink(link) == first and os.path.exists(link)
        # During the unplug the link is gone, as a USB adapter's device node goes (left
        # dangling at the old /dev/pts/N it resolved to the next pty of that number — another
        # emulator's on a busy machine); afterwards it resolves again.
        deadline = time.monotonic() + 3.0
        while emu.counters().disconnects < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert emu.counters().disconnects == 1
        assert emu.slave_path is None and not os.path.lexists(link)
        while emu.counters().connections < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert emu.counters().connections == 2
        assert os.readlink(link) == emu.slave_path and os.path.exists(link)
        registry = list((tmp_path / "registry").iterdir())
        assert len(registry) == 1
    finally:
        emu.stop()
    assert not os.path.lexists(link)
    assert list((tmp_path / "registry").iterdir()) == []
    assert emu.error is None


# ------------------------------------------------------------------------------ timing

@pytest.mark.parametrize(("mode", "rate", "bytes_per_s"),
                         [("at", 40.0, 8156.0), ("api2", 200 / 6, 7850.0)])
def test_pacing_matches_the_budget(tmp_path: Path, mode: str, rate: float,
                                   bytes_per_s: float) -> None:
    """Frames at the budget's rate; each frame's bytes spread at 11 520 B/s, not in one burst."""
    with Emulator(mode=mode, link=tmp_path / "emu", duration_s=1.5) as emu:  # type: ignore[arg-type]
        reader = os.open(emu.path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        arrivals: list[tuple[float, int]] = []
        try:
            end = time.monotonic() + 4.0
            while not emu.wait(0) and time.monotonic() < end:
                ready, _, _ = select.select([reader], [], [], 0.05)
                if ready:
                    arrivals.append((time.monotonic(), len(os.read(reader, 4096))))
        finally:
            os.close(reader)
        sent = [r for r in emu.sent_frames if r.t_sent is not None]
    assert emu.frame_rate_hz == pytest.approx(rate)
    live = [r.t_sent for r in sent if r.frame.__class__.__name__ == "DataFrame"]
    assert live[-1] is not None and live[0] is not None
    assert (len(live) - 1) / (live[-1] - live[0]) == pytest.approx(rate, rel=0.03)
    t = np.array([a[0] for a in arrivals])
    n = np.array([a[1] for a in arrivals])
    assert n.sum() / (t[-1] - t[0]) == pytest.approx(bytes_per_s, rel=0.1)
    # Within a frame the bytes trickle in: most reads get a small part of a frame.
    assert np.median(n) < 100


def test_writes_never_block_when_nobody_reads(tmp_path: Path) -> None:
    """With no reader the pty fills (≈ 20 kB on Linux), then bytes are dropped and counted
    while the device keeps its clock."""
    with Emulator(link=tmp_path / "emu") as emu:
        end = time.monotonic() + 15.0
        while emu.counters().bytes_unwritten == 0 and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(0.3)
    c = emu.counters()
    assert c.bytes_unwritten > 0 and c.bytes_written > 10_000
    assert c.frames_sent == c.frames_generated
    late = [r for r in emu.sent_frames if r.unwritten]
    assert late and not late[-1].intact
    live = [r.t_sent for r in emu.sent_frames
            if r.t_sent is not None and r.frame.__class__.__name__ == "DataFrame"]
    # Real time, never blocked: 40 frames/s throughout, also while the pty is full.
    assert (len(live) - 1) / (live[-1] - live[0]) == pytest.approx(40.0, rel=0.03)


# ------------------------------------------------------------------------------ faults

def test_fault_injection_is_seeded_and_counted() -> None:
    data = SYNC + bytes(range(201))
    faults = Faults(garbage=0.01, drop=0.01, bitflip=0.01)
    a, b = FaultInjector(faults, 3, "at"), FaultInjector(faults, 3, "at")
    runs_a = [a.apply(data) for _ in range(300)]
    runs_b = [b.apply(data) for _ in range(300)]
    assert [r[0] for r in runs_a] == [r[0] for r in runs_b]
    other = [FaultInjector(faults, 4, "at").apply(data)[0] for _ in range(3)]
    assert other != [r[0] for r in runs_a[:3]]
    n = 300 * len(data)
    flips = sum(r[1].flipped for r in runs_a)
    drops = sum(r[1].dropped for r in runs_a)
    junk = sum(r[1].garbage for r in runs_a)
    assert flips == pytest.approx(0.01 * n, rel=0.2)
    assert drops == pytest.approx(0.01 * n, rel=0.2)
    assert junk > 0.01 * n  # 1-4 bytes per insertion, some with a sync prefix
    assert sum(len(out) for out, _ in runs_a) == n - drops + junk
    assert all(inj.damaged for _, inj in runs_a if inj.flipped or inj.dropped)
    clean_out, clean = FaultInjector(Faults(), 0, "at").apply(data)
    assert clean_out == data and not clean.damaged


def test_fault_arguments_are_validated() -> None:
    with pytest.raises(ValueError):
        Faults(drop=1.5)
    with pytest.raises(ValueError):
        Faults(stall_every_s=1.0, stall_s=2.0)
    with pytest.raises(ValueError):
        Emulator(mode="api3")  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ the CLI

def _first_line(proc: subprocess.Popen[str], timeout: float) -> str:
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    assert ready, "gaitdash emulate printed nothing"
    return proc.stdout.readline().rstrip("\n")


def test_cli_prints_the_path_first_and_cleans_up_on_sigterm(tmp_path: Path) -> None:
    from hardware.serial_link import SerialLink

    link = tmp_path / "cli-emu"
    env = {**os.environ, "GAITDASH_EMULATOR_REGISTRY": str(tmp_path / "registry"),
           "PYTHONUNBUFFERED": "0"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "emulate", "--link", str(link), "--mode", "api1",
         "--seed", "3", "--duration", "60"],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert _first_line(proc, 20.0) == str(link)
        assert os.readlink(link).startswith("/dev/pts/")
        assert str(link) in {p.device for p in list_ports()}
        with pytest.raises(FileExistsError, match="running emulator"):
            Emulator(link=link).open()  # a second emulator may not steal the link
        assert os.path.exists(link)
        with SerialLink(str(link), mode="api1") as serial_link:
            frames: list[Frame] = []
            end = time.monotonic() + 5.0
            while len(frames) < 10 and time.monotonic() < end:
                frames += serial_link.read_frames(0.05)
        assert len(frames) >= 10
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=5.0)
    assert proc.returncode == 0, err
    assert "sent" in out
    assert not os.path.lexists(link)
    assert list((tmp_path / "registry").iterdir()) == []


def test_cli_rejects_bad_fault_arguments(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli", "emulate", "--link", str(tmp_path / "x"),
         "--drop", "2"], cwd=REPO, capture_output=True, text=True, timeout=30.0)
    assert proc.returncode == 2 and "drop" in proc.stderr
    assert not os.path.lexists(tmp_path / "x")
