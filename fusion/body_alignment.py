"""Stage 2's first half: from stage-1 orientations to a sensor-to-segment alignment a clinician
can trust — which segments span a joint, where the body stood still and upright (or the walk
alone), each leg segment's flexion axis, the headings the body contradicts, and the alignment.

Why one place: each step needs what the one before found (the window the axes are zeroed on,
the axes the headings are checked with, the checked headings the alignment is built on), and
each can fail for a reason the page must name. :func:`align_body` returns all of it, or the
one sentence that says why there are no joint angles.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from fusion.alignment_window import find_alignment_windows
from fusion.body_headings import HeadingCheck, constrain_headings, lateral_heading
from fusion.chain import ChainAlignment, align_chain
from fusion.conventions import JOINTS, SEGMENTS
from fusion.estimate import ModuleEstimate
from fusion.functional_alignment import functional_alignment
from fusion.functional_axes import SegmentAxis, leg_axes
from fusion.recording import ModuleSignals, Recording
from fusion.rest import still_mask
from fusion.rotations import FloatArray

__all__ = ["BodyAlignment", "align_body", "realign", "segment_label"]


@dataclass(frozen=True)
class BodyAlignment:
    """What :func:`align_body` found (``alignment`` None: ``withheld`` says why)."""

    alignment: ChainAlignment | None
    #: the orientations the chain uses: stage 1's, contradicted headings replaced
    quats: dict[str, FloatArray]
    axes: dict[str, SegmentAxis] = field(default_factory=dict)
    checks: dict[str, HeadingCheck] = field(default_factory=dict)
    #: segments aligned on a window of their own, with why
    own_window: dict[str, str] = field(default_factory=dict)
    #: every segment's alignment window
    windows: dict[str, tuple[int, int]] = field(default_factory=dict)
    #: the walking samples the heading refinement used (None: not refined)
    moving: np.ndarray | None = None
    #: aligned from the walk alone (no upright rest): flexion only, zero at the walk's mean
    functional: bool = False
    root: str | None = None
    withheld: str | None = None
    notes: tuple[str, ...] = ()


def segment_label(recording: Recording, seg: str) -> str:
    """"Left shank (M3)": the segment and, where it differs, its module id."""
    sig = recording.modules.get(seg)
    name = seg.replace("_", " ").capitalize()
    return f"{name} ({sig.module})" if sig is not None and sig.module != seg else name


def moving_samples(root: ModuleSignals) -> np.ndarray:
    """Samples outside the root segment's rests: the walk (and turns), where the legs swing."""
    gyr, acc = root.gyro_rates(), root.specific_force()
    if gyr is None or acc is None or root.n_samples < 2:
        return np.zeros(root.n_samples, bool)
    return ~still_mask(gyr, acc, root.time_s, gyr_valid=root.gyr_valid,
                       acc_valid=root.acc_valid)


def right_from_legs(quats: Mapping[str, FloatArray], axes: Mapping[str, SegmentAxis],
                    still: tuple[int, int]) -> FloatArray | None:
    """The body's right (ENU) at the still window from the legs' signed flexion axes, or None
    with fewer than two segments' worth."""
    z = [lateral_heading(quats[s][still[0]:still[1]], a.axis).sum()
         for s, a in axes.items() if s in quats]
    if len(z) < 2:
        return None
    units = [v / abs(v) for v in z if abs(v) > 0]
    m = complex(np.sum(units)) if units else 0j
    return None if abs(m) < 1e-6 else np.array([m.real, m.imag, 0.0]) / abs(m)


def _replaced_note(recording: Recording, seg: str, chk: HeadingCheck) -> str:
    parts = ", ".join(f"{abs(d):.0f}° from the {n.replace('_', ' ')}"
                      for n, d in chk.deviation_deg.items() if np.isfinite(d))
    ref = (chk.reference or "").replace("_", " ")
    return (f"{segment_label(recording, seg)}: its magnetometer heading contradicts the body "
            f"({parts}): its joints use the heading the {ref} and their joint constraint "
            "give")


def _shares_time_base(rec: Recording) -> bool:
    sigs = list(rec.modules.values())
    t0 = sigs[0].time_s
    return all(s.n_samples == t0.size and np.allclose(s.time_s, t0) for s in sigs[1:])


def align_body(recording: Recording, estimates: Mapping[str, ModuleEstimate],
               quats: Mapping[str, FloatArray], rate_hz: float, *,
               refine_heading: bool = True, check_headings: bool = True) -> BodyAlignment:
    """The alignment of every estimated module, or why there is none (module doc).

    Args:
        recording: the modules' signals (gyro rates for the tests that need them).
        estimates: stage 1 per segment (the modules analysed).
        quats: their orientations.
        rate_hz: the sample rate.
        refine_heading: let the walking direction refine the body's heading.
        check_headings: replace the headings the body contradicts
            (:func:`fusion.body_headings.constrain_headings`).
    """
    quats = dict(quats)
    label = ", ".join(segment_label(recording, s) for s in estimates)
    root = next((s for s in SEGMENTS if s in estimates), None)
    if not _shares_time_base(recording):
        return BodyAlignment(None, quats, withheld="modules do not share one time base: "
                             "joint angles not computed")
    if root is None or not any(j.proximal in estimates and j.distal in estimates
                               for j in JOINTS):
        return BodyAlignment(None, quats, withheld=(
            f"no joint has both its segments among the modules ({label}): a joint angle "
            "needs the pelvis and a thigh (hip), a thigh and its shank (knee) or a shank and "
            "its foot (ankle)"))
    n = next(iter(recording.modules.values())).n_samples
    moving = moving_samples(recording.modules[root])
    windows = find_alignment_windows({s: recording.modules[s] for s in estimates}, quats,
                                     moving, pelvis=root)
    why = "; ".join(f"{segment_label(recording, s)}: {w}" for s, w in windows.missing.items())
    if windows.main is not None and windows.missing:
        return BodyAlignment(None, quats, root=root, withheld=(
            f"no upright still window to align the segments on ({why}): joint angles not "
            "computed"))
    stand = windows.main is not None
    zero = windows.main if windows.main is not None else (0, n)
    gyros = {s: recording.modules[s].gyro_rates() for s in quats}
    axes: dict[str, SegmentAxis] = {}
    for side in ("left", "right"):
        axes.update(leg_axes(quats, side, moving, zero, gyros, zero_is_stand=stand))
    checks: dict[str, HeadingCheck] = {}
    if check_headings:
        checked = constrain_headings(quats, axes, moving, rate_hz)
        quats, checks = checked.sensor_quat, checked.checks
    notes = [_replaced_note(recording, s, c) for s, c in checks.items() if c.replaced]

    def found(alignment: ChainAlignment | None, *, withheld: str | None = None,
              moving: np.ndarray | None = None, functional: bool = False,
              own_window: dict[str, str] | None = None,
              windows: dict[str, tuple[int, int]] | None = None) -> BodyAlignment:
        return BodyAlignment(alignment, quats, axes, checks, own_window or {}, windows or {},
                             moving, functional, root, withheld, tuple(notes))

    if not stand:  # no upright rest at all: the walk alone
        functional = functional_alignment(quats, axes, moving, pelvis=root)
        if functional is None:
            return found(None, withheld=f"no upright still window ({why}) and too little "
                         "walking to align the segments from it: joint angles not computed")
        notes.append(f"no upright still window ({why}): the segments are aligned from the "
                     "walk alone (functional calibration) — flexion only, its zero the walk's "
                     "mean posture, not standing: its range is right, its offset is not (so "
                     "no physiological-range check); adduction and rotation withheld")
        return found(functional, moving=moving, functional=True)
    shared = windows.per_segment[root]
    right = right_from_legs(quats, axes, shared)
    if root != "pelvis" and right is None:
        return found(None, withheld="no pelvis module: the body's heading must then come "
                     "from the legs' flexion axes, which need a thigh and its shank walking — "
                     "joint angles not computed")
    refine = moving if refine_heading else None
    alignment = align_chain(quats, shared, pelvis=root, moving=refine,
                            windows={s: w for s, w in windows.per_segment.items()
                                     if w != shared}, right_earth=right)
    notes += [f"{segment_label(recording, s)} {w}" for s, w in windows.own_window.items()]
    return found(alignment, own_window=dict(windows.own_window),
                 windows=dict(windows.per_segment), moving=refine)


def realign(body: BodyAlignment, quats: Mapping[str, FloatArray]) -> ChainAlignment:
    """The same alignment procedure on other orientations of the same modules (a vendor
    filter with its own heading: its joint angles through an alignment of its own), on the
    windows, axes and walk ``body`` found; ``body.alignment`` where that is not possible."""
    assert body.alignment is not None
    root = body.root or "pelvis"
    if root not in quats:
        return body.alignment
    if body.functional:
        moving = body.moving if body.moving is not None else np.ones(
            next(iter(quats.values())).shape[0], bool)
        return functional_alignment(quats, body.axes, moving, pelvis=root) or body.alignment
    still = body.alignment.still
    return align_chain(quats, still, pelvis=root, moving=body.moving,
                       windows={s: w for s, w in body.windows.items()
                                if s in quats and w != still},
                       right_earth=right_from_legs(quats, body.axes, still))
