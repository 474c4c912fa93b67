"""XBee transport: API frames (AP=1, AP=2), RX packets, per-source reassembly."""

from __future__ import annotations

import dataclasses
import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.protocol import DataFrame, Frame, FrameType, ModuleBlock, encode_frame
from hardware.xbee import (
    API_MODEM_STATUS,
    API_TX_STATUS,
    ApiDecoder,
    RadioAddress,
    XBeeReceiver,
    api_checksum,
    encode_api_frame,
    escape,
    packetise,
    rx16_packet,
    rx64_packet,
    transport_encode,
    unescape,
)

PROPERTY = settings(derandomize=True, deadline=None, max_examples=150)
SPECIAL = (0x7E, 0x7D, 0x11, 0x13)

nasty_bytes = st.lists(st.one_of(st.sampled_from([*SPECIAL, 0x00, 0xFF, 0x5E, 0x5D, 0x20]),
                                 st.integers(0, 255)), max_size=100).map(bytes)


def split(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    return [data[a:b] for a, b in itertools.pairwise([0, *points, len(data)])]


def seven_module_frames(n: int, seq0: int = 0) -> list[Frame]:
    """n consecutive 7-module LIVE frames (203 bytes each) full of escapable bytes."""
    out: list[Frame] = []
    for k in range(n):
        v = 0x7E7D + k
        block = ModuleBlock((v, 0x1113, -v), (0x7E, 0x7D, 0x13), (0x1111, 5, 6),
                            (16384, 0, 0, k), 0x11)
        out.append(DataFrame(FrameType.LIVE, (seq0 + k) & 0xFFFF, 25_000 * k,
                             {m: dataclasses.replace(block, status=m) for m in range(7)}))
    return out


def api_packets(stream: bytes, source: int, escaped: bool, size: int = 100) -> list[bytes]:
    """The PC-side radio's API frames for ``stream``, one per RX packet."""
    return [encode_api_frame(rx16_packet(source, stream[k:k + size]), escaped=escaped)
            for k in range(0, len(stream), size)]


# ------------------------------------------------------------------------- API frames

def test_api_frame_datasheet_examples() -> None:
    """Digi's examples: AT command NJ (checksum 0x0D) and the AP=2 escaping of 0x11."""
    assert encode_api_frame(bytes.fromhex("08524e4a"), escaped=False) == \
        bytes.fromhex("7e000408524e4a0d")
    assert encode_api_frame(bytes.fromhex("2311"), escaped=True) == bytes.fromhex("7e0002237d31cb")
    assert api_checksum(bytes.fromhex("2311")) == 0xCB


def test_escaping_covers_length_and_checksum() -> None:
    data = bytes([0x81]) + bytes(0x7D - 1)  # length 0x007D must itself be escaped
    wire = encode_api_frame(data, escaped=True)
    assert wire[:4] == bytes([0x7E, 0x00, 0x7D, 0x5D])
    assert unescape(wire[1:]) == encode_api_frame(data, escaped=False)[1:]


@PROPERTY
@given(nasty_bytes)
def test_escape_round_trip(data: bytes) -> None:
    e = escape(data)
    assert unescape(e) == data
    assert not any(b in e for b in (b"\x7e", b"\x11", b"\x13"))
    assert e.count(b"\x7d") == sum(data.count(bytes([b])) for b in SPECIAL)


def test_unescape_incomplete() -> None:
    assert unescape(b"\x01\x7d") is None


@PROPERTY
@given(st.lists(nasty_bytes, min_size=1, max_size=8), st.booleans(),
       st.lists(st.integers(0, 3000), max_size=10), st.integers(0, 0xFFFF))
def test_api_round_trip_any_chunking(payloads: list[bytes], escaped: bool, cuts: list[int],
                                     source: int) -> None:
    wire = b"".join(encode_api_frame(rx16_packet(source, p, rssi=55), escaped=escaped)
                    for p in payloads)
    d = ApiDecoder(escaped=escaped)
    out = [pair for chunk in split(wire, cuts) for pair in d.feed(chunk)]
    assert out == [(RadioAddress(source, 16), p) for p in payloads]
    s = d.stats
    assert s.rx_packets == s.frames_ok == len(payloads) and s.checksum_errors == 0
    assert d.rssi[RadioAddress(source, 16)] == 55


def test_rx_packet_layouts() -> None:
    assert rx16_packet(0x1234, b"ab", rssi=0x28, options=2) == bytes.fromhex("81123428026162")
    assert rx64_packet(0x0013A20040A1B2C3, b"z") == bytes.fromhex("800013a20040a1b2c328007a")
    with pytest.raises(ValueError, match="exceeds"):
        rx16_packet(1, bytes(101))
    with pytest.raises(ValueError, match="16-bit"):
        rx16_packet(0x10000, b"")
    with pytest.raises(ValueError, match="1 … 65535"):
        encode_api_frame(b"", escaped=False)


@pytest.mark.parametrize("escaped", [False, True])
def test_64_bit_sources(escaped: bool) -> None:
    wire = packetise(b"hello world", 0x0013A20040A1B2C3, escaped=escaped, addr64=True,
                     max_payload=4)
    out = ApiDecoder(escaped=escaped).feed(wire)
    assert b"".join(p for _, p in out) == b"hello world"
    assert {s for s, _ in out} == {RadioAddress(0x0013A20040A1B2C3, 64)}
    assert str(out[0][0]) == "0013A20040A1B2C3" and str(RadioAddress(0x42, 16)) == "0042"


@pytest.mark.parametrize("escaped", [False, True])
def test_checksum_failures_are_skipped_and_counted(escaped: bool) -> None:
    frames = [encode_api_frame(rx16_packet(7, bytes([0x7E, k, 0x7D])), escaped=escaped)
              for k in range(5)]
    bad = bytearray(frames[2])
    bad[-1] ^= 0x01  # the checksum (never an escaped byte here)
    d = ApiDecoder(escaped=escaped)
    out = d.feed(b"".join([frames[0], frames[1], bytes(bad), frames[3], frames[4]]))
    assert [p[1] for _, p in out] == [0, 1, 3, 4]
    assert d.stats.checksum_errors == 1


@pytest.mark.parametrize("escaped", [False, True])
def test_garbage_and_truncation_between_api_frames(escaped: bool) -> None:
    good = [encode_api_frame(rx16_packet(3, bytes([k]) * 10), escaped=escaped) for k in range(3)]
    junk = b"\x00\x01\x02"
    cut = good[1][:8]  # a truncated frame: the radio's UART lost the rest
    d = ApiDecoder(escaped=escaped)
    out = d.feed(junk + good[0] + cut + good[1] + junk + good[2])
    d.flush()
    assert [p for _, p in out] == [bytes([k]) * 10 for k in range(3)]
    s = d.stats
    assert s.bytes_skipped >= 2 * len(junk)
    assert s.truncated + s.checksum_errors + s.length_errors >= 1


@pytest.mark.parametrize("escaped", [False, True])
def test_unknown_api_types_are_ignored(escaped: bool) -> None:
    tx_status = encode_api_frame(bytes([API_TX_STATUS, 0x01, 0x00]), escaped=escaped)
    modem = encode_api_frame(bytes([API_MODEM_STATUS, 0x00]), escaped=escaped)
    at_response = encode_api_frame(bytes.fromhex("8801424400") + b"\x7e", escaped=escaped)
    fs = seven_module_frames(3)
    packets = api_packets(b"".join(map(encode_frame, fs)), 9, escaped)
    wire = b"".join(itertools.chain.from_iterable(
        (p, tx_status, modem) if k % 2 else (p, at_response) for k, p in enumerate(packets)))
    rx = XBeeReceiver("api2" if escaped else "api1")
    assert rx.feed(wire) == fs
    st_ = rx.stats
    assert st_.transport is not None and st_.transport.other_frames == len(packets) + len(
        packets) // 2 and st_.checksum_errors == 0


def test_malformed_rx_packet_is_counted() -> None:
    d = ApiDecoder(escaped=True)
    assert d.feed(encode_api_frame(bytes([0x81, 0x00]), escaped=True)) == []
    assert d.stats.malformed == 1


# --------------------------------------------------------------------------- receiver

def test_at_mode_is_the_identity() -> None:
    fs = seven_module_frames(4)
    stream = b"".join(map(encode_frame, fs))
    assert transport_encode(stream, "at") == stream
    rx = XBeeReceiver("at")
    assert rx.feed_with_source(stream) == [(None, f) for f in fs]
    assert rx.stats.transport is None and rx.stats.frames_ok == 4 and rx.sources == (None,)


@PROPERTY
@given(st.lists(st.booleans(), min_size=40, max_size=40), st.booleans(),
       st.lists(st.integers(0, 20_000), max_size=6))
def test_two_interleaved_sources_are_reassembled(order: list[bool], escaped: bool,
                                                 cuts: list[int]) -> None:
    """Two suits, 7-module frames over 100-byte packets (3 per frame), arbitrarily interleaved
    at packet granularity and chunked arbitrarily: each suit's frames come out whole."""
    suits = {0x0001: seven_module_frames(4, seq0=100), 0x0BEE: seven_module_frames(4, seq0=9)}
    queues = {s: api_packets(b"".join(map(encode_frame, fs)), s, escaped)
              for s, fs in suits.items()}
    wire = bytearray()
    a, b = (list(reversed(q)) for q in queues.values())
    for pick_a in itertools.chain(order, itertools.repeat(True)):
        if not a and not b:
            break
        src = a if (pick_a and a) or not b else b
        wire += src.pop()
    rx = XBeeReceiver("api2" if escaped else "api1")
    got = [pair for chunk in split(bytes(wire), cuts) for pair in rx.feed_with_source(chunk)]
    for s, fs in suits.items():
        assert [f for src, f in got if src == RadioAddress(s, 16)] == fs
    st_ = rx.stats
    assert st_.frames_ok == 8 and st_.dropped_frames == 0 and st_.crc_errors == 0
    assert set(st_.per_source) == {RadioAddress(1, 16), RadioAddress(0x0BEE, 16)}
    assert all(v.frames_ok == 4 for v in st_.per_source.values())


@pytest.mark.parametrize("mode", ["api1", "api2"])
def test_a_lost_rx_packet_drops_its_frame_only(mode: str) -> None:
    """Frame 1 occupies bytes 203 … 405 of the stream; packet 3 (bytes 300 … 399) lies inside
    it. Losing that packet loses frame 1; frame 2, starting in packet 4, is intact."""
    fs = seven_module_frames(5)
    packets = api_packets(b"".join(map(encode_frame, fs)), 0x22, mode == "api2")
    del packets[3]
    rx = XBeeReceiver(mode)  # type: ignore[arg-type]
    assert rx.feed(b"".join(packets)) == [fs[0], *fs[2:]]
    s = rx.stats
    assert s.dropped_frames == 1 and s.crc_errors + s.frames.length_errors >= 1


@PROPERTY
@given(st.integers(0, 1000), st.booleans())
def test_losing_any_packet_never_yields_a_wrong_frame(which: int, escaped: bool) -> None:
    fs = seven_module_frames(6)
    packets = api_packets(b"".join(map(encode_frame, fs)), 5, escaped, size=64)
    del packets[which % len(packets)]
    rx = XBeeReceiver("api2" if escaped else "api1")
    out = rx.feed(b"".join(packets)) + [f for _, f in rx.flush()]
    it = iter(fs)
    assert all(any(f == g for g in it) for f in out)
    assert len(out) >= len(fs) - 2
    if out and out[0] == fs[0] and out[-1] == fs[-1]:
        assert rx.stats.dropped_frames == len(fs) - len(out)


def test_packetise_sizes_and_transport_encode() -> None:
    stream = bytes(range(250))
    wire = packetise(stream, 1, escaped=False)
    assert len(wire) == 250 + 3 * 9  # 9 bytes of API and RX header per packet
    assert transport_encode(stream, "api1") == wire
    assert ApiDecoder(escaped=True).feed(transport_encode(stream, "api2"))[-1][1] == \
        stream[200:]
    with pytest.raises(ValueError, match="max_payload"):
        packetise(stream, 1, escaped=False, max_payload=101)
    with pytest.raises(ValueError, match="unknown XBee mode"):
        XBeeReceiver("api3")  # type: ignore[arg-type]


def test_source_limit_evicts_idle_decoders() -> None:
    rx = XBeeReceiver("api2", max_sources=2)
    good = seven_module_frames(1)
    rx.feed(packetise(b"noise", 0x10, escaped=True))  # a source that never yields a frame
    rx.feed(packetise(encode_frame(good[0]), 0x20, escaped=True))
    assert rx.feed(packetise(encode_frame(good[0]), 0x30, escaped=True)) == good
    assert set(rx.sources) == {RadioAddress(0x20, 16), RadioAddress(0x30, 16)}
    rx.feed(packetise(b"more", 0x40, escaped=True))  # both remaining sources are productive
    assert rx.stats.sources_rejected == 1
    assert rx.stats.frames.bytes_skipped >= len(b"noise")  # the evicted source's counts remain


api_garbage = st.lists(st.one_of(st.binary(max_size=12), st.sampled_from(
    [b"\x7d", b"\x7e", b"\x7e\x00", b"\x7e\x00\x05\x81", b"\x7e\x7d", b"\x11\x13"])),
    max_size=4).map(b"".join)


@PROPERTY
@given(st.lists(nasty_bytes, min_size=1, max_size=6), st.lists(api_garbage, min_size=7,
                                                               max_size=7),
       st.lists(st.integers(0, 3000), max_size=6))
def test_ap2_garbage_between_api_frames_loses_no_packet(payloads: list[bytes],
                                                        junk: list[bytes],
                                                        cuts: list[int]) -> None:
    """In AP=2 a raw 0x7E always starts a frame, so garbage (even a trailing escape byte or a
    bogus start) can never reach into the next real frame."""
    frames = [encode_api_frame(rx16_packet(0x4242, p), escaped=True) for p in payloads]
    wire = b"".join(g + f for g, f in zip(junk, frames, strict=False)) + junk[-1]
    d = ApiDecoder(escaped=True)
    got = [p for chunk in split(wire, cuts) for s, p in d.feed(chunk)
           if s == RadioAddress(0x4242, 16)]
    it = iter(got)
    assert all(any(p == g for g in it) for p in payloads)  # all real packets, in order


@pytest.mark.parametrize("escaped", [False, True])
def test_garbage_ending_in_an_escape_byte(escaped: bool) -> None:
    frames = [encode_api_frame(rx16_packet(3, bytes([k]) * 4), escaped=escaped) for k in range(3)]
    d = ApiDecoder(escaped=escaped)
    out = d.feed(frames[0] + b"\x01\x7d" + frames[1] + b"\x7d" + frames[2])
    assert [p for _, p in out] == [bytes([k]) * 4 for k in range(3)]
