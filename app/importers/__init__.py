"""Importers: vendor files → :class:`fusion.recording.Recording` in the project's conventions."""

from app.importers.xsens import (
    CounterGap,
    ImportFormatError,
    XsensExport,
    find_trial_files,
    load_xsens_recording,
    read_opensense_mappings,
    read_xsens,
)

__all__ = [
    "CounterGap",
    "ImportFormatError",
    "XsensExport",
    "find_trial_files",
    "load_xsens_recording",
    "read_opensense_mappings",
    "read_xsens",
]
