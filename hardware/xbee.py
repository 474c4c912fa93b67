"""XBee Series 1 transport: transparent (AT) mode and API mode (AP=1, AP=2 escaped).

In AT mode the radio is a wire: the ASMS byte stream arrives as sent. In API mode the PC-side
radio wraps each received RF packet (≤ 100 bytes) in an API frame
``7E | length (u16 BE) | frame data | checksum``; an ASMS frame (203 bytes for seven modules)
spans several packets. :class:`XBeeReceiver` undoes that: it unwraps the API frames and feeds
each source address's payloads to that source's own :class:`~hardware.protocol.FrameDecoder`,
so a lost RF packet becomes a CRC failure and a sequence gap in that source's stream only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final, Literal, NamedTuple

from hardware.protocol import DEFAULT_MAX_STEP_US, DecoderStats, Frame, FrameDecoder

__all__ = [
    "AP2_ESCAPE_FACTOR",
    "API_MODEM_STATUS",
    "API_PACKET_OVERHEAD",
    "API_RX16",
    "API_RX64",
    "API_TX_STATUS",
    "MAX_RF_PAYLOAD",
    "ApiDecoder",
    "ApiStats",
    "Mode",
    "RadioAddress",
    "ReceiverStats",
    "XBeeReceiver",
    "api_checksum",
    "encode_api_frame",
    "escape",
    "packetise",
    "rx16_packet",
    "rx64_packet",
    "transport_encode",
    "unescape",
]

START: Final = 0x7E
ESCAPE: Final = 0x7D
XON: Final = 0x11
XOFF: Final = 0x13
ESCAPE_XOR: Final = 0x20
#: Bytes AP=2 escapes after the start delimiter (0x7D first: the others' escapes contain none).
ESCAPED_BYTES: Final = (ESCAPE, START, XON, XOFF)

API_RX64: Final = 0x80
API_RX16: Final = 0x81
API_TX_STATUS: Final = 0x89
API_MODEM_STATUS: Final = 0x8A
#: XBee Series 1 RF data per packet (ATRO packetisation).
MAX_RF_PAYLOAD: Final = 100
#: Serial bytes an RX16 packet adds: 7E, length (2), API id, source (2), RSSI, options, checksum.
API_PACKET_OVERHEAD: Final = 9
#: Mean AP=2 expansion for uniformly random bytes: four escaped values out of 256.
AP2_ESCAPE_FACTOR: Final = 1 + 4 / 256
#: Frame data longer than this is taken for a corrupted length (Series 1 RX frames are ≤ 111).
DEFAULT_MAX_FRAME_DATA: Final = 512

_RX16_HEADER = 5  # id, source (2), RSSI, options
_RX64_HEADER = 11  # id, source (8), RSSI, options
_START_BYTE = bytes([START])
_ESCAPE_BYTE = bytes([ESCAPE])

Mode = Literal["at", "api1", "api2"]


class RadioAddress(NamedTuple):
    """A sender's address: ``width`` 16 (RX 0x81) or 64 (RX 0x80) keeps the two spaces apart."""

    address: int
    width: int

    def __str__(self) -> str:
        return f"{self.address:0{self.width // 4}X}"


# ------------------------------------------------------------------------------ encoding

def api_checksum(frame_data: bytes) -> int:
    """0xFF minus the low byte of the frame data's sum."""
    return 0xFF - (sum(frame_data) & 0xFF)


def escape(data: bytes) -> bytes:
    """AP=2 escaping: 0x7E, 0x7D, 0x11, 0x13 → 0x7D, byte ^ 0x20."""
    for byte in ESCAPED_BYTES:
        data = data.replace(bytes([byte]), bytes([ESCAPE, byte ^ ESCAPE_XOR]))
    return data


def unescape(data: bytes) -> bytes | None:
    """Undo AP=2 escaping; None if ``data`` ends inside an escape (the next byte is missing)."""
    j = data.find(ESCAPE)
    if j < 0:
        return data
    out = bytearray()
    start = 0
    while j >= 0:
        if j + 1 >= len(data):
            return None
        out += data[start:j]
        out.append(data[j + 1] ^ ESCAPE_XOR)
        start = j + 2
        j = data.find(ESCAPE, start)
    out += data[start:]
    return bytes(out)


def _unescape_prefix(raw: bytes, n: int) -> tuple[bytes, int] | None:
    """The first ``n`` unescaped bytes of ``raw`` and the raw bytes they took; None if ``raw``
    holds fewer. Bytes after them (garbage before the next 0x7E) are not looked at."""
    out = bytearray()
    start = 0
    while True:
        need = n - len(out)
        j = raw.find(ESCAPE, start)
        if j < 0 or j - start >= need:
            if len(raw) - start < need:
                return None
            out += raw[start:start + need]
            return bytes(out), start + need
        out += raw[start:j]
        if j + 1 >= len(raw):
            return None
        out.append(raw[j + 1] ^ ESCAPE_XOR)
        start = j + 2


def encode_api_frame(frame_data: bytes, *, escaped: bool) -> bytes:
    """One API frame; with ``escaped`` (AP=2) everything after 0x7E is escaped."""
    if not 1 <= len(frame_data) <= 0xFFFF:
        raise ValueError(f"API frame data must be 1 … 65535 bytes, got {len(frame_data)}")
    body = len(frame_data).to_bytes(2, "big") + frame_data + bytes([api_checksum(frame_data)])
    return _START_BYTE + (escape(body) if escaped else body)


def _check_rx_fields(payload: bytes, rssi: int, options: int) -> None:
    if len(payload) > MAX_RF_PAYLOAD:
        raise ValueError(f"RF payload of {len(payload)} bytes exceeds {MAX_RF_PAYLOAD}")
    if not 0 <= rssi <= 0xFF:
        raise ValueError(f"rssi = {rssi} (−dBm) must be 0 … 255")
    if not 0 <= options <= 0xFF:
        raise ValueError(f"options = {options} must be 0 … 255")


def rx16_packet(source: int, payload: bytes, rssi: int = 40, options: int = 0) -> bytes:
    """Frame data of an RX (16-bit source) packet, API id 0x81; ``rssi`` is −dBm."""
    if not 0 <= source <= 0xFFFF:
        raise ValueError(f"16-bit source address {source!r} out of range")
    _check_rx_fields(payload, rssi, options)
    return bytes([API_RX16]) + source.to_bytes(2, "big") + bytes([rssi, options]) + payload


def rx64_packet(source: int, payload: bytes, rssi: int = 40, options: int = 0) -> bytes:
    """Frame data of an RX (64-bit source) packet, API id 0x80; ``rssi`` is −dBm."""
    if not 0 <= source < 1 << 64:
        raise ValueError(f"64-bit source address {source!r} out of range")
    _check_rx_fields(payload, rssi, options)
    return bytes([API_RX64]) + source.to_bytes(8, "big") + bytes([rssi, options]) + payload


def packetise(stream: bytes, source: int, *, escaped: bool, max_payload: int = MAX_RF_PAYLOAD,
              addr64: bool = False, rssi: int = 40, options: int = 0) -> bytes:
    """What the PC-side radio emits in API mode for a device byte stream: consecutive RX
    packets of at most ``max_payload`` bytes, each in its own API frame."""
    if not 1 <= max_payload <= MAX_RF_PAYLOAD:
        raise ValueError(f"max_payload = {max_payload} must be 1 … {MAX_RF_PAYLOAD}")
    packet = rx64_packet if addr64 else rx16_packet
    return b"".join(
        encode_api_frame(packet(source, stream[k:k + max_payload], rssi, options),
                         escaped=escaped)
        for k in range(0, len(stream), max_payload))


def transport_encode(stream: bytes, mode: Mode, *, source: int = 1, addr64: bool = False,
                     max_payload: int = MAX_RF_PAYLOAD) -> bytes:
    """The PC's serial bytes for a device stream in ``mode``: identity in AT mode."""
    if mode == "at":
        return stream
    if mode not in ("api1", "api2"):
        raise ValueError(f"unknown XBee mode {mode!r}")
    return packetise(stream, source, escaped=mode == "api2", max_payload=max_payload,
                     addr64=addr64)


# ------------------------------------------------------------------------------ decoding

@dataclass(frozen=True)
class ApiStats:
    """API-layer counters. ``bytes_skipped`` are bytes outside any complete API frame."""

    bytes_in: int = 0
    frames_ok: int = 0
    rx_packets: int = 0
    other_frames: int = 0
    checksum_errors: int = 0
    length_errors: int = 0
    truncated: int = 0
    malformed: int = 0
    bytes_skipped: int = 0


class ApiDecoder:
    """Streaming API-frame parser; never raises on input.

    AP=2 (``escaped``): an unescaped 0x7E only ever starts a frame, so the stream is cut at
    every 0x7E and each piece holds at most one frame. AP=1: 0x7E may occur inside frame
    data, so frames are taken by their length and, after a checksum or length failure,
    scanning resumes at the next 0x7E after the failed start.
    Returns ``(source, payload)`` for RX packets (0x80, 0x81); other API frames (TX status,
    modem status, …) are counted and ignored. :attr:`rssi` holds each source's last RSSI (−dBm).
    """

    def __init__(self, *, escaped: bool, max_frame_data: int = DEFAULT_MAX_FRAME_DATA) -> None:
        self.escaped = escaped
        self.max_frame_data = max_frame_data
        self.reset()

    def reset(self) -> None:
        self._buf = b""  # AP=2: raw bytes after the current 0x7E; AP=1: unparsed bytes
        self._in_frame = False
        self.rssi: dict[RadioAddress, int] = {}
        self._n_bytes_in = 0
        self._n_frames_ok = 0
        self._n_rx_packets = 0
        self._n_other_frames = 0
        self._n_checksum_errors = 0
        self._n_length_errors = 0
        self._n_truncated = 0
        self._n_malformed = 0
        self._n_bytes_skipped = 0

    @property
    def stats(self) -> ApiStats:
        return ApiStats(self._n_bytes_in, self._n_frames_ok, self._n_rx_packets,
                        self._n_other_frames, self._n_checksum_errors, self._n_length_errors,
                        self._n_truncated, self._n_malformed, self._n_bytes_skipped)

    def feed(self, data: bytes | bytearray | memoryview) -> list[tuple[RadioAddress, bytes]]:
        self._n_bytes_in += len(data)
        out: list[tuple[RadioAddress, bytes]] = []
        if self.escaped:
            self._feed_escaped(bytes(data), out)
        else:
            self._feed_plain(bytes(data), out)
        return out

    def flush(self) -> None:
        """End of stream: a pending incomplete frame is truncated."""
        if self._in_frame or (not self.escaped and self._buf):
            self._n_truncated += 1
            self._n_bytes_skipped += len(self._buf) + (1 if self.escaped else 0)
        self._buf = b""
        self._in_frame = False

    # --- AP=2 ---------------------------------------------------------------------------
    def _feed_escaped(self, data: bytes, out: list[tuple[RadioAddress, bytes]]) -> None:
        for k, piece in enumerate(data.split(_START_BYTE)):
            if k:  # a 0x7E: any frame still open was cut short
                if self._in_frame:
                    self._n_truncated += 1
                    self._n_bytes_skipped += len(self._buf) + 1
                self._in_frame, self._buf = True, b""
            if not self._in_frame:
                self._n_bytes_skipped += len(piece)
                continue
            self._buf += piece
            self._complete_escaped(out)

    def _complete_escaped(self, out: list[tuple[RadioAddress, bytes]]) -> None:
        """Parse the open frame if all its bytes are here; otherwise keep waiting."""
        raw = self._buf
        head = _unescape_prefix(raw, 2)
        if head is None:
            return
        length = head[0][0] << 8 | head[0][1]
        if not 1 <= length <= self.max_frame_data:
            self._n_length_errors += 1
            self._close_escaped(len(raw) + 1)
            return
        body = _unescape_prefix(raw, length + 3)
        if body is None:
            return
        self._handle(body[0][2:], out)
        self._close_escaped(len(raw) - body[1])  # bytes after the frame, before the next 0x7E

    def _close_escaped(self, skipped: int) -> None:
        """Done with the open frame: bytes until the next 0x7E are garbage."""
        self._n_bytes_skipped += skipped
        self._in_frame, self._buf = False, b""

    # --- AP=1 ---------------------------------------------------------------------------
    def _feed_plain(self, data: bytes, out: list[tuple[RadioAddress, bytes]]) -> None:
        buf = self._buf + data if self._buf else data
        n, pos, keep = len(buf), 0, len(buf)
        while True:
            i = buf.find(START, pos)
            if i < 0:
                self._n_bytes_skipped += n - pos
                break
            self._n_bytes_skipped += i - pos
            if n - i < 3:
                keep = i
                break
            length = buf[i + 1] << 8 | buf[i + 2]
            end = i + 4 + length
            if not 1 <= length <= self.max_frame_data:
                self._n_length_errors += 1
            elif end > n:
                keep = i
                break
            elif self._handle(buf[i + 3:end], out):
                pos = end
                continue
            self._n_bytes_skipped += 1
            pos = i + 1
        self._buf = buf[keep:]

    # --- frame data ---------------------------------------------------------------------
    def _handle(self, data_and_checksum: bytes, out: list[tuple[RadioAddress, bytes]]) -> bool:
        """Check one frame's checksum and dispatch it; False if the checksum fails."""
        if sum(data_and_checksum) & 0xFF != 0xFF:
            self._n_checksum_errors += 1
            return False
        self._n_frames_ok += 1
        api_id = data_and_checksum[0]
        if api_id == API_RX16:
            header, width = _RX16_HEADER, 16
        elif api_id == API_RX64:
            header, width = _RX64_HEADER, 64
        else:
            self._n_other_frames += 1
            return True
        if len(data_and_checksum) - 1 < header:
            self._n_malformed += 1
            return True
        source = RadioAddress(int.from_bytes(data_and_checksum[1:header - 2], "big"), width)
        self.rssi[source] = data_and_checksum[header - 2]
        self._n_rx_packets += 1
        out.append((source, data_and_checksum[header:-1]))
        return True


# ------------------------------------------------------------------------------ receiver

@dataclass(frozen=True)
class ReceiverStats:
    """Transport counters (None in AT mode), frame counters over all sources, and per source
    (key None in AT mode). ``sources_rejected``: packets from sources beyond ``max_sources``."""

    mode: Mode
    transport: ApiStats | None
    frames: DecoderStats
    per_source: dict[RadioAddress | None, DecoderStats] = field(default_factory=dict)
    sources_rejected: int = 0

    @property
    def frames_ok(self) -> int:
        return self.frames.frames_ok

    @property
    def crc_errors(self) -> int:
        return self.frames.crc_errors

    @property
    def dropped_frames(self) -> int:
        return self.frames.dropped_frames

    @property
    def resets(self) -> int:
        return self.frames.resets

    @property
    def checksum_errors(self) -> int:
        """API checksum failures (0 in AT mode)."""
        return 0 if self.transport is None else self.transport.checksum_errors

    @property
    def bytes_skipped(self) -> int:
        """Garbage skipped by the transport and by the frame decoders."""
        api = 0 if self.transport is None else self.transport.bytes_skipped
        return api + self.frames.bytes_skipped


class XBeeReceiver:
    """The transport layer under the serial link: bytes from the PC-side radio → frames.

    AT mode: one :class:`FrameDecoder`. API mode: RX payloads are reassembled per source
    address, one decoder each, so frames of several suits never mix and a lost packet costs
    only its own source a frame. At most ``max_sources`` decoders exist; a new source replaces
    one that has not yielded a frame yet (a corrupted address), else its packets are rejected.
    """

    def __init__(self, mode: Mode = "at", *, max_sources: int = 16,
                 max_step_us: int | None = DEFAULT_MAX_STEP_US) -> None:
        if mode not in ("at", "api1", "api2"):
            raise ValueError(f"unknown XBee mode {mode!r}; expected 'at', 'api1' or 'api2'")
        self.mode: Mode = mode
        self.max_sources = max_sources
        self.max_step_us = max_step_us
        self.reset()

    def reset(self) -> None:
        self._api = None if self.mode == "at" else ApiDecoder(escaped=self.mode == "api2")
        self._decoders: dict[RadioAddress | None, FrameDecoder] = {}
        if self._api is None:
            self._decoders[None] = FrameDecoder(max_step_us=self.max_step_us)
        self._retired = DecoderStats()
        self._rejected = 0

    @property
    def api(self) -> ApiDecoder | None:
        return self._api

    @property
    def sources(self) -> tuple[RadioAddress | None, ...]:
        return tuple(self._decoders)

    def decoder(self, source: RadioAddress | None = None) -> FrameDecoder:
        """The frame decoder of ``source`` (None in AT mode)."""
        return self._decoders[source]

    @property
    def stats(self) -> ReceiverStats:
        per_source = {k: d.stats for k, d in self._decoders.items()}
        frames = sum(per_source.values(), self._retired)
        return ReceiverStats(self.mode, None if self._api is None else self._api.stats, frames,
                             per_source, self._rejected)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        return [frame for _, frame in self.feed_with_source(data)]

    def feed_with_source(self, data: bytes | bytearray | memoryview
                         ) -> list[tuple[RadioAddress | None, Frame]]:
        """Frames completed by ``data`` with the radio source they came from."""
        if self._api is None:
            return [(None, f) for f in self._decoders[None].feed(data)]
        out: list[tuple[RadioAddress | None, Frame]] = []
        for source, payload in self._api.feed(data):
            decoder = self._decoder_for(source)
            if decoder is not None:
                out.extend((source, f) for f in decoder.feed(payload))
        return out

    def flush(self) -> list[tuple[RadioAddress | None, Frame]]:
        """End of stream: flush the transport and every source's decoder."""
        if self._api is not None:
            self._api.flush()
        return [(k, f) for k, d in self._decoders.items() for f in d.flush()]

    def _decoder_for(self, source: RadioAddress) -> FrameDecoder | None:
        decoder = self._decoders.get(source)
        if decoder is not None:
            return decoder
        if len(self._decoders) >= self.max_sources and not self._evict_idle():
            self._rejected += 1
            return None
        decoder = self._decoders[source] = FrameDecoder(max_step_us=self.max_step_us)
        return decoder

    def _evict_idle(self) -> bool:
        """Drop one decoder that never produced a frame, keeping its counts; False if none."""
        for key, d in self._decoders.items():
            if d.stats.frames_ok == 0:
                self._retired = self._retired + d.stats
                del self._decoders[key]
                return True
        return False

