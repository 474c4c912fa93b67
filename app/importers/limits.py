"""Limits every importer enforces, in one place so the API can document them.

Why limits: uploads come from outside; a bound on bytes, rows and modules keeps one bad or
hostile file from exhausting the server's memory, and the plausibility bounds catch unit
mistakes (deg/s written as rad/s, counts written as g) before they reach the filter.
"""

from __future__ import annotations

from typing import Final

from fusion.rest import DEFAULT_MIN_DURATION_S

#: Largest file any importer reads (bytes). A ten-minute seven-module CSV is ≈ 100 MB, a
#: ten-minute RAW device recording ≈ 24 MB.
MAX_FILE_BYTES: Final = 1 << 30
#: Most data rows of a CSV: two hours at 200 Hz.
MAX_CSV_ROWS: Final = 1_440_000
#: Fewest data rows of a CSV (a time axis needs two samples to have a rate).
MIN_CSV_ROWS: Final = 2
#: Shortest recording (s, each sample counted with its interval) any module may hold: the
#: shortest rest the analysis aligns the segments on (``fusion.rest``). A shorter one can
#: yield no segment orientation, joint angle or 3D view, whatever it holds.
MIN_RECORDING_S: Final = DEFAULT_MIN_DURATION_S
#: Sample rates (Hz, from the median interval between timestamps) an import accepts. Below
#: 10 Hz the 0.3 s rest windows hold fewer than three samples and a stride fewer than
#: eleven; above 10 kHz no IMU samples (the MPU-6050's gyro tops out at 8 kHz). Outside is a
#: time column that is not in seconds (milliseconds, microseconds, sample numbers).
MIN_RATE_HZ: Final = 10.0
MAX_RATE_HZ: Final = 10_000.0
#: Largest timestamp (s, either sign): 1e10 s is 317 years — beyond, no clock, and a float64
#: cannot keep a millisecond interval apart from its neighbours much further out.
MAX_ABS_TIME_S: Final = 1e10
#: Most modules in one recording: the suit's seven (M1 … M7).
MAX_MODULES: Final = 7
#: Longest run of missing samples (s) tolerated in a required channel (gyro, accelerometer);
#: a shorter run becomes invalid samples the filter bridges, a longer one is an error.
MAX_NAN_RUN_S: Final = 0.5
#: Plausibility bounds (any axis); a value beyond is an error naming line and column.
MAX_ABS_GYRO_RAD_S: Final = 50.0
MAX_ABS_ACC_G: Final = 50.0
MAX_ABS_MAG_UT: Final = 5000.0
#: Largest share of a capture's bytes that may be undecodable (garbage, CRC failures).
MAX_GARBAGE_FRACTION: Final = 0.5
#: Bytes of a capture decoded in each XBee mode to detect the mode.
CAPTURE_DETECT_BYTES: Final = 256 * 1024
#: Largest uncompressed size of a session export: all its members together, and all the
#: arrays of its npz together (zip-bomb guard; two hours of seven modules at 200 Hz with every
#: channel is 1.9 GB). One budget for the whole archive, not per member: a per-member limit
#: let three 1 GiB members of zeros in a 4.8 MB file through.
MAX_SESSION_UNCOMPRESSED_BYTES: Final = 2 << 30
#: Bytes inflated at a time when an archive member is read: whatever its directory entry says,
#: no read inflates more than this before the budget is counted.
ARCHIVE_READ_CHUNK_BYTES: Final = 1 << 20
#: Most files in one Xsens upload (seven sensors plus spares and the mapping XML).
MAX_XSENS_FILES: Final = 16
