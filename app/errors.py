"""One JSON error shape for every failure: ``{"error": {"code", "message", "detail"}}``."""

from __future__ import annotations

import math
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

__all__ = ["ApiError", "ErrorBody", "install_error_handlers", "reason_of"]


class ErrorDetail(BaseModel):
    code: str
    message: str
    detail: dict[str, Any] | None = None


class ErrorBody(BaseModel):
    error: ErrorDetail


class ApiError(Exception):
    """An error the client can act on: HTTP status, a stable code, a human message."""

    def __init__(self, status: int, code: str, message: str,
                 detail: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.status, self.code, self.message, self.detail = status, code, message, detail


def reason_of(e: BaseException) -> str:
    """An exception as the reason in a message: a ``KeyError`` says what is missing (its own
    ``str`` is the bare quoted key, ``'created'``), anything else its message."""
    if isinstance(e, KeyError) and e.args:
        return f"missing {e.args[0]!r}"
    return str(e)


def _body(code: str, message: str, detail: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"error": {"code": code, "message": message, "detail": detail}}


def _plain(value: Any) -> Any:
    """``value`` as strict JSON: raw bytes by their length, a non-finite float by its name
    (``nan``, ``inf``), anything not a JSON scalar or container by its ``str``."""
    if isinstance(value, bytes | bytearray):
        return f"<{len(value)} bytes>"
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if value is None or isinstance(value, str | int | float | bool):
        return value
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return str(value)


def _plain_error(err: Any) -> dict[str, Any]:
    """A validation error as strict JSON: the offending input may be raw bytes (a body that
    is not JSON) or hold NaN or infinity (Python's JSON parser reads them), and the context
    may hold exception objects — none of them serialises, and a 500 in place of the 422
    would hide what was wrong."""
    out = dict(err)
    out.pop("url", None)
    return {k: _plain(v) for k, v in out.items()}


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api(_: Request, e: ApiError) -> JSONResponse:
        retry = (e.detail or {}).get("retry_after_s") if e.status in (429, 503) else None
        return JSONResponse(_body(e.code, e.message, e.detail), status_code=e.status,
                            headers={"Retry-After": str(retry)} if retry is not None else None)

    @app.exception_handler(StarletteHTTPException)
    async def _http(_: Request, e: StarletteHTTPException) -> JSONResponse:
        return JSONResponse(_body("http_error", str(e.detail)), status_code=e.status_code)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, e: RequestValidationError) -> JSONResponse:
        errors = [_plain_error(err) for err in e.errors()]
        message = "the request does not match the schema"
        ctype = request.headers.get("content-type", "")
        if any(tuple(err.get("loc", ()))[:1] == ("body",) for err in errors) and \
                not ctype.startswith(("application/json", "multipart/form-data")):
            message = f"the request body must be JSON (Content-Type: application/json), " \
                      f"not {ctype or 'no Content-Type'}"
        return JSONResponse(_body("invalid_request", message, {"errors": errors}),
                            status_code=422)
