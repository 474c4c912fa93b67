"""Accounts over HTTP, for administrators: list, add, disable/enable, change role.

The command line (``gaitdash user …``) does the same on the database directly. Disabling an
account revokes its sign-ins and cuts what they hold open.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request
from pydantic import BaseModel, Field

from app import accounts
from app.audit import record
from app.auth import Admin
from app.errors import ApiError, ErrorBody
from app.inputs import ApiIn
from app.main import AppState, state_of
from app.revocation import cut
from app.times import UtcTime

router = APIRouter(prefix="/api/users", tags=["users"])
State = Annotated[AppState, Depends(state_of)]
ERRORS: dict[int | str, dict[str, Any]] = {
    c: {"model": ErrorBody} for c in (401, 403, 404, 409, 422)}


class UserOut(BaseModel):
    id: str
    username: str
    role: str
    disabled: bool
    created_at: UtcTime
    password_changed_at: UtcTime
    password: str | None = Field(default=None, description="a generated password, shown "
                                 "only in the answer that creates the account")


class UserIn(ApiIn):
    username: str = Field(min_length=1, max_length=64)
    role: str = Field(default="clinician", pattern="^(clinician|admin)$")
    password: str | None = Field(default=None, max_length=1024,
                                 description="omitted: one is generated and returned once")


class UserPatch(ApiIn):
    disabled: bool | None = None
    role: str | None = Field(default=None, pattern="^(clinician|admin)$")


def _out(u: accounts.UserInfo, password: str | None = None) -> UserOut:
    return UserOut(id=u.id, username=u.username, role=u.role, disabled=u.disabled,
                   created_at=u.created_at, password_changed_at=u.password_changed_at,
                   password=password)


@router.get("", responses=ERRORS)
def list_accounts(st: State, who: Admin) -> list[UserOut]:
    return [_out(u) for u in accounts.list_users(st.db)]


@router.post("", status_code=201, responses=ERRORS)
def add_account(body: UserIn, request: Request, st: State, who: Admin) -> UserOut:
    password = body.password or accounts.generate_password()
    try:
        info = accounts.add_user(st.db, body.username, password, body.role)
    except accounts.AccountError as e:
        status = 409 if "exists" in str(e) else 422
        raise ApiError(status, "bad_account", str(e)) from e
    record(st, who, "account", None, request, user=info.id, role=info.role, added=True)
    return _out(info, None if body.password else password)


@router.patch("/{username}", responses=ERRORS)
async def change_account(username: str, body: UserPatch, request: Request, st: State,
                         who: Admin) -> UserOut:
    info = accounts.find_user(st.db, username)
    if info is None:
        raise ApiError(404, "no_user", f"no user {username!r}")
    if info.id == who.id and (body.disabled or body.role == "clinician"):
        raise ApiError(409, "own_account", "an administrator cannot disable or demote "
                       "their own account (ask another administrator)")
    if body.role is not None:
        accounts.set_role(st.db, username, body.role)
    if body.disabled is not None:
        revoked = accounts.set_disabled(st.db, username, body.disabled)
        await cut(st, revoked, "account disabled")
    record(st, who, "account", None, request, user=info.id,
           **body.model_dump(exclude_none=True))
    updated = accounts.find_user(st.db, username)
    assert updated is not None
    return _out(updated)
