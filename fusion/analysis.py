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
    BlandAltmanPoints,
    OrientationAgreement,
    TooFewPairsError,
    bland_altman,
    compare_orientations,
)
from fusion.body_alignment import align_body, realign, segment_label
from fusion.body_headings import HeadingCheck
from fusion.calibration import check_field
from fusion.chain import (
    ChainAlignment,
    joint_angles,
    panel_orientations,
    segment_orientations,
    trajectory_points,
)
from fusion.conventions import JOINT_ANGLE_NAMES, JOINTS, KNEE_CHAINS
from fusion.estimate import ModuleEstimate, estimate_module
from fusion.filter import FusionParams
from fusion.functional_axes import SegmentAxis, knee_hinge_axes
from fusion.gaps import gap_counts, gap_findings, gap_spans, merge_spans, withhold_blind_spans
from fusion.hinge_heading import constraint_knee_angles, hinge_heading_deviation_deg
from fusion.joint_axis import (
    HingeAxes,
    HingeFlexion,
    constraint_knee_flexion,
    identify_hinge_axes,
)
from fusion.physiology import RangeFlag, flag_series
from fusion.recording import ModuleSignals, Recording
from fusion.references import references
from fusion.rest import detect_still, gyro_offset
from fusion.rotations import FloatArray, euler_zyx
from fusion.settings import FilterSettings
from fusion.vendor_orientation import vendor_estimate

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
    #: share of fresh magnetometer samples judged disturbed (field norm or dip off the
    #: reference: the heading was held by the gyro); None when the filter does not judge
    #: (the plain paper form) or the module has no magnetometer
    magnetic_disturbance_share: float | None = None
    #: shank modules only: how far (deg, 95th percentile of |δ|) the 9-axis heading of the
    #: shank relative to the thigh strays from the knee hinge's
    #: (:func:`fusion.hinge_heading.hinge_heading_offset`): a field turned at either module
    #: shows here even when its strength and dip did not change; None without the hinge
    hinge_heading_deviation_deg: float | None = None
    #: leg modules: how far (deg) the module's heading is from its neighbours' by the body's
    #: constraints (:mod:`fusion.body_headings`), and whether its joints use the constraint
    #: heading instead of its magnetometer's; None where it could not be checked
    heading_check: HeadingCheck | None = None
    #: leg modules: the flexion axis identified from walking (:mod:`fusion.functional_axes`)
    flexion_axis: SegmentAxis | None = None
    #: where this module was aligned when not on the common window (a module that fidgeted)
    alignment_note: str | None = None
    #: "fusion" (stage 1 of this project) or "vendor" (no gyroscope: the file's own
    #: orientation as recorded; the fusion rows of the panels are not applicable)
    orientation_source: str = "fusion"
    #: gaps in time (:mod:`fusion.gaps`: no gyro data, timestamps that jump or missing
    #: rows): how many, the missing time in all (s), the longest (s), and how many the
    #: filter re-initialised after (longer than it bridges)
    gaps: int = 0
    gap_missing_s: float = 0.0
    longest_gap_s: float = 0.0
    gaps_reinitialised: int = 0

    def to_dict(self) -> dict[str, object]:
        d = dict(self.__dict__)
        d["heading_check"] = None if self.heading_check is None else self.heading_check.to_dict()
        a = self.flexion_axis
        d["flexion_axis"] = None if a is None else {
            "axis": [float(x) for x in a.axis], "planarity": a.planarity,
            "swing_deg": a.swing_deg, "sign_source": a.sign_source}
        return d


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
    #: the Bland–Altman points behind ``joint_agreement`` (per joint and angle)
    joint_agreement_points: dict[str, dict[str, BlandAltmanPoints]] = field(
        default_factory=dict)
    #: what ``reference_agreement`` compares: "segment panels" or "raw modules"
    agreement_frame: str = "raw modules"
    notes: tuple[str, ...] = ()
    #: the recording's reference (DMP / vendor filter) through the same alignment, for the
    #: overlays and the 3D "ghost": Eq. 10 angles, segment orientations, joint angles
    reference_euler_deg: dict[str, FloatArray] = field(default_factory=dict)
    reference_segment_quat: dict[str, FloatArray] = field(default_factory=dict)
    reference_joint_angles_deg: dict[str, FloatArray] = field(default_factory=dict)
    #: (start, stop) in seconds where the pelvis was at rest: shown on every time axis
    still_periods_s: tuple[tuple[float, float], ...] = ()
    #: magnetometer-free knee flexion (deg, clinical sign, zero at the still posture) from
    #: the hinge constraint (:mod:`fusion.joint_axis`), per knee whose thigh and shank
    #: modules are present: a joint-angle method beside ``joint_angles_deg[...][:, 0]``
    constraint_knee_flexion_deg: dict[str, FloatArray] = field(default_factory=dict)
    #: full 3D knee angles (N,3: flexion, adduction, internal rotation, deg; like
    #: ``joint_angles_deg``) with the shank's heading relative to the thigh from the hinge
    #: constraint instead of the magnetometer (:mod:`fusion.hinge_heading`, after Laidig et
    #: al. 2017): a joint-angle method beside the 9-axis one, robust to a local field at
    #: either module; needs the chain alignment and the knee's hinge axes
    constraint_knee_angles_deg: dict[str, FloatArray] = field(default_factory=dict)
    #: what could not be computed and exactly why, naming the module: ``{"joint_angles":
    #: reason}`` (the 3D body needs the same alignment); empty when everything was computed.
    #: The page shows it instead of a silent "ready".
    withheld: dict[str, str] = field(default_factory=dict)
    #: each knee's signed hinge axes (thigh ``j1``, shank ``j2`` sensor frames) behind the
    #: ``constraint_knee_*`` fields
    hinge_axes: dict[str, HingeAxes] = field(default_factory=dict)
    #: per joint-angle method (``"joint_angles"``, ``"constraint_knee_flexion"``,
    #: ``"constraint_knee_angles"``), joint and angle: the share outside the joint's
    #: physiological range and the worst value (:mod:`fusion.physiology`) — a number the page
    #: flags, never draws as truth
    range_flags: dict[str, dict[str, dict[str, RangeFlag]]] = field(default_factory=dict)
    #: (start, stop) in seconds of the gaps in time the filter re-initialised after, any
    #: module's (:mod:`fusion.gaps`): marked on every time axis beside ``still_periods_s``
    gap_spans_s: tuple[tuple[float, float], ...] = ()


def _dropped_frames(sig: ModuleSignals) -> int:
    dt = np.diff(sig.time_s)
    if dt.size == 0:
        return 0
    nominal = float(np.median(dt))
    return int(np.sum(np.maximum(np.round(dt / nominal) - 1, 0)))


def _quality(sig: ModuleSignals, est: ModuleEstimate, judges_field: bool) -> QualityFlags:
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
        magnetic_disturbance_share=est.diagnostics.magnetic_disturbance_share
        if judges_field and sig.mag is not None else None,
        **gap_counts(est.gaps),
    )


def _field_warnings(sig: ModuleSignals, calibration: CalibrationRecord | None,
                    still: tuple[int, int] | None) -> list[str]:
    """A calibration made elsewhere or long ago: does today's field still match it?"""
    if calibration is None or sig.mag is None:
        return []
    return check_field(calibration, sig.mag, sig.specific_force(), still,
                       mag_valid=sig.mag_valid, acc_valid=sig.acc_valid)


def analyse_recording(recording: Recording, settings: FilterSettings | None = None, *,
                      calibrations: Mapping[str, CalibrationRecord] | None = None,
                      strides: Sequence[tuple[int, int]] | None = None,
                      refine_heading: bool = True,
                      constraint_knees: bool = True,
                      body_headings: bool = True) -> Analysis:
    """Run both stages on every module and compare with the recording's reference.

    Args:
        recording: the modules' signals (a module without gyro is reported, not fused).
        settings: stage-1 settings shared by all modules.
        calibrations: per **module id** calibration records (hard/soft iron, gyro offset).
        strides: sample ranges of strides, for repeated-measures confidence intervals.
        refine_heading: take the body heading from the walking direction (batch only).
        constraint_knees: also compute the magnetometer-free knee flexion and the knee
            angles with the hinge-constraint heading (``constraint_knee_*`` fields).
        body_headings: check every leg module's heading against the body's constraints and
            replace the contradicting ones (:mod:`fusion.body_headings`); False keeps every
            magnetometer heading (for comparisons).
    """
    settings = settings or FilterSettings()
    calibrations = calibrations or {}
    notes: list[str] = []
    estimates: dict[str, ModuleEstimate] = {}
    vendor: dict[str, ModuleSignals] = {}
    ref_name = recording.config.reference_name or "reference"
    for seg, sig in recording.modules.items():
        if sig.gyro_rates() is None or sig.specific_force() is None:
            if sig.ref_quat is not None and np.any(np.isfinite(sig.ref_quat)):
                estimates[seg], vendor[seg] = vendor_estimate(sig)
                continue
            notes.append(f"{segment_label(recording, seg)}: no gyroscope/accelerometer and no "
                         "vendor orientation — left out")
            continue
        params = FusionParams(settings=settings, calibration=calibrations.get(sig.module),
                              sensor=recording.config)
        estimates[seg] = estimate_module(sig, params)
        notes.extend(_field_warnings(sig, params.calibration, estimates[seg].still))
    if not estimates:
        raise ValueError("no module has a gyroscope and accelerometer, nor a vendor "
                         "orientation: nothing to analyse")
    if vendor:
        names = ", ".join(segment_label(recording, s) for s in vendor)
        notes.append(f"{names}: no gyroscope — the orientation is the recorded {ref_name} one "
                     "(stage 1 not applicable; joint angles and 3D from it)")
        recording = replace(recording, modules={**recording.modules, **vendor})

    quats = {seg: e.quat for seg, e in estimates.items()}
    first = next(iter(recording.modules.values()))
    rate_hz = float(1.0 / np.median(np.diff(first.time_s))) if first.n_samples > 1 else 1.0
    body = align_body(recording, estimates, quats, rate_hz, refine_heading=refine_heading,
                      check_headings=body_headings)
    alignment, chain_quats, axes, functional = body.alignment, body.quats, body.axes, \
        body.functional
    withheld = {"joint_angles": body.withheld} if body.withheld else {}
    notes.extend(body.notes)
    notes.extend(withheld.values())
    gap_notes, blind = gap_findings(recording, estimates)
    notes.extend(gap_notes)

    refs = references(recording, {s: e for s, e in estimates.items() if s not in vendor},
                      chain_quats, body.windows)
    offsets = refs.offsets
    ours_cmp: dict[str, FloatArray] = chain_quats
    refs_cmp = refs.segments
    segs: dict[str, FloatArray] = {}
    angles: dict[str, FloatArray] = {}
    joint_agr: dict[str, dict[str, AgreementStats]] = {}
    joint_pts: dict[str, dict[str, BlandAltmanPoints]] = {}
    ref_segs: dict[str, FloatArray] = {}
    ref_angles: dict[str, FloatArray] = {}
    if alignment is not None:
        segs = segment_orientations(chain_quats, alignment)
        angles = withhold_blind_spans(joint_angles(segs), blind, first.time_s)
        if functional:  # the walk sets the frames' headings only to 10–30°: flexion only
            angles = {j: np.concatenate([a[:, :1], np.full((a.shape[0], 2), np.nan)], axis=1)
                      for j, a in angles.items()}
        ours_cmp = panel_orientations(segs, alignment)
        refs_cmp = panel_orientations(segment_orientations(refs.segments, alignment),
                                      alignment)
        ref_alignment = realign(body, refs.joints) if refs.own_alignment else alignment
        ref_segs = segment_orientations(refs.joints, ref_alignment)
        ref_angles = joint_angles(ref_segs)
        joint_agr, joint_pts = _joint_agreement(angles, ref_angles, strides)
    constraint: dict[str, FloatArray] = {}
    constraint_3d: dict[str, FloatArray] = {}
    deviation: dict[str, float] = {}
    knees: dict[str, HingeFlexion] = {}
    if constraint_knees and alignment is not None:
        stand = None if functional else alignment.still
        knees = constraint_knee_flexion(recording, still=stand,
                                        axes=_knee_axes(recording, axes, stand))
        constraint = {k: v.flexion_deg for k, v in knees.items()}
        if knees and first.n_samples > 1:
            constraint_3d, headings = constraint_knee_angles(
                chain_quats, alignment, {k: (v.axes.j1, v.axes.j2) for k, v in knees.items()},
                rate_hz)
            for knee, hh in headings.items():
                deviation[knee.replace("knee", "shank")] = hinge_heading_deviation_deg(hh)
    ref_agr = {}
    for seg, offset in offsets.items():
        try:
            ref_agr[seg] = replace(compare_orientations(ours_cmp[seg], refs_cmp[seg],
                                                        strides=strides),
                                   heading_offset_deg=offset)
        except TooFewPairsError as e:  # a reference with (almost) no valid sample
            notes.append(f"{segment_label(recording, seg)}: no agreement with the reference "
                         f"({e})")
    return Analysis(
        time_s=first.time_s,
        settings=settings,
        sensor_quat=quats,
        euler_deg={seg: np.degrees(euler_zyx(q)) for seg, q in ours_cmp.items()},
        trajectories={seg: trajectory_points(q) for seg, q in quats.items()},
        quality={seg: replace(_quality(recording.modules[seg], e, settings.mag_norm_tolerance > 0),
                              hinge_heading_deviation_deg=deviation.get(seg),
                              heading_check=body.checks.get(seg), flexion_axis=axes.get(seg),
                              alignment_note=body.own_window.get(seg),
                              orientation_source="vendor" if seg in vendor else "fusion")
                 for seg, e in estimates.items()},
        alignment=alignment,
        segment_quat=segs,
        joint_angles_deg=angles,
        reference_agreement=ref_agr,
        joint_agreement=joint_agr,
        joint_agreement_points=joint_pts,
        agreement_frame="segment panels" if alignment is not None else "raw modules",
        notes=tuple(notes),
        reference_euler_deg={seg: np.degrees(euler_zyx(q)) for seg, q in refs_cmp.items()},
        reference_segment_quat=ref_segs,
        reference_joint_angles_deg=ref_angles,
        still_periods_s=_still_periods(recording),
        constraint_knee_flexion_deg=constraint,
        constraint_knee_angles_deg=constraint_3d,
        withheld=withheld,
        hinge_axes={k: v.axes for k, v in knees.items()},
        # the ranges are about the standing zero, which a functional calibration does not have
        range_flags={} if functional else {name: flag_series(series) for name, series in (
            ("joint_angles", angles), ("constraint_knee_flexion", constraint),
            ("constraint_knee_angles", constraint_3d)) if series},
        gap_spans_s=merge_spans(sp for e in estimates.values() for sp in gap_spans(e.gaps)),
    )


def _knee_axes(recording: Recording, axes: Mapping[str, SegmentAxis],
               still: tuple[int, int] | None) -> dict[str, HingeAxes]:
    """Each knee's signed hinge axes: Seel's gyro pair where it agrees with the inclination
    axes, else those (:func:`fusion.functional_axes.knee_hinge_axes`)."""
    out: dict[str, HingeAxes] = {}
    for knee, th, sh in KNEE_CHAINS:
        if th not in axes or sh not in axes:
            continue
        g1, g2 = recording.modules[th].gyro_rates(), recording.modules[sh].gyro_rates()
        gyro: HingeAxes | None = None
        if g1 is not None and g2 is not None:
            try:
                if still is not None:
                    g1, g2 = g1 - gyro_offset(g1, still), g2 - gyro_offset(g2, still)
                gyro = identify_hinge_axes(g1, g2,
                                           valid=_both(recording.modules[th].gyr_valid,
                                                       recording.modules[sh].gyr_valid))
            except ValueError:
                gyro = None
        j1, j2, _ = knee_hinge_axes(axes[th], axes[sh], None if gyro is None else gyro.j1,
                                    None if gyro is None else gyro.j2)
        out[knee] = HingeAxes(j1, j2, float("nan") if gyro is None else gyro.rms_residual_rad_s,
                              0 if gyro is None else gyro.iterations, axes[th].samples)
    return out


def _both(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return b
    return a if b is None else a & b


def _still_periods(recording: Recording) -> tuple[tuple[float, float], ...]:
    """Rest intervals of the pelvis (the body is still when the pelvis is), in seconds."""
    sig = recording.modules.get("pelvis")
    gyr = sig.gyro_rates() if sig is not None else None
    acc = sig.specific_force() if sig is not None else None
    if sig is None or gyr is None or acc is None:
        return ()
    runs = detect_still(gyr, acc, sig.time_s, gyr_valid=sig.gyr_valid, acc_valid=sig.acc_valid)
    t = sig.time_s
    return tuple((float(t[a]), float(t[b - 1])) for a, b in runs)


def _joint_agreement(angles: Mapping[str, FloatArray], ref_angles: Mapping[str, FloatArray],
                     strides: Sequence[tuple[int, int]] | None
                     ) -> tuple[dict[str, dict[str, AgreementStats]],
                                dict[str, dict[str, BlandAltmanPoints]]]:
    """Joint angles from the reference orientations, through the same alignment, vs ours:
    the statistics and the very points they were computed from (stride samples with strides)."""
    stats: dict[str, dict[str, AgreementStats]] = {}
    points: dict[str, dict[str, BlandAltmanPoints]] = {}
    for j in JOINTS:
        if j.name not in angles or j.name not in ref_angles:
            continue
        est, ref = angles[j.name], ref_angles[j.name]
        for i, name in enumerate(JOINT_ANGLE_NAMES[j.kind]):
            if np.count_nonzero(np.isfinite(est[:, i]) & np.isfinite(ref[:, i])) < 3:
                continue  # withheld (a functional calibration's adduction, a blind span)
            try:
                st, pts = bland_altman(est[:, i], ref[:, i], wrap=True, strides=strides)
            except TooFewPairsError:
                continue  # the valid pairs lie in one stride: no statistic to stand behind
            stats.setdefault(j.name, {})[name] = st
            points.setdefault(j.name, {})[name] = pts
    return stats, points
