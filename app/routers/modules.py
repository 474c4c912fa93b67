"""The suit's modules and their calibration records (hard/soft iron, dip, gyro offset).

The newest record of each module is used for every session stored after it, uploads and live
captures alike, and copied into the session (``calibration_used``) so a later calibration
never changes an old analysis.
"""

from __future__ import annotations

import logging
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request
from pydantic import BaseModel
from sqlalchemy import select

from app import audit
from app.auth import Clinician
from app.errors import ApiError, reason_of
from app.main import AppState, state_of
from app.models import Module, utcnow
from app.times import UtcTime
from fusion import CalibrationRecord
from fusion.calibration import plausibility_problems

router = APIRouter(prefix="/api/modules", tags=["modules"])
log = logging.getLogger("gaitdash")
State = Annotated[AppState, Depends(state_of)]
MODULE_CODES = tuple(f"M{i}" for i in range(1, 8))


class ModuleOut(BaseModel):
    module_code: str
    device_id: int
    calibrated_at: UtcTime | None
    calibration: dict[str, Any] | None


def _out(m: Module) -> ModuleOut:
    return ModuleOut(module_code=m.module_code, device_id=m.device_id,
                     calibrated_at=m.calibrated_at, calibration=m.calibration)


@router.get("")
def list_modules(st: State, who: Clinician) -> list[ModuleOut]:
    with st.db.session() as s:
        return [_out(m) for m in s.scalars(select(Module).order_by(Module.module_code))]


@router.put("/{module_code}/calibration")
def put_calibration(module_code: str, record: dict[str, Any], request: Request, st: State,
                    who: Clinician) -> ModuleOut:
    """Store a module's calibration record (``fusion.CalibrationRecord.to_dict()`` form)."""
    if module_code not in MODULE_CODES:
        raise ApiError(404, "not_found", f"no module {module_code}: M1 … M7")
    try:
        parsed = CalibrationRecord.from_dict(record)
    except (KeyError, TypeError, ValueError) as e:
        raise ApiError(422, "bad_calibration", f"not a calibration record: {reason_of(e)}"
                       ) from e
    if parsed.module != module_code:
        raise ApiError(422, "bad_calibration", f"the record is for {parsed.module}, "
                       f"not {module_code}")
    stored = store_calibration(st, parsed)
    audit.record(st, who, "calibrate", None, request, module=module_code, source="upload")
    return stored


def store_calibration(st: AppState, record: CalibrationRecord) -> ModuleOut:
    """Make ``record`` its module's newest calibration (used by every later session) — if it
    is physically plausible (a figure-eight's fit too): else 422, nothing stored."""
    problems = plausibility_problems(record.to_dict())
    if problems:
        raise ApiError(422, "implausible_calibration", f"{record.module}: the calibration is "
                       f"not plausible: {'; '.join(problems)} — calibrate the module again")
    with st.db.session() as s:
        m = s.scalar(select(Module).where(Module.module_code == record.module))
        if m is None:
            m = Module(module_code=record.module)
            s.add(m)
        m.calibration = record.to_dict()
        m.calibrated_at = utcnow()
        s.flush()
        return _out(m)


def current_calibrations(st: AppState) -> dict[str, dict[str, Any]]:
    """The newest calibration record of every calibrated module, by module code — not one
    that is implausible (stored before records were checked): it would fail every analysis
    that used it, so that module counts as uncalibrated."""
    with st.db.session() as s:
        found = {m.module_code: m.calibration for m in s.scalars(select(Module))
                 if m.calibration}
    out = {}
    for code, record in found.items():
        problems = plausibility_problems(record)
        if problems:
            log.warning("module %s: stored calibration ignored: %s", code, "; ".join(problems))
        else:
            out[code] = record
    return out
