"""Per-module sensor calibration: magnetometer ellipsoid fit, dip, the calibration record.

What each piece is for (rest detection and the Eq. 1 gyro offset live in :mod:`fusion.rest`):

- **Ellipsoid fit.** The magnetometer reads ``m = A·m_true + b``: ``b`` is the hard-iron offset
  (magnetised parts of the board, the paper's ``λ_h_off`` of Eq. 3) and ``A`` the soft-iron
  distortion (induced fields of nearby ferrous parts, axis gain and cross-axis errors). Rotated
  through all directions, ``m`` lies on an ellipsoid; we fit it and get ``calibrated =
  W·(m − b)`` on a sphere. Only the *symmetric* part of ``A`` is observable: ``A = R·S`` and
  ``S`` give the same ellipsoid for any rotation ``R``, so ``W`` is returned symmetric and any
  magnetometer-to-sensor-frame misalignment stays in the data (it shows up as a slightly wrong
  dip and heading, not as a wrong norm). Likewise the overall gain of ``A`` cannot be told
  from the field strength, so ``W`` is normalised to ``det W = 1`` and the field norm is
  reported in the sensor's own units.
- **Dip** (inclination: the angle of the field below the horizontal, ≈ 55–70° at mid
  latitudes) from the accelerometer's gravity during rest; a later recording whose norm or dip
  departs from the calibration's is magnetically disturbed (:func:`check_field`).

Naming: the paper calls its handling of declination/inclination in Eq. 3 (expressing the field
by its horizontal and vertical components) "soft iron". Here ``soft_iron`` is the true
soft-iron matrix ``W``, which a still period cannot reveal — it needs a rotation covering the
sphere (a figure-eight).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from fusion.rest import (
    CalibrationError,
    as_vectors,
    detect_still,
    gyro_offset,
    initial_still_period,
    valid_mask,
)
from fusion.rotations import FloatArray

__all__ = [
    "DIP_TOLERANCE_DEG",
    "FIELD_NORM_TOLERANCE",
    "CalibrationError",
    "CalibrationRecord",
    "CalibrationWarning",
    "EllipsoidFit",
    "calibrate_module",
    "check_field",
    "estimate_dip",
    "fit_ellipsoid",
    "plausibility_problems",
]

BoolArray = NDArray[np.bool_]

# --- field-check tolerances -------------------------------------------------------------------
#: Relative field-norm change that flags a disturbed/different magnetic environment. Indoor
#: fields vary by a few % across a room; steel furniture, rebar and motors cause 10–50 %.
FIELD_NORM_TOLERANCE = 0.10
#: Dip change (deg) that flags a disturbed field; undisturbed dip is constant to ≲ 1–2° in a lab.
DIP_TOLERANCE_DEG = 5.0

_MIN_FIT_SAMPLES = 50
_PLANAR_RATIO = 1e-3  # smallest/largest eigenvalue of the raw-sample covariance
_NULLSPACE_GAP = 3.0  # 2nd-smallest / smallest singular value of the quadric design
_MIN_CONDITIONING = 0.01  # see fit_ellipsoid
_WARN_CONDITIONING = 0.05


# --- physical plausibility of a record (the suit: HMC5883L, MPU-6050; field in µT) ----------
#: The HMC5883L's widest range (±8.1 G): a hard-iron offset beyond it would saturate the axis.
MAX_HARD_IRON_UT = 810.0
#: The geomagnetic field is 22–67 µT everywhere on Earth (WMM); a calibrated field outside this
#: band means wrong units, a magnet beside the module or a failed fit, not a clinic.
FIELD_NORM_RANGE_UT = (10.0, 200.0)
#: Largest condition number of the soft-iron matrix: real distortions stretch the field by a
#: few per cent (the synthetic suit: ≤ 1.13); 10 is a sphere squashed to a disc.
MAX_SOFT_IRON_CONDITION = 10.0
#: Each soft-iron gain within a decade of 1 (the fit normalises its determinant to 1).
SOFT_IRON_GAIN_RANGE = (0.1, 10.0)
#: The MPU-6050's smallest full scale (±250 °/s): an offset beyond it would clip at rest; the
#: chip's zero-rate tolerance is ±20 °/s.
MAX_GYRO_OFFSET_RAD_S = float(np.radians(250.0))


def _finite_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and \
        bool(np.isfinite(value))


def plausibility_problems(d: Mapping[str, Any]) -> list[str]:
    """What makes a calibration record (the :meth:`CalibrationRecord.to_dict` form) physically
    impossible for the suit's modules; empty when it is plausible. Every number must be
    finite; the soft-iron matrix positive-definite and well-conditioned; hard iron, field
    norm (µT), dip and gyro offset within what the chips and the Earth allow."""
    out: list[str] = []

    def array(name: str, shape: tuple[int, ...]) -> FloatArray | None:
        try:
            a = np.array(d.get(name), dtype=np.float64)
        except (TypeError, ValueError):
            out.append(f"{name} is not an array of numbers")
            return None
        if a.shape != shape:
            out.append(f"{name} has shape {a.shape}, not {shape}")
            return None
        if not np.all(np.isfinite(a)):
            out.append(f"{name} holds a number that is not finite")
            return None
        return a

    w = array("soft_iron", (3, 3))
    if w is not None:
        sym = np.linalg.eigvalsh((w + w.T) / 2)
        sv = np.linalg.svd(w, compute_uv=False)
        if sym.min() <= 0 or sv.min() <= 0:
            out.append("soft_iron is not positive-definite (a calibration stretches the "
                       "field, it never flattens or mirrors it)")
        elif sv.max() / sv.min() > MAX_SOFT_IRON_CONDITION:
            out.append(f"soft_iron is badly conditioned ({sv.max() / sv.min():.3g} > "
                       f"{MAX_SOFT_IRON_CONDITION:g}): a failed figure-eight")
        elif sv.min() < SOFT_IRON_GAIN_RANGE[0] or sv.max() > SOFT_IRON_GAIN_RANGE[1]:
            out.append(f"soft_iron gains {sv.min():.3g}…{sv.max():.3g} are outside "
                       f"{SOFT_IRON_GAIN_RANGE[0]:g}…{SOFT_IRON_GAIN_RANGE[1]:g}")
    b = array("hard_iron", (3,))
    if b is not None and np.abs(b).max() > MAX_HARD_IRON_UT:
        out.append(f"hard_iron {np.abs(b).max():.4g} µT is beyond the magnetometer's range "
                   f"(±{MAX_HARD_IRON_UT:g} µT)")
    if d.get("gyro_offset_rad_s") is not None:
        g = array("gyro_offset_rad_s", (3,))
        if g is not None and np.abs(g).max() > MAX_GYRO_OFFSET_RAD_S:
            out.append(f"gyro_offset_rad_s {np.abs(g).max():.3g} rad/s is beyond the gyro's "
                       f"smallest range (±{MAX_GYRO_OFFSET_RAD_S:.3g} rad/s, 250 °/s)")
    lo, hi = FIELD_NORM_RANGE_UT
    checks = (("field_norm", lambda v: lo <= v <= hi, f"outside {lo:g}…{hi:g} µT (the Earth's "
               "field is 22–67 µT)"),
              ("dip_deg", lambda v: -90 <= v <= 90, "outside ±90°"),
              ("residual", lambda v: v >= 0, "negative"),
              ("coverage", lambda v: 0 <= v <= 1, "outside 0…1"))
    for name, ok, why in checks:
        v = d.get(name)
        if v is None:
            continue
        if not _finite_number(v):
            out.append(f"{name} {v!r} is not a finite number")
        elif not ok(float(v)):
            out.append(f"{name} {float(v):.4g} is {why}")
    n = d.get("n_samples", 0)
    if not (isinstance(n, int) and not isinstance(n, bool) and n >= 0):
        out.append(f"n_samples {n!r} is not a count")
    return out


class CalibrationWarning(UserWarning):
    """The calibration was computed but is of doubtful quality."""


# ----------------------------------------------------------------------------------------------
# magnetometer ellipsoid fit
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class EllipsoidFit:
    """Result of :func:`fit_ellipsoid`; ``calibrated = soft_iron @ (m − hard_iron)``.

    ``residual``: RMS of ``(|W(m−b)| − r)/r`` over the inliers. ``coverage``: fraction of the 8
    octants of calibrated directions holding ≥ 1 % of the samples (1.0 for a good figure-eight).
    ``isotropy``: smallest/largest eigenvalue of the calibrated directions' scatter (1 sphere,
    0 planar). ``hard_iron_sd``: linearised 1σ standard errors of ``b``. ``conditioning``:
    smallest singular value of the scaled Jacobian per √sample (≈ 0.3 for a full figure-eight;
    fits below 0.01 are refused, below 0.05 warned about).
    """

    hard_iron: FloatArray
    soft_iron: FloatArray
    field_norm: float
    residual: float
    coverage: float
    isotropy: float
    hard_iron_sd: FloatArray
    conditioning: float
    n_samples: int
    n_rejected: int
    warnings: tuple[str, ...] = field(default=())

    def apply(self, mag: ArrayLike) -> FloatArray:
        m = np.asarray(mag, dtype=np.float64)
        return np.asarray((m - self.hard_iron) @ self.soft_iron.T, dtype=np.float64)


def _sym(s: FloatArray) -> FloatArray:
    return np.array([[s[0], s[3], s[4]], [s[3], s[1], s[5]], [s[4], s[5], s[2]]])


def _sym_sqrt(s: FloatArray) -> FloatArray:
    w, v = np.linalg.eigh(s)
    return np.asarray((v * np.sqrt(w)) @ v.T, dtype=np.float64)


def _algebraic_fit(m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least-squares quadric through the samples → (centre b, shape S) with (m−b)ᵀS(m−b) = 1."""
    c0 = m.mean(axis=0)
    s0 = float(np.sqrt(np.mean(np.sum((m - c0) ** 2, axis=1))))
    x, y, z = ((m - c0) / s0).T
    one = np.ones_like(x)
    d = np.stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z,
                  2 * x, 2 * y, 2 * z, one], axis=1)
    _, sv, vt = np.linalg.svd(d, full_matrices=False)
    if sv[-2] < _NULLSPACE_GAP * sv[-1]:
        raise CalibrationError(
            "magnetometer data do not determine an ellipsoid (several quadrics fit equally "
            "well): the rotation did not cover enough directions — rotate about all three "
            "axes (figure-eight)"
        )
    v = vt[-1]
    mq = _sym(v[[0, 1, 2, 3, 4, 5]])
    u = v[6:9]
    if np.linalg.eigvalsh(mq)[0] < 0:
        mq, u, c = -mq, -u, -v[9]
    else:
        c = v[9]
    ev = np.linalg.eigvalsh(mq)
    if ev[0] <= 0:
        raise CalibrationError("magnetometer data fit a hyperboloid, not an ellipsoid "
                               "(insufficient or corrupted rotation data)")
    xc = -np.linalg.solve(mq, u)
    k = float(xc @ mq @ xc - c)
    if k <= 0:
        raise CalibrationError("degenerate quadric fit (imaginary ellipsoid)")
    shape = mq / k / s0**2
    return c0 + s0 * xc, shape


def _residuals(p: FloatArray, m: FloatArray) -> FloatArray:
    y = (m - p[:3]) @ _sym(p[3:])
    return np.asarray(np.linalg.norm(y, axis=1) - 1.0, dtype=np.float64)


def _jacobian(p: FloatArray, m: FloatArray) -> FloatArray:
    w = _sym(p[3:])
    xb = m - p[:3]
    y = xb @ w
    rho = np.maximum(np.linalg.norm(y, axis=1), 1e-12)[:, None]
    yn = y / rho
    jb = -yn @ w  # ∂ρ/∂b = −Wᵀ y/ρ (W symmetric)
    jd = yn * xb  # ∂ρ/∂W_jj
    jo = np.stack([yn[:, 0] * xb[:, 1] + yn[:, 1] * xb[:, 0],
                   yn[:, 0] * xb[:, 2] + yn[:, 2] * xb[:, 0],
                   yn[:, 1] * xb[:, 2] + yn[:, 2] * xb[:, 1]], axis=1)
    return np.asarray(np.concatenate([jb, jd, jo], axis=1), dtype=np.float64)


def _refine(p0: FloatArray, m: FloatArray) -> FloatArray:
    res = least_squares(_residuals, p0, jac=_jacobian, args=(m,), method="lm",
                        x_scale="jac")
    return np.asarray(res.x, dtype=np.float64)


def _pack(b: FloatArray, w: FloatArray) -> FloatArray:
    return np.concatenate([b, np.diag(w), [w[0, 1], w[0, 2], w[1, 2]]])


def fit_ellipsoid(
    mag: ArrayLike,
    *,
    valid: ArrayLike | None = None,
    refine: bool = True,
    outlier_sigma: float | None = 5.0,
    min_samples: int = _MIN_FIT_SAMPLES,
) -> EllipsoidFit:
    """Hard iron ``b`` and symmetric soft iron ``W`` with ``|W(m − b)| = r`` for all samples.

    Algebraic least-squares fit of a general quadric (normalised data, SVD null vector), centre
    and shape ``S`` from it, ``W = r·S^½`` with ``r = det(S)^(−1/6)`` (so ``det W = 1`` and ``r``
    is the geometric-mean semi-axis, the field norm in sensor units); then, unless ``refine`` is
    False, a geometric refinement of ``|W₀(m − b)| − 1`` by Levenberg–Marquardt (the algebraic
    fit is biased by noise), one ``outlier_sigma`` MAD-based rejection of disturbed samples and
    a final refinement.

    Raises :class:`CalibrationError` when the data cannot determine the fit (fewer than
    ``min_samples`` valid samples, a planar rotation, a non-ellipsoidal quadric, conditioning
    below 0.01 — a rotation that covered only part of the sphere); emits
    :class:`CalibrationWarning` (also listed in ``warnings``) for poor coverage or large
    residuals.
    """
    m_all = as_vectors(mag, "mag")
    ok = valid_mask(m_all, valid, "valid")
    m = m_all[ok]
    if m.shape[0] < max(min_samples, 10):
        raise CalibrationError(f"too few valid magnetometer samples for an ellipsoid fit: "
                               f"{m.shape[0]} < {max(min_samples, 10)}")
    ev = np.linalg.eigvalsh(np.cov(m.T))
    if ev[-1] <= 0 or ev[0] / ev[-1] < _PLANAR_RATIO:
        raise CalibrationError(
            "magnetometer samples lie in a plane (rotation about a single axis?): hard and "
            "soft iron are not determined — rotate about all three axes (figure-eight)"
        )
    b, shape = _algebraic_fit(m)
    w0 = _sym_sqrt(shape)
    n_rejected = 0
    inliers = np.ones(m.shape[0], dtype=bool)
    if refine:
        p = _refine(_pack(b, w0), m)
        if outlier_sigma is not None:
            r = _residuals(p, m)
            mad = 1.4826 * float(np.median(np.abs(r - np.median(r))))
            inliers = np.abs(r) <= max(outlier_sigma * mad, 1e-6)
            n_rejected = int(np.count_nonzero(~inliers))
            if n_rejected and np.count_nonzero(inliers) >= max(min_samples, 10):
                p = _refine(p, m[inliers])
            else:
                inliers[:] = True
                n_rejected = 0
        b, w0 = p[:3], _sym(p[3:])
    if np.linalg.eigvalsh(w0)[0] <= 0:
        # ±W₀ fit equally; the positive-definite branch is the physical one.
        w0 = _sym_sqrt(w0 @ w0)
    mi = m[inliers]
    res = _residuals(_pack(b, w0), mi)
    residual = float(np.sqrt(np.mean(res**2)))
    radius = float(np.linalg.det(w0) ** (-1.0 / 3.0))
    w = radius * w0

    # Conditioning: smallest singular value of the Jacobian of the relative residual with
    # respect to relative parameters (b/r, r·W₀), per √sample. A full figure-eight gives ≈ 0.3;
    # below ≈ 0.01 nearby ellipsoids fit the data as well as the true one (in simulation, cap
    # rotations at 0.007 were off by 5 µT of hard iron on a 48 µT field).
    jac = _jacobian(_pack(b, w0), mi)
    scaled = np.concatenate([jac[:, :3] * radius, jac[:, 3:] / radius], axis=1)
    conditioning = float(np.linalg.svd(scaled, compute_uv=False)[-1] / np.sqrt(mi.shape[0]))
    if not conditioning >= _MIN_CONDITIONING:
        raise CalibrationError(
            f"magnetometer data do not determine the ellipsoid (conditioning "
            f"{conditioning:.2g} < {_MIN_CONDITIONING:g}): the rotation covered too few "
            f"directions — repeat the figure-eight through all orientations"
        )
    # Linearised standard errors of b (a lower bound when the conditioning is poor).
    dof = max(mi.shape[0] - 9, 1)
    try:
        cov = np.linalg.inv(jac.T @ jac) * float(np.sum(res**2)) / dof
        b_sd = np.sqrt(np.maximum(np.diag(cov)[:3], 0.0))
    except np.linalg.LinAlgError:
        b_sd = np.full(3, np.inf)

    u = (mi - b) @ w0.T
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    octant = (u[:, 0] > 0).astype(int) * 4 + (u[:, 1] > 0) * 2 + (u[:, 2] > 0)
    counts = np.bincount(octant, minlength=8)
    coverage = float(np.count_nonzero(counts >= max(1, 0.01 * u.shape[0])) / 8.0)
    sev = np.linalg.eigvalsh(u.T @ u / u.shape[0])
    isotropy = float(sev[0] / sev[-1])

    notes: list[str] = []
    if coverage < 0.75:
        notes.append(f"poor rotation coverage: {coverage * 8:.0f}/8 octants of field "
                     f"directions — repeat the figure-eight through all orientations")
    if isotropy < 0.1:
        notes.append(f"field directions concentrated (isotropy {isotropy:.3f}); soft iron "
                     f"poorly determined")
    if residual > 0.05:
        notes.append(f"large ellipsoid residual {100 * residual:.1f} % of the field norm: "
                     f"magnetic disturbance during calibration?")
    if conditioning < _WARN_CONDITIONING:
        notes.append(f"ellipsoid poorly determined (conditioning {conditioning:.2g}, a full "
                     f"figure-eight gives ≈ 0.3): hard/soft iron may be off by several %")
    if float(np.max(b_sd)) > 0.01 * radius:
        notes.append(f"hard iron uncertain: SD up to {float(np.max(b_sd)):.3g} "
                     f"({100 * float(np.max(b_sd)) / radius:.1f} % of the field norm)")
    for note in notes:
        warnings.warn(note, CalibrationWarning, stacklevel=2)
    return EllipsoidFit(
        hard_iron=np.asarray(b, dtype=np.float64), soft_iron=np.asarray(w, dtype=np.float64),
        field_norm=radius, residual=residual, coverage=coverage, isotropy=isotropy,
        hard_iron_sd=np.asarray(b_sd, dtype=np.float64), conditioning=conditioning,
        n_samples=int(mi.shape[0]),
        n_rejected=n_rejected, warnings=tuple(notes),
    )


def estimate_dip(
    mag_calibrated: ArrayLike, acc_m_s2: ArrayLike, *, valid: ArrayLike | None = None
) -> tuple[float, float, int] | None:
    """Dip (deg, field below the horizontal positive), its robust spread (deg), samples used.

    Per sample ``dip = asin(−ĥ·û)`` with ``û`` the accelerometer's *up*; the median resists the
    odd sample with linear acceleration. Only pass samples at rest (``valid``): during motion
    the accelerometer is not gravity. None when no valid pair remains.
    """
    h = as_vectors(mag_calibrated, "mag_calibrated")
    a = as_vectors(acc_m_s2, "acc_m_s2", h.shape[0])
    ok = np.all(np.isfinite(h), axis=1) & np.all(np.isfinite(a), axis=1)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    hn = np.linalg.norm(h[ok], axis=1)
    an = np.linalg.norm(a[ok], axis=1)
    good = (hn > 0) & (an > 0)
    if not np.any(good):
        return None
    hu = h[ok][good] / hn[good, None]
    au = a[ok][good] / an[good, None]
    dip = np.degrees(np.arcsin(np.clip(-np.sum(hu * au, axis=1), -1.0, 1.0)))
    med = float(np.median(dip))
    spread = float(1.4826 * np.median(np.abs(dip - med)))
    return med, spread, int(dip.size)


# ----------------------------------------------------------------------------------------------
# calibration record
# ----------------------------------------------------------------------------------------------


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


def _readonly(a: ArrayLike, shape: tuple[int, ...], name: str) -> FloatArray:
    arr = np.array(a, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class CalibrationRecord:
    """A module's calibration, as stored and applied: ``mag_cal = soft_iron @ (mag − hard_iron)``.

    ``field_norm`` is in the magnetometer's units (after ``soft_iron``, which has det 1);
    ``residual`` is the relative RMS ellipsoid misfit; ``None`` = unknown (identity record).
    Arrays are read-only; compare records through :meth:`to_dict`.
    """

    module: str
    created: str
    gyro_offset_rad_s: FloatArray | None
    hard_iron: FloatArray
    soft_iron: FloatArray
    field_norm: float | None
    dip_deg: float | None
    residual: float | None
    n_samples: int
    source: str = ""
    method: str = "ellipsoid-lsq"
    coverage: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.gyro_offset_rad_s is not None:
            set_(self, "gyro_offset_rad_s",
                 _readonly(self.gyro_offset_rad_s, (3,), "gyro_offset_rad_s"))
        set_(self, "hard_iron", _readonly(self.hard_iron, (3,), "hard_iron"))
        set_(self, "soft_iron", _readonly(self.soft_iron, (3, 3), "soft_iron"))
        for name in ("field_norm", "dip_deg", "residual", "coverage"):
            v = getattr(self, name)
            if v is not None:
                set_(self, name, float(v))
        set_(self, "n_samples", int(self.n_samples))

    @classmethod
    def identity(cls, module: str, *, source: str = "uncalibrated") -> CalibrationRecord:
        """No correction: for modules without a calibration (field checks are then skipped)."""
        return cls(module=module, created=_utc_now(), gyro_offset_rad_s=None,
                   hard_iron=np.zeros(3), soft_iron=np.eye(3), field_norm=None, dip_deg=None,
                   residual=None, n_samples=0, source=source, method="identity")

    def apply_mag(self, mag: ArrayLike) -> FloatArray:
        """Calibrated magnetometer samples, any leading shape ``(..., 3)``."""
        m = np.asarray(mag, dtype=np.float64)
        return np.asarray((m - self.hard_iron) @ self.soft_iron.T, dtype=np.float64)

    def apply_gyro(self, gyr_rad_s: ArrayLike) -> FloatArray:
        """Gyro rates with the offset removed (unchanged when no offset was measured)."""
        g = np.asarray(gyr_rad_s, dtype=np.float64)
        return g if self.gyro_offset_rad_s is None else g - self.gyro_offset_rad_s

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (plain floats and lists)."""
        def opt(v: FloatArray | None) -> list[Any] | None:
            return None if v is None else v.tolist()

        return {
            "version": 1,
            "module": self.module,
            "created": self.created,
            "gyro_offset_rad_s": opt(self.gyro_offset_rad_s),
            "hard_iron": self.hard_iron.tolist(),
            "soft_iron": self.soft_iron.tolist(),
            "field_norm": self.field_norm,
            "dip_deg": self.dip_deg,
            "residual": self.residual,
            "n_samples": self.n_samples,
            "source": self.source,
            "method": self.method,
            "coverage": self.coverage,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, plausible: bool = True) -> CalibrationRecord:
        """Inverse of :meth:`to_dict`; unknown keys are ignored, optional ones may be absent.

        With ``plausible`` (the default: records come from outside, from an API or a
        database) a record :func:`plausibility_problems` objects to is a ``ValueError`` naming
        every problem — a nonsense record stored once would fail every later analysis."""
        if plausible and (problems := plausibility_problems(d)):
            of = f" of {d['module']}" if isinstance(d.get("module"), str) else ""
            raise ValueError(f"implausible calibration{of}: " + "; ".join(problems))
        return cls(
            module=str(d["module"]),
            created=str(d["created"]),
            gyro_offset_rad_s=d.get("gyro_offset_rad_s"),
            hard_iron=d["hard_iron"],
            soft_iron=d["soft_iron"],
            field_norm=d.get("field_norm"),
            dip_deg=d.get("dip_deg"),
            residual=d.get("residual"),
            n_samples=int(d.get("n_samples", 0)),
            source=str(d.get("source", "")),
            method=str(d.get("method", "ellipsoid-lsq")),
            coverage=d.get("coverage"),
        )


def check_field(
    record: CalibrationRecord,
    mag: ArrayLike,
    acc: ArrayLike | None = None,
    still: tuple[int, int] | None = None,
    *,
    norm_tolerance: float = FIELD_NORM_TOLERANCE,
    dip_tolerance_deg: float = DIP_TOLERANCE_DEG,
    mag_valid: ArrayLike | None = None,
    acc_valid: ArrayLike | None = None,
) -> list[str]:
    """Warnings when a later recording's field (over ``still``, default all samples) does not
    match the calibration: calibrated norm off by more than ``norm_tolerance`` (relative,
    default 10 %) or dip off by more than ``dip_tolerance_deg`` (default 5°, needs ``acc`` at
    rest). Either means a disturbed or different magnetic environment: heading from this
    magnetometer is suspect. Empty list = consistent.
    """
    m = as_vectors(mag, "mag")
    lo, hi = still if still is not None else (0, m.shape[0])
    mv = valid_mask(m, mag_valid, "mag_valid")[lo:hi]
    mc = record.apply_mag(m[lo:hi])
    out: list[str] = []
    if not np.any(mv):
        return [f"{record.module}: no valid magnetometer samples to check the field"]
    if record.field_norm is not None:
        norm = float(np.median(np.linalg.norm(mc[mv], axis=1)))
        rel = norm / record.field_norm - 1.0
        if abs(rel) > norm_tolerance:
            out.append(f"{record.module}: field norm {norm:.4g} differs by {100 * rel:+.1f} % "
                       f"from the calibration's {record.field_norm:.4g} "
                       f"(tolerance ±{100 * norm_tolerance:.0f} %): magnetic disturbance")
    if record.dip_deg is not None and acc is not None:
        a = as_vectors(acc, "acc", m.shape[0])
        av = valid_mask(a, acc_valid, "acc_valid")[lo:hi]
        both = mv & av
        if not np.any(both):
            out.append(f"{record.module}: no valid accel+mag pairs to check the dip")
        else:
            h = mc[both].mean(axis=0)
            up = a[lo:hi][both].mean(axis=0)
            dip = float(np.degrees(np.arcsin(np.clip(
                -h @ up / (np.linalg.norm(h) * np.linalg.norm(up)), -1.0, 1.0))))
            if abs(dip - record.dip_deg) > dip_tolerance_deg:
                out.append(f"{record.module}: dip {dip:.1f}° differs from the calibration's "
                           f"{record.dip_deg:.1f}° by more than {dip_tolerance_deg:g}°: "
                           f"magnetic disturbance")
    return out


def calibrate_module(
    gyr: ArrayLike,
    acc: ArrayLike,
    mag: ArrayLike,
    time_s: ArrayLike,
    module: str = "M?",
    *,
    gyr_valid: ArrayLike | None = None,
    acc_valid: ArrayLike | None = None,
    mag_valid: ArrayLike | None = None,
    source: str = "",
    created: str | None = None,
    **still_kwargs: Any,
) -> CalibrationRecord:
    """Calibration from a figure-eight recording that starts with the module lying still.

    Gyro offset from the initial rest (None, with a warning, if the recording does not start
    still); hard/soft iron by :func:`fit_ellipsoid` on the valid (non-stale) magnetometer
    samples; dip from the magnetometer and accelerometer over all rests ≥ 0.5 s — the only
    samples where the accelerometer is known to read gravity alone. ``still_kwargs`` go to
    :func:`detect_still`.
    """
    t = np.asarray(time_s, dtype=np.float64)
    g = as_vectors(gyr, "gyr", t.size)
    a = as_vectors(acc, "acc", t.size)
    m = as_vectors(mag, "mag", t.size)
    init = initial_still_period(g, a, t, gyr_valid=gyr_valid, acc_valid=acc_valid,
                                **still_kwargs)
    offset: FloatArray | None = None
    if init is None:
        warnings.warn(f"{module}: recording does not start with a still period; no gyro offset",
                      CalibrationWarning, stacklevel=2)
    else:
        offset = gyro_offset(g, init, valid=gyr_valid)
    fit = fit_ellipsoid(m, valid=mag_valid)
    kw = {k: v for k, v in still_kwargs.items() if k not in ("min_duration_s", "max_start_s")}
    sel = np.zeros(t.size, dtype=bool)
    for lo, hi in detect_still(g, a, t, gyr_valid=gyr_valid, acc_valid=acc_valid,
                               min_duration_s=0.5, **kw):
        sel[lo:hi] = True
    sel &= valid_mask(m, mag_valid, "mag_valid") & valid_mask(a, acc_valid, "acc_valid")
    dip = estimate_dip(fit.apply(m), a, valid=sel) if np.any(sel) else None
    if dip is None:
        warnings.warn(f"{module}: no rest with valid accel and mag samples; dip unknown",
                      CalibrationWarning, stacklevel=2)
    return CalibrationRecord(
        module=module, created=created or _utc_now(), gyro_offset_rad_s=offset,
        hard_iron=fit.hard_iron, soft_iron=fit.soft_iron, field_norm=fit.field_norm,
        dip_deg=None if dip is None else dip[0], residual=fit.residual,
        n_samples=fit.n_samples, source=source, method="ellipsoid-lsq", coverage=fit.coverage,
    )
