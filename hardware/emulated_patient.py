"""The device emulator as a patient in the clinic: standing still until the recording starts.

Why: ``gaitdash serve --emulator`` is how a new user tries the live workflow (connect, the
pre-recording check, calibration, record, stop). The plain emulator loops the synthetic walk
from the moment it starts, so whenever the user connects the emulated subject is somewhere in
the walk and the check — which wants every module still — passes only by luck. Here the
subject does what a patient is asked to: stands upright and still while the clinician connects,
checks and calibrates; walks the protocol once when the recording starts (:meth:`walk`: the
rest of the initial stand, ten steps, the alignment step, the final stand); then stands again.

The stand is the protocol's own initial stand (``STAND_S`` of it, its frames repeated, the
sequence number and device clock running on as :func:`hardware.device.device_stream`'s loop
does, the configuration frame every second). The modules are the synthetic lab's seed, so
their figure-eight calibrations are known (:meth:`PatientEmulator.calibrations`, those of
:func:`fusion.synthetic.suit_calibrations`): the emulated suit offers them as a suit that was
calibrated before the visit would have them.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any, Final

from hardware.device import as_sent, device_frames
from hardware.emulator import Emulator
from hardware.frames import DataFrame, DeviceConfig, Frame

if TYPE_CHECKING:
    from fusion import CalibrationRecord
    from fusion.recording import Recording

__all__ = ["STAND_S", "WALK_FROM_S", "PatientEmulator", "patient_frames"]

#: the part of the protocol's initial stand (3 s) repeated while the patient waits: clear of
#: its first half second, where the synthetic filters of the reference settle
STAND_S: Final = (0.5, 2.5)
#: where the protocol is taken up when told to walk: 2 s of stand still ahead of the first step,
#: so a recording begins upright and still, as the paper's protocol does
WALK_FROM_S: Final = 1.0


def patient_frames(recording: Recording, config: DeviceConfig, walk: threading.Event, *,
                   stand_s: tuple[float, float] = STAND_S, walk_from_s: float = WALK_FROM_S,
                   config_every_s: float = 1.0) -> Iterator[Frame]:
    """Frames of a subject who stands (``stand_s`` of the recording, repeated) until ``walk``
    is set, then plays the recording once from ``walk_from_s`` (clearing ``walk``) and stands
    again. Sequence numbers (u16) and the device clock (u32 µs) run on and wrap."""
    one_pass = device_frames(recording, config)
    if not one_pass:
        return
    frame_us = round(1e6 * config.stream_divider / config.sample_rate_hz)
    stand = [f for f in one_pass if stand_s[0] * 1e6 <= f.timestamp_us < stand_s[1] * 1e6]
    protocol = [f for f in one_pass if f.timestamp_us >= walk_from_s * 1e6]
    if not stand or not protocol:
        raise ValueError("the recording is too short for its stand and its protocol")

    def timed() -> Iterator[tuple[int, DataFrame]]:
        now_us, k = 0, 0
        while True:
            if walk.is_set():
                walk.clear()
                block, k = protocol, 0
            else:
                block = [stand[k % len(stand)]]
                k += 1
            for f in block:
                yield now_us, f
                now_us += frame_us

    yield from as_sent(timed(), config, config_every_s=config_every_s)


class PatientEmulator(Emulator):
    """:class:`hardware.emulator.Emulator` (same pty, timing and faults) whose subject stands
    until :meth:`walk`; the server's ``--emulator`` (the live page starts the walk with the
    recording)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._walk = threading.Event()
        self._calibrations: dict[str, CalibrationRecord] | None = None
        self._cal_lock = threading.Lock()

    def walk(self) -> None:
        """The subject walks the protocol once (from its next frame), then stands again."""
        self._walk.set()

    def calibrations(self) -> dict[str, CalibrationRecord]:
        """The emulated modules' figure-eight calibrations (computed once, ≈ 2 s); none for a
        recording given from outside (its modules are not the lab's)."""
        if self._recording is not None:
            return {}
        with self._cal_lock:
            if self._calibrations is None:
                from fusion.synthetic import suit_calibrations

                self._calibrations = suit_calibrations(self.seed, self.profile)
            return dict(self._calibrations)

    def _frames(self) -> Iterator[Frame]:
        rec = self._recording
        if rec is None:
            from fusion.synthetic import walk

            rec = walk(seed=self.seed, profile=self.profile,
                       mag_disturbance=self.mag_disturbance).recording
        return patient_frames(rec, self.config, self._walk)
