"""The recording's own reference orientations (the DMP, a vendor filter), made comparable with
ours: a 6-axis reference turned onto our heading, a reference with its own heading kept for its
joint angles and freed of its per-sensor heading constant for the segment agreement."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fusion.agreement import align_heading
from fusion.estimate import ModuleEstimate
from fusion.recording import Recording
from fusion.rotations import FloatArray

__all__ = ["References", "references"]


@dataclass(frozen=True)
class References:
    """The recording's reference (DMP or vendor filter), per fused module, invalid samples NaN.

    - ``joints``: what the reference's joint angles and 3D ghost come from. A 6-axis
      reference (the DMP has no magnetometer: arbitrary heading per module) is turned onto our
      heading by one constant rotation about the vertical over the module's still period, so
      it shares our sensor-to-segment alignment; a reference with its own heading (the Xsens
      filter) is kept as it is and aligned on its own orientations (``own_alignment``).
    - ``segments``: what the per-segment agreement compares. For a reference with its own
      heading each module's constant heading offset to ours (its own heading reference,
      e.g. 122° at the real neura-walk left shank) is removed first: it is not disagreement
      about motion. ``offsets`` are those constants (deg), for the panel to say so.
    """

    joints: dict[str, FloatArray]
    segments: dict[str, FloatArray]
    offsets: dict[str, float | None]
    own_alignment: bool


def references(recording: Recording, estimates: Mapping[str, ModuleEstimate],
                ours: Mapping[str, FloatArray],
                windows: Mapping[str, tuple[int, int]]) -> References:
    joints: dict[str, FloatArray] = {}
    segments: dict[str, FloatArray] = {}
    offsets: dict[str, float | None] = {}
    own = recording.config.reference_has_magnetometer
    for seg, est in estimates.items():
        sig = recording.modules[seg]
        if sig.ref_quat is None or sig.ref_valid is None:
            continue
        ref = np.where(sig.ref_valid[:, None], sig.ref_quat, np.nan)
        offset = None
        if not own:
            span = est.still or windows.get(seg)
            if span is not None:
                ref, offset = align_heading(est.quat, ref, span)
            joints[seg] = segments[seg] = ref
        else:
            joints[seg] = ref
            try:
                segments[seg], offset = align_heading(ours[seg], ref, (0, ref.shape[0]))
            except ValueError:
                segments[seg] = ref
        offsets[seg] = offset
    return References(joints, segments, offsets, own)


