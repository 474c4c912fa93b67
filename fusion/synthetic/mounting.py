"""Where and how each module sits on its segment (paper section 2.3.1).

A mounting is a site (sensor origin in segment coordinates, metres, origin at the segment's
proximal joint centre; pelvis: mid-hip) and a rotation ``R_mount`` (sensor → segment), so
``R_sensor = R_segment · R_mount``. Nominal orientations:

- pelvis (M1, lumbar belt over the sacrum at iliac-crest height): sensor +x anterior, +z up,
  +y left. The filter relies on "+x anterior" for the pelvis; misalignment ≤ 3°;
- thigh / shank (anterior surface, mid-segment): sensor +z out of the skin (anterior),
  +x along the segment pointing up, +y right;
- foot (dorsum over the metatarsals, midway between ankle and ball of the foot): sensor +z
  out of the dorsum, +x towards the toes, the box tilted 20° nose-down with the dorsum slope.

Each thigh/shank/foot module is misaligned by a seeded rotation of up to 10°.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import ArrayLike

from fusion.rotations import FloatArray, dcm_to_quat, quat_from_rotvec, quat_multiply
from fusion.synthetic.body import BodyDims, axis_quat

__all__ = ["DORSUM_TILT_DEG", "MAX_MISALIGNMENT_DEG", "Mount", "mount_for", "nominal_mount"]

DORSUM_TILT_DEG: Final = 20.0
MAX_MISALIGNMENT_DEG: Final[dict[str, float]] = {"pelvis": 3.0, "thigh": 10.0, "shank": 10.0,
                                                 "foot": 10.0}

# Columns = sensor x, y, z axes in segment (ISB) coordinates.
_X, _Y, _Z = np.eye(3)
_PELVIS_NOMINAL: Final = np.stack([_X, -_Z, _Y], axis=-1)
_LIMB_NOMINAL: Final = np.stack([_Y, _Z, _X], axis=-1)


@dataclass(frozen=True)
class Mount:
    """Sensor site (segment coordinates, m) and orientation quaternion (sensor → segment)."""

    site_m: FloatArray
    quat: FloatArray


def _kind(segment: str) -> str:
    return segment.split("_")[-1]


def nominal_mount(segment: str, dims: BodyDims) -> Mount:
    """The ideal placement, before the seeded misalignment."""
    kind, h = _kind(segment), dims.height_m
    if kind == "pelvis":
        return Mount(np.array([-0.057 * h, 0.057 * h, 0.0]), dcm_to_quat(_PELVIS_NOMINAL))
    if kind == "thigh":
        return Mount(np.array([0.045 * h, -0.5 * dims.thigh_m, 0.0]),
                     dcm_to_quat(_LIMB_NOMINAL))
    if kind == "shank":
        return Mount(np.array([0.030 * h, -0.5 * dims.shank_m, 0.0]),
                     dcm_to_quat(_LIMB_NOMINAL))
    if kind == "foot":
        tilt = axis_quat(-np.deg2rad(DORSUM_TILT_DEG), 2)
        return Mount(np.array([0.045 * h, -0.010 * h, 0.0]),
                     quat_multiply(tilt, dcm_to_quat(_PELVIS_NOMINAL)))
    raise ValueError(f"unknown segment {segment!r}")


def mount_for(segment: str, dims: BodyDims, misalignment: ArrayLike) -> Mount:
    """Nominal mount rotated (in segment axes) by ``misalignment`` × the segment's maximum.

    ``misalignment`` is a rotation vector whose norm is a fraction in [0, 1]
    (see :class:`fusion.synthetic.sensors.ModuleHardware`).
    """
    nom = nominal_mount(segment, dims)
    rv = np.asarray(misalignment, dtype=np.float64) * np.deg2rad(
        MAX_MISALIGNMENT_DEG[_kind(segment)])
    return Mount(nom.site_m, quat_multiply(quat_from_rotvec(rv), nom.quat))
