"""Safety checks of the dual-arm cell: every plan is checked before anything moves.

A plan (a ``DualArmTrajectory``) is refused with ``UnsafePlan`` and a reason an operator
can act on when a sample leaves its arm's workspace box, when the two tool points come
closer than the minimum separation, or when a per-cycle speed or acceleration exceeds its
limit. While a plan runs, the cell reads the wrist force/torque sensors before every
controller cycle (the executor's guard) and aborts with ``ForceAbort`` once a force passes
the abort threshold (a garment snagged on the table, an arm pushing into something).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, Field, model_validator

from robot_client.devices import Wrench
from robot_client.motion import DualArmTrajectory


class UnsafePlan(Exception):
    """A plan that must not be executed; the message says which limit and where."""


class ForceAbort(UnsafePlan):
    """A wrist force passed the abort threshold while moving."""


class WorkspaceBox(BaseModel):
    """An axis-aligned box in the table frame, in metres."""

    min: tuple[float, float, float]
    max: tuple[float, float, float]

    @model_validator(mode="after")
    def _ordered(self) -> WorkspaceBox:
        if any(lo >= hi for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(
                f"workspace box min {self.min} must be below max {self.max} on every axis"
            )
        return self


class SafetyLimits(BaseModel):
    """The limits every plan is checked against (units: m, m/s, m/s², N)."""

    version: int = 1
    left_workspace: WorkspaceBox = WorkspaceBox(min=(-0.2, -0.3, -0.01), max=(1.0, 1.2, 0.9))
    right_workspace: WorkspaceBox = WorkspaceBox(min=(0.0, -0.3, -0.01), max=(1.2, 1.2, 0.9))
    min_separation_m: float = Field(0.08, ge=0, description="Closest the two tool points may come")
    max_speed_m_s: float = Field(2.0, gt=0, description="Per-cycle tool-point speed limit")
    max_acceleration_m_s2: float = Field(25.0, gt=0, description="Per-cycle acceleration limit")
    force_abort_n: float = Field(30.0, gt=0, description="Stop both arms above this wrist force")
    start_tolerance_m: float = Field(
        0.01, gt=0, description="How far an arm may be from where its plan starts"
    )


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _check_box(name: str, path: np.ndarray, box: WorkspaceBox, dt: float) -> None:
    lo, hi = np.asarray(box.min), np.asarray(box.max)
    outside = np.any((path < lo) | (path > hi), axis=1)
    if outside.any():
        i = _first(outside)
        raise UnsafePlan(
            f"{name} arm leaves its workspace at t={i * dt:.3f} s: "
            f"{np.round(path[i], 4).tolist()} is outside {box.min}..{box.max}"
        )


def check_plan(traj: DualArmTrajectory, limits: SafetyLimits) -> None:
    """Raise ``UnsafePlan`` unless every sample of ``traj`` is within ``limits``."""
    for name, path in (("left", traj.left), ("right", traj.right)):
        if not np.all(np.isfinite(path)):
            raise UnsafePlan(f"{name} arm plan has non-finite positions")
    _check_box("left", traj.left, limits.left_workspace, traj.dt)
    _check_box("right", traj.right, limits.right_workspace, traj.dt)
    separation = np.linalg.norm(traj.right - traj.left, axis=1)
    too_close = separation < limits.min_separation_m
    if too_close.any():
        i = _first(too_close)
        raise UnsafePlan(
            f"arms come {separation[i] * 1000:.0f} mm apart at t={i * traj.dt:.3f} s "
            f"(minimum {limits.min_separation_m * 1000:.0f} mm)"
        )
    for name, velocity, acceleration in zip(
        ("left", "right"), traj.velocities(), traj.accelerations(), strict=True
    ):
        speed = np.linalg.norm(velocity, axis=1)
        if speed.size and speed.max() > limits.max_speed_m_s:
            i = int(np.argmax(speed))
            raise UnsafePlan(
                f"{name} arm would move at {speed[i]:.2f} m/s at t={i * traj.dt:.3f} s "
                f"(limit {limits.max_speed_m_s} m/s)"
            )
        accel = np.linalg.norm(acceleration, axis=1)
        if accel.size and accel.max() > limits.max_acceleration_m_s2:
            i = int(np.argmax(accel))
            raise UnsafePlan(
                f"{name} arm would accelerate at {accel[i]:.1f} m/s² at t={(i + 1) * traj.dt:.3f} s "
                f"(limit {limits.max_acceleration_m_s2} m/s²)"
            )


def workspace_shift(
    traj: DualArmTrajectory, limits: SafetyLimits, margin_m: float = 0.0
) -> np.ndarray:
    """The smallest horizontal shift (x, y; z stays 0) that puts ``traj`` inside the workspaces.

    Every sample of both arms, moved by the shift, lies inside its arm's workspace box, and
    ``margin_m`` inside it on x and y where the plan leaves room for that (a plan with less
    room is centred in what there is); a plan that is that far inside already gets a zero
    shift. ``UnsafePlan`` when no shift can: the plan is wider or deeper than the boxes.
    Heights are not shifted: a plan too high or too low stays for ``check_plan`` to refuse.
    """
    if not (np.isfinite(margin_m) and margin_m >= 0):
        raise ValueError(
            f"the workspace margin must be a finite number of metres >= 0, got {margin_m!r}"
        )
    shift = np.zeros(3)
    for axis, name in ((0, "x"), (1, "y")):
        lo, hi = -np.inf, np.inf
        for path, box in ((traj.left, limits.left_workspace), (traj.right, limits.right_workspace)):
            lo = max(lo, box.min[axis] - float(path[:, axis].min()))
            hi = min(hi, box.max[axis] - float(path[:, axis].max()))
        if lo > hi:
            raise UnsafePlan(
                f"the plan cannot be shifted into the workspaces along {name}: it is "
                f"{(lo - hi) * 1000:.0f} mm deeper than they allow"
            )
        margin = min(margin_m, (hi - lo) / 2)
        shift[axis] = min(max(0.0, lo + margin), hi - margin)
    return shift


def check_start(name: str, actual: np.ndarray, planned: np.ndarray, limits: SafetyLimits) -> None:
    """Refuse a plan that does not start where the arm is (its first cycle would jump)."""
    gap = float(np.linalg.norm(np.asarray(actual, float) - np.asarray(planned, float)))
    if gap > limits.start_tolerance_m:
        raise UnsafePlan(
            f"{name} arm is {gap * 1000:.0f} mm from where its plan starts "
            f"(tolerance {limits.start_tolerance_m * 1000:.0f} mm)"
        )


def check_force(name: str, wrench: Wrench, limits: SafetyLimits) -> None:
    """Raise ``ForceAbort`` when the wrist force of ``name`` passes the abort threshold."""
    force = wrench.force_norm
    if not np.isfinite(force) or force > limits.force_abort_n:
        raise ForceAbort(
            f"{name} wrist force {force:.1f} N is over the abort threshold {limits.force_abort_n} N"
        )
