"""Suspected module swaps, from a few steps of walking: before recording, not after.

Two facts of gait need no mounting convention. (1) A shank and the foot below it swing
together and the two legs alternate: their angular speed, smoothed over a quarter second (a
swing-activity envelope), correlates ≈ +0.9 within a leg and ≈ −0.7 across (synthetic gait,
seeds 0–2, both sensor profiles). (2) Down the leg the swing gets faster: peak angular speed
rises from thigh (~250 °/s) to shank (~350 °/s); the foot's is at least the shank's. A shank
or foot on the wrong side breaks (1); thigh and shank exchanged on one leg break (2).
Not detected: a thigh module on the wrong side — a thigh's speed envelope is high in swing
*and* in late stance (extension), so it follows neither leg clearly at zero lag; and a
shank↔foot exchange when both saturate the gyro (±250 °/s hardware). Standing still tells
nothing: the check asks for walking.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from fusion.conventions import SEGMENT_MODULES
from fusion.rotations import FloatArray

__all__ = ["SwapCheck", "suspected_swaps"]

#: the legs must swing this fast (95th percentile of |ω|, rad/s) for the check to mean anything
MIN_WALKING_RAD_S = 1.5
#: the swing-activity envelope: a moving average of |ω| over this long
ENVELOPE_S = 0.25
#: the shanks and feet are paired otherwise when that pairing's envelope correlations beat
#: the expected one's (left shank with left foot, right with right) by twice this
SIDE_MARGIN = 0.3
#: thigh above shank in peak speed by more than this factor: exchanged (saturation-tolerant)
ORDER_MARGIN = 1.2
SIDES = ("left", "right")


@dataclass(frozen=True)
class SwapCheck:
    """``walking``: whether the window had enough gait to judge; ``suspects``: sentences."""

    walking: bool
    suspects: list[str] = field(default_factory=list)
    side_correlation: dict[str, tuple[float, float]] = field(default_factory=dict)


def _name(seg: str) -> str:
    return f"{SEGMENT_MODULES.get(seg, '?')} ({seg.replace('_', ' ')})"


def suspected_swaps(gyr_rad_s: Mapping[str, FloatArray], rate_hz: float) -> SwapCheck:
    """Judge the leg modules' placement from gyro rates (N, 3) per segment on one time base
    sampled at ``rate_hz`` (a few seconds of walking)."""
    speed = {seg: np.linalg.norm(np.asarray(g, float), axis=1) for seg, g in gyr_rad_s.items()
             if seg.split("_", 1)[0] in SIDES}
    if not speed:
        return SwapCheck(False, ["no leg module streaming: nothing to compare"])
    ok = np.all(np.isfinite(np.column_stack(list(speed.values()))), axis=1)
    n_env = max(1, round(ENVELOPE_S * rate_hz))
    if ok.sum() < 4 * n_env:
        return SwapCheck(False)
    speed = {seg: v[ok] for seg, v in speed.items()}
    p95 = {seg: float(np.percentile(v, 95)) for seg, v in speed.items()}
    if np.median(list(p95.values())) < MIN_WALKING_RAD_S:
        return SwapCheck(False)
    kernel = np.ones(n_env) / n_env
    env = {seg: np.convolve(v, kernel, mode="valid") for seg, v in speed.items()}
    suspects: list[str] = []
    side_corr: dict[str, tuple[float, float]] = {}
    distal = [f"{side}_{lv}" for side in SIDES for lv in ("shank", "foot")]
    if all(seg in env for seg in distal):
        ls, lf, rs, rf = distal
        corr = {frozenset((a, b)): float(np.corrcoef(env[a], env[b])[0, 1])
                for i, a in enumerate(distal) for b in distal[i + 1:]}
        pairings = [((ls, lf), (rs, rf)), ((ls, rf), (lf, rs)), ((ls, rs), (lf, rf))]
        score = [corr[frozenset(p)] + corr[frozenset(q)] for p, q in pairings]
        for seg in distal:
            own = corr[frozenset((seg, {ls: lf, lf: ls, rs: rf, rf: rs}[seg]))]
            across = float(np.mean([corr[frozenset((seg, o))] for o in distal
                                    if o != seg and o.split("_")[0] != seg.split("_")[0]]))
            side_corr[seg] = (own, across)
        best = int(np.argmax(score))
        if best != 0 and score[best] > score[0] + 2 * SIDE_MARGIN:
            (a, b), (c, d) = pairings[best]
            suspects.append(f"{_name(a)} swings with {_name(b)}, and {_name(c)} with "
                            f"{_name(d)}: a left and a right module swapped?")
    for side in SIDES:
        thigh, shank = f"{side}_thigh", f"{side}_shank"
        if thigh in p95 and shank in p95 and p95[thigh] > ORDER_MARGIN * p95[shank]:
            suspects.append(f"{_name(shank)} turns slower than {_name(thigh)} "
                            f"({np.degrees(p95[shank]):.0f} vs {np.degrees(p95[thigh]):.0f}"
                            " °/s peak): thigh and shank modules swapped?")
    return SwapCheck(True, suspects, side_corr)
