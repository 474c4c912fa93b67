"""The one error every importer raises for a bad file, and JSON helpers for their reports.

Why one class: the server turns any :class:`ImportFormatError` into a 422 whose body names
the file, line and column, so a clinician can fix the file (or tell us what tool wrote it)
without reading a traceback. Importers raise nothing else for bad input.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ImportFormatError", "MappingError", "NoFramesError", "to_jsonable"]


class ImportFormatError(ValueError):
    """A file that cannot be imported; names the file, and the line and column where known.

    ``column`` is a column name (``"Acc_Y"``, ``"M1_gyr_z_rad_s"``) and ``column_number`` its
    1-based position, either or both; ``line`` is 1-based. ``file`` is the name the user
    knows the file by (an upload's original name, not a temporary path).
    """

    def __init__(self, message: str, *, path: str | Path | None = None,
                 line: int | None = None, column: str | None = None,
                 column_number: int | None = None) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.column = column
        self.column_number = column_number
        self.reason = message
        # where, then why; no placeholder for a file the caller did not name (a "<text>: "
        # prefix reads as part of the reason)
        where = [self.path] if self.path else []
        if line is not None:
            where.append(f"line {line}")
        if column_number is not None and column is not None:
            where.append(f"column {column_number} ({column!r})")
        elif column is not None:
            where.append(f"column {column!r}")
        elif column_number is not None:
            where.append(f"column {column_number}")
        super().__init__(f"{', '.join(where)}: {message}" if where else message)

    @property
    def file(self) -> str | None:
        """The file's name (alias of ``path``), as API error bodies call it."""
        return self.path

    def renamed(self, name: str) -> ImportFormatError:
        """The same error naming ``name`` instead of a temporary path."""
        return type(self)(self.reason, path=name, line=self.line, column=self.column,
                          column_number=self.column_number)

    def __reduce__(self) -> tuple[Any, ...]:
        # uploads are imported in a process pool: rebuilt from the parts, not from the
        # formatted message (which would be prefixed a second time, "file: file: …")
        return (_rebuild, (type(self), self.reason, self.path, self.line, self.column,
                           self.column_number))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able detail for an API error body (absent fields omitted)."""
        out: dict[str, Any] = {"message": str(self), "reason": self.reason}
        for key in ("file", "line", "column", "column_number"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        return out


class MappingError(ImportFormatError):
    """The sensor → segment mapping is wrong (an unknown segment, two sensors on one segment,
    no sensor left): the user's choice, not the file, so the server answers 400, not 422."""


class NoFramesError(ImportFormatError):
    """A capture holds too few frames to decode: no whole frame, no data frame, or no
    configuration frame to give the data's units (the device sends one a second). For an
    upload, not a capture (or a cut one); for a live journal, a Record stopped too soon."""


def _rebuild(cls: type[ImportFormatError], reason: str, path: str | None, line: int | None,
             column: str | None, column_number: int | None) -> ImportFormatError:
    return cls(reason, path=path, line=line, column=column, column_number=column_number)


def to_jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON values: reports and manifests go into databases and browsers.

    numpy scalars and arrays become numbers and lists, tuples and sets lists, enums their
    value, dataclasses dicts, paths strings; non-finite floats become None (JSON has no NaN);
    anything else its ``str()``.
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, enum.Enum):
        return to_jsonable(obj.value)
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return [to_jsonable(v) for v in sorted(obj, key=str)]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)})
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)
