"""The batch analysis of a whole recording: both stages, Eq. 10/11 outputs, agreement, quality.

This is what the CLI prints and the server stores: per module the stage-1 orientation, per
segment its anatomical orientation, per joint the clinical angles, per segment the Eq. 11
trajectory, the agreement with the recording's reference (the DMP or a vendor filter), and the
quality flags that must stand beside every number.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from fusion import kernel
from fusion.agreement import (
    AgreementStats,
    OrientationAgreement,
    align_heading,
    compare_angles,
    compare_orientations,
)
from fusion.chain import (
    ChainAlignment,
    align_chain,
    joint_angles,
    panel_orientations,
    segment_orientations,
    trajectory_points,
)
from fusion.conventions import JOINT_ANGLE_NAMES, JOINTS
from fusion.estimate import ModuleEstimate, estimate_module
from fusion.filter import FusionParams
from fusion.recording import ModuleSignals, Recording
from fusion.rotations import FloatArray, euler_zyx
from fusion.settings import FilterSettings

if TYPE_CHECKING:
    from fusion.calibration import CalibrationRecord

__all__ = ["Analysis", "QualityFlags", "analyse_recording"]


@dataclass(frozen=True)
class QualityFlags:
    """What a clinician must know before trusting one module's numbers."""

    module: str
    samples: int
    dropped_frames: int
    gyro_invalid_share: float
    accel_invalid_share: float
    mag_stale_or_invalid_share: float | None
    gyro_bridged_samples: int
    still_period_found: bool

    def to_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Analysis:
    """Everything the dashboard shows, for one recording."""

    time_s: FloatArray
    settings: FilterSettings
    sensor_quat: dict[str, FloatArray]
    #: paper Eq. 10 (roll x, pitch y, yaw z) of each segment in the panel axes (X anterior,
    #: Y left, Z up; zero standing) when the chain is aligned, else of the raw module
    euler_deg: dict[str, FloatArray]
    trajectories: dict[str, FloatArray]  # paper Eq. 11
    quality: dict[str, QualityFlags]
    alignment: ChainAlignment | None = None
    segment_quat: dict[str, FloatArray] = field(default_factory=dict)
    joint_angles_deg: dict[str, FloatArray] = field(default_factory=dict)
    reference_agreement: dict[str, OrientationAgreement] = field(default_factory=dict)
    joint_agreement: dict[str, dict[str, AgreementStats]] = field(default_factory=dict)
    #: what ``reference_agreement`` compares: "segment panels" or "raw modules"
    agreement_frame: str = "raw modules"
    notes: tuple[str, ...] = ()


def _dropped_frames(sig: ModuleSignals) -> int:
    dt = np.diff(sig.time_s)
    if dt.size == 0:
        return 0
    nominal = float(np.median(dt))
    return int(np.sum(np.maximum(np.round(dt / nominal) - 1, 0)))


def _quality(sig: ModuleSignals, est: ModuleEstimate) -> QualityFlags:
    def invalid_share(mask: np.ndarray | None) -> float:
        return 0.0 if mask is None else float(1.0 - np.mean(mask))

    return QualityFlags(
        module=sig.module,
        samples=sig.n_samples,
        dropped_frames=_dropped_frames(sig),
        gyro_invalid_share=invalid_share(sig.gyr_valid),
        accel_invalid_share=invalid_share(sig.acc_valid),
        mag_stale_or_invalid_share=None if sig.mag_valid is None
        else invalid_share(sig.mag_valid),
        gyro_bridged_samples=int(np.count_nonzero(est.diagnostics.flags
                                                  & kernel.F_GYR_BRIDGED)),
        still_period_found=est.still is not None,
    )


def _common_still(estimates: Mapping[str, ModuleEstimate]) -> tuple[int, int] | None:
    stills = [e.still for e in estimates.values()]
    if not stills or any(s is None for s in stills):
        return None
    start = max(s[0] for s in stills if s is not None)
    stop = min(s[1] for s in stills if s is not None)
    return (start, stop) if stop - start >= 10 else None


def _shares_time_base(rec: Recording) -> bool:
    sigs = list(rec.modules.values())
    t0 = sigs[0].time_s
    return all(s.n_samples == t0.size and np.allclose(s.time_s, t0) for s in sigs[1:])


def analyse_recording(recording: Recording, settings: FilterSettings | None = None, *,
                      calibrations: Mapping[str, CalibrationRecord] | None = None,
                      strides: Sequence[tuple[int, int]] | None = None,
                      refine_heading: bool = True) -> Analysis:
    """Run both stages on every module and compare with the recording's reference.

    Args:
        recording: the modules' signals (a module without gyro is reported, not fused).
        settings: stage-1 settings shared by all modules.
        calibrations: per **module id** calibration records (hard/soft iron, gyro offset).
        strides: sample ranges of strides, for repeated-measures confidence intervals.
        refine_heading: take the body heading from the walking direction (batch only).
    """
    settings = settings or FilterSettings()
    calibrations = calibrations or {}
    notes: list[str] = []
    estimates: dict[str, ModuleEstimate] = {}
    for seg, sig in recording.modules.items():
        if sig.gyro_rates() is None or sig.specific_force() is None:
            notes.append(f"{sig.module} ({seg}): no gyroscope/accelerometer — fusion not "
                         "applicable, reference shown as recorded")
            continue
        params = FusionParams(settings=settings, calibration=calibrations.get(sig.module))
        estimates[seg] = estimate_module(sig, params)

    quats = {seg: e.quat for seg, e in estimates.items()}
    first = next(iter(recording.modules.values()))
    analysis_kw: dict[str, object] = {}
    if estimates and _shares_time_base(recording) and "pelvis" in estimates:
        still = _common_still(estimates)
        if still is None:
            notes.append("no common initial still period: joint angles not computed "
                         "(the sensor-to-segment alignment needs the upright posture)")
        else:
            moving = np.zeros(first.n_samples, bool)
            moving[still[1]:] = True
            alignment = align_chain(quats, still, moving=moving if refine_heading else None)
            segs = segment_orientations(quats, alignment)
            angles = joint_angles(segs)
            analysis_kw.update(alignment=alignment, segment_quat=segs, joint_angles_deg=angles)
            analysis_kw["joint_agreement"] = _joint_agreement(recording, angles, still,
                                                              alignment, strides)
    elif estimates:
        notes.append("modules do not share one time base: joint angles not computed")

    alignment = analysis_kw.get("alignment")
    panels = (panel_orientations(analysis_kw["segment_quat"], alignment)  # type: ignore[arg-type]
              if isinstance(alignment, ChainAlignment) else None)
    ref_agreement = _reference_agreement(recording, estimates, alignment, strides)
    if panels is not None:
        analysis_kw["agreement_frame"] = "segment panels"
    return Analysis(
        time_s=first.time_s,
        settings=settings,
        sensor_quat=quats,
        euler_deg={seg: np.degrees(euler_zyx(q)) for seg, q in (panels or quats).items()},
        trajectories={seg: trajectory_points(q) for seg, q in quats.items()},
        quality={seg: _quality(recording.modules[seg], e) for seg, e in estimates.items()},
        reference_agreement=ref_agreement,
        notes=tuple(notes),
        **analysis_kw,  # type: ignore[arg-type]
    )


def _joint_agreement(recording: Recording, angles: Mapping[str, FloatArray],
                     still: tuple[int, int], alignment: ChainAlignment,
                     strides: Sequence[tuple[int, int]] | None
                     ) -> dict[str, dict[str, AgreementStats]]:
    """Joint angles from the reference orientations, aligned the same way, against ours."""
    refs = {seg: sig.ref_quat for seg, sig in recording.modules.items()
            if sig.ref_quat is not None}
    if "pelvis" not in refs or len(refs) < 2:
        return {}
    ref_align = align_chain(refs, still)  # its own standing posture, its own heading
    ref_angles = joint_angles(segment_orientations(refs, ref_align))
    out: dict[str, dict[str, AgreementStats]] = {}
    for joint in JOINTS:
        if joint.name in angles and joint.name in ref_angles:
            out[joint.name] = compare_angles(angles[joint.name], ref_angles[joint.name],
                                             JOINT_ANGLE_NAMES[joint.kind], strides=strides)
    return out


def _reference_agreement(recording: Recording, estimates: Mapping[str, ModuleEstimate],
                         alignment: object, strides: Sequence[tuple[int, int]] | None
                         ) -> dict[str, OrientationAgreement]:
    """Ours against the recording's reference (DMP or vendor filter), per segment and axis.

    A 6-axis reference is first turned onto our heading by one constant rotation about the
    vertical from the initial still period. With an aligned chain both sources then go through
    the same sensor-to-segment rotation into the panel axes, so the Eq. 10 angles compared
    are the clinical panels' (the paper's Figs. 5–6), not gimbal-locked raw module angles.
    """
    out: dict[str, OrientationAgreement] = {}
    needs_heading = not recording.config.reference_has_magnetometer
    for seg, est in estimates.items():
        sig = recording.modules[seg]
        if sig.ref_quat is None or sig.ref_valid is None:
            continue
        ref = np.where(sig.ref_valid[:, None], sig.ref_quat, np.nan)
        offset = None
        if needs_heading and est.still is not None:
            ref, offset = align_heading(est.quat, ref, est.still)
        if isinstance(alignment, ChainAlignment) and seg in alignment.segment_in_sensor:
            ours = panel_orientations(segment_orientations({seg: est.quat}, alignment),
                                      alignment)[seg]
            theirs = panel_orientations(segment_orientations({seg: ref}, alignment),
                                        alignment)[seg]
            agr = compare_orientations(ours, theirs, strides=strides)
        else:
            agr = compare_orientations(est.quat, ref, strides=strides)
        out[seg] = replace(agr, heading_offset_deg=offset)
    return out
