"""Garments: each registered with its flat image, goal mask and maximum coverage."""

from __future__ import annotations

import uuid
from datetime import UTC, datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.db.errors import NotFound
from service.db.models import Garment
from service.db.transaction import begin_write


def create_garment(
    session: Session,
    *,
    name: str,
    category: str,
    cov_max_px: int,
    width: int,
    height: int,
    flat_image_path: str,
    goal_mask_path: str,
    garment_id: str | None = None,
) -> Garment:
    begin_write(session)
    garment = Garment(
        id=garment_id or uuid.uuid4().hex,
        name=name,
        category=category,
        cov_max_px=cov_max_px,
        width=width,
        height=height,
        flat_image_path=flat_image_path,
        goal_mask_path=goal_mask_path,
        created_at=datetime.now(UTC),
    )
    session.add(garment)
    session.flush()
    return garment


def get_garment(session: Session, garment_id: str) -> Garment:
    garment = session.get(Garment, garment_id)
    if garment is None:
        raise NotFound(f"unknown garment {garment_id!r}")
    return garment


def list_garments(session: Session) -> list[Garment]:
    return list(session.scalars(select(Garment).order_by(Garment.created_at, Garment.id)))


def garments_named(session: Session, name: str) -> list[Garment]:
    """The garments registered under ``name``, oldest first."""
    query = select(Garment).where(Garment.name == name).order_by(Garment.created_at, Garment.id)
    return list(session.scalars(query))
