"""The ASMS frame types as Python values (the layout is in ``PROTOCOL.md``).

Frames hold raw integer fields exactly as on the wire, so ``decode(encode(f)) == f`` can be
tested; conversion to SI units is :mod:`hardware.units`' job. The decoder fills the unwrapped
sequence number and timestamp, which take no part in equality.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Final

PROTOCOL_VERSION: Final = 1
SYNC: Final = b"\xa5\x5a"
HEADER_SIZE: Final = 12  # sync 2, version/type 1, length 2, seq 2, timestamp 4, mask 1
CRC_SIZE: Final = 2
MODULE_BLOCK_SIZE: Final = 27
CONFIG_BODY_SIZE: Final = 22
MIN_LENGTH: Final = 7  # seq + timestamp + mask
MAX_LENGTH: Final = 498
MAX_FRAME_SIZE: Final = 5 + MAX_LENGTH + CRC_SIZE  # 505
N_MODULES: Final = 7

#: Fixed-point scales of the LIVE module block.
DELTA_ANGLE_LSB_RAD: Final = 2.0**-15
DELTA_VELOCITY_LSB_M_S: Final = 2.0**-12
QUAT_Q14_ONE: Final = 16384


class FrameType(IntEnum):
    LIVE = 1
    CONFIG = 2
    RAW = 3


class Status(IntEnum):
    """Bits of a module block's status byte."""

    MAG_FRESH = 1 << 0
    MAG_OVERFLOW = 1 << 1
    GYRO_SATURATED = 1 << 2
    ACCEL_SATURATED = 1 << 3
    DMP_VALID = 1 << 4
    READ_ERROR = 1 << 5


@dataclass(frozen=True)
class ModuleBlock:
    """One module's 27 bytes. LIVE: ``motion`` = Δθ counts, ``accel`` = Δv counts; RAW: gyro and
    accel counts. ``mag_xzy`` is in HMC5883L register order (X, Z, Y)."""

    motion: tuple[int, int, int]
    accel: tuple[int, int, int]
    mag_xzy: tuple[int, int, int]
    quat_q14: tuple[int, int, int, int]
    status: int


@dataclass(frozen=True)
class DataFrame:
    """A LIVE or RAW frame: ``modules[i]`` is the block of module index i (0 = M1), for each
    bit set in the mask; ``timestamp_us`` is the device time of the frame's last sample."""

    frame_type: FrameType
    seq: int
    timestamp_us: int
    modules: dict[int, ModuleBlock]
    seq_unwrapped: int | None = field(default=None, compare=False)
    time_unwrapped_us: int | None = field(default=None, compare=False)

    @property
    def module_mask(self) -> int:
        mask = 0
        for i in self.modules:
            mask |= 1 << i
        return mask


@dataclass(frozen=True)
class DeviceConfig:
    """The configuration frame's body: everything the units depend on."""

    device_id: int = 1
    firmware_version: int = 1
    sample_rate_hz: int = 200
    stream_divider: int = 5
    stream_type: FrameType = FrameType.LIVE
    gyro_range_dps: int = 250
    accel_range_g: int = 2
    dlpf_cfg: int = 6
    mag_gain_code: int = 1
    mag_rate_code: int = 6
    quat_format: int = 0
    mag_axis_map: tuple[int, int, int] = (1, 2, 3)
    module_mask: int = 0x7F
    xbee_mode: int = 0

    @property
    def frame_rate_hz(self) -> float:
        return self.sample_rate_hz / self.stream_divider


@dataclass(frozen=True)
class ConfigFrame:
    seq: int
    timestamp_us: int
    config: DeviceConfig
    seq_unwrapped: int | None = field(default=None, compare=False)
    time_unwrapped_us: int | None = field(default=None, compare=False)


Frame = DataFrame | ConfigFrame
