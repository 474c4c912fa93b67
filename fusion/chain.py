"""Stage 2: the articulated chain — segment orientations, joint angles, Eq. 11 trajectories.

Sensor-to-segment alignment comes from the upright still posture (paper 2.3.3): in it, every
segment frame is taken to coincide with **one body frame** built from gravity and the pelvis
heading — X anterior, Y up, Z right (ISB) — so joint angles are zero standing and no segment's
frame depends on where east or north happens to be.

Joint angles follow the joint coordinate system (Grood & Suntay 1983; ISB, Wu et al. 2002):
the relative rotation ``R = R_proximalᵀ·R_distal`` (paper Eq. 9, ``q_r*⊗q_m``) decomposed as
intrinsic Z-X-Y: flexion about the proximal segment's mediolateral axis, ab/adduction about the
floating axis, internal/external rotation about the distal segment's long axis. Flexion past
90° neither locks nor leaks into abduction. Signs per joint and side come from
:mod:`fusion.conventions`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fusion.conventions import FLEXION_SIGN, JOINTS, SIDE_SIGN, Joint
from fusion.rotations import (
    FloatArray,
    dcm_to_quat,
    euler_zxy_from_dcm,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_to_dcm,
    relative_orientation,
    rotate,
)

__all__ = [
    "PELVIS_FORWARD_AXIS",
    "ChainAlignment",
    "align_chain",
    "body_frame",
    "joint_angles",
    "mean_quaternion",
    "panel_orientations",
    "segment_orientations",
    "trajectory_points",
    "walking_heading",
]

#: Mounting convention of the pelvis module (M1): its sensor +x axis points anterior. Only
#: the horizontal part of this axis matters, so the module may be tilted on the sacrum.
PELVIS_FORWARD_AXIS = np.array([1.0, 0.0, 0.0])
EARTH_UP = np.array([0.0, 0.0, 1.0])
#: The walking direction refines the body's heading from the legs' flexion axes only within
#: this angle (deg): the axes' own error is a few degrees; a walk that set off turned is not
#: the stand's facing direction.
MAX_WALK_TURN_DEG = 30.0


def mean_quaternion(q: FloatArray) -> FloatArray:
    """Average orientation of a still period (principal eigenvector of Σ qqᵀ; sign-safe)."""
    q = np.asarray(q, dtype=np.float64)
    q = q[np.all(np.isfinite(q), axis=1)]
    if len(q) == 0:
        raise ValueError("no valid orientation in the averaging window")
    _, vecs = np.linalg.eigh(q.T @ q)
    return quat_normalize(vecs[:, -1])


def body_frame(forward_earth: FloatArray) -> FloatArray:
    """Body frame (X anterior, Y up, Z right) → earth, from a forward direction in ENU."""
    f = np.asarray(forward_earth, dtype=np.float64).copy()
    f[2] = 0.0
    norm = np.linalg.norm(f)
    if norm < 1e-6:
        raise ValueError("the forward axis is vertical: cannot define a heading")
    x = f / norm
    y = np.array([0.0, 0.0, 1.0])
    z = np.cross(x, y)
    return dcm_to_quat(np.stack([x, y, z], axis=1))


def walking_heading(q_segments: Mapping[str, FloatArray], q_body: FloatArray,
                    moving: np.ndarray) -> FloatArray:
    """Refined body frame whose anterior axis is the walking direction (batch only).

    In gait, thighs and shanks turn mostly about the mediolateral axis: the principal
    horizontal axis of their earth-frame angular motion is the body's Z. The sign is taken
    from the standing-posture body frame (which it can only correct by < 90°).
    """
    axes = []
    for seg in ("left_thigh", "left_shank", "right_thigh", "right_shank"):
        q = q_segments.get(seg)
        if q is None:
            continue
        qm = q[moving]
        rel = quat_multiply(qm[1:], quat_conjugate(qm[:-1]))  # earth-frame increments
        rel = np.where(rel[:, :1] < 0, -rel, rel)
        axes.append(rel[:, 1:3])  # horizontal part of the increment's axis·sin(θ/2)
    if not axes:
        return q_body
    v = np.concatenate(axes)
    v = v[np.all(np.isfinite(v), axis=1)]
    if len(v) < 10:
        return q_body
    _, vecs = np.linalg.eigh(v.T @ v)
    lateral = np.array([vecs[0, -1], vecs[1, -1], 0.0])
    z_old = rotate(q_body, [0.0, 0.0, 1.0])
    if lateral @ z_old < 0:
        lateral = -lateral
    forward = np.cross(np.array([0.0, 0.0, 1.0]), lateral)  # up × right = anterior
    return body_frame(forward)


@dataclass(frozen=True)
class ChainAlignment:
    """Sensor-to-segment rotations (segment frame expressed in sensor axes) and the body
    frame they were built from."""

    body_to_earth: FloatArray
    segment_in_sensor: dict[str, FloatArray]
    still: tuple[int, int]


def align_chain(q_sensors: Mapping[str, FloatArray], still: tuple[int, int], *,
                pelvis: str = "pelvis",
                pelvis_forward_axis: FloatArray = PELVIS_FORWARD_AXIS,
                moving: np.ndarray | None = None,
                windows: Mapping[str, tuple[int, int]] | None = None,
                right_earth: FloatArray | None = None) -> ChainAlignment:
    """Calibrate every segment from the upright still posture ``still`` (sample range).

    Args:
        moving: a mask of walking samples: refines the heading from the walking direction.
        windows: per segment, its own still window where it differs from ``still`` (a module
            that fidgeted there, :mod:`fusion.alignment_window`): it is aligned to the body
            frame of that moment, which the pelvis (aligned on ``still``) gives.
        right_earth: the body's right (ENU, at ``still``) when known from the legs
            (:mod:`fusion.functional_axes`): the body frame's heading then needs no mounting
            convention for the pelvis module (an Xsens pelvis sensor's +x points up). The
            walking direction (``moving``) refines it only where the two agree within
            :data:`MAX_WALK_TURN_DEG`: it says where the body faced in the stand only if the
            walk went straight ahead from it (the paper's protocol; the OpenSense example
            walk turns 90° first, and flexion then read as adduction).
    """
    windows = dict(windows or {})
    win = {seg: windows.get(seg, still) for seg in q_sensors}
    q_still = {seg: mean_quaternion(q[win[seg][0]:win[seg][1]]) for seg, q in q_sensors.items()}
    if pelvis not in q_still:
        raise ValueError("the body frame needs the pelvis module")
    if right_earth is not None:
        forward = np.cross(EARTH_UP, np.asarray(right_earth, dtype=np.float64))
    else:
        forward = rotate(q_still[pelvis], pelvis_forward_axis)
    q_body = body_frame(forward)

    def offsets_for(q_body: FloatArray) -> dict[str, FloatArray]:
        pelvis_offset = quat_multiply(quat_conjugate(q_still[pelvis]), q_body)
        out = {}
        for seg, q in q_still.items():
            if win[seg] == win[pelvis]:
                out[seg] = quat_multiply(quat_conjugate(q), q_body)
                continue
            w0, w1 = win[seg]  # the body frame then: the pelvis segment's heading, upright
            pelvis_then = quat_multiply(mean_quaternion(q_sensors[pelvis][w0:w1]),
                                        pelvis_offset)
            out[seg] = quat_multiply(quat_conjugate(q),
                                     body_frame(rotate(pelvis_then, [1.0, 0.0, 0.0])))
        return out

    offsets = offsets_for(q_body)
    if moving is not None and np.count_nonzero(moving) > 10:
        segs = segment_orientations(q_sensors, ChainAlignment(q_body, offsets, still))
        walked = walking_heading(segs, q_body, moving)
        turn = float(np.degrees(np.arccos(np.clip(
            rotate(walked, [0.0, 0.0, 1.0]) @ rotate(q_body, [0.0, 0.0, 1.0]), -1.0, 1.0))))
        if right_earth is None or turn <= MAX_WALK_TURN_DEG:
            q_body = walked
            offsets = offsets_for(q_body)
    return ChainAlignment(q_body, offsets, still)


def segment_orientations(q_sensors: Mapping[str, FloatArray],
                         alignment: ChainAlignment) -> dict[str, FloatArray]:
    """Segment (anatomical) orientation → earth for every aligned sensor."""
    return {seg: quat_multiply(q, alignment.segment_in_sensor[seg])
            for seg, q in q_sensors.items() if seg in alignment.segment_in_sensor}


#: The paper's panel axes (results, section 3): X anterior (ab/adduction about it), Y left
#: (flexion/extension), Z up (internal/external rotation) — in ISB segment coordinates.
_PANEL_IN_SEGMENT = dcm_to_quat(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]))


def panel_orientations(q_segments: Mapping[str, FloatArray],
                       alignment: ChainAlignment) -> dict[str, FloatArray]:
    """Each segment relative to the standing body frame, in the paper's panel axes.

    Identity while standing; Eq. 10 of these gives the 21 per-segment Euler plots with pitch
    (about the mediolateral axis) far from its ±90° singularity throughout gait — unlike the
    raw module orientation, whose Eq. 10 angles depend on how each module was strapped on.
    """
    to_body = quat_conjugate(alignment.body_to_earth)
    p, p_inv = _PANEL_IN_SEGMENT, quat_conjugate(_PANEL_IN_SEGMENT)
    return {seg: quat_multiply(quat_multiply(p_inv, quat_multiply(to_body, q)), p)
            for seg, q in q_segments.items()}


def _jcs_angles(q_prox: FloatArray, q_dist: FloatArray, joint: Joint) -> FloatArray:
    rel = relative_orientation(q_prox, q_dist)  # Eq. 9
    a, b, c = np.moveaxis(euler_zxy_from_dcm(quat_to_dcm(rel)), -1, 0)
    side = SIDE_SIGN[joint.side]
    return np.degrees(np.stack([FLEXION_SIGN[joint.kind] * a, side * b, side * c], axis=-1))


def joint_angles(q_segments: Mapping[str, FloatArray],
                 joints: tuple[Joint, ...] = JOINTS) -> dict[str, FloatArray]:
    """Clinical joint angles (N,3), degrees: flexion (ankle: dorsiflexion), adduction (ankle:
    inversion), internal rotation — each positive on both sides."""
    return {j.name: _jcs_angles(q_segments[j.proximal], q_segments[j.distal], j)
            for j in joints if j.proximal in q_segments and j.distal in q_segments}


def trajectory_points(q: FloatArray, point: FloatArray | None = None) -> FloatArray:
    """Paper Eq. 11: the point [0, 0, −1] carried by each sample's DCM, in earth axes."""
    p = np.array([0.0, 0.0, -1.0]) if point is None else np.asarray(point, dtype=np.float64)
    return rotate(q, np.broadcast_to(p, (*np.shape(q)[:-1], 3)))
