"""ASMS wire protocol v1: frame encoding and a streaming, never-raising decoder.

The layout is specified in ``PROTOCOL.md`` (authoritative); the value types live in
:mod:`hardware.frames` and are re-exported here so callers need one import.

Decoder rules (see :class:`FrameDecoder`):

- **Resynchronisation.** Every ``A5 5A`` is a candidate frame start. A candidate whose header
  is impossible (version/type, mask), whose length does not match its mask, or whose CRC fails
  is a *false sync*: scanning resumes at the byte after the candidate's first byte, inside the
  retained buffer, so intact frames behind a forged or truncated header are kept.
- **Buffer bound.** Between calls the decoder keeps only the bytes of one incomplete frame
  candidate, i.e. fewer than :data:`MAX_FRAME_SIZE` (505) bytes; during a call it holds that
  plus the new chunk.
- **Sequence unwrapping and resets.** See :meth:`FrameDecoder._unwrap`: a frame continues the
  previous one when its sequence number is 1 … 32 767 steps ahead (mod 2¹⁶) and its timestamp
  is ahead by less than 2³¹ µs and at most ``max_step_us`` per sequence step (the device sends
  a configuration frame every second, so consecutive sequence numbers are never far apart in
  time); the skipped steps are dropped frames. Anything else (a backwards jump, or a jump the
  timestamps cannot explain) is a device restart: ``resets`` += 1, nothing is counted as
  dropped, and unwrapping starts a new epoch from the raw values, exactly as a fresh decoder
  would. A frame repeating the previous frame's sequence number, timestamp and CRC is a radio
  duplicate and is discarded (``duplicates``).
"""

from __future__ import annotations

import struct
from binascii import crc_hqx
from dataclasses import dataclass
from typing import Final

from hardware.frames import (
    CONFIG_BODY_SIZE,
    CRC_SIZE,
    DELTA_ANGLE_LSB_RAD,
    DELTA_VELOCITY_LSB_M_S,
    HEADER_SIZE,
    MAX_FRAME_SIZE,
    MAX_LENGTH,
    MIN_LENGTH,
    MODULE_BLOCK_SIZE,
    N_MODULES,
    PROTOCOL_VERSION,
    QUAT_Q14_ONE,
    SYNC,
    ConfigFrame,
    DataFrame,
    DeviceConfig,
    Frame,
    FrameType,
    ModuleBlock,
    Status,
)

__all__ = [
    "CONFIG_BODY_SIZE",
    "CRC_SIZE",
    "DEFAULT_MAX_STEP_US",
    "DELTA_ANGLE_LSB_RAD",
    "DELTA_VELOCITY_LSB_M_S",
    "HEADER_SIZE",
    "MAX_FRAME_SIZE",
    "MAX_LENGTH",
    "MIN_LENGTH",
    "MODULE_BLOCK_SIZE",
    "N_MODULES",
    "PROTOCOL_VERSION",
    "QUAT_Q14_ONE",
    "SUSTAINED_BUDGET_FRACTION",
    "SYNC",
    "UART_BYTES_PER_S",
    "ConfigFrame",
    "DataFrame",
    "DecoderStats",
    "DeviceConfig",
    "Frame",
    "FrameDecoder",
    "FrameType",
    "ModuleBlock",
    "Status",
    "crc16",
    "data_frame_size",
    "decode_all",
    "encode_frame",
]

CRC_INIT: Final = 0xFFFF
#: XBee Series 1 UART at 115 200 baud 8N1 (PROTOCOL.md section 1), and the sustained share.
UART_BYTES_PER_S: Final = 11_520
SUSTAINED_BUDGET_FRACTION: Final = 0.70
SEQ_MODULUS: Final = 1 << 16
TIME_MODULUS: Final = 1 << 32
#: Longest plausible device time per sequence step for a continuation (µs). The device sends
#: a configuration frame every second, so 2 s leaves a 100 % margin.
DEFAULT_MAX_STEP_US: Final = 2_000_000

_CONFIG_LENGTH: Final = MIN_LENGTH + CONFIG_BODY_SIZE
# Header after the sync: version/type, length, seq, timestamp, mask.
_HEADER = struct.Struct("<BHHIB")
_CRC = struct.Struct("<H")
_CONFIG = struct.Struct("<IHHBBHBBBBBbbbBB")
_BLOCK_FORMAT = "3h3h3h4hB"  # motion, accel, mag X Z Y, quaternion w x y z, status
_BLOCK_VALUES = 14
#: One precompiled struct per module count: a whole block set unpacks in one C call.
_BLOCKS = tuple(struct.Struct("<" + _BLOCK_FORMAT * n) for n in range(N_MODULES + 1))
_FULL_MASK = (1 << N_MODULES) - 1
_MASK_MODULES = tuple(tuple(i for i in range(N_MODULES) if m >> i & 1) for m in range(256))
_TYPE_BY_BYTE = {(PROTOCOL_VERSION << 4) | t: FrameType(t) for t in (1, 2, 3)}
_STREAM_TYPES = {int(FrameType.LIVE): FrameType.LIVE, int(FrameType.RAW): FrameType.RAW}

assert _CONFIG.size == CONFIG_BODY_SIZE and _BLOCKS[1].size == MODULE_BLOCK_SIZE
assert _HEADER.size + len(SYNC) == HEADER_SIZE


def crc16(data: bytes | bytearray | memoryview, crc: int = CRC_INIT) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF): ``binascii.crc_hqx`` is exactly that."""
    return crc_hqx(data, crc)


def data_frame_size(n_modules: int) -> int:
    """Bytes on the wire of a LIVE/RAW frame with ``n_modules`` blocks (7 → 203)."""
    return HEADER_SIZE + MODULE_BLOCK_SIZE * n_modules + CRC_SIZE


# ------------------------------------------------------------------------------ encoding

def _check_int(name: str, value: int, lo: int, hi: int) -> None:
    if not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"{name} = {value!r} is outside {lo} … {hi}")


def _check_ints(name: str, values: tuple[int, ...], size: int, lo: int, hi: int) -> None:
    if len(values) != size:
        raise ValueError(f"{name} must have {size} values, got {len(values)}")
    for k, v in enumerate(values):
        _check_int(f"{name}[{k}]", v, lo, hi)


def _block_values(index: int, block: ModuleBlock) -> tuple[int, ...]:
    """Validate one module block (int16 fields, u8 status) and flatten it in wire order."""
    where = f"module {index}"
    _check_ints(f"{where} motion", block.motion, 3, -32768, 32767)
    _check_ints(f"{where} accel", block.accel, 3, -32768, 32767)
    _check_ints(f"{where} mag_xzy", block.mag_xzy, 3, -32768, 32767)
    _check_ints(f"{where} quat_q14", block.quat_q14, 4, -32768, 32767)
    _check_int(f"{where} status", block.status, 0, 0xFF)
    return (*block.motion, *block.accel, *block.mag_xzy, *block.quat_q14, block.status)


def _data_body(frame: DataFrame) -> tuple[int, bytes]:
    if frame.frame_type not in (FrameType.LIVE, FrameType.RAW):
        raise ValueError(f"a DataFrame is LIVE or RAW, not {frame.frame_type!r}")
    for index in frame.modules:
        _check_int("module index", index, 0, N_MODULES - 1)
    order = sorted(frame.modules)
    values: list[int] = []
    for index in order:
        values.extend(_block_values(index, frame.modules[index]))
    return frame.module_mask, _BLOCKS[len(order)].pack(*values)


def _config_body(config: DeviceConfig) -> bytes:
    c = config
    _check_int("device_id", c.device_id, 0, 0xFFFFFFFF)
    _check_int("firmware_version", c.firmware_version, 0, 0xFFFF)
    _check_int("sample_rate_hz", c.sample_rate_hz, 0, 0xFFFF)
    _check_int("stream_divider", c.stream_divider, 0, 0xFF)
    if c.stream_type not in _STREAM_TYPES:
        raise ValueError(f"stream_type = {c.stream_type!r} must be LIVE (1) or RAW (3)")
    _check_int("gyro_range_dps", c.gyro_range_dps, 0, 0xFFFF)
    for name in ("accel_range_g", "dlpf_cfg", "mag_gain_code", "mag_rate_code", "quat_format",
                 "xbee_mode"):
        _check_int(name, getattr(c, name), 0, 0xFF)
    _check_ints("mag_axis_map", tuple(c.mag_axis_map), 3, -128, 127)
    _check_int("module_mask", c.module_mask, 0, _FULL_MASK)
    return _CONFIG.pack(c.device_id, c.firmware_version, c.sample_rate_hz, c.stream_divider,
                        int(c.stream_type), c.gyro_range_dps, c.accel_range_g, c.dlpf_cfg,
                        c.mag_gain_code, c.mag_rate_code, c.quat_format, *c.mag_axis_map,
                        c.module_mask, c.xbee_mode)


def encode_frame(frame: Frame) -> bytes:
    """The frame's bytes exactly as on the wire; ``ValueError`` names any field out of range.

    The unwrapped sequence number and timestamp are decoder output and are not encoded.
    """
    if isinstance(frame, ConfigFrame):
        type_code, mask, body = FrameType.CONFIG, 0, _config_body(frame.config)
    elif isinstance(frame, DataFrame):
        type_code = frame.frame_type
        mask, body = _data_body(frame)
    else:
        raise TypeError(f"not a frame: {type(frame).__name__}")
    _check_int("seq", frame.seq, 0, SEQ_MODULUS - 1)
    _check_int("timestamp_us", frame.timestamp_us, 0, TIME_MODULUS - 1)
    head = _HEADER.pack((PROTOCOL_VERSION << 4) | int(type_code), MIN_LENGTH + len(body),
                        frame.seq, frame.timestamp_us, mask)
    crc = crc_hqx(body, crc_hqx(head, CRC_INIT))
    return b"".join((SYNC, head, body, _CRC.pack(crc)))


# ------------------------------------------------------------------------------ decoding

@dataclass(frozen=True)
class DecoderStats:
    """A snapshot of a decoder's counters.

    Every input byte ends up in exactly one place: ``bytes_in = bytes_framed + bytes_skipped +
    bytes_buffered`` (framed: CRC-valid frames, discarded duplicates included).
    ``false_syncs`` counts rejected sync candidates of every kind: ``header_errors +
    length_errors + crc_errors + truncated``. ``invalid_frames`` are frames with a good CRC
    but an impossible field (a configuration's stream type), discarded.
    """

    bytes_in: int = 0
    bytes_framed: int = 0
    bytes_skipped: int = 0
    bytes_buffered: int = 0
    frames_live: int = 0
    frames_config: int = 0
    frames_raw: int = 0
    false_syncs: int = 0
    header_errors: int = 0
    length_errors: int = 0
    crc_errors: int = 0
    truncated: int = 0
    invalid_frames: int = 0
    duplicates: int = 0
    dropped_frames: int = 0
    resets: int = 0

    @property
    def frames_ok(self) -> int:
        """Frames delivered, all types."""
        return self.frames_live + self.frames_config + self.frames_raw

    @property
    def frames_by_type(self) -> dict[FrameType, int]:
        return {FrameType.LIVE: self.frames_live, FrameType.CONFIG: self.frames_config,
                FrameType.RAW: self.frames_raw}

    def __add__(self, other: DecoderStats) -> DecoderStats:
        """Field-wise sum: the combined view of several decoders (one per radio source)."""
        names = self.__dataclass_fields__
        return DecoderStats(**{k: getattr(self, k) + getattr(other, k) for k in names})


class FrameDecoder:
    """Streaming decoder: feed it bytes in any chunking, get whole frames back.

    Never raises on input: garbage, truncated frames and CRC failures are skipped and counted
    (:attr:`stats`). Returned frames carry ``seq_unwrapped`` and ``time_unwrapped_us``.
    ``max_step_us`` bounds the device time per sequence step of a continuation (``None``:
    sequence numbers alone decide); see the module docstring for the reset rule.
    """

    def __init__(self, *, max_step_us: int | None = DEFAULT_MAX_STEP_US) -> None:
        self.max_step_us = max_step_us
        self.reset()

    def reset(self) -> None:
        """Forget the buffer, the unwrapping state and all counters."""
        self._buf = b""
        self._last: tuple[int, int, int, int, int] | None = None  # seq, ts, crc, seq_u, time_u
        self._n_bytes_in = 0
        self._n_bytes_framed = 0
        self._n_bytes_skipped = 0
        self._n_frames_live = 0
        self._n_frames_config = 0
        self._n_frames_raw = 0
        self._n_false_syncs = 0
        self._n_header_errors = 0
        self._n_length_errors = 0
        self._n_crc_errors = 0
        self._n_truncated = 0
        self._n_invalid_frames = 0
        self._n_duplicates = 0
        self._n_dropped_frames = 0
        self._n_resets = 0

    @property
    def stats(self) -> DecoderStats:
        return DecoderStats(
            bytes_in=self._n_bytes_in,
            bytes_framed=self._n_bytes_framed,
            bytes_skipped=self._n_bytes_skipped,
            bytes_buffered=len(self._buf),
            frames_live=self._n_frames_live,
            frames_config=self._n_frames_config,
            frames_raw=self._n_frames_raw,
            false_syncs=self._n_false_syncs,
            header_errors=self._n_header_errors,
            length_errors=self._n_length_errors,
            crc_errors=self._n_crc_errors,
            truncated=self._n_truncated,
            invalid_frames=self._n_invalid_frames,
            duplicates=self._n_duplicates,
            dropped_frames=self._n_dropped_frames,
            resets=self._n_resets,
        )

    @property
    def buffered(self) -> int:
        """Bytes retained for an incomplete frame candidate (always < MAX_FRAME_SIZE)."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Decode what ``data`` completes; keep a possibly incomplete frame for the next call."""
        self._n_bytes_in += len(data)
        buf = self._buf + bytes(data) if self._buf else bytes(data)
        frames, keep = self._scan(buf, final=False)
        self._buf = buf[keep:]
        return frames

    def flush(self) -> list[Frame]:
        """End of stream: the pending candidate can no longer complete, so it is a false sync
        (``truncated``) and the bytes behind it are scanned for frames."""
        buf, self._buf = self._buf, b""
        frames, _ = self._scan(buf, final=True)
        return frames

    # The scanner is one loop with locals for speed; counters are written back at the end.
    def _scan(self, buf: bytes, final: bool) -> tuple[list[Frame], int]:
        out: list[Frame] = []
        n = len(buf)
        pos = skipped = framed = 0
        header_err = length_err = crc_err = truncated = 0
        find, unpack_header, unpack_crc = buf.find, _HEADER.unpack_from, _CRC.unpack_from
        view = memoryview(buf)
        keep = n
        while True:
            i = find(SYNC, pos)
            if i < 0:
                # A trailing 0xA5 may be the first half of a sync split across chunks.
                keep = n - 1 if not final and n > pos and buf[n - 1] == 0xA5 else n
                skipped += keep - pos
                break
            skipped += i - pos
            if n - i < HEADER_SIZE:
                if not final:
                    keep = i
                    break
                truncated += 1
                skipped += 1
                pos = i + 1
                continue
            type_byte, length, seq, ts, mask = unpack_header(buf, i + 2)
            ftype = _TYPE_BY_BYTE.get(type_byte)
            if ftype is None or mask > _FULL_MASK or (ftype is FrameType.CONFIG and mask):
                header_err += 1
                skipped += 1
                pos = i + 1
                continue
            if ftype is FrameType.CONFIG:
                good_length = length == _CONFIG_LENGTH
            else:
                good_length = length == MIN_LENGTH + MODULE_BLOCK_SIZE * len(_MASK_MODULES[mask])
            if not good_length:
                length_err += 1
                skipped += 1
                pos = i + 1
                continue
            end = i + length + 7
            if end > n:
                if not final:
                    keep = i
                    break
                truncated += 1
                skipped += 1
                pos = i + 1
                continue
            crc = unpack_crc(buf, end - 2)[0]
            if crc_hqx(view[i + 2:end - 2], CRC_INIT) != crc:
                crc_err += 1
                skipped += 1
                pos = i + 1
                continue
            frame = self._build(buf, i, ftype, seq, ts, mask, crc)
            if frame is not None:
                out.append(frame)
            framed += end - i
            pos = end
        view.release()
        self._n_bytes_skipped += skipped
        self._n_bytes_framed += framed
        self._n_header_errors += header_err
        self._n_length_errors += length_err
        self._n_crc_errors += crc_err
        self._n_truncated += truncated
        self._n_false_syncs += header_err + length_err + crc_err + truncated
        return out, keep

    def _build(self, buf: bytes, i: int, ftype: FrameType, seq: int, ts: int, mask: int,
               crc: int) -> Frame | None:
        """The frame at ``buf[i]`` (CRC already checked), or None if it is discarded."""
        if ftype is FrameType.CONFIG:
            v = _CONFIG.unpack_from(buf, i + HEADER_SIZE)
            stream_type = _STREAM_TYPES.get(v[4])
            if stream_type is None:
                self._n_invalid_frames += 1
                return None
            unwrapped = self._unwrap(seq, ts, crc)
            if unwrapped is None:
                return None
            config = DeviceConfig(v[0], v[1], v[2], v[3], stream_type, v[5], v[6], v[7], v[8],
                                  v[9], v[10], (v[11], v[12], v[13]), v[14], v[15])
            self._n_frames_config += 1
            return ConfigFrame(seq, ts, config, unwrapped[0], unwrapped[1])
        unwrapped = self._unwrap(seq, ts, crc)
        if unwrapped is None:
            return None
        present = _MASK_MODULES[mask]
        v = _BLOCKS[len(present)].unpack_from(buf, i + HEADER_SIZE)
        modules: dict[int, ModuleBlock] = {}
        b = 0
        for index in present:
            modules[index] = ModuleBlock(v[b:b + 3], v[b + 3:b + 6], v[b + 6:b + 9],
                                         v[b + 9:b + 13], v[b + 13])
            b += _BLOCK_VALUES
        if ftype is FrameType.LIVE:
            self._n_frames_live += 1
        else:
            self._n_frames_raw += 1
        return DataFrame(ftype, seq, ts, modules, unwrapped[0], unwrapped[1])

    def _unwrap(self, seq: int, ts: int, crc: int) -> tuple[int, int] | None:
        """(seq_unwrapped, time_unwrapped_us) of an accepted frame; None for a duplicate.

        Continuation: 0 < Δseq < 2¹⁵ (mod 2¹⁶) and, unless ``max_step_us`` is None,
        Δt < 2³¹ µs (mod 2³²) and Δt ≤ Δseq · max_step_us; then Δseq − 1 frames were dropped.
        Otherwise a reset.
        """
        last = self._last
        if last is None:
            seq_u, time_u = seq, ts
        else:
            last_seq, last_ts, last_crc, seq_u, time_u = last
            d_seq = (seq - last_seq) & 0xFFFF
            d_t = (ts - last_ts) & 0xFFFFFFFF
            if d_seq == 0 and d_t == 0 and crc == last_crc:
                self._n_duplicates += 1
                return None
            step = self.max_step_us
            ahead = 0 < d_seq < 0x8000
            if step is not None:
                ahead = ahead and d_t < 0x80000000 and d_t <= d_seq * step
            if ahead:
                self._n_dropped_frames += d_seq - 1
                seq_u += d_seq
                time_u += d_t
            else:
                self._n_resets += 1
                seq_u, time_u = seq, ts
        self._last = (seq, ts, crc, seq_u, time_u)
        return seq_u, time_u


def decode_all(data: bytes | bytearray | memoryview, *,
               max_step_us: int | None = DEFAULT_MAX_STEP_US) -> list[Frame]:
    """Every frame of a complete byte stream (a fresh decoder, fed once and flushed)."""
    decoder = FrameDecoder(max_step_us=max_step_us)
    return decoder.feed(data) + decoder.flush()
