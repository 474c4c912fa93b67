"""A local magnetic disturbance near one module: a steel object or a magnet by the shank.

Clinics are full of steel (issue 7): a bed frame, a walker, a brace. Near one module the
field it measures is the geomagnetic field **plus** a local field the calibration knows
nothing about, while everything else (the motion, the other modules, the truth) is unchanged.
The local field is a constant vector, either fixed in the room (``frame="earth"``, ENU: an
object beside the walkway) or carried with the module (``frame="sensor"``: a magnet strapped
to the leg), faded in and out with raised-cosine ramps so the change is smooth, as when the
leg approaches and leaves the object.

How much it pulls a 9-axis filter: a horizontal field ``d`` at right angles to the horizontal
geomagnetic field ``H`` turns the apparent north by ``atan(d / H)``; at the lab's field
(48 µT, dip 55°: H ≈ 27.5 µT) the default 12 µT disturbance turns it by ≈ 24° while changing
the norm by only ≈ +1.5 µT and the dip by ≈ −2.4° (the hard case for a norm/dip check; give
``field_ut`` a vertical part for an easy one). How far a filter follows depends on its
heading gain: the plain filter moves ≈ 5° towards it during the ten-step walk.

:class:`MagRotation` is the other failure a norm/dip check cannot see: one module's
magnetometer sees the earth field turned about the vertical by a constant for the whole
recording (the real neura-walk left shank, whose magnetometer heading is off relative to
its thigh from the first standing sample on). Norm and dip are unchanged, so only the body
(a joint's kinematic constraint) can tell the heading is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Final, Literal

import numpy as np

from fusion.rotations import FloatArray, quat_about_z, rotate
from fusion.synthetic.seeding import Stream, rng_for

__all__ = ["DEFAULT_DISTURBANCE_UT", "MagDisturbance", "MagRotation"]

#: Default strength (µT): enough to turn the apparent north by ≈ 24° at the lab's field.
DEFAULT_DISTURBANCE_UT: Final = 12.0


@dataclass(frozen=True)
class MagDisturbance:
    """A local field added to one module's magnetometer during ``[start_s, end_s]``.

    Attributes:
        module: the disturbed module id (default ``"M6"``, the right shank).
        field_ut: the local field (µT) in ``frame`` axes at full strength. ``None``: drawn
            from the seed — horizontal, ``strength_ut`` long, 60–120° east or west of
            magnetic north (so it turns the apparent heading, not only the field's norm).
        strength_ut: norm of the drawn field when ``field_ut`` is None.
        frame: ``"earth"`` (ENU, fixed in the room) or ``"sensor"`` (moves with the module).
        start_s, end_s: the disturbed interval, ramps included. ``None``: the walking phase
            (first motion to last motion) of the protocol.
        ramp_s: raised-cosine fade-in and fade-out length inside the interval (0: a step).
    """

    module: str = "M6"
    field_ut: tuple[float, float, float] | None = None
    strength_ut: float = DEFAULT_DISTURBANCE_UT
    frame: Literal["earth", "sensor"] = "earth"
    start_s: float | None = None
    end_s: float | None = None
    ramp_s: float = 1.0

    def __post_init__(self) -> None:
        if self.frame not in ("earth", "sensor"):
            raise ValueError(f"frame must be 'earth' or 'sensor', got {self.frame!r}")
        if self.ramp_s < 0.0 or self.strength_ut < 0.0:
            raise ValueError("ramp_s and strength_ut must be non-negative")
        if (self.start_s is not None and self.end_s is not None
                and self.end_s < self.start_s + 2.0 * self.ramp_s):
            raise ValueError("the interval must hold both ramps: end_s ≥ start_s + 2·ramp_s")

    def resolved(self, seed: int, start_s: float, end_s: float) -> MagDisturbance:
        """This disturbance with the seeded field and the default interval filled in.

        The field comes from its own stream, so asking for a disturbance never shifts any
        other draw of the session.
        """
        out = self
        if self.field_ut is None:
            rng = rng_for(seed, Stream.DISTURBANCE, self.module)
            azimuth = np.deg2rad(rng.uniform(60.0, 120.0)) * rng.choice([-1.0, 1.0])
            v = self.strength_ut * np.array([np.sin(azimuth), np.cos(azimuth), 0.0])
            out = replace(out, field_ut=(float(v[0]), float(v[1]), float(v[2])))
        if self.start_s is None or self.end_s is None:
            out = replace(out, start_s=start_s if self.start_s is None else self.start_s,
                          end_s=end_s if self.end_s is None else self.end_s)
        return out

    def envelope(self, time_s: FloatArray) -> FloatArray:
        """Strength share (0–1) at each time: 0 outside the interval, 1 between the ramps."""
        if self.start_s is None or self.end_s is None:
            raise ValueError("resolve the interval first (MagDisturbance.resolved)")
        t = np.asarray(time_s, dtype=np.float64)
        if self.ramp_s == 0.0:
            return ((t >= self.start_s) & (t <= self.end_s)).astype(np.float64)
        up = np.clip((t - self.start_s) / self.ramp_s, 0.0, 1.0)
        down = np.clip((self.end_s - t) / self.ramp_s, 0.0, 1.0)
        return np.asarray(0.5 - 0.5 * np.cos(np.pi * np.minimum(up, down)), dtype=np.float64)

    def local_field_ut(self, time_s: FloatArray) -> FloatArray:
        """The local field (µT, ``frame`` axes) at each time, shape (N, 3)."""
        if self.field_ut is None:
            raise ValueError("resolve the field first (MagDisturbance.resolved)")
        return self.envelope(time_s)[:, None] * np.asarray(self.field_ut, dtype=np.float64)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready description (for the recording's metadata)."""
        return {"module": self.module,
                "field_ut": None if self.field_ut is None else list(self.field_ut),
                "frame": self.frame, "start_s": self.start_s, "end_s": self.end_s,
                "ramp_s": self.ramp_s}


@dataclass(frozen=True)
class MagRotation:
    """One module's magnetometer sees the earth field turned about the vertical, all along.

    The field that module measures is ``Rz(heading)·b_earth`` (ENU) instead of ``b_earth``,
    from the first sample to the last: its norm and dip are exactly the earth's, so a
    norm/dip disturbance detector cannot see it, and a 9-axis filter puts the module's
    heading ``heading_deg`` clockwise of the truth (standing included), so a static
    sensor-to-segment alignment cannot absorb it once the segment moves. The motion, the
    other modules and the truth (``truth.mag_ut``: the earth field) are unchanged.

    Physical picture: a heading reference that is wrong by a constant (a module whose
    magnetometer was calibrated in, or is dominated by, a different field). On the real
    neura-walk left shank the error is not constant but follows the sensor (a field carried
    with it, see ``MagDisturbance(frame="sensor")``); this is the idealised, constant case.

    Attributes:
        module: the module id (default ``"M3"``, the left shank).
        heading_deg: the heading error (deg, compass sense: + = the 9-axis heading lies
            clockwise of the truth). Default 110° (the real left shank's, at its standing).
    """

    module: str = "M3"
    heading_deg: float = 110.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.heading_deg):
            raise ValueError("heading_deg must be finite")

    def turned_field(self, field_enu: FloatArray) -> FloatArray:
        """The earth field (ENU) as this module's magnetometer sees it.

        A field turned counter-clockwise (seen from above) by θ makes the apparent north lie
        θ west of the true one, so the module believes it faces θ further clockwise.
        """
        return rotate(quat_about_z(np.deg2rad(self.heading_deg)), field_enu)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready description (for the recording's metadata)."""
        return {"module": self.module, "heading_deg": float(self.heading_deg)}
