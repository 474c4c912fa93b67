"""Each leg segment's flexion axis from walking, with no magnetometer and no gyro coupling.

Why not Seel's gyro identification (:func:`fusion.joint_axis.identify_hinge_axes`) alone: on
the real neura-walk recording its cost ``Σ(‖g1×j1‖ − ‖g2×j2‖)²`` is flat — the thigh modules
turn about the femur's long axis at 1.2 rad/s RMS (soft tissue, hip rotation), as much as they
flex — and the left knee's identified thigh axis came out 66° from horizontal, its heading
70–90° from the shank's. A segment's *inclination*, on the other hand, is untouched by a spin
about its (near-vertical) long axis and by the whole body's turns: in gait it changes almost
only by flexion about the mediolateral axis. So here the flexion axis ``j`` of one segment is
the direction, in its sensor frame, about which its up vector ``u(t) = Rᵀ(t)·e_z`` turns: the
up vector stays in the plane ⟂ ``j`` (``u·j`` ≈ constant ≈ 0 for a horizontal axis), so ``j`` is
the eigenvector of ``Σ u uᵀ`` with the smallest eigenvalue — the functional-calibration idea
of Favre et al. 2009 (J. Biomech. 42:2330) and the planar-motion assumption of Seel et al. 2014
(Sensors 14:6891, their acc-based angle), applied to the stage-1 inclination. The ratio of the
two smallest eigenvalues (:attr:`SegmentAxis.planarity`) says how planar the motion was
(0: a perfect plane; neura-walk 0.04–0.08, the synthetic lab ≤ 0.01).

Signs (an eigenvector has none), heading-free:

- **thigh and shank** together: with the right relative sign, the knee angle
  ``θ_thigh − θ_shank`` of the segments' sagittal inclinations about their axes is one-sided
  (gait flexes the knee 60°, never hyperextends it by more than a few degrees); with the wrong
  one it swings ±50° both ways (neura-walk: [−71°, −0.3°] against [−66°, +45°]). The common sign
  makes the large excursion flexion, which with the axes pointing right (ISB Z) is
  ``θ_thigh − θ_shank > 0``.
- **foot** against its shank: the two sagittal rates correlate positively through the gait
  cycle (the foot follows the shank through swing; neura-walk 0.89–0.91).

(The difference of the two sagittal inclinations is itself a drift-free knee flexion —
neura-walk 3.2° / 10.1° right / left against Vicon — but Seel's gyro-and-accelerometer angle
about these axes does better, 2.6° / 8.4°, and is what the analysis uses.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from fusion.rotations import FloatArray, quat_conjugate, rotate

__all__ = [
    "MAX_PLANARITY",
    "SegmentAxis",
    "inclination_axis",
    "knee_hinge_axes",
    "leg_axes",
    "sagittal_angle_deg",
    "up_in_sensor",
]

BoolArray = NDArray[np.bool_]

#: An axis whose :attr:`SegmentAxis.planarity` exceeds this is not used: the segment's
#: inclination did not turn about one axis (no walking, a rolling foot, a loose strap). The
#: real walk's worst segment is 0.08, a standing sway with no walk is ≈ 1.
MAX_PLANARITY: Final = 0.25
#: The sagittal inclination change (deg, 2nd–98th percentile range) below which a segment did
#: not swing enough to define an axis.
MIN_SWING_DEG: Final = 15.0
#: The knee's sign test must be clear: the chosen pairing's minor excursion (hyperextension,
#: deg, 2nd percentile) at most this, the other pairing's at least :data:`MIN_WRONG_MINOR_DEG`.
#: neura-walk 0.3–1° against 45–50°; orientations wrecked by a clipping ±250 °/s gyro under the
#: plain filter give 31–49° either way, and the legs are then left unsigned.
MAX_KNEE_MINOR_DEG: Final = 15.0
MIN_WRONG_MINOR_DEG: Final = 25.0
#: Without a stand the knee's skew decides: the smaller side of its range around the median
#: is at most this share for the right pairing, at least :data:`MIN_WRONG_SKEW_SHARE` for the
#: other (a knee: 0.25–0.35 of its range below the median; thigh + shank: ≈ 0.5).
MAX_SKEW_MINOR_SHARE: Final = 0.35
MIN_WRONG_SKEW_SHARE: Final = 0.40


@dataclass(frozen=True)
class SegmentAxis:
    """One segment's flexion axis in its sensor frame (unit; pointing to the body's right
    once :func:`leg_axes` has signed it) and how well the data defined it."""

    axis: FloatArray
    #: λ_min / λ_mid of the up vector's second moment over the walk (0 = perfectly planar)
    planarity: float
    #: 2nd–98th percentile range of the sagittal inclination about the axis (deg)
    swing_deg: float
    samples: int
    #: how the sign was set: "knee excursion", "foot follows shank" or "unsigned"
    sign_source: str = "unsigned"

    @property
    def usable(self) -> bool:
        return self.planarity <= MAX_PLANARITY and self.swing_deg >= MIN_SWING_DEG


def up_in_sensor(q: FloatArray) -> FloatArray:
    """The earth's up direction in sensor axes, ``Rᵀ·e_z`` — heading-free."""
    q = np.asarray(q, dtype=np.float64)
    return rotate(quat_conjugate(q), np.broadcast_to([0.0, 0.0, 1.0], (*q.shape[:-1], 3)))


def _mean_up(q: FloatArray, still: tuple[int, int]) -> FloatArray:
    u = up_in_sensor(q[still[0]:still[1]])
    u = u[np.all(np.isfinite(u), axis=1)]
    if u.size == 0:
        raise ValueError("no valid orientation in the still period")
    m = u.mean(axis=0)
    return np.asarray(m / np.linalg.norm(m), dtype=np.float64)


def sagittal_angle_deg(q: FloatArray, axis: FloatArray, up_still: FloatArray) -> FloatArray:
    """The segment's rotation about ``axis`` since its still pose, from its inclination alone
    (deg; positive about ``+axis``, right-handed; NaN where the orientation is). The up vector
    seen in the sensor turns the other way: from today's to the still one."""
    u = up_in_sensor(q)
    j = np.asarray(axis, dtype=np.float64)
    return np.degrees(np.arctan2(np.cross(u, up_still) @ j,
                                 u @ up_still - (u @ j) * (up_still @ j)))


def inclination_axis(q: FloatArray, moving: BoolArray, still: tuple[int, int]) -> SegmentAxis:
    """The unsigned flexion axis of one segment (module doc) from its moving samples.

    Raises:
        ValueError: fewer than 50 valid moving samples.
    """
    q = np.asarray(q, dtype=np.float64)
    u = up_in_sensor(q[moving])
    u = u[np.all(np.isfinite(u), axis=1)]
    if u.shape[0] < 50:
        raise ValueError("too little walking to identify a segment's flexion axis")
    vals, vecs = np.linalg.eigh(u.T @ u / u.shape[0])
    axis = np.asarray(vecs[:, 0], dtype=np.float64)
    planarity = float(vals[0] / max(vals[1], 1e-12))
    ang = sagittal_angle_deg(q[moving], axis, _mean_up(q, still))
    ang = ang[np.isfinite(ang)]
    lo, hi = np.percentile(ang, [2.0, 98.0])
    return SegmentAxis(axis=axis, planarity=planarity, swing_deg=float(hi - lo),
                       samples=int(u.shape[0]))


def _signed(a: SegmentAxis, sign: float, source: str) -> SegmentAxis:
    return SegmentAxis(axis=sign * a.axis, planarity=a.planarity, swing_deg=a.swing_deg,
                       samples=a.samples, sign_source=source)


def _knee_angle(q_thigh: FloatArray, q_shank: FloatArray, j_thigh: FloatArray,
                j_shank: FloatArray, still: tuple[int, int]) -> FloatArray:
    return (sagittal_angle_deg(q_thigh, j_thigh, _mean_up(q_thigh, still))
            - sagittal_angle_deg(q_shank, j_shank, _mean_up(q_shank, still)))


def _knee_signs(q_thigh: FloatArray, q_shank: FloatArray, j_thigh: FloatArray,
                j_shank: FloatArray, moving: BoolArray, still: tuple[int, int],
                zero_is_stand: bool) -> tuple[float, float] | None:
    """(common sign, shank's sign relative to the thigh's) from the knee's one-sidedness, or
    None if the test is not clear. With the zero at a stand (full extension) the right pairing
    barely goes below it; without one (the zero is the walk's mean posture) the right pairing
    is the skewed one — a knee spends its time near extension and flexes far in swing."""
    scores = []
    for rel in (1.0, -1.0):
        k = _knee_angle(q_thigh, q_shank, j_thigh, rel * j_shank, still)
        k = k[moving] - np.nanmean(k[still[0]:still[1]])
        k = k[np.isfinite(k)]
        lo, med, hi = np.percentile(k, [2.0, 50.0, 98.0])
        if zero_is_stand:
            scores.append((float(min(abs(lo), abs(hi))), float(lo), float(hi), rel))
        else:  # the smaller side's share of the range around the median: 0.5 is symmetric
            up, down = hi - med, med - lo
            scores.append((float(min(up, down) / max(up + down, 1e-9)), float(-down),
                           float(up), rel))
    (minor, lo, hi, rel), (other, *_) = sorted(scores)
    clear = (minor <= MAX_KNEE_MINOR_DEG and other >= MIN_WRONG_MINOR_DEG) if zero_is_stand \
        else (minor <= MAX_SKEW_MINOR_SHARE and other >= MIN_WRONG_SKEW_SHARE)
    if not clear:
        return None
    return (1.0 if hi >= -lo else -1.0), rel


def leg_axes(q: dict[str, FloatArray], side: str, moving: BoolArray, still: tuple[int, int],
             gyr: dict[str, FloatArray | None], *,
             zero_is_stand: bool = True) -> dict[str, SegmentAxis]:
    """Signed flexion axes (pointing right) of one leg's thigh, shank and foot, where present
    and usable. ``q``/``gyr`` by segment name; ``moving`` the walking samples; ``still`` an
    upright still period (the angles' zero) — or, ``zero_is_stand=False``, any span whose mean
    posture is the zero (a recording without a stand: the whole walk). A segment whose axis or
    sign cannot be set from the body is left out."""
    segs = {k: f"{side}_{k}" for k in ("thigh", "shank", "foot")}
    raw: dict[str, SegmentAxis] = {}
    for part, seg in segs.items():
        if seg in q:
            try:
                a = inclination_axis(q[seg], moving, still)
            except ValueError:
                continue
            if a.usable:
                raw[part] = a
    out: dict[str, SegmentAxis] = {}
    if "thigh" in raw and "shank" in raw:
        th, sh = raw["thigh"], raw["shank"]
        signs = _knee_signs(q[segs["thigh"]], q[segs["shank"]], th.axis, sh.axis, moving,
                            still, zero_is_stand)
        if signs is not None:
            common, rel = signs
            out["thigh"] = _signed(th, common, "knee excursion")
            out["shank"] = _signed(sh, common * rel, "knee excursion")
    if "foot" in raw and "shank" in out:
        gs, gf = gyr.get(segs["shank"]), gyr.get(segs["foot"])
        if gs is not None and gf is not None:
            ok = moving & np.all(np.isfinite(gs), axis=1) & np.all(np.isfinite(gf), axis=1)
            if np.count_nonzero(ok) >= 50:
                r = float(np.corrcoef(gs[ok] @ out["shank"].axis,
                                      gf[ok] @ raw["foot"].axis)[0, 1])
                out["foot"] = _signed(raw["foot"], 1.0 if r >= 0.0 else -1.0,
                                      "foot follows shank")
    return {segs[k]: v for k, v in out.items()}


#: Seel's gyro-identified hinge axes replace the inclination ones when both lie within this
#: angle (deg) of them: then the knee fits a hinge and the gyro axes are the sharper (the
#: synthetic lab: rotation 0.66° against 0.86°); on the real walk they are 36–52° away.
MAX_GYRO_AXIS_DEPARTURE_DEG: Final = 20.0


def knee_hinge_axes(thigh: SegmentAxis, shank: SegmentAxis, gyro_j1: FloatArray | None,
                    gyro_j2: FloatArray | None) -> tuple[FloatArray, FloatArray, str]:
    """The knee's hinge axes in the thigh and shank sensor frames, signed to point right:
    Seel's gyro-identified pair (:func:`fusion.joint_axis.identify_hinge_axes`, sign-blind)
    where it agrees with the inclination axes, else the inclination axes. Returns
    ``(j1, j2, source)`` with source ``"gyro"`` or ``"inclination"``."""
    if gyro_j1 is not None and gyro_j2 is not None:
        s1 = 1.0 if float(gyro_j1 @ thigh.axis) >= 0.0 else -1.0
        s2 = 1.0 if float(gyro_j2 @ shank.axis) >= 0.0 else -1.0
        c = np.cos(np.radians(MAX_GYRO_AXIS_DEPARTURE_DEG))
        if s1 * float(gyro_j1 @ thigh.axis) >= c and s2 * float(gyro_j2 @ shank.axis) >= c:
            return s1 * gyro_j1, s2 * gyro_j2, "gyro"
    return thigh.axis, shank.axis, "inclination"
