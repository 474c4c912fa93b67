"""The live path end to end without a port: device model → wire bytes → decoder → fusion.

The stated tolerance (PROTOCOL.md §1): fusion of the 40 Hz LIVE stream (strapdown increments)
agrees with the 200 Hz full-rate analysis within 0.5° RMS per segment and per joint angle.
"""

from __future__ import annotations

from functools import cache
from itertools import islice

import numpy as np
import pytest

from fusion import analyse_recording, synthetic
from fusion.rotations import geodesic_angle, quat_conjugate, quat_multiply, quat_to_rotvec
from hardware.calibration_capture import CalibrationCapture
from hardware.decoded import frames_to_recording
from hardware.device import default_config, device_frames, device_stream
from hardware.frames import ConfigFrame, DataFrame, FrameType
from hardware.live import LiveFusion
from hardware.protocol import FrameDecoder, encode_frame
from hardware.strapdown import strapdown_increments

LIVE_TOLERANCE_DEG = 0.5


@cache
def walk() -> synthetic.SyntheticWalk:
    return synthetic.walk(seed=0, profile="clean")


@cache
def cals() -> dict:
    return synthetic.suit_calibrations(0, "clean")


@cache
def full_rate():  # type: ignore[no-untyped-def]
    return analyse_recording(walk().recording, calibrations=cals())


def through_the_wire(frames: list) -> list:  # type: ignore[type-arg]
    return FrameDecoder().feed(b"".join(encode_frame(f) for f in frames))


def sample_index(times: np.ndarray) -> np.ndarray:
    return np.searchsorted(np.round(walk().time_s, 6), np.round(times, 6))


def test_strapdown_increments_are_the_true_rotation_between_frames() -> None:
    ideal = synthetic.walk(seed=1, profile="ideal")
    sig = ideal.recording.modules["right_foot"]
    truth = ideal.truth.sensor_quat["right_foot"]
    assert sig.gyr_rad_s is not None and sig.acc_m_s2 is not None
    d_theta, _ = strapdown_increments(sig.gyr_rad_s, sig.acc_m_s2, 0.005, 5)
    ends = truth[4::5][: len(d_theta)]
    true_rv = quat_to_rotvec(quat_multiply(quat_conjugate(ends[:-1]), ends[1:]))
    err = np.degrees(np.linalg.norm(d_theta[1:] - true_rv, axis=1))
    assert err.max() < 0.02  # trapezoid + exact composition at 200 Hz


def test_device_stream_sends_config_every_second_and_wraps_its_counters() -> None:
    cfg = default_config("at")
    frames = list(islice(device_stream(walk().recording, cfg), 70_000))
    configs = [f for f in frames if isinstance(f, ConfigFrame)]
    assert isinstance(frames[0], ConfigFrame) and frames[0].config == cfg
    t_cfg = np.array([c.timestamp_us for c in configs[:20]], dtype=float)
    np.testing.assert_allclose(np.diff(t_cfg), 1e6, atol=cfg.stream_divider * 5000)
    seqs = np.array([f.seq for f in frames])
    assert seqs.max() == 0xFFFF and np.all((np.diff(seqs) % 0x10000) == 1)  # wrapped once
    decoded = through_the_wire(frames[65_000:65_600])
    assert [f.seq for f in decoded] == [f.seq for f in frames[65_000:65_600]]


def test_live_rate_budget_is_respected() -> None:
    for mode, rate in (("at", 40.0), ("api2", 200 / 6)):
        cfg = default_config(mode)
        assert cfg.frame_rate_hz == pytest.approx(rate)
        data = [f for f in islice(device_stream(walk().recording, cfg), 200)]
        size = np.mean([len(encode_frame(f)) for f in data if isinstance(f, DataFrame)])
        assert size == 203  # seven modules
        assert size * rate < 0.72 * 11_520  # within the 70 % budget (AT; API adds headers)


def test_batch_analysis_at_the_live_rate_matches_the_full_rate_one() -> None:
    frames = through_the_wire(list(device_stream(walk().recording, default_config("at"),
                                                 loop=False)))
    rec = frames_to_recording(frames)
    live = analyse_recording(rec, calibrations=cals())
    idx = sample_index(rec.modules["pelvis"].time_s)
    for seg, q in live.sensor_quat.items():
        d = np.degrees(geodesic_angle(q, full_rate().sensor_quat[seg][idx]))
        assert np.sqrt(np.mean(d**2)) < LIVE_TOLERANCE_DEG, seg
    for joint, ang in live.joint_angles_deg.items():
        rms = np.sqrt(np.mean((ang - full_rate().joint_angles_deg[joint][idx]) ** 2, axis=0))
        assert np.all(rms < LIVE_TOLERANCE_DEG), joint


@pytest.mark.parametrize("drop", [False, True])
def test_streaming_fusion_on_decoded_frames_matches_the_full_rate_result(drop: bool) -> None:
    frames = through_the_wire(list(device_stream(walk().recording, default_config("at"),
                                                 loop=False)))
    if drop:  # three lost frames mid-walk, and one more later
        frames = frames[:200] + frames[203:300] + frames[301:]
    fusion = LiveFusion(cals())
    times, quats, angles = [], {}, {}
    for f in frames:
        state = fusion.push([f])
        if state.settled and isinstance(f, DataFrame):
            times.append(state.time_s)
            for seg, q in state.sensor_quat.items():
                quats.setdefault(seg, []).append(q)
            for j, a in state.joint_angles_deg.items():
                angles.setdefault(j, []).append(a)
    assert fusion.alignment is not None  # settled on the upright start
    idx = sample_index(np.array(times))
    rms = {}
    for seg, qs in quats.items():
        d = np.degrees(geodesic_angle(np.array(qs), full_rate().sensor_quat[seg][idx]))
        rms[seg] = float(np.sqrt(np.mean(d**2)))
    if drop:
        # A lost frame's rotation is bridged from its neighbours' rates. That is exact for the
        # slow pelvis and thighs, but 75 ms of a foot's swing at ~300 °/s is not linear: the
        # feet and shanks keep degrees of error that the slow accelerometer correction
        # removes only over tens of seconds (measured: foot 3.4°, shank 1.7° RMS).
        for seg in ("pelvis", "left_thigh", "right_thigh"):
            assert rms[seg] < LIVE_TOLERANCE_DEG, seg
        assert max(rms.values()) < 4.0
        return
    assert max(rms.values()) < LIVE_TOLERANCE_DEG
    assert len(angles) == 6
    for joint, a in angles.items():
        rms = np.sqrt(np.mean((np.array(a) - full_rate().joint_angles_deg[joint][idx]) ** 2,
                              axis=0))
        assert np.all(rms < LIVE_TOLERANCE_DEG), joint


def test_full_rate_recording_round_trips_through_raw_frames() -> None:
    cfg = default_config("at", stream_type=FrameType.RAW)
    frames = through_the_wire(list(device_stream(walk().recording, cfg, loop=False)))
    rec = frames_to_recording(frames)
    src = walk().recording.modules["left_shank"]
    got = rec.modules["left_shank"]
    assert got.n_samples == src.n_samples
    assert src.gyr_rad_s is not None and got.gyr_rad_s is not None
    lsb = np.radians(2000 / 32768)
    assert np.abs(got.gyr_rad_s - src.gyr_rad_s).max() <= 0.5 * lsb + 1e-12
    result = analyse_recording(rec, calibrations=cals())
    d = np.degrees(geodesic_angle(result.sensor_quat["left_shank"],
                                  full_rate().sensor_quat["left_shank"]))
    assert np.sqrt(np.mean(d**2)) < 0.1


def test_paper_ranges_saturate_and_are_flagged() -> None:
    cfg = default_config("at", gyro_range_dps=250, accel_range_g=2)
    frames = device_frames(walk().recording, cfg)
    rec = frames_to_recording([ConfigFrame(0, 0, cfg), *frames])
    shank = rec.modules["right_shank"]
    assert shank.gyr_valid is not None and 0.05 < 1 - shank.gyr_valid.mean() < 0.6
    assert rec.modules["pelvis"].gyr_valid is not None and rec.modules["pelvis"].gyr_valid.all()


def test_calibration_capture_of_a_figure_eight() -> None:
    f8 = synthetic.figure_eight(seed=0, module="M3", profile="clean")
    frames = through_the_wire(list(device_stream(f8.recording, default_config("at"),
                                                 loop=False)))
    capture = CalibrationCapture("M3")
    progress = [capture.push(frames[i:i + 100]) for i in range(0, len(frames), 100)]
    assert not progress[0].enough and progress[-1].enough
    record = capture.finish()
    truth = f8.truth
    seg = next(iter(truth.hard_iron_ut))
    np.testing.assert_allclose(record.hard_iron, truth.hard_iron_ut[seg], atol=0.3)
    assert record.dip_deg == pytest.approx(55.0, abs=0.5)
    assert record.gyro_offset_rad_s is not None
    np.testing.assert_allclose(record.gyro_offset_rad_s, truth.gyro_bias_rad_s[seg],
                               atol=np.radians(0.05))


def test_a_capture_started_mid_walk_aligns_at_the_next_stand() -> None:
    """Connected while the patient walks: orientations at once, joint angles only after the
    next upright rest, which then serves as the initial one would have (offsets, fresh
    starting orientations, alignment) — and the angles are as close to the truth as the
    batch analysis's. Measured (right knee, RMSE vs truth): 0.87 / 0.29 / 0.71° (batch 0.83 /
    0.22 / 0.11°). Keeping the filters run from the moving start instead is closer here
    (0.81°), but on the emulator their baselines drifted by tens of degrees for ~10 s after
    the alignment: they had not converged yet (τ = 8 s)."""
    frames = through_the_wire(list(device_stream(walk().recording, default_config("at"),
                                                 loop=False)))
    config = next(f for f in frames if isinstance(f, ConfigFrame))
    data = [f for f in frames if isinstance(f, DataFrame)]
    start = next(i for i, f in enumerate(data) if f.timestamp_us - data[0].timestamp_us > 4e6)
    fusion = LiveFusion(cals())
    fusion.push([config])
    first_angles_t = None
    times, angles = [], []
    for f in data[start:]:
        state = fusion.push([f])
        if state.joint_angles_deg:
            first_angles_t = first_angles_t or state.time_s
            times.append(state.time_s)
            angles.append(state.joint_angles_deg["right_knee"])
    still_end = walk().recording.modules["pelvis"].time_s[-1] - 3.0  # the final stand begins
    assert first_angles_t is not None, "never aligned"
    assert still_end < first_angles_t < still_end + 2.0, (still_end, first_angles_t)
    idx = sample_index(np.array(times))
    truth = walk().truth.joint_angles_deg["right_knee"][idx]
    assert np.all(np.sqrt(np.mean((np.array(angles) - truth) ** 2, axis=0)) < 1.5)
    # the very first angles already come from the fresh filters: no one-sample spike of the
    # moving start's orientations seen through the new alignment (was 20–70° on the page)
    assert np.abs(np.array(angles[0]) - truth[0]).max() < 2.0, angles[0]


def test_the_live_view_runs_the_configured_form_and_holds_a_disturbed_shank() -> None:
    """The live view runs the same stage-1 form as the recorded analyses (the server passes
    its ``filter_settings()``): with the extended form a 30 µT field at the right shank during
    the walk is rejected on the LIVE stream too, and the knee stays within 2° of the truth,
    where the plain form's knee rotation turns by > 4°. Without calibration records the
    rejection's reference field comes from the settling rest, as in the batch analysis."""
    from fusion import FilterSettings
    from fusion.synthetic import MagDisturbance

    disturbed = synthetic.walk(0, "clean", mag_disturbance=MagDisturbance(module="M6",
                                                                           strength_ut=30.0))
    frames = through_the_wire(list(device_stream(disturbed.recording, default_config("at"),
                                                 loop=False)))

    def live_knee(fusion: LiveFusion) -> np.ndarray:
        times, knee = [], []
        for f in frames:
            state = fusion.push([f])
            if "right_knee" in state.joint_angles_deg and isinstance(f, DataFrame):
                times.append(state.time_s)
                knee.append(state.joint_angles_deg["right_knee"])
        truth = disturbed.truth.joint_angles_deg["right_knee"][sample_index(np.array(times))]
        return np.sqrt(np.mean((np.array(knee) - truth) ** 2, axis=0))

    plain = live_knee(LiveFusion(cals()))
    extended = live_knee(LiveFusion(cals(), FilterSettings.extended()))
    assert plain[2] > 4.0, f"the disturbance should turn the plain live knee: {plain}"
    assert np.all(extended < 2.0), f"extended live knee RMSE {extended} (plain {plain})"

    uncalibrated = LiveFusion({}, FilterSettings.extended())
    uncalibrated.push(frames[:400])
    ref = uncalibrated.filter_states["right_shank"].mag_reference
    assert ref is not None, "the settling rest should give the rejection its reference field"
    sig = disturbed.recording.modules["right_shank"]
    assert sig.mag is not None
    field = np.linalg.norm(sig.mag[:100], axis=1).mean()
    assert ref[0] == pytest.approx(field, rel=0.02)


def _live_knees(walk_: synthetic.SyntheticWalk) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                          LiveFusion]:
    """Stream a walk through the extended live fusion: (times, 9-axis right knee, hinge right
    knee) over the frames that have a hinge knee, and the fusion."""
    from fusion import FilterSettings

    frames = through_the_wire(list(device_stream(walk_.recording, default_config("at"),
                                                 loop=False)))
    fusion = LiveFusion(cals(), FilterSettings.extended())
    times, nine, hinge = [], [], []
    for f in frames:
        state = fusion.push([f])
        if isinstance(f, DataFrame) and "right_knee" in state.hinge_knee_angles_deg:
            times.append(state.time_s)
            nine.append(state.joint_angles_deg["right_knee"])
            hinge.append(state.hinge_knee_angles_deg["right_knee"])
    return np.array(times), np.array(nine), np.array(hinge), fusion


def test_the_live_knees_take_their_heading_from_the_hinge_too() -> None:
    """The live view's hinge knee (axes identified from the first 3 s of walking, then the
    causal tracker): with the default 12 µT field at the right shank — one the norm/dip test
    cannot see — its knee is within 2° on all three angles where the live 9-axis rotation is
    ≈ 6° off; undisturbed it costs < 2° of rotation (measured +1.4°: only 3 s of motion for
    the axes). Both knees get one, from the same frames."""
    from fusion.synthetic import MagDisturbance

    disturbed = synthetic.walk(0, "clean", mag_disturbance=MagDisturbance(module="M6"))
    times, nine, hinge, fusion = _live_knees(disturbed)
    walk_start = disturbed.events.still_end_s
    assert times.size and times[0] < walk_start + 3.5, "the axes should be known after 3 s"
    truth = disturbed.truth.joint_angles_deg["right_knee"][sample_index(times)]
    e9 = np.sqrt(np.mean((nine - truth) ** 2, axis=0))
    eh = np.sqrt(np.mean((hinge - truth) ** 2, axis=0))
    assert np.all(eh < 2.0) and e9[2] > 4.0 and eh[2] < e9[2] - 2.0, (eh, e9)
    assert set(fusion.state.hinge_knee_angles_deg) == {"left_knee", "right_knee"}
    times0, nine0, hinge0, _ = _live_knees(walk())
    truth0 = walk().truth.joint_angles_deg["right_knee"][sample_index(times0)]
    e90 = np.sqrt(np.mean((nine0 - truth0) ** 2, axis=0))
    eh0 = np.sqrt(np.mean((hinge0 - truth0) ** 2, axis=0))
    assert np.all(eh0 < e90 + 2.0), (eh0, e90)


def test_live_hinge_knees_wait_for_motion_and_hold_a_bounded_stream() -> None:
    """Standing: no hinge, and what is held for it stays bounded (the rest and the last
    minute); a knee whose hinge gives no heading zero (its axis vertical at the still pose)
    is given up while the other goes on; a knee that never moves gets nothing."""
    from hardware.live_hinge import MAX_BUFFER_S, KneeSamples, LiveHingeKnees

    rate = 40.0
    legs = ("left_thigh", "left_shank", "right_thigh", "right_shank")

    def samples(gyr: np.ndarray, acc: np.ndarray) -> KneeSamples:
        n = gyr.shape[0]
        return KneeSamples(gyr, acc, np.ones(n, bool), np.ones(n, bool), np.full(n, 1 / rate))

    upright = np.tile([0.0, 0.0, 9.81], (40, 1))
    rest = {s: samples(np.zeros((40, 3)), upright) for s in legs}
    pose = {s: np.array([1.0, 0.0, 0.0, 0.0]) for s in ("left_thigh", "left_shank")}
    # the right leg "stood" with its sensors' x axis vertical: no heading zero for that hinge
    pose |= {s: np.array([np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0])
             for s in ("right_thigh", "right_shank")}
    knees = LiveHingeKnees(pose, rest, rate, axis_motion_s=1.0)
    n = 400  # 10 s
    q = {s: np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)) for s in legs}
    standing = {s: samples(np.zeros((n, 3)), np.tile([0.0, 0.0, 9.81], (n, 1))) for s in legs}
    for _ in range(9):  # 90 s of standing
        knees.push(standing, q)
    assert knees.offsets_rad() == {} and knees.flexion_deg() == {}
    assert all(0 < v <= MAX_BUFFER_S * rate for v in knees.buffered_samples().values())
    t = np.arange(n) / rate
    swing = np.zeros((n, 3))
    swing[:, 0] = 2.0 * np.sin(2 * np.pi * t)  # a hinge about x, both segments
    shank = swing.copy()
    shank[:, 0] *= 1.7
    g = np.tile([0.0, 0.0, 9.81], (n, 1))
    walking = {"left_thigh": samples(swing, g), "left_shank": samples(shank, g),
               "right_thigh": samples(swing, g), "right_shank": samples(shank, g)}
    knees.push(walking, q)
    assert set(knees.offsets_rad()) == set(knees.flexion_deg()) == {"left_knee"}
    assert knees.buffered_samples() == {}  # the right one is given up, and keeps nothing
    knees.push(walking, q)
    assert set(knees.flexion_deg()) == {"left_knee"}
    still = LiveHingeKnees(pose, rest, rate, axis_motion_s=1.0)
    for _ in range(3):
        still.push(standing, q)
    assert still.flexion_deg() == {}


def test_on_the_papers_chip_the_live_knee_flexion_comes_from_the_hinge() -> None:
    """The paper's ±250 °/s suit: every swing clips the shank gyro and the live 9-axis knee
    flexion is ≈ 20° off; the live hinge flexion leans on the accelerometers where the gyro
    clipped and stays within 8° (measured ≈ 6°)."""
    from fusion import FilterSettings

    paper = synthetic.walk(0, "paper_hardware")
    frames = through_the_wire(list(device_stream(paper.recording, default_config("at"),
                                                 loop=False)))
    fusion = LiveFusion(synthetic.suit_calibrations(0, "paper_hardware"),
                        FilterSettings.extended())
    times, nine, hinge = [], [], []
    for f in frames:
        state = fusion.push([f])
        if isinstance(f, DataFrame) and "right_knee" in state.hinge_knee_angles_deg:
            times.append(state.time_s)
            nine.append(state.joint_angles_deg["right_knee"][0])
            hinge.append(state.hinge_knee_angles_deg["right_knee"][0])
    idx = np.searchsorted(np.round(paper.time_s, 6), np.round(np.array(times), 6))
    truth = paper.truth.joint_angles_deg["right_knee"][idx, 0]
    e9 = float(np.sqrt(np.mean((np.array(nine) - truth) ** 2)))
    eh = float(np.sqrt(np.mean((np.array(hinge) - truth) ** 2)))
    assert e9 > 15.0 and eh < 8.0, (eh, e9)


def test_a_clipping_gyro_is_reported_while_it_clips() -> None:
    """The paper's ±250 °/s gyro clips at the shank and foot in every swing; their LIVE
    increments then carry less rotation than there was, which no live filter gets back. The
    live state names those segments while they clip (held a little, so a stride's two
    clipped swings read as one warning) and forgets them at rest; the pelvis never clips."""
    paper = synthetic.walk(0, "paper_hardware")
    frames = through_the_wire(list(device_stream(paper.recording, default_config("at"),
                                                 loop=False)))
    fusion = LiveFusion(synthetic.suit_calibrations(0, "paper_hardware"),
                        saturation_hold_s=0.5)
    seen: set[str] = set()
    at_rest_before, at_rest_after = set(), set()
    walk_start, walk_end = paper.events.still_end_s, paper.events.walk_end_s
    for f in frames:
        state = fusion.push([f])
        if not isinstance(f, DataFrame) or not np.isfinite(state.time_s):
            continue
        seen |= set(state.gyro_saturated)
        if state.time_s < walk_start - 0.5:
            at_rest_before |= set(state.gyro_saturated)
        if state.time_s > walk_end + 1.0:
            at_rest_after |= set(state.gyro_saturated)
    assert {"right_shank", "left_shank"} <= seen and "pelvis" not in seen, seen
    assert not at_rest_before and not at_rest_after, (at_rest_before, at_rest_after)
    # ±2000 °/s: nothing clips — and a module missing from some frames (the radio lost its
    # block) is absent, not clipping, in chunks of several frames as the server pushes them
    from dataclasses import replace

    clean = LiveFusion(cals())
    wire = through_the_wire(list(device_stream(walk().recording, default_config("at"),
                                               loop=False)))
    holey = [replace(f, modules={i: b for i, b in f.modules.items() if i != 5})
             if isinstance(f, DataFrame) and k % 4 == 1 else f for k, f in enumerate(wire)]
    for k in range(0, len(holey), 4):
        assert not clean.push(holey[k:k + 4]).gyro_saturated


def test_the_live_hinge_refuses_a_spoiled_gyro_axis_too() -> None:
    """A right thigh rolling on its soft tissue (``SoftTissue``: the real neura-walk thighs)
    spoils Seel's gyro hinge axes; the live hinge, like the batch one, then takes the
    inclination axes of the walk it held: its flexion within 1.5° (measured 0.72° and 0.50°
    on seeds 0–1; with the gyro axes 2.13° and 1.87°)."""
    from fusion.synthetic import SoftTissue

    for seed in (0, 1):
        w = synthetic.walk(seed, "clean", soft_tissue=SoftTissue(modules=("M5",)))
        times, _, hinge, _ = _live_knees(w)
        truth = w.truth.joint_angles_deg["right_knee"][sample_index(times)]
        err = float(np.sqrt(np.mean((hinge[:, 0] - truth[:, 0]) ** 2)))
        assert err < 1.5, (seed, err)
