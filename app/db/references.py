"""Labelled reference passages of a crossing (train identification, paper section 5).

An engineer labels a stored passage of a crossing with its train type (``"X2"``, ``"X31"``,
``"freight"``, ...), an optional subtype and the train's known speed; the worker builds the
crossing's :class:`app.processing.identification.ReferenceSet` from the active labels, reading
the raw files through the file store. Deactivating a label keeps the row (who labelled what,
and when, stays on record); labelling the passage again makes a new row.

How a label becomes a reference (:func:`effective_label`): without a subtype, the train type
is the reference's label and identification groups it by the paper's default classes
(``X2`` and ``X31`` form the class ``"X2/X31"``; any other type is its own class), exactly
like a reference file with ``# train_type: X2``. With a subtype, the train type *is* the class
and the subtype the label (``train_type="X2/X31", train_subtype="X2"``), so a result's
``train_type`` is always the class and ``train_subtype`` the subtype where the crossing
separates them.

The migration is ``migrations/versions/0006_reference_passages.py``; SQL only here, the API
(``app/api/references.py``) commits.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from typing import Any

from sqlalchemy import (
    Boolean,
    CheckConstraint,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    func,
    select,
    text,
    true,
)
from sqlalchemy.orm import Mapped, Session, mapped_column

from app.db.models import Base, Crossing, Passage, utcnow
from app.processing.train_classes import DEFAULT_CLASSES


class ReferencePassage(Base):
    """One label: a stored passage of a crossing is a reference of a train type."""

    __tablename__ = "reference_passages"
    __table_args__ = (
        # At most one active label per passage (partial unique index on both backends).
        Index(
            "uq_reference_passages_active",
            "passage_id",
            unique=True,
            sqlite_where=text("active"),
            postgresql_where=text("active"),
        ),
        Index("ix_reference_passages_crossing_id", "crossing_id"),
        CheckConstraint("speed_mps > 0", name="speed_positive"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    crossing_id: Mapped[int] = mapped_column(ForeignKey("crossings.id", ondelete="RESTRICT"))
    passage_id: Mapped[int] = mapped_column(ForeignKey("passages.id", ondelete="CASCADE"))
    train_type: Mapped[str] = mapped_column(String(64))
    train_subtype: Mapped[str | None] = mapped_column(String(64))
    speed_mps: Mapped[float] = mapped_column(Float)  # the train's known speed, m/s
    speed_source: Mapped[str] = mapped_column(String(16))  # label | file (the passage's metadata)
    labelled_by: Mapped[str] = mapped_column(String(128))  # audit actor, e.g. "user:anna"
    labelled_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    active: Mapped[bool] = mapped_column(Boolean, default=True, server_default=true())
    deactivated_by: Mapped[str | None] = mapped_column(String(128))
    deactivated_at: Mapped[dt.datetime | None] = mapped_column()
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow, onupdate=utcnow)


class ReferenceConflictError(ValueError):
    """The label cannot be added (already labelled, or the label contradicts another)."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


def effective_label(train_type: str, train_subtype: str | None) -> tuple[str, str]:
    """(reference label, class) of a label, as identification groups it (module docstring)."""
    if train_subtype:
        return train_subtype, train_type
    return train_type, DEFAULT_CLASSES.get(train_type, train_type)


def list_references(
    session: Session, crossing_id: int, *, include_inactive: bool = False
) -> list[ReferencePassage]:
    """Labels of a crossing, oldest first (active only unless ``include_inactive``)."""
    query = select(ReferencePassage).where(ReferencePassage.crossing_id == crossing_id)
    if not include_inactive:
        query = query.where(ReferencePassage.active.is_(True))
    return list(session.scalars(query.order_by(ReferencePassage.id)))


def get_reference(session: Session, crossing_id: int, reference_id: int) -> ReferencePassage | None:
    """The label ``reference_id`` if it belongs to the crossing (else None)."""
    row = session.get(ReferencePassage, reference_id)
    return row if row is not None and row.crossing_id == crossing_id else None


def label_passage(
    session: Session,
    passage: Passage,
    *,
    train_type: str,
    train_subtype: str | None,
    speed_mps: float,
    speed_source: str,
    labelled_by: str,
) -> ReferencePassage:
    """Add an active label for ``passage`` (flush only, the caller commits).

    Raises :class:`ReferenceConflictError` (``already_labelled``) when the passage has an
    active label, or (``label_conflict``) when the same reference label is already used in
    another class at this crossing (identification would group them one way only).
    """
    if not (math.isfinite(speed_mps) and speed_mps > 0):
        raise ValueError(f"speed_mps must be a finite number > 0, got {speed_mps!r}")
    existing = session.scalar(
        select(ReferencePassage).where(
            ReferencePassage.passage_id == passage.id, ReferencePassage.active.is_(True)
        )
    )
    if existing is not None:
        raise ReferenceConflictError(
            "already_labelled",
            f"passage {passage.id} is already reference {existing.id} "
            f"({existing.train_type}); deactivate that one first",
        )
    label, klass = effective_label(train_type, train_subtype)
    for other in list_references(session, passage.crossing_id):
        o_label, o_class = effective_label(other.train_type, other.train_subtype)
        if o_label == label and o_class != klass:
            raise ReferenceConflictError(
                "label_conflict",
                f"{label!r} is already a reference of class {o_class!r} at this crossing "
                f"(reference {other.id}); label it the same way or deactivate that one",
            )
    row = ReferencePassage(
        crossing_id=passage.crossing_id,
        passage_id=passage.id,
        train_type=train_type,
        train_subtype=train_subtype,
        speed_mps=float(speed_mps),
        speed_source=speed_source,
        labelled_by=labelled_by,
    )
    session.add(row)
    session.flush()
    return row


def deactivate(session: Session, row: ReferencePassage, by: str) -> bool:
    """Deactivate a label (flush only); False when it already was inactive (nothing changed)."""
    if not row.active:
        return False
    row.active = False
    row.deactivated_by = by
    row.deactivated_at = utcnow()
    session.flush()
    return True


def labels_version(session: Session, crossing_code: str) -> str | None:
    """A string that changes whenever the crossing's labels change; None without active labels.

    Built from the number of active labels, the highest label id and the latest change of any
    label of the crossing (labelling adds a row, deactivating updates one), so one small
    aggregate query tells a worker whether its cached reference set is still valid.
    """
    row = session.execute(
        select(
            func.count(ReferencePassage.id).filter(ReferencePassage.active.is_(True)),
            func.max(ReferencePassage.id),
            func.max(ReferencePassage.updated_at),
        )
        .join(Crossing, Crossing.id == ReferencePassage.crossing_id)
        .where(Crossing.code == crossing_code)
    ).one()
    n_active, max_id, last_change = row
    if not n_active:
        return None
    return f"{n_active}:{max_id}:{last_change}"


@dataclass(frozen=True)
class LabelRow:
    """What building a reference needs of one active label (plain values, no ORM state)."""

    reference_id: int
    passage_id: int
    train_type: str
    train_subtype: str | None
    speed_mps: float
    storage_key: str
    fs_hz: float | None


def active_labels(session: Session, crossing_code: str) -> list[LabelRow]:
    """The active labels of a crossing with their passages' storage keys, oldest first."""
    rows = session.execute(
        select(
            ReferencePassage.id,
            ReferencePassage.passage_id,
            ReferencePassage.train_type,
            ReferencePassage.train_subtype,
            ReferencePassage.speed_mps,
            Passage.storage_key,
            Passage.fs_hz,
        )
        .join(Passage, Passage.id == ReferencePassage.passage_id)
        .join(Crossing, Crossing.id == ReferencePassage.crossing_id)
        .where(Crossing.code == crossing_code, ReferencePassage.active.is_(True))
        .order_by(ReferencePassage.id)
    ).all()
    return [LabelRow(*r) for r in rows]


def labelled_passage(label: LabelRow, data: bytes, *, max_duration_s: float = 120.0) -> Any:
    """``identification.LabelledPassage`` of one label from its raw file (parse errors raise
    ``PassageFileError``)."""
    from app.processing.identification import LabelledPassage
    from app.processing.passage_file import read_passage

    rec = read_passage(data, fs_hz=label.fs_hz, max_duration_s=max_duration_s)
    ref_label, klass = effective_label(label.train_type, label.train_subtype)
    return LabelledPassage(
        acc_g=rec.acc_g,
        fs_hz=rec.fs_hz,
        train_type=ref_label,
        speed_mps=label.speed_mps,
        source=f"reference {label.reference_id} (passage {label.passage_id})",
        train_class=klass,
    )


def build_reference_set(labels: list[LabelRow], store: Any, **kwargs: Any) -> Any:
    """The ``identification.ReferenceSet`` of ``labels``, reading each raw file from ``store``.

    A label whose file is missing or unreadable, or that is not usable as a reference (too few
    bogies), is listed in the set's ``skipped``; ``identification.ReferenceError`` when none is
    usable. ``kwargs`` go to ``identification.build_reference_set``.
    """
    from app.processing.identification import build_reference_set as build
    from app.processing.passage_file import PassageFileError

    labelled = []
    skipped: list[tuple[str, str]] = []
    for label in labels:
        source = f"reference {label.reference_id} (passage {label.passage_id})"
        try:
            data = store.get(label.storage_key)
        except KeyError:
            skipped.append((source, "raw file missing from the store"))
            continue
        try:
            labelled.append(labelled_passage(label, data))
        except PassageFileError as err:
            skipped.append((source, f"unreadable: {err}"))
    refs = build(labelled, **kwargs)
    refs.skipped[:0] = skipped
    return refs
