"""Streaming multipart uploads: parsed as the body arrives, size limit enforced on the bytes.

Starlette's ``request.form()`` spools the whole body before anyone can check its size, and to
the system temp directory. Here the ASGI body stream is counted chunk by chunk (the limit
trips on the first byte past it, the client gets 413 and the partial files are deleted) and
file parts are written straight into the data directory's temp area.

Only the routes in :data:`UPLOAD_ROUTES` take such a body: the credential gate
(``app.gate``) lets a body past its 1 MiB cap only for them, whatever the Content-Type, and
:func:`read_multipart` refuses to run on any other route, so the two cannot drift apart.
"""

from __future__ import annotations

import re
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path

from fastapi import Request
from python_multipart.multipart import MultipartParser, MultipartState, parse_options_header

from app.errors import ApiError
from app.storage import ArtifactStore

__all__ = ["UPLOAD_ROUTES", "UploadedFile", "UploadedForm", "display_name", "is_upload_path",
           "read_multipart"]

#: (method, path) of every route whose body is an upload streamed by :func:`read_multipart`
#: under ``Settings.max_upload_bytes``; every other body is capped by ``app.gate``
UPLOAD_ROUTES: frozenset[tuple[str, str]] = frozenset({
    ("POST", "/api/sessions"), ("POST", "/api/sessions/inspect"),
    ("POST", "/api/sessions/{session_id}/attach"),
})
_UPLOAD_PATTERNS = tuple((m, re.compile("^" + re.sub(r"\{\w+\}", "[^/]+", p) + "$"))
                         for m, p in UPLOAD_ROUTES)


#: characters a file name never needs and that make one show as something it is not: control
#: characters, format characters (bidi overrides and isolates, marks, zero-width joiners),
#: line and paragraph separators, surrogates, private use, unassigned
_HIDDEN_CATEGORIES = frozenset({"Cc", "Cf", "Zl", "Zp", "Cs", "Co", "Cn"})
MAX_NAME_CHARS = 255


def display_name(name: str, fallback: str = "upload") -> str:
    """``name`` as it may be listed and offered for download: without the characters of
    :data:`_HIDDEN_CATEGORIES` (``evil\u202Epac.exe`` — a right-to-left override — is shown
    as "evilexe.cap" and saved as an ``.exe``), NFC, at most 255 characters; ``fallback`` if
    nothing is left."""
    kept = "".join(ch for ch in unicodedata.normalize("NFC", name)
                   if unicodedata.category(ch) not in _HIDDEN_CATEGORIES).strip()
    return kept[:MAX_NAME_CHARS] or fallback


def is_upload_path(method: str, path: str) -> bool:
    """Whether a concrete request hits one of :data:`UPLOAD_ROUTES`."""
    return any(m == method and rx.match(path) for m, rx in _UPLOAD_PATTERNS)


@dataclass
class UploadedFile:
    field: str
    filename: str
    path: Path
    size: int = 0


@dataclass
class UploadedForm:
    fields: dict[str, str] = field(default_factory=dict)
    files: list[UploadedFile] = field(default_factory=list)

    def discard(self) -> None:
        for f in self.files:
            f.path.unlink(missing_ok=True)


class _Collector:
    """python-multipart callbacks writing file parts to temp files, small fields to memory."""

    MAX_FIELD = 64 * 1024

    def __init__(self, store: ArtifactStore, form: UploadedForm) -> None:
        self.store, self.form = store, form
        self._hname = b""
        self._hval = b""
        self._headers: dict[bytes, bytes] = {}
        self._file: UploadedFile | None = None
        self._fh = None
        self._value = bytearray()
        self._name = ""

    def on_part_begin(self) -> None:
        self._headers = {}

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._hname += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._hval += data[start:end]

    def on_header_end(self) -> None:
        self._headers[self._hname.lower()] = self._hval
        self._hname, self._hval = b"", b""

    def on_headers_finished(self) -> None:
        _, opts = parse_options_header(self._headers.get(b"content-disposition", b""))
        self._name = opts.get(b"name", b"").decode("utf-8", "replace")
        filename = opts.get(b"filename")
        self._value = bytearray()
        if filename is not None:
            name = display_name(Path(filename.decode("utf-8", "replace")).name)
            path = self.store.temp_file(suffix=".upload")
            self._file = UploadedFile(self._name, name, path)
            self.form.files.append(self._file)
            self._fh = path.open("wb")  # type: ignore[assignment]
        else:
            self._file = None

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self._file is not None and self._fh is not None:
            self._fh.write(data[start:end])
            self._file.size += end - start
        else:
            self._value += data[start:end]
            if len(self._value) > self.MAX_FIELD:
                raise ApiError(413, "field_too_large", f"form field {self._name!r} exceeds "
                               f"{self.MAX_FIELD} bytes")

    def on_part_end(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        elif self._file is None:
            self.form.fields[self._name] = self._value.decode("utf-8", "replace")

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()


async def read_multipart(request: Request, store: ArtifactStore, max_bytes: int
                         ) -> UploadedForm:
    """Parse a ``multipart/form-data`` body as it streams in; 413 past ``max_bytes``."""
    route = getattr(request.scope.get("route"), "path", None)
    if (request.method, route) not in UPLOAD_ROUTES:  # the gate would have capped its body
        raise RuntimeError(f"{request.method} {route} reads an upload but is not in "
                           "app.upload.UPLOAD_ROUTES")
    ctype, opts = parse_options_header(request.headers.get("content-type", ""))
    boundary = opts.get(b"boundary")
    if ctype != b"multipart/form-data" or not boundary:
        raise ApiError(415, "unsupported_media_type", "send the upload as multipart/form-data")
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > max_bytes:
        raise ApiError(413, "too_large", f"upload of {int(declared)} bytes exceeds the limit "
                       f"of {max_bytes} bytes")
    form = UploadedForm()
    collector = _Collector(store, form)
    parser = MultipartParser(boundary, {
        "on_part_begin": collector.on_part_begin,
        "on_header_field": collector.on_header_field,
        "on_header_value": collector.on_header_value,
        "on_header_end": collector.on_header_end,
        "on_headers_finished": collector.on_headers_finished,
        "on_part_data": collector.on_part_data,
        "on_part_end": collector.on_part_end,
    })
    received = 0
    try:
        async for chunk in request.stream():
            received += len(chunk)
            if received > max_bytes:
                raise ApiError(413, "too_large", f"upload exceeds the limit of {max_bytes} "
                               "bytes (stopped reading there)")
            parser.write(chunk)
        parser.finalize()
        if parser.state != MultipartState.END:  # cut off: what arrived is not the upload
            raise ApiError(400, "incomplete_upload", "the upload ended before the multipart "
                           "body's closing boundary: it was cut off — send it again")
    except ApiError:
        collector.close()
        form.discard()
        raise
    except Exception as e:
        collector.close()
        form.discard()
        raise ApiError(400, "bad_multipart", f"malformed multipart body: {e}") from e
    collector.close()
    return form
