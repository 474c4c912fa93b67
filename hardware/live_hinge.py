"""The live knees from the hinge, not the room (the batch methods' live forms).

The batch analysis identifies each knee's hinge from the whole walk: the magnetometer-free
flexion (:func:`fusion.joint_axis.hinge_flexion`) and the shank's heading relative to the
thigh (:mod:`fusion.hinge_heading`). A stream has neither the whole walk nor the samples
after now, so per knee this keeps the thigh's and shank's rates and specific forces from the
chain alignment's rest on, runs :func:`~fusion.joint_axis.hinge_flexion` on them once
``axis_motion_s`` of motion is in (axes, joint centre, the angle so far, zero at the rest),
and from then on carries both on causally: :class:`~fusion.joint_axis.HingeFlexionTracker`
and :class:`~fusion.hinge_heading.HingeHeadingTracker`. Until then there is no hinge knee.

On the paper's ±250 °/s chip the shank's gyro clips in every swing and the 9-axis knee loses
rotation that no live filter recovers; the hinge flexion leans on the accelerometers where
the gyro clipped, so it is the live knee flexion to trust on that hardware.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fusion.conventions import KNEE_CHAINS
from fusion.functional_axes import knee_hinge_axes, leg_axes
from fusion.hinge_heading import DEFAULT_WINDOW_S, HingeHeadingTracker
from fusion.joint_axis import (
    MIN_RATE_RAD_S,
    HingeAxes,
    HingeFlexionTracker,
    hinge_flexion,
    identify_hinge_axes,
)
from fusion.rotations import FloatArray

__all__ = ["KneeSamples", "LiveHingeKnees"]

log = logging.getLogger("gaitdash.live")

#: at most this much of the stream (s) is kept while a knee waits for motion: a patient who
#: stands for an hour keeps the rest and the last minute, not the hour
MAX_BUFFER_S = 60.0


@dataclass(frozen=True)
class KneeSamples:
    """One module's samples of a chunk: rates (N,3, rad/s), specific force (N,3, m/s²),
    validity (N,) of each, and intervals (N,, s)."""

    gyr: FloatArray
    acc: FloatArray
    gyr_ok: np.ndarray
    acc_ok: np.ndarray
    dt: FloatArray


@dataclass
class _Knee:
    flexion: HingeFlexionTracker
    heading: HingeHeadingTracker


class LiveHingeKnees:
    """Per knee: samples until the hinge is identified, then its flexion and heading offset.

    Args:
        still_pose: sensor orientations (4,) by segment at the alignment's rest.
        rest: each segment's samples over that rest (the zero of the flexion).
        rate_hz: the stream's sample rate.
        axis_motion_s: seconds of motion (either segment turning faster than
            :data:`fusion.joint_axis.MIN_RATE_RAD_S`) before the hinge is identified.
        window_s: the heading tracker's window (see :class:`HingeHeadingTracker`).
    """

    def __init__(self, still_pose: Mapping[str, FloatArray], rest: Mapping[str, KneeSamples],
                 rate_hz: float, *, axis_motion_s: float = 3.0,
                 window_s: float = DEFAULT_WINDOW_S) -> None:
        self.still_pose = {seg: np.asarray(q, dtype=np.float64) for seg, q in still_pose.items()}
        self.rest = dict(rest)
        self.rate_hz = rate_hz
        self.axis_motion_s = axis_motion_s
        self.window_s = window_s
        self._held: dict[str, list[tuple[KneeSamples, KneeSamples]]] = {
            k: [] for k, _, _ in KNEE_CHAINS}
        #: the thigh's and shank's orientations of the held chunks (the inclination axes)
        self._held_q: dict[str, list[tuple[FloatArray, FloatArray]]] = {
            k: [] for k, _, _ in KNEE_CHAINS}
        self._moving_s: dict[str, float] = {k: 0.0 for k, _, _ in KNEE_CHAINS}
        self._held_s: dict[str, float] = {k: 0.0 for k, _, _ in KNEE_CHAINS}
        self._knees: dict[str, _Knee] = {}
        self._failed: set[str] = set()

    def buffered_samples(self) -> dict[str, int]:
        """Per knee still waiting for its hinge, the samples held for it (bounded by
        :data:`MAX_BUFFER_S` however long the patient stands)."""
        return {k: sum(t.gyr.shape[0] for t, _ in held) for k, held in self._held.items()
                if k not in self._knees and k not in self._failed}

    def offsets_rad(self) -> dict[str, float]:
        """The newest heading offset δ per identified knee (rad, for the shank: Rz(δ) ⊗ q)."""
        return {k: kn.heading.offset_rad for k, kn in self._knees.items()}

    def flexion_deg(self) -> dict[str, float]:
        """The newest magnetometer-free flexion per identified knee (deg, zero at the rest)."""
        return {k: kn.flexion.flexion_deg for k, kn in self._knees.items()}

    def push(self, samples: Mapping[str, KneeSamples], quats: Mapping[str, FloatArray]) -> None:
        """One chunk: per segment its samples and orientations (N,4), the same frames for
        every segment."""
        for knee, thigh, shank in KNEE_CHAINS:
            if knee in self._failed or not all(s in quats and s in samples
                                               for s in (thigh, shank)):
                continue
            s1, s2 = samples[thigh], samples[shank]
            if s1.gyr.shape != s2.gyr.shape or quats[thigh].shape[0] != s1.gyr.shape[0] \
                    or quats[shank].shape[0] != s2.gyr.shape[0]:
                continue  # not the same frames: this chunk cannot pair them
            kn = self._knees.get(knee)
            if kn is None:
                self._held_q[knee].append((np.asarray(quats[thigh], dtype=np.float64),
                                           np.asarray(quats[shank], dtype=np.float64)))
                self._hold(knee, thigh, shank, s1, s2)
                continue
            kn.flexion.update(s1.gyr, s1.acc, s2.gyr, s2.acc, s2.dt,
                              gyr_ok=s1.gyr_ok & s2.gyr_ok, acc_ok=s1.acc_ok & s2.acc_ok)
            kn.heading.update(quats[thigh], quats[shank], s2.dt)

    def _hold(self, knee: str, thigh: str, shank: str, s1: KneeSamples, s2: KneeSamples
              ) -> None:
        held = self._held[knee]
        held.append((s1, s2))
        self._held_s[knee] += float(np.sum(s2.dt))
        self._moving_s[knee] += self._moving_seconds(s1, s2)
        while self._held_s[knee] > MAX_BUFFER_S and len(held) > 1:
            old1, old2 = held.pop(0)  # the oldest waiting (the rest itself is kept apart)
            self._held_q[knee].pop(0)
            self._held_s[knee] -= float(np.sum(old2.dt))
            self._moving_s[knee] -= self._moving_seconds(old1, old2)
        if self._moving_s[knee] >= self.axis_motion_s:
            self._identify(knee, thigh, shank)

    @staticmethod
    def _moving_seconds(s1: KneeSamples, s2: KneeSamples) -> float:
        moving = ((np.linalg.norm(s1.gyr, axis=1) > MIN_RATE_RAD_S)
                  | (np.linalg.norm(s2.gyr, axis=1) > MIN_RATE_RAD_S))
        return float(np.sum(s2.dt[moving]))

    def _axes(self, knee: str, thigh: str, shank: str, n_rest: int, g1: FloatArray,
              g2: FloatArray, ok: np.ndarray) -> HingeAxes | None:
        """The batch analysis' choice (:func:`fusion.functional_axes.knee_hinge_axes`): the
        inclination axes of the held walk, Seel's gyro pair where it agrees with them; None
        when the inclination cannot sign them (the gyro identification alone then decides)."""
        held = self._held_q.pop(knee)
        self._held_q[knee] = []
        if not held:
            return None
        q1 = np.concatenate([np.tile(self.still_pose[thigh], (n_rest, 1)),
                             *(h[0] for h in held)])
        q2 = np.concatenate([np.tile(self.still_pose[shank], (n_rest, 1)),
                             *(h[1] for h in held)])
        moving = np.zeros(q1.shape[0], dtype=bool)
        moving[n_rest:] = (np.linalg.norm(g1[n_rest:], axis=1) > MIN_RATE_RAD_S) \
            | (np.linalg.norm(g2[n_rest:], axis=1) > MIN_RATE_RAD_S)
        signed = leg_axes({thigh: q1, shank: q2}, thigh.split("_")[0], moving,
                          (0, max(n_rest, 1)), {thigh: g1, shank: g2})
        if thigh not in signed or shank not in signed:
            return None
        j1g: FloatArray | None = None
        j2g: FloatArray | None = None
        try:
            gyro = identify_hinge_axes(g1, g2, valid=ok)
            j1g, j2g = gyro.j1, gyro.j2
        except ValueError:
            pass
        j1, j2, _ = knee_hinge_axes(signed[thigh], signed[shank], j1g, j2g)
        return HingeAxes(j1, j2, float("nan"), 0, int(np.count_nonzero(moving)))

    def _identify(self, knee: str, thigh: str, shank: str) -> None:
        parts = [(self.rest[thigh], self.rest[shank]), *self._held.pop(knee)]
        self._held[knee] = []

        def cat(i: int, name: str) -> np.ndarray:
            return np.concatenate([getattr(p[i], name) for p in parts])

        n_rest = self.rest[thigh].gyr.shape[0]
        try:
            g1, g2 = cat(0, "gyr"), cat(1, "gyr")
            axes = self._axes(knee, thigh, shank, n_rest, g1, g2,
                              cat(0, "gyr_ok") & cat(1, "gyr_ok"))
            start = hinge_flexion(g1, cat(0, "acc"), g2, cat(1, "acc"),
                                  self.rate_hz, still=(0, n_rest),
                                  valid1=cat(0, "gyr_ok"), valid2=cat(1, "gyr_ok"),
                                  acc_valid1=cat(0, "acc_ok"), acc_valid2=cat(1, "acc_ok"),
                                  axes=axes)
            flexion = HingeFlexionTracker(
                start, np.nanmean(self.rest[thigh].acc, axis=0),
                np.nanmean(self.rest[shank].acc, axis=0), cat(0, "gyr")[-1], cat(1, "gyr")[-1])
            heading = HingeHeadingTracker(start.axes.j1, start.axes.j2, self.still_pose[thigh],
                                          self.still_pose[shank], window_s=self.window_s)
        except (ValueError, KeyError) as e:
            log.warning("%s: no hinge knee in the live view: %s", knee, e)
            self._failed.add(knee)
            return
        self._knees[knee] = _Knee(flexion, heading)
