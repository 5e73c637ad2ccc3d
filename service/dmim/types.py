"""Decision-matrix types and CSSTs (paper, Sec. IV-B-1).

The six types (three seam crossings, three seam-line types, ``inward`` counting as
``dotted``), the canonical CSST and the 21 cells of the upper triangle are part of the
robot/service contract (``sis_contract.vocabulary``); sources and attributions are
``sis_contract.policies``'. This module names them for the DMIM code.
"""

from __future__ import annotations

from sis_contract.policies import ATTRIBUTIONS, SOURCES
from sis_contract.vocabulary import (
    CROSSING_TYPES,
    DM_INDEX,
    DM_TYPES,
    SEGMENT_TO_DM,
    Csst,
    UnknownTypeError,
    all_cssts,
    canonical_csst,
    dm_type,
)

__all__ = [
    "ATTRIBUTIONS",
    "CROSSING_TYPES",
    "DM_INDEX",
    "DM_TYPES",
    "SEGMENT_TO_DM",
    "SOURCES",
    "Csst",
    "UnknownTypeError",
    "all_cssts",
    "canonical_csst",
    "dm_type",
]
