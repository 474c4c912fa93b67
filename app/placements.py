"""An account's memory of where its Xsens devices went: the last upload's (or re-mapping's)
device id → segment, offered again when the same devices come back.

Why per account and not per suit: Xsens files say nothing of placement, and two clinicians
may wear the same devices differently; a clinician's own last choice is the best guess of
their next. Left-out devices are remembered too (segment None), so an extra sensor that was
left out once is offered as left out again.
"""

from __future__ import annotations

from collections.abc import Mapping

from sqlalchemy import select

from app.db import Database
from app.models import SensorPlacement, utcnow

__all__ = ["recall", "remember"]


def remember(db: Database, owner: str, mapping: Mapping[str, str | None]) -> None:
    """Store ``mapping`` (device id → segment, None: left out) as ``owner``'s newest."""
    if not mapping:
        return
    now = utcnow()
    with db.session() as s:
        known = {p.device_id: p for p in s.scalars(select(SensorPlacement).where(
            SensorPlacement.owner_id == owner,
            SensorPlacement.device_id.in_(list(mapping))))}
        for device, segment in mapping.items():
            row = known.get(device)
            if row is None:
                s.add(SensorPlacement(owner_id=owner, device_id=device, segment=segment,
                                      updated_at=now))
            else:
                row.segment, row.updated_at = segment, now


def recall(db: Database, owner: str) -> dict[str, str | None]:
    """Every device ``owner`` placed, newest first: device id → segment (None: left out)."""
    with db.session() as s:
        rows = s.scalars(select(SensorPlacement).where(SensorPlacement.owner_id == owner)
                         .order_by(SensorPlacement.updated_at.desc()))
        return {r.device_id: r.segment for r in rows}
