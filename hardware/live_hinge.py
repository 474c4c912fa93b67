"""The live knees' heading from the hinge, not the room (the batch method's live form).

The batch analysis identifies each knee's hinge axes from the whole walk and takes the
shank's heading relative to the thigh from them (:mod:`fusion.hinge_heading`). A stream has
neither the whole walk nor the samples after now, so per knee this collects the thigh's and
shank's gyro rates while the leg moves, identifies the axes once ``axis_motion_s`` of motion
is in (:func:`fusion.joint_axis.identify_hinge_axes`), and from then on follows the offset
with the causal :class:`fusion.hinge_heading.HingeHeadingTracker`, zeroed at the chain
alignment's still pose. Until the axes are known there is no hinge knee.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np

from fusion.hinge_heading import DEFAULT_WINDOW_S, HingeHeadingTracker
from fusion.joint_axis import MIN_RATE_RAD_S, identify_hinge_axes
from fusion.rotations import FloatArray

__all__ = ["KNEES", "LiveHingeKnees"]

log = logging.getLogger("gaitdash.live")

#: (knee, thigh, shank)
KNEES = (("left_knee", "left_thigh", "left_shank"), ("right_knee", "right_thigh", "right_shank"))


class LiveHingeKnees:
    """Per knee: gyro rates until the axes are identified, then the heading offset δ.

    Args:
        still_pose: sensor orientations (4,) by segment at the alignment's still pose.
        axis_motion_s: seconds of motion (either segment turning faster than
            :data:`fusion.joint_axis.MIN_RATE_RAD_S`) to collect before identifying the axes.
        window_s: the tracker's window (see :class:`HingeHeadingTracker`).
    """

    def __init__(self, still_pose: Mapping[str, FloatArray], *, axis_motion_s: float = 3.0,
                 window_s: float = DEFAULT_WINDOW_S) -> None:
        self.still_pose = {seg: np.asarray(q, dtype=np.float64) for seg, q in still_pose.items()}
        self.axis_motion_s = axis_motion_s
        self.window_s = window_s
        self._rates: dict[str, list[FloatArray]] = {k: [] for k, _, _ in KNEES}
        self._moving_s: dict[str, float] = {k: 0.0 for k, _, _ in KNEES}
        self.trackers: dict[str, HingeHeadingTracker] = {}
        self._failed: set[str] = set()

    def buffered_samples(self) -> dict[str, int]:
        """Per knee still waiting for its axes, the moving samples held for them (only
        moving ones are kept: a patient who stands for an hour fills nothing)."""
        return {k: sum(len(r) for r in rs) for k, rs in self._rates.items()
                if k not in self.trackers and k not in self._failed}

    def offsets_rad(self) -> dict[str, float]:
        """The newest δ per knee whose axes are known (rad, for the shank: Rz(δ) ⊗ q)."""
        return {k: t.offset_rad for k, t in self.trackers.items()}

    def push(self, rates: Mapping[str, FloatArray], quats: Mapping[str, FloatArray],
             dt_s: Mapping[str, FloatArray]) -> None:
        """One chunk: per segment its gyro rates (N,3, rad/s, sensor axes), orientations
        (N,4) and sample intervals (N,), the same frames for every segment."""
        for knee, thigh, shank in KNEES:
            if knee in self._failed or not all(s in quats and s in rates for s in (thigh, shank)):
                continue
            if quats[thigh].shape != quats[shank].shape:
                continue  # not the same frames: this chunk cannot pair them
            tracker = self.trackers.get(knee)
            if tracker is None:
                tracker = self._collect(knee, thigh, shank, rates, dt_s)
            if tracker is not None:
                tracker.update(quats[thigh], quats[shank], dt_s[shank])

    def _collect(self, knee: str, thigh: str, shank: str, rates: Mapping[str, FloatArray],
                 dt_s: Mapping[str, FloatArray]) -> HingeHeadingTracker | None:
        g1, g2 = np.asarray(rates[thigh]), np.asarray(rates[shank])
        moving = ((np.linalg.norm(g1, axis=1) > MIN_RATE_RAD_S)
                  | (np.linalg.norm(g2, axis=1) > MIN_RATE_RAD_S))
        self._rates[knee].append(np.concatenate([g1, g2], axis=1)[moving])
        self._moving_s[knee] += float(np.sum(np.asarray(dt_s[shank])[moving]))
        if self._moving_s[knee] < self.axis_motion_s:
            return None
        both = np.concatenate(self._rates.pop(knee))
        self._rates[knee] = []
        try:
            axes = identify_hinge_axes(both[:, :3], both[:, 3:])
            tracker = HingeHeadingTracker(axes.j1, axes.j2, self.still_pose[thigh],
                                          self.still_pose[shank], window_s=self.window_s)
        except (ValueError, KeyError) as e:
            log.warning("%s: no hinge heading in the live view: %s", knee, e)
            self._failed.add(knee)
            return None
        self.trackers[knee] = tracker
        return tracker
