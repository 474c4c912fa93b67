"""Kinematic body model: pelvis trajectory, joint angles → segment orientations and positions.

Everything is an analytic, smooth function of time, so one motion can be sampled at any rate
and differentiated numerically with a tiny step. The model is purely kinematic: the pelvis
progresses at the prescribed speed and the legs follow the normative curves; ground contact is
not enforced. The ankle advances ≈ 10 cm over a stance (about what the real heel and forefoot
rockers give) and dips ≤ 2 cm below its standing height; this only perturbs the small linear
accelerations of a foot in stance.

Frames (see :mod:`fusion.conventions`): ISB segment frames (X anterior, Y superior, Z right),
all equal to the body frame B at the upright start; joint rotations are intrinsic Z-X-Y,
``R_distal = R_proximal · Rz(a) · Rx(b) · Ry(c)`` with ``a = FLEXION_SIGN·flexion``,
``b = SIDE_SIGN·adduction``, ``c = SIDE_SIGN·internal rotation``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Final

import numpy as np
from numpy.typing import ArrayLike

from fusion.conventions import EARTH_UP_ENU, FLEXION_SIGN, JOINTS, SIDE_SIGN
from fusion.rotations import (
    FloatArray,
    dcm_to_quat,
    quat_about_z,
    quat_multiply,
    rotate,
)
from fusion.synthetic.envelopes import ramp, ramp_integral
from fusion.synthetic.gait_curves import joint_curves, pelvis_curves

__all__ = [
    "BodyDims",
    "BodyModel",
    "BodyState",
    "GaitBout",
    "Turn",
    "axis_quat",
    "body_frame_quat",
    "joint_quat",
    "walking_direction",
]

SIDES: Final = ("left", "right")


def axis_quat(angle_rad: ArrayLike, axis: int) -> FloatArray:
    """Rotation by ``angle`` about the frame's own x (0), y (1) or z (2) axis."""
    a = np.asarray(angle_rad, dtype=np.float64)
    q = np.zeros((*a.shape, 4))
    q[..., 0] = np.cos(0.5 * a)
    q[..., 1 + axis] = np.sin(0.5 * a)
    return q


def joint_quat(kind: str, side: str, angles_deg: ArrayLike) -> FloatArray:
    """Proximal → distal rotation ``Rz(a)·Rx(b)·Ry(c)`` from clinical (flex, add, introt) °."""
    ang = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    a = FLEXION_SIGN[kind] * ang[..., 0]
    b = SIDE_SIGN[side] * ang[..., 1]
    c = SIDE_SIGN[side] * ang[..., 2]
    return quat_multiply(quat_multiply(axis_quat(a, 2), axis_quat(b, 0)), axis_quat(c, 1))


def walking_direction(heading_rad: float) -> FloatArray:
    """ENU unit vector of a compass heading (clockwise from magnetic north)."""
    return np.array([np.sin(heading_rad), np.cos(heading_rad), 0.0])


def body_frame_quat(heading_rad: float) -> FloatArray:
    """Body frame B (segment → ENU): X = walking direction, Y = up, Z = X × up (right)."""
    d = walking_direction(heading_rad)
    r = np.stack([d, EARTH_UP_ENU, np.cross(d, EARTH_UP_ENU)], axis=-1)
    return dcm_to_quat(r)


@dataclass(frozen=True)
class BodyDims:
    """Segment lengths from stature, Winter's anthropometric ratios (Winter 2009, Fig. 4.1).

    The hip-joint-centre separation (≈ 0.10·H) is an assumption: Winter gives the bony hip
    breadth (0.191·H), of which the joint centres lie roughly half apart.
    """

    height_m: float
    thigh_m: float
    shank_m: float
    ankle_height_m: float
    foot_length_m: float
    hip_separation_m: float

    @classmethod
    def from_height(cls, height_m: float) -> BodyDims:
        h = float(height_m)
        return cls(height_m=h, thigh_m=0.245 * h, shank_m=0.246 * h,
                   ankle_height_m=0.039 * h, foot_length_m=0.152 * h,
                   hip_separation_m=0.10 * h)

    @property
    def hip_height_m(self) -> float:
        """Hip joint centre above the floor when standing (≈ greater trochanter, 0.530·H)."""
        return self.ankle_height_m + self.shank_m + self.thigh_m


@dataclass(frozen=True)
class GaitBout:
    """One straight walk from standing to standing, starting with ``first_side``.

    ψ is the phase of the first leg. It rests at ``start_phase`` (0.6: the first leg's toe
    off, so the first movement is its swing) and ends at ``0.5·n_steps + 1``: heel strikes of
    the first leg at ψ = 1, 2, …, of the other at ψ = 1.5, 2.5, …, ``n_steps`` strikes in
    all, then the alignment swing brings the rear foot level. The posture at both rest phases
    is blended away to the standing posture (see ``_blend``). The phase rate ramps from and to
    0 (C³); the pelvis speed ramps over longer spans chosen so that it is midway between the
    feet at the first and last heel strikes and covers exactly ``n_steps`` step lengths.
    """

    t_start_s: float
    cycle_s: float
    n_steps: int
    speed_m_s: float
    first_side: str = "right"
    ramp_cycles: float = 0.25
    start_phase: float = 0.6

    def __post_init__(self) -> None:
        if self.n_steps < 2:
            raise ValueError("a gait bout needs at least two steps")
        if self.first_side not in SIDES:
            raise ValueError(f"first_side must be one of {SIDES}")
        if not 0.5 <= self.start_phase <= 0.75:
            raise ValueError("start_phase must lie in [0.5, 0.75]")

    @property
    def end_phase(self) -> float:
        return 0.5 * self.n_steps + 1.0

    @property
    def last_strike_phase(self) -> float:
        return self.end_phase - 0.5

    @property
    def rate_ramp_s(self) -> float:
        return self.ramp_cycles * self.cycle_s

    @property
    def pelvis_ramps_s(self) -> tuple[float, float]:
        """Pelvis speed ramps (in, out): the first half step moves it by a quarter stride."""
        r, c = self.rate_ramp_s, self.cycle_s
        return r + (1.5 - 2.0 * self.start_phase) * c, r + 0.5 * c

    @property
    def t_end_s(self) -> float:
        return (self.t_start_s + self.rate_ramp_s
                + (self.end_phase - self.start_phase) * self.cycle_s)

    @property
    def step_length_m(self) -> float:
        return 0.5 * self.speed_m_s * self.cycle_s

    @property
    def distance_m(self) -> float:
        return self.n_steps * self.step_length_m

    def _ramped(self, t: FloatArray, r_in: float, r_out: float) -> FloatArray:
        """∫ of a 0 → 1 → 0 rate profile ramping over r_in after the start, r_out before the end."""
        return (r_in * ramp_integral((t - self.t_start_s) / r_in)
                - r_out * ramp_integral((t - self.t_end_s + r_out) / r_out))

    def lead_phase(self, t: FloatArray) -> FloatArray:
        """Phase of the first leg; constant at the rest phases outside the bout."""
        r = self.rate_ramp_s
        return self.start_phase + self._ramped(t, r, r) / self.cycle_s

    def leg_phase(self, side: str, t: FloatArray) -> FloatArray:
        return self.lead_phase(t) - self.phase_offset(side)

    def phase_offset(self, side: str) -> float:
        return 0.0 if side == self.first_side else 0.5

    def right_phase(self, t: FloatArray) -> FloatArray:
        return self.leg_phase("right", t)

    def progress_m(self, t: FloatArray) -> FloatArray:
        """Forward pelvis displacement since the start of the bout."""
        return self.speed_m_s * self._ramped(t, *self.pelvis_ramps_s)

    def blend_weights(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(w_in, w_out): how much of the start / end posture to subtract (see ``_blend``)."""
        r_in, r_out = self.pelvis_ramps_s
        w_in = 1.0 - ramp((t - self.t_start_s) / r_in)
        w_out = ramp((t - (self.t_end_s - r_out)) / r_out)
        return w_in, w_out

    def time_of_lead_phase(self, psi: ArrayLike) -> FloatArray:
        """Inverse of :meth:`lead_phase` (times at which the first leg reaches phases ψ)."""
        psi = np.asarray(psi, dtype=np.float64)
        grid = np.linspace(self.t_start_s, self.t_end_s, 8001)
        return np.asarray(np.interp(psi, self.lead_phase(grid), grid), dtype=np.float64)

    def events(self) -> dict[str, dict[str, FloatArray]]:
        """Heel strikes and toe offs (s) per side; the alignment swing's landing is excluded
        (it is at :attr:`t_end_s`)."""
        hs: dict[str, FloatArray] = {}
        to: dict[str, FloatArray] = {}
        eps = 1e-9
        for side in SIDES:
            off = self.phase_offset(side)
            strikes = 1.0 + off + np.arange(self.n_steps)
            strikes = strikes[strikes <= self.last_strike_phase + eps]
            offs = 0.6 + off + np.arange(self.n_steps + 1)
            offs = offs[(offs >= self.start_phase - eps) & (offs < self.end_phase - eps)]
            hs[side] = self.time_of_lead_phase(strikes)
            to[side] = self.time_of_lead_phase(offs)
        return {"heel_strike": hs, "toe_off": to}


@dataclass(frozen=True)
class Turn:
    """A turn on the spot: heading change (compass °, + = clockwise = to the right)."""

    t_start_s: float
    duration_s: float
    angle_deg: float

    @property
    def t_end_s(self) -> float:
        return self.t_start_s + self.duration_s

    def heading_change_rad(self, t: FloatArray) -> FloatArray:
        return np.deg2rad(self.angle_deg) * ramp((t - self.t_start_s) / self.duration_s)


@dataclass(frozen=True)
class BodyState:
    """Segment orientations (segment → ENU), origins (proximal joint centre; pelvis: mid-hip)
    and clinical joint angles (°) at the evaluated times."""

    segment_quat: dict[str, FloatArray]
    segment_origin_m: dict[str, FloatArray]
    joint_angles_deg: dict[str, FloatArray]


@dataclass(frozen=True)
class BodyModel:
    """A subject: dimensions, initial heading, walking bouts and turns on the spot.

    Pelvis oscillations (Perry & Burnfield 2010; Winter 2009): vertical ±0.0115·H at twice
    the stride frequency, lowest in double support, mean drop 0.006·H while walking; lateral
    ±0.012·H towards the stance leg.
    """

    dims: BodyDims
    heading_rad: float
    bouts: tuple[GaitBout, ...]
    turns: tuple[Turn, ...] = ()
    origin_m: tuple[float, float] = (0.0, 0.0)

    def heading_at(self, t: ArrayLike) -> FloatArray:
        """Compass heading (rad) of the body at times t."""
        t = np.asarray(t, dtype=np.float64)
        out = np.full(t.shape, self.heading_rad)
        for turn in self.turns:
            out = out + turn.heading_change_rad(t)
        return out

    def bout_direction(self, bout: GaitBout) -> FloatArray:
        return walking_direction(float(self.heading_at(np.array([bout.t_start_s]))[0]))

    def evaluate(self, t: ArrayLike) -> BodyState:
        """The whole body at the times ``t`` (1-D), vectorised."""
        t = np.asarray(t, dtype=np.float64)
        dims = self.dims
        n = t.shape[0]
        angles = {j.name: np.zeros((n, 3)) for j in JOINTS}
        pelvis_ang = np.zeros((n, 3))
        pos = np.zeros((n, 3))
        pos[:, 0], pos[:, 1] = self.origin_m
        pos[:, 2] = dims.hip_height_m
        h = dims.height_m

        def vertical(ph: FloatArray) -> FloatArray:
            return -0.0115 * h * np.cos(4.0 * np.pi * ph) - 0.006 * h

        def lateral(ph: FloatArray) -> FloatArray:
            return 0.012 * h * np.sin(2.0 * np.pi * ph)

        for bout in self.bouts:
            w = bout.blend_weights(t)
            d = self.bout_direction(bout)
            right = np.cross(d, EARTH_UP_ENU)
            for joint in JOINTS:
                ph = bout.leg_phase(joint.side, t)
                angles[joint.name] += _blend(bout, joint.side, partial(joint_curves, joint.kind),
                                             ph, w)
            ph_r = bout.right_phase(t)
            pelvis_ang += _blend(bout, "right", pelvis_curves, ph_r, w)
            pos += bout.progress_m(t)[:, None] * d
            pos += _blend(bout, "right", lateral, ph_r, w)[:, None] * right
            pos[:, 2] += _blend(bout, "right", vertical, ph_r, w)

        q_head = quat_about_z(-(self.heading_at(t) - self.heading_rad))
        q_b = body_frame_quat(self.heading_rad)
        pr = np.deg2rad(pelvis_ang)
        q_local = quat_multiply(quat_multiply(axis_quat(-pr[:, 0], 2), axis_quat(-pr[:, 1], 0)),
                                axis_quat(pr[:, 2], 1))
        q_pelvis = quat_multiply(quat_multiply(q_head, q_b), q_local)

        quats = {"pelvis": q_pelvis}
        origins = {"pelvis": pos}
        for side in SIDES:
            hip_c = pos + rotate(q_pelvis, np.array([0.0, 0.0, SIDE_SIGN[side]
                                                     * 0.5 * dims.hip_separation_m]))
            q_thigh = quat_multiply(q_pelvis, joint_quat("hip", side, angles[f"{side}_hip"]))
            q_shank = quat_multiply(q_thigh, joint_quat("knee", side, angles[f"{side}_knee"]))
            q_foot = quat_multiply(q_shank, joint_quat("ankle", side, angles[f"{side}_ankle"]))
            knee_c = hip_c + rotate(q_thigh, np.array([0.0, -dims.thigh_m, 0.0]))
            ankle_c = knee_c + rotate(q_shank, np.array([0.0, -dims.shank_m, 0.0]))
            quats |= {f"{side}_thigh": q_thigh, f"{side}_shank": q_shank,
                      f"{side}_foot": q_foot}
            origins |= {f"{side}_thigh": hip_c, f"{side}_shank": knee_c,
                        f"{side}_foot": ankle_c}
        return BodyState(segment_quat=quats, segment_origin_m=origins, joint_angles_deg=angles)


def _blend(bout: GaitBout, side: str, curve: Callable[[FloatArray], FloatArray],
           phase: FloatArray, weights: tuple[FloatArray, FloatArray]) -> FloatArray:
    """``f(ψ) − w_in·f(ψ_start) − w_out·f(ψ_end)`` for one leg's phase ψ."""
    off = bout.phase_offset(side)
    p_rest = np.array([bout.start_phase - off, bout.end_phase - off])
    f_rest = curve(p_rest)
    out = curve(phase)
    w_in, w_out = weights
    if out.ndim == 2:
        return out - w_in[:, None] * f_rest[0] - w_out[:, None] * f_rest[1]
    return out - w_in * f_rest[0] - w_out * f_rest[1]
