"""A capture begun and ended on a running serial link (issue 15, finding 11: connect to check
the suit, then record): the link reads on across both, and the capture holds exactly the run
of frames the live side decoded meanwhile — a contiguous run, the cut frame at its start
skipped — and its first data frame is the recording's time zero."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import pytest

from hardware.capture import decode_capture, first_data_timestamp_us
from hardware.emulator import Emulator
from hardware.frames import DataFrame, Frame
from hardware.serial_link import SerialLink


@pytest.fixture(autouse=True)
def _private_registry(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GAITDASH_EMULATOR_REGISTRY", str(tmp_path / "registry"))


def _read_until(link: SerialLink, got: list[Frame], cond: Callable[[], bool],
                timeout_s: float = 30) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "the link delivered too little"
        got.extend(link.read_frames(timeout=0.05))


def _data_seqs(frames: list[Frame]) -> list[int]:
    return [f.seq_unwrapped for f in frames if isinstance(f, DataFrame)]  # type: ignore[misc]


def test_a_capture_begun_mid_stream_holds_the_frames_seen_meanwhile(tmp_path: Path) -> None:
    emu = Emulator(mode="at", link=tmp_path / "suit.tty")
    emu.start()
    journal = tmp_path / "live.cap"
    try:
        link = SerialLink(emu.path, mode="at").start()  # no capture: checking the suit
        before: list[Frame] = []
        _read_until(link, before, lambda: len(_data_seqs(before)) >= 40)
        assert link.stats().capture_bytes == 0 and not journal.exists()
        link.begin_capture(journal)
        with pytest.raises(RuntimeError):
            link.begin_capture(tmp_path / "second.cap")  # one at a time
        during: list[Frame] = []
        _read_until(link, during, lambda: len(_data_seqs(during)) >= 80)
        link.end_capture()
        captured = journal.stat().st_size
        after: list[Frame] = []
        _read_until(link, after, lambda: len(_data_seqs(after)) >= 40)
        stats = link.stats()
        link.stop()
    finally:
        emu.stop()
    assert journal.stat().st_size == captured > 0  # nothing written after the end
    assert stats.state == "open" and stats.disconnects == 0  # it read on across both
    frames = before + during + after
    live = [f.seq_unwrapped for f in frames]  # configuration frames count too
    assert live == list(range(live[0], live[0] + len(live)))  # nothing lost on the way
    stored_frames = decode_capture(journal)
    stored = [f.seq for f in stored_frames]
    raw_live = [f.seq for f in frames]
    k = raw_live.index(stored[0])
    assert raw_live[k:k + len(stored)] == stored  # a contiguous run of the live frames …
    # … from the cut (the first frames read after it may have come before it, still queued)
    assert len(before) <= k <= len(before) + 3, (k, len(before))
    assert len(_data_seqs(stored_frames)) >= 80 - 3
    zero = first_data_timestamp_us(journal, mode="at")
    assert zero == next(f.timestamp_us for f in stored_frames if isinstance(f, DataFrame))
