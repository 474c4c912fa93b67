"""What the API's edge holds every number it is sent to: finite.

JSON has no NaN or infinity, but Python's parser reads ``NaN``, ``Infinity`` and ``1e999`` (as
infinity). Let through, such a number was stored and came back as ``null`` (a marker at
``1e999`` broke its session's page for good), or failed a range check whose error, holding
NaN, could not be serialised (a 500). So every request body model derives from
:class:`ApiIn` and every numeric query parameter is a :func:`finite_query`: a non-finite value
is a 422 naming the field (type ``finite_number``). ``tests/test_route_table.py`` holds every
route's body model to this.
"""

from __future__ import annotations

from typing import Any

from fastapi import Query
from pydantic import BaseModel, ConfigDict

__all__ = ["ApiIn", "finite_query"]


class ApiIn(BaseModel):
    """Base of every request body: numbers finite, at any depth of the model."""

    model_config = ConfigDict(allow_inf_nan=False)


def finite_query(**kwargs: Any) -> Any:
    """``Query(...)`` for a float parameter that refuses NaN and ±infinity."""
    return Query(allow_inf_nan=False, **kwargs)
