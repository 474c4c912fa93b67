"""The emulated patient of ``serve --emulator``: stands until told to walk, walks the protocol
once, stands again — so the pre-recording check can pass on the emulator (issue 15, finding
11: it looped the walk from the server's start and the check passed only by luck)."""

from __future__ import annotations

import itertools
import threading

import numpy as np

from fusion import synthetic
from hardware.decoded import frames_to_recording
from hardware.device import default_config, device_frames
from hardware.emulated_patient import STAND_S, WALK_FROM_S, patient_frames
from hardware.frames import ConfigFrame, DataFrame


def _max_rotation(frames: list[DataFrame], config: object) -> float:
    rec = frames_to_recording(frames, config)  # type: ignore[arg-type]
    return max(float(np.nanmax(np.linalg.norm(sig.gyro_rates(), axis=1)))
               for sig in rec.modules.values())


def test_the_patient_stands_until_told_to_walk_then_walks_once_and_stands() -> None:
    config = default_config("at")
    rec = synthetic.walk(seed=0, profile="clean").recording
    one_pass = device_frames(rec, config)
    walk = threading.Event()
    stream = patient_frames(rec, config, walk)
    frame_us = 25_000  # 200 Hz / 5

    first = list(itertools.islice(stream, 800))  # 20 s of standing: longer than one pass
    data = [f for f in first if isinstance(f, DataFrame)]
    configs = [f for f in first if isinstance(f, ConfigFrame)]
    assert len(data) + len(configs) == 800 and len(configs) >= 19  # one a second
    assert np.all(np.diff([f.timestamp_us for f in data]) == frame_us)  # the clock runs on
    seqs = [f.seq for f in first]
    assert seqs == list(range(800))
    assert _max_rotation(data, config) < 0.1  # the check's stillness: never moving
    stand = [f.modules for f in one_pass
             if STAND_S[0] * 1e6 <= f.timestamp_us < STAND_S[1] * 1e6]
    assert [f.modules for f in data[:len(stand)]] == stand

    walk.set()
    n_protocol = sum(f.timestamp_us >= WALK_FROM_S * 1e6 for f in one_pass)
    after = [f for f in itertools.islice(stream, n_protocol + 200)
             if isinstance(f, DataFrame)]
    assert not walk.is_set()  # taken: one pass per request
    protocol = [f.modules for f in one_pass if f.timestamp_us >= WALK_FROM_S * 1e6]
    assert [f.modules for f in after[:len(protocol)]] == protocol
    assert after[0].timestamp_us == data[-1].timestamp_us + frame_us
    walked = after[:len(protocol)]
    assert _max_rotation(walked, config) > 3.0  # the swing of a walk, rad/s
    assert _max_rotation(walked[:70], config) < 0.1  # it begins standing (≈ 1.75 s)
    assert _max_rotation(after[len(protocol):], config) < 0.1  # and stands again
