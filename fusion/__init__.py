"""gaitdash's numeric core: the paper's double-stage data fusion, pure computation.

Public API (everything else is private to its module):
- stage 1: :func:`estimate_orientation`, :func:`estimate_module`, :class:`DoubleStageFilter`
  (streaming), :class:`FilterSettings`, :class:`FusionParams`, :class:`FilterState`;
- stage 2: :func:`align_chain`, :func:`segment_orientations`, :func:`joint_angles`,
  :func:`trajectory_points` (Eq. 11);
- data: :class:`Recording`, :class:`ModuleSignals`, :class:`SensorConfig`;
- calibration: :class:`CalibrationRecord`, :func:`calibrate_module`, :func:`detect_still`;
- magnetometer-free knee flexion (hinge constraint, Seel et al. 2014):
  :func:`constraint_knee_flexion`, :func:`hinge_flexion`, :func:`identify_hinge_axes`;
- agreement: :func:`compare_orientations`, :func:`compare_angles`, :func:`bland_altman`;
- the whole batch analysis: :func:`analyse_recording`.
"""

from fusion.agreement import (
    AgreementStats,
    OrientationAgreement,
    bland_altman,
    compare_angles,
    compare_orientations,
)
from fusion.analysis import Analysis, QualityFlags, analyse_recording
from fusion.calibration import CalibrationRecord, calibrate_module
from fusion.chain import align_chain, joint_angles, segment_orientations, trajectory_points
from fusion.estimate import ModuleEstimate, estimate_module, estimate_orientation
from fusion.filter import DoubleStageFilter, FilterDiagnostics, FilterState, FusionParams, warm_up
from fusion.hinge_heading import HingeHeading, constraint_knee_angles, hinge_heading_offset
from fusion.joint_axis import (
    HingeAxes,
    HingeFlexion,
    constraint_knee_flexion,
    hinge_flexion,
    identify_hinge_axes,
)
from fusion.recording import ModuleSignals, Recording, SensorConfig
from fusion.rest import detect_still
from fusion.settings import FilterSettings

__all__ = [
    "AgreementStats",
    "Analysis",
    "CalibrationRecord",
    "DoubleStageFilter",
    "FilterDiagnostics",
    "FilterSettings",
    "FilterState",
    "FusionParams",
    "HingeAxes",
    "HingeFlexion",
    "HingeHeading",
    "ModuleEstimate",
    "ModuleSignals",
    "OrientationAgreement",
    "QualityFlags",
    "Recording",
    "SensorConfig",
    "align_chain",
    "analyse_recording",
    "bland_altman",
    "calibrate_module",
    "compare_angles",
    "compare_orientations",
    "constraint_knee_angles",
    "constraint_knee_flexion",
    "detect_still",
    "estimate_module",
    "estimate_orientation",
    "hinge_flexion",
    "hinge_heading_offset",
    "identify_hinge_axes",
    "joint_angles",
    "segment_orientations",
    "trajectory_points",
    "warm_up",
]
