"""Project-wide conventions: frames, units, the suit's modules, segments and joints.

Fixed once here; every importer converts to them where data enters.
- Quaternions ``[w, x, y, z]``, sensor → earth; earth frame ENU (x east, y magnetic north, z up).
- Internal units: seconds, rad/s, m/s², magnetometer in any consistent unit (only its direction
  and, for disturbance checks, its norm relative to the calibration matter).
- Segment (anatomical) frames follow ISB (Wu et al. 2002): X anterior, Y superior, Z right.
  In the upright still posture all seven segment frames coincide with one body frame built
  from gravity and the pelvis heading.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

GRAVITY_M_S2: Final = 9.80665
EARTH_UP_ENU: Final = np.array([0.0, 0.0, 1.0])

#: Module id → segment, as laid out in the paper (section 2.3.1).
MODULE_SEGMENTS: Final[dict[str, str]] = {
    "M1": "pelvis",
    "M2": "left_thigh",
    "M3": "left_shank",
    "M4": "left_foot",
    "M5": "right_thigh",
    "M6": "right_shank",
    "M7": "right_foot",
}
SEGMENTS: Final[tuple[str, ...]] = tuple(MODULE_SEGMENTS.values())
SEGMENT_MODULES: Final[dict[str, str]] = {s: m for m, s in MODULE_SEGMENTS.items()}


@dataclass(frozen=True)
class Joint:
    """A joint of the articulated chain: ``proximal`` is Eq. 9's reference segment q_r."""

    name: str
    proximal: str
    distal: str
    side: str  # "left" | "right"
    kind: str  # "hip" | "knee" | "ankle"


JOINTS: Final[tuple[Joint, ...]] = tuple(
    Joint(f"{side}_{kind}", prox, f"{side}_{dist}", side, kind)
    for side in ("left", "right")
    for kind, prox, dist in (
        ("hip", "pelvis", "thigh"),
        ("knee", f"{side}_thigh", "shank"),
        ("ankle", f"{side}_shank", "foot"),
    )
)

#: (knee, thigh, shank) for each knee: the hinges of the constraint methods.
KNEE_CHAINS: Final[tuple[tuple[str, str, str], ...]] = tuple(
    (j.name, j.proximal, j.distal) for j in JOINTS if j.kind == "knee")

#: Clinical names of the three joint angles, per joint kind (JCS order: e1, e2, e3).
JOINT_ANGLE_NAMES: Final[dict[str, tuple[str, str, str]]] = {
    "hip": ("flexion", "adduction", "internal_rotation"),
    "knee": ("flexion", "adduction", "internal_rotation"),
    "ankle": ("dorsiflexion", "inversion", "internal_rotation"),
}

#: Sign of the JCS angles (Z-X-Y about ISB axes) that makes the clinical angle positive.
#: Flexion: +Z (right) rotation is hip flexion and ankle dorsiflexion but knee *extension*.
#: Ab/adduction and axial rotation: +X / +Y are adduction / internal rotation on the right
#: side and the opposite on the left, so both sides report adduction and internal rotation
#: (and inversion at the ankle) as positive.
FLEXION_SIGN: Final[dict[str, float]] = {"hip": 1.0, "knee": -1.0, "ankle": 1.0}
SIDE_SIGN: Final[dict[str, float]] = {"left": -1.0, "right": 1.0}

#: Paper Eq. 10 per-segment Euler axes, in the order the panels show them.
EULER_AXES: Final[tuple[str, str, str]] = ("x_roll", "y_pitch", "z_yaw")
