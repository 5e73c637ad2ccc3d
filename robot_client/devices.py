"""The device protocols of the cell: one small ``Protocol`` per kind of device.

Every backend (the simulated cell, DENSO RC8 arms over b-CAP, ATI sensors over RDT,
Modbus grippers, Basler cameras) implements these, so that the episode loop and the
motion primitives never know which cell they drive.

Units: metres, seconds, newtons, newton-metres; poses are in the table frame
(x right, y away from the robot base line, z up, origin at the table's top-left corner
as seen by the camera) unless a driver says otherwise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Wrench:
    """One force/torque sample in the sensor frame."""

    fx: float
    fy: float
    fz: float
    tx: float
    ty: float
    tz: float
    timestamp: float = 0.0

    @property
    def force(self) -> np.ndarray:
        return np.array([self.fx, self.fy, self.fz])

    @property
    def force_norm(self) -> float:
        return float(np.linalg.norm(self.force))


Guard = Callable[[], None]
"""Called before each controller cycle of a motion; what it raises stops the motion there."""


@runtime_checkable
class Device(Protocol):
    """The lifecycle every device shares.

    ``connect`` opens what the device needs (a session, a stream) and is a no-op when it is
    connected; ``close`` releases all of it, even after a failure, and is a no-op when it is
    not; ``is_connected`` says which of the two holds.
    """

    name: str

    def connect(self) -> None: ...
    def close(self) -> None: ...
    @property
    def is_connected(self) -> bool: ...


@runtime_checkable
class Arm(Device, Protocol):
    """A position-controlled arm whose tool point is commanded in the table frame.

    It moves only along streamed trajectories, which the cell checks (``check_plan``) before
    they are sent: there is no point-to-point move that bypasses the check.
    """

    cycle_s: float  # the controller's streaming cycle (8 ms on an RC8)

    def tool_position(self) -> np.ndarray:
        """Current tool point (3,) in metres."""
        ...

    def stream(self, positions: np.ndarray, guard: Guard | None = None) -> None:
        """Follow positions (N, 3) sampled at ``cycle_s`` (slave mode on an RC8).

        ``guard``, when given, is called before each position is sent; what it raises halts
        the arm and propagates, so the arm stops within one cycle of the guard's refusal.
        """
        ...

    def halt(self) -> None:
        """Stop now, from any thread, without waiting for a motion in progress; a stream in
        progress raises."""
        ...


@runtime_checkable
class Gripper(Device, Protocol):
    def grip(self) -> bool:
        """Close the fingers; True if something is held."""
        ...

    def release(self) -> None:
        """Open the fingers."""
        ...

    def is_holding(self) -> bool: ...


@runtime_checkable
class ForceTorqueSensor(Device, Protocol):
    """A wrist sensor; ``connect`` starts its stream, ``close`` stops it."""

    def bias(self) -> None:
        """Zero the sensor at the current load."""
        ...

    def read(self) -> Wrench:
        """The latest sample; raises if the stream is stale or faulted."""
        ...


@runtime_checkable
class Camera(Device, Protocol):
    def capture(self) -> np.ndarray:
        """One RGB image (H, W, 3) uint8."""
        ...
