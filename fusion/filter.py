"""Stage 1 of the double-stage algorithm as an object: streaming and batch, one code path.

``DoubleStageFilter`` holds settings (frozen), a state (saved and restored as
:class:`FilterState`) and read-only diagnostics. ``update`` takes one sample or a chunk; a
recording split in chunks gives bit-identical output to one batch call with the same state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from fusion import kernel
from fusion.conventions import GRAVITY_M_S2
from fusion.rotations import FloatArray
from fusion.settings import FilterSettings

if TYPE_CHECKING:
    from fusion.calibration import CalibrationRecord
    from fusion.recording import SensorConfig

__all__ = ["DoubleStageFilter", "FilterDiagnostics", "FilterState", "FusionParams"]


@dataclass(frozen=True)
class FusionParams:
    """What ``estimate_orientation`` may be told beyond the data.

    ``gyro_offset_rad_s``: Eq. 1's ω_off. ``"auto"`` estimates it from the initial still
    period (detected automatically), else the calibration record's, else zero. An explicit
    3-vector wins; ``None`` means no offset removal. ``sensor``: how the samples were made
    (the chip's DLPF bandwidth and gyro range, for the gyro desaturation; a recording's
    ``config``).
    """

    settings: FilterSettings = field(default_factory=FilterSettings)
    calibration: CalibrationRecord | None = None
    gyro_offset_rad_s: Any = "auto"
    initial_orientation: FloatArray | None = None
    sensor: SensorConfig | None = None


@dataclass(frozen=True)
class FilterState:
    """A snapshot of the filter's memory; ``to_dict``/``from_dict`` make it JSON-able."""

    vector: FloatArray

    @property
    def orientation(self) -> FloatArray:
        return self.vector[kernel.S_Q:kernel.S_Q + 4].copy()

    @property
    def integral_term_rad_s(self) -> FloatArray:
        """The raw integral ∫σ_λ dt (multiply by K_i for the learnt gyro-offset correction)."""
        return self.vector[kernel.S_INTEGRAL:kernel.S_INTEGRAL + 3].copy()

    @property
    def initialised(self) -> bool:
        return bool(self.vector[kernel.S_INIT] > 0.5)

    @property
    def gyro_bias_rad_s(self) -> FloatArray:
        """The gyro bias learnt at rest (extension 1; zero when it is off), rad/s."""
        return self.vector[kernel.S_BIAS:kernel.S_BIAS + 3].copy()

    @property
    def mag_reference(self) -> tuple[float, float] | None:
        """Reference field (norm, dip in degrees) of the disturbance rejection, if known."""
        n = float(self.vector[kernel.S_MAG_REF_NORM])
        if not n > 0.0:
            return None
        return n, float(-np.degrees(self.vector[kernel.S_MAG_REF_ELEV]))

    def to_dict(self) -> dict[str, Any]:
        return {"version": 4, "vector": [float(v) for v in self.vector]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FilterState:
        """Version 4; version 3 (before the gap handling), 2 (before extension 4) or 1
        (before the extensions): the entries they lack start fresh."""
        vec = np.asarray(d["vector"], dtype=np.float64)
        older = {1: kernel.S_LAST_DT + 1, 2: kernel.S_STANCE_T, 3: kernel.S_GYR_AGE}
        version = d.get("version")
        if version in older and vec.shape == (older[version],):
            vec = np.concatenate([vec, np.zeros(kernel.STATE_SIZE - vec.size)])
        elif version != 4 or vec.shape != (kernel.STATE_SIZE,):
            raise ValueError("not a version-1 … -4 filter state")
        return cls(vec)


@dataclass(frozen=True)
class FilterDiagnostics:
    """Per-sample flags of the last update and their counts, for quality panels."""

    flags: np.ndarray

    def share(self, flag: int) -> float:
        return float(np.mean((self.flags & flag) != 0)) if self.flags.size else 0.0

    @property
    def accelerometer_ignored_share(self) -> float:
        return 1.0 - self.share(kernel.F_ACC_USED)

    @property
    def magnetometer_used_share(self) -> float:
        return self.share(kernel.F_MAG_USED)

    @property
    def magnetic_disturbance_share(self) -> float:
        """Share of the fresh magnetometer samples judged disturbed (extension 3; 0 when it
        is off or there is no magnetometer): the module's magnetic quality flag."""
        judged = np.count_nonzero(self.flags & (kernel.F_MAG_USED | kernel.F_MAG_DISTURBED))
        if judged == 0:
            return 0.0
        return float(np.count_nonzero(self.flags & kernel.F_MAG_DISTURBED) / judged)

    @property
    def rest_share(self) -> float:
        """Share of samples at detected rest, where the gyro bias learns (extension 1)."""
        return self.share(kernel.F_REST)

    @property
    def gyro_bridged_samples(self) -> int:
        return int(np.count_nonzero(self.flags & kernel.F_GYR_BRIDGED))

    @property
    def gaps(self) -> int:
        """Re-initialisations after a long gap (the samples that started afresh)."""
        return int(np.count_nonzero((self.flags & kernel.F_GAP != 0)
                                    & (self.flags & kernel.F_NOT_INIT == 0)))


def _rows(a: Any, n: int, name: str) -> FloatArray:
    arr = np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 3)
    if arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} samples, gyro has {n}")
    return arr


def _mask(m: Any, data: FloatArray) -> np.ndarray:
    finite = np.all(np.isfinite(data), axis=1)
    if m is None:
        return finite
    return np.asarray(m, dtype=np.bool_).reshape(-1) & finite


class DoubleStageFilter:
    """Paper stage 1 (Eqs. 1–7) for one module.

    Args:
        settings: gains and time constants (rate-independent; see :class:`FilterSettings`).
        calibration: magnetometer hard/soft iron and gyro offset of this module.
        gyro_offset_rad_s: Eq. 1's ω_off; overrides the calibration record's.
        initial_orientation: start here instead of at the first accelerometer(+magnetometer)
            sample; ``estimate_orientation`` passes the mean of the initial still period.
        use_magnetometer: False runs the 6-axis form (heading from the gyro alone).
        mag_reference: (field norm in the calibrated magnetometer's units, dip in degrees)
            for the disturbance rejection (``mag_norm_tolerance`` > 0); default the
            calibration record's when it has both, else learnt from the first sample.
        settled_start: ``initial_orientation`` came from a rest elsewhere (a recording that
            began mid-stride): extension 2's inertial low pass then starts at gravity instead
            of at the first sample, whose walking acceleration it would otherwise hold for
            seconds (a synthetic shank tilted 35° within 2 s).
    """

    def __init__(self, settings: FilterSettings | None = None,
                 calibration: CalibrationRecord | None = None, *,
                 gyro_offset_rad_s: Any = None,
                 initial_orientation: Any = None,
                 use_magnetometer: bool = True,
                 mag_reference: tuple[float, float] | None = None,
                 settled_start: bool = False) -> None:
        self.settings = settings or FilterSettings()
        self.calibration = calibration
        offset = gyro_offset_rad_s
        if offset is None and calibration is not None:
            offset = calibration.gyro_offset_rad_s
        self.gyro_offset_rad_s = (np.zeros(3) if offset is None
                                  else np.asarray(offset, dtype=np.float64).reshape(3))
        self.use_magnetometer = use_magnetometer
        self._coeffs = self.settings.coefficients(use_magnetometer)
        self._state = kernel.new_state(
            None if initial_orientation is None else np.asarray(initial_orientation))
        if settled_start and initial_orientation is not None:
            self._state[kernel.S_ACC_IN:kernel.S_ACC_IN + 3] = (0.0, 0.0, GRAVITY_M_S2)
            self._state[kernel.S_ACC_IN_INIT] = 1.0
        if mag_reference is None and calibration is not None \
                and calibration.field_norm is not None and calibration.dip_deg is not None:
            mag_reference = (calibration.field_norm, calibration.dip_deg)
        if mag_reference is not None and self.settings.mag_rejection:
            norm, dip_deg = (float(v) for v in mag_reference)
            if not (np.isfinite(norm) and norm > 0.0 and np.isfinite(dip_deg)):
                raise ValueError(f"mag_reference must be (norm > 0, dip), got {mag_reference}")
            self._state[kernel.S_MAG_REF_NORM] = norm
            self._state[kernel.S_MAG_REF_ELEV] = -np.radians(dip_deg)
            self._state[kernel.S_MAG_UNDIST_T] = self.settings.mag_min_undisturbed_s
        self._diagnostics = FilterDiagnostics(np.zeros(0, dtype=np.uint8))

    # -- state -------------------------------------------------------------------------------
    @property
    def state(self) -> FilterState:
        return FilterState(self._state.copy())

    def restore(self, state: FilterState) -> None:
        if state.vector.shape != (kernel.STATE_SIZE,):
            raise ValueError("state vector has the wrong size")
        self._state = state.vector.copy()

    def reinitialise(self, orientation: Any = None) -> None:
        """Start afresh after a long gap (:func:`fusion.kernel.reset_after_gap`): at
        ``orientation`` from the next sample on (give it Δt = 0), or, without, from the
        next usable accelerometer (+ magnetometer) sample as the kernel itself does."""
        kernel.reset_after_gap(self._state, None if orientation is None
                               else np.asarray(orientation, dtype=np.float64))

    @property
    def diagnostics(self) -> FilterDiagnostics:
        return self._diagnostics

    # -- processing --------------------------------------------------------------------------
    def update(self, gyr_rad_s: Any, acc_m_s2: Any, mag: Any, dt_s: Any, *,
               gyr_valid: Any = None, acc_valid: Any = None,
               mag_valid: Any = None) -> FloatArray:
        """Filter one sample (3-vectors, scalar Δt) or a chunk ((N,3) arrays, (N,) Δt).

        ``dt_s`` is the interval ending at each sample. Returns (N,4) or (4,) quaternions,
        sensor → ENU (NaN until the first usable accelerometer sample when the filter was
        not given an initial orientation). Invalid or non-finite samples are skipped (gyro:
        bridged), never an error.
        """
        single = np.ndim(dt_s) == 0
        dt = np.ascontiguousarray(dt_s, dtype=np.float64).reshape(-1)
        n = dt.size
        gyr = _rows(gyr_rad_s, n, "gyro") - self.gyro_offset_rad_s
        acc = _rows(acc_m_s2, n, "accelerometer")
        use_mag = self.use_magnetometer and mag is not None
        if use_mag:
            mag_arr = _rows(mag, n, "magnetometer")
            if self.calibration is not None:
                mag_arr = np.ascontiguousarray(self.calibration.apply_mag(mag_arr))
        else:
            mag_arr = np.zeros((n, 3))
        coeffs = self._coeffs if use_mag else self.settings.coefficients(False)
        q = np.empty((n, 4))
        flags = np.empty(n, dtype=np.uint8)
        kernel.run_filter(gyr, acc, mag_arr, dt,
                          _mask(gyr_valid, gyr), _mask(acc_valid, acc),
                          _mask(mag_valid, mag_arr) if use_mag else np.zeros(n, np.bool_),
                          coeffs, self._state, q, flags)
        self._diagnostics = FilterDiagnostics(flags)
        return q[0] if single else q


def warm_up() -> None:
    """Compile (or load from cache) the kernel now, not on a clinician's first click."""
    f = DoubleStageFilter(initial_orientation=np.array([1.0, 0.0, 0.0, 0.0]))
    f.update(np.zeros((2, 3)), np.tile([0.0, 0.0, 9.81], (2, 1)),
             np.tile([0.0, 20.0, -40.0], (2, 1)), np.full(2, 0.005))
