"""Where the sensor-to-segment alignment may be taken: the best quasi-static upright window
anywhere in the recording, per module where one module would not keep still.

Why: the paper's calibration (section 2.3.3) needs every module still in the upright posture
at one time. Real recordings rarely grant that at the very start: a prosthetic-gait walk whose
5 s stand has one thigh fidgeting gave "no common initial still period" and no joint angles at
all. So the window is searched over the whole recording:

1. **Candidates** are the pelvis' rests (:func:`fusion.rest.detect_still`, ≥ 1 s). The body
   is upright in one when every leg module's up vector there lies within
   :data:`MAX_UPRIGHT_DEG` of its mean over the walk (gait oscillates about upright; sitting
   puts the thigh 90° away).
2. **The main window** is the candidate in which the most modules keep still (ties: the
   earliest — the paper's protocol stands first, and a later stand carries the walk's drift);
   the modules still there for ≥ 0.5 s are aligned on the part they share.
3. **A module that moved in it** (the fidgeting thigh) gets its own quietest upright window:
   its longest rest elsewhere, else its quietest ``0.5 s`` inside the main window (the least
   gyro motion: quasi-static). It is aligned to the body frame of that moment, which the
   pelvis gives (see :func:`fusion.chain.align_chain`'s ``windows``).

Modules with no window at all are listed; the analysis then says which one and why.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import NDArray

from fusion.functional_axes import up_in_sensor
from fusion.recording import ModuleSignals
from fusion.rest import detect_still, still_mask
from fusion.rotations import FloatArray

__all__ = ["MAX_UPRIGHT_DEG", "AlignmentWindows", "find_alignment_windows"]

BoolArray = NDArray[np.bool_]

#: A rest is upright when each leg module's up vector there is within this angle (deg) of its
#: mean over the walk: gait swings the thigh −15…+30° and the shank −50…+30° about upright,
#: so their means stay within ≈ 10°; a seated thigh is 90° away.
MAX_UPRIGHT_DEG: Final = 25.0
#: Shortest common part (s) of the main window a module must share to be aligned there.
MIN_SHARED_S: Final = 0.5
_LEG_PREFIXES: Final = ("left_", "right_")


@dataclass(frozen=True)
class AlignmentWindows:
    """Sample ranges ``(start, stop)`` to align each module on."""

    #: the main window (the pelvis' rest the most modules share); None: none upright
    main: tuple[int, int] | None
    #: per segment: its window (the shared part of ``main`` for most, its own for the rest)
    per_segment: dict[str, tuple[int, int]] = field(default_factory=dict)
    #: segments aligned on a window of their own (not ``main``), with why
    own_window: dict[str, str] = field(default_factory=dict)
    #: segments with no usable window, with why
    missing: dict[str, str] = field(default_factory=dict)

    @property
    def shared(self) -> tuple[int, int] | None:
        """The window every segment shares, if they all do (the paper's case)."""
        wins = set(self.per_segment.values())
        return next(iter(wins)) if len(wins) == 1 and not self.missing else None


def _rests(sig: ModuleSignals, **kw: float) -> BoolArray | None:
    gyr, acc = sig.gyro_rates(), sig.specific_force()
    if gyr is None or acc is None or sig.n_samples < 2:
        return None
    return still_mask(gyr, acc, sig.time_s, gyr_valid=sig.gyr_valid, acc_valid=sig.acc_valid,
                      **kw)


def _runs(mask: BoolArray) -> list[tuple[int, int]]:
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(),
                    strict=True))


def _upright(quats: Mapping[str, FloatArray], win: tuple[int, int],
             moving: BoolArray) -> bool:
    if np.count_nonzero(moving) < 50:
        return True  # nothing to compare with: a recording without walking
    for seg, q in quats.items():
        if not seg.startswith(_LEG_PREFIXES):
            continue
        u_win = up_in_sensor(q[win[0]:win[1]])
        u_walk = up_in_sensor(q[moving])
        a = np.nanmean(u_win, axis=0)
        b = np.nanmean(u_walk, axis=0)
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            continue
        cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
        if np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) > MAX_UPRIGHT_DEG:
            return False
    return True


def _quietest(sig: ModuleSignals, within: tuple[int, int], length: int) -> tuple[int, int]:
    """The ``length``-sample stretch of ``within`` with the least gyro motion."""
    gyr = sig.gyro_rates()
    assert gyr is not None
    g = np.nan_to_num(gyr[within[0]:within[1]])
    dev = np.linalg.norm(g - np.median(g, axis=0), axis=1) ** 2
    if dev.size <= length:
        return within
    c = np.concatenate([[0.0], np.cumsum(dev)])
    k = int(np.argmin(c[length:] - c[:-length]))
    return (within[0] + k, within[0] + k + length)


def find_alignment_windows(signals: Mapping[str, ModuleSignals],
                           quats: Mapping[str, FloatArray], moving: BoolArray, *,
                           pelvis: str = "pelvis") -> AlignmentWindows:
    """The alignment window of every module (module doc).

    Args:
        signals: the modules by segment, on one time base.
        quats: their stage-1 orientations (for the upright test).
        moving: the walking samples (for the upright test).
        pelvis: the segment whose rests are the candidates.
    """
    if pelvis not in signals:
        return AlignmentWindows(None, missing={pelvis: "no pelvis module"})
    psig = signals[pelvis]
    t = psig.time_s
    rate = float(1.0 / np.median(np.diff(t))) if t.size > 1 else 1.0
    masks = {s: _rests(sig) for s, sig in signals.items()}
    pel = masks.get(pelvis)
    if pel is None:
        return AlignmentWindows(None, missing={pelvis: "no gyroscope/accelerometer"})
    gyr, acc = psig.gyro_rates(), psig.specific_force()
    assert gyr is not None and acc is not None
    candidates = [r for r in detect_still(gyr, acc, t, gyr_valid=psig.gyr_valid,
                                          acc_valid=psig.acc_valid)
                  if _upright(quats, r, moving)]
    if not candidates:
        return AlignmentWindows(None, missing={pelvis: "the pelvis never rests upright "
                                               "for 1 s"})
    need = max(round(MIN_SHARED_S * rate), 2)

    def shared_by(win: tuple[int, int]) -> list[str]:
        return [s for s, m in masks.items()
                if m is not None and np.count_nonzero(m[win[0]:win[1]]) >= need]

    main = max(candidates, key=lambda r: (len(shared_by(r)), -r[0]))
    sharing = shared_by(main)
    common = np.ones(main[1] - main[0], dtype=bool)
    for s in sharing:
        m = masks[s]
        assert m is not None
        common &= m[main[0]:main[1]]
    runs = [r for r in _runs(common) if r[1] - r[0] >= need]
    if runs:
        best = max(runs, key=lambda r: r[1] - r[0])
        shared_win = (main[0] + best[0], main[0] + best[1])
    else:  # each is still for a while, but not all at once: the longest stretch of most
        shared_win = main
    per: dict[str, tuple[int, int]] = {s: shared_win for s in sharing}
    own: dict[str, str] = {}
    missing: dict[str, str] = {}
    for s, sig in signals.items():
        if s in per:
            continue
        m = masks[s]
        if m is None:
            missing[s] = "no gyroscope/accelerometer"
            continue
        rests = [r for r in _runs(m) if r[1] - r[0] >= need
                 and _upright({s: quats[s]}, r, moving)
                 and np.count_nonzero(pel[r[0]:r[1]]) >= need] if s in quats else []
        if rests:
            r = max(rests, key=lambda r: r[1] - r[0])
            per[s] = r
            own[s] = (f"moved during the stand at {t[main[0]]:.1f}–{t[main[1] - 1]:.1f} s: "
                      f"aligned on its own rest at {t[r[0]]:.1f}–{t[r[1] - 1]:.1f} s")
        else:
            r = _quietest(sig, main, need)
            per[s] = r
            own[s] = (f"never still during the stand at {t[main[0]]:.1f}–"
                      f"{t[main[1] - 1]:.1f} s: aligned on its quietest {MIN_SHARED_S:g} s "
                      f"there ({t[r[0]]:.1f} s)")
    return AlignmentWindows(main=main, per_segment=per, own_window=own, missing=missing)
