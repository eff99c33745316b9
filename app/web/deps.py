"""Dependencies of the dashboard routes: sessions from ``app.state`` and time parsing."""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from sqlalchemy.orm import Session


def _read_session(request: Request) -> Iterator[Session]:
    """A session whose transactions do not take SQLite's write lock (see app.api.deps)."""
    factory = getattr(request.app.state, "read_session_factory", None) or (
        request.app.state.session_factory
    )
    with factory() as session:
        yield session


def _write_session(request: Request) -> Iterator[Session]:
    with request.app.state.session_factory() as session:
        yield session


ReadSession = Annotated[Session, Depends(_read_session)]
WriteSession = Annotated[Session, Depends(_write_session)]


def parse_time(value: str | None, *, end: bool = False) -> dt.datetime | None:
    """Parse a date (a whole UTC day; as an end bound it includes that day) or a date-time
    (naive means UTC). 422 for anything else."""
    if not value:
        return None
    try:
        if len(value) == 10:
            d = dt.datetime.fromisoformat(value).replace(tzinfo=dt.UTC)
            return d + dt.timedelta(days=1) if end else d
        t = dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError:
        raise HTTPException(422, f"not an ISO 8601 date or date-time: {value!r}") from None
    return t.replace(tzinfo=dt.UTC) if t.tzinfo is None else t.astimezone(dt.UTC)
