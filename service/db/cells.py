"""What the store keeps per cell: its background image and its reach."""

from __future__ import annotations

from datetime import UTC, datetime

from sqlalchemy.orm import Session

from service.db.models import CellBackground, CellReach
from service.db.transaction import begin_write


def set_background(
    session: Session, *, cell: str, image_path: str, width: int, height: int
) -> CellBackground:
    begin_write(session)
    background = session.get(CellBackground, cell)
    if background is None:
        background = CellBackground(cell=cell, image_path=image_path, width=width, height=height)
        session.add(background)
    background.image_path = image_path
    background.width = width
    background.height = height
    background.updated_at = datetime.now(UTC)
    session.flush()
    return background


def get_background(session: Session, cell: str) -> CellBackground | None:
    return session.get(CellBackground, cell)


def set_reach(session: Session, *, cell: str, body: str) -> tuple[CellReach, bool]:
    """Store the reach of ``cell`` (its JSON); returns the row and whether one existed."""
    begin_write(session)
    row = session.get(CellReach, cell)
    existed = row is not None
    if row is None:
        row = CellReach(cell=cell, body=body)
        session.add(row)
    row.body = body
    row.updated_at = datetime.now(UTC)
    session.flush()
    return row, existed


def get_reach(session: Session, cell: str) -> CellReach | None:
    return session.get(CellReach, cell)
