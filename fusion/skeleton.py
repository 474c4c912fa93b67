"""A stick-and-box body for the 3D view: segment sizes from stature, poses from orientations.

Lengths are the Drillis & Contini proportions of stature H tabulated by Winter
(*Biomechanics and Motor Control of Human Movement*, 4th ed., Fig. 4.1): thigh 0.245 H,
shank 0.246 H, ankle height 0.039 H, foot length 0.152 H, foot width 0.055 H, hip width
0.191 H. The hip joint centres lie medial to the trochanters: their distance is taken as
0.100 H (≈ 17.5 cm at 1.75 m, the adult mean of hip-joint-centre regressions), not the full
hip width. With these the hip joint centre stands at 0.530 H, Winter's trochanter height.

Each segment hangs from its parent's distal joint and turns by its **segment** orientation
(ISB axes: X anterior, Y superior, Z right; segment → earth, ENU). The pelvis stays at a fixed
point above the origin: the model walks in place (the suit measures orientations, not the
path through the room). Pure numpy, vectorised over samples.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fusion.conventions import SEGMENTS
from fusion.rotations import FloatArray, quat_about_z, quat_multiply, rotate

__all__ = ["BodyDimensions", "SegmentPose", "facing_correction", "pose_body"]

DEFAULT_HEIGHT_M = 1.75


@dataclass(frozen=True)
class BodyDimensions:
    """Segment sizes (m) of one subject; ``from_height`` applies the published ratios."""

    height_m: float
    thigh_m: float
    shank_m: float
    ankle_height_m: float
    foot_length_m: float
    foot_width_m: float
    hip_width_m: float
    hip_joint_distance_m: float

    @classmethod
    def from_height(cls, height_m: float | None) -> BodyDimensions:
        h = float(height_m) if height_m else DEFAULT_HEIGHT_M
        if not 0.5 < h < 2.6:
            raise ValueError(f"stature {h} m is outside 0.5–2.6 m")
        return cls(height_m=h, thigh_m=0.245 * h, shank_m=0.246 * h,
                   ankle_height_m=0.039 * h, foot_length_m=0.152 * h,
                   foot_width_m=0.055 * h, hip_width_m=0.191 * h,
                   hip_joint_distance_m=0.100 * h)

    @property
    def hip_height_m(self) -> float:
        """Standing height of the hip joint centres (pelvis origin) above the floor."""
        return self.thigh_m + self.shank_m + self.ankle_height_m

    def box(self, segment: str) -> tuple[FloatArray, FloatArray]:
        """(centre offset from the segment's proximal joint, dimensions), segment axes."""
        h = self.height_m
        if segment == "pelvis":
            return np.array([0.0, 0.04 * h, 0.0]), np.array([0.09 * h, 0.08 * h,
                                                             self.hip_width_m])
        if segment.endswith("thigh"):
            return np.array([0.0, -self.thigh_m / 2, 0.0]), np.array([0.075 * h, self.thigh_m,
                                                                      0.075 * h])
        if segment.endswith("shank"):
            return np.array([0.0, -self.shank_m / 2, 0.0]), np.array([0.055 * h, self.shank_m,
                                                                      0.055 * h])
        if segment.endswith("foot"):
            # the ankle sits over the back quarter of the foot
            return (np.array([0.25 * self.foot_length_m, -self.ankle_height_m / 2, 0.0]),
                    np.array([self.foot_length_m, self.ankle_height_m, self.foot_width_m]))
        raise ValueError(f"unknown segment {segment!r}")


@dataclass(frozen=True)
class SegmentPose:
    """World pose of one segment's proximal joint, (N, 3) position and (N, 4) orientation."""

    position: FloatArray
    quat: FloatArray


def _parent_offset(segment: str, dims: BodyDimensions) -> tuple[str, FloatArray]:
    """The parent segment and the joint's position in the parent's axes."""
    side = segment.split("_", 1)[0]
    if segment.endswith("thigh"):
        z = dims.hip_joint_distance_m / 2 * (1.0 if side == "right" else -1.0)
        return "pelvis", np.array([0.0, 0.0, z])
    if segment.endswith("shank"):
        return f"{side}_thigh", np.array([0.0, -dims.thigh_m, 0.0])
    return f"{side}_shank", np.array([0.0, -dims.shank_m, 0.0])


def facing_correction(q_pelvis: FloatArray) -> FloatArray:
    """The rotation about the vertical that turns the pelvis's first valid forward direction
    onto earth +x, so every session opens facing the same way in the view."""
    q = np.asarray(q_pelvis, dtype=np.float64).reshape(-1, 4)
    ok = np.all(np.isfinite(q), axis=1)
    if not ok.any():
        return np.array([1.0, 0.0, 0.0, 0.0])
    fwd = rotate(q[ok][0], np.array([1.0, 0.0, 0.0]))
    yaw = float(np.arctan2(fwd[1], fwd[0]))
    return quat_about_z(-yaw)


def pose_body(q_segments: Mapping[str, FloatArray], dims: BodyDimensions,
              facing: FloatArray | None = None) -> dict[str, SegmentPose]:
    """World poses of every present segment for all samples (``q`` (N, 4) or (4,)).

    The pelvis origin (mid hip joint centres) stays at ``(0, 0, hip height)``. A segment whose
    parent was not recorded (a suit without its pelvis, a knee alone) hangs from where that
    parent's joint is in the standing posture, the missing segments held upright: the
    recorded ones still move as measured. NaN orientations give NaN poses. ``facing`` (see
    :func:`facing_correction`) turns the whole body about the vertical.
    """
    turn = np.array([1.0, 0.0, 0.0, 0.0]) if facing is None else np.asarray(facing, float)
    quats = {s: quat_multiply(turn, np.asarray(q, dtype=np.float64).reshape(-1, 4))
             for s, q in q_segments.items()}
    if not quats:
        return {}
    n = len(next(iter(quats.values())))
    upright = np.broadcast_to(turn, (n, 4)).copy()
    origin = np.broadcast_to(np.array([0.0, 0.0, dims.hip_height_m]), (n, 3)).copy()
    chain: dict[str, SegmentPose] = {"pelvis": SegmentPose(origin, quats.get("pelvis", upright))}
    for seg in SEGMENTS[1:]:  # thigh before shank before foot, per side
        parent, offset = _parent_offset(seg, dims)
        pp = chain[parent]
        joint = pp.position + rotate(pp.quat, offset)
        chain[seg] = SegmentPose(joint, quats.get(seg, upright))
    return {s: p for s, p in chain.items() if s in quats}
