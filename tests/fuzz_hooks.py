"""schemathesis hooks for ``tests/test_api_fuzz.py`` (loaded through ``SCHEMATHESIS_HOOKS``):
two probes mixed into the generated cases, each tagged with the :data:`PROBE` header so the
test can find them in the run's HAR report.

- ``nonfinite``: one number the operation declares, of its JSON body or its query, becomes
  ``NaN``, ``Infinity``, ``-Infinity`` or ``1e999`` — which Python's JSON parser reads although
  JSON has none of them;
- ``oversized``: the case's body becomes a 2 MiB ``multipart/form-data`` body (the Content-Type
  that once skipped the body cap), sent to any operation but the uploads.

The check :func:`probes_are_refused` holds each probe's answer to a 4xx (413 or 401 for an
oversized body). Each probe is one request in ten, applied as the request goes out
(``before_call``), so the ordinary fuzzing keeps most of its requests.
"""

from __future__ import annotations

import itertools
import json
import threading
from typing import Any

import schemathesis

PROBE = "X-Gaitdash-Probe"
NON_FINITE = ("NaN", "Infinity", "-Infinity", "1e999")
BOUNDARY = "gaitdashfuzzboundary"
#: the upload operations (``app.upload.UPLOAD_ROUTES``): their bodies may be large
UPLOADS = {("POST", "/api/sessions"), ("POST", "/api/sessions/inspect"),
           ("POST", "/api/sessions/{session_id}/attach")}
_OVERSIZED = (f"--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"file\"; "
              f"filename=\"x.bin\"\r\n\r\n").encode() + b"x" * (2 << 20) + \
    f"\r\n--{BOUNDARY}--\r\n".encode()


def _is_number_schema(schema: Any) -> bool:
    if not isinstance(schema, dict):
        return False
    return schema.get("type") == "number" or any(_is_number_schema(x)
                                                 for x in schema.get("anyOf", []))


def _resolved(case: Any, schema: Any) -> Any:
    ref = schema.get("$ref") if isinstance(schema, dict) else None
    if not ref:
        return schema
    node = case.operation.schema.raw_schema
    for part in ref.lstrip("#/").split("/"):
        node = node[part]
    return node


def _number_fields(case: Any) -> tuple[list[str], list[str]]:
    """The operation's declared number fields: of its JSON body, of its query."""
    raw = case.operation.definition.raw
    body = _resolved(case, raw.get("requestBody", {}).get("content", {})
                     .get("application/json", {}).get("schema", {}))
    fields = [k for k, v in (body.get("properties") or {}).items()
              if _is_number_schema(_resolved(case, v))] if isinstance(body, dict) else []
    query = [p["name"] for p in raw.get("parameters", [])
             if p.get("in") == "query" and _is_number_schema(p.get("schema"))]
    return fields, query


def _nonfinite(case: Any, literal: str) -> Any:
    """One declared number of the body (else of the query) set to ``literal`` — not in a
    request with a method the operation lacks (that is a 405 first)."""
    if str(case.method).upper() != str(case.operation.method).upper():
        return case
    fields, query = _number_fields(case)
    if fields and isinstance(case.body, dict):
        text = json.dumps({**case.body, fields[0]: "__NONFINITE__"})
        case.body = text.replace('"__NONFINITE__"', literal).encode()
        case.media_type = "application/json"  # as JSON, whatever type the phase chose
        case.headers = {k: v for k, v in (case.headers or {}).items()
                        if k.lower() != "content-type"}
    elif query:
        given = case.query if isinstance(case.query, dict) else {}
        case.query = {**given, query[0]: literal.lower().replace("infinity", "inf")}
    else:
        return case
    case.headers = {**(case.headers or {}), PROBE: "nonfinite"}
    return case


def _oversized(case: Any) -> Any:
    if (case.operation.method.upper(), case.operation.path) in UPLOADS:
        return case
    case.body = _OVERSIZED
    case.media_type = "application/json"  # serialised as the raw bytes it is
    case.headers = {**(case.headers or {}), PROBE: "oversized",
                    "Content-Type": f"multipart/form-data; boundary={BOUNDARY}"}
    return case


_count = itertools.count()
_lock = threading.Lock()


@schemathesis.hook
def before_call(context: Any, case: Any, kwargs: dict[str, Any]) -> None:
    """Every tenth request a non-finite probe, every tenth (shifted by five) an oversized one;
    decided as the request goes out, in every phase, whatever the phase made of the case."""
    with _lock:
        k = next(_count)
    if k % 10 == 0:
        _nonfinite(case, NON_FINITE[(k // 10) % len(NON_FINITE)])
    elif k % 10 == 5:
        _oversized(case)


@schemathesis.check
def probes_are_refused(ctx: Any, response: Any, case: Any) -> bool | None:
    probe = (case.headers or {}).get(PROBE)
    if probe is None:
        return None
    status = response.status_code
    if probe == "oversized" and status not in (401, 413):
        raise AssertionError(f"a 2 MiB multipart body got {status}, not 413 (or 401)")
    if probe == "nonfinite" and not 400 <= status < 500:
        raise AssertionError(f"{probe}: a non-finite number got {status}, not a 4xx")
    return True
