"""Wire protocol v1: encoding per PROTOCOL.md, and the decoder's guarantees (section 6)."""

from __future__ import annotations

import binascii
import dataclasses
import itertools
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hardware.frames
from hardware import protocol
from hardware.protocol import (
    MAX_FRAME_SIZE,
    SYNC,
    ConfigFrame,
    DataFrame,
    DeviceConfig,
    Frame,
    FrameDecoder,
    FrameType,
    ModuleBlock,
    crc16,
    data_frame_size,
    decode_all,
    encode_frame,
)

PROPERTY = settings(derandomize=True, deadline=None, max_examples=200)
FRAME_INTERVAL_US = 25_000  # 40 Hz

# ------------------------------------------------------------------------------ strategies

i16 = st.integers(-32768, 32767)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
u8 = st.integers(0, 0xFF)
blocks = st.builds(ModuleBlock, st.tuples(i16, i16, i16), st.tuples(i16, i16, i16),
                   st.tuples(i16, i16, i16), st.tuples(i16, i16, i16, i16), u8)
data_frames = st.builds(DataFrame, st.sampled_from([FrameType.LIVE, FrameType.RAW]), u16, u32,
                        st.dictionaries(st.integers(0, 6), blocks, max_size=7))
configs = st.builds(
    DeviceConfig, device_id=u32, firmware_version=u16, sample_rate_hz=u16, stream_divider=u8,
    stream_type=st.sampled_from([FrameType.LIVE, FrameType.RAW]), gyro_range_dps=u16,
    accel_range_g=u8, dlpf_cfg=u8, mag_gain_code=u8, mag_rate_code=u8, quat_format=u8,
    mag_axis_map=st.tuples(*[st.integers(-128, 127)] * 3), module_mask=st.integers(0, 0x7F),
    xbee_mode=u8)
config_frames = st.builds(ConfigFrame, u16, u32, configs)
frames = st.one_of(data_frames, config_frames)


def renumber(fs: list[Frame], seq0: int = 0, t0: int = 1_000_000) -> list[Frame]:
    """Consecutive sequence numbers and 40 Hz timestamps (wrapping), as a device sends them."""
    return [dataclasses.replace(f, seq=(seq0 + k) & 0xFFFF,
                                timestamp_us=(t0 + k * FRAME_INTERVAL_US) & 0xFFFFFFFF)
            for k, f in enumerate(fs)]


streams = st.builds(renumber, st.lists(frames, min_size=1, max_size=12), u16, u32)


def one_module_frame(seq: int, ts: int = 0, module: int = 0) -> DataFrame:
    block = ModuleBlock((1, -2, 3), (4, 5, -6), (7, 8, 9), (16384, 0, 0, 0), 0x11)
    return DataFrame(FrameType.LIVE, seq, ts, {module: block})


def sequence(n: int, seq0: int = 0, t0: int = 0) -> list[Frame]:
    return renumber([one_module_frame(0, 0, k % 7) for k in range(n)], seq0, t0)


def split(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    edges = [0, *points, len(data)]
    return [data[a:b] for a, b in itertools.pairwise(edges)]


def feed_chunks(chunks: list[bytes], decoder: FrameDecoder | None = None) -> list[Frame]:
    d = decoder or FrameDecoder()
    out: list[Frame] = []
    for c in chunks:
        out += d.feed(c)
    return out + d.flush()


# ---------------------------------------------------------------------------- the layout

def test_crc_check_value() -> None:
    assert binascii.crc_hqx(b"123456789", 0xFFFF) == 0x29B1
    assert crc16(b"123456789") == 0x29B1


def test_reexports_are_the_frame_types() -> None:
    for name in ("DataFrame", "ConfigFrame", "DeviceConfig", "ModuleBlock", "FrameType",
                 "Status", "SYNC", "MAX_FRAME_SIZE"):
        assert getattr(protocol, name) is getattr(hardware.frames, name)


def test_encoding_matches_the_spec_byte_for_byte() -> None:
    """A frame assembled by hand from PROTOCOL.md section 2/3, not by the encoder."""
    block = ModuleBlock((1, -2, 300), (-32768, 32767, 0), (-4096, 5, 6), (16384, -1, 2, -3), 0x15)
    frame = DataFrame(FrameType.RAW, 0xBEEF, 0x01020304, {2: block})
    body = struct.pack("<13hB", 1, -2, 300, -32768, 32767, 0, -4096, 5, 6, 16384, -1, 2, -3,
                       0x15)
    head = bytes([0x13]) + struct.pack("<HHIB", 7 + 27, 0xBEEF, 0x01020304, 0b100)
    expected = b"\xa5\x5a" + head + body + struct.pack("<H", crc16(head + body))
    assert encode_frame(frame) == expected
    assert decode_all(expected) == [frame]


def test_frame_sizes() -> None:
    seven = DataFrame(FrameType.LIVE, 0, 0, {m: one_module_frame(0).modules[0] for m in range(7)})
    assert len(encode_frame(seven)) == data_frame_size(7) == 203
    assert len(encode_frame(one_module_frame(0))) == data_frame_size(1) == 41
    assert len(encode_frame(DataFrame(FrameType.LIVE, 0, 0, {}))) == 14
    assert len(encode_frame(ConfigFrame(0, 0, DeviceConfig()))) == 36  # PROTOCOL.md section 1
    assert MAX_FRAME_SIZE == 505


def test_config_body_layout() -> None:
    cfg = DeviceConfig(device_id=0xA1B2C3D4, gyro_range_dps=2000, mag_axis_map=(2, -1, 3),
                       module_mask=0x41, xbee_mode=2)
    wire = encode_frame(ConfigFrame(7, 8, cfg))
    assert wire[2] == 0x12 and wire[11] == 0  # version 1, type CONFIG; mask 0
    body = wire[12:-2]
    assert body[:4] == bytes.fromhex("d4c3b2a1") and body[10:12] == (2000).to_bytes(2, "little")
    assert body[17:20] == bytes([2, 0xFF, 3]) and body[20] == 0x41 and body[21] == 2


@pytest.mark.parametrize(("frame", "match"), [
    (one_module_frame(65536), "seq"),
    (one_module_frame(0, -1), "timestamp_us"),
    (one_module_frame(0, 1 << 32), "timestamp_us"),
    (one_module_frame(0, 0, 7), "module index"),
    (DataFrame(FrameType.LIVE, 0, 0, {0: ModuleBlock((32768, 0, 0), (0, 0, 0), (0, 0, 0),
                                                     (0, 0, 0, 0), 0)}), r"motion\[0\]"),
    (DataFrame(FrameType.LIVE, 0, 0, {1: ModuleBlock((0, 0, 0), (0, 0, 0), (0, 0, 0),
                                                     (0, 0, 0, 0), 256)}), "status"),
    (DataFrame(FrameType.LIVE, 0, 0, {1: ModuleBlock((0, 0, 0), (0, 0, 0), (0, 0),  # type: ignore[arg-type]
                                                     (0, 0, 0, 0), 0)}), "mag_xzy"),
    (DataFrame(FrameType.CONFIG, 0, 0, {}), "LIVE or RAW"),
    (ConfigFrame(0, 0, DeviceConfig(device_id=-1)), "device_id"),
    (ConfigFrame(0, 0, DeviceConfig(gyro_range_dps=70000)), "gyro_range_dps"),
    (ConfigFrame(0, 0, DeviceConfig(mag_axis_map=(1, 2, 300))), "mag_axis_map"),
    (ConfigFrame(0, 0, DeviceConfig(module_mask=0x80)), "module_mask"),
    (ConfigFrame(0, 0, DeviceConfig(stream_type=FrameType.CONFIG)), "stream_type"),
])
def test_encode_rejects_out_of_range_fields(frame: Frame, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        encode_frame(frame)


# ------------------------------------------------------------------------- round trips

@PROPERTY
@given(frames)
def test_round_trip_any_frame(frame: Frame) -> None:
    out = decode_all(encode_frame(frame))
    assert out == [frame]
    assert out[0].seq_unwrapped == frame.seq and out[0].time_unwrapped_us == frame.timestamp_us


@PROPERTY
@given(streams, st.lists(st.integers(0, 10_000), max_size=20))
def test_decoding_is_independent_of_chunking(fs: list[Frame], cuts: list[int]) -> None:
    data = b"".join(map(encode_frame, fs))
    whole = decode_all(data)
    assert whole == fs
    pieces = feed_chunks(split(data, cuts))
    assert pieces == fs
    assert [f.seq_unwrapped for f in pieces] == [f.seq_unwrapped for f in whole]
    assert [f.time_unwrapped_us for f in pieces] == [f.time_unwrapped_us for f in whole]


garbage = st.lists(st.one_of(st.binary(max_size=24), st.just(SYNC), st.just(SYNC + b"\x11"),
                             st.just(b"\xa5"), st.just(SYNC + b"\x11\x22\x00")),
                   max_size=6).map(b"".join)


@PROPERTY
@given(streams, st.lists(garbage, min_size=13, max_size=13),
       st.lists(st.integers(0, 10_000), max_size=8))
def test_garbage_between_frames_loses_nothing(fs: list[Frame], junk: list[bytes],
                                              cuts: list[int]) -> None:
    data = b"".join(g + encode_frame(f) for g, f in zip(junk, fs, strict=False)) + junk[-1]
    d = FrameDecoder()
    assert feed_chunks(split(data, cuts), d) == fs
    s = d.stats
    assert s.frames_ok == len(fs) and s.crc_errors <= s.false_syncs
    assert s.bytes_in == len(data) == s.bytes_framed + s.bytes_skipped + s.bytes_buffered
    assert s.bytes_framed == sum(len(encode_frame(f)) for f in fs)


@st.composite
def forged_headers(draw: st.DrawFn) -> bytes:
    """A sync + plausible header followed by a wrong CRC, or a truncated real frame."""
    wire = encode_frame(draw(frames))
    if draw(st.booleans()):
        bad = bytearray(wire)
        bad[-1 - draw(st.integers(0, 1))] ^= 1 << draw(st.integers(0, 7))
        return bytes(bad)
    return wire[:draw(st.integers(2, len(wire) - 1))]


@PROPERTY
@given(forged_headers(), streams, st.lists(st.integers(0, 10_000), max_size=8))
def test_a_forged_header_swallows_no_intact_frame(forged: bytes, fs: list[Frame],
                                                  cuts: list[int]) -> None:
    data = forged + b"".join(map(encode_frame, fs))
    d = FrameDecoder()
    assert feed_chunks(split(data, cuts), d) == fs
    assert d.stats.false_syncs >= 1


def test_a_false_sync_resumes_at_the_next_byte() -> None:
    """A forged header claiming a 7-module body, right in front of a short intact frame:
    after the CRC fails the intact frame inside the claimed span is found."""
    forged = SYNC + struct.pack("<BHHIB", 0x11, 196, 0, 0, 0x7F)
    good = encode_frame(one_module_frame(5, 100))
    filler = encode_frame(one_module_frame(6, 200)) * 6
    d = FrameDecoder()
    out = d.feed(forged + good + filler)
    assert [f.seq for f in out] == [5, 6]  # the filler repeats one frame: a duplicate
    s = d.stats
    assert s.crc_errors == 1 and s.false_syncs == 1 and s.duplicates == 5


@PROPERTY
@given(streams, st.integers(0, 1 << 20))
def test_a_flipped_bit_never_yields_a_wrong_frame(fs: list[Frame], where: int) -> None:
    data = bytearray(b"".join(map(encode_frame, fs)))
    bit = where % (8 * len(data))
    data[bit // 8] ^= 1 << (bit % 8)
    d = FrameDecoder()
    out = d.feed(bytes(data)) + d.flush()
    assert len(out) >= len(fs) - 1  # CRC-16 catches every single-bit error: one frame lost
    it = iter(fs)
    assert all(any(f == g for g in it) for f in out)  # an ordered subsequence of the originals
    missing_inside = len(fs) - len(out) if out and out[0] == fs[0] and out[-1] == fs[-1] else 0
    assert d.stats.dropped_frames == missing_inside


@PROPERTY
@given(st.binary(max_size=2000), st.lists(st.integers(0, 5000), max_size=10))
def test_arbitrary_bytes_never_raise_and_the_buffer_stays_bounded(data: bytes,
                                                                  cuts: list[int]) -> None:
    d = FrameDecoder()
    for chunk in split(SYNC.join([data, data[::-1]]), cuts):
        d.feed(chunk)
        assert d.buffered < MAX_FRAME_SIZE
    d.flush()
    s = d.stats
    assert s.bytes_in == s.bytes_framed + s.bytes_skipped and s.bytes_buffered == 0


def test_buffer_bound_while_waiting_for_a_long_frame() -> None:
    forged = SYNC + struct.pack("<BHHIB", 0x11, 196, 0, 0, 0x7F)
    d = FrameDecoder()
    for _ in range(100):
        d.feed(forged)
        assert d.buffered < MAX_FRAME_SIZE
    assert d.stats.crc_errors > 0


# ------------------------------------------------------------------ sequence and time

def test_sequence_wrap_is_continuous_without_drops() -> None:
    fs = sequence(40, seq0=65520, t0=5)
    d = FrameDecoder()
    out = d.feed(b"".join(map(encode_frame, fs)))
    assert [f.seq_unwrapped for f in out] == list(range(65520, 65560))
    assert out[20].seq == 4
    assert d.stats.dropped_frames == 0 and d.stats.resets == 0


def test_timestamp_wrap_is_continuous() -> None:
    t0 = (1 << 32) - 3 * FRAME_INTERVAL_US - 7
    fs = sequence(10, seq0=3, t0=t0)
    out = decode_all(b"".join(map(encode_frame, fs)))
    assert out[4].timestamp_us < out[3].timestamp_us  # the raw counter wrapped
    assert [f.time_unwrapped_us for f in out] == [t0 + k * FRAME_INTERVAL_US for k in range(10)]


@PROPERTY
@given(st.integers(0, 0xFFFF), st.sets(st.integers(1, 58), max_size=30))
def test_gaps_count_the_removed_frames(seq0: int, removed: set[int]) -> None:
    fs = sequence(60, seq0=seq0, t0=123)
    kept = [f for k, f in enumerate(fs) if k not in removed]
    d = FrameDecoder()
    out = d.feed(b"".join(map(encode_frame, kept)))
    assert out == kept
    assert d.stats.dropped_frames == len(removed) and d.stats.resets == 0
    assert [f.seq_unwrapped for f in out] == [seq0 + k for k in range(60) if k not in removed]


def test_a_device_restart_is_a_reset_not_65000_drops() -> None:
    before = sequence(5, seq0=1000, t0=90_000_000)
    after = sequence(5, seq0=0, t0=400_000)
    d = FrameDecoder()
    out = d.feed(b"".join(map(encode_frame, before + after)))
    assert d.stats.resets == 1 and d.stats.dropped_frames == 0
    assert out[5].seq_unwrapped == 0 and out[5].time_unwrapped_us == 400_000  # a new epoch
    assert [f.seq_unwrapped for f in out[5:]] == [0, 1, 2, 3, 4]


def test_a_restart_that_looks_like_a_small_forward_gap_is_caught_by_time() -> None:
    """Sequence 65 500 → 0 is 36 steps ahead, but the clock went back from 30 min to 1 s."""
    before = sequence(3, seq0=65500, t0=1_800_000_000)
    after = sequence(3, seq0=0, t0=1_000_000)
    d = FrameDecoder()
    d.feed(b"".join(map(encode_frame, before + after)))
    assert d.stats.resets == 1 and d.stats.dropped_frames == 0
    # With timestamps ignored the same stream reads as a 33-frame gap.
    d = FrameDecoder(max_step_us=None)
    d.feed(b"".join(map(encode_frame, before + after)))
    assert d.stats.resets == 0 and d.stats.dropped_frames == 33


def test_a_long_outage_is_a_gap() -> None:
    """Ten minutes without a frame at 40 Hz: 24 000 frames dropped, not a restart."""
    before = sequence(2, seq0=100)
    after = sequence(2, seq0=100 + 2 + 24_000, t0=2 * FRAME_INTERVAL_US + 600_000_000)
    d = FrameDecoder()
    out = d.feed(b"".join(map(encode_frame, before + after)))
    assert d.stats.dropped_frames == 24_000 and d.stats.resets == 0
    assert out[2].seq_unwrapped == 100 + 2 + 24_000


def test_a_repeated_frame_is_a_duplicate() -> None:
    fs = sequence(3)
    wire = [encode_frame(f) for f in fs]
    d = FrameDecoder()
    out = d.feed(wire[0] + wire[1] + wire[1] + wire[2])
    assert out == fs and d.stats.duplicates == 1 and d.stats.resets == 0


def test_config_frames_share_the_sequence() -> None:
    fs = sequence(3)
    cfg = ConfigFrame(3, 3 * FRAME_INTERVAL_US, DeviceConfig())
    out = decode_all(b"".join(map(encode_frame, [*fs, cfg])))
    assert out[-1] == cfg and out[-1].seq_unwrapped == 3


# ---------------------------------------------------------------------------- counters

def test_stats_counters() -> None:
    frame_a, frame_b, frame_c = sequence(3)
    bad_crc = bytearray(encode_frame(frame_b))
    bad_crc[20] ^= 0x40
    bad_length = SYNC + struct.pack("<BHHIB", 0x11, 35, 0, 0, 0b1)  # 1 module needs L = 34
    bad_type = SYNC + b"\x24"  # version 2
    noise = b"\x00\x01\x02"
    data = noise + encode_frame(frame_a) + bad_length + bytes(bad_crc) + bad_type \
        + encode_frame(frame_c) + SYNC[:1]
    d = FrameDecoder()
    out = d.feed(data)
    assert out == [frame_a, frame_c]
    s = d.stats
    assert (s.crc_errors, s.length_errors, s.header_errors) == (1, 1, 1)
    assert s.false_syncs == 3 and s.truncated == 0
    assert s.frames_live == 2 and s.frames_ok == 2 and s.frames_by_type[FrameType.LIVE] == 2
    assert s.dropped_frames == 1  # frame_b's sequence number is missing
    assert s.bytes_buffered == 1  # a trailing 0xA5 may be half a sync
    assert s.bytes_framed == 2 * 41
    assert s.bytes_skipped == len(data) - 2 * 41 - 1
    d.flush()
    assert d.stats.bytes_skipped == len(data) - 2 * 41
    d.reset()
    assert d.stats == protocol.DecoderStats()


def test_truncated_frame_at_end_of_stream() -> None:
    wire = encode_frame(one_module_frame(1))
    d = FrameDecoder()
    assert d.feed(wire[:30]) == []
    assert d.buffered == 30
    assert d.flush() == []
    assert d.stats.truncated == 1 and d.stats.bytes_skipped == 30


def test_config_with_an_impossible_stream_type_is_discarded() -> None:
    wire = bytearray(encode_frame(ConfigFrame(0, 0, DeviceConfig())))
    wire[12 + 9] = 2  # stream type CONFIG
    crc = crc16(bytes(wire[2:-2]))
    wire[-2:] = struct.pack("<H", crc)
    d = FrameDecoder()
    assert d.feed(bytes(wire)) == []
    assert d.stats.invalid_frames == 1 and d.stats.crc_errors == 0


def test_stats_add() -> None:
    a = protocol.DecoderStats(frames_live=2, crc_errors=1)
    b = protocol.DecoderStats(frames_raw=3, crc_errors=2)
    assert (a + b).frames_ok == 5 and (a + b).crc_errors == 3
