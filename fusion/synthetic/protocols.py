"""The protocols of paper section 2.4 (and two helpers for the rest of the project).

- :func:`walk`: upright still start, ten steps starting with the right foot, the alignment
  step, still end;
- :func:`walk_with_turn_and_pause`: two such walks separated by a turn on the spot and a
  standing pause;
- :func:`figure_eight`: one module turned by hand to calibrate its magnetometer.

The gait protocols take the failure modes the real recordings showed, each off by default
(the default sessions are bit-identical to those without the options):

- ``mag_disturbance`` (:class:`MagDisturbance`): a local field at one module for a while;
- ``mag_rotation`` (:class:`MagRotation`): one module's magnetometer sees the earth field
  turned about the vertical by a constant, all recording long;
- ``soft_tissue`` (:class:`SoftTissue`): limb modules roll on their segments (soft-tissue
  artefact), which spoils a hinge's gyro-based axis identification;
- ``fidget`` (:class:`Fidget`): one module moves during the initial stand, so no common
  initial still period exists;
- ``capture_start_s``: the capture starts that long into the protocol (e.g. while walking),
  so the initial stand is short or absent and only later stands are still.

All motions are analytic functions of time, so the same motion is sampled at any
``rate_hz`` (orientations at common times are bit-identical); only noise realisations
depend on the rate. Seeding: see :mod:`fusion.synthetic.seeding`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Final, Literal

import numpy as np
from numpy.typing import NDArray

from fusion.conventions import MODULE_SEGMENTS, SEGMENT_MODULES, SEGMENTS
from fusion.recording import ModuleSignals, Recording, SensorConfig
from fusion.rotations import FloatArray, quat_conjugate, quat_multiply, rotate
from fusion.synthetic.body import (
    BodyDims,
    BodyModel,
    GaitBout,
    Turn,
    body_frame_quat,
    walking_direction,
)
from fusion.synthetic.disturbance import MagDisturbance, MagRotation
from fusion.synthetic.fidget import Fidget
from fusion.synthetic.handheld import FigureEightMotion
from fusion.synthetic.mounting import Mount, mount_for
from fusion.synthetic.reference import dmp_reference
from fusion.synthetic.results import GaitEvents, SyntheticFigureEight, SyntheticWalk, Truth
from fusion.synthetic.sampling import PoseFn, orientation_increments, sample_motion
from fusion.synthetic.seeding import Stream, rng_for
from fusion.synthetic.soft_tissue import SoftTissue

if TYPE_CHECKING:
    from fusion.calibration import CalibrationRecord
from fusion.synthetic.sensors import (
    ACCEL_RANGE_G,
    GYRO_RANGE_DPS,
    MAG_RANGE_GAUSS,
    ModuleHardware,
    SensorProfile,
    draw_hardware,
    get_profile,
    magnetometer_schedule,
    measure_imu,
    measure_mag,
)

__all__ = ["earth_field_enu", "figure_eight", "suit_calibrations", "walk",
           "walk_with_turn_and_pause"]

GyroOutput = Literal["rate", "increment"]

DEFAULT_FIELD_UT: Final = 48.0
DEFAULT_DIP_DEG: Final = 55.0


def earth_field_enu(field_ut: float = DEFAULT_FIELD_UT,
                    dip_deg: float = DEFAULT_DIP_DEG) -> FloatArray:
    """ENU geomagnetic field ``B·[0, cos I, −sin I]`` (north along +y, dipping down)."""
    inc = np.deg2rad(dip_deg)
    return field_ut * np.array([0.0, np.cos(inc), -np.sin(inc)])


@dataclass(frozen=True)
class _Subject:
    heading_deg: float
    cadence_spm: float


def _subject(seed: int, heading_deg: float | None, cadence_spm: float | None) -> _Subject:
    """Seeded subject choices; both are always drawn so one never shifts the other."""
    rng = rng_for(seed, Stream.SUBJECT)
    heading = float(rng.uniform(0.0, 360.0))
    cadence = float(rng.uniform(105.0, 110.0))
    return _Subject(heading if heading_deg is None else float(heading_deg),
                    cadence if cadence_spm is None else float(cadence_spm))


def _time_grid(duration_s: float, rate_hz: float) -> FloatArray:
    n = int(np.floor(duration_s * rate_hz + 1e-9)) + 1
    return np.arange(n) / rate_hz


@dataclass(frozen=True)
class _Channels:
    signals: dict[str, ModuleSignals]
    truth: dict[str, dict[str, FloatArray]]
    counts: dict[str, dict[str, NDArray[np.int16]]]


def _measure(seed: int, prof: SensorProfile, rate_hz: float, t_out: FloatArray,
             poses: PoseFn, segments: tuple[str, ...], hws: dict[str, ModuleHardware],
             field: FloatArray, gyro_output: GyroOutput,
             disturbance: MagDisturbance | None = None,
             mag_rotation: MagRotation | None = None) -> _Channels:
    """Sample the motion (on the ADC grid when the profile has one) and run every module's
    sensors over it; the truth is kept at the output times. A (resolved) ``disturbance`` adds
    its local field to one module's magnetometer only, a ``mag_rotation`` turns the earth
    field that one module sees; the truth keeps the earth field."""
    if gyro_output == "increment" and (prof.dlpf_hz is not None or prof.quantise):
        raise ValueError("orientation increments are offered for unfiltered, unquantised "
                         "profiles only (the MPU-6050 outputs rates)")
    m = 1 if prof.adc_rate_hz is None else max(1, int(np.ceil(prof.adc_rate_hz / rate_hz - 1e-9)))
    fs = m * rate_hz
    if m > 1:
        sub = (m - 1 - np.arange(m)) / fs
        t_int = (t_out[:, None] - sub[None, :]).ravel()
    else:
        t_int = t_out
    motion = sample_motion(poses, t_int)

    schedules = {s: magnetometer_schedule(t_out, prof.mag_rate_hz, hws[s].mag_phase)
                 for s in segments}
    q_meas: dict[str, FloatArray] = {}
    if prof.mag_rate_hz is not None:  # the orientation at each module's own conversion times
        t_all = np.concatenate([schedules[s][0] for s in segments])
        at_meas = poses(t_all)
        split = np.cumsum([schedules[s][0].size for s in segments])[:-1]
        q_meas = {s: np.split(at_meas[s][0], split)[i] for i, s in enumerate(segments)}
    lagged = poses(t_out - prof.ref_lag_s) if prof.ref_lag_s > 0.0 else None
    before = poses(t_out[:1] - 1.0 / rate_hz) if gyro_output == "increment" else None

    signals: dict[str, ModuleSignals] = {}
    truth: dict[str, dict[str, FloatArray]] = {}
    counts: dict[str, dict[str, NDArray[np.int16]]] = {}
    for seg in segments:
        hwc = hws[seg].applied(prof)
        mod = SEGMENT_MODULES[seg]
        noise = rng_for(seed, Stream.NOISE, mod)
        mo = motion[seg]
        imu = measure_imu(mo.gyr_rad_s, mo.acc_m_s2, hwc, prof, noise, fs, m)
        sl = slice(m - 1, None, m)
        q, omega = mo.quat[sl], mo.gyr_rad_s[sl]
        b_sensor = rotate(quat_conjugate(q), field)
        _, idx, fresh = schedules[seg]
        b_meas = rotate(quat_conjugate(q_meas[seg]), field) if q_meas else b_sensor
        if mag_rotation is not None and mag_rotation.module == mod:
            b_meas = rotate(quat_conjugate(q_meas[seg] if q_meas else q),
                            mag_rotation.turned_field(field))
        if disturbance is not None and disturbance.module == mod:
            local = disturbance.local_field_ut(schedules[seg][0])  # at the conversion times
            if disturbance.frame == "earth":
                local = rotate(quat_conjugate(q_meas[seg] if q_meas else q), local)
            b_meas = b_meas + local
        mag = measure_mag(b_meas, idx, fresh, hwc, prof, noise)
        q_lag = q if lagged is None else lagged[seg][0]
        ref = dmp_reference(q_lag, t_out, hwc, prof, rng_for(seed, Stream.REFERENCE, mod))
        gyro_kw: dict[str, FloatArray] = {}
        if gyro_output == "increment":
            assert before is not None
            inc = orientation_increments(q, before[seg][0][0])
            gyro_kw["gyr_increment_rad"] = inc + (imu.gyr_rad_s - omega) / rate_hz
        else:
            gyro_kw["gyr_rad_s"] = imu.gyr_rad_s
        signals[seg] = ModuleSignals(
            module=mod, segment=seg, time_s=t_out, acc_m_s2=imu.acc_m_s2, mag=mag.mag_ut,
            ref_quat=ref, gyr_valid=imu.gyr_valid, acc_valid=imu.acc_valid,
            mag_valid=mag.mag_valid, ref_valid=np.ones(t_out.size, dtype=bool), **gyro_kw)
        truth[seg] = {"quat": q, "gyr": omega, "acc": mo.acc_m_s2[sl],
                      "pos": mo.position_m[sl], "mag": b_sensor}
        if prof.quantise:
            assert imu.gyro_counts is not None and imu.accel_counts is not None
            assert mag.counts is not None
            counts[seg] = {"gyro": imu.gyro_counts, "accel": imu.accel_counts,
                           "mag": mag.counts}
    return _Channels(signals, truth, counts)


def _config(prof: SensorProfile, rate_hz: float) -> SensorConfig:
    return SensorConfig(gyro_range_dps=GYRO_RANGE_DPS, accel_range_g=ACCEL_RANGE_G,
                        mag_range_gauss=MAG_RANGE_GAUSS, dlpf_hz=prof.dlpf_hz,
                        sample_rate_hz=rate_hz,
                        mag_rate_hz=prof.mag_rate_hz if prof.mag_rate_hz else rate_hz,
                        mag_unit="µT", reference_name="DMP", reference_has_magnetometer=False)


def _truth(t_out: FloatArray, ch: _Channels, hws: dict[str, ModuleHardware],
           prof: SensorProfile, field: FloatArray, *, segment_quat: dict[str, FloatArray],
           mounts: dict[str, Mount], joints: dict[str, FloatArray], heading_deg: float,
           walking: bool) -> Truth:
    applied = {s: hws[s].applied(prof) for s in ch.truth}
    heading = np.deg2rad(heading_deg)
    return Truth(
        time_s=t_out,
        sensor_quat={s: v["quat"] for s, v in ch.truth.items()},
        segment_quat=segment_quat,
        mount_quat={s: m.quat for s, m in mounts.items()},
        joint_angles_deg=joints,
        gyr_rad_s={s: v["gyr"] for s, v in ch.truth.items()},
        acc_m_s2={s: v["acc"] for s, v in ch.truth.items()},
        mag_ut={s: v["mag"] for s, v in ch.truth.items()},
        site_position_m={s: v["pos"] for s, v in ch.truth.items()},
        gyro_bias_rad_s={s: h.gyro_bias_rad_s for s, h in applied.items()},
        hard_iron_ut={s: h.hard_iron_ut for s, h in applied.items()},
        soft_iron={s: h.soft_iron for s, h in applied.items()},
        ref_heading_offset_rad={s: h.ref_heading_offset_rad for s, h in applied.items()},
        ref_yaw_drift_rad_s={s: h.ref_yaw_drift_rad_s for s, h in applied.items()},
        ref_lag_s=prof.ref_lag_s,
        earth_field_ut=field,
        walking_direction=walking_direction(heading) if walking else None,
        body_quat=body_frame_quat(heading) if walking else None,
        heading_deg=heading_deg,
    )


@dataclass(frozen=True)
class _FailureModes:
    """The protocols' failure-mode options, passed through as one (all off by default)."""

    mag_disturbance: MagDisturbance | None = None
    mag_rotation: MagRotation | None = None
    soft_tissue: SoftTissue | None = None
    fidget: Fidget | None = None


def _check_module(name: str, module: str) -> None:
    if module not in MODULE_SEGMENTS:
        raise ValueError(f"{name}.module must be one of {sorted(MODULE_SEGMENTS)}")


def _sensor_motions(seed: int, model: BodyModel, soft: SoftTissue | None,
                    fidget: Fidget | None) -> dict[str, Callable[[FloatArray], FloatArray]]:
    """Per segment whose module moves on it: times → its rotation on the segment (segment
    axes, quaternions); the soft-tissue artefact first, then the fidget."""
    parts: dict[str, list[Callable[[FloatArray], FloatArray]]] = {}
    if soft is not None:
        for mod in soft.modules:
            def soft_rot(t: FloatArray, mod: str = mod) -> FloatArray:
                return soft.rotation(seed, mod, model, t)
            parts.setdefault(MODULE_SEGMENTS[mod], []).append(soft_rot)
    if fidget is not None:
        parts.setdefault(MODULE_SEGMENTS[fidget.module], []).append(fidget.rotation)

    def combined(fns: list[Callable[[FloatArray], FloatArray]]
                 ) -> Callable[[FloatArray], FloatArray]:
        def rot(t: FloatArray) -> FloatArray:
            q = fns[0](t)
            for fn in fns[1:]:
                q = quat_multiply(q, fn(t))
            return q
        return rot

    return {seg: combined(fns) for seg, fns in parts.items()}


def _after_capture_start(x: FloatArray) -> FloatArray:
    """The event times a capture holds (it starts at t = 0)."""
    return np.asarray(x[x >= 0.0], dtype=np.float64)


def _clip_phases(phases: tuple[tuple[str, float, float], ...]
                 ) -> tuple[tuple[str, float, float], ...]:
    """Phases as the capture sees them: those ended before it started dropped, the first
    one clipped to t = 0 (the identity when the capture starts with the protocol)."""
    return tuple((label, max(0.0, a), b) for label, a, b in phases if b > 0.0)


def _gait_session(protocol: str, seed: int, profile: str | SensorProfile, rate_hz: float,
                  model: BodyModel, duration_s: float, phases: tuple[tuple[str, float, float], ...],
                  field: FloatArray, gyro_output: GyroOutput,
                  metadata: dict[str, object],
                  modes: _FailureModes = _FailureModes()) -> SyntheticWalk:
    prof = get_profile(profile)
    disturbance = None
    if modes.mag_disturbance is not None:
        _check_module("mag_disturbance", modes.mag_disturbance.module)
        disturbance = modes.mag_disturbance.resolved(seed, model.bouts[0].t_start_s,
                                                     model.bouts[-1].t_end_s)
    if modes.mag_rotation is not None:
        _check_module("mag_rotation", modes.mag_rotation.module)
    fidget = None
    if modes.fidget is not None:
        if model.bouts[0].t_start_s <= 0.0:
            raise ValueError("a fidget needs an initial stand (the capture starts walking)")
        fidget = modes.fidget.resolved(seed, model.bouts[0].t_start_s)
    motions = _sensor_motions(seed, model, modes.soft_tissue, fidget)
    hws = {s: draw_hardware(seed, SEGMENT_MODULES[s]) for s in SEGMENTS}
    mounts = {s: mount_for(s, model.dims, hws[s].mount_misalignment) for s in SEGMENTS}

    def poses(t: FloatArray) -> dict[str, tuple[FloatArray, FloatArray]]:
        st = model.evaluate(t)
        out = {}
        for seg in SEGMENTS:
            q_seg, mnt = st.segment_quat[seg], mounts[seg]
            if seg in motions:  # the module turns on its segment about the segment's origin
                q_on = motions[seg](t)
                out[seg] = (quat_multiply(quat_multiply(q_seg, q_on), mnt.quat),
                            st.segment_origin_m[seg] + rotate(q_seg, rotate(q_on, mnt.site_m)))
                continue
            out[seg] = (quat_multiply(q_seg, mnt.quat),
                        st.segment_origin_m[seg] + rotate(q_seg, mnt.site_m))
        return out

    t_out = _time_grid(duration_s, rate_hz)
    ch = _measure(seed, prof, rate_hz, t_out, poses, SEGMENTS, hws, field, gyro_output,
                  disturbance, modes.mag_rotation)
    state = model.evaluate(t_out)
    heading_deg = float(np.rad2deg(model.heading_rad))
    truth = _truth(t_out, ch, hws, prof, field, segment_quat=state.segment_quat,
                   mounts=mounts, joints=state.joint_angles_deg, heading_deg=heading_deg,
                   walking=True)
    if motions:
        truth = replace(truth, sensor_motion_quat={seg: fn(t_out) for seg, fn in motions.items()})
    hs: dict[str, list[FloatArray]] = {"left": [], "right": []}
    to: dict[str, list[FloatArray]] = {"left": [], "right": []}
    for bout in model.bouts:
        ev = bout.events()
        for side in hs:
            hs[side].append(ev["heel_strike"][side])
            to[side].append(ev["toe_off"][side])
    events = GaitEvents(
        still_end_s=max(0.0, model.bouts[0].t_start_s), walk_end_s=model.bouts[-1].t_end_s,
        heel_strikes_s={k: _after_capture_start(np.concatenate(v)) for k, v in hs.items()},
        toe_offs_s={k: _after_capture_start(np.concatenate(v)) for k, v in to.items()},
        alignment_s=_after_capture_start(np.array([b.t_end_s for b in model.bouts])),
        phases=_clip_phases(phases))
    meta = {"seed": int(seed), "profile": prof.name, "protocol": protocol,
            "rate_hz": float(rate_hz), "gyro_output": gyro_output, **metadata}
    if disturbance is not None:
        meta["mag_disturbance"] = disturbance.to_dict()
    if modes.mag_rotation is not None:
        meta["mag_rotation"] = modes.mag_rotation.to_dict()
    if modes.soft_tissue is not None:
        meta["soft_tissue"] = modes.soft_tissue.to_dict()
    if fidget is not None:
        meta["fidget"] = fidget.to_dict()
    rec = Recording(modules=ch.signals, config=_config(prof, rate_hz),
                    source=f"synthetic:{protocol}:{prof.name}", metadata=meta)
    return SyntheticWalk(recording=rec, truth=truth, events=events, raw_counts=ch.counts,
                         mag_disturbance=disturbance, mag_rotation=modes.mag_rotation,
                         soft_tissue=modes.soft_tissue, fidget=fidget)


def _capture_start(capture_start_s: float) -> float:
    if not (np.isfinite(capture_start_s) and capture_start_s >= 0.0):
        raise ValueError("capture_start_s must be finite and ≥ 0")
    return float(capture_start_s)




def walk(seed: int = 0, profile: str | SensorProfile = "clean", *, rate_hz: float = 200.0,
         n_steps: int = 10, still_s: float = 3.0, end_still_s: float | None = None,
         speed_m_s: float = 1.2, height_m: float = 1.75, heading_deg: float | None = None,
         cadence_spm: float | None = None, first_side: str = "right",
         field_ut: float = DEFAULT_FIELD_UT, dip_deg: float = DEFAULT_DIP_DEG,
         gyro_output: GyroOutput = "rate",
         mag_disturbance: MagDisturbance | None = None,
         mag_rotation: MagRotation | None = None,
         soft_tissue: SoftTissue | None = None,
         fidget: Fidget | None = None,
         capture_start_s: float = 0.0) -> SyntheticWalk:
    """Paper 2.4: still upright start, ``n_steps`` steps from ``first_side``, alignment, still.

    ``heading_deg`` (compass, clockwise from magnetic north) and ``cadence_spm`` (steps/min,
    105–110) are seeded unless given. ``gyro_output="increment"`` gives exact orientation
    increments instead of rates (ideal / clean only).

    Failure modes, all off by default (see the module doc): ``mag_disturbance`` adds a
    local field to one module's magnetometer (default interval: the walking phase; the
    session's ``mag_disturbance`` holds it resolved); ``mag_rotation`` turns the earth field
    one module's magnetometer sees about the vertical by a constant, all recording long
    (:class:`MagRotation`); ``soft_tissue`` rolls limb modules on their segments
    (:class:`SoftTissue`); ``fidget`` moves one module during the initial stand
    (:class:`Fidget`; the session holds it resolved); ``capture_start_s`` (s, default 0)
    starts the capture that long into the protocol — times, events and phases count from
    the capture's start and what came before is not recorded (``still_s + 1.0``: it starts
    while walking, so the initial stand is absent and only later ones are still).
    """
    subj = _subject(seed, heading_deg, cadence_spm)
    cycle = 120.0 / subj.cadence_spm
    start = _capture_start(capture_start_s)
    bout = GaitBout(t_start_s=still_s - start, cycle_s=cycle, n_steps=n_steps,
                    speed_m_s=speed_m_s, first_side=first_side)
    model = BodyModel(BodyDims.from_height(height_m), np.deg2rad(subj.heading_deg), (bout,))
    end = bout.t_end_s + (still_s if end_still_s is None else end_still_s)
    phases = (("still", 0.0, bout.t_start_s), ("walk", bout.t_start_s, bout.t_end_s),
              ("still", bout.t_end_s, end))
    meta: dict[str, object] = {"n_steps": n_steps, "speed_m_s": speed_m_s,
                               "height_m": height_m, "heading_deg": subj.heading_deg,
                               "cadence_spm": subj.cadence_spm, "first_side": first_side,
                               "field_ut": field_ut, "dip_deg": dip_deg}
    if start > 0.0:
        meta["capture_start_s"] = start
    return _gait_session("walk", seed, profile, rate_hz, model, end, phases,
                         earth_field_enu(field_ut, dip_deg), gyro_output, meta,
                         _FailureModes(mag_disturbance, mag_rotation, soft_tissue, fidget))


def walk_with_turn_and_pause(seed: int = 0, profile: str | SensorProfile = "clean", *,
                             rate_hz: float = 200.0, steps_per_bout: int = 6,
                             turn_deg: float = 180.0, turn_s: float = 2.0, pause_s: float = 3.0,
                             still_s: float = 3.0, speed_m_s: float = 1.2,
                             height_m: float = 1.75, heading_deg: float | None = None,
                             cadence_spm: float | None = None,
                             field_ut: float = DEFAULT_FIELD_UT,
                             dip_deg: float = DEFAULT_DIP_DEG,
                             gyro_output: GyroOutput = "rate",
                             mag_disturbance: MagDisturbance | None = None,
                             mag_rotation: MagRotation | None = None,
                             soft_tissue: SoftTissue | None = None,
                             fidget: Fidget | None = None,
                             capture_start_s: float = 0.0) -> SyntheticWalk:
    """Still, walk ``steps_per_bout`` steps, turn on the spot by ``turn_deg`` (compass, + =
    to the right) over ``turn_s``, stand still ``pause_s``, walk on, still end.

    The turn rotates the standing body about the vertical through the pelvis (no stepping),
    so it exercises heading tracking while the accelerometer stays nearly still.
    ``mag_disturbance``'s default interval is first to last motion. With
    ``capture_start_s > still_s`` the capture starts while walking and the pause is the
    first upright still window. The other options are as in :func:`walk`.
    """
    subj = _subject(seed, heading_deg, cadence_spm)
    cycle = 120.0 / subj.cadence_spm
    start = _capture_start(capture_start_s)
    b1 = GaitBout(t_start_s=still_s - start, cycle_s=cycle, n_steps=steps_per_bout,
                  speed_m_s=speed_m_s)
    turn = Turn(t_start_s=b1.t_end_s, duration_s=turn_s, angle_deg=turn_deg)
    b2 = GaitBout(t_start_s=turn.t_end_s + pause_s, cycle_s=cycle, n_steps=steps_per_bout,
                  speed_m_s=speed_m_s)
    model = BodyModel(BodyDims.from_height(height_m), np.deg2rad(subj.heading_deg), (b1, b2),
                      (turn,))
    end = b2.t_end_s + still_s
    phases = (("still", 0.0, b1.t_start_s), ("walk", b1.t_start_s, b1.t_end_s),
              ("turn", turn.t_start_s, turn.t_end_s), ("pause", turn.t_end_s, b2.t_start_s),
              ("walk", b2.t_start_s, b2.t_end_s), ("still", b2.t_end_s, end))
    meta: dict[str, object] = {"steps_per_bout": steps_per_bout, "turn_deg": turn_deg,
                               "pause_s": pause_s, "speed_m_s": speed_m_s,
                               "height_m": height_m, "heading_deg": subj.heading_deg,
                               "cadence_spm": subj.cadence_spm, "field_ut": field_ut,
                               "dip_deg": dip_deg}
    if start > 0.0:
        meta["capture_start_s"] = start
    return _gait_session("turn_and_pause", seed, profile, rate_hz, model, end, phases,
                         earth_field_enu(field_ut, dip_deg), gyro_output, meta,
                         _FailureModes(mag_disturbance, mag_rotation, soft_tissue, fidget))


def figure_eight(seed: int = 0, module: str = "M1", profile: str | SensorProfile = "clean", *,
                 rate_hz: float = 200.0, duration_s: float = 30.0, still_s: float = 2.5,
                 heading_deg: float | None = None, field_ut: float = DEFAULT_FIELD_UT,
                 dip_deg: float = DEFAULT_DIP_DEG,
                 gyro_output: GyroOutput = "rate") -> SyntheticFigureEight:
    """One module (same hardware as in ``walk(seed)``) turned through a figure-eight.

    Still for ``still_s`` at both ends; the recording holds that single module, keyed by its
    segment in :data:`fusion.conventions.MODULE_SEGMENTS`.
    """
    if module not in MODULE_SEGMENTS:
        raise ValueError(f"module must be one of {sorted(MODULE_SEGMENTS)}")
    if duration_s < 2.0 * still_s + 5.0:
        raise ValueError("duration_s too short for the still periods and a figure-eight")
    prof = get_profile(profile)
    seg = MODULE_SEGMENTS[module]
    subj = _subject(seed, heading_deg, None)
    motion = FigureEightMotion(t_start_s=still_s, t_end_s=duration_s - still_s,
                               heading_rad=float(np.deg2rad(subj.heading_deg)))

    def poses(t: FloatArray) -> dict[str, tuple[FloatArray, FloatArray]]:
        return {seg: motion.pose(t)}

    hws = {seg: draw_hardware(seed, module)}
    field = earth_field_enu(field_ut, dip_deg)
    t_out = _time_grid(duration_s, rate_hz)
    ch = _measure(seed, prof, rate_hz, t_out, poses, (seg,), hws, field, gyro_output)
    truth = _truth(t_out, ch, hws, prof, field, segment_quat={}, mounts={}, joints={},
                   heading_deg=subj.heading_deg, walking=False)
    phases = (("still", 0.0, motion.t_start_s),
              ("figure_eight", motion.t_start_s, motion.t_end_s),
              ("still", motion.t_end_s, duration_s))
    events = GaitEvents(still_end_s=motion.t_start_s, walk_end_s=motion.t_end_s,
                        heel_strikes_s={"left": np.zeros(0), "right": np.zeros(0)},
                        toe_offs_s={"left": np.zeros(0), "right": np.zeros(0)},
                        alignment_s=np.zeros(0), phases=phases)
    meta = {"seed": int(seed), "profile": prof.name, "protocol": "figure_eight",
            "rate_hz": float(rate_hz), "module": module, "gyro_output": gyro_output,
            "heading_deg": subj.heading_deg, "field_ut": field_ut, "dip_deg": dip_deg}
    rec = Recording(modules=ch.signals, config=_config(prof, rate_hz),
                    source=f"synthetic:figure_eight:{prof.name}", metadata=meta)
    return SyntheticFigureEight(recording=rec, truth=truth, events=events, raw_counts=ch.counts)


def suit_calibrations(seed: int = 0, profile: str | SensorProfile = "clean",
                      modules: tuple[str, ...] = tuple(MODULE_SEGMENTS)
                      ) -> dict[str, CalibrationRecord]:
    """What a clinician does before the walk: a figure-eight with each module, calibrated.

    Same seed → the same modules (hard/soft iron, gyro offset) as ``walk(seed)``.
    """
    from fusion.calibration import calibrate_module

    out: dict[str, CalibrationRecord] = {}
    for module in modules:
        f8 = figure_eight(seed=seed, module=module, profile=profile)
        m = next(iter(f8.recording.modules.values()))
        gyr, acc = m.gyro_rates(), m.specific_force()
        if gyr is None or acc is None or m.mag is None:
            raise ValueError("the figure-eight profile must measure gyro, accel and mag")
        out[module] = calibrate_module(gyr, acc, m.mag, m.time_s, module=module,
                                       gyr_valid=m.gyr_valid, acc_valid=m.acc_valid,
                                       mag_valid=m.mag_valid, source="synthetic figure-eight")
    return out
