"""A fidget in the standing window: one module moves while the rest of the body stands still.

The prosthetic-gait recording of issue 14 starts with a 5 s stand in which one thigh never
keeps still, so no common initial still period exists and the sensor-to-segment alignment
(which needs the upright posture) is withheld. Here one module turns by a few degrees and
back, several times, during the initial stand: each movement is a smooth (C³) excursion
about a seeded axis through its segment's proximal joint centre (as if the thigh were
shifted), separated by quiet gaps too short for a rest (the rest detector wants ≥ 1 s), so
that module has no initial still period. The body model — the truth's segment orientations
and joint angles — stays at the standing posture; the truth's sensor orientations carry the
movements (``truth.sensor_motion_quat``), and between and after them the module is back on
its mount.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fusion.conventions import MODULE_SEGMENTS
from fusion.rotations import FloatArray, quat_from_rotvec, quat_multiply
from fusion.synthetic.envelopes import window
from fusion.synthetic.seeding import Stream, rng_for

__all__ = ["Fidget", "FidgetMove"]


@dataclass(frozen=True)
class FidgetMove:
    """One movement: out and back over ``duration_s`` from ``start_s``, peak ``angle_deg``
    about ``axis`` (unit, segment axes)."""

    start_s: float
    duration_s: float
    angle_deg: float
    axis: tuple[float, float, float]


@dataclass(frozen=True)
class Fidget:
    """One module fidgeting during the initial stand (off: the protocols' default).

    Attributes:
        module: the fidgeting module (default ``"M2"``, the left thigh).
        amplitude_deg: the largest peak excursion (deg); each movement's is seeded in
            [½, 1] of it. Default 4°.
        move_s: the length (s) of one movement, out and back. Default 0.8 s (peak rate
            ≈ 0.2–0.4 rad/s: far above a rest detector's 0.03 rad/s).
        gap_s: (shortest, longest) quiet gap (s) between movements, seeded. Default
            (0.1, 0.5): always shorter than a rest (≥ 1 s).
        start_s: when the first movement begins (s). Default 0.3.
        end_s: no movement ends after this (s). ``None``: 0.2 s before the first step.
        moves: the resolved movements (filled in by :meth:`resolved`; leave empty).
    """

    module: str = "M2"
    amplitude_deg: float = 4.0
    move_s: float = 0.8
    gap_s: tuple[float, float] = (0.1, 0.5)
    start_s: float = 0.3
    end_s: float | None = None
    moves: tuple[FidgetMove, ...] = ()

    def __post_init__(self) -> None:
        if self.module not in MODULE_SEGMENTS:
            raise ValueError(f"fidget module must be one of {sorted(MODULE_SEGMENTS)}")
        if self.amplitude_deg <= 0.0 or self.move_s <= 0.0 or self.start_s < 0.0:
            raise ValueError("amplitude_deg and move_s must be positive, start_s ≥ 0")
        lo, hi = self.gap_s
        if not 0.0 <= lo <= hi:
            raise ValueError("gap_s must be (shortest, longest) with 0 ≤ shortest ≤ longest")

    def resolved(self, seed: int, stand_end_s: float) -> Fidget:
        """This fidget with its seeded movements filled in (its own random stream, so asking
        for a fidget never shifts another draw of the session)."""
        end = stand_end_s - 0.2 if self.end_s is None else self.end_s
        rng = rng_for(seed, Stream.FIDGET, self.module)
        moves: list[FidgetMove] = []
        t = self.start_s
        while t + self.move_s <= end + 1e-9:
            axis = rng.standard_normal(3)
            axis /= np.linalg.norm(axis)
            angle = self.amplitude_deg * rng.uniform(0.5, 1.0)
            moves.append(FidgetMove(float(t), self.move_s, float(angle),
                                    (float(axis[0]), float(axis[1]), float(axis[2]))))
            t += self.move_s + float(rng.uniform(*self.gap_s))
        if not moves:
            raise ValueError("the stand is too short for one fidget movement")
        return replace(self, end_s=end, moves=tuple(moves))

    def rotation(self, t: FloatArray) -> FloatArray:
        """The module's rotation on its segment (segment axes), quaternions (N, 4)."""
        if not self.moves:
            raise ValueError("resolve the movements first (Fidget.resolved)")
        q = np.zeros((t.size, 4))
        q[:, 0] = 1.0
        for mv in self.moves:
            half = 0.5 * mv.duration_s
            share = window(t, mv.start_s, half, mv.start_s + half, half)
            rv = np.deg2rad(mv.angle_deg) * share[:, None] * np.asarray(mv.axis)
            q = quat_multiply(q, quat_from_rotvec(rv))
        return q

    def to_dict(self) -> dict[str, object]:
        """JSON-ready description (for the recording's metadata)."""
        return {"module": self.module, "amplitude_deg": self.amplitude_deg,
                "move_s": self.move_s, "gap_s": list(self.gap_s), "start_s": self.start_s,
                "end_s": self.end_s,
                "moves": [{"start_s": m.start_s, "duration_s": m.duration_s,
                           "angle_deg": m.angle_deg, "axis": list(m.axis)}
                          for m in self.moves]}
