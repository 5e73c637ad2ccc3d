"""The store's functions in one namespace, for the routes and the command line.

Each aggregate has its module: ``service.db.trials`` (trials, steps, closing, the values
the statistics read), ``service.db.matrix_store`` (the decision matrix's running sums,
versions and recomputation), ``service.db.garments`` and ``service.db.cells`` (garments,
cell backgrounds and reaches). Their errors are in ``service.db.errors``, the write
transaction in ``service.db.transaction``.
"""

from __future__ import annotations

from service.db.cells import get_background, get_reach, set_background, set_reach
from service.db.errors import Conflict, NotFound, StoreError, Unprocessable
from service.db.garments import create_garment, garments_named, get_garment, list_garments
from service.db.matrix_store import (
    HistoryVersion,
    matrix_entries,
    matrix_history,
    matrix_version,
    rebuild_sums,
    recomputed_entries,
)
from service.db.records import all_trial_records, trial_record
from service.db.transaction import begin_write
from service.db.trials import (
    StepInput,
    TrialInput,
    add_step,
    close_trial,
    create_trial,
    get_trial,
    list_trials,
    step_values,
)

__all__ = [
    "Conflict",
    "HistoryVersion",
    "NotFound",
    "StepInput",
    "StoreError",
    "TrialInput",
    "Unprocessable",
    "add_step",
    "all_trial_records",
    "begin_write",
    "close_trial",
    "create_garment",
    "create_trial",
    "garments_named",
    "get_background",
    "get_garment",
    "get_reach",
    "get_trial",
    "list_garments",
    "list_trials",
    "matrix_entries",
    "matrix_history",
    "matrix_version",
    "rebuild_sums",
    "recomputed_entries",
    "set_background",
    "set_reach",
    "step_values",
    "trial_record",
]
