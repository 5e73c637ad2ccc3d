"""Trials as a file: moving demonstrations and robot trials between stores.

A ``sis-trials`` file (version 1) holds closed trials with their steps. Exporting the
human demonstrations of one cell and importing them into another deployment carries its
U_init over; importing goes through the store's own create/step/close path, so the
running sums and the matrix history are written exactly as for live trials, and trial ids
make a second import of the same file a no-op.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError
from sqlalchemy.orm import Session

from service.db import store
from service.dmim.types import canonical_csst
from sis_contract.files import atomic_write_text, describe_validation_error
from sis_contract.policies import Outcome, Source


class TrialsFileError(ValueError):
    """A trials file that cannot be read or imported; the message names the place."""


class StepItem(BaseModel):
    model_config = ConfigDict(extra="forbid")

    index: int = Field(ge=1)
    csst: tuple[str, str] | None = None
    left: tuple[float, float] | None = None
    right: tuple[float, float] | None = None
    ncov: float | None = Field(None, ge=0, le=1.5)
    iou: float | None = Field(None, ge=0, le=1)
    outcome: Outcome = "ok"


class TrialItem(BaseModel):
    model_config = ConfigDict(extra="forbid")

    id: str = Field(pattern=r"^[A-Za-z0-9_-]{8,36}$")
    source: Source
    policy: str = Field(min_length=1, max_length=100)
    cell: str = Field(min_length=1, max_length=100)
    max_steps: int = Field(ge=1, le=20)
    flattened_early: bool
    steps: list[StepItem] = Field(description="The steps as posted (padded steps are not listed)")


class TrialsFile(BaseModel):
    model_config = ConfigDict(extra="forbid")

    format: Literal["sis-trials"] = "sis-trials"
    version: Literal[1] = 1
    trials: list[TrialItem]


def export_trials(
    session: Session, source: str | None = None, cell: str | None = None
) -> TrialsFile:
    items = []
    offset = 0
    while True:
        page = store.list_trials(
            session, source=source, cell=cell, status="closed", limit=1000, offset=offset
        )
        if not page:
            break
        offset += len(page)
        for t in page:
            steps = [
                StepItem(
                    index=s.index,
                    csst=(s.csst_k, s.csst_l) if s.csst_k is not None else None,
                    left=(s.left_x, s.left_y) if s.left_x is not None else None,
                    right=(s.right_x, s.right_y) if s.right_x is not None else None,
                    ncov=s.ncov,
                    iou=s.iou,
                    outcome=s.outcome,
                )
                for s in sorted(t.steps, key=lambda s: s.index)
                if not s.padded
            ]
            items.append(
                TrialItem(
                    id=t.id,
                    source=t.source,
                    policy=t.policy,
                    cell=t.cell,
                    max_steps=t.max_steps,
                    flattened_early=bool(t.flattened_early),
                    steps=steps,
                )
            )
    items.sort(key=lambda t: t.id)
    return TrialsFile(trials=items)


def read_trials_file(path: Path) -> TrialsFile:
    try:
        return TrialsFile.model_validate_json(Path(path).read_bytes())
    except FileNotFoundError:
        raise TrialsFileError(f"{path}: no such file") from None
    except ValidationError as exc:
        raise TrialsFileError(f"{path}: {describe_validation_error(exc, limit=1)}") from None


def write_trials_file(path: Path, content: TrialsFile) -> None:
    atomic_write_text(path, json.dumps(content.model_dump(mode="json"), indent=1))


def import_trials(session: Session, content: TrialsFile) -> tuple[int, int]:
    """Import every trial (create, steps, close); returns (imported, already present)."""
    imported = present = 0
    for item in content.trials:
        where = f"trial {item.id}"
        try:
            trial, created = store.create_trial(
                session,
                store.TrialInput(
                    item.source, item.policy, item.cell, item.max_steps, None, item.id
                ),
            )
            for s in item.steps:
                store.add_step(
                    session,
                    trial.id,
                    store.StepInput(
                        s.index,
                        canonical_csst(*s.csst) if s.csst else None,
                        s.left,
                        s.right,
                        s.ncov,
                        s.iou,
                        s.outcome,
                    ),
                )
            store.close_trial(session, trial.id, item.flattened_early)
        except (store.StoreError, ValueError) as exc:
            raise TrialsFileError(f"{where}: {exc}") from None
        imported += created
        present += not created
    return imported, present
