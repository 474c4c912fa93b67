"""Decoded frames → :class:`fusion.recording.Recording`: the one door from the wire to fusion.

LIVE frames become orientation/velocity increments (strapdown, exact at the live rate), RAW
frames (the device's full-rate recording) sampled rates and specific force. Units come from
the configuration frame; the magnetometer is kept only where a fresh sample arrived.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fusion.conventions import MODULE_SEGMENTS
from fusion.recording import ModuleSignals, Recording, SensorConfig
from hardware import units
from hardware.frames import ConfigFrame, DeviceConfig, Frame, FrameType

__all__ = ["first_config", "frames_to_recording", "sensor_config", "signals_from_samples"]


def first_config(frames: Sequence[Frame]) -> DeviceConfig | None:
    """The first configuration frame's contents (units depend on it)."""
    return next((f.config for f in frames if isinstance(f, ConfigFrame)), None)


def sensor_config(config: DeviceConfig) -> SensorConfig:
    """The session metadata view of a device configuration."""
    return SensorConfig(
        gyro_range_dps=float(config.gyro_range_dps),
        accel_range_g=float(config.accel_range_g),
        mag_range_gauss=units.mag_range_gauss(config.mag_gain_code),
        dlpf_hz=units.dlpf_bandwidth_hz(config.dlpf_cfg),
        sample_rate_hz=float(config.sample_rate_hz),
        mag_rate_hz=units.mag_rate_hz(config.mag_rate_code),
        mag_unit="µT",
        reference_name="DMP",
        reference_has_magnetometer=False,
    )


def signals_from_samples(s: units.ModuleSamples) -> ModuleSignals | None:
    """One module's converted samples as fusion input; None if the module never reported.

    Rows repeating an earlier device time (a duplicated frame) are dropped, so time is
    strictly increasing; rows where the module was absent stay, with invalid masks.
    """
    keep = np.concatenate([[True], np.diff(s.time_s) > 0]) & np.isfinite(s.time_s)
    if not np.any(s.ok[keep]):
        return None
    module = f"M{s.module + 1}"
    live = s.frame_type is FrameType.LIVE
    ok = s.ok[keep]
    return ModuleSignals(
        module=module,
        segment=MODULE_SEGMENTS[module],
        time_s=s.time_s[keep],
        gyr_increment_rad=s.delta_angle_rad[keep] if live and s.delta_angle_rad is not None
        else None,
        vel_increment_m_s=s.delta_velocity_m_s[keep] if live and s.delta_velocity_m_s
        is not None else None,
        gyr_rad_s=None if live or s.gyr_rad_s is None else s.gyr_rad_s[keep],
        acc_m_s2=None if live or s.acc_m_s2 is None else s.acc_m_s2[keep],
        mag=s.mag_ut[keep],
        ref_quat=s.quat[keep],
        gyr_valid=ok & ~s.gyro_saturated[keep],
        acc_valid=ok & ~s.accel_saturated[keep],
        mag_valid=(s.mag_fresh & s.mag_valid)[keep],
        ref_valid=s.quat_valid[keep],
    )


def frames_to_recording(frames: Sequence[Frame], config: DeviceConfig | None = None, *,
                        source: str = "asms") -> Recording:
    """All modules of a run of LIVE or RAW frames (configuration frames may be interleaved).

    ``config`` defaults to the first configuration frame in ``frames``.
    """
    cfg = config or first_config(frames)
    if cfg is None:
        raise ValueError("no configuration frame: the units of the data are unknown")
    modules: dict[str, ModuleSignals] = {}
    for samples in units.all_module_arrays(frames, cfg).values():
        sig = signals_from_samples(samples)
        if sig is not None:
            modules[sig.segment] = sig
    if not modules:
        raise ValueError("no module data in the frames")
    return Recording(modules=modules, config=sensor_config(cfg), source=source,
                     metadata={"device_config": cfg.__dict__ | {"stream_type":
                                                                 int(cfg.stream_type)},
                               "frame_rate_hz": cfg.sample_rate_hz / cfg.stream_divider})
