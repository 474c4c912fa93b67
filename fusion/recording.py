"""The recording type every source produces: synthetic lab, radio frames, CSV, Xsens exports.

A :class:`Recording` holds one :class:`ModuleSignals` per sensor module, each with its own
timestamps (modules of a radio frame share them; separately exported vendor files need not),
optional channels with validity masks, and metadata that says what the numbers mean.

Gyroscope data comes either as **rates** (rad/s at each timestamp) or as **orientation
increments** (rotation vectors, rad, integrated on the device over the interval that *ends* at
each timestamp — strapdown integration, which keeps full-rate accuracy over a slow radio).
Likewise the accelerometer as specific force (m/s²) or velocity increments (m/s).
:meth:`ModuleSignals.gyro_rates` turns either form into the rates the filter kernel consumes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from fusion.conventions import MODULE_SEGMENTS
from fusion.rotations import FloatArray

__all__ = ["ModuleSignals", "Recording", "SensorConfig"]

BoolArray = np.ndarray


@dataclass(frozen=True)
class SensorConfig:
    """How the samples were produced: what the units and the limits depend on.

    Ranges are full-scale (±); ``None`` means not known / not applicable.
    """

    gyro_range_dps: float | None = None
    accel_range_g: float | None = None
    mag_range_gauss: float | None = None
    dlpf_hz: float | None = None
    sample_rate_hz: float | None = None
    mag_rate_hz: float | None = None
    mag_unit: str = "a.u."
    reference_name: str | None = None  # "DMP", "Xsens", "truth"...
    reference_has_magnetometer: bool = False

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _optional(a: Any, shape_tail: tuple[int, ...], n: int, name: str) -> FloatArray | None:
    if a is None:
        return None
    arr = np.ascontiguousarray(a, dtype=np.float64)
    if arr.shape != (n, *shape_tail):
        raise ValueError(f"{name}: expected shape {(n, *shape_tail)}, got {arr.shape}")
    return arr


def _mask(m: Any, n: int, name: str, data: FloatArray | None) -> BoolArray | None:
    if data is None:
        return None
    if m is None:
        return np.all(np.isfinite(data), axis=-1)
    mask = np.asarray(m, dtype=bool)
    if mask.shape != (n,):
        raise ValueError(f"{name}: expected shape {(n,)}, got {mask.shape}")
    return mask & np.all(np.isfinite(data), axis=-1)


@dataclass(frozen=True)
class ModuleSignals:
    """One module's channels. Every channel is optional; masks default to "finite".

    ``mag_valid`` is False for samples that are invalid (overflow) *or stale* (the HMC5883L
    updates at ≤ 75 Hz while the gyro runs at 200 Hz: a repeated register value is not a new
    measurement).
    """

    module: str
    segment: str
    time_s: FloatArray
    gyr_rad_s: FloatArray | None = None
    gyr_increment_rad: FloatArray | None = None
    acc_m_s2: FloatArray | None = None
    vel_increment_m_s: FloatArray | None = None
    mag: FloatArray | None = None
    ref_quat: FloatArray | None = None
    gyr_valid: BoolArray | None = None
    acc_valid: BoolArray | None = None
    mag_valid: BoolArray | None = None
    ref_valid: BoolArray | None = None

    def __post_init__(self) -> None:
        t = np.ascontiguousarray(self.time_s, dtype=np.float64)
        if t.ndim != 1 or t.size == 0:
            raise ValueError(f"{self.module}: time_s must be a non-empty 1-D array")
        if np.any(~np.isfinite(t)) or np.any(np.diff(t) <= 0.0):
            raise ValueError(f"{self.module}: time_s must be finite and strictly increasing")
        n = t.size
        object.__setattr__(self, "time_s", t)
        if self.gyr_rad_s is not None and self.gyr_increment_rad is not None:
            raise ValueError(f"{self.module}: give gyro rates or increments, not both")
        if self.acc_m_s2 is not None and self.vel_increment_m_s is not None:
            raise ValueError(f"{self.module}: give specific force or velocity increments")
        for name in ("gyr_rad_s", "gyr_increment_rad", "acc_m_s2", "vel_increment_m_s", "mag"):
            object.__setattr__(self, name, _optional(getattr(self, name), (3,), n, name))
        object.__setattr__(self, "ref_quat", _optional(self.ref_quat, (4,), n, "ref_quat"))
        gyr = self.gyr_rad_s if self.gyr_rad_s is not None else self.gyr_increment_rad
        acc = self.acc_m_s2 if self.acc_m_s2 is not None else self.vel_increment_m_s
        object.__setattr__(self, "gyr_valid", _mask(self.gyr_valid, n, "gyr_valid", gyr))
        object.__setattr__(self, "acc_valid", _mask(self.acc_valid, n, "acc_valid", acc))
        object.__setattr__(self, "mag_valid", _mask(self.mag_valid, n, "mag_valid", self.mag))
        object.__setattr__(self, "ref_valid", _mask(self.ref_valid, n, "ref_valid",
                                                    self.ref_quat))

    @property
    def n_samples(self) -> int:
        return int(self.time_s.size)

    def intervals_s(self) -> FloatArray:
        """Δt of each sample: the time since the previous one (the first copies the second)."""
        t = self.time_s
        if t.size == 1:
            return np.array([0.0])
        dt = np.diff(t)
        return np.concatenate([dt[:1], dt])

    def increment_intervals_s(self) -> FloatArray:
        """The device interval each increment covers: the sample interval, except after a lost
        frame, where the increment still covers one frame (the median interval), not the gap."""
        dt = self.intervals_s()
        return np.minimum(dt, float(np.median(dt)))

    def gyro_rates(self) -> FloatArray | None:
        """Angular rate (rad/s) per sample, from rates or from increments over their interval.

        Across a lost frame the filter kernel bridges the gap's rotation from these rates.
        """
        if self.gyr_rad_s is not None:
            return self.gyr_rad_s
        if self.gyr_increment_rad is not None:
            return self.gyr_increment_rad / self.increment_intervals_s()[:, None]
        return None

    def specific_force(self) -> FloatArray | None:
        """Specific force (m/s²) per sample, from samples or velocity increments."""
        if self.acc_m_s2 is not None:
            return self.acc_m_s2
        if self.vel_increment_m_s is not None:
            return self.vel_increment_m_s / self.increment_intervals_s()[:, None]
        return None

    def slice(self, start: int, stop: int) -> ModuleSignals:
        """Samples ``start:stop`` of every channel (increments stay tied to their intervals)."""
        kw: dict[str, Any] = {}
        for name in ("time_s", "gyr_rad_s", "gyr_increment_rad", "acc_m_s2",
                     "vel_increment_m_s", "mag", "ref_quat", "gyr_valid", "acc_valid",
                     "mag_valid", "ref_valid"):
            v = getattr(self, name)
            kw[name] = None if v is None else v[start:stop]
        return replace(self, **kw)


@dataclass(frozen=True)
class Recording:
    """Signals of the suit's modules plus what they mean.

    ``modules`` is keyed by segment name (``pelvis``, ``left_thigh`` … see
    :data:`fusion.conventions.SEGMENTS`); each entry knows its module id.
    """

    modules: dict[str, ModuleSignals]
    config: SensorConfig = field(default_factory=SensorConfig)
    source: str = "unknown"
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for seg, sig in self.modules.items():
            if sig.segment != seg:
                raise ValueError(f"module {sig.module} is keyed as {seg} but maps to "
                                 f"{sig.segment}")

    @property
    def segments(self) -> tuple[str, ...]:
        return tuple(self.modules)

    def module_map(self) -> dict[str, str]:
        """Module id → segment, as this recording assigns them."""
        return {s.module: seg for seg, s in self.modules.items()}

    @staticmethod
    def default_module(segment: str) -> str:
        return {v: k for k, v in MODULE_SEGMENTS.items()}[segment]
