"""Signing in and out: the page's cookie, API clients' bearer tokens, review links' exchange.

Sign-in is throttled per user name and per client address (failures only, checked before the
password is verified). A cookie sign-in must come from this origin (no Origin, or an allowed
one): another site cannot sign a browser into an account of its choosing. Every sign-in, refused
or not, every review link opened and every sign-out is in the audit log (``app.audit``).
"""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request, Response
from pydantic import BaseModel, Field

from app import accounts, credentials
from app.audit import record
from app.auth import (
    COOKIE_NAME,
    SECURE_COOKIE_NAME,
    CurrentPrincipal,
    Principal,
    presented_token,
    request_origin_allowed,
)
from app.errors import ApiError, ErrorBody
from app.forwarded import client_address
from app.inputs import ApiIn
from app.main import AppState, state_of
from app.models import utcnow
from app.revocation import cut
from app.times import UtcTime, iso_utc

router = APIRouter(prefix="/api/auth", tags=["auth"])
State = Annotated[AppState, Depends(state_of)]
ERRORS: dict[int | str, dict[str, Any]] = {c: {"model": ErrorBody} for c in (401, 403, 429)}

#: a browser sign-in lasts a clinic day; API tokens as long as asked, at most a year
BROWSER_TTL = timedelta(hours=12)
MAX_TOKEN_DAYS = 365
#: failures per address are allowed this many times those per user name (a shared clinic
#: network signs many people in)
ADDRESS_FACTOR = 4


class LoginIn(ApiIn):
    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=1024)


class TokenIn(LoginIn):
    label: str = Field(default="", max_length=80)
    expires_in_days: float = Field(default=30, gt=0, le=MAX_TOKEN_DAYS)


class ReviewIn(ApiIn):
    token: str = Field(min_length=1, max_length=128)


class PasswordIn(ApiIn):
    current_password: str = Field(min_length=1, max_length=1024)
    new_password: str = Field(min_length=1, max_length=1024)


class MeOut(BaseModel):
    id: str
    role: str
    username: str
    session_scope: str | None
    expires_at: UtcTime | None
    csrf: str | None = Field(description="send as X-CSRF-Token with every change made with "
                             "the sign-in cookie")


def _secure(request: Request, st: AppState) -> bool:
    return request.url.scheme == "https" or st.settings.public_origin.startswith("https://")


def _set_cookie(response: Response, request: Request, st: AppState, token: str,
                expires_at: datetime, now: datetime) -> None:
    secure = _secure(request, st)
    response.set_cookie(SECURE_COOKIE_NAME if secure else COOKIE_NAME, token,
                        max_age=max(1, int((expires_at - now).total_seconds())), path="/",
                        secure=secure, httponly=True, samesite="strict")


def _clear_cookies(response: Response) -> None:
    for name in (COOKIE_NAME, SECURE_COOKIE_NAME):
        response.delete_cookie(name, path="/", secure=name == SECURE_COOKIE_NAME,
                               httponly=True, samesite="strict")


def _address(request: Request, st: AppState) -> str:
    return f"addr:{client_address(request, st.settings.proxies) or '?'}"


def _principal(info: accounts.UserInfo) -> Principal:
    return Principal(id=info.id, role=info.role, username=info.username)


def _authenticate(st: AppState, request: Request, body: LoginIn, via: str) -> accounts.UserInfo:
    """The account, or 401 (audited as a refused sign-in ``via`` cookie, token or password
    change; the throttle's 429 comes first and is not)."""
    throttle = st.login_throttle
    user_key, addr_key = f"user:{body.username}", _address(request, st)
    throttle.check(user_key)
    throttle.check(addr_key, throttle.max_failures * ADDRESS_FACTOR)
    info = accounts.authenticate(st.db, body.username, body.password)
    if info is None:
        throttle.failed(user_key)
        throttle.failed(addr_key)
        known = accounts.find_user(st.db, body.username)
        who = _principal(known) if known is not None else Principal(id="unknown", role="")
        record(st, who, "sign_in", None, request, via=via, result="refused")
        raise ApiError(401, "bad_credentials", "wrong user name or password (or the account "
                       "is disabled)")
    throttle.clear(user_key)
    return info


def _check_origin(request: Request, st: AppState) -> None:
    if not request_origin_allowed(request, st.settings.origins):
        raise ApiError(403, "foreign_origin", "refused: the sign-in comes from another site")


@router.post("/login", responses=ERRORS)
def login(body: LoginIn, request: Request, response: Response, st: State) -> MeOut:
    """Sign the page in: an HttpOnly, SameSite=Strict cookie for 12 hours; the answer holds
    the CSRF token for changes."""
    _check_origin(request, st)
    user = _authenticate(st, request, body, "cookie")
    record(st, _principal(user), "sign_in", None, request, via="cookie", result="ok")
    token, info = credentials.issue(st.db, "browser", ttl=BROWSER_TTL, created_by=user.id,
                                    user_id=user.id)
    assert info.created_at is not None
    _set_cookie(response, request, st, token, info.expires_at, info.created_at)
    return MeOut(id=user.id, role=user.role, username=user.username, session_scope=None,
                 expires_at=info.expires_at, csrf=credentials.csrf_token(token))


@router.post("/tokens", status_code=201, responses=ERRORS)
def create_token(body: TokenIn, request: Request, st: State) -> dict[str, Any]:
    """A bearer token for an API client (``Authorization: Bearer …``), shown only now."""
    user = _authenticate(st, request, body, "token")
    record(st, _principal(user), "sign_in", None, request, via="token", result="ok")
    token, info = credentials.issue(st.db, "api", ttl=timedelta(days=body.expires_in_days),
                                    created_by=user.id, user_id=user.id, label=body.label)
    return {"token": token, "id": info.id, "expires_at": iso_utc(info.expires_at),
            "username": user.username, "role": user.role}


@router.post("/review", responses=ERRORS)
def open_review_link(body: ReviewIn, request: Request, response: Response, st: State
                     ) -> MeOut:
    """Exchange a review link's token for the page's cookie (the token travels in the URL's
    fragment, which browsers never send to servers or in Referer headers)."""
    _check_origin(request, st)
    addr_key = _address(request, st)
    st.login_throttle.check(addr_key, st.login_throttle.max_failures * ADDRESS_FACTOR)
    info = credentials.resolve(st.db, body.token)
    if info is None or info.kind != "review":
        st.login_throttle.failed(addr_key)
        record(st, Principal(id="unknown", role=""), "sign_in", None, request,
               via="review_link", result="refused")
        raise ApiError(401, "link_invalid", "this review link has expired or was revoked: "
                       "ask the clinician for a new one")
    record(st, Principal(id=f"link:{info.id}", role="reviewer"), "sign_in", info.session_id,
           request, via="review_link", result="ok")
    # the cookie is about to be replaced: a sign-in it held is ended, not left valid unseen
    held, via_cookie = presented_token(request.headers, request.cookies)
    if held is not None and via_cookie and held != body.token:
        replaced = credentials.resolve(st.db, held)
        if replaced is not None and replaced.kind == "browser":
            credentials.revoke(st.db, replaced.id)
    _set_cookie(response, request, st, body.token, info.expires_at, utcnow())
    return MeOut(id=f"link:{info.id}", role="reviewer", username="", expires_at=info.expires_at,
                 session_scope=info.session_id, csrf=credentials.csrf_token(body.token))


@router.get("/me", responses=ERRORS)
def me(request: Request, who: CurrentPrincipal) -> MeOut:
    """Who the request is signed in as (401 if nobody: the page then shows the sign-in)."""
    token, via_cookie = presented_token(request.headers, request.cookies)
    return MeOut(id=who.id, role=who.role, username=who.username,
                 session_scope=who.session_scope, expires_at=who.expires_at,
                 csrf=credentials.csrf_token(token) if via_cookie and token else None)


@router.post("/logout", status_code=204, responses=ERRORS)
async def logout(request: Request, st: State, who: CurrentPrincipal) -> Response:
    """Sign out: the credential is revoked (a review link only leaves this browser — the
    link itself stays valid until its owner revokes it) and what it held open is cut."""
    record(st, who, "sign_out", who.session_scope, request)
    if who.role != "reviewer":
        credentials.revoke(st.db, who.credential_id)
        await cut(st, [who.credential_id], "signed out")
    response = Response(status_code=204)
    _clear_cookies(response)
    return response


@router.post("/password", status_code=204, responses=ERRORS)
async def change_password(body: PasswordIn, request: Request, st: State,
                          who: CurrentPrincipal) -> Response:
    """Change one's own password; every other sign-in of the account is revoked and cut."""
    if not who.clinical:
        raise ApiError(403, "review_only", "a review link has no password")
    try:  # a wrong current password counts toward the throttle like any failed sign-in
        _authenticate(st, request, LoginIn(username=who.username,
                                           password=body.current_password), "password_change")
    except ApiError as e:
        if e.status != 401:
            raise
        raise ApiError(403, "wrong_password", "the current password is wrong (this sign-in "
                       "still holds)") from e
    try:
        revoked = accounts.set_password(st.db, who.username, body.new_password,
                                        keep_credential=who.credential_id)
    except accounts.AccountError as e:
        raise ApiError(422, "bad_password", str(e)) from e
    record(st, who, "account", None, request, user=who.id, change="password", by="self")
    await cut(st, revoked, "password changed")
    return Response(status_code=204)
