"""Streaming fusion on decoded frames: what the clinician sees while the patient walks.

Per module one :class:`fusion.DoubleStageFilter` runs on the LIVE increments (exact
integration). The first ``settle_s`` of frames are held back: if the suit is still there (the
protocol's upright start), they give Eq. 1's gyro offset, each module's starting orientation
and the chain's sensor-to-segment alignment, exactly as the batch analysis takes them from its
initial still period; then the held frames and every later one are filtered as they come.
A capture that starts while the patient moves has no alignment yet: the next time every module
rests for ``settle_s`` (the upright stand the protocol asks for), that rest is used exactly as
the initial one would have been — offsets, starting orientations (fresh filters: the ones run
from a moving start may not have converged yet, τ = 8 s) and the alignment; until then there
are orientations but no joint angles.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from fusion import (
    CalibrationRecord,
    DoubleStageFilter,
    FilterSettings,
    FilterState,
    align_chain,
    joint_angles,
    segment_orientations,
)
from fusion.chain import ChainAlignment
from fusion.conventions import GRAVITY_M_S2, JOINTS, KNEE_CHAINS
from fusion.estimate import still_field
from fusion.hinge_heading import apply_heading_offset
from fusion.kernel import F_MAG_DISTURBED
from fusion.recording import ModuleSignals
from fusion.rest import initial_still_period
from fusion.rotations import FloatArray, quat_from_acc_mag
from hardware.decoded import frames_to_recording
from hardware.frames import ConfigFrame, DataFrame, DeviceConfig, Frame
from hardware.live_hinge import KneeSamples, LiveHingeKnees

__all__ = ["LiveFusion", "LiveState"]

#: rest for the late alignment: no rotation faster than this in any frame (≈ 6 °/s) …
STILL_GYRO_RAD_S = 0.1
#: … and specific force within this of gravity (quiet standing sways far less)
STILL_ACC_M_S2 = 0.5
#: a module whose gyro clipped within this many seconds is reported as saturating (a stride
#: clips once or twice: the flag must outlast the gap between swings to be read)
SATURATION_HOLD_S = 3.0


@dataclass(frozen=True)
class LiveState:
    """The newest estimate: what a display or WebSocket pushes."""

    time_s: float
    sensor_quat: dict[str, FloatArray]
    segment_quat: dict[str, FloatArray]
    joint_angles_deg: dict[str, FloatArray]
    settled: bool
    #: segments whose magnetometer the last chunk judged disturbed (the extended form's
    #: rejection: their heading is held by the gyro meanwhile)
    magnetically_disturbed: tuple[str, ...] = ()
    #: knee angles from the hinge (:mod:`hardware.live_hinge`), per knee once identified:
    #: flexion from the gyros and accelerometers alone (no magnetometer), adduction and
    #: rotation with the shank's heading relative to the thigh from the hinge
    hinge_knee_angles_deg: dict[str, FloatArray] = field(default_factory=dict)
    #: segments whose gyro clipped at its range within the last ``SATURATION_HOLD_S``: their
    #: LIVE increments lost rotation, which no live filter recovers (the joints below them
    #: are unreliable until the next stance re-levels them)
    gyro_saturated: tuple[str, ...] = ()


class LiveFusion:
    """Decoded frames in, orientations and joint angles out, one frame at a time or in chunks.

    Args:
        calibrations: per module id ("M1" …) magnetometer/gyro calibration records.
        settings: stage-1 settings (default the plain paper form; the server passes its
            configured form, the extended one unless ``GAITDASH_FILTER=paper``);
            ``gyro_samples`` is forced to ``"interval_mean"`` (LIVE frames carry increments).
        settle_s: how much of the stream's start is used for the offset and alignment.
        saturation_hold_s: how long a module whose gyro clipped stays reported as saturating.
    """

    def __init__(self, calibrations: Mapping[str, CalibrationRecord] | None = None,
                 settings: FilterSettings | None = None, *, settle_s: float = 1.0,
                 saturation_hold_s: float = SATURATION_HOLD_S) -> None:
        self.settings = replace(settings or FilterSettings(), gyro_samples="interval_mean")
        self.calibrations = dict(calibrations or {})
        self.settle_s = settle_s
        self.config: DeviceConfig | None = None
        self._held: list[DataFrame] = []
        self._filters: dict[str, DoubleStageFilter] = {}
        self._last_time: dict[str, float] = {}
        self._alignment: ChainAlignment | None = None
        self._hinge: LiveHingeKnees | None = None
        self._saturated_at: dict[str, float] = {}
        self.saturation_hold_s = saturation_hold_s
        self._still_since: float | None = None
        self._still_frames: list[DataFrame] = []
        self._state = LiveState(float("nan"), {}, {}, {}, False)

    @property
    def state(self) -> LiveState:
        return self._state

    @property
    def alignment(self) -> ChainAlignment | None:
        return self._alignment

    @property
    def filter_states(self) -> dict[str, FilterState]:
        """Each module's stage-1 memory now (orientation, learnt bias, reference field)."""
        return {seg: f.state for seg, f in self._filters.items()}

    def push(self, frames: Sequence[Frame]) -> LiveState:
        """Filter these frames (configuration frames update the units); return the newest."""
        data: list[DataFrame] = []
        for f in frames:
            if isinstance(f, ConfigFrame):
                self.config = f.config
            elif self.config is not None:  # data before the first config has no units
                data.append(f)
        if not data:
            return self._state
        if not self._filters:
            self._held.extend(data)
            t = [f.time_unwrapped_us or f.timestamp_us for f in self._held]
            if (t[-1] - t[0]) * 1e-6 < self.settle_s:
                return self._state
            data, self._held = self._held, []
            self._settle(data)
        return self._run(data)

    # -- internals ---------------------------------------------------------------------------
    def _signals(self, frames: Sequence[DataFrame]) -> dict[str, ModuleSignals]:
        assert self.config is not None
        return dict(frames_to_recording(frames, self.config).modules)

    def _settle(self, frames: Sequence[DataFrame]) -> None:
        """Offsets and starting orientations from the held frames if the suit was still."""
        q0: dict[str, FloatArray] = {}
        rest: dict[str, KneeSamples] = {}
        stills: list[tuple[int, int]] = []
        frame_s = self.config.stream_divider / self.config.sample_rate_hz  # type: ignore[union-attr]
        for seg, sig in self._signals(frames).items():
            gyr, acc = sig.gyro_rates(), sig.specific_force()
            assert gyr is not None and acc is not None
            cal = self.calibrations.get(sig.module)
            still = initial_still_period(gyr, acc, sig.time_s, gyr_valid=sig.gyr_valid,
                                         acc_valid=sig.acc_valid,
                                         min_duration_s=0.8 * self.settle_s)
            offset = None if cal is None else cal.gyro_offset_rad_s
            init = None
            if still is not None:
                s0, s1 = still
                offset = np.nanmean(gyr[s0:s1], axis=0)
                mag = sig.mag if cal is None or sig.mag is None else cal.apply_mag(sig.mag)
                ok_mag = None if mag is None else mag[s0:s1][sig.mag_valid[s0:s1]]  # type: ignore[index]
                if ok_mag is None or len(ok_mag):
                    init = quat_from_acc_mag(np.nanmean(acc[s0:s1], axis=0),
                                             None if ok_mag is None else ok_mag.mean(axis=0))
                    q0[seg] = init
                    rest[seg] = self._knee_samples(sig, offset, frame_s,
                                                   np.full(sig.n_samples, frame_s))
                    stills.append(still)
            self._filters[seg] = DoubleStageFilter(
                self.settings, cal, gyro_offset_rad_s=offset, initial_orientation=init,
                use_magnetometer=sig.mag is not None,
                mag_reference=self._still_reference(sig, cal, still))
        if "pelvis" in q0 and len(q0) == len(self._filters):
            self._alignment = align_chain({s: q[None, :] for s, q in q0.items()}, (0, 1))
            # the hinge's zero: the samples where every module rested (one time base)
            r0, r1 = max(a for a, _ in stills), min(b for _, b in stills)
            if r1 - r0 >= 2:
                rest = {seg: KneeSamples(*(getattr(k, f)[r0:r1] for f in
                                           ("gyr", "acc", "gyr_ok", "acc_ok", "dt")))
                        for seg, k in rest.items()}
                self._hinge = LiveHingeKnees(q0, rest, 1.0 / frame_s)

    def _still_reference(self, sig: ModuleSignals, cal: CalibrationRecord | None,
                         still: tuple[int, int] | None) -> tuple[float, float] | None:
        """The disturbance rejection's reference field from the rest, as the batch analysis
        takes it (the calibration record's wins inside the filter when it has one)."""
        if not self.settings.mag_rejection or still is None or sig.mag is None \
                or sig.mag_valid is None:
            return None
        if cal is not None and cal.field_norm is not None and cal.dip_deg is not None:
            return None
        acc = sig.specific_force()
        assert acc is not None
        s0, s1 = still
        mag = sig.mag if cal is None else cal.apply_mag(sig.mag)
        return still_field(np.asarray(mag[s0:s1]), np.asarray(sig.mag_valid[s0:s1]),
                           np.nanmean(acc[s0:s1], axis=0))

    def _align_when_still(self, frames: Sequence[DataFrame],
                          sensor: Mapping[str, FloatArray]) -> None:
        """Settle again once every module has rested for ``settle_s`` (no rotation above
        ``STILL_GYRO_RAD_S``, specific force within ``STILL_ACC_M_S2`` of gravity)."""
        if "pelvis" not in sensor or len(sensor) != len(self._filters):
            return
        sigs = self._signals(frames)
        frame_s = self.config.stream_divider / self.config.sample_rate_hz  # type: ignore[union-attr]
        still = True
        t0 = t1 = float("nan")
        for sig in sigs.values():
            if sig.gyr_increment_rad is None or sig.vel_increment_m_s is None:
                return
            rate = np.linalg.norm(sig.gyr_increment_rad, axis=1) / frame_s
            acc = np.linalg.norm(sig.vel_increment_m_s, axis=1) / frame_s
            still &= bool(np.nanmax(rate) < STILL_GYRO_RAD_S
                          and np.nanmax(np.abs(acc - GRAVITY_M_S2)) < STILL_ACC_M_S2)
            t0, t1 = float(sig.time_s[0]), float(sig.time_s[-1])
        if not still:
            self._still_since = None
            self._still_frames = []
            return
        if self._still_since is None:
            self._still_since = t0
        self._still_frames.extend(frames)
        if t1 - self._still_since >= self.settle_s:
            rest, self._still_frames = self._still_frames, []
            self._filters.clear()
            self._settle(rest)  # fresh filters from this rest, and the alignment
            if self._alignment is None:  # the rest did not qualify after all: keep looking
                self._still_since = None

    def _run(self, frames: Sequence[DataFrame]) -> LiveState:
        assert self.config is not None
        frame_s = self.config.stream_divider / self.config.sample_rate_hz
        sensor: dict[str, FloatArray] = {}
        chunk_q: dict[str, FloatArray] = {}
        chunk_samples: dict[str, KneeSamples] = {}
        disturbed: list[str] = []
        t_last = float("nan")
        for seg, sig in self._signals(frames).items():
            filt = self._filters.get(seg)
            if filt is None or sig.gyr_increment_rad is None or sig.vel_increment_m_s is None:
                continue
            # each increment covers one frame interval; the time since the previous frame
            # (longer across a lost frame) is what the kernel integrates and bridges
            prev = self._last_time.get(seg, sig.time_s[0] - frame_s)
            dt = np.diff(np.concatenate([[prev], sig.time_s]))
            self._last_time[seg] = float(sig.time_s[-1])
            q = filt.update(sig.gyr_increment_rad / frame_s, sig.vel_increment_m_s / frame_s,
                            sig.mag, dt, gyr_valid=sig.gyr_valid, acc_valid=sig.acc_valid,
                            mag_valid=sig.mag_valid)
            sensor[seg] = q[-1]
            chunk_q[seg] = q
            chunk_samples[seg] = self._knee_samples(sig, filt.gyro_offset_rad_s, frame_s, dt)
            t_last = float(sig.time_s[-1])
            if sig.gyr_valid is not None:  # flagged but received = clipped (absent ≠ clipped)
                clipped = np.all(np.isfinite(sig.gyr_increment_rad), axis=1) & ~sig.gyr_valid
                if np.any(clipped):
                    self._saturated_at[seg] = float(sig.time_s[clipped][-1])
            if np.any(filt.diagnostics.flags & F_MAG_DISTURBED):
                disturbed.append(seg)
        hinge = self._hinge  # this chunk's orientations are of the filters it ran on
        if hinge is not None:
            hinge.push(chunk_samples, chunk_q)
        if self._alignment is None:
            self._align_when_still(frames, sensor)
            if self._alignment is not None:
                # aligned on this rest, with fresh filters started from it: their pose, not
                # the moving start's (unconverged) one seen through the new alignment
                sensor = {seg: f.state.orientation for seg, f in self._filters.items()}
        segs = segment_orientations(sensor, self._alignment) if self._alignment else {}
        angles = joint_angles(segs) if segs else {}
        hinge_angles = self._hinge_knees(sensor) if hinge is not None else {}
        saturated = tuple(seg for seg, t in self._saturated_at.items()
                          if t_last - t <= self.saturation_hold_s)
        self._state = LiveState(t_last, sensor, segs, angles, True, tuple(disturbed),
                                hinge_angles, saturated)
        return self._state

    def _hinge_knees(self, sensor: Mapping[str, FloatArray]) -> dict[str, FloatArray]:
        """The knees whose hinge is identified: the shank turned by its heading offset for
        adduction and rotation, the flexion from the hinge's own angle."""
        assert self._hinge is not None and self._alignment is not None
        out: dict[str, FloatArray] = {}
        offsets, flexion = self._hinge.offsets_rad(), self._hinge.flexion_deg()
        for knee, thigh, shank in KNEE_CHAINS:
            delta = offsets.get(knee)
            if delta is None or knee not in flexion or thigh not in sensor or shank not in sensor:
                continue
            quats = {thigh: sensor[thigh][None, :],
                     shank: apply_heading_offset(sensor[shank][None, :], [delta])}
            joint = tuple(j for j in JOINTS if j.name == knee)
            angles = joint_angles(segment_orientations(quats, self._alignment), joint)[knee][0]
            angles[0] = flexion[knee]
            out[knee] = angles
        return out

    @staticmethod
    def _knee_samples(sig: ModuleSignals, offset: FloatArray, frame_s: float, dt: FloatArray
                      ) -> KneeSamples:
        """A module's chunk for the hinge: each LIVE increment over its frame interval (a
        one-frame chunk has no interval of its own to divide by)."""
        assert sig.gyr_increment_rad is not None and sig.vel_increment_m_s is not None
        gyr, acc = sig.gyr_increment_rad / frame_s, sig.vel_increment_m_s / frame_s
        n = gyr.shape[0]
        return KneeSamples(gyr - offset, acc,
                           np.ones(n, bool) if sig.gyr_valid is None else sig.gyr_valid,
                           np.ones(n, bool) if sig.acc_valid is None else sig.acc_valid, dt)
