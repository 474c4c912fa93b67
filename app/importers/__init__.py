"""Importers: files → :class:`fusion.recording.Recording` in the project's conventions.

Formats: raw captures and device recordings (:mod:`.capture_format`), gaitdash CSV
(:mod:`.csv_format`), Xsens MT Manager exports (:mod:`.xsens`, uploads via
:mod:`.xsens_format`) and gaitdash session exports (:mod:`.session_format`); the server goes
through :mod:`.registry`. Every bad file raises :class:`ImportFormatError`.
"""

from app.importers.errors import ImportFormatError, MappingError
from app.importers.xsens import (
    CounterGap,
    XsensExport,
    find_trial_files,
    load_xsens_recording,
    read_opensense_mappings,
    read_xsens,
)

__all__ = [
    "CounterGap",
    "ImportFormatError",
    "MappingError",
    "XsensExport",
    "find_trial_files",
    "load_xsens_recording",
    "read_opensense_mappings",
    "read_xsens",
]
