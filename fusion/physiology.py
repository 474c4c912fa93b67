"""Which joint angles a human joint can reach: a number outside is a measurement failure, not
a patient, and the page must flag it instead of drawing it as truth.

The limits are the active range of motion of healthy adults (American Academy of Orthopaedic
Surgeons, in Greene & Heckman, *The Clinical Measurement of Joint Motion*, 1994; Norkin &
White, *Measurement of Joint Motion*, 5th ed., 2016) widened by a margin for what a static
calibration and skin-mounted sensors add (about 10°), in this project's signs
(:mod:`fusion.conventions`: flexion, adduction — ankle inversion —, internal rotation positive;
zero at the standing posture):

========  ====================  =====================  =========================
joint     flexion (ROM)         adduction (ROM)        internal rotation (ROM)
========  ====================  =====================  =========================
hip       −40…130 (ext 30,      −55…40 (abd 45,        −55…55 (45 each way)
          flex 120)             add 30)
knee      −15…150 (hyperext     −20…20 (varus/valgus   −45…45 (about 40 each way,
          ≈ 5–10, flex 135)     laxity ≈ 10)           flexed)
ankle     −60…30 (plantar 50,   −45…30 (inversion 35,  −40…40
          dorsi 20)             eversion 15)
========  ====================  =====================  =========================

Gait stays far inside (knee flexion ≈ −5…65°); the neura-walk left leg before its heading was
fixed showed −47° knee hyperextension and −115° ankle plantarflexion, which these limits name.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final

import numpy as np

from fusion.conventions import JOINT_ANGLE_NAMES
from fusion.rotations import FloatArray

__all__ = ["PHYSIOLOGICAL_RANGE_DEG", "RangeFlag", "flag_series", "outside_range", "range_flags"]

#: (low, high) in degrees per joint kind and angle (module doc).
PHYSIOLOGICAL_RANGE_DEG: Final[dict[str, dict[str, tuple[float, float]]]] = {
    "hip": {"flexion": (-40.0, 130.0), "adduction": (-55.0, 40.0),
            "internal_rotation": (-55.0, 55.0)},
    "knee": {"flexion": (-15.0, 150.0), "adduction": (-20.0, 20.0),
             "internal_rotation": (-45.0, 45.0)},
    "ankle": {"dorsiflexion": (-60.0, 30.0), "inversion": (-45.0, 30.0),
              "internal_rotation": (-40.0, 40.0)},
}


@dataclass(frozen=True)
class RangeFlag:
    """How much of one angle's series lies outside the joint's physiological range."""

    low_deg: float
    high_deg: float
    #: share of the valid samples outside (0–1)
    outside_share: float
    #: the furthest value outside (deg), None if none is
    worst_deg: float | None

    def to_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


def _kind(joint: str) -> str:
    return joint.rsplit("_", 1)[-1]


def outside_range(joint: str, angles_deg: FloatArray) -> np.ndarray:
    """Per sample and angle (N,3 bool; N,1 for a flexion-only series): outside the range.
    ``joint`` is a joint name such as ``"left_knee"``; NaN is not outside."""
    a = np.asarray(angles_deg, dtype=np.float64)
    a2 = a.reshape(a.shape[0], -1)
    lims = PHYSIOLOGICAL_RANGE_DEG[_kind(joint)]
    names = JOINT_ANGLE_NAMES[_kind(joint)][: a2.shape[1]]
    lo = np.array([lims[n][0] for n in names])
    hi = np.array([lims[n][1] for n in names])
    with np.errstate(invalid="ignore"):
        return np.asarray((a2 < lo) | (a2 > hi), dtype=bool)


def range_flags(joint: str, angles_deg: FloatArray) -> dict[str, RangeFlag]:
    """:class:`RangeFlag` per angle name of one joint's series (N,3, or N for flexion)."""
    a = np.asarray(angles_deg, dtype=np.float64).reshape(np.shape(angles_deg)[0], -1)
    out_mask = outside_range(joint, a)
    lims = PHYSIOLOGICAL_RANGE_DEG[_kind(joint)]
    flags: dict[str, RangeFlag] = {}
    for k, name in enumerate(JOINT_ANGLE_NAMES[_kind(joint)][: a.shape[1]]):
        lo, hi = lims[name]
        col = a[:, k]
        valid = np.isfinite(col)
        n = int(np.count_nonzero(valid))
        bad = out_mask[:, k] & valid
        worst = None
        if np.any(bad):
            excess = np.where(col[bad] > hi, col[bad] - hi, lo - col[bad])
            worst = float(col[bad][int(np.argmax(excess))])
        flags[name] = RangeFlag(lo, hi, float(np.count_nonzero(bad) / n) if n else 0.0, worst)
    return flags


def flag_series(series: Mapping[str, FloatArray]) -> dict[str, dict[str, RangeFlag]]:
    """:func:`range_flags` of every joint series given (joint name → angles)."""
    return {j: range_flags(j, a) for j, a in series.items()}
