"""The words of the SFEM: seam types, orientation subclasses and crossing types.

They are part of the robot/service contract and live in ``sis_contract.vocabulary``
(the 16 oriented SLE classes, paper Sec. IV-A); this module names them for the SFEM code.
"""

from __future__ import annotations

from sis_contract.vocabulary import (
    CROSSING_TYPES,
    NUM_SLE_CLASSES,
    ORIENTATIONS,
    SEAM_TYPES,
    sle_class,
    sle_class_name,
    split_sle_class,
)

__all__ = [
    "CROSSING_TYPES",
    "NUM_SLE_CLASSES",
    "ORIENTATIONS",
    "SEAM_TYPES",
    "sle_class",
    "sle_class_name",
    "split_sle_class",
]
