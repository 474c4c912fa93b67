"""Segment headings from the body, not the room: find the module whose magnetometer heading the
body contradicts, and give it the heading its joint allows.

Why: a static sensor-to-segment alignment absorbs an inclination error but not a heading error
— a shank whose magnetometer puts it 110–180° from where it is (the real neura-walk left shank,
from the standing posture on) has its flexion turned into adduction, 35–40° RMSE in flexion.
The magnetometer cannot tell; the body can. In walking every leg segment turns about its
mediolateral axis (:mod:`fusion.functional_axes` identifies it in each sensor frame, signed to
point right, from the inclination alone), and those axes point the same way in the room: at a
hinge exactly (the knee, Laidig, Schauer & Seel 2017; approximately the ankle's talocrural
axis in gait), across the two legs within the pelvis' and hips' few degrees of rotation. So:

1. **Check** (per instant, then the median over the walk): each segment's lateral axis heading
   ``ψ_s(t)`` (the horizontal direction of ``R_s(t)·j_s``) against a robust consensus of the
   other leg segments (Tukey-weighted circular mean, so one or two wrong modules cannot pull
   it). A segment more than :data:`DEFAULT_CONTRADICTION_DEG` away contradicts the body.
2. **Replace** a contradicting segment's heading by its nearest trusted neighbour in the leg
   (proximal first) turned by the joint constraint: ``Rz(δ(t)) ⊗ q_s`` with ``δ`` the windowed
   absolute offset that lines the two axes up (:func:`fusion.hinge_heading.hinge_heading_offset`
   with signed axes: not zeroed at the standing posture, whose heading came from the same
   wrong magnetometer). Every other module keeps its 9-axis (or 6-axis) heading.

The pelvis has no flexion axis of its own (it barely pitches in gait) and is not checked: a
constant heading error there costs the hips little, since the static alignment's error enters
only through the pelvis' own small rotations.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from itertools import pairwise
from typing import Final

import numpy as np
from numpy.typing import NDArray

from fusion.functional_axes import SegmentAxis
from fusion.hinge_heading import DEFAULT_WINDOW_S, apply_heading_offset, hinge_heading_offset
from fusion.rotations import FloatArray, rotate

__all__ = [
    "DEFAULT_CONTRADICTION_DEG",
    "BodyHeadings",
    "HeadingCheck",
    "constrain_headings",
    "lateral_heading",
]

BoolArray = NDArray[np.bool_]

#: A segment whose lateral axis points this far (deg, median over the walk) from the body's
#: contradicts it. Trusted modules stay within 25° (neura-walk: the identified axes' misfit and
#: the knee's toe-out), a wrong magnetometer sits at 110–180°; a 45° heading error already turns
#: 70 % of a 60° flexion into adduction. Recommended 35–60°.
DEFAULT_CONTRADICTION_DEG: Final = 45.0
_LEG_ORDER: Final = ("thigh", "shank", "foot")


@dataclass(frozen=True)
class HeadingCheck:
    """What the body said of one segment's heading."""

    segment: str
    #: median over the walk of the segment's lateral-axis heading minus each neighbour's (deg):
    #: the joint neighbours in its leg and the same segment of the other leg — for a replaced
    #: segment as judged when it was replaced, for the others after all replacements
    deviation_deg: dict[str, float]
    #: the heading contradicts the body: its joints use the constraint heading
    replaced: bool = False
    #: the neighbour whose heading (turned by the joint constraint) replaced it
    reference: str | None = None
    #: median of the correction applied (deg, about the vertical)
    correction_deg: float | None = None

    @property
    def worst_deg(self) -> float:
        """The largest disagreement with a neighbour (deg, unsigned)."""
        vals = [abs(v) for v in self.deviation_deg.values() if np.isfinite(v)]
        return max(vals) if vals else float("nan")

    def to_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class BodyHeadings:
    """Orientations with the contradicting modules' headings replaced, and the checks."""

    sensor_quat: dict[str, FloatArray]
    checks: dict[str, HeadingCheck]

    @property
    def replaced(self) -> tuple[str, ...]:
        return tuple(s for s, c in self.checks.items() if c.replaced)


def lateral_heading(q: FloatArray, axis: FloatArray) -> NDArray[np.complex128]:
    """The horizontal part of ``R(q)·axis`` as ``x + iy`` (east, north); 0 where invalid."""
    v = rotate(np.asarray(q, dtype=np.float64), np.broadcast_to(axis, (np.shape(q)[0], 3)))
    z = v[:, 0] + 1j * v[:, 1]
    return np.where(np.isfinite(z), z, 0.0)


def _circular_median_deg(d: FloatArray) -> float:
    d = d[np.isfinite(d)]
    if d.size == 0:
        return float("nan")
    m = np.angle(np.mean(np.exp(1j * d)))
    return float(np.degrees(m + np.median(np.angle(np.exp(1j * (d - m))))))


def _edges(segments: set[str]) -> list[tuple[str, str, float]]:
    """(proximal, distal, vote weight): the joints of each leg (a hinge: weight 2) and the
    same segment of both legs (parallel only within pelvic and hip rotation: weight 1)."""
    out: list[tuple[str, str, float]] = []
    for side in ("left", "right"):
        leg = [f"{side}_{p}" for p in _LEG_ORDER]
        out += [(a, b, 2.0) for a, b in pairwise(leg) if a in segments and b in segments]
    out += [(f"left_{p}", f"right_{p}", 1.0) for p in _LEG_ORDER
            if f"left_{p}" in segments and f"right_{p}" in segments]
    return out


def _edge_deviation(z: Mapping[str, NDArray[np.complex128]], a: str, b: str,
                    moving: BoolArray) -> float:
    ok = moving & (np.abs(z[a]) > 0) & (np.abs(z[b]) > 0)
    return _circular_median_deg(np.angle(z[b][ok] * np.conj(z[a][ok]))) if np.any(ok) \
        else float("nan")


def constrain_headings(sensor_quat: Mapping[str, FloatArray],
                       axes: Mapping[str, SegmentAxis], moving: BoolArray, rate_hz: float, *,
                       threshold_deg: float = DEFAULT_CONTRADICTION_DEG,
                       window_s: float = DEFAULT_WINDOW_S) -> BodyHeadings:
    """Check every leg segment's heading against its neighbours and replace the ones the body
    contradicts.

    Each link (a joint of the leg, or the same segment of both legs) compares the two lateral
    axes' headings, median over ``moving``; a link beyond ``threshold_deg`` is contradicted.
    The segment with the highest vote (contradicted links count +weight, agreeing ones
    −weight; joints weigh 2, cross-leg links 1; ties: the more distal segment, whose module sits
    nearer the floor and the shoes) is replaced from its nearest neighbour in the leg
    (proximal first), and the links are judged again, until none is contradicted or no segment
    votes above zero.

    Args:
        sensor_quat: stage-1 orientations (sensor → earth) by segment.
        axes: signed flexion axes (:func:`fusion.functional_axes.leg_axes`) by segment.
        moving: the walking samples the check uses.
        rate_hz: sample rate (for the correction's window).
        threshold_deg: see :data:`DEFAULT_CONTRADICTION_DEG`.
        window_s: the correction's window, see :func:`fusion.hinge_heading.hinge_heading_offset`.
    """
    quats = {k: np.asarray(v, dtype=np.float64) for k, v in sensor_quat.items()}
    usable = {s: a for s, a in axes.items() if s in quats}
    if len(usable) < 2 or np.count_nonzero(moving) < 10:
        return BodyHeadings(quats, {})
    edges = _edges(set(usable))
    z = {s: lateral_heading(quats[s], a.axis) for s, a in usable.items()}

    def around(s: str, dev: Mapping[tuple[str, str], float]) -> dict[str, float]:
        return {(b if a == s else a): (d if b == s else -d) for (a, b), d in dev.items()
                if s in (a, b)}

    checks: dict[str, HeadingCheck] = {}
    replaced: set[str] = set()
    distal_rank = {p: k for k, p in enumerate(_LEG_ORDER)}
    while True:
        dev = {(a, b): _edge_deviation(z, a, b, moving) for a, b, _ in edges}
        votes: dict[str, float] = {}
        for a, b, w in edges:
            d = dev[(a, b)]
            if not np.isfinite(d):
                continue
            vote = w if abs(d) > threshold_deg else -w
            for s in (a, b):
                if s not in replaced:
                    votes[s] = votes.get(s, 0.0) + vote
        contradicted = any(np.isfinite(d) and abs(d) > threshold_deg for d in dev.values())
        if not contradicted or not votes or max(votes.values()) <= 0.0:
            for s in usable:
                if s not in checks:
                    checks[s] = HeadingCheck(segment=s, deviation_deg=around(s, dev))
            break
        seg = max(votes, key=lambda s: (votes[s], distal_rank[s.split("_", 1)[1]]))
        checks[seg] = HeadingCheck(segment=seg, deviation_deg=around(seg, dev))
        side = seg.split("_", 1)[0]
        leg = [f"{side}_{p}" for p in _LEG_ORDER]
        k = leg.index(seg)
        ref = next((r for r in [*reversed(leg[:k]), *leg[k + 1:]] if r in usable), None)
        replaced.add(seg)
        if ref is None:
            continue
        try:
            hh = hinge_heading_offset(quats[ref], quats[seg], usable[ref].axis,
                                      usable[seg].axis, rate_hz, window_s=window_s,
                                      axes_signed=True)
        except ValueError:
            continue
        quats[seg] = apply_heading_offset(quats[seg], hh.offset_rad)
        z[seg] = lateral_heading(quats[seg], usable[seg].axis)
        checks[seg] = replace(checks[seg], replaced=True, reference=ref,
                              correction_deg=_circular_median_deg(hh.offset_rad))
    return BodyHeadings(quats, checks)
