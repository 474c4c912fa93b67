"""The seeded synthetic gait laboratory: the project's test bed and the demo's data.

Pure numpy, deterministic for a seed. A kinematic body model driven by normative gait curves
(:mod:`.gait_curves`, :mod:`.body`) carries seven modules (:mod:`.mounting`); the ideal
kinematics (:mod:`.sampling`) go through sensor models (:mod:`.sensors`, :mod:`.hardware`,
:mod:`.reference`) under one of the profiles "ideal", "clean" or "paper_hardware", for the
protocols of paper section 2.4 (:mod:`.protocols`), with the failure modes real recordings
showed as options (:mod:`.disturbance`, :mod:`.soft_tissue`, :mod:`.fidget`).

>>> from fusion.synthetic import walk
>>> session = walk(seed=0, profile="clean")
>>> session.recording.modules["pelvis"].gyr_rad_s.shape[1]
3
"""

from fusion.synthetic.body import BodyDims, BodyModel, GaitBout, Turn, joint_quat
from fusion.synthetic.disturbance import MagDisturbance, MagRotation
from fusion.synthetic.fidget import Fidget, FidgetMove
from fusion.synthetic.gait_curves import joint_curves, pelvis_curves
from fusion.synthetic.mounting import Mount, mount_for, nominal_mount
from fusion.synthetic.protocols import (
    earth_field_enu,
    figure_eight,
    suit_calibrations,
    walk,
    walk_with_turn_and_pause,
)
from fusion.synthetic.results import GaitEvents, SyntheticFigureEight, SyntheticWalk, Truth
from fusion.synthetic.sensors import PROFILES, ModuleHardware, SensorProfile, draw_hardware
from fusion.synthetic.soft_tissue import SoftTissue

__all__ = [
    "PROFILES",
    "BodyDims",
    "BodyModel",
    "Fidget",
    "FidgetMove",
    "GaitBout",
    "GaitEvents",
    "MagDisturbance",
    "MagRotation",
    "ModuleHardware",
    "Mount",
    "SensorProfile",
    "SoftTissue",
    "SyntheticFigureEight",
    "SyntheticWalk",
    "Truth",
    "Turn",
    "draw_hardware",
    "earth_field_enu",
    "figure_eight",
    "joint_curves",
    "joint_quat",
    "mount_for",
    "nominal_mount",
    "pelvis_curves",
    "suit_calibrations",
    "walk",
    "walk_with_turn_and_pause",
]
