"""Per-module calibration capture: the figure-eight a clinician makes with each module.

Frames stream in while one module is turned through all directions (starting and ending
still); :class:`CalibrationCapture` reports the magnetometer's coverage as it goes, and
:meth:`CalibrationCapture.finish` fits the calibration record of "Fusion core" (hard/soft
iron, dip, gyro offset) with :func:`fusion.calibrate_module`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fusion import CalibrationRecord, calibrate_module
from hardware.decoded import first_config, frames_to_recording
from hardware.frames import ConfigFrame, DataFrame, DeviceConfig, Frame

__all__ = ["CalibrationCapture", "CaptureProgress", "calibration_from_frames"]


def calibration_from_frames(frames: Sequence[Frame], module: str,
                            config: DeviceConfig | None = None, *,
                            source: str = "figure-eight capture") -> CalibrationRecord:
    """The calibration record of ``module`` ("M1" … "M7") from a figure-eight's frames."""
    rec = frames_to_recording(frames, config)
    sig = next((s for s in rec.modules.values() if s.module == module), None)
    if sig is None:
        raise ValueError(f"{module} is not in the captured frames")
    gyr, acc = sig.gyro_rates(), sig.specific_force()
    if gyr is None or acc is None or sig.mag is None:
        raise ValueError(f"{module}: calibration needs gyro, accelerometer and magnetometer")
    return calibrate_module(gyr, acc, sig.mag, sig.time_s, module=module,
                            gyr_valid=sig.gyr_valid, acc_valid=sig.acc_valid,
                            mag_valid=sig.mag_valid, source=source)


@dataclass(frozen=True)
class CaptureProgress:
    """How far a figure-eight has got: fresh magnetometer samples and octants visited."""

    seconds: float
    mag_samples: int
    octants_covered: int

    @property
    def enough(self) -> bool:
        """A rule of thumb for the operator: every octant, ≥ 300 field samples."""
        return self.octants_covered == 8 and self.mag_samples >= 300


class CalibrationCapture:
    """Collects one module's frames during its figure-eight; ``finish()`` fits the record."""

    def __init__(self, module: str) -> None:
        self.module = module
        self._frames: list[Frame] = []
        self._config: DeviceConfig | None = None

    def push(self, frames: Sequence[Frame]) -> CaptureProgress:
        for f in frames:
            if isinstance(f, ConfigFrame):
                self._config = f.config
            self._frames.append(f)
        return self.progress()

    def progress(self) -> CaptureProgress:
        data = [f for f in self._frames if isinstance(f, DataFrame)]
        if self._config is None or len(data) < 2:
            return CaptureProgress(0.0, 0, 0)
        rec = frames_to_recording(self._frames, self._config)
        sig = next((s for s in rec.modules.values() if s.module == self.module), None)
        if sig is None or sig.mag is None or sig.mag_valid is None:
            return CaptureProgress(0.0, 0, 0)
        m = sig.mag[sig.mag_valid]
        if len(m) == 0:
            return CaptureProgress(float(sig.time_s[-1] - sig.time_s[0]), 0, 0)
        spread = m.max(axis=0) - m.min(axis=0)
        size = float(np.median(np.linalg.norm(m - m.mean(axis=0), axis=1))) + 1e-12
        if spread.min() < 0.5 * float(np.median(np.linalg.norm(m, axis=1))):
            octants = 1  # still, or turned about one axis only: no sphere to centre on yet
        else:  # the range's mid-point approximates the hard-iron centre well enough here
            centred = m - (m.max(axis=0) + m.min(axis=0)) / 2
            octants = len({tuple(row) for row in (centred > 0.1 * size).astype(int)})
        return CaptureProgress(float(sig.time_s[-1] - sig.time_s[0]), len(m), octants)

    def finish(self) -> CalibrationRecord:
        config = self._config or first_config(self._frames)
        return calibration_from_frames(self._frames, self.module, config)

    @property
    def frames(self) -> list[Frame]:
        return list(self._frames)
