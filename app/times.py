"""Times at the API's edge: the schema stores naive UTC; clients see and send offsets.

A naive ``2026-12-13T20:00:00`` in an answer is read as *local* time by JavaScript's ``Date``
and by most clients, so a physiotherapist in another time zone would see a review link's expiry
or a session's date hours off. Answers therefore carry the ``Z``; a time a client sends with an
offset is converted to UTC, not stripped of it (one without is UTC, as the stored times are).
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated

from pydantic import PlainSerializer, WithJsonSchema

__all__ = ["UtcTime", "iso_utc", "naive_utc"]


def naive_utc(t: datetime) -> datetime:
    """``t`` as the schema stores times: an offset converted to UTC, none taken as UTC."""
    return t.astimezone(UTC).replace(tzinfo=None) if t.tzinfo is not None else t


def iso_utc(t: datetime) -> str:
    """ISO 8601 with the ``Z`` that says UTC."""
    return naive_utc(t).isoformat() + "Z"


#: a time field of an answer: stored naive UTC, serialised as ISO 8601 with ``Z``
UtcTime = Annotated[datetime, PlainSerializer(iso_utc, return_type=str, when_used="json"),
                    WithJsonSchema({"type": "string", "format": "date-time"})]
