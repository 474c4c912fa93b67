"""A model of the suit's firmware: what it would send for a recording of its seven modules.

Used by the device emulator (``gaitdash emulate``) and by tests: from a 200 Hz
:class:`~fusion.recording.Recording` (the synthetic lab's, or a real one) it produces the
configuration frame and LIVE frames (strapdown increments at the stream divider) or RAW frames
(every sample), with sequence numbers and device timestamps that wrap as the real ones do.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from fusion.conventions import SEGMENT_MODULES
from fusion.recording import ModuleSignals, Recording
from hardware import units
from hardware.frames import (
    ConfigFrame,
    DataFrame,
    DeviceConfig,
    Frame,
    FrameType,
    ModuleBlock,
    Status,
)
from hardware.strapdown import strapdown_increments

__all__ = ["XBEE_MODES", "as_sent", "default_config", "device_frames", "device_stream",
           "module_index"]

#: XBee mode name → (configuration code, stream divider at 200 Hz): see PROTOCOL.md §1.
XBEE_MODES: dict[str, tuple[int, int]] = {"at": (0, 5), "api1": (1, 6), "api2": (2, 6)}


def default_config(mode: str = "at", *, stream_type: FrameType = FrameType.LIVE,
                   gyro_range_dps: int = 2000, accel_range_g: int = 16,
                   dlpf_cfg: int = 3, device_id: int = 0x0A5A0001) -> DeviceConfig:
    """The configuration the emulator announces: 200 Hz, the budget's divider for ``mode``.

    Defaults are common DMP firmware ranges (±2000 °/s, ±16 g: normal gait exceeds the paper's
    ±250 °/s at the shank and foot); the paper's values are one argument away.
    """
    if mode not in XBEE_MODES:
        raise ValueError(f"mode must be one of {sorted(XBEE_MODES)}")
    code, divider = XBEE_MODES[mode]
    return DeviceConfig(device_id=device_id, sample_rate_hz=200,
                        stream_divider=divider if stream_type is FrameType.LIVE else 1,
                        stream_type=stream_type, gyro_range_dps=gyro_range_dps,
                        accel_range_g=accel_range_g, dlpf_cfg=dlpf_cfg, xbee_mode=code)


def module_index(module_id: str) -> int:
    """``"M1"`` → 0 … ``"M7"`` → 6 (the header's module mask bit)."""
    return int(module_id[1:]) - 1


@dataclass(frozen=True)
class _Blocks:
    """Per-frame wire values of one module, precomputed for a whole pass of the recording."""

    motion: np.ndarray
    accel: np.ndarray
    mag: np.ndarray
    quat: np.ndarray
    status: np.ndarray


def _last_in_group(x: np.ndarray, k: int) -> np.ndarray:
    return x[k - 1::k]


def _any_in_group(x: np.ndarray, k: int) -> np.ndarray:
    n = (x.shape[0] // k) * k
    return np.any(x[:n].reshape(-1, k), axis=1)


def _module_blocks(sig: ModuleSignals, config: DeviceConfig) -> _Blocks:
    k = config.stream_divider
    dt = 1.0 / config.sample_rate_hz
    gyr, acc = sig.gyro_rates(), sig.specific_force()
    if gyr is None or acc is None:
        raise ValueError(f"{sig.module}: the device model needs gyro and accelerometer data")
    gyr = np.nan_to_num(gyr)
    acc = np.nan_to_num(acc)
    n = (sig.n_samples // k) * k
    gyr_counts, gyr_sat = units.gyro_counts(gyr, config)
    acc_counts, acc_sat = units.accel_counts(acc, config)
    if sig.gyr_valid is not None:
        gyr_sat |= ~sig.gyr_valid
    if sig.acc_valid is not None:
        acc_sat |= ~sig.acc_valid
    if config.stream_type is FrameType.LIVE:
        d_theta, d_v = strapdown_increments(gyr, acc, dt, k)
        motion, _ = units.delta_angle_counts(d_theta)
        accel, _ = units.delta_velocity_counts(d_v)
    else:
        motion, accel = gyr_counts[:n], acc_counts[:n]
    # magnetometer: the register holds the latest sample; fresh if one arrived in the frame
    mag = sig.mag if sig.mag is not None else np.full((sig.n_samples, 3), np.nan)
    mag_new = (sig.mag_valid if sig.mag_valid is not None
               else np.zeros(sig.n_samples, bool)) & np.all(np.isfinite(mag), axis=1)
    idx = np.where(mag_new, np.arange(sig.n_samples), 0)
    np.maximum.accumulate(idx, out=idx)
    held = mag[idx]
    overflow_sample = ~np.all(np.isfinite(mag), axis=1)
    mag_counts, mag_over = units.mag_counts_xzy(np.nan_to_num(held), config)
    mag_over |= overflow_sample
    mag_counts[overflow_sample] = -4096
    quat = sig.ref_quat if sig.ref_quat is not None else np.tile([1.0, 0, 0, 0],
                                                                 (sig.n_samples, 1))
    q_ok = (sig.ref_valid if sig.ref_valid is not None
            else np.zeros(sig.n_samples, bool)) & np.all(np.isfinite(quat), axis=1)
    quat_counts = units.quat_q14_counts(np.where(q_ok[:, None], quat, [1.0, 0, 0, 0]))
    pick = (lambda x: _last_in_group(x[:n], k)) if k > 1 else (lambda x: x[:n])
    group_any = (lambda x: _any_in_group(x, k)) if k > 1 else (lambda x: x[:n])
    status = (Status.MAG_FRESH * group_any(mag_new)
              | Status.MAG_OVERFLOW * pick(mag_over)
              | Status.GYRO_SATURATED * group_any(gyr_sat)
              | Status.ACCEL_SATURATED * group_any(acc_sat)
              | Status.DMP_VALID * pick(q_ok)).astype(np.int64)
    return _Blocks(motion, accel, pick(mag_counts), pick(quat_counts), status)


def _triple(row: np.ndarray) -> tuple[int, int, int]:
    return int(row[0]), int(row[1]), int(row[2])


def _quad(row: np.ndarray) -> tuple[int, int, int, int]:
    return int(row[0]), int(row[1]), int(row[2]), int(row[3])


def _sample_times(rec: Recording) -> np.ndarray:
    return next(iter(rec.modules.values())).time_s


def device_frames(recording: Recording, config: DeviceConfig) -> list[DataFrame]:
    """One pass of the recording as data frames (raw seq/timestamps start at 0)."""
    modules = {module_index(SEGMENT_MODULES.get(seg, sig.module)): _module_blocks(sig, config)
               for seg, sig in recording.modules.items()}
    k = config.stream_divider
    t = _sample_times(recording)
    n_frames = len(t) // k
    t_frames = t[k - 1:n_frames * k:k] if k > 1 else t[:n_frames]
    frames = []
    ftype = FrameType(config.stream_type)
    for j in range(n_frames):
        blocks = {m: ModuleBlock(_triple(b.motion[j]), _triple(b.accel[j]), _triple(b.mag[j]),
                                 _quad(b.quat[j]), int(b.status[j]))
                  for m, b in sorted(modules.items())}
        frames.append(DataFrame(ftype, 0, round(float(t_frames[j] - t[0]) * 1e6), blocks))
    return frames


def as_sent(timed: Iterable[tuple[int, DataFrame]], config: DeviceConfig, *,
            config_every_s: float = 1.0) -> Iterator[Frame]:
    """Data frames at their device times (µs, running on) as the device sends them: numbered
    in sending order, the configuration first and every ``config_every_s``; the sequence
    number (u16) and the device clock (u32 µs) wrap. The one numbering of every stream."""
    seq = 0
    next_config_us = 0
    for now_us, f in timed:
        if now_us >= next_config_us:
            yield ConfigFrame(seq & 0xFFFF, now_us & 0xFFFFFFFF, config)
            seq += 1
            next_config_us = now_us + round(config_every_s * 1e6)
        yield DataFrame(f.frame_type, seq & 0xFFFF, now_us & 0xFFFFFFFF, f.modules)
        seq += 1


def device_stream(recording: Recording, config: DeviceConfig, *, loop: bool = True,
                  config_every_s: float = 1.0) -> Iterator[Frame]:
    """Frames as the device sends them (:func:`as_sent`); looping continues the sequence
    number and the device clock."""
    one_pass = device_frames(recording, config)
    if not one_pass:
        return
    t = _sample_times(recording)
    period_us = round((t[-1] - t[0] + 1.0 / config.sample_rate_hz) * 1e6)

    def timed() -> Iterator[tuple[int, DataFrame]]:
        base_us = 0
        while True:
            for f in one_pass:
                yield base_us + f.timestamp_us, f
            if not loop:
                return
            base_us += period_us

    yield from as_sent(timed(), config, config_every_s=config_every_s)
