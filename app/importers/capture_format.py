"""Raw captures and device recordings (ASMS frames) → :class:`~fusion.recording.Recording`.

Two files share this format (``hardware/PROTOCOL.md``):

- a **raw capture**: every byte the PC's serial port delivered (``hardware/capture.py``),
  XBee AT-framed (the ASMS byte stream as is) or API-framed (AP=1, or AP=2 escaped), garbage
  and all; LIVE frames (strapdown increments at 40 or 33⅓ Hz) plus configuration frames;
- a **device recording**: the suit's own full-rate file (SD card), RAW frames at 200 Hz in
  the same frame format, no XBee framing (AT).

The XBee mode comes, in order of precedence, from the caller (an upload parameter), from the
capture's sidecar JSON (``<capture>.json``), or is detected: the first
:data:`~app.importers.limits.CAPTURE_DETECT_BYTES` are decoded in AT mode and, when they hold a
0x7E, in API AP=1 and AP=2, and the mode that yields the most CRC-valid frames wins (API-framed
bytes split every 203-byte frame across RX packets, so AT decoding of them finds at most the
small configuration frames; the reverse finds nothing).

Decoding is the live decoder's (:class:`hardware.xbee.XBeeReceiver`), flushed at the end, so a
capture cut by a power failure imports every complete frame and reports the truncated tail.
The import is refused (:class:`ImportFormatError`) when the bytes hold no frames, are mostly
undecodable (the decoder's statistics are quoted), lack a configuration frame (the units are
unknown), hold no data frames, mix LIVE and RAW data frames, or come from several radios
(pick one with ``radio_source``). A device restart mid-capture splits the stream into runs:
the longest is imported and the others are reported. Dropped frames, CRC failures and the
rest go into ``Recording.metadata["import_report"]``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from typing import Any, Final

from app.importers.errors import ImportFormatError, NoFramesError, to_jsonable
from app.importers.limits import CAPTURE_DETECT_BYTES, MAX_GARBAGE_FRACTION
from fusion.recording import Recording
from hardware import units
from hardware.capture import CAPTURE_FORMAT_VERSION, CaptureInfo
from hardware.decoded import frames_to_recording
from hardware.frames import ConfigFrame, DataFrame, DeviceConfig, Frame, FrameType
from hardware.xbee import Mode, RadioAddress, ReceiverStats, XBeeReceiver

__all__ = ["XBEE_MODES", "detect_xbee_mode", "import_capture", "parse_sidecar"]

XBEE_MODES: Final[tuple[Mode, ...]] = ("at", "api1", "api2")
_MODE_NAMES: Final = {"at": "AT", "api1": "API AP=1", "api2": "API AP=2"}
#: Tie-break when two modes decode equally (identical bytes need no escaping: same frames).
_MODE_PRIORITY: Final = {"at": 2, "api2": 1, "api1": 0}
_CHUNK: Final = 1 << 20
#: Configuration fields the units (or the time base) depend on.
_UNIT_FIELDS: Final = ("sample_rate_hz", "stream_divider", "stream_type", "gyro_range_dps",
                       "accel_range_g", "mag_gain_code", "quat_format", "mag_axis_map")

_Sourced = tuple[RadioAddress | None, Frame]


@dataclasses.dataclass(frozen=True)
class _Decoded:
    frames: list[_Sourced]
    stats: ReceiverStats
    incomplete_tail_bytes: int  # bytes the frame decoders held when the stream ended


def _check_mode(mode: str, *, path: str) -> Mode:
    for m in XBEE_MODES:
        if mode == m:
            return m
    raise ImportFormatError(f"unknown XBee mode {mode!r}: expected one of {list(XBEE_MODES)}",
                            path=path)


def _decode(data: bytes, mode: Mode) -> _Decoded:
    rx = XBeeReceiver(mode)
    frames: list[_Sourced] = []
    view = memoryview(data)
    for k in range(0, len(data), _CHUNK):
        frames.extend(rx.feed_with_source(view[k:k + _CHUNK]))
    tail = rx.stats.frames.bytes_buffered
    frames.extend(rx.flush())
    return _Decoded(frames, rx.stats, tail)


def detect_xbee_mode(data: bytes) -> tuple[Mode, dict[str, int]]:
    """The XBee mode that decodes the most frames from the start of ``data`` (and the frame
    count per mode tried). Falls back to the whole of ``data`` when the start holds none."""
    scores: dict[str, int] = {}
    size = CAPTURE_DETECT_BYTES
    while True:
        sample = data[:size]
        modes: list[Mode] = ["at", "api1", "api2"] if 0x7E in sample else ["at"]
        scores = {m: _decode(sample, m).stats.frames_ok for m in modes}
        if max(scores.values()) > 0 or size >= len(data):
            break
        size = len(data)
    best = max(scores, key=lambda m: (scores[m], _MODE_PRIORITY[m]))
    return _check_mode(best, path="<capture>"), scores


def parse_sidecar(sidecar: Mapping[str, Any] | bytes | str, *, name: str) -> CaptureInfo:
    """A capture sidecar (``hardware.capture``), as a dict or JSON text."""
    try:
        d = json.loads(sidecar) if isinstance(sidecar, (bytes, str)) else dict(sidecar)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ImportFormatError(f"sidecar is not valid JSON ({exc})", path=name) from exc
    if not isinstance(d, dict):
        raise ImportFormatError("sidecar is not a JSON object", path=name)
    try:
        info = CaptureInfo.from_dict(d)
    except KeyError as exc:
        raise ImportFormatError(f"sidecar lacks {exc.args[0]!r}", path=name) from exc
    except (TypeError, ValueError) as exc:
        raise ImportFormatError(f"sidecar is not a capture sidecar ({exc})", path=name) from exc
    if info.format_version != CAPTURE_FORMAT_VERSION:
        raise ImportFormatError(f"capture format version {info.format_version} is not supported "
                                f"(this gaitdash reads {CAPTURE_FORMAT_VERSION})", path=name)
    return info


def _stats_text(stats: ReceiverStats) -> str:
    f = stats.frames
    parts = [f"{f.frames_ok} frames", f"{f.crc_errors} CRC errors",
             f"{f.header_errors + f.length_errors} bad headers",
             f"{stats.bytes_skipped} bytes skipped"]
    if stats.transport is not None:
        parts.append(f"{stats.transport.checksum_errors} API checksum errors")
    return ", ".join(parts)


def _split_runs(frames: Sequence[Frame]) -> list[list[Frame]]:
    """Runs between device restarts: the unwrapped sequence or clock goes backwards where the
    decoder started a new epoch (``DecoderStats.resets``)."""
    runs: list[list[Frame]] = [[]]
    last: tuple[int, int] | None = None
    for f in frames:
        seq = f.seq if f.seq_unwrapped is None else f.seq_unwrapped
        t = f.timestamp_us if f.time_unwrapped_us is None else f.time_unwrapped_us
        if last is not None and (seq <= last[0] or t < last[1]) and runs[-1]:
            runs.append([])
        runs[-1].append(f)
        last = (seq, t)
    return runs


def _n_data(frames: Sequence[Frame]) -> int:
    return sum(isinstance(f, DataFrame) for f in frames)


def _config_dict(cfg: DeviceConfig) -> dict[str, Any]:
    return dict(to_jsonable(cfg))


def _check_configs(configs: Sequence[DeviceConfig], *, path: str) -> None:
    first = configs[0]
    try:
        units.scales(first)
    except ValueError as exc:
        raise ImportFormatError(f"configuration frame: {exc}", path=path) from exc
    for k, cfg in enumerate(configs[1:], start=2):
        changed = [n for n in _UNIT_FIELDS if getattr(cfg, n) != getattr(first, n)]
        if changed:
            what = ", ".join(f"{n} {to_jsonable(getattr(first, n))} → "
                             f"{to_jsonable(getattr(cfg, n))}" for n in changed)
            raise ImportFormatError(f"the device configuration changed mid-capture "
                                    f"(configuration frame {k}: {what}): the units of the "
                                    "later data differ; record each setting separately",
                                    path=path)


def import_capture(data: bytes, *, filename: str = "<capture>", xbee_mode: str | None = None,
                   sidecar: Mapping[str, Any] | bytes | str | None = None,
                   sidecar_filename: str | None = None, radio_source: str | None = None,
                   max_garbage_fraction: float = MAX_GARBAGE_FRACTION) -> Recording:
    """Decode a raw capture or a device recording into a recording of its modules.

    Args:
        data: the file's bytes.
        filename: the name errors and the report give the file.
        xbee_mode: ``"at"``, ``"api1"`` or ``"api2"``; overrides the sidecar.
        sidecar: the capture's sidecar (dict or JSON bytes), for its XBee mode.
        sidecar_filename: the sidecar's name in errors (default ``<filename>.json``).
        radio_source: the radio address (hex, as in the report) to import when an API capture
            holds frames from several.
        max_garbage_fraction: largest share of undecodable bytes accepted.

    Raises:
        ImportFormatError: see the module docstring.
    """
    path = filename
    if not data:
        raise ImportFormatError("empty file", path=path)
    warnings: list[str] = []
    info: CaptureInfo | None = None
    if sidecar is not None:
        info = parse_sidecar(sidecar, name=sidecar_filename or f"{filename}.json")
    scores: dict[str, int] | None = None
    if xbee_mode is not None:
        mode, mode_source = _check_mode(xbee_mode, path=path), "argument"
        if info is not None and info.xbee_mode != mode:
            warnings.append(f"XBee mode {mode!r} given overrides the sidecar's "
                            f"{info.xbee_mode!r}")
    elif info is not None:
        mode, mode_source = info.xbee_mode, "sidecar"
    else:
        mode, scores = detect_xbee_mode(data)
        mode_source = "detected"
    decoded = _decode(data, mode)
    stats = decoded.stats
    how = f"decoded as {_MODE_NAMES[mode]} ({mode_source})"
    if stats.frames_ok == 0:
        tried = ("; frames per mode tried: " + ", ".join(
            f"{_MODE_NAMES[m]} {n}" for m, n in scores.items())) if scores else ""
        raise NoFramesError(f"no ASMS frames found: not a gaitdash capture or device "
                                f"recording ({len(data)} bytes {how}: {_stats_text(stats)}"
                                f"{tried})", path=path)
    garbage = stats.bytes_skipped / len(data)
    if garbage > max_garbage_fraction:
        raise ImportFormatError(f"mostly undecodable: {garbage:.0%} of {len(data)} bytes could "
                                f"not be decoded ({how}: {_stats_text(stats)}); check the XBee "
                                "mode and the link", path=path)

    by_source: dict[RadioAddress | None, list[Frame]] = {}
    for src, f in decoded.frames:
        by_source.setdefault(src, []).append(f)
    with_data = {src: fr for src, fr in by_source.items() if _n_data(fr)}
    if radio_source is not None:
        chosen = [s for s in by_source if str(s).upper() == radio_source.strip().upper()]
        if not chosen:
            raise ImportFormatError(f"radio source {radio_source!r} is not in the capture "
                                    f"(sources: {[str(s) for s in by_source]})", path=path)
        source_key = chosen[0]
    elif len(with_data) > 1:
        listing = ", ".join(f"{s}: {_n_data(fr)} data frames" for s, fr in with_data.items())
        raise ImportFormatError(f"the capture holds frames from {len(with_data)} radios "
                                f"({listing}): choose one with radio_source", path=path)
    else:
        source_key = next(iter(with_data)) if with_data else next(iter(by_source))
    frames = by_source[source_key]

    n_data = _n_data(frames)
    n_config = len(frames) - n_data
    if n_data == 0:
        raise NoFramesError(f"no data frames: only {n_config} configuration frame(s) "
                                f"({how})", path=path)
    if n_config == 0:
        raise NoFramesError(f"no configuration frame: the units of the data are unknown "
                                f"({n_data} data frames, {how}); capture at least one second "
                                "after the device starts streaming", path=path)
    types = {f.frame_type for f in frames if isinstance(f, DataFrame)}
    if len(types) > 1:
        n_live = sum(isinstance(f, DataFrame) and f.frame_type is FrameType.LIVE for f in frames)
        raise ImportFormatError(f"the file mixes LIVE ({n_live}) and RAW ({n_data - n_live}) "
                                "data frames: a live capture and a device recording must be "
                                "imported separately", path=path)
    ftype = FrameType(types.pop())

    runs = _split_runs(frames)
    run = max(runs, key=_n_data) if len(runs) > 1 else runs[0]
    if len(runs) > 1:
        warnings.append(f"the device restarted {len(runs) - 1} time(s) during the capture: "
                        f"imported the longest of {len(runs)} runs ({_n_data(run)} of {n_data} "
                        "data frames)")
    configs = [f.config for f in run if isinstance(f, ConfigFrame)]
    if not configs:
        raise ImportFormatError("no configuration frame in the longest run between device "
                                "restarts: the units of its data are unknown", path=path)
    _check_configs(configs, path=path)
    cfg = configs[0]
    if cfg.stream_type is not ftype:
        warnings.append(f"the configuration announces {cfg.stream_type.name} frames but the "
                        f"data frames are {ftype.name}")
    try:
        rec = frames_to_recording(run, cfg, source="asms")
    except ValueError as exc:
        raise ImportFormatError(str(exc), path=path) from exc

    ds = stats.frames
    modules = {seg: {"module": s.module, "samples": s.n_samples,
                     "invalid_gyro": int((~s.gyr_valid).sum()) if s.gyr_valid is not None else 0}
               for seg, s in rec.modules.items()}
    t0 = min(float(s.time_s[0]) for s in rec.modules.values())
    t1 = max(float(s.time_s[-1]) for s in rec.modules.values())
    report: dict[str, Any] = {
        "file": filename,
        "format": "capture",
        "kind": "device recording (RAW, full rate)" if ftype is FrameType.RAW
        else "live capture (LIVE increments)",
        "bytes": len(data),
        "xbee_mode": mode,
        "xbee_mode_source": mode_source,
        "frame_type": ftype.name,
        "data_frames": _n_data(run),
        "config_frames": len(configs),
        "frame_rate_hz": cfg.frame_rate_hz,
        "duration_s": t1 - t0,
        "dropped_frames": ds.dropped_frames,
        "crc_errors": ds.crc_errors,
        "duplicates": ds.duplicates,
        "resets": ds.resets,
        "truncated": ds.truncated,
        "incomplete_tail_bytes": decoded.incomplete_tail_bytes,
        "bytes_skipped": stats.bytes_skipped,
        "garbage_fraction": garbage,
        "decoder": dataclasses.asdict(ds),
        "transport": None if stats.transport is None else dataclasses.asdict(stats.transport),
        "radio_sources": None if mode == "at" else {str(s): len(fr)
                                                    for s, fr in by_source.items()},
        "radio_source": None if source_key is None else str(source_key),
        "device_config": _config_dict(cfg),
        "modules": modules,
        "warnings": warnings,
    }
    if scores is not None:
        report["mode_scores"] = scores
    if info is not None:
        report["sidecar"] = info.to_dict()
    if ds.dropped_frames:
        warnings.append(f"{ds.dropped_frames} frame(s) lost on the link (sequence gaps)")
    if decoded.incomplete_tail_bytes:
        warnings.append(f"the file ends inside a frame ({decoded.incomplete_tail_bytes} bytes "
                        "of an incomplete frame skipped): truncated capture")
    report = to_jsonable(report)
    return dataclasses.replace(rec, metadata={**rec.metadata, "import_report": report})
