"""Subjects: pseudonymous codes with the few anthropometrics the analysis can use.

Codes are per account (``app.access``): creating a code another clinician uses makes one's own
subject of that code, and says nothing about theirs."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query
from pydantic import BaseModel, Field
from sqlalchemy import select

from app.access import own_subject, visible_subjects
from app.auth import Clinician
from app.errors import ApiError
from app.inputs import ApiIn
from app.main import AppState, state_of
from app.models import SUBJECT_CODE_PATTERN, Subject
from app.times import UtcTime

router = APIRouter(prefix="/api/subjects", tags=["subjects"])
State = Annotated[AppState, Depends(state_of)]


class SubjectIn(ApiIn):
    code: str = Field(min_length=1, max_length=64, pattern=SUBJECT_CODE_PATTERN,
                      description="pseudonymous code: never a name")
    height_m: float | None = Field(default=None, gt=0.5, lt=2.6)
    leg_length_m: float | None = Field(default=None, gt=0.2, lt=1.5)
    affected_side: str | None = Field(default=None, pattern="^(left|right|both|none)$")
    notes: str = ""


class SubjectOut(BaseModel):
    """What is stored, as stored: an output model must never refuse a row (a 500 on every
    list) because an input rule changed or another door let it in."""

    id: str
    code: str
    height_m: float | None
    leg_length_m: float | None
    affected_side: str | None
    notes: str
    created_at: UtcTime


def _out(s: Subject) -> SubjectOut:
    return SubjectOut(id=s.id, code=s.code, height_m=s.height_m, leg_length_m=s.leg_length_m,
                      affected_side=s.affected_side, notes=s.notes, created_at=s.created_at)


@router.post("", status_code=201)
def create_subject(body: SubjectIn, st: State, who: Clinician) -> SubjectOut:
    with st.db.session() as s:
        if own_subject(s, who.id, body.code) is not None:
            raise ApiError(409, "duplicate_subject", f"you already have a subject "
                           f"{body.code!r}")
        subj = Subject(**body.model_dump(), created_by=who.id)
        s.add(subj)
        s.flush()
        return _out(subj)


@router.get("")
def list_subjects(st: State, who: Clinician,
                  q: Annotated[str | None, Query(description="code contains")] = None
                  ) -> list[SubjectOut]:
    with st.db.session() as s:
        stmt = select(Subject).where(visible_subjects(who)).order_by(Subject.code)
        if q:
            stmt = stmt.where(Subject.code.contains(q))
        return [_out(x) for x in s.scalars(stmt)]


@router.get("/{subject_id}")
def get_subject(subject_id: str, st: State, who: Clinician) -> SubjectOut:
    with st.db.session() as s:
        subj = s.get(Subject, subject_id)
        if subj is None:
            raise ApiError(404, "not_found", f"no subject {subject_id}")
        if s.scalar(select(Subject.id).where(Subject.id == subject_id,
                                             visible_subjects(who))) is None:
            raise ApiError(403, "forbidden", f"subject {subject_id}: none of its sessions is "
                           "yours or shared with you")
        return _out(subj)
