"""Worker processes that never outlive the server (the import parser, the series workers).

Why: a worker of 200–300 MB that survives a killed server holds its memory until the machine
restarts; a test suite that starts and kills servers left dozens of them behind.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys

__all__ = ["die_with_parent"]


def die_with_parent(parent_pid: int) -> None:
    """In a worker: be sent SIGTERM when the server dies, even by SIGKILL (Linux's
    PR_SET_PDEATHSIG) — and exit now if it died already, before this ran (a server killed
    while its worker was still importing: the signal is only armed for a death to come)."""
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:
        os._exit(0)
