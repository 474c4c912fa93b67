"""The sensor-to-segment alignment from walking alone, for a recording with no upright rest.

Why: the paper's calibration needs the subject to stand still upright. A capture started
while walking and stopped before the subject stood (or a patient who cannot stand still) has
no such window, and until now got no joint angles. Walking defines each leg segment's frame
nearly as well: its mediolateral axis is the flexion axis (:mod:`fusion.functional_axes`,
the functional calibration of Favre et al. 2009), its long axis the mean up direction over the
walk made perpendicular to it; the pelvis takes the legs' right, seen in its own frame sample by
sample, and its mean up. What walking cannot give is the standing posture: every angle's zero
is then the **mean posture of the walk** (a knee that flexes 0–60° reads about −20…40°), so the
ranges are right and the offsets are not — the analysis says so beside the numbers, and keeps
only flexion: adduction and rotation hang on the frames' headings, which the walk sets to
within 10–30° only (synthetic walk seed 0: flexion within 3.6–9.4° once its mean offset is
removed; rotation offsets up to 28°).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from fusion.body_headings import lateral_heading
from fusion.chain import ChainAlignment, body_frame
from fusion.functional_axes import SegmentAxis, up_in_sensor
from fusion.rotations import FloatArray, dcm_to_quat, quat_conjugate, rotate

__all__ = ["functional_alignment"]

BoolArray = NDArray[np.bool_]


def _frame(up: FloatArray, right: FloatArray) -> FloatArray | None:
    """Segment frame (X anterior, Y up, Z right) in sensor axes as a quaternion, or None."""
    z = right / np.linalg.norm(right)
    y = up - (up @ z) * z
    if np.linalg.norm(y) < 0.5:
        return None  # the flexion axis lies along the long axis: no frame
    y = y / np.linalg.norm(y)
    x = np.cross(y, z)
    return np.asarray(dcm_to_quat(np.stack([x, y, z], axis=1)), dtype=np.float64)


def functional_alignment(q_sensors: Mapping[str, FloatArray],
                         axes: Mapping[str, SegmentAxis], moving: BoolArray, *,
                         pelvis: str = "pelvis") -> ChainAlignment | None:
    """Every segment's frame from the walk (module doc); None without two signed leg axes.

    ``moving`` marks the walking samples; segments without a signed axis (and not the pelvis)
    are left out of the alignment (their joints are then not computed).
    """
    legs = {s: a for s, a in axes.items() if s in q_sensors}
    idx = np.flatnonzero(moving)
    if len(legs) < 2 or idx.size < 50:
        return None
    z = np.zeros(idx.size, dtype=np.complex128)
    for s, a in legs.items():
        h = lateral_heading(q_sensors[s][idx], a.axis)
        z += h / np.maximum(np.abs(h), 1e-12)
    ok = np.abs(z) > 0.5
    if np.count_nonzero(ok) < 50:
        return None
    right_t = np.stack([z.real, z.imag, np.zeros(z.size)], axis=1) / np.abs(z)[:, None]
    offsets: dict[str, FloatArray] = {}
    for s, q in q_sensors.items():
        up = np.nanmean(up_in_sensor(q[idx][ok]), axis=0)
        if s in legs:
            right = legs[s].axis
        elif s == pelvis:  # the legs' right seen in the pelvis frame, sample by sample
            right = np.nanmean(rotate(quat_conjugate(q[idx][ok]), right_t[ok]), axis=0)
        else:
            continue
        if not (np.all(np.isfinite(up)) and np.all(np.isfinite(right))):
            continue
        frame = _frame(up, right)
        if frame is not None:
            offsets[s] = frame
    k = int(idx[np.flatnonzero(ok)[0]])
    body = body_frame(np.cross([0.0, 0.0, 1.0], right_t[np.flatnonzero(ok)[0]]))
    return ChainAlignment(body, offsets, (k, k))
